"""``trocar live --scenario haptic``: the haptic study's virtual wall rendered live against a haptic device.

Where the wall is rendered: here, in ``trocar live``, one network round trip from the device. The device (a real
one, or ``trocar bench-sim --scenario haptic``) streams ``haptic/measured_js`` at 1 kHz; each sample, as it
arrives, steps the wall loop of :func:`trocar.sim.haptic.wall_loop.build_wall_loop` -- the same
:class:`~trocar.sim.haptic.wall.VirtualWallRenderer` as the study (``K * penetration`` on the encoder readings,
``tau = J^T F``, saturated), event-driven -- and the torques go back at once as ``haptic/servo_jf``
(:class:`~trocar.io.igtl.IgtlRobot`, command authority claimed by ``enable``). The passivity observer
(:class:`~trocar.sim.haptic.passivity.PassivityObserver`) sits at this port: it sees the encoder readings as
they arrive and the torques as they leave, so it measures the wall *with* the network's delay.

Measured per rendered sample (the table ``ticks``): the encoder readings, the torques, the commanded force, the
penetration on the encoders (mm), the observer's energy; ``render_ms`` (the sample handled -> ``servo_jf``
written: the callback that read it to the send's return) and ``age_ms`` (the measurement's instant, the device's
stamp on this host's clock, -> ``servo_jf`` written: the one-way delay plus the rendering). The round trip as the
device sees it is the bench's (``bench-sim``'s summary, ``round_trip_ms``).

Safety: any error, a signal, a lost device (no ``measured_js`` for ``robot_timeout_s``: the robot's FAULT) or the
end of the duration ends the run with the robot disabled (``IgtlRobot`` sends zero torques on disable and fault;
the device zeroes them itself after its own silence limit).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3
from trocar.bench._haptic_bench import HAPTIC_JOINT_UNITS, HAPTIC_JOINTS
from trocar.sim.haptic.kernels import _true_penetration
from trocar.sim.haptic.passivity import PassivityEnergy
from trocar.sim.haptic.wall import VirtualWallRenderer, WallCommand, WallConfig, make_wall_bench
from trocar.sim.haptic.wall_loop import build_wall_loop
from trocar.system import (
    DiagramBuilder,
    ExternalSource,
    LeafSystem,
    NoOutputs,
    OperatingState,
    RealTimeExecutor,
    Record,
)

#: The per-sample table of a haptic live run.
HAPTIC_LIVE_COLUMNS = (
    "t_s",
    "q1_rad",
    "q2_rad",
    "q3_rad",
    "tau1_nm",
    "tau2_nm",
    "tau3_nm",
    "force_n",
    "saturated",
    "penetration_mm",
    "energy_in_mj",
    "render_ms",
    "age_ms",
)
#: Exit codes (as ``trocar live``'s): 0 the duration ran out, 3 a fault (a lost device), 130 / 143 a signal.
_EXIT = {"duration": 0, "fault": 3, "SIGINT": 130, "SIGTERM": 143}


@dataclass(frozen=True)
class EncoderSample(Record):
    """A received ``measured_js``: the encoder readings (rad), the measurement's instant (this host's monotonic
    s) and when it was handled (executor s)."""

    q_encoder_rad: np.ndarray
    t_meas_s: float
    t_rx_s: float


@dataclass(frozen=True)
class _SendInputs(Record):
    command: WallCommand
    energy: PassivityEnergy
    sample: EncoderSample


class _TorqueSender(LeafSystem):
    """The sink that sends the rendered torques as ``servo_jf`` and logs the sample (side effects in sinks only)."""

    Inputs = _SendInputs
    Outputs = NoOutputs
    rate_hz = None

    def __init__(self, live: HapticLive):
        self.live = live

    def initial_output(self) -> NoOutputs:
        return NoOutputs()

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs: _SendInputs) -> NoOutputs:
        self.live._send(t, inputs.command, inputs.energy, inputs.sample)
        return NoOutputs()


class HapticLiveSide:
    """The wall loop's plant side on the wall clock: the device's ``measured_js`` in (``js_rx``), its
    ``servo_jf`` out (``servo``)."""

    encoder_source = "js_rx.q_encoder_rad"

    def __init__(self, live: HapticLive):
        self.live = live

    def add_sensing(self, b: DiagramBuilder) -> None:
        b.add("js_rx", ExternalSource(EncoderSample(NAN3, -math.inf, -math.inf)))

    def add_actuation(self, b: DiagramBuilder, command: str) -> None:
        b.add("servo", _TorqueSender(self.live))
        b.connect(command, "servo.command")
        b.connect("passivity", "servo.energy")
        b.connect("js_rx", "servo.sample", triggers=False)


class HapticLive:
    """The virtual wall rendered live (see the module docstring).

    Parameters
    ----------
    robot : IgtlRobot
        The haptic device, ``pumped`` (its sockets read from this loop), with ``measured_js`` and ``servo_jf``.
    cfg : WallConfig, optional
        The wall (stiffness, plane) and the device's start pose it is placed from (default: the study's).
    table : TableStream, optional
        Where each rendered sample's row goes (:data:`HAPTIC_LIVE_COLUMNS`).
    say : callable, optional
        Status lines (stderr).
    **executor_kwargs
        Those of :class:`~trocar.system.RealTimeExecutor`.
    """

    def __init__(self, robot, *, cfg: WallConfig | None = None, table=None, say=None, **executor_kwargs):
        self.robot, self.table, self.say = robot, table, say
        self.cfg = cfg if cfg is not None else WallConfig()
        wall = make_wall_bench(self.cfg)
        self.prep = p = wall.prep
        renderer = VirtualWallRenderer(
            float(self.cfg.stiffness_n_per_m), p["n_vec"], p["dwall"], p["r"], p["lim"], None
        )
        self.diagram = build_wall_loop(renderer, HapticLiveSide(self), observer=True)
        self.executor = RealTimeExecutor(self.diagram, **executor_kwargs)
        self.executor.add_poller(robot.fds, self._on_ready, every_s=0.01)
        self.rows: list[tuple] = []
        self.counts = {"samples": 0, "rendered": 0, "send_failed": 0}
        self.reason: str | None = None
        self._last_t_meas = -math.inf
        self._warm_up()

    def _warm_up(self) -> None:
        """The renderer's and the observer's kernels once before the clock starts, then the diagram reset."""
        from trocar.sim.haptic.passivity import PassivityInputs
        from trocar.sim.haptic.wall import RendererInputs

        x0 = self.prep["x0"]
        cmd = self.diagram.system("renderer").step(0.0, RendererInputs(x0))
        self.diagram.system("passivity").step(0.0, PassivityInputs(x0, cmd.tau_nm))
        _true_penetration(np.array([x0]), self.prep["r"], self.prep["n_vec"], self.prep["dwall"])
        self.diagram.reset()

    def _on_ready(self, t: float) -> None:
        js = self.robot.measured_js()  # reads what arrived (pumped), applies the peer timeout
        if self.robot.last_state is OperatingState.FAULT:
            self.reason = "fault"
            self.executor.stop(f"fault: {self.robot.fault_reason}")
            return
        if js.valid and js.t_s != self._last_t_meas:
            self._last_t_meas = js.t_s
            self.counts["samples"] += 1
            self.executor.inject("js_rx", t, EncoderSample(js.position, js.t_s, t))

    def _send(self, t: float, cmd: WallCommand, energy: PassivityEnergy, s: EncoderSample) -> None:
        try:
            self.robot.servo_jf(cmd.tau_nm)
        except Exception as exc:  # noqa: BLE001 - any failure to command is the end of the run, torques zeroed
            self.counts["send_failed"] += 1
            self.reason = "fault"
            self.executor.stop(f"fault: servo_jf not sent ({type(exc).__name__}: {exc})")
            return
        t_sent, mono = self.executor.now(), time.monotonic()
        self.counts["rendered"] += 1
        q, tau = s.q_encoder_rad.tolist(), cmd.tau_nm.tolist()
        row = (t, *q, *tau, cmd.force_n, cmd.saturated, math.nan, 1e3 * energy.energy_in_j)
        row += (1e3 * (t_sent - s.t_rx_s), 1e3 * (mono - s.t_meas_s))
        self.rows.append(row)

    def run(self, duration_s: float) -> int:
        """Enable the device (claim command authority), render until ``duration_s``, a signal or a fault; the
        device is disabled (zero torques) on every way out. Returns the exit code."""
        try:
            self.executor.apply_realtime()  # before enable: mlockall stalls 100-200 ms, past the device's timeout
            self.robot.enable()
            self.executor.run(duration_s)
        finally:
            self.robot.disable()
            self.executor.release_realtime()
        ended = self.executor.stop_reason or "duration"
        if self.reason is None:
            self.reason = ended if ended in _EXIT else "duration"
        return _EXIT.get(self.reason, 3)

    def table_columns(self) -> dict[str, np.ndarray]:
        """The rows as columns, the penetration on the encoders filled in (forward kinematics, vectorised)."""
        cols = {c: np.array([r[i] for r in self.rows]) for i, c in enumerate(HAPTIC_LIVE_COLUMNS)}
        if self.rows:
            q = np.stack([cols["q1_rad"], cols["q2_rad"], cols["q3_rad"]], axis=1)
            cols["penetration_mm"] = 1e3 * _true_penetration(q, self.prep["r"], self.prep["n_vec"], self.prep["dwall"])
        return cols

    def summary(self) -> dict:
        """``summary.json``: the task measure (max penetration on the encoders), the observer, the delays."""
        cols = self.table_columns()
        n = len(self.rows)

        def stats(a):
            return {
                "median": round(float(np.median(a)), 4) if n else None,
                "p99": round(float(np.percentile(a, 99)), 4) if n else None,
                "max": round(float(np.max(a)), 4) if n else None,
            }

        e = cols["energy_in_mj"]
        return {
            "scenario": "haptic",
            "reason": self.reason,
            "ended": self.executor.stop_reason,
            "duration_s": float(self.executor.t),
            "samples": n,
            "rate_hz": n / self.executor.t if self.executor.t > 0 else None,
            "max_penetration_mm": float(np.max(cols["penetration_mm"])) if n else None,
            "passivity": {
                "energy_final_mj": float(e[-1]) if n else None,
                "energy_min_mj": float(np.min(e)) if n else None,
                "passive": bool(np.min(e) >= 0.0) if n else None,
            },
            "render_ms": stats(cols["render_ms"]),
            "age_ms": stats(cols["age_ms"]),
            "counts": dict(self.counts),
            "wall": {
                "stiffness_n_per_mm": float(self.cfg.stiffness_n_per_m) * 1e-3,
                "rendered_in": "trocar live, one network round trip from the device",
            },
            "timing": self.executor.stats(),
        }


def open_haptic_robot(address: str, *, peer_timeout_s: float = 0.1, connect_timeout_s: float = 5.0):
    """The haptic device behind ``igtl://HOST:PORT`` (``haptic/measured_js`` in, ``haptic/servo_jf`` out, command
    authority required), pumped by the live loop; connected."""
    from trocar.io.igtl import CrtkDevices, IgtlRobot

    robot = IgtlRobot(
        address,
        devices=CrtkDevices.namespace("haptic", ["measured_js", "servo_jf"]),
        joint_names=HAPTIC_JOINTS,
        joint_units=HAPTIC_JOINT_UNITS,
        peer_timeout_s=peer_timeout_s,
        connect_timeout_s=connect_timeout_s,
        pumped=True,
    )
    return robot.connect()


def run_haptic_live(robot, duration_s: float, *, run=None, say=None, **executor_kwargs) -> tuple[int, dict]:
    """Render the wall against ``robot`` (:func:`open_haptic_robot`) for ``duration_s``; with ``run`` (a
    :class:`~trocar.runner.RunDirectory`) the table ``ticks`` and ``summary.json`` are written. The robot is
    closed (disabled: zero torques) on every way out. Returns ``(exit code, summary)``."""
    live = None
    try:
        live = HapticLive(robot, say=say, **executor_kwargs)
        code = live.run(duration_s)
    except BaseException:
        robot.close()
        if live is not None and run is not None and live.rows:
            _write(run, live)
        raise
    robot.close()
    return code, _write(run, live) if run is not None else live.summary()


def _write(run, live: HapticLive) -> dict:
    """The table ``ticks`` and ``summary.json`` (without the timing: the manifest has it); returns the summary."""
    summary = live.summary()
    run.write_table("ticks", live.table_columns())
    run.write_summary({k: v for k, v in summary.items() if k != "timing"})
    return summary
