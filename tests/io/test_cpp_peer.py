"""Interoperability with the reference C++ library (Debian libopenigtlink-dev 1.11, header version 1)
through the tiny peer of tests/io/peer/igtl_peer.cxx, built by .ci/install-openigtlink.sh: every type both ways,
SENSOR (units packed by the library's C API) and NDARRAY (sawOpenIGTLink's CRTK joint state) included."""

import os
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from trocar.io.igtl import (
    CrtkCodec,
    CrtkDevices,
    IgtlClient,
    IgtlServer,
    Image,
    Message,
    NDArray,
    PointItem,
    Points,
    PolyData,
    Position,
    Sensor,
    Status,
    String,
    Transform,
    Unit,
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
        while len(got) < 61:
            r = cli.get(5.0)
            assert r is not None, f"received {[m.type for m in got]}"
            got.append(r.message)
        cli.close()
        assert proc.wait(10) == 0
    finally:
        proc.kill()
    assert cli.stats["crc"] == 0 and cli.stats["accepted"] == 61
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
    dev = {m.device_name: m for m in got[56:]}
    cf, jf = dev["arm/measured_cf"].content, dev["haptic/servo_jf"].content
    assert isinstance(cf, Sensor) and cf.unit == Unit() and cf.status == 0
    assert cf.values.tolist() == [1.5, -2.25, 3.0, 0.125, -0.0625, 0.03125]  # float64 on the wire: exact
    assert jf.unit == Unit.parse("mN*m") and jf.unit.code == 0xB2C4110000000000  # igtl_unit_pack's code
    assert jf.values.tolist() == [12.5, -7.25, 1000.0]
    js, counts = dev["arm/measured_js"].content, dev["Counts"].content
    assert isinstance(js, NDArray) and js.scalar_type == 11 and js.array.shape == (6, 3)
    np.testing.assert_array_equal(js.array[1], [0.1, -0.2, 0.3])  # row-major, as the library's Get1DIndex
    assert counts.scalar_type == 4 and counts.array.shape == (2, 3, 4)
    np.testing.assert_array_equal(counts.array.ravel(), 100 * np.arange(24) - 1000)
    assert counts.array[1, 2, 3] == 1300  # the last index varies fastest
    # the C++ library's messages as sawOpenIGTLink's CRTK bridge sends them, read by trocar's CRTK codec
    codec = CrtkCodec(CrtkDevices.namespace("arm", ["measured_cf", "measured_js"]), joint_units=("rad", "rad", "rad"))
    w = codec.decode(dev["arm/measured_cf"], 1.0).value
    np.testing.assert_array_equal(w.force_world_n, [1.5, -2.25, 3.0])
    np.testing.assert_array_equal(w.torque_world_nm, [0.125, -0.0625, 0.03125])
    state = codec.decode(dev["arm/measured_js"], 1.0).value
    np.testing.assert_array_equal(state.position, [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(state.velocity, [0.01, 0.02, -0.03])
    assert np.isnan(state.effort).all()  # the effort flag row is 0: not measured
    arm = CrtkCodec(CrtkDevices.namespace("arm", ["servo_cv"]))
    twist = arm.decode(dev["arm/servo_cv"], 1.0).value
    assert twist.v_world_m_s.tolist() == [0.01, -0.005, 0.0] and twist.omega_world_rad_s.tolist() == [0, 0, 0.25]
    tau = CrtkCodec(CrtkDevices.namespace("haptic", ["servo_jf"]), joint_units=("rad",) * 3)
    np.testing.assert_allclose(tau.decode(dev["haptic/servo_jf"], 1.0).value.effort, [0.0125, -0.00725, 1.0])


def test_our_server_to_cpp_client():
    srv = IgtlServer(port=0).start()
    proc = subprocess.Popen([str(PEER), "receive", "127.0.0.1", str(srv.port), "13"], stdout=subprocess.PIPE, text=True)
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
        srv.send(Message("arm/measured_cf", Sensor(np.array([1.5, -2.25, 3.0, 0.125, -1 / 3, 1e-300]))))
        srv.send(Message("haptic/servo_jf", Sensor(np.array([0.0125, -0.00725, 1.0]), Unit.parse("mN*m"), status=7)))
        arm = CrtkCodec(CrtkDevices.namespace("arm", ["measured_js"]), joint_units=("rad", "m"), header_version=1)
        srv.send(arm.measured_js([0.5, -0.25], [np.nan, 2.0], None, timestamp_s=1.7e9))
        srv.send(Message("Counts", NDArray(np.arange(6, dtype="<f4").reshape(2, 3) / 4)))  # little-endian source
        # the scenarios' messages as their codecs make them (header version 1: the library reads no other; a
        # command's body is the same, its CommandToken aside)
        haptic = CrtkCodec(CrtkDevices.namespace("haptic", ["measured_js"]), joint_units=("rad",) * 3, header_version=1)
        srv.send(haptic.measured_js([0.1, -0.2, 0.3], [1.0, 2.0, 3.0], [0.01, 0.02, -0.03], timestamp_s=1.7e9))
        cv = CrtkCodec(CrtkDevices.namespace("arm", ["servo_cv"])).servo_cv([0.01, 0, 0], [0, 0, -0.5], token="t")
        srv.send(Message(cv.device_name, cv.content, cv.timestamp_s))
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
    # SENSOR: length, the unit code as the library reads it, igtl_unit_unpack's prefix and (unit^exp) slots, values
    head, values = lines[7].split(" : ")
    assert head == "SENSOR arm/measured_cf 1 6 0000000000000000 0"
    assert [float(v) for v in values.split()] == [1.5, -2.25, 3.0, 0.125, -1 / 3, 1e-300]  # %.17g: exact
    head, values = lines[8].split(" : ")
    assert head == "SENSOR haptic/servo_jf 1 3 b2c4110000000000 11 11^1 1^1"  # milli, newton^1, metre^1
    assert [float(v) for v in values.split()] == [0.0125, -0.00725, 1.0]
    # NDARRAY: type, dim, sizes, the values row-major; the CRTK joint state's flags (NaN -> flag 0, value 0)
    head, values = lines[9].split(" : ")
    assert head == "NDARRAY arm/measured_js 1 11 2 6 2"
    rows = np.array([float(v) for v in values.split()]).reshape(6, 2)
    np.testing.assert_array_equal(rows, [[1, 1], [0.5, -0.25], [0, 1], [0, 2.0], [0, 0], [0, 0]])
    head, values = lines[10].split(" : ")
    assert head == "NDARRAY Counts 1 10 2 2 3"  # float32, converted to big-endian on the wire
    assert [float(v) for v in values.split()] == (np.arange(6) / 4).tolist()
    head, values = lines[11].split(" : ")
    assert head == "NDARRAY haptic/measured_js 1 11 2 6 3"
    rows = np.array([float(v) for v in values.split()]).reshape(6, 3)
    np.testing.assert_array_equal(rows, [[1] * 3, [0.1, -0.2, 0.3], [1] * 3, [1, 2, 3], [1] * 3, [0.01, 0.02, -0.03]])
    head, values = lines[12].split(" : ")
    assert head == "SENSOR arm/servo_cv 1 6 0000000000000000 0"
    assert [float(v) for v in values.split()] == [0.01, 0, 0, 0, 0, -0.5]


# ---------------------------------------------------------------------- the scene, as Slicer's library gets it
SHAFT = np.array([0.0, 0.6, -0.8])  # the wrist sensor's direction (unit)
GRID = (20, 20)  # the tracked surface's points (rows, cols)


def _scene_parse(out: str) -> dict:
    """The peer's summary: {device: {"type", "count", "bad", "rate_hz", "detail": [str]}} and "_first":
    [(type, device)]."""
    got: dict = {"_first": []}
    for line in out.splitlines():
        f = line.split()
        if f[0] == "FIRST":
            got["_first"].append((f[2], f[3]))
        elif f[0] == "DEVICE":
            got[f[1]] = {"type": f[2], "count": int(f[3]), "bad": int(f[4]), "rate_hz": float(f[5])}
        elif len(f) >= 2 and f[1] in got and f[0] == got[f[1]]["type"]:
            got[f[1]]["detail"] = f[2:]
    return got


def _coverage(times, rate_hz: float) -> float:
    """The fraction of the slots of ``1 / rate_hz`` between the first and the last offer that hold an offer: 1 when
    the feed kept its pace; less when a loaded machine starved it (a slot without an offer has nothing to send)."""
    k = np.floor((np.asarray(times) - times[0]) * rate_hz).astype(int)
    return len(np.unique(k)) / (k[-1] + 1)


def _feed_scene(pub, seconds: float, done=lambda: False) -> dict:
    """What trocar live offers: the tip, goal and wrist at 144 Hz (each offer a change), the tracked surface at 30 Hz,
    the wall, two targets, the state; on an absolute 144 Hz schedule. Returns the offers' and the surfaces' times."""
    G = np.stack(np.meshgrid(np.linspace(-0.02, 0.02, GRID[1]), np.linspace(-0.02, 0.02, GRID[0])), -1)
    G = np.concatenate([G, np.full((*GRID, 1), 0.05)], -1)
    from trocar.geometry import Plane

    wall = Plane.from_point_normal([0.0, 0.0, 0.044], [0.0, 0.0, 1.0])
    pub.warm_up()
    t0 = time.monotonic()
    i, surf, offers, surfaces = 0, G, [], []
    while time.monotonic() - t0 < seconds and not done():
        offers.append(time.monotonic())
        if i % 5 == 0:  # 144 / 5 = 28.8 Hz, the surface tracker's rate
            surf = G + [0.0, 0.0, 1e-3 * np.sin(0.05 * i)]
            surfaces.append(offers[-1])
        x = 0.01 * np.sin(2 * np.pi * 0.5 * i / 144.0)
        pub.publish(
            p_tip_world=[x, 0.0, 0.05],
            tip_direction=SHAFT,
            p_tip_desired_world=[x, 0.001, 0.05],
            p_wrist_world=[x, -0.18, 0.29],
            wrist_direction=SHAFT,
            wall=wall,
            surface_points_world=surf,
            surface_stride=1,
            targets_world=[[0.0, 0.0, 0.05], [0.01, 0.0, 0.05]],
            target_names=["Entry", "Goal"],
            state="ENABLED",
        )
        i += 1
        time.sleep(max(0.0, t0 + i / 144.0 - time.monotonic()))
    return {"offers": offers, "surfaces": surfaces}


def _check_scene(got: dict, cap_hz: float, surface_hz: float, fed: dict) -> None:
    """What the library decoded. The rates: the cap's within 5 % (the surface's: and >= 10 Hz) in the slots the feed
    filled (the coverage is 1 on a machine that kept the 144 Hz pace; a slot without an offer has nothing to send,
    the publisher's doing or not; printed), never above the cap."""
    names = {"TipToReference", "TipGoalToReference", "WristToReference", "WallToReference", "TrackedSurface"}
    assert names | {"Targets", "ControllerState"} <= set(got), got
    assert all(got[n]["bad"] == 0 for n in names | {"Targets", "ControllerState"}), got  # the library's CRC and body
    rates = {n: got[n]["rate_hz"] for n in names - {"WallToReference"}}
    cov, cov_s = _coverage(fed["offers"], cap_hz), _coverage(fed["surfaces"], surface_hz)
    print(
        f"\nrates received by the C++ library at a {cap_hz:g} Hz cap: {rates} "
        f"(slots fed: {cov:.3f}, surface {cov_s:.3f})"
    )
    for name in ("TipToReference", "WristToReference", "TipGoalToReference"):
        assert 0.95 * cap_hz * cov <= got[name]["rate_hz"] <= 1.05 * cap_hz, (name, rates, cov)
    assert 0.95 * surface_hz * cov_s <= got["TrackedSurface"]["rate_hz"] <= 1.05 * surface_hz, (rates, cov_s)
    assert got["TrackedSurface"]["rate_hz"] >= 10.0 * cov_s, (rates, cov_s)
    npts, npoly = int(got["TrackedSurface"]["detail"][0]), int(got["TrackedSurface"]["detail"][1])
    assert (npts, npoly) == (GRID[0] * GRID[1], 2 * (GRID[0] - 1) * (GRID[1] - 1))
    M = np.array([float(v) for v in got["WristToReference"]["detail"]]).reshape(3, 4)
    assert np.degrees(np.arccos(np.clip(M[:3, 2] @ SHAFT, -1, 1))) < 2.0, M  # the wrist's z along the shaft
    np.testing.assert_allclose(M[:3, :3].T @ M[:3, :3], np.eye(3), atol=1e-5)
    np.testing.assert_allclose(M[1:, 3], [-180.0, 290.0], atol=1e-3)  # mm
    G = np.array([float(v) for v in got["TipGoalToReference"]["detail"]]).reshape(3, 4)
    assert np.degrees(np.arccos(np.clip(G[:3, 2] @ SHAFT, -1, 1))) < 2.0, G  # the goal in the shaft's frame
    pts = got["Targets"]["detail"]
    assert pts[0] == "2" and pts[1] == "Entry" and pts[5] == "Goal"
    np.testing.assert_allclose([float(v) for v in pts[6:9]], [10.0, 0.0, 50.0], atol=1e-3)


def test_cpp_client_of_our_scene_server_gets_the_latest_scene_then_the_cap_rates():
    """The peer is Slicer connecting to `trocar live --scene-serve`: on connection it is sent every device's
    latest value, then the scene at the caps' rates (tip and wrist 60 Hz, surface 12 Hz) with the rotations."""
    from trocar.io.igtl import open_scene_publisher

    pub = open_scene_publisher(scene_serve="127.0.0.1:0")
    try:
        _feed_scene(pub, 0.2)  # before anyone connects: only the latest is kept
        proc = subprocess.Popen(
            [str(PEER), "scene-receive", "127.0.0.1", str(pub.server.port), "4"], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout.readline().startswith("CONNECTED")
        fed = _feed_scene(pub, 6.0, done=lambda: proc.poll() is not None)
        out, _ = proc.communicate(timeout=10)
    finally:
        pub.close()
    assert proc.returncode == 0, out
    got = _scene_parse(out)
    first = {dev for _, dev in got["_first"][:7]}
    assert first == {
        "TipToReference",
        "TipGoalToReference",
        "WristToReference",
        "WallToReference",
        "TrackedSurface",
        "Targets",
        "ControllerState",
    }, got["_first"]
    _check_scene(got, 60.0, 12.0, fed)


@pytest.mark.parametrize("cap_hz", [30.0, 60.0, 100.0])
def test_our_publisher_to_a_cpp_server_at_the_caps_rate(cap_hz):
    """The peer is Slicer's OpenIGTLinkIF server that `trocar live --publish` connects to; changes offered at
    144 Hz go out at the cap's rate within 5 % (30, 60, 100 Hz), the surface at its own cap."""
    from trocar.io.igtl import open_scene_publisher

    port = _free_port()
    proc = subprocess.Popen([str(PEER), "scene-listen", str(port), "4"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("LISTENING")
        pub = open_scene_publisher(f"igtl://127.0.0.1:{port}", max_rate_hz=cap_hz)
        try:
            assert pub.client.wait_connected(5.0)
            fed = _feed_scene(pub, 6.0, done=lambda: proc.poll() is not None)
            out, _ = proc.communicate(timeout=10)
        finally:
            pub.close()
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    _check_scene(_scene_parse(out), cap_hz, 12.0, fed)
