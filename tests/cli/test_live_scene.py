"""The whole scene from a live run to 3D Slicer's connector library: ``trocar live --wall tracked --scene-serve``
against ``trocar bench-sim --surface breathing``, received by the reference C++ OpenIGTLink library (the peer of
``tests/io/test_cpp_peer.py``, built by ``.ci/install-openigtlink.sh``) as Slicer's OpenIGTLinkIF would as a
client."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from tests.cli.test_live import Proc, _bench_sim, _free_port
from tests.io.test_cpp_peer import PEER, _scene_parse

pytestmark = pytest.mark.skipif(
    not PEER.exists(), reason=f"C++ OpenIGTLink peer not built ({PEER}): run .ci/install-openigtlink.sh"
)


def test_a_tracked_wall_run_sends_slicer_the_surface_the_wrist_with_its_rotation_and_the_tip_at_the_cap(
    tmp_path, procs
):
    from trocar.io.igtl import IgtlClient

    bench, port = _bench_sim("--surface", "breathing")
    procs.append(bench)
    scene_port = _free_port()
    live = Proc(
        "live",
        "--tracker",
        f"igtl://127.0.0.1:{port}",
        "--wall",
        "tracked",
        "--duration",
        "12",
        "--scene-serve",
        str(scene_port),
        "--out",
        str(tmp_path / "run"),
        "--tracker-timeout",
        "0.5",
        "--robot-timeout",
        "0.5",
    )
    procs.append(live)
    assert live.wait_err("live: running", timeout_s=90), "".join(live.err_lines)
    sensor = IgtlClient("127.0.0.1", port).start()  # the wrist sensor's direction, read beside the scene
    try:
        peer = subprocess.run(
            [str(PEER), "scene-receive", "127.0.0.1", str(scene_port), "4"], capture_output=True, text=True, timeout=30
        )
        recs = [r for r in sensor.drain() if r.message.device_name == "WristSensorToTracker"]
    finally:
        sensor.close()
    assert peer.returncode == 0, peer.stdout + peer.stderr
    got = _scene_parse(peer.stdout)
    print(peer.stdout)
    for name in ("TipToReference", "TipGoalToReference", "WristToReference", "WallToReference", "TrackedSurface"):
        assert name in got and got[name]["bad"] == 0, (name, got)
    # the tracked surface as POLYDATA at 10 Hz or more (the cap is 12 Hz; the surface tracker runs at 30 Hz)
    assert got["TrackedSurface"]["rate_hz"] >= 10.0 and int(got["TrackedSurface"]["detail"][0]) >= 16, got
    # the tip at the cap's rate (60 Hz, offered at the tracker's 144 Hz), never above it
    assert 0.9 * 60.0 <= got["TipToReference"]["rate_hz"] <= 1.05 * 60.0, got["TipToReference"]
    # the wrist with its rotation: z along the shaft the wrist sensor measures (within 2 deg; the rod's wrist
    # tangent changes slowly, and the peer's last matrix is within a few ticks of the sensor's last sample)
    M = np.array([float(v) for v in got["WristToReference"]["detail"]]).reshape(3, 4)
    assert recs, "no WristSensorToTracker read"
    z_sensor = np.asarray(recs[-1].message.content.matrix, dtype=float)[:3, 2]
    angle = np.degrees(np.arccos(np.clip(M[:3, 2] @ z_sensor / np.linalg.norm(z_sensor), -1, 1)))
    assert angle < 2.0, (angle, M[:3, 2], z_sensor)
    code, stdout, stderr = live.finish(timeout_s=60)
    assert code == 0, stdout + stderr
