"""The flexion bench's speed reference in ``benchmarks/bench_system.py``: the closure loop the flexion diagram
replaced (one 144 Hz closure fed the whole bus, on the legacy ``MultiRateLoop`` of ``_reference_loop.py``), over
today's components. Not part of the package and not a test oracle (``tests/sim/test_flexion_diagram.py``
compares with a recorded trace); only the wiring is kept, the components are the package's, so it follows
their interfaces. ``bench_system.py`` checks it gives the diagram's log bitwise before timing both."""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np

from trocar.control.flexion import FlexionControlInputs, controller_for_variant
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.safety import SafetyMonitor
from trocar.geometry import check_positive
from trocar.instruments import RigidShaft
from trocar.sim import WristInputs, WristPDPlant
from trocar.sim.flexion.bench import TrialLog, supervised_wrist_command
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, SiliconeTarget
from trocar.sim.flexion.rod_sensors import RodAndSensors, RodSensorOutputs, ServoWrist

_spec = importlib.util.spec_from_file_location(
    "trocar_reference_loop", Path(__file__).resolve().with_name("_reference_loop.py")
)
_loop = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = _loop
_spec.loader.exec_module(_loop)
MultiRateLoop = _loop.MultiRateLoop


def _master_position(operator, t: float, p_tip_seen_world: np.ndarray) -> np.ndarray:
    """The subject's master position: over its ports when it is a LeafSystem (``SeenTip`` -> ``MasterPosition``),
    else its plain ``step(t, p_tip_seen_world) -> p_master_world`` (the subject before it became one)."""
    Inputs = getattr(type(operator), "Inputs", None)
    if Inputs is None:
        return np.asarray(operator.step(t, p_tip_seen_world), dtype=float)
    return np.asarray(operator.step(t, Inputs(p_tip_seen_world)).p_master_world, dtype=float)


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

    Parameters
    ----------
    variant : {"straight_calculate", "straight_track", "flex_calculate", "flex_track"}
    operator : object with ``step(t, p_tip_seen_world) -> p_master_world`` (see
        :mod:`trocar.sim.flexion.operator`); it sees the true tip (the monitor's camera view).
    rng : numpy.random.Generator
        Sensor noise.
    duration_s : float
    cfg : BenchConfig
    faults : tuple of SensorFault
    controller_kwargs : dict, optional
        Extra :class:`~trocar.control.flexion.FlexionTipController` arguments.
    """
    check_positive(duration_s, "duration_s")
    geo = BenchGeometry.from_config(cfg)
    silicone = SiliconeTarget(cfg, geo)
    sensors = RodAndSensors(cfg, geo, silicone, rng, faults)
    fixture = ForbiddenRegionFixture.below_surface(geo.surface_center, geo.normal_out, cfg.wall_depth_m)
    kw = dict(
        gain=cfg.controller_gain,
        max_wrist_step_m=cfg.max_wrist_step_m,
        straight_tolerance_rad=cfg.straight_tolerance_rad,
        method=cfg.method,
    )
    if controller_kwargs:
        kw.update(controller_kwargs)
    ctrl = controller_for_variant(variant, cfg.rod_length_m, cfg.EI, **kw)
    # start with the tip 5 mm in front of the surface centre (straight rod)
    p_w0 = geo.p_wrist_nominal - 0.005 * np.array(
        [math.cos(math.radians(cfg.rod_inclination_deg)), 0.0, -math.sin(math.radians(cfg.rod_inclination_deg))]
    )
    plant = WristPDPlant(
        p_w0,
        natural_frequency_hz=cfg.wrist_natural_frequency_hz,
        damping_ratio=cfg.wrist_damping_ratio,
        max_speed_m_s=cfg.wrist_max_speed_m_s,
        rate_hz=cfg.servo_rate_hz,
    )
    monitor = SafetyMonitor(p_w0, max_speed_m_s=cfg.max_wrist_step_m * cfg.sensor_rate_hz * 1.5)

    n_max = int(duration_s * cfg.sensor_rate_hz) + 2
    log_t = np.empty(n_max)
    log_true = np.empty((n_max, 3))
    log_des = np.empty((n_max, 3))
    log_master = np.empty((n_max, 3))
    log_meas = np.empty((n_max, 3))
    log_defl = np.zeros(n_max)
    log_stick = np.zeros(n_max, dtype=bool)
    log_normal = np.zeros(n_max)
    counter = {"k": 0}
    fallbacks: dict[str, int] = {}
    events: dict[str, int] = {}
    stats = {"force": 0.0, "flex": 0.0}

    straight = RigidShaft(cfg.rod_length_m)

    class _Outer:
        """EM sample -> operator -> fixture -> controller -> safety monitor (one 144 Hz component)."""

        def step(self, t, bus):
            em: RodSensorOutputs = sensors.step(t, ServoWrist(bus["plant"].p_wrist_world))
            p_master = _master_position(operator, t, em.p_tip_true_world)
            p_des = fixture.apply(p_master).p_tip_adjusted_world
            p_w_ctrl = (
                em.p_wrist_world if cfg.wrist_position_source == "em" else em.p_wrist_servo_world
            )  # EM sensor or robot encoders
            inputs = FlexionControlInputs(
                p_des,
                p_w_ctrl,
                em.wrist_direction_world,
                geo.p_port,
                em.p_tip_world,
                em.tip_direction_world,
                em.t_wrist_s,
                em.t_tip_s,
            )
            out, so = supervised_wrist_command(
                t, ctrl, monitor, inputs, em.p_wrist_servo_world, em.t_wrist_s, fallbacks, events
            )
            k = counter["k"]
            if k < n_max:
                log_t[k] = t
                log_true[k] = em.p_tip_true_world
                log_des[k] = p_des
                log_master[k] = p_master
                log_meas[k] = em.p_tip_world
                if sensors.friction is not None:
                    log_defl[k] = sensors.friction.delta_m
                    log_stick[k] = em.port_sticking
                    log_normal[k] = sensors.friction.normal_force_n
                counter["k"] = k + 1
            stats["force"] = max(stats["force"], em.tip_force_n)
            straight_tip = straight.tip_position(
                em.p_wrist_true_world, geo.p_port
            )  # eq. (4): where a rigid rod's tip would be
            stats["flex"] = max(stats["flex"], float(np.linalg.norm(em.p_tip_true_world - straight_tip)))
            return so.p_wrist_setpoint_world

    loop = MultiRateLoop(cfg.servo_rate_hz)
    loop.add("outer", _Outer(), cfg.sensor_rate_hz, lambda t, bus: bus, initial=p_w0.copy())
    loop.add("plant", plant, cfg.servo_rate_hz, lambda t, bus: WristInputs(bus["outer"]), initial=plant.outputs())
    loop.run(duration_s)

    k = counter["k"]
    static_tip = np.zeros(3)
    if sensors.errors is not None:
        u = (geo.p_tip_nominal - geo.p_port) / np.linalg.norm(geo.p_tip_nominal - geo.p_port)
        static_tip = sensors.errors.static_tip_error(
            geo.p_tip_nominal - cfg.tip_sensor_offset_m * u, u, cfg.tip_sensor_offset_m
        )
    wall_d = np.array([geo.depth(p) for p in log_true[:k]]) - cfg.wall_depth_m
    return TrialLog(
        t_s=log_t[:k].copy(),
        p_tip_true=log_true[:k].copy(),
        p_tip_desired=log_des[:k].copy(),
        p_master=log_master[:k].copy(),
        p_tip_measured=log_meas[:k].copy(),
        depth_beyond_wall_m=wall_d,
        fallbacks=fallbacks,
        safety_events=events,
        safety_state_final=monitor.state.value,
        rod_not_converged=sensors.not_converged,
        max_tip_force_n=stats["force"],
        max_flexion_m=stats["flex"],
        registration_fre_m=sensors.errors.fre_m if sensors.errors is not None else math.nan,
        static_tip_error_m=static_tip,
        wrist_deflection_m=log_defl[:k].copy(),
        port_sticking=log_stick[:k].copy(),
        port_normal_force_n=log_normal[:k].copy(),
    )
