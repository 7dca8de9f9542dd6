"""The virtual-wall demo as blocks: its records, the hand's reference source, the renderer, the
joints with the hand on the tip, and the diagram that wires them (:func:`make_wall_bench`,
:func:`build_wall_diagram`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive, check_unit_vector
from trocar.devices.haptic import HapticInterface
from trocar.errors import ValidationError
from trocar.sim.haptic.kernels import _drive_state_into, _hand_plant_step, _render
from trocar.sim.haptic.wall._setup import WallConfig, _prepare
from trocar.sim.haptic.wall_loop import SimulatedWallSide, build_wall_loop
from trocar.system import (
    Diagram,
    LeafSystem,
    Record,
    check_rate,
    freeze_array,
)


@dataclass(frozen=True)
class HandReference(Record):
    """Where the operator's hand pulls the tip to (the grip's rest point), m, base frame."""

    p_hand_ref_world: np.ndarray


@dataclass(frozen=True)
class RendererInputs(Record):
    q_encoder_rad: np.ndarray


@dataclass(frozen=True)
class WallCommand(Record):
    """The renderer's output: joint torques (N*m), the commanded wall force's magnitude after
    saturation (N), and whether the torques were scaled down to the limits."""

    tau_nm: np.ndarray
    force_n: float
    saturated: bool


@dataclass(frozen=True)
class HandPlantInputs(Record):
    tau_nm: np.ndarray
    p_hand_ref_world: np.ndarray


@dataclass(frozen=True)
class HandDeviceState(Record):
    """The device with the hand after a period: motor and link angles ``(q1, q2, q4)``, the encoder
    readings (rad), the hand's work on the device and the energy the wall's torques put in (J, since the start)."""

    x_motor_rad: np.ndarray
    x_link_rad: np.ndarray
    q_encoder_rad: np.ndarray
    work_hand_j: float
    wall_energy_out_j: float


class HandReferenceSource(LeafSystem):
    """The hand's reference (approach, hold, withdraw, rest) as a periodic source: row
    ``round(t * rate)`` of the table, the last row held after its end. No inputs."""

    Outputs = HandReference
    on_nan = "none"

    def __init__(self, ref_world: np.ndarray, rate_hz: float) -> None:
        ref = np.array(ref_world, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != 3 or not np.all(np.isfinite(ref)):
            raise ValidationError(f"Expected ref_world finite, shape (n, 3), got shape {ref.shape}")
        ref.flags.writeable = False
        self.ref_world = ref
        self.rate_hz = check_rate(rate_hz)

    def initial_output(self) -> HandReference:
        return HandReference(self.ref_world[0])

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs=None) -> HandReference:
        return HandReference(self.ref_world[min(int(round(t * self.rate_hz)), len(self.ref_world) - 1)])


class VirtualWallRenderer(LeafSystem):
    """The 1 kHz virtual wall ``n . p = d`` rendered on the encoders (stateless, one step per period).

    Forward kinematics of the quantised encoder readings, penetration, ``F = K pen n`` (zero-order
    held for the period), ``tau = J^T F`` (:func:`trocar.devices.haptic.render_wrench` in closed
    form for pitch, yaw and the insertion pinion), scaled as a whole to the joint torque limits.
    Encoder readings are synchronous (no sample times, so none is stale or out of order); a
    non-finite reading gives zero torque.
    """

    Inputs = RendererInputs
    Outputs = WallCommand
    on_nan = "fallback"  # a non-finite encoder reading: the last finite command

    def __init__(
        self,
        stiffness_n_per_m: float,
        normal_world: np.ndarray,
        d_wall_m: float,
        r_m: float,
        tau_limit_nm: np.ndarray,
        rate_hz: float,
    ) -> None:
        self.stiffness_n_per_m = check_positive(stiffness_n_per_m, "stiffness_n_per_m", allow_zero=True)
        self.normal_world = check_unit_vector(normal_world, "normal_world")
        self.d_wall_m = float(d_wall_m)
        self.r_m = float(r_m)
        self.tau_limit_nm = np.array(tau_limit_nm, dtype=float).reshape(3)
        self.rate_hz = check_rate(rate_hz)

    def initial_output(self) -> WallCommand:
        return WallCommand(np.zeros(3), 0.0, False)

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs: RendererInputs) -> WallCommand:
        tau = np.empty(3)
        f, sat = _render(
            inputs.q_encoder_rad,
            self.r_m,
            self.stiffness_n_per_m,
            self.normal_world,
            self.d_wall_m,
            self.tau_limit_nm,
            tau,
        )
        tau.flags.writeable = False  # fresh from this step: the record keeps it without a copy
        return WallCommand(tau, f, sat)


class HandDevicePlant(LeafSystem):
    """The three joint drives with the operator's hand on the tip (a mass on the tip, a grip spring
    and damper to the hand's reference), integrated over one period in ``substeps``, then the encoders read (no
    homing offset in this demo): one numba call (:func:`~trocar.sim.haptic.kernels._hand_plant_step`), which
    also writes the output record's three arrays (fresh ones, frozen in place: no copy). It also
    integrates the hand's work ``int F_hand . v_tip dt`` and the wall's energy ``int tau . dq_m``.
    A NaN input propagates (a plant model has no fallback). ``reset()`` returns to the start state.
    """

    Inputs = HandPlantInputs
    Outputs = HandDeviceState

    def __init__(
        self,
        x0_rad: np.ndarray,
        P: np.ndarray,
        r_m: float,
        hand: np.ndarray,
        substeps: int,
        counts: np.ndarray,
        rate_hz: float,
    ) -> None:
        self.x0_rad = np.array(x0_rad, dtype=float).reshape(3)
        self.P = np.array(P, dtype=float)
        self.r_m = float(r_m)
        self.hand = np.array(hand, dtype=float).reshape(3)
        self.substeps = int(substeps)
        self.counts = np.array(counts, dtype=float).reshape(3)
        self.rate_hz = check_rate(rate_hz)
        if self.rate_hz is None or self.substeps < 1:
            raise ValidationError(
                f"Expected a periodic plant (rate_hz > 0) with substeps >= 1, got {rate_hz!r}, {substeps!r}"
            )
        self.h_s = (1.0 / self.rate_hz) / self.substeps
        self._no_offset = np.zeros(3)
        self.reset()

    def _out(self) -> HandDeviceState:
        xm, xl, enc = np.empty(3), np.empty(3), np.empty(3)
        _drive_state_into(self._xm, self._xl, self._no_offset, self.counts, xm, xl, enc)
        return self._record(xm, xl, enc)

    def _record(self, xm: np.ndarray, xl: np.ndarray, enc: np.ndarray) -> HandDeviceState:
        acc = self._acc.tolist()
        return HandDeviceState(
            freeze_array(xm, copy=False), freeze_array(xl, copy=False), freeze_array(enc, copy=False), acc[0], acc[1]
        )

    def initial_output(self) -> HandDeviceState:
        return self._init

    def reset(self) -> None:
        self._xm = self.x0_rad.copy()
        self._xl = self.x0_rad.copy()
        self._vm = np.zeros(3)
        self._vl = np.zeros(3)
        self._acc = np.zeros(2)
        self._init = self._out()

    def step(self, t: float, inputs: HandPlantInputs) -> HandDeviceState:
        xm, xl, enc = np.empty(3), np.empty(3), np.empty(3)
        _hand_plant_step(
            self._xm,
            self._xl,
            self._vm,
            self._vl,
            inputs.tau_nm,
            inputs.p_hand_ref_world,
            self.P,
            self.r_m,
            self.hand,
            self.h_s,
            self.substeps,
            self._acc,
            self._no_offset,
            self.counts,
            xm,
            xl,
            enc,
        )
        return self._record(xm, xl, enc)


@dataclass
class WallBench:
    """The blocks of one virtual-wall run (built by :func:`make_wall_bench`)."""

    cfg: WallConfig
    prep: dict
    reference: HandReferenceSource
    renderer: VirtualWallRenderer
    plant: HandDevicePlant


def make_wall_bench(cfg: WallConfig = WallConfig(), device: HapticInterface | None = None) -> WallBench:
    dev = device or HapticInterface()
    prep = _prepare(cfg, dev)
    rate = cfg.rate_hz
    return WallBench(
        cfg,
        prep,
        HandReferenceSource(prep["ref"], rate),
        VirtualWallRenderer(float(cfg.stiffness_n_per_m), prep["n_vec"], prep["dwall"], prep["r"], prep["lim"], rate),
        HandDevicePlant(prep["x0"], prep["P"], prep["r"], prep["hand"], int(cfg.substeps), prep["counts"], rate),
    )


def build_wall_diagram(bench: WallBench) -> Diagram:
    """The virtual-wall demo as a diagram::

        reference --p_hand_ref_world---------------> plant
        plant     --q_encoder_rad------------------> renderer
        renderer  --tau_nm-------------------------> plant
        plant, renderer --x_link_rad, force_n, saturated--> log     (the state the period starts from)
        plant     --work_hand_j, wall_energy_out_j--> energy  (after the period)

    Order within a rendering period: the hand's reference, the renderer on the encoders, the log,
    the plant (device and hand) over the period, the energy log. Built by
    :func:`trocar.sim.haptic.wall_loop.build_wall_loop` with its simulated side (the same builder ``trocar live
    --scenario haptic`` runs with boundary blocks).
    """
    return build_wall_loop(bench.renderer, SimulatedWallSide(bench.reference, bench.plant, bench.cfg.rate_hz))
