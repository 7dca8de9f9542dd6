"""The simulated flexion bench as a separate real-time process that speaks only OpenIGTLink (``trocar bench-sim``).

Beasley & Howe's bench (section II-F): a robot holds a flexible rod through a port, an EM tracker
(Ascension miniBIRD, 144 Hz) measures the wrist and a point 20 mm from the tip, and an operator drives
a master. Here the rod, the port, the silicone, the EM tracker and the robot's PD wrist run on the wall
clock as a :class:`~trocar.system.Diagram` under :class:`~trocar.system.RealTimeExecutor`; everything a
controller needs travels over one OpenIGTLink port (:class:`~trocar.io.igtl.IgtlServer`), as from a
real bench through PLUS:

===========================  =====  ========  ====================================================
device                       type   rate      content (mm, tracker frame = trocar's world frame)
===========================  =====  ========  ====================================================
``TipToTracker``             out    144 Hz    the EM tip sensor + 20 mm along its axis (the tracked
                                              tip); rotation's z axis = the sensor's axis
``WristSensorToTracker``     out    144 Hz    the EM wrist sensor; z axis = the rod's wrist tangent
``WristToTracker``           out    144 Hz    the robot's ``measured_cp``: its encoders' wrist
                                              position (identity rotation: a 3-DOF wrist)
``StylusTipToTracker``       out    144 Hz    the master: a synthetic subject doing the II-G protocol
``TipTrueToTracker``         out    144 Hz    the true tip (evaluation only, never for a controller)
``WallTrueToTracker``        out    144 Hz    the true wall under the true tip (evaluation only): origin
                                              on the wall, 6 mm beneath the moving surface's tangent
                                              plane; z axis = that plane's outward normal
``BenchSimInfo``             out    connect   STRING, JSON: geometry (port, surface, wall), rod, devices
``WristTargetToTracker``     in     any       ``servo_cp``: the wrist setpoint (TRANSFORM, translation),
                                              from the client holding command authority only
``RobotCommand``             both   any       STRING: command authority (``ENABLE`` claims it, ``DISABLE``
                                              releases it; :mod:`trocar.io.igtl._authority`)
===========================  =====  ========  ====================================================

With ``surface="breathing"`` (the image-guided bench's moving silicone, :mod:`trocar.sim.image_guided.scene`)
the silicone under the rod moves too, and the endoscope's rectified stereo pair is streamed:

===========================  =====  ========  ====================================================
``LeftImage``, ``RightImage``  out  30 Hz     IMAGE, uint8 grey 160 x 120, ``FrameNumber`` metadata;
                                              placed on the plane 100 mm in front of the left camera
``CameraCalibration``        out    connect   STRING, JSON: f, principal points, baseline (mm), size,
                                              the left camera's pose in the tracker frame (mm)
``LeftCameraToTracker``      out    connect   TRANSFORM: the same pose
===========================  =====  ========  ====================================================

Every TRANSFORM is sent with header version 2 and PLUS's ``TransformStatus`` metadata (``OK``, or
``MISSING`` during a scripted dropout), its timestamp the measurement time on the sender's clock
(seconds since 1970). A ``servo_cp`` is accepted when it comes from the client that holds command authority
and carries its ``CommandToken`` (:class:`~trocar.io.igtl.CommandAuthority`: one client at a time claims
control on ``RobotCommand``; another client's commands are refused, counted as ``servo_unauthorised``, logged
once per client and reported to the holder), it is a rigid, finite TRANSFORM (the codec's checks), its status
is OK, its units millimetres, and its translation reachable (:meth:`BenchSim.reachable`: within ``workspace_m``
of the nominal wrist, the straight rod's tip no deeper than the dish's bottom); anything else is counted and
changes nothing.

The tracker frame is the bench's world frame (``T_world_tracker`` = identity): the realistic sensor
model's estimated registration is already applied to the EM samples, as a real tracker's samples are
mapped by the registration a lab measured (:mod:`trocar.sim.flexion.sensors`).

The components reuse the in-process bench's: :class:`~trocar.sim.flexion.rod_sensors.RodAndSensors` (rod,
port, silicone, EM sensors) at the tracker rate, :class:`~trocar.sim.WristPDPlant` (the robot's PD
wrist at 1 kHz, advanced on the wall clock to each tracker tick and to each ``servo_cp`` arrival, so a
late tick does not slow the robot down and a command acts from when it arrived), and
:class:`~trocar.sim.flexion.operator.SyntheticSubject` (the master; it sees the true tip, as the
paper's subjects saw the rod on a monitor).

One concept, the bench-sim process: what it runs (:class:`BenchSimOptions`, :func:`bench_sim_config`), its own
blocks and records (the wall-clock wrist, :func:`wall_clock_wrist`; the received ``servo_cp``, :class:`ServoSample`;
the tracker's clock, :class:`ClockTick`), the sinks that put each update on the wire and the process itself
(:class:`BenchSim`: the diagram, the wire). The endoscope's stereo pair is a block of its own
(:class:`~trocar.bench.EndoscopeSystem`).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar.bench._devices import DEVICES
from trocar.bench._endoscope import EndoscopeSystem, StereoFrameSample
from trocar.errors import ValidationError
from trocar.geometry import check_choice, check_positive
from trocar.instruments import RigidShaft
from trocar.sim import WristPDPlant
from trocar.sim.flexion.bench import initial_wrist
from trocar.sim.flexion.operator import (
    MasterPosition,
    SyntheticSubject,
    sample_traits,
)
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, SiliconeTarget
from trocar.sim.flexion.rod_sensors import RodAndSensors, RodSensorOutputs, ServoWrist
from trocar.sim.flexion.sensors import REALISTIC_MINIBIRD
from trocar.system import (
    DiagramBuilder,
    ExternalSource,
    FunctionSource,
    LeafSystem,
    NoOutputs,
    RealTimeExecutor,
    Record,
)

# ---------------------------------------------------------------------- what it runs

SURFACES = ("static", "breathing")
SENSOR_MODELS = ("ideal", "realistic")
DROP_STYLES = ("status", "silent")


def bench_sim_config(sensor_model: str = "realistic") -> BenchConfig:
    """The bench of ``trocar bench-sim``: the flexion study's geometry (horizontal rod: the paper's distances
    fit it exactly) with the realistic sensor model (``REALISTIC_MINIBIRD``; ``p_w`` from the robot, as the
    study does for that model) or the paper's noise only (``"ideal"``)."""
    check_choice(sensor_model, "sensor_model", SENSOR_MODELS)
    realistic = sensor_model == "realistic"
    return BenchConfig(
        rod_inclination_deg=0.0,
        sensor_errors=REALISTIC_MINIBIRD if realistic else None,
        sensor_error_seed=0,
        wrist_position_source="robot" if realistic else "em",
    )


def parse_window(text: str, what: str) -> tuple[float, float]:
    """``"START:END"`` (s, 0 <= START < END) -> ``(start, end)``."""
    try:
        a, b = (float(x) for x in str(text).split(":"))
    except ValueError:
        raise ValidationError(f"Expected {what} as START:END in seconds, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
        raise ValidationError(f"Expected {what} as START:END with 0 <= START < END, got {text!r}")
    return a, b


@dataclass(frozen=True)
class BenchSimOptions:
    """What ``trocar bench-sim`` runs (times in s on the bench's clock, from its start)."""

    surface: str = "static"
    seed: int = 0
    subject: int = 0
    population_seed: int = 0
    sensor_model: str = "realistic"
    drop_tip: tuple = ()  # ((start, end), ...): TipToTracker dropouts
    drop_wrist: tuple = ()  # WristToTracker (measured_cp) dropouts
    drop_style: str = "status"  # "status": sent with TransformStatus MISSING (PLUS); "silent": not sent
    workspace_m: float = 0.10  # a servo_cp farther than this from the nominal wrist is refused (A: the bench's reach)
    master: bool = True

    def __post_init__(self):
        check_choice(self.surface, "surface", SURFACES)
        check_choice(self.sensor_model, "sensor_model", SENSOR_MODELS)
        check_choice(self.drop_style, "drop_style", DROP_STYLES)
        check_positive(self.workspace_m, "workspace_m")
        for name in ("seed", "subject", "population_seed"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 0:
                raise ValidationError(f"Expected {name} an integer >= 0, got {v!r}")
        for name in ("drop_tip", "drop_wrist"):
            for w in getattr(self, name):
                if len(w) != 2 or not (0.0 <= w[0] < w[1]):
                    raise ValidationError(f"Expected {name} windows (start, end) with 0 <= start < end, got {w!r}")


# ---------------------------------------------------------------------- its own blocks and records


def wall_clock_wrist(p_wrist_initial_world, cfg: BenchConfig) -> WristPDPlant:
    """The robot's PD wrist of the bench (``cfg``'s natural frequency, damping, speed limit and servo rate), on
    the wall clock: event-driven, stepped at each tracker tick (before the rod reads it) and at each ``servo_cp``
    arrival, catching up to the 1 kHz servo grid (:class:`~trocar.sim.WristPDPlant`, ``event_driven=True``)."""
    return WristPDPlant(
        p_wrist_initial_world,
        natural_frequency_hz=cfg.wrist_natural_frequency_hz,
        damping_ratio=cfg.wrist_damping_ratio,
        max_speed_m_s=cfg.wrist_max_speed_m_s,
        rate_hz=cfg.servo_rate_hz,
        event_driven=True,
    )


@dataclass(frozen=True)
class ServoSample(Record):
    """A ``servo_cp`` received (m, world; ``t_sample_s`` its receive time on the bench's clock)."""

    p_wrist_setpoint_world: np.ndarray
    t_sample_s: float


@dataclass(frozen=True)
class ClockTick(Record):
    t_tick_s: float


# ---------------------------------------------------------------------- the wire


#: served live (``--foxglove``): true tip, EM tip, true wrist, EM wrist sensor, master, nominal wall, true wall
BENCH_SIM_VIEW_COLUMNS = (
    "t_s",
    "p_tip_true_world",
    "p_tip_measured_world",
    "p_wrist_world",
    "p_wrist_measured_world",
    "p_master_world",
    "p_wall_world",
    "n_wall_world",
    "p_wall_true_world",
    "n_wall_true_world",
)


def pose_from_direction(p_mm: np.ndarray, direction=None) -> np.ndarray:
    """A 4x4 pose (mm) at ``p_mm`` whose z axis is ``direction`` (identity rotation without one).

    The x axis is ``world_z x direction`` normalised (``world_x x direction`` when the direction is within
    about 25 deg of world z), y completes a right-handed frame: a 5-DOF sensor has no roll, so any
    fixed choice is as good as another.
    """
    T = np.eye(4)
    T[:3, 3] = p_mm
    if direction is None:
        return T
    zx, zy, zz = (float(v) for v in direction)  # plain floats: a few us, where np.cross costs tens
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    if abs(zz) < 0.9:  # x = world_z x z
        xx, xy, xz = -zy, zx, 0.0
    else:  # x = world_x x z
        xx, xy, xz = 0.0, -zz, zy
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx  # y = z x x
    T[:3, :3] = ((xx, yx, zx), (xy, yy, zy), (xz, yz, zz))
    return T


# ---------------------------------------------------------------------- sinks


@dataclass(frozen=True)
class PublishIn(Record):
    sample: RodSensorOutputs
    master: MasterPosition


class _Publisher(LeafSystem):
    """The sink that puts each tracker update on the wire (publishing happens in sinks only)."""

    Inputs = PublishIn
    Outputs = NoOutputs
    rate_hz = None

    def __init__(self, bench: BenchSim):
        self.bench = bench

    def initial_output(self) -> NoOutputs:
        return NoOutputs()

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs: PublishIn) -> NoOutputs:
        self.bench._publish(t, inputs.sample, inputs.master)
        return NoOutputs()


@dataclass(frozen=True)
class FramePublishIn(Record):
    frame: StereoFrameSample


class _FramePublisher(LeafSystem):
    """The sink that puts each stereo pair on the wire as two IMAGE messages."""

    Inputs = FramePublishIn
    Outputs = NoOutputs
    rate_hz = None

    def __init__(self, bench: BenchSim):
        self.bench = bench

    def initial_output(self) -> NoOutputs:
        return NoOutputs()

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs) -> NoOutputs:
        self.bench._publish_frames(inputs.frame)
        return NoOutputs()


# ---------------------------------------------------------------------- the process


def _in(windows, t: float) -> bool:
    return any(a <= t < b for a, b in windows)


class BenchSim:
    """The bench behind one OpenIGTLink port (see the module docstring for the devices).

    Parameters
    ----------
    server : IgtlServer
        Bound, not started (the bench pumps it from its executor).
    options : BenchSimOptions
    cfg : BenchConfig, optional
        Default :func:`bench_sim_config` of ``options.sensor_model``.
    **executor_kwargs
        Those of :class:`~trocar.system.RealTimeExecutor` (``sched_fifo_priority``, ``cpu``, ...).
    """

    def __init__(
        self, server, options: BenchSimOptions = BenchSimOptions(), *, cfg: BenchConfig | None = None, **executor_kwargs
    ):
        self.server, self.options = server, options
        self.cfg = cfg if cfg is not None else bench_sim_config(options.sensor_model)
        self.geo = BenchGeometry.from_config(self.cfg)
        self.p_w0 = initial_wrist(self.cfg, self.geo)
        self._straight = RigidShaft(self.cfg.rod_length_m)
        rng = np.random.default_rng(options.seed)
        op_rng, sensor_rng = rng.spawn(2)  # as the flexion study's trial: the subject's, then the sensors'
        traits = sample_traits(
            np.random.default_rng(
                np.random.SeedSequence(int(options.population_seed), spawn_key=(int(options.subject),))
            )
        )
        subject = SyntheticSubject(
            traits,
            op_rng,
            surface_center=self.geo.surface_center,
            normal_out=self.geo.normal_out,
            e_lateral=self.geo.e_lateral,
            e_vertical=self.geo.e_vertical,
            wall_depth_m=self.cfg.wall_depth_m,
            circle_radius_m=self.cfg.circle_diameter_m / 2,
            rate_hz=self.cfg.sensor_rate_hz,
        )  # as the flexion study's trial
        self.traits = traits
        self.surface = None
        self.endoscope = None
        if options.surface == "breathing":
            from trocar.sim.image_guided.scene import BreathingSurface

            self.surface = BreathingSurface.for_bench(self.geo, "breathing")
            (cam_rng,) = rng.spawn(
                1
            )  # after the subject's and the sensors': their streams are those of --surface static
            self.endoscope = EndoscopeSystem(self.surface, cam_rng)
        b = DiagramBuilder()
        b.add("servo_rx", ExternalSource(ServoSample(self.p_w0.copy(), -math.inf)))
        b.add("clock", FunctionSource(ClockTick, ClockTick, self.cfg.sensor_rate_hz))
        b.add("wrist", wall_clock_wrist(self.p_w0, self.cfg))
        if self.surface is not None:
            from trocar.sim.image_guided.scene import BreathingSilicone

            silicone = BreathingSilicone(self.cfg, self.geo, self.surface)
        else:
            silicone = SiliconeTarget(self.cfg, self.geo)
        b.add("rod", RodAndSensors(self.cfg, self.geo, silicone, sensor_rng))
        b.add("subject", subject)  # after the rod: it sees this tick's tip (the subject steps at the tracker rate)
        b.add("publish", _Publisher(self))
        b.connect("servo_rx.p_wrist_setpoint_world", "wrist.p_wrist_setpoint_world")
        b.connect("clock.t_tick_s", "wrist.t_tick_s")
        b.connect("wrist.p_wrist_world", "rod.p_wrist_servo_world")
        b.connect("rod.p_tip_true_world", "subject.p_tip_seen_world")
        b.connect("rod", "publish.sample")
        b.connect("subject", "publish.master")
        if self.endoscope is not None:
            b.add("endoscope", self.endoscope)
            b.add("publish_frames", _FramePublisher(self))
            b.connect("endoscope", "publish_frames.frame")
        self.diagram = b.build()
        self.executor = RealTimeExecutor(self.diagram, **executor_kwargs)
        self.executor.add_poller(self._fds, self._on_ready)
        self.counts: dict[str, int] = {
            "tracker_updates": 0,
            "servo_accepted": 0,
            "servo_refused": 0,
            "servo_unauthorised": 0,  # from a client without command authority (or without its token)
            "authority_messages": 0,  # on the command device (claims, releases, the holder's state)
            "ignored": 0,
            "tip_dropped": 0,
            "wrist_dropped": 0,
            "rod_not_converged": 0,
            "frames": 0,
        }
        self.p_setpoint_world = self.p_w0.copy()
        self._image_matrix = self.endoscope.image_to_tracker_mm() if self.endoscope is not None else None
        self._attach(server)
        self._warm_up()
        self.view = None  # attach_view: the truth to a live Foxglove view

    def _attach(self, server) -> None:
        """The server's callbacks: ``BenchSimInfo`` at connect; command authority (one client at a time commands
        the robot; the holder's connection closing releases it)."""
        from trocar.io.igtl import CommandAuthority

        self.authority = CommandAuthority(server)
        server.on_connect_cb = self._on_connect
        previous = server.on_disconnect_cb

        def on_disconnect(conn, previous=previous):
            self.authority.disconnected(conn)
            if previous is not None:
                previous(conn)

        server.on_disconnect_cb = on_disconnect

    def _warm_up(self) -> None:
        """One tracker update and one encoded message before the clock starts (the rod's and the codec's
        kernels compile now, not in the first tick), then the diagram back to its initial state."""
        s = self.diagram.system("rod").step(0.0, ServoWrist(self.p_w0))
        from trocar.io.igtl import encode

        encode(self._transform(DEVICES["tip"], pose_from_direction(1e3 * s.p_tip_world, s.tip_direction_world), 0.0))
        self.diagram.reset()

    # ------------------------------------------------------------------ wire
    def info(self) -> dict[str, Any]:
        """What every client gets at connect (``BenchSimInfo``): geometry in mm, the rod, the devices."""
        from trocar.io.igtl import AUTHORITY_PROTOCOL, TOKEN_KEY

        g, c = self.geo, self.cfg
        mm = lambda v: [round(1e3 * float(x), 6) for x in v]
        return {
            "units": "mm",
            "frame": "Tracker = world (T_world_tracker identity)",
            "port_mm": mm(g.p_port),
            "surface_center_mm": mm(g.surface_center),
            "surface_normal_out": [float(x) for x in g.normal_out],
            "wall_depth_mm": 1e3 * c.wall_depth_m,
            "circle_diameter_mm": 1e3 * c.circle_diameter_m,
            "rod_length_mm": 1e3 * c.rod_length_m,
            "rod_diameter_mm": 1e3 * c.rod_diameter_m,
            "EI_n_m2": c.EI,
            "tip_sensor_offset_mm": 1e3 * c.tip_sensor_offset_m,
            "wrist_initial_mm": mm(self.p_w0),
            "tracker_rate_hz": c.sensor_rate_hz,
            "sensor_model": self.options.sensor_model,
            "seed": int(self.options.seed),
            "subject": int(self.options.subject),
            "devices": DEVICES,
            "command_authority": {  # claim here before commanding (docs/openigtlink.md, "Command authority")
                "protocol": AUTHORITY_PROTOCOL,
                "device": self.authority.device,
                "token_key": TOKEN_KEY,
                "commands": [DEVICES["servo"]],
            },
            "surface": self.options.surface,
            "breathing": None
            if self.surface is None
            else {
                "respiration_bpm": self.surface.respiration_bpm,
                "respiration_amp_mm": 1e3 * self.surface.respiration_amp_m,
                "heart_bpm": self.surface.heart_bpm,
                "heart_amp_mm": 1e3 * self.surface.heart_amp_m,
                "bump_sigma_mm": 1e3 * self.surface.bump_sigma_m,
            },
        }

    def _on_connect(self, conn) -> None:
        from trocar.io.igtl import Message, String

        self.server.send(
            Message(DEVICES["info"], String(json.dumps(self.info())), timestamp_s=time.time(), header_version=2),
            to=conn,
        )
        if self.endoscope is not None:
            cal = self.endoscope.calibration()
            self.server.send(
                Message(DEVICES["calibration"], String(json.dumps(cal)), timestamp_s=time.time(), header_version=2),
                to=conn,
            )
            self.server.send(
                self._transform(DEVICES["camera"], np.array(cal["T_tracker_left_camera_mm"]), self.executor.t), to=conn
            )

    def attach_view(self, view) -> None:
        """Serve the truth live on ``view`` (a :class:`~trocar.io.mcap.LiveView` of :data:`BENCH_SIM_VIEW_COLUMNS`):
        one row per tracker update; with a breathing surface, each stereo pair and the true surface on a 9 x 9
        grid."""
        g, c = self.geo, self.cfg
        view.scene(dict(p_port_world=g.p_port.tolist(), wall_depth_m=c.wall_depth_m, rod_diameter_m=c.rod_diameter_m))
        self._wall0 = (g.surface_center - c.wall_depth_m * g.normal_out, g.normal_out)
        if self.endoscope is not None:
            cal = self.endoscope.calibration()
            T = np.asarray(cal["T_tracker_left_camera_mm"], dtype=float)
            cam = {"baseline_m": 1e-3 * cal["baseline_mm"], "center_world": 1e-3 * T[:3, 3], "R_world_cam": T[:3, :3]}
            self._view_camera = dict(cal, **cam)
            y, z = np.meshgrid(np.linspace(-0.026, 0.026, 9), np.linspace(-0.026, 0.026, 9), indexing="ij")
            sf, g = self.surface, np.exp(-(y**2 + z**2) / (2 * self.surface.bump_sigma_m**2))[..., None]
            self._grid = (sf.center + y[..., None] * sf.e_lateral + z[..., None] * sf.e_vertical, g * sf.normal_out)
        self.view = view

    def _view_frame(self, f: StereoFrameSample) -> None:
        """The pair and the true surface (its 9 x 9 grid at the capture time) to the view."""
        base, g_n = self._grid  # h(t, y, z) = A(t) g(y, z) along the normal (BreathingSurface.height)
        self.view.frame(f.t_capture_s, f.left_image, f.right_image, self._view_camera)
        self.view.surface(f.t_capture_s, base + self.surface.amplitude(f.t_capture_s) * g_n)

    def _publish_frames(self, f: StereoFrameSample) -> None:
        from trocar.io.igtl import Image, Message

        if self.view is not None:
            self._view_frame(f)
        M = self._image_matrix
        ts = self.executor.to_epoch(f.t_capture_s)
        self.counts["frames"] += 1
        for dev, pix in ((DEVICES["left_image"], f.left_image), (DEVICES["right_image"], f.right_image)):
            self.server.send(
                Message(
                    dev,
                    Image.from_array(pix, M),
                    timestamp_s=ts,
                    metadata={"FrameNumber": str(f.frame)},
                    header_version=2,
                )
            )

    def _fds(self):
        return self.server.fds()  # the listener, the clients, the wake-up pair

    def _on_ready(self, t: float) -> None:
        from trocar.io.igtl import Transform
        from trocar.io.igtl._errors import UnitsError
        from trocar.io.igtl._tracker import sample_status

        self.server.pump(0.0)
        for rec in self.server.drain():
            msg = rec.message
            if self.authority.handle(rec):
                self.counts["authority_messages"] += 1
                continue
            if msg.device_name != DEVICES["servo"] or not isinstance(msg.content, Transform):
                self.counts["ignored"] += 1
                continue
            if not self.authority.authorise(rec, f"{msg.device_name} (servo_cp)"):
                self.counts["servo_unauthorised"] += 1
                continue
            try:
                status = sample_status(msg.metadata)
            except UnitsError:
                status = "UNITS"
            p = np.asarray(msg.content.matrix[:3, 3], dtype=float) * 1e-3
            if status != "OK" or not self.reachable(p):
                self.counts["servo_refused"] += 1
                if self.counts["servo_refused"] in (1, 10, 100) or self.counts["servo_refused"] % 1000 == 0:
                    self.server.log_event(
                        "servo_refused",
                        f"{rec.peer}: status {status}, translation {np.round(p * 1e3, 3).tolist()} mm "
                        f"({self.counts['servo_refused']} refused so far)",
                    )
                continue
            self.counts["servo_accepted"] += 1
            self.p_setpoint_world = p
            self.executor.inject(
                "servo_rx", t, ServoSample(p, self.executor.to_time(rec.rx_ns))
            )  # each command on its own

    def reachable(self, p_wrist_world) -> bool:
        """A ``servo_cp`` the bench accepts: finite, within ``workspace_m`` of the nominal wrist, and with the
        straight rod's tip (eq. (4) through the port) no deeper than the dish's rigid bottom (15 mm): the
        bench's software limits (assumption). Beyond the bottom the rod would be driven into a rigid wall
        and buckle (the rod's solve stops converging there)."""
        p = np.asarray(p_wrist_world, dtype=float)
        if (
            p.shape != (3,)
            or not np.isfinite(p).all()
            or float(np.linalg.norm(p - self.geo.p_wrist_nominal)) > self.options.workspace_m
        ):
            return False
        if float(np.linalg.norm(self.geo.p_port - p)) >= self.cfg.rod_length_m:
            return False
        return self.geo.depth(self._straight.tip_position(p, self.geo.p_port)) <= self.cfg.dish_depth_m

    def _transform(self, device: str, T_mm: np.ndarray, t_meas_s: float, status: str = "OK"):
        from trocar.io.igtl import Message, Transform

        return Message(
            device,
            Transform(T_mm),
            timestamp_s=self.executor.to_epoch(t_meas_s),
            metadata={"TransformStatus": status},
            header_version=2,
        )

    def _publish(self, t: float, s: RodSensorOutputs, m: MasterPosition) -> None:
        o, send = self.options, self.server.send
        self.counts["tracker_updates"] += 1
        if not s.rod_converged:
            self.counts["rod_not_converged"] += 1
        tip_ok = np.isfinite(s.p_tip_world).all() and np.isfinite(s.tip_direction_world).all()
        if _in(o.drop_tip, t) or not tip_ok:
            self.counts["tip_dropped"] += 1
            if o.drop_style == "status" or not tip_ok:
                send(
                    self._transform(DEVICES["tip"], np.eye(4), s.t_tip_s if math.isfinite(s.t_tip_s) else t, "MISSING")
                )
        else:
            send(
                self._transform(
                    DEVICES["tip"], pose_from_direction(1e3 * s.p_tip_world, s.tip_direction_world), s.t_tip_s
                )
            )
        send(
            self._transform(
                DEVICES["wrist_sensor"],
                pose_from_direction(1e3 * s.p_wrist_world, s.wrist_direction_world),
                s.t_wrist_s,
            )
        )
        if _in(o.drop_wrist, t):
            self.counts["wrist_dropped"] += 1
            if o.drop_style == "status":
                send(self._transform(DEVICES["wrist"], np.eye(4), t, "MISSING"))
        else:
            send(self._transform(DEVICES["wrist"], pose_from_direction(1e3 * s.p_wrist_servo_world), t))
        if o.master:
            send(self._transform(DEVICES["master"], pose_from_direction(1e3 * m.p_master_world), t))
        send(self._transform(DEVICES["truth"], pose_from_direction(1e3 * s.p_tip_true_world), t))
        T_wall = self._true_wall_mm(t, s.p_tip_true_world)  # computed once: the wire and the view (40 us)
        send(self._transform(DEVICES["truth_wall"], T_wall, t))
        if self.view is not None:
            self._view_row(t, s, m, T_wall)
        # no pump here: send() already wrote what each socket takes (and writes a held-back rest first on the
        # next send); reading stays with the executor's poller, so a servo_cp is handled the moment it arrives

    def _view_row(self, t: float, s: RodSensorOutputs, m: MasterPosition, T: np.ndarray) -> None:
        """One row of :data:`BENCH_SIM_VIEW_COLUMNS` to the view (the true wall ``T``, mm, as ``WallTrueToTracker``,
        in m)."""
        truth = (s.p_tip_true_world, s.p_tip_world, s.p_wrist_true_world, s.p_wrist_world, m.p_master_world)
        self.view.row(t, (t, *truth, *self._wall0, 1e-3 * T[:3, 3], T[:3, 2]))

    def _true_wall_mm(self, t: float, p_tip_true_world) -> np.ndarray:
        """The true forbidden-region wall under the true tip (evaluation only, ``WallTrueToTracker``): a pose (mm)
        whose origin lies on the wall, ``wall_depth_m`` beneath the (moving) surface's tangent plane above the tip,
        and whose z axis is that plane's outward normal; the nominal wall for a static surface."""
        if self.surface is not None and np.isfinite(p_tip_true_world).all():
            q, n = self.surface.tangent_plane(t, p_tip_true_world)
        else:
            q, n = self.geo.surface_center, self.geo.normal_out
        return pose_from_direction(1e3 * (q - self.cfg.wall_depth_m * n), n)

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float = math.inf) -> dict:
        """Serve until ``duration_s`` (s), :meth:`stop` or SIGINT / SIGTERM; return the summary."""
        self.executor.run(duration_s)
        return self.summary()

    def stop(self, reason: str = "stop") -> None:
        self.executor.stop(reason)

    def summary(self) -> dict:
        wrist = self.diagram.system("wrist")
        return {
            "ended": self.executor.stop_reason,
            "t_s": self.executor.t,
            "counts": dict(self.counts, plant_substeps_dropped=wrist.dropped_substeps),
            "igtl": {k: int(v) for k, v in self.server.stats.items()},
            "authority": self.authority.summary(),
            "timing": self.executor.stats(),
        }
