"""MCAP sink: the per-tick cost of logging a loop to MCAP, beside the loop's budget.

Run: ``.venv/bin/python -m pytest benchmarks/bench_mcap.py -q -s`` (needs ``trocar[mcap]``).

- One pose message (``foxglove.FrameTransform`` on ``/tf/tip``, built and logged by
  :class:`trocar.io.mcap.McapSink`'s path) beside a reference: the same pose JSON-encoded and written with the
  pure-Python ``mcap`` writer. Target: <= 10 us per pose message.
- One whole tick of a flexion-like row (4 pose frames, the rod scene, the ``/state`` JSON, the event columns)
  with :meth:`McapSink.tick`: per tick and per pose message, beside the budget of a 1 kHz loop (1000 us) and
  of the benches' 144 Hz outer loop (6944 us).
- The same tick with the scene decimated to 60 Hz (``scene_period_s=1/60``: poses and ``/state`` every tick),
  what a 1 kHz loop attaches.
- A 1 kHz paced loop for ``TROCAR_MCAP_BENCH_S`` seconds (default 2) with the sink attached (scene at 60 Hz) and 30 Hz
  160 x 120 RGB frames handed to :meth:`McapSink.image` (encoded on the sink's writer thread), beside the same
  loop without the sink: lateness of the tick starts (median, p99) and the time spent in the sink per tick.
  Printed, not asserted (timing depends on the machine's load).
- Size per minute of the studies' trials (a 60 s flexion trial, a 20 s image-guided trial on the tracked
  breathing surface with and without its endoscope frames): Parquet trace and MCAP with zstd / lz4 / no
  compression (``docs/viewing.md``). About a minute.
"""

from __future__ import annotations

import io
import json
import os
import time

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")
pytest.importorskip("mcap", reason="mcap not installed (pip install 'trocar[mcap]')")

from trocar.io.mcap import McapSink

DURATION_S = float(os.environ.get("TROCAR_MCAP_BENCH_S", "2"))
BUDGET_1KHZ_US = 1000.0
BUDGET_144HZ_US = 1e6 / 144.0
TARGET_POSE_US = 10.0
COLUMNS = (
    ["t_s"]
    + [
        f"{c}_{a}"
        for c in (
            "p_tip_true_world",
            "p_tip_measured_world",
            "p_tip_desired_world",
            "p_master_world",
            "p_wall_world",
            "n_wall_world",
        )
        for a in "xyz"
    ]
    + ["depth_beyond_wall_m", "tip_valid", "fallback", "safety_state"]
)


def _row(k: int) -> dict:
    t = k / 1000.0
    row = {
        "t_s": t,
        "depth_beyond_wall_m": -0.001 + 1e-6 * k,
        "tip_valid": True,
        "fallback": "",
        "safety_state": "ENABLED",
    }
    for i, c in enumerate(("p_tip_true_world", "p_tip_measured_world", "p_tip_desired_world", "p_master_world")):
        row.update({f"{c}_x": 0.734 + 1e-7 * k, f"{c}_y": 1e-4 * i, f"{c}_z": -0.0016})
    row.update(
        p_wall_world_x=0.746,
        p_wall_world_y=0.0,
        p_wall_world_z=0.0,
        n_wall_world_x=-1.0,
        n_wall_world_y=0.0,
        n_wall_world_z=0.0,
    )
    return row


@pytest.fixture
def sink(tmp_path):
    s = McapSink(tmp_path / "bench.mcap", {"p_port_world": [0.46, 0.0, 0.0], "wall_depth_m": 0.006}, COLUMNS)
    yield s
    s.close()


def test_one_pose_message(benchmark, ratios, sink):
    from foxglove.messages import FrameTransform, Quaternion, Timestamp, Vector3

    ch = sink._tf["tip"]
    k = [0]

    def pose():
        k[0] += 1
        ns = k[0] * 1_000_000
        ch.log(
            FrameTransform(
                timestamp=Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000),
                parent_frame_id="world",
                child_frame_id="tip",
                translation=Vector3(x=0.734, y=1e-4, z=-0.0016),
                rotation=Quaternion(w=1.0),
            ),
            log_time=ns,
        )

    benchmark.pedantic(pose, rounds=20000, iterations=1, warmup_rounds=200)
    median, p99 = ratios.record("MCAP: one pose message", "ours", benchmark)
    print(
        f"\none pose message (foxglove-sdk FrameTransform): median {1e6 * median:.2f} us, p99 {1e6 * p99:.2f} us; target <= {TARGET_POSE_US:g} us"
    )


def test_one_pose_message_reference_mcap_json(benchmark, ratios):
    from mcap.writer import CompressionType, Writer

    w = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
    w.start()
    sid = w.register_schema("foxglove.FrameTransform", "jsonschema", b"{}")
    cid = w.register_channel("/tf/tip", "json", sid)
    k = [0]

    def pose():
        k[0] += 1
        ns = k[0] * 1_000_000
        msg = {
            "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "parent_frame_id": "world",
            "child_frame_id": "tip",
            "translation": {"x": 0.734, "y": 1e-4, "z": -0.0016},
            "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        }
        w.add_message(cid, ns, json.dumps(msg).encode(), ns)

    benchmark.pedantic(pose, rounds=20000, iterations=1, warmup_rounds=200)
    ratios.record("MCAP: one pose message", "reference", benchmark)
    w.finish()


def test_one_tick_of_a_flexion_row(benchmark, ratios, sink):
    rows = [_row(k) for k in range(25000)]
    it = iter(rows)

    benchmark.pedantic(lambda: sink.tick(next(it)), rounds=20000, iterations=1, warmup_rounds=100)
    median, p99 = ratios.record("MCAP: one tick (4 poses, rod scene, state, events)", "ours", benchmark)
    n_pose = len(sink.frames)
    print(
        f"\none tick: median {1e6 * median:.1f} us, p99 {1e6 * p99:.1f} us = {1e6 * median / n_pose:.1f} us per pose message "
        f"({n_pose} poses + rod scene + state + events); budget {BUDGET_1KHZ_US:g} us at 1 kHz ({100 * median * 1e6 / BUDGET_1KHZ_US:.1f} %), "
        f"{BUDGET_144HZ_US:.0f} us at 144 Hz ({100 * median * 1e6 / BUDGET_144HZ_US:.1f} %)"
    )


def test_one_tick_with_the_scene_at_60hz(benchmark, ratios, tmp_path):
    rows = [_row(k) for k in range(25000)]
    it = iter(rows)
    with McapSink(
        tmp_path / "d.mcap", {"p_port_world": [0.46, 0.0, 0.0], "wall_depth_m": 0.006}, COLUMNS, scene_period_s=1 / 60
    ) as s:
        benchmark.pedantic(lambda: s.tick(next(it)), rounds=20000, iterations=1, warmup_rounds=100)
        median, p99 = ratios.record("MCAP: one tick, scene at 60 Hz (1 kHz loop)", "ours", benchmark)
        n_pose = len(s.frames)
    print(
        f"\none tick, scene at 60 Hz: median {1e6 * median:.1f} us, p99 {1e6 * p99:.1f} us = {1e6 * median / n_pose:.1f} us per pose message; "
        f"budget {BUDGET_1KHZ_US:g} us at 1 kHz ({100 * median * 1e6 / BUDGET_1KHZ_US:.1f} %)"
    )


def _paced_loop(duration_s: float, rate_hz: float, work) -> tuple[np.ndarray, np.ndarray]:
    """Sleep-then-spin loop; returns the lateness of each tick start and the time spent in ``work`` (s)."""
    period = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    late, spent = np.empty(n), np.empty(n)
    t0 = time.perf_counter()
    for k in range(n):
        due = t0 + k * period
        while True:
            now = time.perf_counter()
            if now >= due:
                break
            if due - now > 3e-4:
                time.sleep(due - now - 3e-4)
        late[k] = now - due
        a = time.perf_counter()
        work(k)
        spent[k] = time.perf_counter() - a
    return late, spent


def test_a_1khz_loop_with_the_sink_attached(tmp_path):
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    rows = [_row(k) for k in range(int(DURATION_S * 1000) + 1)]
    late0, _ = _paced_loop(DURATION_S, 1000.0, lambda k: None)
    with McapSink(
        tmp_path / "loop.mcap",
        {"p_port_world": [0.46, 0.0, 0.0], "wall_depth_m": 0.006},
        COLUMNS,
        scene_period_s=1 / 60,
    ) as s:

        def work(k):
            s.tick(rows[k])
            if k % 33 == 0:
                s.image(rows[k]["t_s"], "left", frame, K=K)

        late1, spent = _paced_loop(DURATION_S, 1000.0, work)
    size = (tmp_path / "loop.mcap").stat().st_size
    q = lambda x: f"median {1e6 * np.median(x):.0f} us, p99 {1e6 * np.percentile(x, 99):.0f} us"
    print(
        f"\n1 kHz loop, {DURATION_S:g} s: lateness without sink {q(late0)}; with sink + 30 Hz images {q(late1)}; "
        f"time in the sink per tick {q(spent)} (budget {BUDGET_1KHZ_US:g} us); file {size / 1e6:.2f} MB "
        f"= {size / 1e6 * 60 / DURATION_S:.0f} MB per minute (images included)"
    )


def test_size_per_minute_of_the_study_trials(tmp_path):
    from trocar.io.mcap import write_trace_mcap
    from trocar.runner import Trace, write_trace
    from trocar.studies import flexion
    from trocar.studies import image_guided as ig

    cases = [
        (
            "flexion, Flex-Track, 60 s",
            flexion,
            {**flexion.OPTIONS, "subject": 0, "controller": "flex_track", "trial_s": 60.0},
            False,
        )
    ]
    try:
        import cv2  # noqa: F401

        p = {
            **ig.OPTIONS,
            "surface": "breathing",
            "fixture": "tracked",
            "controller": "flex_fused",
            "subject": 0,
            "trial_s": 20.0,
        }
        cases += [
            ("image-guided, breathing, tracked, Flex-Fused, 20 s, ticks only", ig, p, True),
            ("the same with its endoscope frames", ig, p, False),
        ]
    except ImportError:
        print("\nimage-guided sizes skipped: opencv not installed (pip install 'trocar[vision]')")
    for name, mod, params, drop_frames in cases:
        tr = mod.STUDY.trial(params, np.random.default_rng(0), trace=True).trace
        if drop_frames:
            tr = Trace(tr.columns, tr.scene)
        per_min = 60.0 / (float(tr.columns["t_s"][-1]) + float(np.median(np.diff(tr.columns["t_s"]))))
        write_trace(tmp_path / "t.parquet", tr)
        sizes = [f"Parquet {(tmp_path / 't.parquet').stat().st_size / 1e6 * per_min:.2f} MB/min"]
        if (tmp_path / "t.frames.npz").exists():
            sizes.append(f"frames npz {(tmp_path / 't.frames.npz').stat().st_size / 1e6 * per_min:.1f} MB/min")
        for comp in ("zstd", "lz4", "none"):
            t0 = time.perf_counter()
            counts = write_trace_mcap(tmp_path / f"t.{comp}.mcap", tr, compression=comp)
            sizes.append(
                f"MCAP {comp} {(tmp_path / f't.{comp}.mcap').stat().st_size / 1e6 * per_min:.2f} MB/min ({time.perf_counter() - t0:.2f} s to write)"
            )
        print(
            f"\n{name}: {len(tr)} ticks, {sum(counts.values())} messages on {len(counts)} channels; " + "; ".join(sizes)
        )
