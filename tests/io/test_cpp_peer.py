"""Interoperability with the reference C++ library (Debian libopenigtlink-dev 1.11, header version 1)
through the tiny peer of tests/io/peer/igtl_peer.cxx, built by .ci/install-openigtlink.sh."""

import os
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from trocar.io.igtl import (
    IgtlClient,
    IgtlServer,
    Image,
    Message,
    PointItem,
    Points,
    PolyData,
    Position,
    Status,
    String,
    Transform,
)

PEER = Path(os.environ.get("TROCAR_IGTL_PEER", Path(__file__).resolve().parents[2] / ".ci" / "build" / "igtl_peer"))
pytestmark = pytest.mark.skipif(
    not os.access(PEER, os.X_OK), reason=f"C++ OpenIGTLink peer not built ({PEER}): run .ci/install-openigtlink.sh"
)


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def test_cpp_server_to_our_client():
    port = _free_port()
    proc = subprocess.Popen([str(PEER), "serve", str(port), "50", "1000"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("LISTENING")
        cli = IgtlClient("127.0.0.1", port)
        got = []
        while len(got) < 56:
            r = cli.get(5.0)
            assert r is not None, f"received {[m.type for m in got]}"
            got.append(r.message)
        cli.close()
        assert proc.wait(10) == 0
    finally:
        proc.kill()
    assert cli.stats["crc"] == 0 and cli.stats["accepted"] == 56
    tr = got[:50]
    assert [m.content.matrix[0, 3] for m in tr] == [float(i) for i in range(50)]
    np.testing.assert_allclose(tr[7].content.matrix[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert all(m.header_version == 1 and m.device_name == "NeedleToTracker" for m in tr)
    assert all(b.timestamp_s >= a.timestamp_s > 1e9 for a, b in zip(tr, tr[1:]))  # the library's wall-clock stamps
    by = {m.type: m for m in got[50:]}
    assert by["STRING"].content.text == "ENABLED"
    assert (by["STATUS"].content.code_name, by["STATUS"].content.subcode, by["STATUS"].content.text) == (
        "NOT_READY",
        -7,
        "warming up",
    )
    np.testing.assert_allclose(by["POSITION"].content.position, [1.5, -2.5, 3.5])
    np.testing.assert_allclose(by["POSITION"].content.quaternion_xyzw, [0, 0, 0.6, 0.8], atol=1e-7)
    pt = by["POINT"].content.items[0]
    assert (pt.name, pt.group, pt.rgba, pt.owner) == ("Entry", "Targets", (255, 0, 0, 255), "trocar")
    np.testing.assert_allclose(pt.position, [10, 20, 30])
    img = by["IMAGE"].content
    assert img.pixels.shape == (1, 6, 8, 1) and img.pixels[0, 5, 7, 0] == 47
    np.testing.assert_allclose(np.linalg.norm(img.ijk_to_world[:3, :3], axis=0), [0.5, 0.25, 1.0], atol=1e-6)
    pd = by["POLYDATA"].content
    np.testing.assert_array_equal(pd.triangles, [[0, 1, 2], [1, 3, 2]])
    np.testing.assert_allclose(pd.points[3], [1, 1, 0.5])


def test_our_server_to_cpp_client():
    srv = IgtlServer(port=0).start()
    proc = subprocess.Popen([str(PEER), "receive", "127.0.0.1", str(srv.port), "7"], stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 5
        while not srv.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        T = np.eye(4)
        T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
        T[:3, 3] = [12.5, -3.0, 7.0]
        srv.send(Message("TipToReference", Transform(T), 1.7e9))
        srv.send(Message("ControllerState", String("HOLD")))
        srv.send(Message("Safety", Status(18, 3, "HARDWARE_FAILURE", "servo 2")))
        srv.send(Message("Probe", Position(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.6, 0.0, 0.8]))))
        srv.send(Message("Targets", Points((PointItem("Goal", np.array([4.0, 5.0, 6.0]), "Targets"),))))
        srv.send(Message("Video", Image.from_array(np.arange(48, dtype=np.uint8).reshape(6, 8))))
        srv.send(
            Message(
                "TrackedSurface",
                PolyData.from_triangles(
                    np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0], [2, 2, 2]]), [[0, 1, 2], [1, 3, 2]]
                ),
            )
        )
        out, _ = proc.communicate(timeout=10)
    finally:
        proc.kill()
        srv.close()
    lines = out.splitlines()
    assert proc.returncode == 0, out
    assert all(line.split()[2] == "1" for line in lines), out  # the library's CRC check passed on every message
    assert lines[0].split()[:2] == ["TRANSFORM", "TipToReference"]
    np.testing.assert_allclose([float(v) for v in lines[0].split()[3:]], [12.5, -3.0, 7.0, 1.0])
    assert lines[1] == "STRING ControllerState 1 HOLD"
    assert lines[2] == "STATUS Safety 1 18 3 servo 2"
    np.testing.assert_allclose([float(v) for v in lines[3].split()[3:]], [1, 2, 3, 0, 0.6, 0, 0.8], atol=1e-4)
    assert lines[4].split()[:5] == ["POINT", "Targets", "1", "1", "Goal"]
    assert lines[5] == "IMAGE Video 1 8 6 1 47"
    assert lines[6].split()[:5] == ["POLYDATA", "TrackedSurface", "1", "4", "2"]
