"""``trocar live``: Beasley & Howe's controllers on the wall clock against a live tracker and a robot.

The loop, its safety rules and its run directory: :class:`trocar.bench.LiveLoop` and ``docs/live.md``
("trocar live", "Safety"). Exit codes: 0 the duration ran out, 1 the run could not start (one line
says why), 2 bad arguments, 3 a fault (tracking error, a lost tracker, a lost robot), 130 SIGINT,
143 SIGTERM.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from trocar.cli._bench_sim import SCENARIOS
from trocar.cli._common import OUT_OPTION_HELP, say
from trocar.cli._live_args import (
    addresses,
    bench_child_args,
    check_robot,
    check_times,
    check_view,
    check_wall,
    device_names,
    load_files,
    out_directory,
    parse_dxl_ids,
)
from trocar.errors import ValidationError

if TYPE_CHECKING:
    from trocar.bench import LiveGeometry, LiveOptions

#: ``--duration``'s default per ``--scenario`` (s): flexion's minute; the haptic study's trial (approach, hold,
#: withdraw, rest: 4.5 s) and a margin; the cooperative study's.
SCENARIO_DURATIONS_S = {"flexion": 60.0, "haptic": 6.0, "cooperative": 10.0}

#: How long ``--bench-sim`` waits for its child to listen (s): it warms first, up to a minute on an empty numba
#: cache on a loaded 2-core machine, saying so on its own status lines.
_BENCH_START_S = 180.0


def live(
    scenario: str = typer.Option(
        "flexion",
        "--scenario",
        help="Which loop: flexion (Beasley & Howe's tip controller; the default), haptic (the haptic study's virtual "
        "wall rendered at 1 kHz from a haptic device's measured_js, servo_jf back) or cooperative (admittance "
        "control with a virtual fixture, --fixture).",
    ),
    fixture: str = typer.Option(
        "alignment",
        "--fixture",
        help="With --scenario cooperative: the virtual fixture, free, surface_following, alignment or targeting.",
    ),
    tracker: str | None = typer.Option(
        None,
        "--tracker",
        help="The tracker's OpenIGTLink server, igtl://HOST:PORT (PLUS, or trocar bench-sim) [required unless "
        "--bench-sim].",
    ),
    robot: str | None = typer.Option(
        None,
        "--robot",
        help="igtl://HOST:PORT (a robot behind OpenIGTLink), dxl:PORT (MX-106 joints, e.g. dxl:/dev/ttyUSB0) or sim (a "
        "PD wrist in this process: the loop is open) [default: the bench's robot, when the tracker is trocar "
        "bench-sim].",
    ),
    bench_sim: bool = typer.Option(
        False,
        "--bench-sim",
        help="Start trocar bench-sim as a child process on a free loopback port and run against it (tracker and "
        "robot); both end together.",
    ),
    surface: str | None = typer.Option(
        None,
        "--surface",
        help="With --bench-sim: the bench's tissue surface, static or breathing (bench-sim's option).",
    ),
    bench_args: str | None = typer.Option(
        None,
        "--bench-args",
        help='With --bench-sim: more of bench-sim\'s options, as one string (e.g. "--seed 3 --sensor-model ideal").',
    ),
    force: bool = typer.Option(
        False, "--force", help="Reuse an --out directory that already holds a run (it is replaced)."
    ),
    master: str | None = typer.Option(
        None, "--master", help="The master's OpenIGTLink server, igtl://HOST:PORT [default: the tracker's]."
    ),
    publish: str | None = typer.Option(
        None,
        "--publish",
        help="Send the scene to 3D Slicer's OpenIGTLinkIF server at igtl://HOST[:PORT] (port 18945 when omitted: PLUS "
        "has 18944).",
    ),
    scene_serve: str | None = typer.Option(
        None,
        "--scene-serve",
        help="Serve the scene over OpenIGTLink on [HOST:]PORT (e.g. 18946) for Slicer's OpenIGTLinkIF as a client "
        "(127.0.0.1 unless given).",
    ),
    foxglove: str | None = typer.Option(
        None,
        "--foxglove",
        help="Serve a live Foxglove view (WebSocket, read-only) on [HOST:]PORT, e.g. 8765 (127.0.0.1 unless given; the "
        "mcap extra).",
    ),
    controller: str = typer.Option(
        "flex_track", "--controller", help="flex_track, flex_calculate, straight_track or straight_calculate."
    ),
    wall: str = typer.Option(
        "known",
        "--wall",
        help="known (the wall of the bench's geometry) or tracked (beneath the stereo-tracked surface: frames over the "
        "wire, or --camera).",
    ),
    camera: str | None = typer.Option(
        None,
        "--camera",
        help="With --wall tracked: frames from a side-by-side stereo camera through OpenCV, opencv:INDEX [default: "
        "LeftImage/RightImage over the wire].",
    ),
    camera_calibration: Path | None = typer.Option(
        None,
        "--camera-calibration",
        help="With --wall tracked: the rectified pair's calibration as JSON (the keys of bench-sim's "
        "CameraCalibration; docs/live.md) [default: CameraCalibration over the wire].",
    ),
    duration: float | None = typer.Option(
        None,
        "--duration",
        help="Seconds to run [default: 60; 6 with --scenario haptic: the study's 4.5 s trial and a margin; 10 with "
        "cooperative] (Ctrl-C / SIGTERM end it earlier).",
    ),
    out: Path | None = typer.Option(
        None, "--out", help=OUT_OPTION_HELP + " [default: runs/live/YYYYmmdd-HHMMSS, a new one each run]"
    ),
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
    robot_authority: str = typer.Option(
        "required",
        "--robot-authority",
        help="With --robot igtl://...: required (claim command authority, as trocar bench-sim grants it) or none (a "
        "third-party robot server without trocar's claim: keep other clients from commanding it yourself; "
        "docs/openigtlink.md).",
    ),
    tracker_timeout: float = typer.Option(
        0.1, "--tracker-timeout", help="A tracker silent this long (s) is lost: FAULT."
    ),
    connect_timeout: float = typer.Option(
        30.0,
        "--connect-timeout",
        help="How long to wait (s) for each peer: its connection (bench-sim listens once warm), BenchSimInfo, its "
        "first sample.",
    ),
    status: bool = typer.Option(True, "--status/--no-status", help="Print a status line every second (stderr)."),
    mcap: bool = typer.Option(
        False,
        "--mcap",
        help="Also write the run as an MCAP log, mcap/live.mcap, as it runs: the channels of the live view "
        "(docs/viewing.md; the mcap extra).",
    ),
) -> int:
    """Run a tip controller live: tracker in, the controller diagram on the wall clock, servo_cp out."""
    from trocar.bench import LiveOptions
    from trocar.geometry import check_choice

    check_choice(scenario, "--scenario", SCENARIOS)
    if duration is None:
        duration = SCENARIO_DURATIONS_S[scenario]
    if scenario != "flexion":
        flexion_only = {
            "--tracker": tracker is not None,
            "--surface": surface is not None,
            "--master": master is not None,
            "--publish": publish is not None,
            "--scene-serve": scene_serve is not None,
            "--foxglove": foxglove is not None,
            "--mcap": mcap,
            "--wall": wall != "known",
            "--camera": camera is not None,
            "--geometry": geometry is not None,
            "--registration": registration is not None,
        }
        given = [name for name, on in flexion_only.items() if on]
        if given:
            raise ValidationError(
                f"Expected {', '.join(given)} only with --scenario flexion, got --scenario {scenario}"
            )
        check_times(duration, robot_timeout, tracker_timeout, connect_timeout)
        args = _ScenarioArgs(
            scenario,
            fixture,
            robot,
            bench_sim,
            bench_args,
            duration,
            out,
            force,
            rt,
            cpu,
            robot_timeout,
            connect_timeout,
            status,
        )
        return _run_cooperative(args) if scenario == "cooperative" else _run_haptic(args)
    check_view(mcap, foxglove)
    camera_index = check_wall(controller, wall, camera, camera_calibration)
    check_times(duration, robot_timeout, tracker_timeout, connect_timeout)
    child_args = bench_child_args(bench_sim, tracker, robot, geometry, surface, bench_args)
    tracker_addr, master_addr = addresses(tracker, master, publish) if not bench_sim else (None, None)
    if not bench_sim:
        check_robot(robot, geometry, robot_authority, kinematics)
    out = out_directory(out, force)
    devices = device_names(
        tip=tip_device,
        wrist=wrist_device,
        wrist_sensor=wrist_sensor_device,
        master=master_device,
        servo=servo_device,
        truth=truth_device,
    )
    T_world_tracker, calib, geo = load_files(registration, camera_calibration, geometry)
    ids = parse_dxl_ids(dxl_ids)
    config = {
        "tracker": tracker,
        "robot": robot,
        "bench_sim": list(child_args) if child_args is not None else None,
        "master": master,
        "publish": publish,
        "scene_serve": scene_serve,
        "foxglove": foxglove,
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
        "robot_authority": robot_authority,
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
        scene_serve=scene_serve,
        foxglove=foxglove,
        geo=geo,
        robot=robot,
        kinematics=kinematics,
        ids=ids,
        robot_timeout=robot_timeout,
        robot_authority=robot_authority,
        camera_index=camera_index,
        bench_sim=child_args,
    )
    return _run(args)  # the transport's log is rate-limited by the transport itself (once a second per kind and peer)


@dataclass(frozen=True)
class _LiveArgs:
    """What ``live`` hands ``_run``, checked and parsed: the loop's options and how to reach the bench."""

    options: LiveOptions  # all but the camera, which _run opens
    out: Path
    config: dict  # the manifest's record of the arguments
    tracker: tuple[str, int] | None  # the tracker's server (None: the --bench-sim child's, known once it listens)
    master: tuple[str, int] | None  # None: the tracker's connection carries the master
    publish: str | None  # igtl://HOST:PORT of 3D Slicer
    scene_serve: str | None  # [HOST:]PORT of trocar's own scene server
    foxglove: str | None  # [HOST:]PORT of the live Foxglove view
    geo: LiveGeometry | None  # None: from the bench's BenchSimInfo at connect
    robot: str | None  # sim, igtl://HOST:PORT or dxl:PORT (None: the bench's, from BenchSimInfo)
    kinematics: str | None  # with dxl:
    ids: tuple[int, ...]  # with dxl:
    robot_timeout: float  # s
    robot_authority: str  # with igtl://: "required" or "none"
    camera_index: int | None  # --camera opencv:INDEX; None: frames over the wire
    bench_sim: tuple[str, ...] | None  # --bench-sim: the child's own options; None: no child


class _Opened:
    """What a run opened, closed in order by :meth:`close`: the robot first (disabled), then the connections, the
    publisher, the camera, and the ``--bench-sim`` child last (its exit code kept)."""

    def __init__(self):
        self.child = self.robot = self.tracker = self.master = self.watch = self.cam = None
        self.table = self.loop = None
        self.child_exit: int | None = None

    def close(self) -> None:
        if self.robot is not None:
            self.robot.close()
        if self.loop is not None:  # the watchers, through the loop (their counts kept for the summary)
            self.loop.close_watchers()
        elif self.watch is not None:
            self.watch.close()
        for c in (self.tracker, self.master, self.cam):
            if c is not None:
                c.close()
        if self.child is not None:
            self.child_exit = self.child.stop()


def _run(args: _LiveArgs) -> int:
    """Open the run directory, the connections, the robot (and the camera), run the loop and write the results;
    everything opened is closed, and a failed run's directory says why."""
    from trocar.runner import RunDirectory, RunStages

    run = RunDirectory(args.out, command=shlex.join(["trocar", *sys.argv[1:]]), config=args.config, seed=0)
    stages = RunStages(run, say if args.options.status else None, prefix="live")
    o = _Opened()
    try:
        o.loop = _connect(args, run, stages, o)
        o.loop.start()
        code = o.loop.run()
    except BaseException as exc:
        o.close()
        if o.loop is not None and o.loop.rows:
            _write(run, o.loop, args.config.get("mcap", False), o.table)
        run.finish("failed", error=f"{type(exc).__name__}: {exc}", release=False, **_child_record(o))
        _report(run)
        raise
    o.close()
    summary = _write(run, o.loop, args.config.get("mcap", False), o.table)
    run.finish(
        "ok" if code == 0 else ("fault" if code == 3 else "interrupted"),
        reason=o.loop.reason,
        exit_code=code,
        timing=o.loop.executor.stats(),
        robot_events=[list(e) for e in o.robot.events],
        release=False,
        **_child_record(o),
    )
    _report(run)
    typer.echo(_headline(o.loop, summary, run))
    return code


def _report(run) -> None:
    """``report.html`` and its figures from what the run stored (:func:`~trocar.runner.write_live_report`), then
    the directory released; a report that cannot be made is one line, never a changed exit code."""
    from trocar.runner import write_live_report

    try:
        write_live_report(run.path, run=run)
    except Exception as exc:  # noqa: BLE001 - the report must never change how the run ended
        say(f"live: no report.html ({type(exc).__name__}: {exc})")
    finally:
        run.close()


def _child_record(o: _Opened) -> dict:
    """The ``--bench-sim`` child in the manifest (nothing without one)."""
    if o.child is None:
        return {}
    return {"bench_sim": {"pid": o.child.pid, "command": o.child.command, "exit_code": o.child_exit}}


def _connect(args: _LiveArgs, run, stages, o: _Opened):
    """The connecting stage: the ``--bench-sim`` child, the tracker (and master) connections, the bench's geometry,
    the robot, the publisher, the camera, the streamed table; returns the loop, built on them."""
    from trocar.bench import BenchSimChild, LiveLoop, geometry_from_bench, wait_connected
    from trocar.io.igtl import IgtlClient
    from trocar.runner import TableStream

    opts = args.options
    tracker = args.tracker
    if args.bench_sim is not None:
        stages.enter("connecting", "starting trocar bench-sim")
        o.child = BenchSimChild(
            args.bench_sim, duration_s=opts.duration_s + 4 * opts.connect_timeout_s + _BENCH_START_S
        )
        tracker = o.child.address(_BENCH_START_S, stages.note)
        stages.note(f"bench-sim (pid {o.child.pid}) serving on {tracker[0]}:{tracker[1]}")
    else:
        stages.enter("connecting", f"tracker igtl://{tracker[0]}:{tracker[1]}")
    o.tracker = IgtlClient(*tracker, expected_period_s=None)
    o.master = IgtlClient(*args.master, expected_period_s=None) if args.master else None
    if args.camera_index is not None:
        from trocar.bench import OpenCVStereoCamera

        o.cam = OpenCVStereoCamera(args.camera_index)
    wait_connected({"tracker": o.tracker, **({"master": o.master} if o.master else {})}, opts.connect_timeout_s, stages)
    early: list = []  # what came with BenchSimInfo (bench-sim's CameraCalibration is sent once, at connect)
    geo = args.geo
    if geo is None:
        geo = geometry_from_bench(o.tracker, opts.devices["info"], opts.T_world_tracker, opts.connect_timeout_s, early)
    robot = args.robot if args.robot is not None else f"igtl://{tracker[0]}:{tracker[1]}"  # the bench's own
    if robot == "sim":
        say(
            "live: warning: --robot sim: the loop is open (a simulated wrist in this process moves; the tracker's "
            "bench does not): for the bench's robot give --robot igtl://HOST:PORT, or leave --robot out with bench-sim"
        )
    o.robot = _open_robot(robot, geo, opts.devices, opts.T_world_tracker, args)
    if args.publish or args.scene_serve or args.foxglove is not None or args.config.get("mcap"):
        from trocar.bench._watch_process import WatchProcess  # the child's program: not imported by trocar.bench

        o.watch = WatchProcess(
            publish=args.publish,
            scene_serve=args.scene_serve,
            foxglove=args.foxglove,
            mcap_path=run.path / "mcap" / "live.mcap" if args.config.get("mcap") else None,
            columns=_columns(),
            scene=dict(geo.scene(), controller=opts.controller),
            say=say,
        )
        for what, where in o.watch.addresses.items():
            if where:
                stages.note(f"{what}: {where}")
    o.table = TableStream(run, "ticks", _columns())
    loop = LiveLoop(
        o.tracker,
        o.robot,
        geo,
        replace(opts, camera=o.cam),
        master=o.master,
        watch=o.watch,
        stages=stages,
        table=o.table,
    )
    loop.offer_connect_messages(early)
    return loop


def _columns() -> tuple[str, ...]:
    from trocar.bench import LIVE_COLUMNS

    return LIVE_COLUMNS


def _headline(loop, summary: dict, run) -> str:
    """The run in one line: why it ended, updates and rate, latency, fallbacks, safety, incursion, surface."""
    lat = summary["latency_rx_to_servo_ms"]
    # the incursion beyond the true wall where the bench streams it (bench-sim), else beyond the wall enforced
    inc = summary.get("incursion_true") or summary.get("incursion_enforced")
    return (
        f"live: {loop.reason} after {summary['duration_s']:.2f} s: {summary['updates']} updates "
        f"({summary['update_rate_hz']:.1f} Hz), "
        f"tracker->servo_cp median {_ms(lat['median'])} ms p99 {_ms(lat['p99'])} ms, "
        f"fallbacks {summary['fallbacks'] or 'none'}, "
        f"safety {summary['safety_events'] or 'none'}"
        + (f", max incursion {inc['max_depth_mm']:.2f} mm ({inc['wall']} wall)" if inc else "")
        + (
            f", surface {summary['surface']['updates']} updates ({summary['surface']['lost']} lost)"
            if "surface" in summary
            else ""
        )
        + f"; run directory {run.path}"
    )


def _ms(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def _write(run, loop, mcap: bool = False, table=None) -> dict:
    """``ticks.parquet`` (the streamed table closed into it), ``summary.json`` and, with ``mcap``, the MCAP log."""
    trace = loop.table()
    if table is not None:
        table.close(trace.columns)
    else:
        run.write_table("ticks", trace.columns)
    loop.close_watchers()  # the publisher and the view closed: the MCAP file finished
    summary = dict(loop.summary(), scene=trace.scene)
    path = run.path / "mcap" / "live.mcap"
    if mcap and path.exists():
        from trocar.io.mcap import read_mcap

        run.register_file("mcap/live.mcap")
        summary["mcap"] = {
            "file": "mcap/live.mcap",
            "messages": len(read_mcap(path, with_data=False).messages),
            "bytes": path.stat().st_size,
        }
    run.write_summary(summary)
    return summary


def _open_robot(spec: str, geo, devices: dict, T_world_tracker, args: _LiveArgs):
    """The robot backend of ``spec`` (``--robot``), with the options of ``args`` it takes."""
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
            peer_timeout_s=args.robot_timeout,
            authority=args.robot_authority,
            pumped=True,  # read by the loop's own (real-time) thread: a reader thread of normal priority starves
        )
    if spec.startswith("dxl:"):
        if args.kinematics is None:
            raise ValidationError(
                "Expected --kinematics module:attribute with --robot dxl:... (the controller commands Cartesian poses)"
            )
        return open_robot(spec, ids=args.ids, kinematics=args.kinematics)
    return open_robot(spec)


@dataclass(frozen=True)
class _ScenarioArgs:
    """What ``live --scenario haptic|cooperative`` uses of live's options (the others are flexion's)."""

    scenario: str
    fixture: str
    robot: str | None  # igtl://HOST:PORT of the device (None: the --bench-sim child)
    bench_sim: bool
    bench_args: str | None
    duration_s: float
    out: Path | None
    force: bool
    rt: bool
    cpu: int | None
    robot_timeout_s: float
    connect_timeout_s: float
    status: bool


def _scenario_child(args: _ScenarioArgs, out: Path, stages):
    """The ``--bench-sim --scenario S`` child (its run directory ``<out>/bench-sim``) and the device's address."""
    from trocar.bench import BenchSimChild

    if args.robot is not None:
        raise ValidationError("Expected no --robot with --bench-sim (the child bench is the device)")
    extra = bench_child_args(True, None, None, None, None, args.bench_args)
    child_args = ("--scenario", args.scenario, "--out", str(out / "bench-sim"))
    if args.scenario == "cooperative" and args.fixture != "free":
        child_args += ("--task", args.fixture)  # the synthetic operator does the task the fixture guides
    child_args += extra
    stages.enter("connecting", f"starting trocar bench-sim --scenario {args.scenario}")
    child = BenchSimChild(child_args, duration_s=args.duration_s + 4 * args.connect_timeout_s + _BENCH_START_S)
    try:
        host, port = child.address(_BENCH_START_S, stages.note)
    except BaseException:
        child.stop()
        raise
    stages.note(f"bench-sim (pid {child.pid}) serving on {host}:{port}")
    return child, f"igtl://{host}:{port}"


def _run_haptic(args: _ScenarioArgs) -> int:
    """``live --scenario haptic``: the virtual wall against a haptic device (``trocar.bench.run_haptic_live``); with
    ``--bench-sim`` the bench's own summary (the round trip it sees, the device's truth) joins ``summary.json``."""
    import json

    from trocar.bench import open_haptic_robot, run_haptic_live
    from trocar.runner import RunDirectory, RunStages

    if not args.bench_sim:
        check_robot(args.robot, None)
        if args.robot is None or not args.robot.startswith("igtl://"):
            raise ValidationError(
                f"Expected --robot igtl://HOST:PORT (the haptic device) or --bench-sim, got {args.robot!r}"
            )
    out = out_directory(args.out, args.force)
    config = {k: v for k, v in vars(args).items() if k not in ("out", "fixture")}
    run = RunDirectory(out, command=shlex.join(["trocar", *sys.argv[1:]]), config=config, seed=0)
    stages = RunStages(run, say if args.status else None, prefix="live", names=("connecting", "running", "stopping"))
    child, child_exit, summary = None, None, None
    try:
        if args.bench_sim:
            child, address = _scenario_child(args, out, stages)
        else:
            address = args.robot
            stages.enter("connecting", address)
        robot = open_haptic_robot(
            address, peer_timeout_s=args.robot_timeout_s, connect_timeout_s=args.connect_timeout_s
        )
        stages.enter("running", f"the wall rendered here, 1 kHz from {address}")
        rt_kw = dict(sched_fifo_priority=50, mlockall=True, gc_freeze=True) if args.rt else {}
        code, summary = run_haptic_live(robot, args.duration_s, run=run, say=say, cpu=args.cpu, **rt_kw)
        stages.enter("stopping", summary["ended"] or "")
    except BaseException as exc:
        if child is not None:
            child.stop()
        run.finish("failed", error=f"{type(exc).__name__}: {exc}")
        raise
    if child is not None:
        child_exit = child.stop()
        bench_summary = out / "bench-sim" / "summary.json"
        if bench_summary.exists():
            b = json.loads(bench_summary.read_text())
            keep = ("round_trip_ms", "truth", "counts", "t_start_s")
            summary["bench"] = {k: b.get(k) for k in keep}
            run.write_summary({k: v for k, v in summary.items() if k != "timing"})
    run.finish(
        "ok" if code == 0 else ("fault" if code == 3 else "interrupted"),
        reason=summary["reason"],
        exit_code=code,
        timing=summary["timing"],
        **({"bench_sim": {"pid": child.pid, "command": child.command, "exit_code": child_exit}} if child else {}),
    )
    rtt = (summary.get("bench") or {}).get("round_trip_ms") or {}
    pas = summary["passivity"]
    typer.echo(
        f"live (haptic): {summary['reason']} after {summary['duration_s']:.2f} s: "
        f"{summary['samples']} samples rendered, "
        f"max penetration {_mm(summary['max_penetration_mm'])} mm, observer energy {_mm(pas['energy_final_mj'])} mJ "
        f"(min {_mm(pas['energy_min_mj'])}), render p99 {_ms(summary['render_ms']['p99'])} ms, bench round trip p99 "
        f"{_ms(rtt.get('p99'))} ms; run {out}"
    )
    return code


def _mm(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def _run_cooperative(args: _ScenarioArgs) -> int:
    """``live --scenario cooperative``: helper R's ``trocar.bench.run_cooperative_live`` (imported when asked for)."""
    try:
        from trocar.bench import check_fixture, run_cooperative_live
    except ImportError:
        raise ValidationError("Expected --scenario flexion or haptic: the cooperative loop is not built yet") from None
    check_fixture(args.fixture)
    child = None
    robot = args.robot
    if args.bench_sim:
        from trocar.runner import RunStages

        out = out_directory(args.out, args.force)
        child, robot = _scenario_child(args, out, RunStages(None, say if args.status else None, prefix="live"))
        args = replace(args, out=out, force=True)
    elif robot is None:
        raise ValidationError("Expected --robot igtl://HOST:PORT (the cooperative arm) or --bench-sim")
    try:
        result = run_cooperative_live(
            robot,
            fixture=args.fixture,
            duration_s=args.duration_s,
            out=args.out,
            force=args.force,
            connect_timeout_s=args.connect_timeout_s,
            peer_timeout_s=args.robot_timeout_s,
            rt=args.rt,
            command=shlex.join(["trocar", *sys.argv[1:]]),
        )
    finally:
        if child is not None:
            child.stop()
    return result.exit_code
