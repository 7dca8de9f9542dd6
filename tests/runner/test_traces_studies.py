"""The flexion and image-guided studies' trace hooks: the documented table, unchanged records, their MCAP."""

from __future__ import annotations

import numpy as np
import pytest

from trocar.runner import TrialOutput


def documented(columns: dict) -> set:
    out = set()
    for name in columns:
        if name.endswith("_x/_y/_z"):
            out.update(name[: -len("_x/_y/_z")] + f"_{a}" for a in "xyz")
        else:
            out.add(name)
    return out


def check_mcap(tmp_path, trace):
    pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")
    pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support not installed (pip install 'trocar[mcap]')")
    from trocar.io.mcap import FRAMES, SCHEMAS, decode, read_mcap, write_trace_mcap

    path = tmp_path / "trial.mcap"
    write_trace_mcap(path, trace)
    c = read_mcap(path)
    by = c.by_topic()
    frames = {f for f, col in FRAMES.items() if f"{col}_x" in trace.columns}
    want = {f"/tf/{f}" for f in frames} | {
        "/tf/port",
        "/scene/static",
        "/scene/wall",
        "/scene/rod",
        "/state",
        "/events",
    }
    if trace.frames is not None:
        want |= {
            "/tf/camera_left",
            "/tf/camera_right",
            "/camera/left/image",
            "/camera/right/image",
            "/camera/left/calibration",
            "/camera/right/calibration",
            "/scene/surface",
        }
    assert set(by) == want and all(c.channels[t] == SCHEMAS[t] for t in want)
    assert len(by["/state"]) == len(trace) == len(by["/tf/tip"])
    last = decode(by["/tf/wrist"][-1], c).translation
    np.testing.assert_allclose(
        [last.x, last.y, last.z], [trace.columns[f"p_wrist_world_{a}"][-1] for a in "xyz"], atol=1e-12
    )
    return c


def test_flexion_trace_is_the_documented_table_and_leaves_the_record_unchanged(tmp_path):
    from trocar.studies import flexion

    p = {**flexion.OPTIONS, "subject": 0, "controller": "flex_track", "trial_s": 0.5}
    out = flexion.STUDY.trial(p, np.random.default_rng(3), trace=True)
    assert isinstance(out, TrialOutput) and out.record == flexion.STUDY.trial(p, np.random.default_rng(3))
    tr = out.trace
    assert set(tr.columns) == documented(flexion.TRACE_COLUMNS)
    assert len(tr) == out.record["samples"]
    assert np.array_equal(tr.columns["depth_beyond_wall_m"] > 0, tr.columns["depth_beyond_wall_m"] > 0.0)
    # the wall columns describe the plane the metric uses: depth beyond it along the normal equals the column
    tip = np.c_[[tr.columns[f"p_tip_true_world_{a}"] for a in "xyz"]].T
    wall = np.c_[[tr.columns[f"p_wall_world_{a}"] for a in "xyz"]].T
    n = np.c_[[tr.columns[f"n_wall_world_{a}"] for a in "xyz"]].T
    np.testing.assert_allclose(-np.sum((tip - wall) * n, axis=1), tr.columns["depth_beyond_wall_m"], atol=1e-12)
    assert tr.scene["study"] == "flexion" and tr.scene["wall_moving"] is False and len(tr.scene["p_port_world"]) == 3
    c = check_mcap(tmp_path, tr)
    assert len(c.by_topic()["/scene/wall"]) == 1


def test_image_guided_trace_follows_the_moving_wall(tmp_path):
    pytest.importorskip("cv2", reason="opencv not installed (pip install 'trocar[vision]')")
    from trocar.studies import image_guided as ig

    p = {
        **ig.OPTIONS,
        "surface": "breathing",
        "fixture": "true",
        "controller": "flex_track",
        "subject": 0,
        "trial_s": 0.5,
    }
    out = ig.STUDY.trial(p, np.random.default_rng(3), trace=True)
    assert out.record == ig.STUDY.trial(p, np.random.default_rng(3))
    tr = out.trace
    assert set(tr.columns) == documented(ig.TRACE_COLUMNS)
    assert tr.scene["wall_moving"] is True and np.ptp(tr.columns["p_wall_world_x"]) > 1e-5  # the wall breathes
    assert tr.frames is None  # the true surface: no endoscope was rendered
    c = check_mcap(tmp_path, tr)
    assert len(c.by_topic()["/scene/wall"]) == len(tr)


def test_image_guided_tracked_trial_carries_the_endoscope_frames_and_the_tracked_surface(tmp_path):
    pytest.importorskip("cv2", reason="opencv not installed (pip install 'trocar[vision]')")
    from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
    from trocar.sim.image_guided.scene import BreathingSurface
    from trocar.studies import image_guided as ig

    p = {
        **ig.OPTIONS,
        "surface": "breathing",
        "fixture": "tracked",
        "controller": "flex_track",
        "subject": 0,
        "trial_s": 0.5,
    }
    out = ig.STUDY.trial(p, np.random.default_rng(3), trace=True)
    assert out.record == ig.STUDY.trial(p, np.random.default_rng(3))
    fr = out.trace.frames
    assert fr["left"].dtype == np.uint8 and fr["left"].shape[1:] == (120, 160) and fr["right"].shape == fr["left"].shape
    assert fr["t_s"][-1] <= out.trace.columns["t_s"][-1] + 1e-9 and len(fr["t_s"]) == 15
    # the mesh is the tracked surface: its points lie on the true breathing surface at the frame's time (to the tracker's error)
    geo = BenchGeometry.from_config(BenchConfig())
    surf = BreathingSurface.for_bench(geo, "breathing", respiration_amp_m=2e-3, heart_amp_m=0.5e-3)
    err = [
        surf.depth(float(t), q)
        for t, g in zip(fr["t_s"], fr["surface_world"])
        if np.isfinite(g).all()
        for q in g.reshape(-1, 3)
    ]
    assert len(err) > 0 and float(np.sqrt(np.mean(np.square(err)))) < 0.5e-3
    c = check_mcap(tmp_path, out.trace)
    by = c.by_topic()
    assert (
        len(by["/camera/left/image"]) == len(by["/camera/right/image"]) == 15
        and len(by["/scene/surface"]) >= 1
        and "/tf/camera_left" in by
    )
