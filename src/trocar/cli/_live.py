"""``trocar live``: Beasley & Howe's controllers on the wall clock against a live tracker and a robot.

The loop, its safety rules and its run directory: :mod:`trocar.bench.live` and ``docs/live.md``
("trocar live", "Safety"). Exit codes: 0 the duration ran out, 1 the run could not start (one line
says why), 2 bad arguments, 3 a fault (tracking error, a lost tracker, a lost robot), 130 SIGINT,
143 SIGTERM.
"""

from __future__ import annotations

import contextlib
import shlex
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from trocar.cli._common import OUT_OPTION_HELP
from trocar.errors import ValidationError

if TYPE_CHECKING:
    from trocar.bench.live import LiveGeometry, LiveOptions

__all__ = ["live"]

_WALLS = ("known", "tracked")


def live(
    tracker: str = typer.Option(
        ..., "--tracker", help="The tracker's OpenIGTLink server, igtl://HOST:PORT (PLUS, or trocar bench-sim)."
    ),
    robot: str = typer.Option(
        "sim",
        "--robot",
        help="sim (the PD wrist on the wall clock), igtl://HOST:PORT (a robot behind OpenIGTLink) or dxl:PORT (MX-106 joints, e.g. dxl:/dev/ttyUSB0).",
    ),
    master: str | None = typer.Option(
        None, "--master", help="The master's OpenIGTLink server, igtl://HOST:PORT [default: the tracker's]."
    ),
    publish: str | None = typer.Option(
        None, "--publish", help="Publish the scene to 3D Slicer at igtl://HOST:PORT (OpenIGTLinkIF in server mode)."
    ),
    controller: str = typer.Option(
        "flex_track", "--controller", help="flex_track, flex_calculate, straight_track or straight_calculate."
    ),
    wall: str = typer.Option(
        "known",
        "--wall",
        help="known (the wall of the bench's geometry) or tracked (beneath the stereo-tracked surface: frames over the wire, or --camera).",
    ),
    camera: str | None = typer.Option(
        None,
        "--camera",
        help="With --wall tracked: frames from a side-by-side stereo camera through OpenCV, opencv:INDEX [default: LeftImage/RightImage over the wire].",
    ),
    camera_calibration: Path | None = typer.Option(
        None,
        "--camera-calibration",
        help="With --wall tracked: the rectified pair's calibration as JSON (the keys of bench-sim's CameraCalibration; docs/live.md) [default: CameraCalibration over the wire].",
    ),
    duration: float = typer.Option(60.0, "--duration", help="Seconds to run (Ctrl-C / SIGTERM end it earlier)."),
    out: Path = typer.Option(Path("runs/live"), "--out", help=OUT_OPTION_HELP),
    tip_device: str = typer.Option("TipToTracker", "--tip-device", help="Device of the tracked tip."),
    wrist_device: str = typer.Option(
        "WristToTracker", "--wrist-device", help="Device of the robot's measured_cp (--robot igtl://...)."
    ),
    wrist_sensor_device: str = typer.Option(
        "WristSensorToTracker",
        "--wrist-sensor-device",
        help="Device of the EM sensor at the wrist (the rod's wrist tangent).",
    ),
    master_device: str = typer.Option(
        "StylusTipToTracker", "--master-device", help="Device of the master (the desired tip)."
    ),
    servo_device: str = typer.Option(
        "WristTargetToTracker", "--servo-device", help="Device the servo_cp is sent as (--robot igtl://...)."
    ),
    truth_device: str = typer.Option(
        "TipTrueToTracker", "--truth-device", help="Device of the true tip (evaluation only; absent on a real bench)."
    ),
    registration: Path | None = typer.Option(
        None,
        "--registration",
        help="Tracker to world, 4x4 in metres (.npy, .json, .txt) [default: identity, as bench-sim].",
    ),
    geometry: Path | None = typer.Option(
        None,
        "--geometry",
        help="The bench's geometry as JSON (the keys of bench-sim's BenchSimInfo) [default: from BenchSimInfo].",
    ),
    kinematics: str | None = typer.Option(
        None,
        "--kinematics",
        help="With --robot dxl:...: kinematics module:attribute (e.g. trocar.hardware.kinematics:EXAMPLE_ARM).",
    ),
    dxl_ids: str = typer.Option("1,2,3", "--dxl-ids", help="With --robot dxl:...: servo ids in joint order."),
    interactive: bool = typer.Option(
        False,
        "--interactive",
        help="On a FAULT, wait for Enter to acknowledge and re-enable instead of ending the run.",
    ),
    rt: bool = typer.Option(
        True, "--rt/--no-rt", help="SCHED_FIFO (priority 50), mlockall and gc.freeze where the OS permits."
    ),
    cpu: int | None = typer.Option(None, "--cpu", help="Pin the loop to this CPU."),
    robot_timeout: float = typer.Option(0.1, "--robot-timeout", help="A robot silent this long (s) is lost: FAULT."),
    tracker_timeout: float = typer.Option(
        0.1, "--tracker-timeout", help="A tracker silent this long (s) is lost: FAULT."
    ),
    connect_timeout: float = typer.Option(
        3.0, "--connect-timeout", help="How long to wait (s) for the tracker, its BenchSimInfo and the robot."
    ),
    status: bool = typer.Option(True, "--status/--no-status", help="Print a status line every second (stderr)."),
    mcap: bool = typer.Option(
        False,
        "--mcap",
        help="Also write the run as an MCAP log, mcap/live.mcap, from its per-tick table (docs/viewing.md; the mcap extra).",
    ),
) -> int:
    """Run a tip controller live: tracker in, the controller diagram on the wall clock, servo_cp out."""
    from trocar.bench.live import LiveOptions

    if mcap:  # before anything connects: a missing extra is one line, exit 2
        from trocar.io.mcap import require_mcap_extra

        require_mcap_extra("foxglove", "trocar live --mcap")
    camera_index = _check_wall(controller, wall, camera, camera_calibration)
    _check_times(duration, robot_timeout, tracker_timeout, connect_timeout)
    tracker_addr, master_addr = _addresses(tracker, master, publish)
    devices = _devices(
        tip=tip_device,
        wrist=wrist_device,
        wrist_sensor=wrist_sensor_device,
        master=master_device,
        servo=servo_device,
        truth=truth_device,
    )
    T_world_tracker, calib, geo = _load_files(registration, camera_calibration, geometry)
    ids = _dxl_ids(dxl_ids)
    config = {
        "tracker": tracker,
        "robot": robot,
        "master": master,
        "publish": publish,
        "controller": controller,
        "wall": wall,
        "duration_s": duration,
        "devices": devices,
        "registration": str(registration) if registration else None,
        "geometry": str(geometry) if geometry else None,
        "kinematics": kinematics,
        "dxl_ids": list(ids),
        "interactive": interactive,
        "rt": rt,
        "cpu": cpu,
        "robot_timeout_s": robot_timeout,
        "tracker_timeout_s": tracker_timeout,
        "connect_timeout_s": connect_timeout,
        "camera": camera,
        "camera_calibration": str(camera_calibration) if camera_calibration else None,
        "mcap": mcap,
    }
    rt_options = dict(sched_fifo_priority=50, mlockall=True, gc_freeze=True) if rt else {}
    options = LiveOptions(
        controller=controller,
        duration_s=duration,
        devices=devices,
        T_world_tracker=T_world_tracker,
        tracker_timeout_s=tracker_timeout,
        connect_timeout_s=connect_timeout,
        interactive=interactive,
        status=status,
        executor=dict(cpu=cpu, **rt_options),
        wall=wall,
        camera_calibration=calib,
    )
    args = _LiveArgs(
        options=options,
        out=out,
        config=config,
        tracker=tracker_addr,
        master=master_addr,
        publish=publish,
        geo=geo,
        robot=robot,
        kinematics=kinematics,
        ids=ids,
        robot_timeout=robot_timeout,
        camera_index=camera_index,
    )
    with _igtl_log_rate_limited():
        return _run(args)


@dataclass(frozen=True)
class _LiveArgs:
    """What ``live`` hands ``_run``, checked and parsed: the loop's options and how to reach the bench."""

    options: LiveOptions  # all but the camera, which _run opens
    out: Path
    config: dict  # the manifest's record of the arguments
    tracker: tuple[str, int]  # the tracker's server
    master: tuple[str, int] | None  # None: the tracker's connection carries the master
    publish: str | None  # igtl://HOST:PORT of 3D Slicer
    geo: LiveGeometry | None  # None: from the bench's BenchSimInfo at connect
    robot: str  # sim, igtl://HOST:PORT or dxl:PORT
    kinematics: str | None  # with dxl:
    ids: tuple[int, ...]  # with dxl:
    robot_timeout: float  # s
    camera_index: int | None  # --camera opencv:INDEX; None: frames over the wire


def _check_wall(controller: str, wall: str, camera: str | None, camera_calibration: Path | None) -> int | None:
    """The controller and the wall are known ones; a camera only with ``--wall tracked`` and a calibration file.
    Returns the camera's OpenCV index (None: frames over the wire)."""
    from trocar.bench.live import parse_camera
    from trocar.control.flexion import VARIANTS
    from trocar.geometry import check_choice

    check_choice(controller, "--controller", tuple(VARIANTS))
    check_choice(wall, "--wall", _WALLS)
    if wall != "tracked" and (camera is not None or camera_calibration is not None):
        raise ValidationError(f"Expected --camera / --camera-calibration only with --wall tracked, got --wall {wall}")
    camera_index = parse_camera(camera) if camera is not None else None
    if camera_index is not None and camera_calibration is None:
        raise ValidationError(
            "Expected --camera-calibration FILE with --camera opencv:INDEX (a camera sends no calibration)"
        )
    return camera_index


def _addresses(tracker: str, master: str | None, publish: str | None):
    """The tracker's ``(host, port)`` and the master's (None: the tracker's connection carries it); ``publish``
    checked (it is opened by its address)."""
    from trocar.io.igtl import parse_connect

    tracker_addr = parse_connect(tracker, "--tracker igtl://HOST:PORT")
    master_addr = None if master is None or master == tracker else parse_connect(master, "--master igtl://HOST:PORT")
    if publish is not None:
        parse_connect(publish, "--publish igtl://HOST:PORT")
    return tracker_addr, master_addr


@contextlib.contextmanager
def _igtl_log_rate_limited():
    """The OpenIGTLink transport's log rate-limited (:class:`~trocar.bench.live.RateLimitedLog`) for this run
    only: a caller's own logging is left as it was."""
    import logging

    from trocar.bench.live import RateLimitedLog

    igtl_log = logging.getLogger("trocar.io.igtl")
    limiter = RateLimitedLog()
    igtl_log.addFilter(limiter)
    try:
        yield
    finally:
        igtl_log.removeFilter(limiter)


def _check_times(duration: float, robot_timeout: float, tracker_timeout: float, connect_timeout: float) -> None:
    """The duration is positive; each timeout within its range (s)."""
    import math

    if not (math.isfinite(duration) and duration > 0):
        raise ValidationError(f"Expected --duration > 0 s, got {duration}")
    for name, v, hi in (
        ("--robot-timeout", robot_timeout, 10.0),
        ("--tracker-timeout", tracker_timeout, 10.0),
        ("--connect-timeout", connect_timeout, 120.0),
    ):
        if not (math.isfinite(v) and 0.02 <= v <= hi):
            raise ValidationError(f"Expected {name} in [0.02, {hi:g}] s, got {v}")


def _devices(**names: str) -> dict:
    """bench-sim's device names with ``names`` (by role) in their place; each name 1-20 bytes (OpenIGTLink's)."""
    from trocar.bench.live import DEFAULT_DEVICES

    devices = dict(DEFAULT_DEVICES, **names)
    for key, name in devices.items():
        if not name or len(name.encode("utf-8")) > 20:
            raise ValidationError(
                f"Expected --{key.replace('_', '-')}-device a device name of 1-20 bytes, got {name!r}"
            )
    return devices


def _load_files(registration: Path | None, camera_calibration: Path | None, geometry: Path | None):
    """``T_world_tracker`` (identity without ``--registration``), the stereo calibration and the bench's geometry
    (None each without its file)."""
    import numpy as np

    from trocar.bench.live import LiveGeometry, StereoCalibration, load_registration

    T_world_tracker = load_registration(registration) if registration is not None else np.eye(4)
    calib = StereoCalibration.from_file(camera_calibration, T_world_tracker) if camera_calibration is not None else None
    geo = LiveGeometry.from_file(geometry, T_world_tracker) if geometry is not None else None
    return T_world_tracker, calib, geo


def _dxl_ids(dxl_ids: str) -> tuple[int, ...]:
    """``"1,2,3"`` -> ``(1, 2, 3)``."""
    try:
        return tuple(int(x) for x in dxl_ids.split(","))
    except ValueError:
        raise ValidationError(f"Expected --dxl-ids as comma-separated integers, got {dxl_ids!r}") from None


def _run(args: _LiveArgs) -> int:
    """Open the run directory, the connections, the robot (and the camera), run the loop and write the results;
    everything opened is closed, and a failed run's directory says why."""
    from trocar.bench.live import LiveLoop
    from trocar.io.igtl import IgtlClient
    from trocar.runner import RunDirectory

    run = RunDirectory(args.out, command=shlex.join(["trocar", *sys.argv[1:]]), config=args.config, seed=0)
    opts = args.options
    tracker_client = IgtlClient(*args.tracker, expected_period_s=None)
    master_client = IgtlClient(*args.master, expected_period_s=None) if args.master else None
    rob = pub = loop = cam = None
    try:
        if args.camera_index is not None:
            from trocar.bench.live import OpenCVStereoCamera

            cam = OpenCVStereoCamera(args.camera_index)
        early = []  # what came with BenchSimInfo (bench-sim's CameraCalibration is sent once, at connect)
        geo = args.geo
        if geo is None:
            geo = _geometry_from_bench(
                tracker_client, opts.devices["info"], opts.T_world_tracker, opts.connect_timeout_s, kept=early
            )
        rob = _open_robot(
            args.robot, geo, opts.devices, opts.T_world_tracker, args.kinematics, args.ids, args.robot_timeout
        )
        if args.publish is not None:
            from trocar.io.igtl import IgtlScenePublisher

            pub = IgtlScenePublisher(args.publish)
        loop = LiveLoop(tracker_client, rob, geo, replace(opts, camera=cam), master=master_client, publisher=pub)
        loop.offer_connect_messages(early)
        loop.start()
        code = loop.run()
    except BaseException as exc:
        if rob is not None:
            rob.close()
        if loop is not None and loop.rows:
            _write(run, loop, args.config.get("mcap", False))
        run.finish("failed", error=f"{type(exc).__name__}: {exc}")
        for c in (tracker_client, master_client, pub, cam):
            if c is not None:
                c.close()
        raise
    rob.close()
    for c in (tracker_client, master_client, pub, cam):
        if c is not None:
            c.close()
    summary = _write(run, loop, args.config.get("mcap", False))
    status_ = "ok" if code == 0 else ("fault" if code == 3 else "interrupted")
    run.finish(
        status_,
        reason=loop.reason,
        exit_code=code,
        timing=loop.executor.stats(),
        robot_events=[list(e) for e in rob.events],
    )
    typer.echo(_headline(loop, summary, run))
    return code


def _headline(loop, summary: dict, run) -> str:
    """The run in one line: why it ended, updates and rate, latency, fallbacks, safety, incursion, surface."""
    lat = summary["latency_rx_to_servo_ms"]
    inc = summary.get("incursion")
    return (
        f"live: {loop.reason} after {summary['duration_s']:.2f} s: {summary['updates']} updates ({summary['update_rate_hz']:.1f} Hz), "
        f"tracker->servo_cp median {_ms(lat['median'])} ms p99 {_ms(lat['p99'])} ms, fallbacks {summary['fallbacks'] or 'none'}, "
        f"safety {summary['safety_events'] or 'none'}"
        + (f", max incursion {inc['max_depth_mm']:.2f} mm" if inc else "")
        + (
            f", surface {summary['surface']['updates']} updates ({summary['surface']['lost']} lost)"
            if "surface" in summary
            else ""
        )
        + f"; run directory {run.path}"
    )


def _ms(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def _write(run, loop, mcap: bool = False) -> dict:
    trace = loop.table()
    run.write_table("ticks", trace.columns)
    summary = dict(loop.summary(), scene=trace.scene)
    if mcap and len(trace):
        from trocar.io.mcap import write_trace_mcap

        path = run.path / "mcap" / "live.mcap"
        counts = write_trace_mcap(
            path, trace, metadata={"trocar.run": {"command": "trocar live", "source": "ticks.parquet"}}
        )
        summary["mcap"] = {
            "file": "mcap/live.mcap",
            "messages": int(sum(counts.values())),
            "bytes": path.stat().st_size,
        }
    run.write_summary(summary)
    return summary


def _geometry_from_bench(client, info_device: str, T_world_tracker, timeout_s: float = 3.0, kept: list | None = None):
    """The bench's geometry from its ``BenchSimInfo`` (sent by trocar bench-sim at connect)."""
    import json
    import time

    from trocar.bench.live import LiveGeometry
    from trocar.errors import TrocarError

    deadline = time.monotonic() + timeout_s
    kept = [] if kept is None else kept
    while time.monotonic() < deadline:
        client.pump(0.01)
        recs = client.drain()
        for k, rec in enumerate(recs):
            if rec.message.device_name == info_device:
                try:
                    info = json.loads(rec.message.content.text)
                except (AttributeError, ValueError) as exc:
                    raise ValidationError(f"Expected {info_device} to be a JSON STRING, got: {exc}") from None
                kept.extend(r for r in recs[k + 1 :])  # the rest of this read: for the loop (offer_connect_messages)
                return LiveGeometry.from_info(info, T_world_tracker, info_device)
            kept.append(rec)
    where = "connected" if client.connected else "not connected"
    raise TrocarError(
        f"no {info_device} from igtl://{client.address} within {timeout_s:g} s ({where}); give the bench's geometry with --geometry FILE"
    )


def _open_robot(spec: str, geo, devices: dict, T_world_tracker, kinematics, ids, robot_timeout: float):
    from trocar.bench import open_robot

    spec = str(spec)
    if spec == "sim":
        p0 = geo.p_wrist_initial_world if geo.p_wrist_initial_world is not None else geo.p_port_world
        return open_robot("sim", p_wrist_initial_world=p0)
    if spec.startswith("igtl://"):
        return open_robot(
            spec,
            measured_device=devices["wrist"],
            servo_device=devices["servo"],
            T_world_tracker=T_world_tracker,
            peer_timeout_s=robot_timeout,
        )
    if spec.startswith("dxl:"):
        if kinematics is None:
            raise ValidationError(
                "Expected --kinematics module:attribute with --robot dxl:... (the controller commands Cartesian poses)"
            )
        return open_robot(spec, ids=ids, kinematics=kinematics)
    return open_robot(spec)
