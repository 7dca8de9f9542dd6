"""The ``trocar demo`` scenario: a rigid laparoscopic instrument through a port, driven to targets.

A straight 600 mm shaft (the length of Beasley & Howe's rod) is held at a wrist that follows
its setpoint through a PD inner loop (:class:`~trocar.sim.WristPDPlant`, 1 kHz) and pivots
about a port 460 mm in front of the robot base (the paper's bench, section II-G). The
outer loop is the Straight-Calculate controller of eq. (1)-(4) at 100 Hz, reading the wrist
from the robot's kinematics (encoder-grade noise, 0.01 mm rms per axis, an assumption).
The tip is driven to a list of targets, each held for ``dwell_s``; the tip error is that of
the true tip (the plant's) against the target.

The loop is a :mod:`trocar.system` diagram, the block diagram of Beasley & Howe's Fig. 2::

    targets --p_tip_desired_world--> controller --p_wrist_desired_world--> plant (1 kHz)
    plant --p_wrist_world--> sensor (100 Hz) --p_wrist_world--> controller (100 Hz)
    targets, plant --> probe --> recorder          (the true tip error, logged outside the loop)

The wrist plant is the package's one PD wrist block (:class:`~trocar.sim.WristPDPlant`, the flexion and
image-guided benches' too), the sensor is :class:`~trocar.sim.WristSensor`; the strict tip controller
enters through :class:`TipControllerSystem`, which calls the pure update of
:class:`~trocar.control.JacobianTipController`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3
from trocar._validation import check_points, check_positive, check_vector
from trocar.control import JacobianTipController, TipControlInputs, TipControlOutputs
from trocar.errors import ValidationError
from trocar.instruments import RigidShaft
from trocar.sim._wrist import WristPDPlant, WristSensor
from trocar.system import (
    Diagram,
    DiagramBuilder,
    FunctionSource,
    LeafSystem,
    Record,
    Recorder,
    SimulatedClock,
    check_finite,
    record_fields,
)

__all__ = [
    "DemoConfig",
    "DemoResult",
    "default_targets",
    "run_demo",
    "build_demo_diagram",
    "TipTarget",
    "TipCommand",
    "ProbeInputs",
    "DemoSample",
    "TipControllerSystem",
    "DemoProbe",
]

#: Port position (m, world frame with the robot base at the origin, x forward, z up).
PORT_WORLD = np.array([0.46, 0.0, 0.0])
#: Initial wrist position: 300 mm from the port, the shaft pointing 20 degrees down into the body.
WRIST_INITIAL_WORLD = PORT_WORLD - 0.3 * np.array([np.cos(np.radians(20.0)), 0.0, -np.sin(np.radians(20.0))])


def default_targets(shaft_length_m: float = 0.6) -> np.ndarray:
    """Four tip targets (m, world) around the initial tip: 10-20 mm moves in every direction."""
    tip0 = RigidShaft(shaft_length_m).tip_position(WRIST_INITIAL_WORLD, PORT_WORLD)
    offsets_mm = np.array([[0.0, 0.0, -10.0], [0.0, 15.0, -5.0], [10.0, -10.0, 5.0], [-10.0, 0.0, 10.0]])
    return tip0 + offsets_mm * 1e-3


@dataclass(frozen=True)
class DemoConfig:
    """Parameters of the demo (SI units)."""

    shaft_length_m: float = 0.6
    controller_rate_hz: float = 100.0
    servo_rate_hz: float = 1000.0
    dwell_s: float = 2.0
    gain: float = 0.3
    max_wrist_step_m: float = 1e-3
    wrist_noise_m: float = 1e-5
    settle_tolerance_m: float = 1e-4
    final_window_s: float = 0.2

    def __post_init__(self):
        for name in (
            "shaft_length_m",
            "controller_rate_hz",
            "servo_rate_hz",
            "dwell_s",
            "gain",
            "max_wrist_step_m",
            "settle_tolerance_m",
            "final_window_s",
        ):
            check_positive(getattr(self, name), name)
        check_positive(self.wrist_noise_m, "wrist_noise_m", allow_zero=True)
        if self.final_window_s >= self.dwell_s:
            raise ValidationError(f"Expected final_window_s < dwell_s = {self.dwell_s:g}, got {self.final_window_s!r}")


@dataclass(frozen=True)
class DemoResult:
    """Per-target results and the recorded trajectory (columns of equal length)."""

    targets_world: np.ndarray
    final_tip_error_m: np.ndarray
    settle_time_s: np.ndarray
    trajectory: dict[str, np.ndarray]

    @property
    def max_tip_error_m(self) -> float:
        return float(np.max(self.final_tip_error_m))


# ----------------------------------------------------------------------------- records


@dataclass(frozen=True)
class TipTarget(Record):
    """The target in force: its index and the desired tip (m, world)."""

    target_index: int
    p_tip_desired_world: np.ndarray


@dataclass(frozen=True)
class TipCommand(Record):
    """The tip controller's update (the fields of :class:`trocar.control.TipControlOutputs`)."""

    p_wrist_desired_world: np.ndarray
    p_tip_world: np.ndarray
    tip_error_m: float
    sigma_min: float
    damped: bool
    step_limited: bool


@dataclass(frozen=True)
class ProbeInputs(Record):
    """What the probe compares: the target in force and the true wrist (m, world)."""

    target_index: int
    p_tip_desired_world: np.ndarray
    p_wrist_world: np.ndarray


@dataclass(frozen=True)
class DemoSample(Record):
    """One logged row: target, true tip, true wrist (m, world) and the true tip error (m)."""

    target_index: int
    p_tip_desired_x_m: float
    p_tip_desired_y_m: float
    p_tip_desired_z_m: float
    p_tip_x_m: float
    p_tip_y_m: float
    p_tip_z_m: float
    p_wrist_x_m: float
    p_wrist_y_m: float
    p_wrist_z_m: float
    tip_error_m: float


# ----------------------------------------------------------------------------- blocks


class TipControllerSystem(LeafSystem):
    """:class:`~trocar.control.JacobianTipController` as a system: each step calls its pure
    :meth:`~trocar.control.JacobianTipController.update`.

    Inputs are the controller's own :class:`~trocar.control.TipControlInputs`; a non-finite
    input is refused with the controller's ``ValidationError`` naming it. Before its first
    update it commands the initial wrist position, with ``p_tip_world``, ``tip_error_m`` and
    ``sigma_min`` NaN (not computed yet). It does not look at the age of its inputs (the demo's
    wrist sensor is sampled in the same tick); a stale-sample watchdog belongs to the safety
    monitor, which is not on the contract yet.
    """

    Inputs = TipControlInputs
    Outputs = TipCommand
    on_nan = "raise"

    def __init__(self, controller: JacobianTipController, p_wrist_initial_world, *, rate_hz: float = 100.0):
        self.controller = controller
        self._p0 = check_vector(p_wrist_initial_world, "p_wrist_initial_world").copy()
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass  # the controller holds no state between updates

    def initial_output(self) -> TipCommand:
        return TipCommand(self._p0, NAN3, np.nan, np.nan, False, False)

    def step(self, t: float, inputs: TipControlInputs) -> TipCommand:
        out: TipControlOutputs = self.controller.update(inputs)
        return TipCommand(
            out.p_wrist_desired_world, out.p_tip_world, out.tip_error_m, out.sigma_min, out.damped, out.step_limited
        )


class DemoProbe(LeafSystem):
    """The true tip (eq. (4) on the true wrist) against the target: the row the recorder logs.

    A non-finite input is refused with a ``ValidationError`` naming it.
    """

    Inputs = ProbeInputs
    Outputs = DemoSample
    on_nan = "raise"

    def __init__(self, shaft: RigidShaft, p_port_world, *, rate_hz: float = 100.0):
        self.shaft = shaft
        self.p_port_world = check_vector(p_port_world, "p_port_world").copy()
        self.rate_hz = check_positive(rate_hz, "rate_hz")

    def reset(self) -> None:
        pass

    def initial_output(self) -> DemoSample:
        return DemoSample(0, *([np.nan] * 10))

    def step(self, t: float, inputs: ProbeInputs) -> DemoSample:
        check_finite(inputs, "p_tip_desired_world", "p_wrist_world")
        target, p_w = inputs.p_tip_desired_world, inputs.p_wrist_world
        tip = self.shaft.tip_position(p_w, self.p_port_world)
        return DemoSample(
            int(inputs.target_index),
            target[0],
            target[1],
            target[2],
            tip[0],
            tip[1],
            tip[2],
            p_w[0],
            p_w[1],
            p_w[2],
            float(np.linalg.norm(tip - target)),
        )


def build_demo_diagram(rng: np.random.Generator, targets_world: np.ndarray, config: DemoConfig) -> Diagram:
    """The demo's diagram (module docstring): targets, sensor, controller, plant, probe, recorder."""
    targets = np.atleast_2d(targets_world)
    shaft = RigidShaft(config.shaft_length_m)
    rate = config.controller_rate_hz

    def target_at(t: float) -> TipTarget:
        k = min(int(t // config.dwell_s), len(targets) - 1)
        return TipTarget(k, targets[k])

    b = DiagramBuilder()
    b.add("targets", FunctionSource(target_at, TipTarget, rate_hz=rate))
    b.add("sensor", WristSensor(rng, WRIST_INITIAL_WORLD, noise_m=config.wrist_noise_m, rate_hz=rate))
    controller = JacobianTipController(shaft, gain=config.gain, max_wrist_step_m=config.max_wrist_step_m)
    b.add("controller", TipControllerSystem(controller, WRIST_INITIAL_WORLD, rate_hz=rate))
    b.add("plant", WristPDPlant(WRIST_INITIAL_WORLD, rate_hz=config.servo_rate_hz))
    b.add("probe", DemoProbe(shaft, PORT_WORLD, rate_hz=rate))
    b.add("recorder", Recorder(record_fields(DemoSample), rate_hz=rate))

    b.connect("targets.p_tip_desired_world", "controller.p_tip_desired_world")
    b.connect("sensor.p_wrist_world", "controller.p_wrist_world")
    b.fix_input("controller.p_port_world", PORT_WORLD)
    b.connect("controller.p_wrist_desired_world", "plant.p_wrist_setpoint_world")
    b.connect("plant", "sensor")  # p_wrist_world, v_wrist_world
    b.connect("targets", "probe")  # target_index, p_tip_desired_world
    b.connect("plant.p_wrist_world", "probe.p_wrist_world")
    b.connect("probe", "recorder")  # every logged field by name
    return b.build()


def run_demo(rng: np.random.Generator, targets_world=None, config: DemoConfig = DemoConfig()) -> DemoResult:
    """Run the closed-loop demo and return per-target tip errors.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the wrist-measurement noise.
    targets_world : array-like, shape (K, 3), m, optional
        Tip targets; :func:`default_targets` if omitted.
    config : DemoConfig
    """
    targets = (
        default_targets(config.shaft_length_m)
        if targets_world is None
        else check_points(targets_world, "targets_world")
    )
    targets = np.atleast_2d(targets)
    diagram = build_demo_diagram(rng, targets, config)
    SimulatedClock(diagram, config.servo_rate_hz).run(config.dwell_s * len(targets))
    recorder = diagram.system("recorder")
    traj = {k: np.asarray(v) for k, v in recorder.columns().items()}
    final = np.empty(len(targets))
    settle = np.empty(len(targets))
    for k in range(len(targets)):
        t0, t1 = k * config.dwell_s, (k + 1) * config.dwell_s
        sel = (traj["t_s"] >= t0) & (traj["t_s"] < t1)
        t_k, e_k = traj["t_s"][sel], traj["tip_error_m"][sel]
        final[k] = float(np.mean(e_k[t_k >= t1 - config.final_window_s]))
        outside = np.nonzero(e_k > config.settle_tolerance_m)[0]
        if outside.size == 0:
            settle[k] = 0.0
        elif outside[-1] + 1 < len(e_k):
            settle[k] = float(t_k[outside[-1] + 1] - t0)
        else:
            settle[k] = np.nan  # never settled within the dwell
    return DemoResult(targets, final, settle, traj)
