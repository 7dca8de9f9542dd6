"""Beasley & Howe's flexion bench (section II-F) in simulation: rod, port, silicone, EM sensors, robot wrist.

World frame: origin on the robot base axis, ``x`` forward (toward the port and the silicone), ``z`` up.

Components:
- the bench's plant (:mod:`trocar.sim.flexion.plant`): :class:`~trocar.sim.flexion.plant.BenchConfig`,
  :class:`~trocar.sim.flexion.plant.BenchGeometry`, the silicone, the port friction and
  :class:`~trocar.sim.flexion.rod_sensors.RodAndSensors` (the rod solved at 144 Hz and the EM sensors sampled),
  imported from those modules;
- The robot's wrist is :class:`trocar.sim.WristPDPlant` (1 kHz), the controllers are
  :class:`trocar.control.flexion.FlexionTipController`, the wall is
  :class:`trocar.control.forbidden_region.ForbiddenRegionFixture`, the loop is watched by
  :class:`trocar.control.safety.SafetyMonitor`.

:func:`build_flexion_diagram` wires them as a :mod:`trocar.system` diagram, the block diagram of
Beasley & Howe's Fig. 3 (blocks stepped in this order within one instant)::

    rod (144 Hz: RodAndSensors) --p_tip_true_world--> subject (SyntheticSubject: sees the true tip)
    subject --p_master_world--> fixture (ForbiddenRegionSystem) --p_tip_adjusted_world--> controller (TipController)
    rod --EM wrist, tangents, tracked tip, sample times--> controller
    controller --p_wrist_desired_world, hold--> request (SetpointRequest) <--held setpoint-- safety
    request --p_wrist_requested_world--> safety (SafetyMonitor) <--servo wrist, sample times-- rod
    safety --p_wrist_setpoint_world--> plant (WristPDPlant, 1 kHz) --p_wrist_world--> rod
    rod, subject, fixture, controller, safety --> record (Recorder, 144 Hz)

:func:`run_flexion_trial` runs it under :class:`trocar.system.SimulatedClock` and builds the
:class:`TrialLog` from the recorder's columns.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from trocar._validation import check_positive
from trocar.control.safety import SafetyInputs, SafetyState
from trocar.instruments import RigidShaft
from trocar.sim._wrist import WristPDPlant
from trocar.sim.flexion.loop import FlexionLoopSpec, build_flexion_loop
from trocar.sim.flexion.plant import (
    BenchConfig,
    BenchGeometry,
    SiliconeTarget,
)
from trocar.sim.flexion.rod_sensors import RodAndSensors
from trocar.sim.tip_chain import TipChainSources
from trocar.system import (
    Diagram,
    DiagramBuilder,
    Recorder,
    SimulatedClock,
)

__all__ = [
    "TrialLog",
    "run_flexion_trial",
    "build_flexion_diagram",
    "initial_wrist",
    "supervised_wrist_command",
    "SimulatedFlexionBench",
]


# ---------------------------------------------------------------------------------------------- the trial


@dataclass
class TrialLog:
    """Per-sample record of one trial at the EM rate (arrays of equal length K; m, s).

    Per-tick traces (one row per EM update): ``t_s`` to ``depth_beyond_wall_m``, the port-friction arrays and
    ``p_wrist_world`` to ``hold``; the other fields are summaries of the trial.
    """

    t_s: np.ndarray
    p_tip_true: np.ndarray  # (K, 3)
    p_tip_desired: np.ndarray  # (K, 3) after the fixture
    p_master: np.ndarray  # (K, 3) before the fixture
    p_tip_measured: np.ndarray  # (K, 3)
    depth_beyond_wall_m: np.ndarray  # (K,) of the true tip; > 0 inside the forbidden region
    fallbacks: dict = field(default_factory=dict)
    safety_events: dict = field(default_factory=dict)
    safety_state_final: str = "ENABLED"
    rod_not_converged: int = 0
    max_tip_force_n: float = 0.0
    max_flexion_m: float = 0.0
    registration_fre_m: float = math.nan  # FRE of the estimated tracker-to-world registration (NaN: exact)
    # the tracked tip's static error at the nominal tip
    static_tip_error_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # (K,) port friction: the wrist's axial offset from the servo (> 0 toward the port)
    wrist_deflection_m: np.ndarray | None = None
    port_sticking: np.ndarray | None = None  # (K,) bool: the rod stuck in the port at that tick
    port_normal_force_n: np.ndarray | None = None  # (K,) the port's normal force used for the friction limit
    p_wrist_world: np.ndarray | None = None  # (K, 3) the true wrist (where the rod was solved), m, world
    # (K, 3) the wrist the controller used (EM sensor or encoders), m, world
    p_wrist_measured_world: np.ndarray | None = None
    # (K, 3) the setpoint the safety monitor sent to the wrist's PD loop, m, world
    p_wrist_setpoint_world: np.ndarray | None = None
    # (K,) str: the controller's fallback at that update ("" none; trocar.control.FALLBACKS)
    fallback: np.ndarray | None = None
    # (K,) str: the safety monitor's state after that update (ENABLED, HOLD, FAULT)
    safety_state: np.ndarray | None = None
    # (K,) str: the monitor's event at that update ("" none; trocar.control.safety.EVENTS)
    safety_event: np.ndarray | None = None
    hold: np.ndarray | None = None  # (K,) bool: the controller held its previous setpoint
    # (K,) the share of a from the known port in the model the controller used (NaN on hold)
    port_prior_weight: np.ndarray | None = None
    # (K, 3) the tip of the controller's model (the fit's, also for Track variants), m, world; NaN on hold
    p_tip_model_world: np.ndarray | None = None
    port_distance_m: np.ndarray | None = None  # (K,) the model's port arclength a from the wrist, m (NaN on hold)


def supervised_wrist_command(t, ctrl, monitor, inputs, p_wrist_encoder_world, t_wrist_s, fallbacks: dict, events: dict):
    """One outer-loop update through the safety monitor: the controller's step, its fallback
    counted, the request (the monitor's own setpoint when the controller holds with a non-finite
    command), then :class:`SafetyMonitor` against the robot's encoder wrist with the wrist sample's
    time for the watchdog. Returns ``(controller outputs, safety outputs)``; the setpoint to send
    is ``safety.p_wrist_setpoint_world``."""
    out = ctrl.step(t, inputs)
    if out.fallback:
        fallbacks[out.fallback] = fallbacks.get(out.fallback, 0) + 1
    request = (
        out.p_wrist_desired_world if not out.hold or np.isfinite(out.p_wrist_desired_world).all() else monitor.setpoint
    )
    so = monitor.step(t, SafetyInputs(request, p_wrist_encoder_world, (t_wrist_s,)))
    if so.event:
        events[so.event] = events.get(so.event, 0) + 1
    return out, so


def initial_wrist(cfg: BenchConfig, geometry: BenchGeometry) -> np.ndarray:
    """The wrist a trial starts from: the straight rod's tip 5 mm in front of the surface centre (m, world)."""
    psi = math.radians(cfg.rod_inclination_deg)
    return geometry.p_wrist_nominal - 0.005 * np.array([math.cos(psi), 0.0, -math.sin(psi)])


#: What the flexion bench's recorder logs at each EM update: ``{port: (source, type)}``.
_FLEXION_RECORD = {
    "p_tip_true_world": ("rod.p_tip_true_world", np.ndarray),
    "p_tip_measured_world": ("rod.p_tip_world", np.ndarray),
    "p_wrist_world": ("rod.p_wrist_true_world", np.ndarray),
    "p_wrist_measured_world": (None, np.ndarray),  # the controller's wrist source (EM or encoders)
    "tip_force_n": ("rod.tip_force_n", float),
    "rod_converged": ("rod.rod_converged", bool),
    "port_sticking": ("rod.port_sticking", bool),
    "wrist_deflection_m": ("rod.wrist_deflection_m", float),
    "port_normal_force_n": ("rod.port_normal_force_n", float),
    "p_master_world": ("subject.p_master_world", np.ndarray),
    "p_tip_desired_world": ("fixture.p_tip_adjusted_world", np.ndarray),
    "fallback": ("controller.fallback", str),
    "hold": ("controller.hold", bool),
    "port_prior_weight": ("controller.port_prior_weight", float),
    "p_tip_model_world": ("controller.p_tip_model_world", np.ndarray),
    "port_distance_m": ("controller.port_distance_m", float),
    "safety_state": ("safety.state", SafetyState),
    "safety_event": ("safety.event", str),
    "p_wrist_setpoint_world": ("safety.p_wrist_setpoint_world", np.ndarray),
}


class SimulatedFlexionBench:
    """The simulated plant side of the flexion loop (:class:`~trocar.sim.flexion.loop.FlexionPlantSide`):

    - sensing: ``rod`` (:class:`~trocar.sim.flexion.rod_sensors.RodAndSensors`, the EM tracker's rate) and ``subject``
      (``operator``, a :class:`~trocar.sim.flexion.operator.SyntheticSubject`: it watches the true tip);
    - actuation: ``plant`` (:class:`~trocar.sim.WristPDPlant`, the servo rate), whose wrist the rod is solved at;
    - record: ``record`` (:class:`~trocar.system.Recorder`, :data:`_FLEXION_RECORD` at each EM update).

    The controller's wrist is the EM sensor's or the robot's encoders' (``cfg.wrist_position_source``); the safety
    monitor checks against the encoders.
    """

    def __init__(self, cfg: BenchConfig, operator, rng: np.random.Generator, faults: tuple = ()):
        self.cfg, self.operator, self.rng, self.faults = cfg, operator, rng, faults
        self.geo = BenchGeometry.from_config(cfg)
        self.p_wrist_initial_world = initial_wrist(cfg, self.geo)
        self.wrist_source = "rod.p_wrist_world" if cfg.wrist_position_source == "em" else "rod.p_wrist_servo_world"

    def spec(self, variant: str, controller_kwargs: dict | None = None):
        """The chain of this bench (:class:`~trocar.sim.flexion.loop.FlexionLoopSpec`): the controller's
        parameters from ``cfg`` (and ``controller_kwargs``), the known wall, periodic at the EM rate."""
        cfg, geo = self.cfg, self.geo
        kw = dict(
            gain=cfg.controller_gain,
            max_wrist_step_m=cfg.max_wrist_step_m,
            straight_tolerance_rad=cfg.straight_tolerance_rad,
            method=cfg.method,
        )
        kw.update(controller_kwargs or {})
        return FlexionLoopSpec(
            variant,
            cfg.rod_length_m,
            cfg.EI,
            geo.p_port,
            self.p_wrist_initial_world,
            geo.surface_center,
            geo.normal_out,
            cfg.wall_depth_m,
            cfg.sensor_rate_hz,
            controller_kwargs=kw,
            safety_kwargs=dict(max_speed_m_s=cfg.max_wrist_step_m * cfg.sensor_rate_hz * 1.5),
        )

    def add_sensing(self, b: DiagramBuilder):
        from trocar.sim.flexion.operator import check_subject

        cfg, geo = self.cfg, self.geo
        b.add("rod", RodAndSensors(cfg, geo, SiliconeTarget(cfg, geo), self.rng, self.faults))
        b.add("subject", check_subject(self.operator, cfg.sensor_rate_hz))
        b.connect("rod.p_tip_true_world", "subject.p_tip_seen_world")  # the subject watches the true tip
        return TipChainSources(
            p_tip_desired_world="subject.p_master_world",
            p_wrist_world=self.wrist_source,
            wrist_direction_world="rod.wrist_direction_world",
            t_wrist_sample_s="rod.t_wrist_s",
            p_tip_measured_world="rod.p_tip_world",
            tip_direction_world="rod.tip_direction_world",
            t_tip_sample_s="rod.t_tip_s",
            p_wrist_measured_world="rod.p_wrist_servo_world",  # the robot's encoders
            sample_times_s="rod.sample_times_s",
        )

    def add_actuation(self, b: DiagramBuilder, setpoint: str) -> None:
        cfg = self.cfg
        plant = WristPDPlant(
            self.p_wrist_initial_world,
            natural_frequency_hz=cfg.wrist_natural_frequency_hz,
            damping_ratio=cfg.wrist_damping_ratio,
            max_speed_m_s=cfg.wrist_max_speed_m_s,
            rate_hz=cfg.servo_rate_hz,
        )
        b.add("plant", plant)
        b.connect(setpoint, "plant.p_wrist_setpoint_world")
        b.connect("plant.p_wrist_world", "rod.p_wrist_servo_world")

    def add_record(self, b: DiagramBuilder, sources) -> None:
        b.add("record", Recorder({k: tp for k, (_, tp) in _FLEXION_RECORD.items()}, rate_hz=self.cfg.sensor_rate_hz))
        for port, (src, _) in _FLEXION_RECORD.items():
            b.connect(self.wrist_source if src is None else src, f"record.{port}")


def build_flexion_diagram(
    variant: str,
    operator,
    rng: np.random.Generator,
    *,
    cfg: BenchConfig = BenchConfig(),
    faults: tuple = (),
    controller_kwargs: dict | None = None,
) -> Diagram:
    """The flexion bench of :func:`run_flexion_trial` as a diagram (the module docstring draws it): the flexion
    loop (:func:`~trocar.sim.flexion.loop.build_flexion_loop`) with the simulated plant side
    (:class:`SimulatedFlexionBench`).

    Blocks: ``rod``, ``subject``, then the tip-control chain (``fixture``:
    :class:`~trocar.control.ForbiddenRegionSystem`, ``controller``: the :class:`~trocar.control.TipController` of
    ``variant``, ``request``, ``safety``), then ``plant`` and ``record``. The outer chain runs at the EM rate, the
    plant at the servo rate.
    """
    bench = SimulatedFlexionBench(cfg, operator, rng, faults)
    return build_flexion_loop(bench.spec(variant, controller_kwargs), bench)


def _first_seen_counts(values) -> dict:
    """``{value: count}`` of the non-empty strings, in the order they first appear."""
    out: dict[str, int] = {}
    for v in values:
        if v:
            out[v] = out.get(v, 0) + 1
    return out


def run_flexion_trial(
    variant: str,
    operator,
    rng: np.random.Generator,
    *,
    duration_s: float = 60.0,
    cfg: BenchConfig = BenchConfig(),
    faults: tuple = (),
    controller_kwargs: dict | None = None,
) -> TrialLog:
    """Run one subject (``operator``) with one controller on the bench; return the per-sample log.

    The bench is the diagram of :func:`build_flexion_diagram`, run under
    :class:`~trocar.system.SimulatedClock` at the servo rate; the log is built from its recorder.

    Parameters
    ----------
    variant : {"straight_calculate", "straight_track", "flex_calculate", "flex_track"}
    operator : SyntheticSubject
        The subject (:class:`~trocar.sim.flexion.operator.SyntheticSubject`, a leaf system built for the EM
        rate); it sees the true tip (the monitor's camera view).
    rng : numpy.random.Generator
        Sensor noise.
    duration_s : float
    cfg : BenchConfig
    faults : tuple of SensorFault
    controller_kwargs : dict, optional
        Extra :class:`~trocar.control.flexion.FlexionTipController` arguments.
    """
    check_positive(duration_s, "duration_s")
    diagram = build_flexion_diagram(variant, operator, rng, cfg=cfg, faults=faults, controller_kwargs=controller_kwargs)
    SimulatedClock(diagram, cfg.servo_rate_hz).run(duration_s)
    geo = BenchGeometry.from_config(cfg)
    sensors: RodAndSensors = diagram.system("rod")
    c = diagram.system("record").columns()
    K = len(c["t_s"])

    def arr(name, dtype=float):
        return np.asarray(c[name], dtype=dtype).reshape((K, 3) if dtype is float and name.startswith("p_") else (K,))

    p_true, p_wrist = arr("p_tip_true_world"), arr("p_wrist_world")
    straight = RigidShaft(cfg.rod_length_m)
    flex = [
        float(np.linalg.norm(p_true[k] - straight.tip_position(p_wrist[k], geo.p_port))) for k in range(K)
    ]  # eq. (4): a rigid rod's tip
    static_tip = np.zeros(3)
    if sensors.errors is not None:
        u = (geo.p_tip_nominal - geo.p_port) / np.linalg.norm(geo.p_tip_nominal - geo.p_port)
        static_tip = sensors.errors.static_tip_error(
            geo.p_tip_nominal - cfg.tip_sensor_offset_m * u, u, cfg.tip_sensor_offset_m
        )
    states = [s.value for s in c["safety_state"]]
    return TrialLog(
        t_s=arr("t_s"),
        p_tip_true=p_true,
        p_tip_desired=arr("p_tip_desired_world"),
        p_master=arr("p_master_world"),
        p_tip_measured=arr("p_tip_measured_world"),
        depth_beyond_wall_m=np.array([geo.depth(p) for p in p_true]) - cfg.wall_depth_m,
        fallbacks=_first_seen_counts(c["fallback"]),
        safety_events=_first_seen_counts(c["safety_event"]),
        safety_state_final=states[-1] if states else SafetyState.ENABLED.value,
        rod_not_converged=int(sum(not ok for ok in c["rod_converged"])),
        max_tip_force_n=functools.reduce(max, c["tip_force_n"], 0.0),  # Python's max: a NaN force never wins
        max_flexion_m=functools.reduce(max, flex, 0.0),
        registration_fre_m=sensors.errors.fre_m if sensors.errors is not None else math.nan,
        static_tip_error_m=static_tip,
        wrist_deflection_m=arr("wrist_deflection_m"),
        port_sticking=arr("port_sticking", bool),
        port_normal_force_n=arr("port_normal_force_n"),
        p_wrist_world=p_wrist,
        p_wrist_measured_world=arr("p_wrist_measured_world"),
        p_wrist_setpoint_world=arr("p_wrist_setpoint_world"),
        fallback=np.array(c["fallback"], dtype=str),
        safety_state=np.array(states, dtype=str),
        safety_event=np.array(c["safety_event"], dtype=str),
        hold=arr("hold", bool),
        port_prior_weight=arr("port_prior_weight"),
        p_tip_model_world=arr("p_tip_model_world"),
        port_distance_m=arr("port_distance_m"),
    )
