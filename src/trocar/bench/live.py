"""``trocar live``: the flexion controllers of Beasley & Howe on the wall clock, against a live tracker and a robot.

The loop is the in-process flexion bench's diagram (Fig. 3) from the same builder
(:func:`trocar.sim.flexion.loop.build_flexion_loop`) with its plant side swapped for boundary blocks
(:class:`~trocar.bench._live_diagram.LiveFlexionBench`): the tip controller
(:class:`~trocar.control.TipController` of the chosen variant, Flex-Track by default), the forbidden-region wall
(:class:`~trocar.control.ForbiddenRegionSystem`) in front of it and the safety monitor
(:class:`~trocar.control.SafetyMonitor`) behind it, run by :class:`~trocar.system.RealTimeExecutor`::

    tracker (TrackerFrameSource: one TrackerFrame per tip update) --t_rx_s, t_tip_s--> robot (RobotStateSource)
    tracker --p_master_world--> fixture -> controller -> request -> safety   (trocar.sim.tip_chain)
    tracker --tip, tangents--> controller <--wrist at the tip's sample time (docs/live.md), its time-- robot
    safety --state, setpoint--> command (RobotCommandSink: robot.servo_cp)
    tracker, robot, fixture, controller, safety, command --> record (LiveRecordSink: the per-tick table)
    heartbeat (periodic): the executor's tick, at which the watchdogs and the status line run

With ``wall="tracked"`` the fixture is :class:`~trocar.control.TrackedSurfaceSystem`, the wall beneath the
stereo-tracked surface (:class:`SurfaceFeed`: IMAGE pairs over the wire or :class:`OpenCVStereoCamera`
-> :class:`~trocar.perception.SurfaceTrackerSystem` -> the patch near the desired tip, injected into the
``surface`` source with the next frame); the surface update runs after the tip's update of the same poller
callback.

I/O edge (this module): the tracker's OpenIGTLink client is read by the executor's poller as soon as
a message arrives; each new tip sample (valid or not) becomes one :class:`~trocar.io.igtl.TrackerFrame` (the
latest master, wrist tangent and true tip beside it) injected into ``tracker`` after the robot's link was read
(:meth:`~trocar.system.Robot.update`), so the outer loop runs once per tracker update, not at the next tick.

Safety rules (the safety monitor's and the controller's, as documented in :mod:`trocar.control`):

- a stale or invalid tip sample: the controller's Track -> Calculate (and Flex -> Straight) fallback
  (``fallback = "tip_invalid"`` in the table);
- a wrist sample (the robot's ``measured_cp``) older than the watchdog (30 ms): HOLD (the setpoint stays);
- a tracking-error FAULT of the monitor: the robot is disabled and the run ends (exit 3), unless
  ``interactive``, where Enter acknowledges the fault and re-enables (as the dVRK's console);
- a lost tracker (connection closed, or no message for ``tracker_timeout_s``), a lost robot (its own
  FAULT: :mod:`trocar.bench`), SIGINT / SIGTERM: the robot is disabled (hold; torque off for a
  Dynamixel chain) and the run directory says why.

Where it lives: this module holds the loop (:class:`LiveLoop`: its I/O edge, supervision and run) and re-exports
the rest, each in a module of one concept: the bench as the controller knows it (``_live_geometry``:
:class:`LiveGeometry`, :class:`StereoCalibration`, :func:`load_registration`), the stereo surface feed
(``_live_surface``: :class:`SurfaceFeed`, :class:`OpenCVStereoCamera`), the options (``_live_options``), the
plant side and its sinks (``_live_diagram``), the kernels' warm-up (``_live_warm_up``) and
the per-tick table and summary (``_live_results``).
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np

from trocar.bench._live_diagram import LiveFlexionBench, build_live_diagram
from trocar.bench._live_geometry import LiveGeometry, StereoCalibration, load_registration
from trocar.bench._live_options import DEFAULT_DEVICES, LiveOptions
from trocar.bench._live_results import COLUMNS, live_summary, live_table
from trocar.bench._live_start import wait_for_peers, warm
from trocar.bench._live_surface import OpenCVStereoCamera, SurfaceFeed, parse_camera, surface_message
from trocar.bench._live_warm_up import warm_up_codec, warm_up_controller, warm_up_surface
from trocar.bench._live_watch import LiveWatch
from trocar.errors import ValidationError
from trocar.io.igtl import TrackerFrame
from trocar.system._robot_values import OperatingState, RobotError

__all__ = [
    "DEFAULT_DEVICES",
    "EXIT_FAULT",
    "EXIT_OK",
    "LiveGeometry",
    "LiveLoop",
    "LiveOptions",
    "OpenCVStereoCamera",
    "StereoCalibration",
    "SurfaceFeed",
    "load_registration",
    "parse_camera",
]

EXIT_OK, EXIT_FAULT, EXIT_SIGINT, EXIT_SIGTERM = 0, 3, 130, 143

#: The tracker's devices (by role) read from the tracker's connection besides the master: the true tip and the true
#: wall are evaluation only (bench-sim streams them; a real bench does not), never inputs of a controller.
_TRACKER_KEYS = ("tip", "wrist_sensor", "truth", "truth_wall")


_STATE = COLUMNS.index("safety_state")  # the safety monitor's state in a row of the table


class LiveLoop:
    """The live run: tracker in, controller diagram, robot out (see the module docstring).

    Parameters
    ----------
    tracker : IgtlClient
        Connected (or connecting) to the tracker's server; pumped by the executor (no thread).
    robot : trocar.system.Robot
        Enabled and homed by :meth:`run`.
    geometry : LiveGeometry
    options : LiveOptions
    master : IgtlClient, optional
        Another server for the master (default: the tracker's connection carries it).
    publisher : IgtlScenePublisher, optional
        The scene to 3D Slicer (:func:`~trocar.io.igtl.open_scene_publisher`).
    view : LiveView, optional
        The live Foxglove view and / or the run's MCAP log (:class:`~trocar.io.mcap.LiveView`).
    watch : optional
        The watchers instead of ``publisher`` and ``view`` in this process: e.g. a
        :class:`~trocar.bench._watch_process.WatchProcess` (the same interface, in a process of its own).
    stream : file, optional
        Where the status lines go (default stderr).
    stages : RunStages, optional
        The run's start-up stages (:mod:`trocar.bench._live_start`), already in ``connecting`` when the caller
        opened the connections; default: stages of their own, said on ``stream``.
    table : TableStream, optional
        Where each row of the per-tick table goes as it is made (:class:`~trocar.runner.TableStream`: on disk at
        most 0.5 s later, so a crash loses at most that); default: kept in memory only (:attr:`rows`).
    """

    def __init__(
        self,
        tracker,
        robot,
        geometry: LiveGeometry,
        options: LiveOptions | None = None,
        *,
        master=None,
        publisher=None,
        view=None,
        watch=None,
        stream=None,
        stages=None,
        table=None,
    ):
        options = LiveOptions() if options is None else options
        _check_options(options)
        self.tracker, self.robot, self.geo, self.options = tracker, robot, geometry, options
        self.master = master
        self.publisher = publisher
        self.watch = watch if watch is not None else LiveWatch(publisher, view, self._say)
        self.watch_stats: dict | None = None  # close_watchers()' counts, for the summary
        self.stream = stream if stream is not None else sys.stderr
        if stages is None:
            from trocar.runner import RunStages

            stages = RunStages(None, self._say if options.status else None)
        self.stages = stages
        self._sources = self._tracker_sources()
        self.surface_feed = (
            SurfaceFeed(options.camera_calibration, options.T_world_tracker) if options.wall == "tracked" else None
        )
        self._init_counts()
        if table is not None:  # its rows are the table's (kept in memory too, for the summary)
            self.rows = table.rows
        bench = LiveFlexionBench(robot, geometry, options, self.exec_time, lambda: self.executor.now(),
                                 table.append if table is not None else self.rows.append, self.watch)  # fmt: skip
        self.diagram = build_live_diagram(bench)
        self.executor = self._executor()

    def _tracker_sources(self) -> dict:
        """The tracker's devices (tip, wrist sensor, truth; the master on its own connection if given) as sources
        of samples in the world frame."""
        from trocar.io.igtl._tracker import IgtlTrackerSource

        dev, T, tracker, master = self.options.devices, self.options.T_world_tracker, self.tracker, self.master
        mk = lambda name, client: IgtlTrackerSource("igtl://x:1", dev[name], T_world_tracker=T, client=client)
        sources = {k: mk(k, tracker) for k in _TRACKER_KEYS}
        sources["master"] = mk("master", master if master is not None else tracker)
        return sources

    def _executor(self):
        """The wall-clock executor of the diagram, with the tracker's connections polled."""
        from trocar.system import RealTimeExecutor

        executor = RealTimeExecutor(self.diagram, **self.options.executor)
        # read the moment a message arrives; also every 5 ms, readable or not (reconnection, dead peers). Only the
        # poller pumps the tracker's client: a pump elsewhere would read messages the select then never sees
        executor.add_poller(self._fds, self._on_ready, every_s=0.005)
        return executor

    def _init_counts(self) -> None:
        """The table, the counters and the loop's state before the first update."""
        self.rows: list[tuple] = []
        self.reason: str | None = None
        self.exit_code = EXIT_OK
        self.fault_t_monotonic_s: float | None = None
        self.fault_acknowledged = 0
        self.last_fault_reason: str | None = None
        self.latest: dict[str, Any] = {}  # the newest sample of each tracker device (by role)
        self._running = False  # until armed: samples are collected (waiting), not injected
        self._last_tracker_rx = None
        self._last_tip_rx = None
        self._awaiting_ack = False
        self._next_status = 0.0
        self.tips_superseded = 0

    # ------------------------------------------------------------------ clock
    def exec_time(self, t_monotonic_s: float) -> float:
        return self.executor.to_time(int(round(t_monotonic_s * 1e9)))

    # ------------------------------------------------------------------ input
    def clients(self) -> list:
        """The tracker's client, and the master's when it has its own."""
        return [self.tracker] + ([self.master] if self.master is not None else [])

    def _fds(self):
        """Every socket the loop reads: the tracker's (and master's) clients, and a pumped robot's link."""
        fds = [fd for c in self.clients() for fd in c.fds()]
        if getattr(self.robot, "pumped", False):
            fds.extend(self.robot.fds())
        return fds

    def collect(self, t: float) -> None:
        """Read what the clients received (pumped by the caller) into :attr:`latest`, feeding nothing to the
        controller: the waiting stage's read, in which the start-up backlog is superseded."""
        self._on_ready(t)

    def required_samples(self) -> tuple[str, ...]:
        """The tracker devices (by role) whose first valid sample the run waits for: the tip and the master, and
        the wrist sensor's tangent for the Flex controllers."""
        return ("tip", "master") + (("wrist_sensor",) if self.options.controller.startswith("flex") else ())

    def _on_ready(self, t: float) -> None:
        new_tip = False
        running = self._running
        if getattr(self.robot, "pumped", False):
            self.robot.update()  # reads its link (measured_cp, the authority's reports) in this thread
        info_device = self.options.devices["info"]
        dev = self.options.devices
        images = {dev.get("left_image", "LeftImage"): "left", dev.get("right_image", "RightImage"): "right"}
        feed = self.surface_feed
        for c in self.clients():
            c.pump(0.0)
            keys = (
                ("master",) if c is self.master else (_TRACKER_KEYS + (() if self.master is not None else ("master",)))
            )
            by_device = {self._sources[k].device: k for k in keys}
            recs = c.drain()
            for k in keys:  # the clock offsets from the whole batch first: a backlog keeps its capture times
                self._sources[k].observe_clock(recs)
            for rec in recs:
                self._last_tracker_rx = t
                name = rec.message.device_name
                key = by_device.get(name)
                if key is None:
                    if name == info_device:
                        self.latest["info"] = rec.message.content
                    elif feed is not None and c is self.tracker:
                        self._surface_message(rec, images)
                    continue
                s = self._sources[key].sample_from(rec)
                if s is None:  # another type, or units refused (counted by the source)
                    continue
                if key == "tip" and running:
                    if new_tip:  # the previous tip of this burst gets its own update (with what came after it) ...
                        prev = self.latest["tip"]
                        if t - self.exec_time(prev.t_s) <= self.options.watchdog_s:
                            self._inject(t)
                        else:  # ... unless it is already older than the watchdog (a backlog): superseded, counted
                            self.tips_superseded += 1
                    new_tip = True
                    self.latest["tip"] = s
                    self._last_tip_rx = self.executor.to_time(rec.rx_ns)
                elif key == "tip" or s.valid:
                    self.latest[key] = s
        if new_tip:
            self._inject(t)
        if feed is not None:
            self._surface_step(t, update=running)

    def _surface_message(self, rec, images: dict) -> None:
        """An IMAGE of the pair, the CameraCalibration STRING or the LeftCameraToTracker TRANSFORM, to the feed."""
        surface_message(
            self.surface_feed, rec, images, self.options, self._sources["tip"].clock.offset_s, self.exec_time, self._say
        )

    def offer_connect_messages(self, records) -> None:
        """Messages read before the loop was built (e.g. with ``BenchSimInfo`` at connect): the camera's
        calibration and pose are kept (they are sent once); the rest is stale by now and dropped."""
        if self.surface_feed is None:
            return
        dev = self.options.devices
        keep = (dev.get("calibration", "CameraCalibration"), dev.get("camera", "LeftCameraToTracker"))
        for rec in records:
            if rec.message.device_name in keep:
                self._surface_message(rec, {})

    def _surface_step(self, t: float, update: bool = True) -> None:
        """The camera's newest pair taken, and at most one surface update per call (``update``: armed), after the
        tip's update (off the tip path)."""
        feed = self.surface_feed
        cam = self.options.camera
        if cam is not None:
            got = cam.take()
            if got is not None:
                t_grab, n, left, right = got
                feed.offer("left", n, self.exec_time(t_grab), left)
                feed.offer("right", n, self.exec_time(t_grab), right)
        if update and feed.pending():
            master = self.latest.get("master")
            feed.update(master.p_m if master is not None else None, t)
            if self.watch.wants_surface:
                p = master.p_m if master is not None else None
                self.watch.surface(t, feed.view_points(p), feed.last_pair, feed.calibration)

    def _inject(self, t: float) -> None:
        """One update: the robot's link read (its watchdogs applied), then the newest tip with the latest of the other
        tools injected as one frame (and with ``wall="tracked"`` the latest surface patch before it), stepped at once."""
        L = self.latest
        master = L.get("master")
        robot = self.robot
        robot.update()
        if master is None or not (
            robot.last_measured_cp.valid or math.isfinite(self.diagram.output("robot").t_wrist_s)
        ):
            return  # not armed yet: no desired tip or no wrist
        frame = TrackerFrame.from_samples(
            self._last_tip_rx if self._last_tip_rx is not None else t,
            L.get("tip"), L.get("wrist_sensor"), master, L.get("truth"), L.get("truth_wall"), self.exec_time,
        )  # fmt: skip
        if self.surface_feed is not None:
            self.diagram.inject("surface", t, self.surface_feed.patch)  # held for the frame's update
        # the executor's inject: this frame is handled now, on its own (diagram.inject would hold it to the end of
        # the callback, and two tips of one burst would reach the controller as one)
        self.executor.inject("tracker", t, frame)

    # ------------------------------------------------------------------ counts (the record and command sinks')
    @property
    def fallbacks(self) -> dict[str, int]:
        """The controller's fallbacks by kind (counted by the record sink)."""
        return self.diagram.system("record").fallbacks

    @property
    def safety_events(self) -> dict[str, int]:
        return self.diagram.system("record").safety_events

    @property
    def latency_ms(self) -> list[float]:
        """Tracker message received -> ``servo_cp`` sent, per command (ms)."""
        return self.diagram.system("record").latency_ms

    @property
    def conservative_updates(self) -> int:
        return self.diagram.system("record").conservative_updates

    @property
    def conservative_exits(self) -> int:
        return self.diagram.system("record").conservative_exits

    @property
    def servo_sent(self) -> int:
        return self.diagram.output("command").sent

    @property
    def servo_failed(self) -> int:
        return self.diagram.output("command").failed

    # ------------------------------------------------------------------ supervision
    def _fault(self, reason: str) -> None:
        """The first cause is kept (a dying bench is seen by the tracker and the robot at once)."""
        if self._awaiting_ack or self.reason is not None:
            return
        self.fault_t_monotonic_s = time.monotonic()
        self.robot.fault(reason)
        if self.options.interactive:
            self._awaiting_ack = True
            self.last_fault_reason = reason
            self._say(f"FAULT: {reason}; press Enter to acknowledge and re-enable")
            return
        self.reason = f"fault: {reason}"
        self.exit_code = EXIT_FAULT
        self.executor.stop("fault")

    def _acknowledge(self, t: float) -> None:
        try:
            line = sys.stdin.readline()
        except (OSError, ValueError):
            line = ""
        if not self._awaiting_ack or line == "":
            return
        m = self.robot.measured_cp()
        p = np.array(m.p_world) if m.valid else self.diagram.output("robot").p_wrist_world
        try:
            self.robot.enable()
        except RobotError as exc:
            self._say(f"cannot re-enable: {exc}")
            return
        if np.isfinite(p).all():
            self.diagram.system("safety").acknowledge(p)
        self.diagram.system("controller").reset()
        self.diagram.system("command").acknowledge()
        self._awaiting_ack = False
        self.fault_acknowledged += 1
        self._say("fault acknowledged: re-enabled")

    def _watch(self, t: float, diagram) -> bool:
        """After each heartbeat tick: the command sink's faults (a safety monitor's FAULT, a refused ``servo_cp``:
        the robot is already on hold), the robot's own watchdog, the lost-tracker checks, the status line."""
        sink_fault = self.diagram.output("command").fault_reason
        if sink_fault and not self._awaiting_ack and self.reason is None:
            self._fault(sink_fault)
        if self.robot.update() is OperatingState.FAULT and not self._awaiting_ack and self.reason is None:
            self._fault(f"robot: {self.robot.fault_reason}")
        if not self.tracker.connected:
            self._fault("lost tracker: connection closed")
        elif self._last_tracker_rx is not None and t - self._last_tracker_rx > self.options.tracker_timeout_s:
            self._fault(f"lost tracker: no message for {1e3 * (t - self._last_tracker_rx):.0f} ms")
        if self.options.status and t >= self._next_status:
            self._next_status = t + self.options.status_period_s
            self._status(t)
        return False

    def _say(self, text: str) -> None:
        try:
            self.stream.write(text + "\n")
            self.stream.flush()
        except (OSError, ValueError):
            pass

    def _status(self, t: float) -> None:
        n = len(self.rows)
        rate = n / t if t > 0 else 0.0
        late = self.executor.tick_log["lateness_s"][-500:].tolist()
        p99 = 1e3 * float(np.percentile(late, 99)) if late else float("nan")
        state = self.rows[-1][_STATE] if self.rows else "-"
        fb = ",".join(f"{k}:{v}" for k, v in self.fallbacks.items()) or "none"
        lat = f"{np.median(self.latency_ms[-500:]):.2f}" if self.latency_ms else "-"
        surf = ""
        if self.surface_feed is not None:
            c = self.surface_feed.counts
            conservative = self.diagram.system("record").was_conservative
            surf = f"  surface {c['updates']} ({c['lost']} lost){' CONSERVATIVE' if conservative else ''}"
        self._say(
            f"live t={t:6.1f} s  {rate:5.1f} Hz  lateness p99 {p99:.2f} ms  rx->servo {lat} ms  {state}  "
            f"robot {self.robot.last_state.value}  fallbacks {fb}{surf}"
        )

    # ------------------------------------------------------------------ run
    def warm_up(self) -> dict:
        """Compile (or load) every kernel the loop calls, on synthetic inputs, then reset the controller
        (:mod:`trocar.bench._live_warm_up`): the codec, the scene publisher, the surface tracker, the controller's
        flexed fit, Jacobian and straight fallback. Returns the fallbacks the controller saw."""
        warm_up_codec()
        self.watch.warm_up()
        if self.surface_feed is not None:
            warm_up_surface()
        return warm_up_controller(self.diagram.system("controller"), self.geo)

    def start(self) -> None:
        """The stages after ``connecting`` (the caller's: the connections and the geometry come first): warming
        (the kernels, then the real-time options), waiting (the backlog superseded, each peer's first complete
        sample), armed (:meth:`arm`). See :mod:`trocar.bench._live_start`."""
        self.stages.enter("warming")
        warm(self, self.stages)
        self.stages.enter("waiting")
        waited = wait_for_peers(self, self.options.connect_timeout_s, self.stages)
        self.stages.note(f"every peer has delivered ({waited:.2f} s)")
        try:
            self.arm()
        except RobotError as exc:  # e.g. command authority refused: a fault of the robot, not a failed start
            self._fault(f"robot: {exc}")

    def arm(self) -> None:
        """Enable (and home if needed) the robot; the safety monitor's setpoint is where the robot is (as after
        an acknowledged fault), not the bench's nominal start."""
        self.robot.enable()
        if not self.robot.is_homed:
            self.robot.home()
        m = self.robot.measured_cp()
        if not m.valid:
            raise RobotError(f"{self.robot.name} reports no valid measured_cp after enable")
        self.diagram.system("safety").acknowledge(np.array(m.p_world))
        if self.surface_feed is not None:
            self.surface_feed.drop_pending()  # stamped before the run's clock starts: the run tracks new pairs
        self._running = True  # from now on a tip sample is an update of the loop
        self.stages.enter("armed", f"{self.robot.name} enabled")

    def run(self) -> int:
        """Run for the duration (or until a fault or a signal); the robot is disabled at the end and the
        real-time options put back."""
        if self.options.interactive:
            try:
                self.executor.add_reader(sys.stdin, self._acknowledge)
            except (OSError, ValueError, AttributeError):
                pass
        # the tracker's watchdog arms now (its peer has delivered: the waiting stage); times before the run's
        # clock started are on another base
        self._last_tracker_rx, self._last_tip_rx, self._running = 0.0, None, True
        if self.reason is None:  # not already faulted while arming
            self.stages.enter("running")
        try:
            if self.reason is None:
                self.executor.run(self.options.duration_s, until=self._watch)
        finally:
            self._running = False
            self.stages.enter("stopping", self.executor.stop_reason or "")
            try:
                self.robot.disable()
            finally:
                self.executor.release_realtime()
        sr = self.executor.stop_reason
        if self.reason is None:
            self.reason = {
                "duration": "duration",
                "SIGINT": "interrupted (SIGINT)",
                "SIGTERM": "terminated (SIGTERM)",
            }.get(sr, str(sr))
            self.exit_code = {"SIGINT": EXIT_SIGINT, "SIGTERM": EXIT_SIGTERM}.get(sr, EXIT_OK)
        return self.exit_code

    def close_watchers(self) -> dict:
        """Close the publisher and the view (the MCAP file finished); their counts, kept for the summary."""
        if self.watch_stats is None:
            self.watch_stats = self.watch.close()
        return self.watch_stats

    # ------------------------------------------------------------------ results
    def table(self):
        """The per-tick table (one row per outer-loop update), with the flexion study's column names."""
        return live_table(self.rows, self.geo, self.options.controller)

    def summary(self) -> dict:
        """Headline numbers: updates, rate, fallbacks, safety events, latency, incursion (with truth)."""
        return live_summary(self, self.table())


def _check_options(options: LiveOptions) -> None:
    """The wall and the controller variant are known ones."""
    from trocar.control.flexion import VARIANTS

    if options.wall not in ("known", "tracked"):
        raise ValidationError(f"Expected --wall in ('known', 'tracked'), got {options.wall!r}")
    if options.controller not in VARIANTS:
        raise ValidationError(f"Expected --controller in {tuple(VARIANTS)}, got {options.controller!r}")
