"""``--foxglove``: a live ``trocar bench-sim`` (and ``trocar live``) process read by an independent client of the
Foxglove WebSocket protocol (``tests/io/foxglove_ws_client.py``, on ``websockets``, not foxglove-sdk's client).

The client subscribes and decodes the tip, wall and surface channels while the process runs; the surface mesh is
checked against the true breathing surface at each message's log time (the bench's clock), the capabilities
against a read-only server's. Loopback only; every wait is bounded.
"""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")
pytest.importorskip("websockets", reason="websockets not installed (pip install 'trocar[test]')")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))  # the client (--import-mode=importlib)
from foxglove_ws_client import FoxgloveClient  # noqa: E402

from trocar.bench import bench_sim_config  # noqa: E402
from trocar.sim.flexion.plant import BenchGeometry  # noqa: E402

FORBIDDEN_CAPABILITIES = {"clientPublish", "parameters", "parametersSubscribe", "services"}


def _start_bench_sim(*args) -> tuple[subprocess.Popen, int, int]:
    """``trocar bench-sim --serve 0 --foxglove 0 ...``; its OpenIGTLink and Foxglove ports from stdout."""
    cmd = [sys.executable, "-m", "trocar", "bench-sim", "--serve", "0", "--foxglove", "0", "--no-rt", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ports = {}
    for _ in range(2):
        line = proc.stdout.readline()
        m = re.search(r"(serving on |foxglove view on ws://)[\d.]+:(\d+)", line)
        if m is None:
            proc.kill()
            out, err = proc.communicate(timeout=30)
            raise AssertionError(f"bench-sim did not start: {line!r} {out!r} {err!r}")
        ports[m.group(1)] = int(m.group(2))
    return proc, ports["serving on "], ports["foxglove view on ws://"]


def _stop(proc: subprocess.Popen) -> tuple[int, str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, out, err


def _read_only(client: FoxgloveClient) -> None:
    caps = set(client.server_info["capabilities"])
    assert not caps & FORBIDDEN_CAPABILITIES, caps


def test_bench_sim_serves_its_truth_and_the_true_surface_to_an_independent_client():
    from trocar.sim.image_guided.scene import BreathingSurface

    proc, _, fg_port = _start_bench_sim("--surface", "breathing", "--duration", "60")
    try:
        with FoxgloveClient("127.0.0.1", fg_port) as client:
            topics = ["/tf/tip", "/tf/tip_measured", "/scene/wall", "/scene/wall_true", "/scene/surface"]
            topics += ["/camera/left/image", "/tf/camera_left", "/tf/port"]
            client.pump(lambda c: set(topics) <= set(c.topics), 20.0)
            assert client.subscribe(topics) == sorted(topics)
            _read_only(client)
            want = {"/tf/tip": 144, "/scene/wall": 1, "/scene/wall_true": 10, "/scene/surface": 10}
            assert client.collect({**want, "/camera/left/image": 5, "/tf/camera_left": 1}, 30.0), {
                t: len(v) for t, v in client.messages.items()
            }
    finally:
        rc, out, err = _stop(proc)
    assert rc in (0, 143), err
    cfg = bench_sim_config("realistic")
    geo = BenchGeometry.from_config(cfg)
    surf = BreathingSurface.for_bench(geo, "breathing")
    for log_ns, msg in client.messages["/scene/surface"]:  # the mesh lies on the true surface at its log time
        pts = np.array([[p.x, p.y, p.z] for p in msg.entities[0].triangles[0].points])
        assert len(pts) == 6 * 8 * 8
        depth = [surf.depth(log_ns * 1e-9, p) for p in pts]
        np.testing.assert_allclose(depth, 0.0, atol=1e-9)
    tips = np.array([[m.translation.x, m.translation.y, m.translation.z] for _, m in client.messages["/tf/tip"]])
    assert np.isfinite(tips).all() and np.linalg.norm(tips - geo.surface_center, axis=1).max() < 0.05
    p_wall = client.messages["/scene/wall"][0][1].entities[0].cubes[0].pose.position
    np.testing.assert_allclose(
        [p_wall.x, p_wall.y, p_wall.z], geo.surface_center - cfg.wall_depth_m * geo.normal_out, atol=1e-12
    )
    true_walls = {round(m.entities[0].cubes[0].pose.position.z, 9) for _, m in client.messages["/scene/wall_true"]}
    assert len(true_walls) > 1  # the true wall breathes
    img = client.messages["/camera/left/image"][0][1]
    assert (img.width, img.height, img.encoding) == (160, 120, "mono8") and len(img.data) == 160 * 120
    assert "foxglove 127.0.0.1:" in out and "items served" in out


def test_bench_sim_static_surface_serves_no_camera_and_a_fixed_true_wall():
    proc, _, fg_port = _start_bench_sim("--duration", "60")
    try:
        with FoxgloveClient("127.0.0.1", fg_port) as client:
            client.pump(lambda c: {"/tf/tip", "/scene/wall_true"} <= set(c.topics), 20.0)
            client.subscribe(["/tf/tip", "/scene/wall", "/scene/wall_true", "/state"])
            _read_only(client)
            assert client.collect({"/tf/tip": 72, "/scene/wall_true": 1, "/state": 72}, 30.0)
            assert not {"/scene/surface", "/camera/left/image"} & set(client.topics)
    finally:
        _stop(proc)
    walls = {
        (p.x, p.y, p.z) for p in (m.entities[0].cubes[0].pose.position for _, m in client.messages["/scene/wall_true"])
    }
    assert len(walls) == 1  # the nominal wall: logged once (and again to a late subscriber), it never changes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _live_has_foxglove() -> bool:
    out = subprocess.run(
        [sys.executable, "-m", "trocar", "live", "--help"], capture_output=True, text=True, timeout=60
    ).stdout
    return "--foxglove" in out


@pytest.mark.parametrize("wall", ["known", "tracked"])
def test_live_serves_the_tip_wall_and_surface_to_an_independent_client(wall, tmp_path):
    if not _live_has_foxglove():
        pytest.skip("trocar live has no --foxglove option yet")
    port = _free_port()
    extra = ["--surface", "breathing", "--wall", "tracked"] if wall == "tracked" else []
    cmd = [sys.executable, "-m", "trocar", "live", "--bench-sim", *extra, "--duration", "25", "--no-rt"]
    cmd += ["--foxglove", f"127.0.0.1:{port}", "--out", str(tmp_path / "run"), "--mcap"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        client = None
        deadline = time.monotonic() + 90.0
        while client is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                client = FoxgloveClient("127.0.0.1", port, timeout_s=2.0)
            except OSError:
                time.sleep(0.2)
        assert client is not None, "trocar live's Foxglove view did not appear"
        with client:
            topics = ["/tf/tip", "/tf/tip_measured", "/scene/wall", "/state"]
            topics += ["/scene/surface"] if wall == "tracked" else []
            client.pump(lambda c: set(topics) <= set(c.topics), 60.0)
            assert client.subscribe(topics) == sorted(topics)
            _read_only(client)
            want = {"/tf/tip_measured": 72, "/scene/wall": 1, "/state": 72}
            want.update({"/scene/surface": 5, "/scene/wall": 5} if wall == "tracked" else {})
            assert client.collect(want, 60.0), {t: len(v) for t, v in client.messages.items()}
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    tips = [m for _, m in client.messages["/tf/tip_measured"]]
    assert all(m.child_frame_id == "tip_measured" for m in tips)
    assert np.isfinite([m.translation.z for m in tips]).all()
    state = client.messages["/state"][-1][1]
    assert "latency_ms" in state and "safety_state" in state
    if wall == "tracked":
        mesh = client.messages["/scene/surface"][-1][1].entities[0].triangles[0].points
        assert len(mesh) >= 6 and np.isfinite([p.z for p in mesh]).all()
    # the run's MCAP (the view's file sink): every channel the client was offered, and the 3-D panel's
    from trocar.io.mcap import SCHEMAS, decode, read_mcap

    c = read_mcap(tmp_path / "run" / "mcap" / "live.mcap")
    by = c.by_topic()
    assert c.complete and set(c.channels) <= set(SCHEMAS) and set(client.topics) <= set(c.channels)
    assert {"/tf/tip_measured", "/scene/wall", "/scene/rod", "/scene/static", "/state", "/events"} <= set(by)
    if wall == "tracked":
        assert {"/scene/surface", "/camera/left/image", "/camera/right/calibration", "/tf/camera_left"} <= set(by)
        # the tracked wall moves: logged when it changes (at most 30 Hz), at several places over the run
        walls = {round(m.entities[0].cubes[0].pose.position.z, 9) for m in (decode(x, c) for x in by["/scene/wall"])}
        assert len(walls) >= 3, walls
