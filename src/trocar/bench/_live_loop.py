"""``trocar live``: the flexion controllers of Beasley & Howe on the wall clock, against a live tracker and a robot.

The loop is the in-process flexion bench's diagram (Fig. 3) from the same builder
(:func:`trocar.sim.flexion.loop.build_flexion_loop`) with its plant side swapped for boundary blocks
(:class:`~trocar.bench.LiveFlexionBench`): the tip controller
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

The start, stage by stage (:class:`~trocar.runner.RunStages`): connecting, warming, waiting, armed.

- **connecting** (:func:`wait_connected`, :func:`geometry_from_bench`, called before the loop is built): each
  peer's connection, then the bench's geometry from ``BenchSimInfo`` (trocar bench-sim sends it at connect)
  unless ``--geometry`` gave it. A peer that does not appear is one line (:class:`PeerError`): which peer, how
  long it was waited for, what to check.
- **warming** (:func:`warm`): every compiled kernel the loop will call compiled (or loaded from numba's cache)
  on synthetic inputs and run once (:func:`warm_up_codec`, :func:`warm_up_surface`, :func:`warm_up_controller`:
  a cold cache must not cost the first ticks, 1.5-4.5 s on a loaded machine: a lost tracker), then the
  real-time options applied (``mlockall`` stalls the whole process for 100-200 ms: it must happen before any
  watchdog is armed). On an empty numba cache this takes seconds to a minute, and the status line says so.
- **waiting** (:func:`wait_for_peers`): what queued while warming (the start-up backlog) is read and superseded,
  never fed to the controller; then the first complete, fresh sample of each peer is awaited: the tip, the
  wrist sensor (Flex controllers), the master, the robot's ``measured_cp``, and with ``--wall tracked`` a stereo
  pair with its calibration.
- **armed** (:meth:`LiveLoop.arm`): the robot enabled, holding where it is.

The watchdogs arm after this: the tracker's at the first tick of the run (its peer has delivered by then), the
robot's at ``enable`` (after its first valid sample).

One concept, the live run from its first connection to its stop: the loop (:class:`LiveLoop`: its I/O edge,
supervision and run) and its start, whose stages read and drive the loop's state. The rest of ``trocar live``
is in modules of one concept each, all reached through :mod:`trocar.bench`: the run's configuration
(``_live_config``: :class:`~trocar.bench.LiveOptions`, :class:`~trocar.bench.LiveGeometry`,
:class:`~trocar.bench.StereoCalibration`), the stereo surface feed (``_live_surface``), the plant side and its
sinks (``_live_diagram``), the per-tick table and summary (``_live_results``) and the watchers (``_live_watch``,
``_watch_process``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

import numpy as np

from trocar.bench._live_config import LiveGeometry, LiveOptions
from trocar.bench._live_diagram import LiveFlexionBench, build_live_diagram
from trocar.bench._live_results import LIVE_COLUMNS, live_summary, live_table
from trocar.bench._live_surface import SurfaceFeed, surface_message
from trocar.bench._live_watch import LiveWatch
from trocar.errors import TrocarError, ValidationError
from trocar.io.igtl import TrackerFrame
from trocar.system import OperatingState, RobotError

EXIT_OK, EXIT_FAULT, EXIT_SIGINT, EXIT_SIGTERM = 0, 3, 130, 143

#: The tracker's devices (by role) read from the tracker's connection besides the master: the true tip and the true
#: wall are evaluation only (bench-sim streams them; a real bench does not), never inputs of a controller.
_TRACKER_KEYS = ("tip", "wrist_sensor", "truth", "truth_wall")


_STATE = LIVE_COLUMNS.index("safety_state")  # the safety monitor's state in a row of the table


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
        ``WatchProcess`` (the same interface, in a process of its own, as ``trocar live`` runs them:
        ``trocar.bench._watch_process``, the child's program).
    stream : file, optional
        Where the status lines go (default stderr).
    stages : RunStages, optional
        The run's start-up stages (the module docstring), already in ``connecting`` when the caller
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
        self._robot_pumped = bool(getattr(robot, "pumped", False))  # read in this thread (docs: _on_ready)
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
        #: the current update's stamps (executor time, s): readable, decoded, sample complete, then the fixture,
        #: controller and safety monitor stepped (:data:`~trocar.bench._live_results.STAGE_COLUMNS`, written in
        #: place: the record sink reads this list when it makes the row)
        self.stage_s = [math.nan] * 6
        if table is not None:  # its rows are the table's (kept in memory too, for the summary)
            self.rows = table.rows
        bench = LiveFlexionBench(
            robot,
            geometry,
            options,
            self.exec_time,
            lambda: self.executor.now(),
            table.append if table is not None else self.rows.append,
            self.watch,
            stages=self.stage_s,
        )
        self.diagram = build_live_diagram(bench)
        self.executor = self._executor()
        self._chain = self._event_chain()

    def _tracker_sources(self) -> dict:
        """The tracker's devices (tip, wrist sensor, truth; the master on its own connection if given) as sources
        of samples in the world frame."""
        from trocar.io.igtl import IgtlTrackerSource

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

    def _event_chain(self) -> list[tuple]:
        """The diagram's event-driven systems in its order, each with its stepper and the index of its stamp in
        :attr:`stage_s` (None: not stamped): what :meth:`~trocar.system.RealTimeExecutor.inject` steps, stepped
        here so that the fixture, the controller and the safety monitor are stamped as they finish."""
        d = self.diagram
        stamped = {"fixture": 3, "controller": 4, "safety": 5}
        return [(n, d.stepper(n), stamped.get(n)) for n in d.names if d.rate_hz(n) is None]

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
        if self._robot_pumped:
            self.robot.update()  # reads its link (measured_cp, the authority's reports) in this thread
        info_device = self.options.devices["info"]
        dev = self.options.devices
        images = {dev.get("left_image", "LeftImage"): "left", dev.get("right_image", "RightImage"): "right"}
        feed = self.surface_feed
        stages, now = self.stage_s, self.executor.now
        stages[0] = t
        for c in self.clients():
            c.pump(0.0)
            keys = (
                ("master",) if c is self.master else (_TRACKER_KEYS + (() if self.master is not None else ("master",)))
            )
            by_device = {self._sources[k].device: k for k in keys}
            recs = c.drain()
            stages[1] = now()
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
        tools injected as one frame (and with ``wall="tracked"`` the latest surface patch before it), stepped at
        once.

        The robot's link is read again here, after the tracker's, though a pumped robot was read at the start of
        the callback: the wrist bench-sim sends with this tip comes in just after it (without this read the
        controller got the previous tracker period's wrist, extrapolated 6.7 ms: docs/live.md, "Where an update's
        time goes")."""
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
            L.get("tip"),
            L.get("wrist_sensor"),
            master,
            L.get("truth"),
            L.get("truth_wall"),
            self.exec_time,
        )
        stages, now, d = self.stage_s, self.executor.now, self.diagram
        stages[2], stages[3], stages[4], stages[5] = now(), math.nan, math.nan, math.nan
        if self.surface_feed is not None:
            d.inject("surface", t, self.surface_feed.patch)  # held for the frame's update
        # the executor's inject (the event-driven systems it made pending, stepped in the diagram's order): this
        # frame is handled now, on its own (diagram.inject alone would hold it to the end of the callback, and two
        # tips of one burst would reach the controller as one); the fixture, controller and safety stamped
        d.inject("tracker", t, frame)
        for name, step, k in self._chain:
            if d.is_pending(name):
                step(t)
                if k is not None:
                    stages[k] = now()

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
        (:func:`warm_up_codec`, :func:`warm_up_surface`, :func:`warm_up_controller`): the codec, the scene
        publisher, the surface tracker, the controller's flexed fit, Jacobian and straight fallback. Returns the
        fallbacks the controller saw."""
        warm_up_codec()
        self.watch.warm_up()
        if self.surface_feed is not None:
            warm_up_surface()
        return warm_up_controller(self.diagram.system("controller"), self.geo)

    def start(self) -> None:
        """The stages after ``connecting`` (the caller's: the connections and the geometry come first): warming
        (the kernels, then the real-time options), waiting (the backlog superseded, each peer's first complete
        sample), armed (:meth:`arm`). See the module docstring."""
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


# ---------------------------------------------------------------------- the start, stage by stage

#: A status line while a stage waits, this often (s).
_NOTE_PERIOD_S = 2.0


class PeerError(TrocarError):
    """A peer did not appear during the start: one line naming it, how long it was waited for, what to check."""


def _last_connect_error(client) -> str | None:
    """The reason of the client's last failed connection attempt (``ECONNREFUSED`` ...), from its events."""
    for _, kind, text in reversed(list(getattr(client, "events", ()))):
        if kind == "connect_failed":
            return text.split(": ", 1)[-1].split(" (attempt", 1)[0]
    return None


def wait_connected(clients: dict, timeout_s: float, stages) -> None:
    """Pump each client of ``clients`` (role -> :class:`~trocar.io.igtl.IgtlClient`) until it is connected, with a
    status line every 2 s; raise :class:`PeerError` after ``timeout_s``."""
    t0 = time.monotonic()
    next_note = t0 + _NOTE_PERIOD_S
    for role, c in clients.items():
        while not c.connected:
            now = time.monotonic()
            if now - t0 >= timeout_s:
                why = _last_connect_error(c) or "no answer"
                hint = (
                    "nothing listens there: start `trocar bench-sim --serve PORT` (it listens once warm, up to a "
                    "minute on its first run) or PLUS's server, or check the address"
                    if "ECONNREFUSED" in why
                    else "check the address and that the server runs"
                )
                raise PeerError(f"{role} igtl://{c.address}: not connected after {now - t0:.1f} s ({why}): {hint}")
            if now >= next_note:
                stages.note(f"waiting for {role} igtl://{c.address} ({_last_connect_error(c) or 'connecting'})")
                next_note = now + _NOTE_PERIOD_S
            c.pump(0.01)


def geometry_from_bench(client, info_device: str, T_world_tracker, timeout_s: float, kept: list) -> LiveGeometry:
    """The bench's geometry from its ``BenchSimInfo`` (sent by trocar bench-sim at connect); what came after it in
    the same read goes to ``kept`` (the camera's calibration, sent once)."""
    deadline = time.monotonic() + timeout_s
    t0 = time.monotonic()
    while time.monotonic() < deadline:
        client.pump(0.01)
        recs = client.drain()
        for k, rec in enumerate(recs):
            if rec.message.device_name == info_device:
                try:
                    info = json.loads(rec.message.content.text)
                except (AttributeError, ValueError) as exc:
                    raise ValidationError(f"Expected {info_device} to be a JSON STRING, got: {exc}") from None
                kept.extend(recs[k + 1 :])
                return LiveGeometry.from_info(info, T_world_tracker, info_device)
            kept.append(rec)
    if not client.connected:
        raise PeerError(
            f"tracker igtl://{client.address}: the connection closed before its {info_device} "
            f"({time.monotonic() - t0:.1f} s): check that the server is trocar bench-sim and still runs"
        )
    raise PeerError(
        f"tracker igtl://{client.address}: connected, but no {info_device} within {timeout_s:g} s: trocar bench-sim "
        f"sends it at connect; another bench (PLUS) sends none: give the bench's geometry with --geometry FILE"
    )


def warm(loop, stages) -> dict:
    """The loop's kernels compiled and run once, then its real-time options applied; a status line once it
    takes longer than a warm cache would (it is compiling). Returns the fallbacks the controller's warm-up saw."""
    with stages.noting("compiling the loop's kernels, first run only"):
        seen = loop.warm_up()
    opts = loop.executor.apply_realtime()
    applied = ",".join(k for k, v in opts.items() if v.get("applied")) or "none"
    stages.note(f"real-time options applied: {applied}")
    return seen


def _missing(loop, now_s: float, fresh_s: float) -> list[str]:
    """The peers without a complete sample newer than ``fresh_s`` (s) at ``now_s`` (executor time)."""
    missing = []
    for key in loop.required_samples():
        s = loop.latest.get(key)
        if s is None or not s.valid or now_s - loop.exec_time(s.t_s) > fresh_s:
            missing.append(key)
    m = loop.robot.measured_cp()
    if not m.valid or now_s - loop.exec_time(m.t_s) > fresh_s:
        missing.append("robot measured_cp")
    feed = loop.surface_feed
    if feed is not None and not feed.pending():
        missing.append("stereo pair and calibration")
    return missing


def wait_for_peers(loop, timeout_s: float, stages) -> float:
    """Read every peer (what queued while warming is superseded) until each one's first complete, fresh sample
    is in (:func:`_missing`); returns the seconds it took, or raises :class:`PeerError` naming what is missing."""
    t0 = time.monotonic()
    drained = drain_backlog(loop, timeout_s)
    if drained:
        stages.note(f"{drained} messages queued while warming superseded")
    connect = getattr(loop.robot, "connect", None)  # a robot behind a link opens it now (IgtlRobot)
    if callable(connect):
        connect()
    fresh_s = max(loop.options.tracker_timeout_s, 0.05)
    next_note = t0 + _NOTE_PERIOD_S
    missing: list[str] = []
    while True:
        now = time.monotonic()
        for c in loop.clients():
            c.pump(0.002)
        loop.collect(loop.exec_time(now))
        missing = _missing(loop, loop.exec_time(time.monotonic()), fresh_s)
        if not missing:
            return time.monotonic() - t0
        if not all(c.connected for c in loop.clients()):
            raise PeerError(f"tracker igtl://{loop.tracker.address}: the connection closed while waiting for {missing}")
        if now - t0 >= timeout_s:
            raise PeerError(
                f"no fresh sample of {', '.join(missing)} within {timeout_s:g} s "
                f"(devices {_device_names(loop, missing)}): check that each is streamed (docs/live.md, Devices)"
            )
        if now >= next_note:
            stages.note(f"waiting for the first sample of {', '.join(missing)}")
            next_note = now + _NOTE_PERIOD_S


def drain_backlog(loop, timeout_s: float) -> int:
    """Read and drop what the clients queued while the loop was warming, until a round reads nothing (what comes
    next was sent after it); the camera's calibration and pose (sent once, at connect) are kept. Returns the
    number of messages dropped.

    A backlog must not reach the samples: its tips are old, and a first batch made only of old messages makes
    the sender's clock offset (the batch's minimum delay) look that much smaller, so its newest tip would look
    fresh while more of the backlog is still queued, and the loop would read the rest in its first ticks."""
    deadline = time.monotonic() + timeout_s
    n = 0
    for c in loop.clients():
        while time.monotonic() < deadline:
            c.pump(0.0)
            recs = c.drain()
            if not recs:
                break
            n += len(recs)
            loop.offer_connect_messages(recs)
    return n


def _device_names(loop, missing: list[str]) -> str:
    dev = loop.options.devices
    names = [
        dev.get(k, k) if k in dev else ({"robot measured_cp": dev.get("wrist", "robot")}.get(k, k)) for k in missing
    ]
    return ", ".join(str(n) for n in names) if names else "-"


# ---------------------------------------------------------------------- warming: the kernels on synthetic inputs


def warm_up_codec() -> None:
    """Encode and decode one TRANSFORM (header version 2, with metadata): the codec's kernels."""
    from trocar.io.igtl import Message, Transform, decode, encode

    decode(
        encode(Message("WarmUp", Transform(np.eye(4)), header_version=2, metadata={"TransformStatus": "OK"}))
    )  # the codec's kernels


def warm_up_surface() -> None:
    """The surface tracker's kernels on a synthetic textured pair (a throwaway tracker): its first update
    takes 0.25-0.45 s cold, against 1.5 ms warm, and must not happen inside the loop."""
    from trocar.io.igtl import Image, Message, decode, encode
    from trocar.perception import SurfaceTracker

    tex = np.random.default_rng(0).integers(0, 256, (120, 200)).astype(np.uint8)  # a fixed pattern, not a trial's draw
    # a fronto-parallel plane at 24 px disparity (right = left shifted); C-contiguous and writable as SurfaceFeed
    # hands them over (numba compiles one kernel per array layout: a view here would warm up the wrong one)
    left, right = np.ascontiguousarray(tex[:, 24:184]), np.ascontiguousarray(tex[:, :160])
    decode(encode(Message("WarmUp", Image.from_array(left), header_version=2)))
    tr = SurfaceTracker((30, 8, 104, 104), knots=(6, 6), disparity_range=(-32.0, -16.0), levels=2)
    for _ in range(2):
        tr.update(left, right)


def warm_up_controller(controller, geometry: LiveGeometry) -> dict:
    """Step ``controller`` on synthetic samples of ``geometry``'s rod, resetting it after each; returns the
    fallbacks seen (``{}`` when the wrist's start is not within a rod's length of the port).

    The samples: a rod through the port bent by a small port force (the small-deflection beam of eq. (5)-(6):
    end slopes ``beam_slope``), which the flexed model fits, a straight one (the port prior's rigid answer), and
    one whose tip tangent points back along the shaft, an invalid sample (``fit_failed``: the straight fallback).
    """
    from trocar.control import TipControllerInputs
    from trocar.instruments._flexible import beam_slope

    g = geometry
    p_w = (
        g.p_wrist_initial_world
        if g.p_wrist_initial_world is not None
        else g.p_port_world + 0.5 * g.rod_length_m * g.normal_out_world
    )
    a = float(np.linalg.norm(g.p_port_world - p_w))
    if not 0.0 < a < g.rod_length_m:
        return {}
    ex = (g.p_port_world - p_w) / a
    ey = np.cross([0.0, 0.0, 1.0], ex)
    if np.linalg.norm(ey) < 0.1:
        ey = np.cross([1.0, 0.0, 0.0], ex)
    ey /= np.linalg.norm(ey)
    seen: dict[str, int] = {}
    for k, force_n in enumerate((0.2, 0.0, 0.5)):
        s0, sL = beam_slope([0.0, g.rod_length_m], a, force_n, g.rod_length_m, g.EI_n_m2)
        t_w = (ex + s0 * ey) / math.hypot(1.0, s0)
        t_t = (ex + sL * ey) / math.hypot(1.0, sL)
        if force_n == 0.0:
            t_t = -t_t  # a tip tangent pointing back along the shaft: an invalid sample, the straight fallback
        p_t = p_w + g.rod_length_m * ex
        out = controller.step(
            1e-3 * k,
            TipControllerInputs(
                p_t + 1e-3 * ex, p_w, t_w, g.p_port_world, p_t + 1e-6 * k * ey, t_t, 1e-3 * k, 1e-3 * k
            ),
        )
        seen[out.fallback or "none"] = seen.get(out.fallback or "none", 0) + 1
        controller.reset()
    return seen
