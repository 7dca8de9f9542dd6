"""IgtlScenePublisher: the rate cap on a grid of its period (fake clock), the surface's own cap, every pose
with its rotation, POLYDATA and POINT, the server mode (latest state to a client that connects), the client's
reconnection, the default ports and the errors that name the option."""

import collections
import socket
import time

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.geometry import Plane
from trocar.io.igtl import (
    PLUS_PORT,
    SCENE_PORT,
    SLICER_PORT,
    IgtlClient,
    IgtlScenePublisher,
    IgtlServer,
    decode,
    mesh_points,
    open_scene_publisher,
)


class FakeEndpoint:
    """An endpoint that is always connected and records ``(clock time, message)`` of every send."""

    address = "fake:0"
    _thread = None

    def __init__(self, clock):
        self.clock, self.sent = clock, []
        self.stats = collections.Counter(connected=1)
        self.connections = [object()]
        self.connected = True

    def send(self, raw, to=None):
        self.sent.append((self.clock(), decode(raw)))
        return 1

    def close(self):
        pass


def _fake(**kw):
    now = [0.0]
    ep = FakeEndpoint(lambda: now[0])
    pub = IgtlScenePublisher(client=ep, clock=lambda: now[0], thread=False, **kw)
    return pub, ep, now


def _wait(cond, timeout=3.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.002)
    return cond()


def _times(ep, name):
    return np.array([t for t, m in ep.sent if m.device_name == name])


def _rate(t):
    return (len(t) - 1) / (t[-1] - t[0])


@pytest.mark.parametrize("cap_hz", [30.0, 60.0, 100.0])
def test_a_cap_gives_its_rate_when_changes_arrive_faster(cap_hz):
    """Changes offered at 144 Hz for 20 s (a jittered fake clock): the mean send rate is the cap's within 5 %
    (the grid), not the first offer after each period (48 Hz for a 60 Hz cap)."""
    pub, ep, now = _fake(max_rate_hz=cap_hz)
    rng = np.random.default_rng(1)
    n = int(20 * 144)
    for i in range(n):
        now[0] = i / 144.0 + rng.uniform(0, 2e-3)  # offers late by up to 2 ms
        pub.publish(p_tip_world=[0.01 + 1e-5 * i, 0.0, 0.0], tip_direction=[0, 0, 1])
    t = _times(ep, "TipToReference")
    assert _rate(t) == pytest.approx(cap_hz, rel=0.05)
    assert len(t) == pytest.approx(20 * cap_hz, rel=0.05)
    # at most one send per slot, one missed slot caught up: any window of k periods holds at most k + 2 sends
    k = 10
    assert np.all(t[k + 2 :] - t[: -(k + 2)] >= k / cap_hz - 1e-9)


def test_the_surface_has_its_own_cap_beside_the_poses():
    pub, ep, now = _fake(max_rate_hz=60.0, surface_rate_hz=12.0)
    G = np.stack(np.meshgrid(np.linspace(0, 0.04, 9), np.linspace(0, 0.03, 7)), -1)
    G = np.concatenate([G, np.full((7, 9, 1), 0.05)], -1)
    surf = G
    for i in range(144 * 10):
        now[0] = i / 144.0
        if i % 5 == 0:  # a new surface at 28.8 Hz, the same array object between (the live loop's patch)
            surf = G + [0, 0, 1e-4 * i]
        pub.publish(p_tip_world=[1e-5 * i, 0, 0], surface_points_world=surf, surface_stride=1)
    assert _rate(_times(ep, "TrackedSurface")) == pytest.approx(12.0, rel=0.05)
    assert _rate(_times(ep, "TipToReference")) == pytest.approx(60.0, rel=0.05)
    poly = [m for _, m in ep.sent if m.device_name == "TrackedSurface"][-1].content
    assert poly.points.shape == (63, 3) and poly.triangles.shape == (2 * 6 * 8, 3)
    assert pub.summary()["sent_per_device"]["TrackedSurface"] == len(_times(ep, "TrackedSurface"))


def test_a_stalled_tick_is_caught_up_and_a_quiet_spell_restarts_the_grid():
    pub, ep, now = _fake(max_rate_hz=100.0)
    offers = [0.0, 0.005, 0.012, 0.025, 0.027, 0.031, 0.2, 0.203, 0.2105]
    for i, t in enumerate(offers):  # slots 0, 10, 20, 30 ms ...; the offer at 25 ms is 15 ms late for the 10 ms slot
        now[0] = t
        pub.publish(state=f"S{i}")
    # 0: sent; 5: held; 12: slot 10 open; 25: slot 20 open (5 ms late); 27: held for 30; 31: slot 30 open;
    # 200: the grid restarted (slots 40 .. 190 unused): sent; 203: held for 210; 210.5: sent
    np.testing.assert_allclose(_times(ep, "ControllerState"), [0.0, 0.012, 0.025, 0.031, 0.2, 0.2105])
    pub2, ep2, now2 = _fake(max_rate_hz=100.0)
    for i, t in enumerate([0.0, 0.004, 0.025, 0.026, 0.028, 0.031]):  # slot 10 missed by a stall, caught up at 25
        now2[0] = t
        pub2.publish(state=f"S{i}")
    # 25: slot 10 (caught up); 26: slot 20; 28: held for slot 30; 31: slot 30
    np.testing.assert_allclose(_times(ep2, "ControllerState"), [0.0, 0.025, 0.026, 0.031])
    assert [m.content.text for _, m in ep2.sent] == ["S0", "S2", "S3", "S5"]


def test_send_on_change_and_no_burst_after_a_quiet_spell():
    pub, ep, now = _fake(max_rate_hz=50.0)
    assert pub.publish(state="ENABLED") == 1
    for _ in range(100):  # unchanged: nothing more
        now[0] += 0.007
        assert pub.publish(state="ENABLED") == 0
    assert len(ep.sent) == 1 and pub.skipped_unchanged == 100
    now[0] += 5.0
    assert pub.publish(state="HOLD") == 1  # after a quiet spell: at once
    now[0] += 0.007
    assert pub.publish(state="FAULT") == 0  # but the next within the period waits
    now[0] += 0.007
    assert pub.publish(state="HOLD") == 0  # back to what was sent: nothing held
    now[0] += 0.05
    assert pub.flush() == 0
    assert [m.content.text for _, m in ep.sent] == ["ENABLED", "HOLD"]


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_every_pose_has_its_rotation():
    R_ref = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    T_ref = np.eye(4)
    T_ref[:3, :3], T_ref[:3, 3] = R_ref, [0.1, 0, 0]
    pub, ep, now = _fake(T_reference_world=T_ref)
    shaft = np.array([0.0, 0.6, -0.8])
    tip_dir = np.array([0.0, 0.0, -1.0])
    pub.publish(
        p_tip_world=[0.01, 0.02, 0.03],
        tip_direction=tip_dir,
        p_tip_desired_world=[0.0, 0.0, 0.04],
        p_wrist_world=[0.0, 0.0, 0.3],
        wrist_direction=shaft,
        wall=Plane.from_point_normal([0.0, 0.0, 0.05], [0.0, 0.0, 1.0]),
    )
    got = {m.device_name: m.content.matrix for _, m in ep.sent}
    for name, d in [
        ("WristToReference", shaft),
        ("TipGoalToReference", shaft),  # the goal in the controller's frame: along the shaft
        ("TipToReference", tip_dir),
        ("WallToReference", [0, 0, 1.0]),
    ]:
        M = got[name]
        assert _angle_deg(M[:3, 2], R_ref @ d) < 2.0, name
        np.testing.assert_allclose(M[:3, :3].T @ M[:3, :3], np.eye(3), atol=1e-6)
    np.testing.assert_allclose(got["WristToReference"][:3, 3], (R_ref @ [0, 0, 0.3] + [0.1, 0, 0]) * 1e3, atol=1e-3)
    # an invalid sample (no direction, or NaN) keeps the last direction: no flip to identity
    now[0] += 1.0
    ep.sent.clear()
    pub.publish(p_wrist_world=[0.0, 0.0, 0.31], wrist_direction=[np.nan] * 3, p_tip_desired_world=[0, 0, 0.041])
    got = {m.device_name: m.content.matrix for _, m in ep.sent}
    assert _angle_deg(got["WristToReference"][:3, 2], R_ref @ shaft) < 1e-3
    assert _angle_deg(got["TipGoalToReference"][:3, 2], R_ref @ shaft) < 1e-3
    # a full rotation is taken as given; a goal direction of its own wins over the shaft's
    now[0] += 1.0
    ep.sent.clear()
    Rz = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    pub.publish(p_tip_world=[0, 0, 0], R_tip_world=Rz, p_tip_desired_world=[0, 0, 0.05], desired_direction=[1, 0, 0])
    got = {m.device_name: m.content.matrix for _, m in ep.sent}
    np.testing.assert_allclose(got["TipToReference"][:3, :3], R_ref @ Rz, atol=1e-6)
    assert _angle_deg(got["TipGoalToReference"][:3, 2], R_ref @ [1, 0, 0]) < 1e-3


def test_targets_and_a_scattered_patch():
    pub, ep, now = _fake()
    rng = np.random.default_rng(0)
    patch = np.c_[rng.uniform(0, 0.01, (25, 2)), np.full(25, 0.05)]
    patch[3] = np.nan
    pub.publish(surface_points_world=patch, targets_world=[[0, 0, 0.05], [0.01, 0, 0.05]], target_names=["A", "B"])
    by = {m.device_name: m.content for _, m in ep.sent}
    assert by["TrackedSurface"].points.shape == (24, 3) and len(by["TrackedSurface"].triangles) >= 24
    assert [(p.name, p.group) for p in by["Targets"].items] == [("A", "Targets"), ("B", "Targets")]
    np.testing.assert_allclose(by["Targets"].items[1].position, [10, 0, 50], atol=1e-4)
    now[0] += 1.0
    assert pub.publish(surface_points_world=np.zeros((0, 3))) == 0  # no patch yet: the last surface stays
    V, tri = mesh_points(np.zeros((2, 3)))
    assert V.shape == (2, 3) and tri.shape == (0, 3)
    with pytest.raises(ValidationError, match="target_names"):
        pub.publish(targets_world=[[0, 0, 0]], target_names=["A", "B"])
    with pytest.raises(ValidationError, match="surface_points_world"):
        pub.publish(surface_points_world=np.zeros((4, 2)))
    with pytest.raises(ValidationError, match="wrist_direction"):
        pub.publish(p_wrist_world=[0, 0, 0], wrist_direction=[0, 0, 2])


def test_addresses_default_ports_and_errors():
    assert (PLUS_PORT, SLICER_PORT, SCENE_PORT) == (18944, 18945, 18946)
    assert open_scene_publisher(None, None) is None
    pub = open_scene_publisher("igtl://127.0.0.1", timer=False)
    assert (pub.client.port, pub.server) == (SLICER_PORT, None) and pub.addresses == ["igtl://127.0.0.1:18945"]
    pub.close()
    with pytest.raises(ValidationError, match="--publish igtl://HOST"):
        open_scene_publisher("slicer:18945")
    with pytest.raises(ValidationError, match="--scene-serve"):
        open_scene_publisher(scene_serve="127.0.0.1:99999")
    with pytest.raises(ValidationError, match="surface_rate_hz"):
        IgtlScenePublisher(serve=0, surface_rate_hz=0)
    with pytest.raises(ValidationError, match="neither"):
        IgtlScenePublisher()
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    with pytest.raises(ValidationError, match="--scene-serve 127.0.0.1:"):
        open_scene_publisher(scene_serve=taken.getsockname()[1])
    taken.close()


def test_server_mode_gives_every_client_the_latest_scene_when_it_connects():
    pub = open_scene_publisher(scene_serve="127.0.0.1:0", max_rate_hz=1000.0)
    port = pub.server.port
    assert pub.addresses == [f"serving 127.0.0.1:{port}"]
    pub.publish(p_tip_world=[0.01, 0, 0], p_wrist_world=[0, 0, 0.3], wrist_direction=[0, 0, 1], state="HOLD")
    pub.publish(p_tip_world=[0.02, 0, 0])
    assert pub.sent == 0  # nobody there yet; the latest is kept
    clients = [IgtlClient("127.0.0.1", port).start() for _ in range(2)]
    try:
        for cli in clients:
            assert _wait(lambda c=cli: c.stats["accepted"] >= 3)
            got = {r.message.device_name: r.message.content for r in cli.drain()}
            assert set(got) == {"TipToReference", "WristToReference", "ControllerState"}
            np.testing.assert_allclose(got["TipToReference"].matrix[:3, 3], [20, 0, 0], atol=1e-4)
        assert _wait(lambda: pub.peers == 2)
        time.sleep(0.01)
        assert pub.publish(p_tip_world=[0.03, 0, 0]) == 1
        for cli in clients:
            r = cli.get(2.0)
            np.testing.assert_allclose(r.message.content.matrix[:3, 3], [30, 0, 0], atol=1e-4)
        assert pub.greeted == 6
    finally:
        for cli in clients:
            cli.close()
        pub.close()


def test_a_client_that_connects_while_a_change_is_held_is_greeted_with_the_change():
    """The greeting is the latest value, a change held by the rate cap included (not only the last one sent):
    without the timer and at 1 Hz, the second publish is held for a second; a client connecting in that second
    gets it (this failed before: the greeting sent the first value)."""
    pub = open_scene_publisher(scene_serve="127.0.0.1:0", max_rate_hz=1.0, timer=False)
    cli = None
    try:
        pub.publish(p_tip_world=[0.01, 0, 0], p_wrist_world=[0, 0, 0.3], wrist_direction=[0, 0, 1], state="HOLD")
        pub.publish(p_tip_world=[0.02, 0, 0])  # within the 1 s slot: held
        cli = IgtlClient("127.0.0.1", pub.server.port).start()
        assert _wait(lambda: cli.stats["accepted"] >= 3)
        got = {r.message.device_name: r.message.content for r in cli.drain()}
        np.testing.assert_allclose(got["TipToReference"].matrix[:3, 3], [20, 0, 0], atol=1e-4)
    finally:
        if cli is not None:
            cli.close()
        pub.close()


def test_client_mode_resends_the_latest_scene_after_a_reconnection_and_the_timer_sends_a_held_change():
    srv = IgtlServer(port=0).start()
    pub = IgtlScenePublisher(f"igtl://127.0.0.1:{srv.port}", max_rate_hz=5.0)
    try:
        assert _wait(lambda: pub.client.connected and srv.connected)
        pub.publish(p_tip_world=[0.01, 0, 0], state="ENABLED")
        assert _wait(lambda: srv.stats["accepted"] == 2)
        pub.publish(state="HOLD")  # within the 0.2 s period: held, then sent by the timer (no publish comes)
        assert _wait(lambda: srv.stats["accepted"] == 3)
        assert srv.drain()[-1].message.content.text == "HOLD"
        for conn in srv.connections:  # Slicer restarted: the publisher's client reconnects
            srv.disconnect(conn)
        assert _wait(lambda: pub.client.stats["connected"] == 2 and pub.client.connected)
        pub.flush()
        assert _wait(lambda: srv.stats["accepted"] >= 5)
        got = {r.message.device_name: r.message.content for r in srv.drain()}
        assert got["ControllerState"].text == "HOLD" and "TipToReference" in got
    finally:
        pub.close()
        srv.close()
