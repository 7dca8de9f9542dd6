"""Tracker source (PLUS conventions: mm -> m, TransformStatus, units, clock offset) feeding the Kalman
filter like the simulated EM sensor, and the scene publisher (device names, mm, send on change, rate
cap, never blocking)."""

import time

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.geometry import Plane
from trocar.io.igtl import (
    IgtlScenePublisher,
    IgtlServer,
    IgtlTrackerSource,
    Message,
    Position,
    TrackerSample,
    Transform,
)
from trocar.io.igtl._tracker import ClockOffset, sample_status
from trocar.perception import ToolKalmanFilter


def _wait(cond, timeout=2.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.002)
    return cond()


def _T_mm(x_mm):
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [x_mm, 20.0, -30.0]
    return T


def test_status_and_units_rules():
    assert sample_status({}) == "OK" and sample_status({"TransformStatus": "MISSING"}) == "MISSING"
    assert sample_status({"TransformValid": "false"}) == "INVALID" and sample_status({"Units": "mm"}) == "OK"
    with pytest.raises(ValueError, match="Units metadata 'mm'"):
        sample_status({"Units": "m"})


def test_clock_offset_is_the_sliding_minimum():
    c = ClockOffset(window_s=1.0)
    assert c.update(10.0, 5.0) == 5.0
    assert c.update(10.1, 5.099) == pytest.approx(5.0)  # slower sample: minimum kept
    assert c.update(10.2, 5.2 + 0.0005) == pytest.approx(4.9995)
    assert c.update(11.5, 6.0) == pytest.approx(5.5)  # the old minima left the window


class _Client:
    """A stand-in client: records handed over as one batch, as a drain after a stall returns them."""

    def __init__(self, recs):
        self.recs, self.stats = list(recs), {}

    def get(self, timeout_s=0.0):
        return self.recs.pop(0) if self.recs else None

    def drain(self):
        out, self.recs = self.recs, []
        return out


def test_a_backlog_read_at_once_keeps_its_capture_times():
    """Ten samples sent 10 ms apart and read in one batch at the same instant (a backlog at connect, a stall):
    the newest travelled fastest and fixes the offset; the older ones are older by the sender's spacing, not
    stamped with their receipt time (one by one, each would be the window's minimum when stamped)."""
    from trocar.io.igtl._endpoint import Received

    t_rx_s, offset_s, latency_s = 50.0, -1.0e6, 0.002  # trocar's clock runs 10^6 s behind the sender's
    t_send = [t_rx_s - latency_s - offset_s - 0.01 * (9 - i) for i in range(10)]
    recs = [
        Received(
            Message("NeedleToTracker", Transform(_T_mm(float(i))), t, {"TransformStatus": "OK"}, 2),
            int(t_rx_s * 1e9),
            "peer",
            b"",
        )
        for i, t in enumerate(t_send)
    ]
    src = IgtlTrackerSource("igtl://127.0.0.1:1", "NeedleToTracker", client=_Client(recs))
    samples = src.poll()
    ages = [t_rx_s - s.t_s for s in samples]
    np.testing.assert_allclose(ages, [0.01 * (9 - i) for i in range(10)], atol=1e-6)
    assert src.clock.offset_s == pytest.approx(t_rx_s - t_send[-1])

    one_by_one = IgtlTrackerSource("igtl://127.0.0.1:1", "NeedleToTracker", client=_Client([]))
    stamped = [one_by_one.sample_from(r).t_s for r in recs]  # without observe_clock: the flaw it removes
    assert max(t_rx_s - t for t in stamped) < 1e-9


def test_tracker_source_plus_conventions_and_kalman_feed():
    with pytest.raises(ValidationError, match="device"):
        IgtlTrackerSource("igtl://127.0.0.1:1", "")
    srv = IgtlServer(port=0).start()
    T_world_tracker = np.eye(4)
    T_world_tracker[:3, 3] = [0.1, 0.0, 0.0]  # m
    src = IgtlTrackerSource(f"igtl://127.0.0.1:{srv.port}", "NeedleToTracker", T_world_tracker=T_world_tracker).start()
    assert _wait(lambda: srv.connected and src.client.connected)
    clock_offset = 1.0e6  # the sender's clock runs 10^6 s ahead of trocar's
    t_send0 = time.monotonic() + clock_offset
    statuses = ["OK", "OK", "MISSING", "OK"]
    for i, status in enumerate(statuses):
        srv.send(
            Message("NeedleToTracker", Transform(_T_mm(10.0 * i)), t_send0 + 0.01 * i, {"TransformStatus": status}, 2)
        )
        time.sleep(0.01)
    srv.send(Message("NeedleToTracker", Transform(_T_mm(0.0)), t_send0, {"Units": "m"}, 2))  # wrong units: rejected
    srv.send(Message("StylusToTracker", Transform(_T_mm(0.0)), t_send0))  # another device: ignored
    srv.send(Message("NeedleToTracker", Position(np.array([1.0, 2.0, 3.0])), t_send0 + 0.05))  # header v1, POSITION
    assert _wait(lambda: src.client.stats["accepted"] == 7)
    samples = src.poll()
    assert [s.valid for s in samples] == [True, True, False, True, True]
    assert samples[2].status == "MISSING" and samples[2].p_m is None
    np.testing.assert_allclose(samples[1].p_m, [0.1 + 0.010, 0.020, -0.030], atol=1e-9)  # mm -> m, then registered
    np.testing.assert_allclose(samples[1].T_world_tool[:3, :3], _T_mm(0)[:3, :3])
    np.testing.assert_allclose(samples[4].p_m, [0.101, 0.002, 0.003], atol=1e-9)
    assert src.counts["units"] == 1 and src.counts["ignored"] == 1 and src.client.stats["units"] == 1
    # capture time on trocar's clock: the sender's time plus the offset, the batch's minimum of receipt minus
    # sender time (the sample that travelled fastest), so never after receipt; judged on the samples' own
    # receipt times, not on a wall-clock bound a loaded machine can break
    offset = min(s.t_rx_s - s.t_sender_s for s in samples)
    for s in samples:
        assert s.t_s == pytest.approx(s.t_sender_s + offset, abs=1e-9) and s.t_s <= s.t_rx_s
    assert samples[1].t_s - samples[0].t_s == pytest.approx(0.01, abs=2e-3)  # the sender's spacing is kept
    kf = ToolKalmanFilter(samples[0].p_m, t0_s=samples[0].t_s - 1e-3, sigma_p0_m=0.05)
    assert src.feed(kf, R=np.eye(3) * 1e-8, samples=samples) == 4  # the invalid sample never reaches the filter
    assert kf.n_accepted.get("NeedleToTracker", 0) + kf.n_rejected.get("NeedleToTracker", 0) == 4
    src.close()
    srv.close()


def test_scene_publisher_names_units_rate_cap():
    srv = IgtlServer(port=0).start()
    now = [100.0]
    pub = IgtlScenePublisher(f"igtl://127.0.0.1:{srv.port}", max_rate_hz=20.0, clock=lambda: now[0])
    assert _wait(lambda: pub.client.connected and srv.connected)
    wall = Plane.from_point_normal([0.0, 0.0, 0.05], [0.0, 0.0, 1.0])
    G = np.stack(np.meshgrid(np.linspace(0, 0.04, 9), np.linspace(0, 0.03, 7)), -1)
    G = np.concatenate([G, np.full((7, 9, 1), 0.05)], -1)
    sent = pub.publish(
        p_tip_world=[0.01, 0.02, 0.03],
        tip_direction=[0, 0, 1],
        p_tip_desired_world=[0.0, 0.0, 0.04],
        p_wrist_world=[0.0, 0.0, 0.3],
        wrist_direction=[0.0, 0.6, 0.8],
        wall=wall,
        surface_points_world=G,
        surface_stride=2,
        targets_world=[[0.0, 0.0, 0.05]],
        state="HOLD",
        fallback="kinematics",
    )
    assert sent == 7
    assert _wait(lambda: srv.stats["accepted"] == 7)
    got = {r.message.device_name: r.message for r in srv.drain()}
    assert set(got) == {
        "TipToReference",
        "TipGoalToReference",
        "WristToReference",
        "WallToReference",
        "TrackedSurface",
        "Targets",
        "ControllerState",
    }
    np.testing.assert_allclose(got["TipToReference"].content.matrix[:3, 3], [10.0, 20.0, 30.0], atol=1e-4)  # mm
    np.testing.assert_allclose(got["WristToReference"].content.matrix[:3, 2], [0.0, 0.6, 0.8], atol=1e-6)
    np.testing.assert_allclose(got["WallToReference"].content.matrix[:3, 3], [0, 0, 50.0], atol=1e-4)
    surf = got["TrackedSurface"].content
    assert surf.points.shape == (4 * 5, 3) and surf.triangles.shape == (2 * 3 * 4, 3)
    assert got["ControllerState"].content.text == "HOLD fallback=kinematics"
    np.testing.assert_allclose(got["Targets"].content.items[0].position, [0, 0, 50.0], atol=1e-4)

    # unchanged: nothing sent; changed within the cap: held, then the newest goes out
    assert pub.publish(p_tip_world=[0.01, 0.02, 0.03], tip_direction=[0, 0, 1]) == 0
    now[0] += 0.001
    assert pub.publish(p_tip_world=[0.011, 0.02, 0.03]) == 0
    assert pub.publish(p_tip_world=[0.012, 0.02, 0.03]) == 0
    now[0] += 0.05
    assert pub.flush() == 1
    r = srv.get(1.0)
    np.testing.assert_allclose(r.message.content.matrix[:3, 3], [12.0, 20.0, 30.0], atol=1e-4)
    pub.close()
    srv.close()


def test_scene_publisher_never_blocks_on_a_stalled_peer():
    import socket

    lst = socket.socket()
    lst.bind(("127.0.0.1", 0))
    lst.listen(1)
    pub = IgtlScenePublisher(
        f"igtl://127.0.0.1:{lst.getsockname()[1]}", max_rate_hz=1e6, surface_rate_hz=1e6, out_queue=4
    )
    peer, _ = lst.accept()  # accepts and never reads
    assert _wait(lambda: pub.client.connected)
    G = np.random.default_rng(0).normal(size=(60, 60, 3))
    worst = 0.0
    for i in range(300):
        t0 = time.perf_counter()
        pub.publish(surface_points_world=G + i, surface_stride=1)
        worst = max(worst, time.perf_counter() - t0)
    assert pub.dropped > 0
    assert worst < 2.0  # a blocking send would hang here; encoding a 3600-point mesh takes milliseconds
    assert any(kind == "send_dropped" for _, kind, _ in pub.client.events)
    pub.close()
    peer.close()
    lst.close()


def test_tracker_samples_feed_the_image_guided_tip_fusion_like_the_simulated_em_sensor():
    from trocar.sim.image_guided.tips import TipFusion, TipSourceConfig

    srv = IgtlServer(port=0).start()
    src = IgtlTrackerSource(f"igtl://127.0.0.1:{srv.port}", "NeedleToTracker").start()
    assert _wait(lambda: srv.connected and src.client.connected)
    for i in range(20):
        T = np.eye(4)
        T[:3, 3] = [10.0 + 0.1 * i, 0.0, 50.0]  # mm: the tip creeps along x
        srv.send(
            Message(
                "NeedleToTracker", Transform(T), time.monotonic(), {"TransformStatus": "OK" if i != 5 else "INVALID"}, 2
            )
        )
        time.sleep(0.007)  # a 144 Hz tracker
    assert _wait(lambda: src.client.stats["accepted"] == 20)
    samples = src.poll()
    fusion = TipFusion(TipSourceConfig(vision=False, kinematics=False), samples[0].p_m, t0_s=samples[0].t_s - 1e-3)
    assert src.feed(fusion, samples=samples) == 19
    assert fusion.accepted["em"] == 19 and fusion.rejected["em"] == 0
    np.testing.assert_allclose(fusion.estimate(samples[-1].t_s), [0.0119, 0.0, 0.05], atol=3e-4)
    src.close()
    srv.close()


def test_tracker_samples_are_records_of_the_component_contract():
    from dataclasses import dataclass

    from trocar.system import DiagramBuilder, ExternalSource, LeafSystem, Record

    @dataclass(frozen=True)
    class Fused(Record):
        n_valid: int
        p_tip_world: np.ndarray

    class Reader(LeafSystem):  # event-driven: steps once per injected sample
        Inputs = TrackerSample
        Outputs = Fused

        def __init__(self):
            self.rate_hz = None
            self.reset()

        def reset(self):
            self.n = 0

        def initial_output(self):
            return Fused(0, np.full(3, np.nan))

        def step(self, t, s):
            self.n += int(s.valid)
            return Fused(self.n, s.p_m if s.valid else np.full(3, np.nan))

    b = DiagramBuilder()
    b.add("tracker", ExternalSource(TrackerSample.none("NeedleToTracker")))
    b.add("reader", Reader())
    b.connect("tracker", "reader")
    d = b.build()
    srv = IgtlServer(port=0).start()
    src = IgtlTrackerSource(f"igtl://127.0.0.1:{srv.port}", "NeedleToTracker").start()
    assert _wait(lambda: srv.connected and src.client.connected)
    for i, status in enumerate(["OK", "MISSING", "OK"]):
        srv.send(
            Message("NeedleToTracker", Transform(_T_mm(5.0 * i)), time.monotonic(), {"TransformStatus": status}, 2)
        )
        time.sleep(0.005)
    assert _wait(lambda: src.client.stats["accepted"] == 3)
    for s in src.poll():
        assert s.p_m is None or not s.p_m.flags.writeable  # frozen by Record
        d.inject("tracker", s.t_s, s)  # what a wall-clock executor does with an arriving sample
        d.step("reader", s.t_s)
    out = d.output("reader")
    assert out.n_valid == 2
    np.testing.assert_allclose(out.p_tip_world, [0.010, 0.020, -0.030], atol=1e-9)
    src.close()
    srv.close()
