"""``trocar live --wall tracked``: the stereo surface feed (IMAGE pairs or an OpenCV side-by-side camera), its
calibration, the tracked wall's conservative mode, each tip of a burst handled on its own, and end to end
against ``trocar bench-sim --surface breathing`` over loopback."""

from __future__ import annotations

import json
import sys
import time
import types

import numpy as np
import pytest

from trocar.errors import MissingExtraError, ValidationError


@pytest.fixture(scope="module")
def endoscope():
    """bench-sim's endoscope over the breathing silicone (the frames bench-sim streams), with its surface."""
    from trocar.bench import EndoscopeSystem
    from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
    from trocar.sim.image_guided.scene import BreathingSurface

    geo = BenchGeometry.from_config(BenchConfig())
    surf = BreathingSurface.for_bench(geo, "breathing")
    return EndoscopeSystem(surf, np.random.default_rng(3)), surf, geo


def _feed(endoscope):
    from trocar.bench import StereoCalibration, SurfaceFeed

    cam, _, _ = endoscope
    cam.reset()
    return SurfaceFeed(StereoCalibration.from_json(json.loads(json.dumps(cam.calibration()))))


def test_the_tracked_patch_lies_on_the_true_moving_surface(endoscope):
    # the calibration's pose and the disparity's triangulation are checked against the renderer's surface: the
    # points' height along the outward normal is the breathing model's height there (a wrong sign of the pose,
    # the baseline or the disparity puts them millimetres off; the surface moves +-2.5 mm)
    cam, surf, geo = endoscope
    feed = _feed(endoscope)
    p_master = geo.surface_center + 0.004 * geo.normal_out
    errs, heights = [], []
    for k in range(24):
        f = cam.step(k / 30.0, None)
        feed.offer("left", k, f.t_capture_s, f.left_image)
        feed.offer("right", k, f.t_capture_s, f.right_image)
        patch = feed.update(p_master, f.t_capture_s)
        assert patch.t_capture_s == f.t_capture_s and not patch.lost and patch.points_world.shape == (25, 3)
        rel = patch.points_world - geo.surface_center
        lat, vert = rel @ surf.e_lateral, rel @ surf.e_vertical
        assert np.all(np.abs(lat) < 6e-3) and np.all(np.abs(vert) < 6e-3)  # +-5 mm around the master's image
        h_true = np.array([surf.height(f.t_capture_s, a, b) for a, b in zip(lat, vert)])
        if k >= 2:
            errs.append(rel @ geo.normal_out - h_true)
        heights.append(h_true.mean())
    err = np.concatenate(errs)
    assert np.max(heights) - np.min(heights) > 2e-3  # the surface did move
    assert np.sqrt(np.mean(err**2)) < 0.3e-3 and np.max(np.abs(err)) < 1e-3, (
        np.sqrt(np.mean(err**2)),
        np.abs(err).max(),
    )
    s = feed.stats()
    assert s["updates"] == 24 and s["pairs"] == 24 and s["lost"] == 0 and s["update_ms"]["median"] > 0


def test_pairs_are_matched_by_key_and_only_the_newest_pair_is_tracked(endoscope):
    cam, _, geo = endoscope
    feed = _feed(endoscope)
    frames = [cam.step(k / 30.0, None) for k in range(3)]
    feed.offer("left", 0, 0.0, frames[0].left_image)
    feed.offer("right", 99, 0.0, frames[0].right_image)  # not the same frame: no pair
    assert not feed.pending() and feed.counts["pairs"] == 0
    for k in (1, 2):  # two complete pairs before the loop gets round to the tracker
        feed.offer("right", k, frames[k].t_capture_s, frames[k].right_image)
        feed.offer("left", k, frames[k].t_capture_s, frames[k].left_image)
    assert feed.counts["pairs"] == 2 and feed.counts["pairs_dropped"] == 1 and feed.counts["unmatched"] == 2
    patch = feed.update(geo.surface_center, 1.0)
    assert patch.t_capture_s == frames[2].t_capture_s and feed.counts["updates"] == 1
    assert not feed.pending() and feed.update(geo.surface_center, 1.1) is patch  # nothing new: held
    feed.offer("left", 5, 0.2, np.zeros((4, 4, 4)))  # (rows, cols, 4 channels): grey by the mean
    feed.offer("left", 6, float("nan"), frames[0].left_image)
    assert feed.counts["bad_image"] == 1


def test_a_lost_surface_puts_the_tracked_wall_in_conservative_mode_and_a_good_one_takes_it_out(endoscope):
    from trocar.control import TrackedRegionInputs, TrackedSurfaceSystem

    cam, _, geo = endoscope
    feed = _feed(endoscope)
    fixture = TrackedSurfaceSystem(geo.surface_center, geo.normal_out, depth_m=0.006, max_age_s=0.1)
    p = geo.surface_center + 0.004 * geo.normal_out
    modes = []
    for k in range(30):
        f = cam.step(k / 30.0, None)
        left, right = f.left_image, f.right_image
        if 10 <= k < 16:  # smoke: texture-less frames
            left = right = np.full_like(left, 128)
        feed.offer("left", k, f.t_capture_s, left)
        feed.offer("right", k, f.t_capture_s, right)
        patch = feed.update(p, f.t_capture_s)
        modes.append(fixture.step(f.t_capture_s + 0.01, TrackedRegionInputs(p, patch)).conservative)
    modes = np.array(modes)
    assert not modes[2:10].any() and modes[11:16].all() and not modes[-5:].any(), modes.astype(int)
    assert feed.counts["lost"] >= 5


def test_stereo_calibration_file_and_bad_ones(tmp_path, endoscope):
    from trocar.bench import StereoCalibration

    cam, _, _ = endoscope
    cal = cam.calibration()
    f = tmp_path / "cal.json"
    f.write_text(json.dumps(cal))
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, 0.0]
    c = StereoCalibration.from_file(f, T)
    assert c.camera.f_px == cal["f_px"] and c.camera.baseline_m == pytest.approx(cal["baseline_mm"] * 1e-3)
    assert np.allclose(
        c.T_world_camera[:3, 3], np.array(cal["T_tracker_left_camera_mm"])[:3, 3] * 1e-3 + [0.1, 0.0, 0.0]
    )
    for bad, match in (
        (dict(cal, f_px=-1.0), "f_px"),
        ({k: v for k, v in cal.items() if k != "baseline_mm"}, "baseline_mm"),
        (dict(cal, T_tracker_left_camera_mm=np.diag([2.0, 1, 1, 1]).tolist()), "T_tracker_left_camera_mm"),
    ):
        f.write_text(json.dumps(bad))
        with pytest.raises(ValidationError, match=match):
            StereoCalibration.from_file(f)
    f.write_text("{not json")
    with pytest.raises(ValidationError, match="--camera-calibration"):
        StereoCalibration.from_file(f)


# ---------------------------------------------------------------------- --camera opencv:INDEX


class _FakeCapture:
    """cv2.VideoCapture of a side-by-side stereo camera showing the endoscope's pairs (BGR, H x 2W x 3), ~30 Hz."""

    frames = None
    opened = True

    def __init__(self, index):
        self.index = index
        self.k = 0
        self.released = False

    def isOpened(self):
        return self.opened

    def read(self):
        time.sleep(0.01)
        f = self.frames[self.k % len(self.frames)]
        self.k += 1
        return True, np.repeat(np.hstack([f.left_image, f.right_image])[:, :, None], 3, axis=2)

    def release(self):
        self.released = True


@pytest.fixture
def fake_cv2(monkeypatch, endoscope):
    cam = endoscope[0]
    cam.reset()
    _FakeCapture.frames = [cam.step(k / 30.0, None) for k in range(8)]
    real = pytest.importorskip("cv2")  # the surface tracker itself uses OpenCV's filters
    mod = types.ModuleType("cv2")
    mod.__getattr__ = lambda name: getattr(real, name)
    mod.VideoCapture = _FakeCapture
    mod.COLOR_BGR2GRAY = 6
    mod.cvtColor = lambda img, code: img[:, :, 1].copy() if code == 6 else None
    monkeypatch.setitem(sys.modules, "cv2", mod)
    return mod


def test_the_opencv_camera_splits_side_by_side_frames(fake_cv2):
    from trocar.bench import OpenCVStereoCamera

    cam = OpenCVStereoCamera(0)
    try:
        end = time.monotonic() + 5.0
        got = None
        while got is None and time.monotonic() < end:
            time.sleep(0.02)
            got = cam.take()
        assert got is not None
        t, n, left, right = got
        f = _FakeCapture.frames[(n - 1) % len(_FakeCapture.frames)]
        assert np.array_equal(left, f.left_image) and np.array_equal(right, f.right_image)
        assert abs(t - time.monotonic()) < 5.0 and n >= 1
    finally:
        cam.close()
    assert cam.cap.released


def test_the_opencv_camera_refuses_a_camera_that_does_not_open_and_says_which_extra(fake_cv2, monkeypatch):
    from trocar.bench import OpenCVStereoCamera

    monkeypatch.setattr(_FakeCapture, "opened", False)
    with pytest.raises(ValidationError, match="opencv:3"):
        OpenCVStereoCamera(3)
    monkeypatch.setitem(sys.modules, "cv2", None)
    with pytest.raises(MissingExtraError, match="vision"):
        OpenCVStereoCamera(0)


def test_live_with_an_opencv_camera_tracks_the_surface(tmp_path, fake_cv2, endoscope):
    # the CLI path of --camera: a played bench (TipToTracker and the rest over loopback, this process), the robot
    # simulated, the frames from the fake camera, the calibration from a file
    from tests.cli.test_live import FakeBench

    from trocar.cli import main

    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps(endoscope[0].calibration()))
    bench = FakeBench()
    try:
        geo = tmp_path / "geo.json"
        geo.write_text(json.dumps(bench.info()))
        out = tmp_path / "out"
        code = main(
            [
                "live",
                "--tracker",
                f"igtl://127.0.0.1:{bench.port}",
                "--robot",
                "sim",
                "--geometry",
                str(geo),
                "--wall",
                "tracked",
                "--camera",
                "opencv:0",
                "--camera-calibration",
                str(cal),
                "--duration",
                "4",
                "--no-rt",
                "--no-status",
                "--tracker-timeout",
                "5",
                "--out",
                str(out),
            ]
        )
    finally:
        bench.close()
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["surface"]["updates"] >= 10 and s["surface"]["calibrations"] == 1 and s["updates"] > 50
    assert json.loads((out / "manifest.json").read_text())["config"]["camera"] == "opencv:0"


# ---------------------------------------------------------------------- each tip of a burst on its own


class _StubClient:
    """An IgtlClient that hands out scripted batches (pump/drain), for :meth:`LiveLoop._on_ready`."""

    connected = True
    address = "stub:0"

    def __init__(self):
        self.batches: list[list] = []
        self.stats: dict = {}

    def pump(self, timeout_s=0.0):
        return 0

    def drain(self):
        return self.batches.pop(0) if self.batches else []


def _rec(device, p_m, t_send):
    from trocar.bench import pose_from_direction
    from trocar.io.igtl import Message, Transform
    from trocar.io.igtl._endpoint import Received

    msg = Message(
        device,
        Transform(pose_from_direction(1e3 * np.asarray(p_m, float), np.array([1.0, 0.0, 0.0]))),
        t_send,
        {"TransformStatus": "OK"},
        header_version=2,
    )
    return Received(msg, time.monotonic_ns(), "stub", b"")


def test_two_tips_read_in_one_burst_each_get_an_update_and_a_backlog_is_superseded():
    from tests.cli.test_live import _GEOMETRY

    from trocar.bench import LiveGeometry, LiveLoop, LiveOptions, open_robot

    geo = LiveGeometry.from_info(_GEOMETRY)
    client = _StubClient()
    p_w0 = geo.p_port_world - 0.15 * geo.normal_out_world
    robot = open_robot("sim", p_wrist_initial_world=p_w0)
    loop = LiveLoop(client, robot, geo, LiveOptions(status=False))
    loop.arm()  # a stub client has nothing to wait for: the robot enabled, the loop armed
    p_tip = geo.p_port_world + 0.25 * (geo.p_port_world - p_w0) / np.linalg.norm(geo.p_port_world - p_w0)

    def tick(p, t_send):
        return [
            _rec("TipToTracker", p, t_send),
            _rec("WristSensorToTracker", p_w0, t_send),
            _rec("StylusTipToTracker", p + 1e-3, t_send),
            _rec("TipTrueToTracker", p, t_send),
        ]

    now = time.time()
    client.batches = [tick(p_tip, now) + tick(p_tip + [0, 1e-3, 0], now + 1 / 144)]
    t_now = lambda: loop.exec_time(time.monotonic())  # the executor's clock (its now() is only meaningful in run())
    loop._on_ready(t_now())
    try:
        assert len(loop.rows) == 2, len(loop.rows)  # diagram.inject would have coalesced them into one
        assert np.allclose(loop.rows[0][5], p_tip, atol=1e-6) and np.allclose(
            loop.rows[1][5], p_tip + [0, 1e-3, 0], atol=1e-6
        )
        # a backlog: a tip 0.5 s old on the sender's clock (the clock offset is known by now) is superseded
        now = time.time()
        client.batches = [tick(p_tip, now - 0.5) + tick(p_tip, now)]
        loop._on_ready(t_now())
        assert len(loop.rows) == 3 and loop.tips_superseded == 1
    finally:
        robot.close()


def test_a_backlog_in_the_first_batch_is_superseded_not_taken_as_fresh():
    """The first batch a loop reads (a backlog queued at connect) fixes the clock offset before any tip is
    stamped: its old tip is 0.5 s old and superseded; stamped one by one, each tip would have been the offset
    window's minimum when stamped and looked as fresh as its receipt (two updates, none superseded)."""
    from tests.cli.test_live import _GEOMETRY

    from trocar.bench import LiveGeometry, LiveLoop, LiveOptions, open_robot

    geo = LiveGeometry.from_info(_GEOMETRY)
    client = _StubClient()
    p_w0 = geo.p_port_world - 0.15 * geo.normal_out_world
    robot = open_robot("sim", p_wrist_initial_world=p_w0)
    loop = LiveLoop(client, robot, geo, LiveOptions(status=False))
    loop.arm()  # a stub client has nothing to wait for: the robot enabled, the loop armed
    p_tip = geo.p_port_world + 0.25 * (geo.p_port_world - p_w0) / np.linalg.norm(geo.p_port_world - p_w0)
    now = time.time()
    client.batches = [
        [
            _rec(device, p, t_send)
            for t_send in (now - 0.5, now)
            for device, p in (("TipToTracker", p_tip), ("WristSensorToTracker", p_w0), ("StylusTipToTracker", p_tip))
        ]
    ]
    try:
        loop._on_ready(loop.exec_time(time.monotonic()))
        assert loop.tips_superseded == 1 and len(loop.rows) == 1, (loop.tips_superseded, len(loop.rows))
        tip = loop.latest["tip"]
        assert loop.exec_time(time.monotonic()) - loop.exec_time(tip.t_s) < 0.25  # the fresh one is kept
    finally:
        robot.close()


# ---------------------------------------------------------------------- end to end over loopback


def test_live_wall_tracked_against_bench_sim_breathing(tmp_path):
    # bench-sim --surface breathing streams the endoscope's pairs (30 Hz) and its calibration; live tracks the
    # surface off the tip path and puts the wall beneath it. Bounds are generous (a loaded 2-core CI machine), and
    # so are the lost-peer timeouts: on a cold numba cache the flexion fit compiles a signature its warm-up did not
    # at the first fitted update (1-4 s; the lost-tracker detection is test_live's business, not this test's).
    # A fresh-clone run once saw a 5 s stall at start-up (the robot's 5 s peer timeout fired after 26 updates;
    # cause not found), hence 10 s timeouts (the most --robot-timeout takes) and a 10 s run, so that a stall
    # leaves enough of the run to judge.
    from tests.cli.test_live import Proc, _bench_sim, _free_port, _read_run

    port = _free_port()
    addr = f"igtl://127.0.0.1:{port}"
    out = tmp_path / "run"
    live = Proc(
        "live",
        "--tracker",
        addr,
        "--robot",
        addr,
        "--wall",
        "tracked",
        "--duration",
        "10",
        "--out",
        str(out),
        "--no-rt",
        "--tracker-timeout",
        "10",
        "--robot-timeout",
        "10",
        "--connect-timeout",
        "30",
        "--no-status",
    )
    bench = None
    try:
        bench, _ = _bench_sim("--surface", "breathing", serve=f"127.0.0.1:{port}")
        code, stdout, stderr = live.finish(60.0)
    finally:
        live.kill()
        if bench is not None:
            bench.kill()
    assert code == 0, stdout + stderr
    manifest, summary, t = _read_run(out)
    assert manifest["status"] == "ok" and manifest["config"]["wall"] == "tracked"
    # the loop closed
    assert summary["updates"] > 200 and summary["servo_sent"] >= summary["updates"] - 2
    # the surface tracker ran on the frames over the wire (30 Hz for 4 s: 120 pairs; some may be superseded)
    s = summary["surface"]
    assert s["calibrations"] == 1 and s["pairs"] >= 60 and s["updates"] >= 40 and s["lost"] <= s["updates"] // 4, s
    # the start waits for a stereo pair with its calibration (the waiting stage), then drops it (stamped before the
    # run's clock started): the fixture starts conservative (no surface yet) and leaves it at the first pair of the
    # run; most updates used the tracked wall
    c = t["conservative"]
    assert c[0] and s["conservative_exits"] >= 1 and np.mean(c) < 0.5, (c[:5], np.mean(c))
    # the incursion is recorded (against the nominal wall: the tracked wall moves with the +-2.5 mm surface)
    inc = summary["incursion"]
    assert inc["wall"] == "nominal" and 0.0 <= inc["max_depth_mm"] < 8.0 and inc["samples"] == summary["updates"]
    # and against the wall the run enforced (the tracked one) and the true wall beneath the moving surface
    # (bench-sim's evaluation-only WallTrueToTracker): the tracked wall follows the true one to within a few mm
    enf, true = summary["incursion_enforced"], summary["incursion_true"]
    assert enf["wall"] == "enforced" and true["wall"] == "true" and true["samples"] >= summary["updates"] - 5
    d_enf, d_true = t["depth_beyond_enforced_wall_m"], t["depth_beyond_true_wall_m"]
    ok = np.isfinite(d_enf) & np.isfinite(d_true) & ~c
    assert ok.sum() > 100 and np.median(np.abs(d_enf[ok] - d_true[ok])) < 3e-3, np.median(
        np.abs(d_enf[ok] - d_true[ok])
    )
    n = np.stack([t[f"n_wall_out_world_{k}"] for k in "xyz"], axis=1)
    assert np.allclose(np.linalg.norm(n[ok], axis=1), 1.0)


def test_the_calibration_read_with_bench_sim_info_reaches_the_surface_feed(endoscope):
    # bench-sim sends CameraCalibration once, at connect, right after BenchSimInfo: read in the same batch as
    # the geometry, it must not be lost
    from tests.cli.test_live import _GEOMETRY

    from trocar.bench import LiveGeometry, LiveLoop, LiveOptions, open_robot
    from trocar.io.igtl import Message, String
    from trocar.io.igtl._endpoint import Received

    geo = LiveGeometry.from_info(_GEOMETRY)
    robot = open_robot("sim", p_wrist_initial_world=geo.p_port_world - 0.15 * geo.normal_out_world)
    try:
        loop = LiveLoop(_StubClient(), robot, geo, LiveOptions(status=False, wall="tracked"))
        assert loop.surface_feed.calibration is None
        cal = endoscope[0].calibration()
        recs = [
            Received(
                Message(name, String(json.dumps(body)), time.time(), header_version=2), time.monotonic_ns(), "stub", b""
            )
            for name, body in (("BenchSimInfo", _GEOMETRY), ("CameraCalibration", cal))
        ]
        loop.offer_connect_messages(recs)
        feed = loop.surface_feed
        assert feed.calibration is not None and feed.counts["calibrations"] == 1
        assert np.allclose(
            feed.calibration.T_world_camera[:3, 3], np.array(cal["T_tracker_left_camera_mm"])[:3, 3] * 1e-3
        )
    finally:
        robot.close()
