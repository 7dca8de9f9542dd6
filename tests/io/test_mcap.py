"""trocar.io.mcap: traces -> MCAP with foxglove schemas, read back with the mcap reader."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")
pytest.importorskip("mcap", reason="mcap not installed (pip install 'trocar[mcap]')")
pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support not installed (pip install 'trocar[mcap]')")

from trocar.errors import MissingExtraError, ValidationError
from trocar.io.mcap import (
    EVENT_COLUMNS,
    SCHEMAS,
    McapSink,
    decode,
    expected_counts,
    layout_path,
    mcap_file_status,
    read_mcap,
    require_mcap_extra,
    write_trace_mcap,
)
from trocar.io.mcap._messages import quat_from_matrix as _quat_from_matrix
from trocar.io.mcap._messages import quat_z_to as _quat_z_to
from trocar.runner import Trace


def make_trace(ticks: int = 400, seed: int = 0, moving: bool = True) -> Trace:
    rng = np.random.default_rng(seed)
    t = np.arange(ticks) / 144.0
    tip = np.cumsum(rng.normal(0.0, 1e-4, (ticks, 3)), axis=0) + [0.3, 0.0, 0.0]
    meas = tip + rng.normal(0.0, 1.3e-4, (ticks, 3))
    meas[100:110] = np.nan  # a tracker fault
    wall = np.tile([0.3, 0.0, -0.006], (ticks, 1)) + np.outer(np.sin(2 * t), [0.0, 0.0, 2e-3])
    n = np.tile([0.0, 0.0, 1.0], (ticks, 1))
    cols = {
        "t_s": t,
        "p_tip_true_world": tip,
        "p_tip_measured_world": meas,
        "p_tip_desired_world": tip + 1e-5,
        "p_wall_world": wall,
        "n_wall_world": n,
        "depth_beyond_wall_m": wall[:, 2] - tip[:, 2] + 1.0 / 3.0,
        "tip_valid": np.isfinite(meas).all(axis=1),
        "fallback": np.where(np.isfinite(meas).all(axis=1), "", "tip_invalid"),
        "conservative": (np.arange(ticks) // 90) % 2 == 1,
        "safety_state": np.array(["ENABLED"] * (ticks - 3) + ["FAULT"] * 3),
        "count": np.arange(ticks),
    }
    return Trace.from_arrays({"p_port_world": [0.1, 0.0, 0.05], "wall_depth_m": 0.006, "wall_moving": moving}, cols)


def test_channels_schemas_counts_values_and_times_read_back(tmp_path):
    tr = make_trace()
    path = tmp_path / "t.mcap"
    write_trace_mcap(path, tr, metadata={"trocar.trial": {"trial_id": "7", "params": {"a": 1}}})
    c = read_mcap(path)
    assert c.complete and c.error is None and c.chunks >= 1 and c.compression == {"zstd"}
    for topic, schema in c.channels.items():
        assert SCHEMAS[topic] == schema
    by = c.by_topic()
    cols = tr.columns
    # counts, computed here from the documented rules (not by the writer's own function)
    fin = lambda name: int(
        np.isfinite(np.c_[cols[name + "_x"], cols[name + "_y"], cols[name + "_z"]]).all(axis=1).sum()
    )
    assert len(by["/tf/tip"]) == len(tr) and len(by["/tf/tip_desired"]) == len(tr)
    assert len(by["/tf/tip_measured"]) == fin("p_tip_measured_world") == len(tr) - 10
    assert len(by["/state"]) == len(by["/scene/rod"]) == len(by["/scene/wall"]) == len(tr)
    assert len(by["/tf/port"]) == len(by["/scene/static"]) == 1
    changes = sum(1 + int(np.count_nonzero(cols[k][1:] != cols[k][:-1])) for k in EVENT_COLUMNS if k in cols)
    assert len(by["/events"]) == changes
    assert {t: len(v) for t, v in by.items()} == expected_counts(tr)
    # values equal to the trace
    meas_rows = np.nonzero(np.isfinite(cols["p_tip_measured_world_x"]))[0]
    for topic, col, rows in (
        ("/tf/tip", "p_tip_true_world", np.arange(len(tr))),
        ("/tf/tip_measured", "p_tip_measured_world", meas_rows),
    ):
        got = np.array([[m.translation.x, m.translation.y, m.translation.z] for m in (decode(x, c) for x in by[topic])])
        want = np.c_[cols[col + "_x"], cols[col + "_y"], cols[col + "_z"]][rows]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        assert [decode(x, c).child_frame_id for x in by[topic][:1]] == [topic.split("/")[-1]]
        assert [x.log_time_ns for x in by[topic]] == [round(v * 1e9) for v in cols["t_s"][rows]]
    states = [decode(x, c) for x in by["/state"]]
    for k in ("t_s", "depth_beyond_wall_m"):
        np.testing.assert_allclose([s[k] for s in states], cols[k], rtol=0, atol=1e-12)
    assert [s["fallback"] for s in states] == cols["fallback"].tolist()
    assert [s["count"] for s in states] == cols["count"].tolist()
    assert "p_tip_true_world_x" not in states[0]  # vectors travel as frames, not in /state
    wall0 = decode(by["/scene/wall"][50], c).entities[0].cubes[0].pose.position
    np.testing.assert_allclose([wall0.x, wall0.y, wall0.z], [cols[f"p_wall_world_{a}"][50] for a in "xyz"], atol=1e-12)
    logs = [decode(x, c) for x in by["/events"]]
    assert any("FAULT" in m.message and m.level == 4 for m in logs)  # Error
    assert any(m.name == "fallback" and "tip_invalid" in m.message and m.level == 3 for m in logs)  # Warning
    # monotonic per channel
    for topic, msgs in by.items():
        times = [m.log_time_ns for m in msgs]
        assert times == sorted(times), topic
    assert json.loads(c.metadata["trocar.trial"]["params"]) == {"a": 1}


def test_a_static_wall_is_sent_once_and_missing_columns_give_no_channel(tmp_path):
    tr = make_trace(moving=False)
    cols = {k: v for k, v in tr.columns.items() if not k.startswith("p_tip_desired")}
    tr = Trace(cols, tr.scene)
    c = read_mcap(write_trace_mcap(tmp_path / "s.mcap", tr) and tmp_path / "s.mcap")
    by = c.by_topic()
    assert len(by["/scene/wall"]) == 1 and "/tf/tip_desired" not in by


def test_same_trace_gives_the_same_bytes_and_lz4_the_same_messages(tmp_path):
    tr = make_trace()
    a, b, z = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "z.mcap"
    meta = {"trocar.run": {"seed": 3}}
    write_trace_mcap(a, tr, metadata=meta)
    write_trace_mcap(b, make_trace(), metadata=meta)
    assert a.read_bytes() == b.read_bytes()
    write_trace_mcap(z, tr, metadata=meta, compression="lz4")
    ca, cz = read_mcap(a), read_mcap(z)
    assert cz.compression == {"lz4"}
    assert [(m.topic, m.log_time_ns, m.data) for m in ca.messages] == [
        (m.topic, m.log_time_ns, m.data) for m in cz.messages
    ]


def _chunk_ends(path):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    return [ci.chunk_start_offset + ci.chunk_length for ci in s.chunk_indexes]


def test_a_file_cut_mid_write_reads_up_to_its_last_complete_chunk(tmp_path):
    tr = make_trace(ticks=1500)
    full = tmp_path / "full.mcap"
    write_trace_mcap(full, tr, chunk_size=16384, metadata={"trocar.trial": {"trial_id": "x"}})
    whole = read_mcap(full)
    ends = _chunk_ends(full)
    assert len(ends) >= 5
    data = full.read_bytes()
    for k in (2, len(ends) // 2):
        exact = tmp_path / "exact.mcap"
        exact.write_bytes(data[: ends[k]])  # the file stopping right after chunk k + 1 (0-based k)
        readable = len(read_mcap(exact).messages)
        cut = tmp_path / f"cut{k}.mcap"
        cut.write_bytes(data[: (ends[k] + ends[k + 1]) // 2])  # in the middle of chunk k + 1
        c = read_mcap(cut)
        assert not c.complete and c.error
        assert len(c.messages) == readable > 0
        assert [(m.topic, m.log_time_ns, m.data) for m in c.messages] == [
            (m.topic, m.log_time_ns, m.data) for m in whole.messages[: len(c.messages)]
        ]
        assert c.metadata["trocar.trial"] == {"trial_id": "x"}  # metadata comes before the first chunk
        st = mcap_file_status(cut)
        assert st["complete"] is False and st["messages"] == readable
    assert mcap_file_status(full)["complete"] is True


def test_a_killed_writer_leaves_a_file_readable_up_to_its_last_chunk(tmp_path):
    path = tmp_path / "live.mcap"
    script = textwrap.dedent(f"""
        import itertools, sys
        from trocar.io.mcap import McapSink
        cols = ["t_s", "p_tip_true_world_x", "p_tip_true_world_y", "p_tip_true_world_z", "depth_beyond_wall_m"]
        with McapSink({str(path)!r}, {{"p_port_world": [0.1, 0.0, 0.0]}}, cols, chunk_size=8192, metadata={{"trocar.run": {{"seed": 1}}}}) as sink:
            for k in itertools.count():
                t = k / 1000.0
                sink.tick({{"t_s": t, "p_tip_true_world_x": t, "p_tip_true_world_y": 0.0, "p_tip_true_world_z": 0.0, "depth_beyond_wall_m": -t}})
    """)
    proc = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.monotonic() + 60
        while (
            (not path.exists() or path.stat().st_size < 100_000) and time.monotonic() < deadline and proc.poll() is None
        ):
            time.sleep(0.05)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -9
    c = read_mcap(path)
    assert not c.complete
    by = c.by_topic()
    assert len(by["/tf/tip"]) > 100
    xs = [decode(m, c).translation.x for m in by["/tf/tip"]]
    assert xs == [k / 1000.0 for k in range(len(xs))]  # every tick up to the last complete chunk, none missing
    assert c.metadata["trocar.run"] == {"seed": "1"}


def test_images_are_written_off_the_callers_thread(tmp_path):
    cols = ["t_s", "p_tip_true_world_x", "p_tip_true_world_y", "p_tip_true_world_z"]
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (12, 16), dtype=np.uint8) for _ in range(5)]
    with McapSink(tmp_path / "i.mcap", {}, cols) as sink:
        for k in range(5):
            sink.tick({"t_s": k / 30, "p_tip_true_world_x": 0.0, "p_tip_true_world_y": 0.0, "p_tip_true_world_z": 0.0})
            sink.image(k / 30, "left", frames[k], K=K)
        assert sink._image_thread is not None and sink._image_thread.name == "mcap-images"
    c = read_mcap(tmp_path / "i.mcap")
    by = c.by_topic()
    imgs = [decode(m, c) for m in by["/camera/left/image"]]
    assert (
        [bytes(i.data) for i in imgs] == [f.tobytes() for f in frames]
        and imgs[0].encoding == "mono8"
        and imgs[0].width == 16
    )
    cal = decode(by["/camera/left/calibration"][0], c)
    assert list(cal.K) == K.ravel().tolist() and c.channels["/camera/left/image"] == "foxglove.RawImage"


def test_wall_orientation_rotates_ez_onto_the_normal():
    rng = np.random.default_rng(1)
    for n in [*rng.normal(size=(20, 3)), [0, 0, -1.0], [0, 0, 1.0]]:
        n = np.asarray(n) / np.linalg.norm(n)
        x, y, z, w = _quat_z_to(n)
        # rotate e_z by q: the third column of the rotation matrix
        col = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        np.testing.assert_allclose(col, n, atol=1e-12)
        assert math.isclose(x * x + y * y + z * z + w * w, 1.0, rel_tol=1e-12)


def test_bad_arguments_and_a_missing_extra_say_so_in_one_line(tmp_path):
    with pytest.raises(ValidationError, match="compression"):
        McapSink(tmp_path / "x.mcap", {}, ["t_s"], compression="gzip")
    with pytest.raises(ValidationError, match="t_s"):
        McapSink(tmp_path / "x.mcap", {}, ["a"])
    with pytest.raises(MissingExtraError, match=r"pip install 'trocar\[mcap\]'"):
        require_mcap_extra("trocar_no_such_module_xyz", "a test")


def test_the_shipped_layout_names_only_documented_topics():
    path = layout_path()
    layout = json.loads(path.read_text())
    topics = set()

    def walk(v):
        if isinstance(v, dict):
            for k, x in v.items():
                if k in ("topicToRender", "imageTopic", "calibrationTopic") and isinstance(x, str):
                    topics.add(x)
                elif k == "value" and isinstance(x, str) and x.startswith("/"):
                    topics.add(x.split(".")[0])
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    walk(layout["configById"])
    for panel in layout["configById"]:
        topics.update(layout["configById"][panel].get("topics", {}).keys())
    cameras = {"/camera/left/image", "/camera/left/calibration", "/camera/right/image", "/camera/right/calibration"}
    assert topics and topics <= set(SCHEMAS) | cameras
    assert {"/scene/rod", "/state", "/events"} <= topics
    assert any(k.startswith("3D!") for k in layout["configById"]) and any(
        k.startswith("Plot!") for k in layout["configById"]
    )
    assert any(k.startswith("Image!") for k in layout["configById"])


def test_quaternion_from_a_rotation_matrix_round_trips():
    from scipy.spatial.transform import Rotation

    for R in [
        *Rotation.random(30, random_state=2).as_matrix(),
        np.diag([1.0, -1, -1]),
        np.diag([-1.0, 1, -1]),
        np.diag([-1.0, -1, 1]),
        np.eye(3),
    ]:
        x, y, z, w = _quat_from_matrix(R)
        np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), R, atol=1e-12)


def test_camera_frames_become_images_calibrations_and_a_surface_mesh(tmp_path):
    rng = np.random.default_rng(4)
    base = make_trace(ticks=144)
    nf = 30
    t_f = np.arange(nf) / 30.0
    gy, gz = np.meshgrid(np.linspace(-0.02, 0.02, 4), np.linspace(-0.02, 0.02, 5), indexing="ij")
    grids = np.stack([np.full_like(gy, 0.3) + 1e-4 * rng.standard_normal(gy.shape), gy, gz], axis=-1)[None].repeat(
        nf, axis=0
    )
    grids[7] = np.nan  # a frame where the tracker was lost: no mesh
    frames = {
        "t_s": t_f,
        "left": rng.integers(0, 255, (nf, 6, 8), dtype=np.uint8),
        "right": rng.integers(0, 255, (nf, 6, 8), dtype=np.uint8),
        "surface_world": grids,
    }
    R = np.column_stack([[0.0, 1, 0], [0, 0, -1.0], [-1.0, 0, 0]])
    scene = {
        **base.scene,
        "camera": {
            "f_px": 200.0,
            "cx_px": 3.5,
            "cy_px": 2.5,
            "cx_right_px": None,
            "baseline_m": 0.012,
            "width": 8,
            "height": 6,
            "center_world": [0.2, 0.0, 0.0],
            "R_world_cam": R.tolist(),
        },
    }
    tr = Trace(base.columns, scene, frames)
    write_trace_mcap(tmp_path / "f.mcap", tr)
    c = read_mcap(tmp_path / "f.mcap")
    by = c.by_topic()
    assert {t: len(v) for t, v in by.items()} == expected_counts(tr)
    assert (
        len(by["/camera/left/image"]) == len(by["/camera/right/calibration"]) == nf
        and len(by["/scene/surface"]) == nf - 1
    )
    assert [bytes(decode(m, c).data) for m in by["/camera/right/image"]] == [f.tobytes() for f in frames["right"]]
    assert [m.log_time_ns for m in by["/camera/left/image"]] == [round(t * 1e9) for t in t_f]
    P = list(decode(by["/camera/right/calibration"][0], c).P)
    assert P[3] == pytest.approx(-200.0 * 0.012) and list(decode(by["/camera/left/calibration"][0], c).K) == [
        200.0,
        0,
        3.5,
        0,
        200.0,
        2.5,
        0,
        0,
        1.0,
    ]
    cam = decode(by["/tf/camera_left"][0], c)
    assert cam.child_frame_id == "camera_left" and [
        cam.rotation.x,
        cam.rotation.y,
        cam.rotation.z,
        cam.rotation.w,
    ] == pytest.approx(_quat_from_matrix(R))
    tri = decode(by["/scene/surface"][0], c).entities[0].triangles[0].points
    assert len(tri) == 6 * 3 * 4  # two triangles per cell of the 4 x 5 grid
    g = grids[0]
    assert {(round(p.x, 12), round(p.y, 12), round(p.z, 12)) for p in tri} == {
        tuple(np.round(q, 12)) for q in g.reshape(-1, 3)
    }
    # frames are interleaved with the ticks in time order
    times = [m.log_time_ns for m in c.messages if m.topic in ("/camera/left/image", "/state")]
    assert times == sorted(times)


# ---------------------------------------------------------------------- trocar live's MCAP


def _live_geometry():
    from trocar.bench import LiveGeometry

    return LiveGeometry(
        p_port_world=np.array([0.3, 0.0, 0.05]),
        surface_center_world=np.array([0.5, 0.0, 0.0]),
        normal_out_world=np.array([0.0, 0.0, 1.0]),
        wall_depth_m=0.006,
        rod_length_m=0.6,
        EI_n_m2=0.4,
        tracker_rate_hz=144.0,
    )


def _live_rows(n: int, tracked: bool) -> list[tuple]:
    """Rows of trocar live's table (``trocar.bench.LIVE_COLUMNS``): the nominal wall, or a tracked one that
    moves except while it holds (conservative) between rows 40 and 60."""
    from trocar.bench import LIVE_COLUMNS as COLUMNS

    rows = []
    for k in range(n):
        t = k / 144.0
        tip = np.array([0.5 + 1e-3 * math.sin(t), 0.0, -0.002])
        dz = 2e-3 * math.sin(2 * min(t, 40 / 144.0) if 40 <= k < 60 else 2 * t) if tracked else 0.0
        wall = np.array([0.5, 0.0, -0.006 + dz])
        v = {c: np.full(3, math.nan) if c.startswith(("p_", "n_")) else math.nan for c in COLUMNS}  # vectors NaN-3
        v.update(
            t_s=t,
            p_tip_true_world=tip,
            p_tip_measured_world=tip,
            p_tip_desired_world=tip,
            p_master_world=tip,
            p_wrist_measured_world=tip + 0.3,
            p_wrist_desired_world=tip + 0.3,
            p_wrist_setpoint_world=tip + 0.3,
            fallback="",
            safety_state="ENABLED",
            safety_event="",
            hold=False,
            tip_status="OK",
            conservative=40 <= k < 60,
            p_wall_world=wall,
            n_wall_out_world=np.array([0.0, 0.0, 1.0]),
        )
        rows.append(tuple(v[c] for c in COLUMNS))
    return rows


@pytest.mark.parametrize("tracked", [False, True])
def test_a_live_table_gets_the_wall_it_enforced_once_or_at_every_change(tmp_path, tracked):
    from trocar.bench import live_table

    tr = live_table(_live_rows(144, tracked), _live_geometry(), "flex_track")
    assert "wall_moving" not in tr.scene  # live's scene does not say: the wall is logged when it changes
    write_trace_mcap(tmp_path / "live.mcap", tr)
    c = read_mcap(tmp_path / "live.mcap")
    by = c.by_topic()
    assert {t: len(v) for t, v in by.items()} == expected_counts(tr)
    assert set(c.channels) <= set(SCHEMAS)
    z = tr.columns["p_wall_world_z"]
    changes = 1 + int(np.count_nonzero(z[1:] != z[:-1]))
    assert len(by["/scene/wall"]) == changes == (144 - 19 if tracked else 1)
    for m in by["/scene/wall"]:
        k = round(m.log_time_ns * 144e-9)
        pos = decode(m, c).entities[0].cubes[0].pose.position
        assert [pos.x, pos.y, pos.z] == pytest.approx([0.5, 0.0, z[k]], abs=1e-12)
    assert "n_wall_out_world_x" not in decode(by["/state"][0], c)


def test_a_live_run_through_the_view_has_the_wall_surface_and_camera_channels_of_a_study(tmp_path):
    from trocar.bench import LIVE_COLUMNS as COLUMNS
    from trocar.io.mcap import LiveView

    cam = {"f_px": 200.0, "cx_px": 8.0, "cy_px": 6.0, "baseline_m": 0.005, "center_world": [0.5, 0.0, 0.1]}
    cam["R_world_cam"] = np.diag([1.0, -1.0, -1.0])
    u, v = np.meshgrid(np.linspace(-0.01, 0.01, 5), np.linspace(-0.01, 0.01, 5))
    scene = dict(_live_geometry().scene(), controller="flex_track")
    with LiveView(None, COLUMNS, scene=scene, mcap_path=tmp_path / "live.mcap", scene_period_s=0.0) as view:
        for k, row in enumerate(_live_rows(144, tracked=True)):
            view.row(k / 144.0, row)
            if k % 5 == 0:
                view.surface(k / 144.0, np.stack([0.5 + u, v, np.full_like(u, 1e-4 * k)], axis=-1))
                view.frame(k / 144.0, np.full((12, 16), k, np.uint8), np.full((12, 16), 255 - k, np.uint8), cam)
    assert view.dropped == 0 and view.errors == 0
    c = read_mcap(tmp_path / "live.mcap")
    by = c.by_topic()
    for topic, schema in c.channels.items():
        assert SCHEMAS[topic] == schema
    layout_3d = {"/scene/wall", "/scene/surface", "/scene/rod", "/scene/static", "/camera/left/image"}
    cameras = {f"/camera/{s}/{k}" for s in ("left", "right") for k in ("image", "calibration")}
    assert layout_3d | cameras | {"/tf/camera_left", "/tf/camera_right", "/tf/tip", "/state", "/events"} <= set(by)
    assert len(by["/scene/wall"]) == 144 - 19 and len(by["/scene/surface"]) == len(by["/camera/left/image"]) == 29
    assert len(by["/tf/camera_left"]) == 1  # the calibration did not change
