"""The rod, the silicone's load and the two EM sensors of Beasley & Howe's flexion bench as one block.

:class:`RodAndSensors` is the tracker-rate (144 Hz) component of the bench's plant: at the robot servo's
wrist (its input, :class:`ServoWrist`) it solves the rod's true shape
(:class:`trocar.sim.flexion.rod.DiscreteRod`: 3-D large deflection, sliding port with optional stick-slip
friction, self-weight) under the silicone's tip load, updates the silicone, and samples the EM wrist
sensor and the EM sensor 20 mm from the tip with the paper's noise, the tracker's latency, static tracker
errors and injected faults (its output, :class:`RodSensorOutputs`). The bench's parameters, geometry,
silicone, faults and port friction are in :mod:`trocar.sim.flexion.plant`.

World frame: origin on the robot base axis, ``x`` forward (toward the port and the silicone), ``z`` up.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from trocar._contract import NAN3
from trocar.geometry import matrix_from_rotation_vector
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, PortFriction, SensorFault, SiliconeTarget
from trocar.sim.flexion.rod import DiscreteRod
from trocar.sim.flexion.sensors import SensorErrors, draw_sensor_errors
from trocar.system import GeneratorSnapshot, LeafSystem, Record, check_finite, check_rate

__all__ = ["ServoWrist", "RodSensorOutputs", "RodAndSensors"]


@dataclass(frozen=True)
class ServoWrist(Record):
    """Where the robot's servo (encoders) holds the wrist (m, world): the rod's input."""

    p_wrist_servo_world: np.ndarray


@dataclass(frozen=True)
class RodSensorOutputs(Record):
    """One EM tracker update with the rod's truth (m, world; unit tangents; s; N).

    Attributes
    ----------
    p_wrist_world, wrist_direction_world, t_wrist_s
        The EM wrist sensor: position, tangent (toward the tip) and its measurement time.
    p_tip_world, tip_direction_world, t_tip_s
        The tracked tip (tip sensor + its offset along its tangent), its tangent and measurement time
        (faults applied, :class:`~trocar.sim.flexion.plant.SensorFault`).
    p_tip_true_world, p_wrist_true_world, p_wrist_servo_world
        The rod's true tip (the solve's), the true wrist (moved by port friction, if any) and the servo's.
    tip_direction_true_world, wrist_direction_true_world
        The rod's exact unit tangents at the tip (``DiscreteRod.point_at(solution, L)``) and at the wrist.
    p_tip_end_true_world
        The tip as ``DiscreteRod.point_at(solution, L)`` gives it (what the endoscope sees).
    tip_force_n, rod_converged
        Magnitude of the silicone's force on the tip; whether the rod's Newton solve converged.
    port_sticking, wrist_deflection_m, port_normal_force_n
        Port friction (:class:`~trocar.sim.flexion.plant.PortFriction`; ``False``, 0, 0 without it).
    solved
        False before the first solve (then every position is NaN and every time ``-inf``).
    t_delivered_s
        When the tracker delivered this update (the step time; the measurement times above lag it by the
        tracker's latency).
    sample_times_s
        ``(t_wrist_s,)``: the sample times the safety monitor's watchdog checks (derived).
    """

    p_wrist_world: np.ndarray
    wrist_direction_world: np.ndarray
    t_wrist_s: float
    p_tip_world: np.ndarray
    tip_direction_world: np.ndarray
    t_tip_s: float
    p_tip_true_world: np.ndarray
    p_wrist_true_world: np.ndarray
    p_wrist_servo_world: np.ndarray
    tip_direction_true_world: np.ndarray
    wrist_direction_true_world: np.ndarray
    p_tip_end_true_world: np.ndarray
    tip_force_n: float
    rod_converged: bool
    port_sticking: bool
    wrist_deflection_m: float
    port_normal_force_n: float
    solved: bool
    t_delivered_s: float
    sample_times_s: tuple = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "sample_times_s", (self.t_wrist_s,))
        super().__post_init__()


class RodAndSensors(LeafSystem):
    """The rod, the silicone's load and the two EM sensors as one periodic block (the tracker's 144 Hz).

    Each step, with the robot's servo at ``p_wrist_servo_world``: sets the tissue's time
    (``silicone.set_time(t)``), moves the wrist by the port friction (if any,
    :class:`~trocar.sim.flexion.plant.PortFriction`), solves the rod's true shape
    (:class:`~trocar.sim.flexion.rod.DiscreteRod`: 3-D large deflection, sliding port, self-weight) under the
    silicone's tip load, updates the silicone, and samples the EM wrist sensor and the EM sensor
    ``tip_sensor_offset_m`` from the tip with the paper's noise; the sample delivered is the one measured
    ``cfg.latency_periods`` ticks earlier, with the faults (:class:`~trocar.sim.flexion.plant.SensorFault`)
    applied.

    Parameters
    ----------
    cfg : BenchConfig
    geometry : BenchGeometry
    silicone : SiliconeTarget
        The tissue (or a subclass with a moving surface); the block updates it in place, and ``reset()``
        puts back a copy of it as it was given.
    rng : numpy.random.Generator
        The per-sample noise and the sensors' mounting misalignment (drawn at construction).
    faults : tuple of SensorFault
        Tracker faults, each over its time window.
    errors : SensorErrors, optional
        A realisation of static tracker errors (:mod:`trocar.sim.flexion.sensors`) applied before the
        noise; by default drawn from ``cfg.sensor_errors`` and ``cfg.sensor_error_seed`` (``None`` when
        those are unset: the paper's noise only).
    rate_hz : float, optional
        The block's rate; ``cfg.sensor_rate_hz`` by default.

    Bad input: a non-finite servo wrist is refused (``ValidationError`` naming ``p_wrist_servo_world``: the
    rod cannot be solved there; the safety monitor upstream never sends one). Stale and out-of-order samples
    do not arise (the block is the sensor); the latency and fault models stamp each sample with its
    measurement time. ``reset()`` puts the generator back where it was before the constructor's draws (so
    the mounting misalignment is drawn again identically), the silicone (a fresh copy of the one given),
    a fresh rod and port friction, and clears the counters and the latency queue.

    Attributes read by the benches: ``cfg``, ``geo``, ``silicone``, ``rod``, ``solution`` (the last
    :class:`~trocar.sim.flexion.rod.RodSolution`, ``None`` before the first step), ``friction``
    (:class:`~trocar.sim.flexion.plant.PortFriction` or ``None``), ``errors`` and ``not_converged`` (the
    solves that did not converge).
    """

    Inputs = ServoWrist
    Outputs = RodSensorOutputs
    on_nan = "raise"

    def __init__(
        self,
        cfg: BenchConfig,
        geometry: BenchGeometry,
        silicone: SiliconeTarget,
        rng: np.random.Generator,
        faults: tuple[SensorFault, ...] = (),
        *,
        errors: SensorErrors | None = None,
        rate_hz: float | None = None,
    ):
        self.cfg, self.geo, self.rng, self.faults = cfg, geometry, rng, tuple(faults)
        self.rate_hz = check_rate(cfg.sensor_rate_hz if rate_hz is None else rate_hz)
        per_axis = 1.0 if cfg.noise_axes == "per_axis" else 1.0 / math.sqrt(3.0)
        self.sigma_p = cfg.position_noise_m * per_axis
        self.sigma_a = cfg.angle_noise_rad * per_axis
        if errors is None and cfg.sensor_errors is not None and not cfg.sensor_errors.is_ideal:
            errors = draw_sensor_errors(
                cfg.sensor_errors,
                np.random.default_rng(np.random.SeedSequence(int(cfg.sensor_error_seed), spawn_key=(0xE3,))),
                fiducial_center=0.5 * (geometry.p_wrist_nominal + geometry.p_tip_nominal),
                noise_rms_m=cfg.position_noise_m,
            )
        self.errors: SensorErrors | None = errors
        self._silicone0 = copy.deepcopy(silicone)
        self._rng0 = GeneratorSnapshot(rng)  # before the constructor's draws (mounting misalignment)
        self._start(silicone)

    def _start(self, silicone: SiliconeTarget) -> None:
        """The state of a fresh run: the silicone, the rod, the port friction, the sensors' mounting
        (drawn from ``rng``), the counters and the latency queue."""
        cfg = self.cfg
        self.silicone = silicone
        self.rod = DiscreteRod(
            cfg.rod_length_m,
            cfg.EI,
            cfg.EA,
            segments_wrist_side=cfg.segments_wrist_side,
            segments_tip_side=cfg.segments_tip_side,
            linear_mass_kg_m=cfg.linear_mass_kg_m,
            tol_m=1e-9,
        )
        self.friction = (
            PortFriction(cfg.port_friction_coefficient, cfg.wrist_axial_stiffness_n_m)
            if cfg.port_friction_coefficient > 0
            else None
        )
        m = cfg.sensor_misalignment_rad
        self.R_mount_wrist = matrix_from_rotation_vector(self.rng.normal(0.0, m, 3)) if m > 0 else np.eye(3)
        self.R_mount_tip = matrix_from_rotation_vector(self.rng.normal(0.0, m, 3)) if m > 0 else np.eye(3)
        self.solution = None
        self.not_converged = 0
        self._last_tip: tuple | None = None
        self._delayed: deque = deque(maxlen=cfg.latency_periods + 1)  # measurements awaiting delivery

    def reset(self) -> None:
        self._rng0.restore()
        self._start(copy.deepcopy(self._silicone0))

    def initial_output(self) -> RodSensorOutputs:
        n = NAN3
        return RodSensorOutputs(
            p_wrist_world=n,
            wrist_direction_world=n,
            t_wrist_s=-math.inf,
            p_tip_world=n,
            tip_direction_world=n,
            t_tip_s=-math.inf,
            p_tip_true_world=n,
            p_wrist_true_world=n,
            p_wrist_servo_world=n,
            tip_direction_true_world=n,
            wrist_direction_true_world=n,
            p_tip_end_true_world=n,
            tip_force_n=0.0,
            rod_converged=False,
            port_sticking=False,
            wrist_deflection_m=0.0,
            port_normal_force_n=0.0,
            solved=False,
            t_delivered_s=-math.inf,
        )

    def step(self, t: float, inputs: ServoWrist) -> RodSensorOutputs:
        """One tracker tick: the solve at the servo's wrist and the sample delivered now."""
        check_finite(inputs, "p_wrist_servo_world")
        self.silicone.set_time(t)
        p_wrist_servo = np.asarray(inputs.p_wrist_servo_world, dtype=float)
        p_w, d_w, t_wrist, p_tip, d_tip, t_tip, p_wrist_true, t_wrist_true = self._sample(t, p_wrist_servo)
        sol, fr = self.solution, self.friction
        p_end, d_end = self.rod.point_at(sol, self.cfg.rod_length_m)
        return RodSensorOutputs(
            p_wrist_world=p_w,
            wrist_direction_world=d_w,
            t_wrist_s=t_wrist,
            p_tip_world=p_tip,
            tip_direction_world=d_tip,
            t_tip_s=t_tip,
            p_tip_true_world=sol.tip.copy(),
            p_wrist_true_world=np.array(p_wrist_true, dtype=float),
            p_wrist_servo_world=p_wrist_servo.copy(),
            tip_direction_true_world=d_end,
            wrist_direction_true_world=t_wrist_true,
            p_tip_end_true_world=p_end,
            tip_force_n=float(np.linalg.norm(sol.tip_force)),
            rod_converged=bool(sol.converged),
            port_sticking=fr is not None and bool(fr.sticking),
            wrist_deflection_m=fr.delta_m if fr is not None else 0.0,
            port_normal_force_n=fr.normal_force_n if fr is not None else 0.0,
            solved=True,
            t_delivered_s=float(t),
        )

    def _noisy_dir(self, t: np.ndarray) -> np.ndarray:
        # a small random rotation (rotation vector w, |w| ~ 1e-3 rad): t + w x t, renormalised (error O(|w|^2))
        wx, wy, wz = self.rng.normal(0.0, self.sigma_a, 3).tolist()
        tx, ty, tz = t.tolist()
        dx, dy, dz = tx + wy * tz - wz * ty, ty + wz * tx - wx * tz, tz + wx * ty - wy * tx
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        return np.array([dx / n, dy / n, dz / n])

    def _sample(self, t: float, p_wrist_servo: np.ndarray) -> tuple:
        """The wrist (moved by port friction, if any), the rod's solve (kept in :attr:`solution`), the silicone
        updated, and the EM sample delivered now (latency, faults).

        Returns ``(p_wrist, wrist_direction, t_wrist_s, p_tip, tip_direction, t_tip_s, p_wrist_true,
        wrist_direction_true)`` (m, world; unit tangents; s): the EM wrist sensor, the tracked tip (faults
        applied), the true wrist the rod was solved at and the rod's exact tangent there.
        """
        p_wrist_true = (
            self.friction.wrist(p_wrist_servo, self.geo.p_port) if self.friction is not None else p_wrist_servo
        )
        sol = self.rod.solve(p_wrist_true, self.geo.p_port, self.silicone.load())
        if not sol.converged:
            self.not_converged += 1
        if self.friction is not None:
            self.friction.update(sol.port_arclength, sol.port_force, p_wrist_true, self.geo.p_port)
        self.silicone.update(sol.tip)
        self.solution = sol
        p_s, t_s = self.rod.point_at(sol, self.cfg.rod_length_m - self.cfg.tip_sensor_offset_m)
        t_w = self.rod.wrist_tangent(sol)
        if self.errors is None:
            p_w = p_wrist_true + self.rng.normal(0.0, self.sigma_p, 3)
            d_w = self._noisy_dir(self.R_mount_wrist @ t_w)
            p_s = p_s + self.rng.normal(0.0, self.sigma_p, 3)
            d_t = self._noisy_dir(self.R_mount_tip @ t_s)
        else:  # static errors (field, mounting, registration) first, then the same per-sample noise
            q_w, u_w = self.errors.measure(p_wrist_true, self.R_mount_wrist @ t_w, "wrist")
            q_s, u_s = self.errors.measure(p_s, self.R_mount_tip @ t_s, "tip")
            p_w = q_w + self.rng.normal(0.0, self.sigma_p, 3)
            d_w = self._noisy_dir(u_w)
            p_s = q_s + self.rng.normal(0.0, self.sigma_p, 3)
            d_t = self._noisy_dir(u_s)
        self._delayed.append((p_w, d_w, p_s + self.cfg.tip_sensor_offset_m * d_t, d_t, t))
        # delivered now: the measurement of latency_periods ticks ago (the oldest one, at the start)
        p_w, d_w, p_tip_m, d_t, t_meas = self._delayed[0]
        tip = (p_tip_m, d_t, t_meas)
        for f in self.faults:
            if f.t_start_s <= t < f.t_end_s:
                if f.kind == "nan":
                    tip = (NAN3, NAN3, t)
                elif f.kind in ("freeze", "gap") and self._last_tip is not None:
                    tip = (self._last_tip[0], self._last_tip[1], t_meas if f.kind == "freeze" else self._last_tip[2])
                elif f.kind == "wrist_spike":
                    p_w = p_w + np.array([0.0, f.spike_m, 0.0])
        self._last_tip = tip
        return p_w, d_w, t_meas, tip[0], tip[1], tip[2], p_wrist_true, t_w
