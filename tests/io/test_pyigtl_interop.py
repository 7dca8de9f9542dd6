"""Interoperability with pyigtl (an independent implementation) on real loopback sockets, both
directions, header version 2 with metadata (protocol 3) and version 1."""

import signal
import socket
import time

import numpy as np
import pytest

from trocar.io.igtl import IgtlClient, IgtlServer, Image, Message, Transform

pyigtl = pytest.importorskip("pyigtl")


def _free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _pose(x):
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [x, 2.0, 3.0]
    return T


@pytest.fixture
def pyigtl_server():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    port = _free_port()
    srv = pyigtl.OpenIGTLinkServer(port=port, local_server=True)  # installs SIGINT/SIGTERM handlers
    yield srv, port
    srv.stop()
    for s, h in saved.items():
        signal.signal(s, h)


def test_pyigtl_server_to_our_client_v2_metadata(pyigtl_server):
    srv, port = pyigtl_server
    cli = IgtlClient("127.0.0.1", port).start()
    assert cli.wait_connected(3.0)
    deadline = time.monotonic() + 3
    while not srv.is_connected() and time.monotonic() < deadline:
        time.sleep(0.01)
    for i in range(20):
        m = pyigtl.TransformMessage(_pose(float(i)), timestamp=1000.0 + i, device_name="NeedleToTracker")
        m.header_version = 2
        m.metadata = {"TransformStatus": "OK" if i % 2 == 0 else "MISSING"}
        srv.send_message(m, wait=True)
    s = pyigtl.StringMessage("ENABLED", device_name="State")
    srv.send_message(s, wait=True)
    got = []
    while len(got) < 21:
        r = cli.get(2.0)
        assert r is not None, f"only {len(got)} received"
        got.append(r.message)
    tr = [m for m in got if m.type == "TRANSFORM"]
    assert [m.content.matrix[0, 3] for m in tr] == [float(i) for i in range(20)]
    assert [m.metadata["TransformStatus"] for m in tr[:3]] == ["OK", "MISSING", "OK"]
    assert tr[5].timestamp_s == pytest.approx(1005.0, abs=1e-6) and tr[0].header_version == 2
    assert got[-1].content.text == "ENABLED"
    cli.close()


def test_our_server_to_pyigtl_client_and_back():
    srv = IgtlServer(port=0).start()
    cli = pyigtl.OpenIGTLinkClient("127.0.0.1", srv.port)
    try:
        deadline = time.monotonic() + 3
        while not srv.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert srv.connected
        srv.send(Message("TipToReference", Transform(_pose(7.5)), 50.25, {"TransformStatus": "OK"}, 2))
        m = cli.wait_for_message("TipToReference", timeout=3)
        assert m is not None and m.metadata == {"TransformStatus": "OK"} and m.header_version == 2
        np.testing.assert_allclose(m.matrix, _pose(7.5), atol=1e-6)
        assert m.timestamp == pytest.approx(50.25, abs=1e-6)
        srv.send(Message("Video", Image.from_array(np.full((8, 6, 3), 200, np.uint8))))
        im = cli.wait_for_message("Video", timeout=3)
        assert im.image.shape == (1, 8, 6, 3) and int(im.image[0, 0, 0, 0]) == 200
        # and pyigtl -> our server, version 2 metadata
        back = pyigtl.StringMessage("HOLD", device_name="Cmd")
        back.header_version = 2
        back.metadata = {"Origin": "pyigtl"}
        cli.send_message(back, wait=True)
        r = srv.get(3.0)
        assert r.message.content.text == "HOLD" and r.message.metadata == {"Origin": "pyigtl"}
    finally:
        cli.stop()
        srv.close()


def test_pyigtl_has_no_sensor_or_ndarray_and_its_client_skips_ours():
    """pyigtl 0.3.4 decodes TRANSFORM, IMAGE, STRING, POINT and POSITION only: a SENSOR or an NDARRAY is read off
    the socket and dropped (``create_message`` returns None), and the stream goes on."""
    from pyigtl.messages import message_type_to_class_constructor

    from trocar.io.igtl import NDArray, Sensor, Unit

    assert not {"SENSOR", "NDARRAY"} & set(message_type_to_class_constructor)
    assert pyigtl.MessageBase.create_message("SENSOR") is None
    srv = IgtlServer(port=0).start()
    cli = pyigtl.OpenIGTLinkClient("127.0.0.1", srv.port)
    try:
        deadline = time.monotonic() + 3
        while not srv.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        srv.send(Message("arm/measured_cf", Sensor(np.array([1.0, 2, 3, 0, 0, 0]))))
        srv.send(Message("haptic/servo_jf", Sensor(np.array([0.1, 0.2]), Unit.parse("N*m")), header_version=2))
        srv.send(Message("arm/measured_js", NDArray(np.zeros((6, 3)))))
        srv.send(Message("After", Transform(_pose(1.0))))
        m = cli.wait_for_message("After", timeout=3)
        assert m is not None
        np.testing.assert_allclose(m.matrix, _pose(1.0), atol=1e-6)  # the stream stayed in step
        assert cli.get_latest_messages() == []  # the SENSORs and the NDARRAY were never kept
    finally:
        cli.stop()
        srv.close()
