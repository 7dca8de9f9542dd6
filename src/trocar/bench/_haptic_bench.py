"""``trocar bench-sim --scenario haptic``: the haptic interface with a hand on its tip, as a device on one port.

The process runs what a real haptic device is on the bench: the 5-DOF interface's three driven joints (pitch,
yaw, insertion pinion) with the operator's hand on the tip (the haptic study's model,
:class:`~trocar.sim.haptic.wall.HandDevicePlant`: inertia, friction, cable backlash, encoder resolution; the hand
a mass-spring-damper pulled by :class:`~trocar.sim.haptic.wall.WallConfig`'s reference into the wall, held,
withdrawn) at 1 kHz on the wall clock (:class:`~trocar.system.RealTimeExecutor`), and speaks only what such a
device would, on one OpenIGTLink port (``docs/openigtlink.md``, "CRTK over OpenIGTLink"):

=====================  =====  =========================================================================
device                 dir    content
=====================  =====  =========================================================================
``haptic/measured_js``  out   NDARRAY float64 (6, 3) at 1 kHz: the encoder readings (rad, quantised), no
                              velocity, the motor torques applied in that period (N*m)
``haptic/servo_jf``     in    SENSOR of 3, N*m: motor torques, from the command authority's holder only
``RobotCommand``        both  STRING: command authority (``ENABLE`` claims it, ``DISABLE`` releases it)
=====================  =====  =========================================================================

The virtual wall is not here: a haptic device renders what its controller commands. The torques received are
held (zero-order) until the next; with no holder, or no ``servo_jf`` for ``torque_timeout_s`` (default 50 ms:
a lost controller), the motors get zero torque (counted). The hand starts its approach at the first accepted
``servo_jf`` (before it, it rests at the start pose), so a run over the wire and the study's in-process run
share the hand's motion from their first rendered sample. Nothing here is random (``seed`` is recorded only).

Per 1 kHz tick, in order: the hand's reference, the torque to apply (:class:`_TorqueHold`), the encoders read
and sent (:class:`_JointStatePublisher`: the state the period starts from, as the study's renderer reads it),
the plant over the period.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass

import numpy as np

from trocar.errors import ValidationError
from trocar.geometry import check_positive
from trocar.sim.haptic.kernels import _true_penetration
from trocar.sim.haptic.wall import (
    HandDeviceState,
    HandReference,
    HandReferenceSource,
    WallConfig,
    make_wall_bench,
)
from trocar.system import DiagramBuilder, ExternalSource, LeafSystem, NoOutputs, RealTimeExecutor, Record

#: The haptic device's OpenIGTLink devices (sawOpenIGTLink's ``<namespace>/<command>`` names).
HAPTIC_DEVICES = {"measured_js": "haptic/measured_js", "servo_jf": "haptic/servo_jf"}
#: Its joints, in order, and their units (the insertion joint is driven through its pinion: rad).
HAPTIC_JOINTS = ("pitch", "yaw", "insertion")
HAPTIC_JOINT_UNITS = ("rad", "rad", "rad")


@dataclass(frozen=True)
class HapticBenchOptions:
    """What ``trocar bench-sim --scenario haptic`` is told.

    Attributes
    ----------
    seed : int
        Recorded (the haptic scenario draws nothing random).
    torque_timeout_s : float
        Longest silence of ``servo_jf`` before the motors get zero torque (default 0.05 s).
    """

    seed: int = 0
    torque_timeout_s: float = 0.05

    def __post_init__(self):
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValidationError(f"Expected seed an integer >= 0, got {self.seed!r}")
        check_positive(self.torque_timeout_s, "torque_timeout_s")


@dataclass(frozen=True)
class TorqueSample(Record):
    """A received ``servo_jf``: motor torques (N*m) and their receipt (executor s; -inf: none yet)."""

    tau_nm: np.ndarray
    t_rx_s: float


@dataclass(frozen=True)
class AppliedTorque(Record):
    """The torques the motors get this period (N*m) and whether they were zeroed (no holder, or silence)."""

    tau_nm: np.ndarray
    zeroed: bool


class _StartedHand(LeafSystem):
    """The hand's reference (:class:`~trocar.sim.haptic.wall.HandReferenceSource`'s table), from the bench's
    start instant on (``bench.t_start_s``; before it, the first row)."""

    Outputs = HandReference
    on_nan = "none"

    def __init__(self, reference: HandReferenceSource, bench: HapticBenchSim):
        self.reference, self.bench, self.rate_hz = reference, bench, reference.rate_hz

    def initial_output(self) -> HandReference:
        return self.reference.initial_output()

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs=None) -> HandReference:
        t0 = self.bench.t_start_s
        return self.reference.initial_output() if t0 is None else self.reference.step(max(t - t0, 0.0))


@dataclass(frozen=True)
class _HoldInputs(Record):
    command: TorqueSample


class _TorqueHold(LeafSystem):
    """The received torques, held; zero without a holder or after ``timeout_s`` of silence."""

    Inputs = _HoldInputs
    Outputs = AppliedTorque

    def __init__(self, bench: HapticBenchSim, timeout_s: float, rate_hz: float):
        self.bench, self.timeout_s, self.rate_hz = bench, float(timeout_s), rate_hz
        self._zero = np.zeros(3)
        self._zero.flags.writeable = False

    def initial_output(self) -> AppliedTorque:
        return AppliedTorque(self._zero, True)

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs: _HoldInputs) -> AppliedTorque:
        c = inputs.command
        if self.bench.authority.holder is None or not t - c.t_rx_s <= self.timeout_s:
            return AppliedTorque(self._zero, True)
        return AppliedTorque(c.tau_nm, False)


@dataclass(frozen=True)
class _PublishInputs(Record):
    state: HandDeviceState
    applied: AppliedTorque


class _JointStatePublisher(LeafSystem):
    """The sink that sends ``measured_js`` each period and keeps the bench's truth (publishing in sinks only)."""

    Inputs = _PublishInputs
    Outputs = NoOutputs

    def __init__(self, bench: HapticBenchSim, rate_hz: float):
        self.bench, self.rate_hz = bench, rate_hz

    def initial_output(self) -> NoOutputs:
        return NoOutputs()

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs: _PublishInputs) -> NoOutputs:
        self.bench._publish(t, inputs.state, inputs.applied)
        return NoOutputs()


class HapticBenchSim:
    """The haptic device behind one OpenIGTLink port (see the module docstring for the devices).

    Parameters
    ----------
    server : IgtlServer
        Bound, not started (the bench pumps it from its executor).
    options : HapticBenchOptions
    cfg : WallConfig, optional
        The device, the hand and its reference (default: the haptic study's).
    **executor_kwargs
        Those of :class:`~trocar.system.RealTimeExecutor` (``sched_fifo_priority``, ``cpu``, ...).
    """

    def __init__(self, server, options: HapticBenchOptions = HapticBenchOptions(), *, cfg=None, **executor_kwargs):
        from trocar.io.igtl import CommandAuthority, CrtkCodec, CrtkDevices

        self.server, self.options = server, options
        self.cfg = cfg if cfg is not None else WallConfig()
        wall = make_wall_bench(self.cfg)
        self.prep = wall.prep
        rate = float(self.cfg.rate_hz)
        self.t_start_s: float | None = None  # executor time of the first accepted servo_jf: the hand starts
        self.devices = CrtkDevices.namespace("haptic", ["measured_js", "servo_jf"])
        self.codec = CrtkCodec(self.devices, joint_units=HAPTIC_JOINT_UNITS)
        self.authority = CommandAuthority(server)
        previous = server.on_disconnect_cb

        def on_disconnect(conn, previous=previous):
            self.authority.disconnected(conn)
            if previous is not None:
                previous(conn)

        server.on_disconnect_cb = on_disconnect
        b = DiagramBuilder()
        b.add("hand", _StartedHand(wall.reference, self))
        b.add("jf_rx", ExternalSource(TorqueSample(np.zeros(3), -math.inf)))
        b.add("torque", _TorqueHold(self, options.torque_timeout_s, rate))
        b.add("publish", _JointStatePublisher(self, rate))
        b.add("plant", wall.plant)
        b.connect("jf_rx", "torque.command", triggers=False)
        b.connect("plant", "publish.state")
        b.connect("torque", "publish.applied")
        b.connect("torque.tau_nm", "plant.tau_nm")
        b.connect("hand.p_hand_ref_world", "plant.p_hand_ref_world")
        self.diagram = b.build()
        self.executor = RealTimeExecutor(self.diagram, **executor_kwargs)
        self.executor.add_poller(self.server.fds, self._on_ready)
        self.counts = {
            "measured_js_sent": 0,
            "servo_jf_accepted": 0,
            "servo_jf_refused": 0,  # malformed or of the wrong unit (counted by the transport's kinds too)
            "servo_jf_unauthorised": 0,
            "authority_messages": 0,
            "ignored": 0,
            "torque_zeroed_ticks": 0,  # periods with zero torque while a controller had started the hand
            "torque_timeouts": 0,  # times the torques went to zero after commands had been applied
        }
        self._js_epoch: list[float] = []  # measurement instants (s since 1970) of the measured_js sent
        self._rtt_ms: list[float] = []
        self._xl: list[np.ndarray] = []  # the link angles the periods start from, after the hand started
        self._energy: list[tuple[float, float]] = []
        self._was_applied = False
        self._warm_up()

    def _warm_up(self) -> None:
        """One plant period and one encoded message before the clock starts (the numba kernels compile now)."""
        from trocar.io.igtl import encode

        plant = self.diagram.system("plant")
        s = plant.step(0.0, type(plant).Inputs(np.zeros(3), self.prep["ref"][0]))
        encode(self.codec.measured_js(s.q_encoder_rad, None, np.zeros(3), timestamp_s=time.time()))
        _true_penetration(np.array([s.x_link_rad]), self.prep["r"], self.prep["n_vec"], self.prep["dwall"])
        self.diagram.reset()

    def _publish(self, t: float, s: HandDeviceState, applied: AppliedTorque) -> None:
        epoch = self.executor.to_epoch(t)
        self.server.send(self.codec.measured_js(s.q_encoder_rad, None, applied.tau_nm, timestamp_s=epoch))
        self.counts["measured_js_sent"] += 1
        self._js_epoch.append(epoch)
        if self.t_start_s is not None:
            self._xl.append(s.x_link_rad)
            self._energy.append((s.work_hand_j, s.wall_energy_out_j))
            if applied.zeroed:
                self.counts["torque_zeroed_ticks"] += 1
        if applied.zeroed and self._was_applied:
            self.counts["torque_timeouts"] += 1
            self.server.log_event(
                "torque_timeout",
                f"no servo_jf for {self.options.torque_timeout_s * 1e3:g} ms, or no holder: zero torque",
            )
        self._was_applied = not applied.zeroed

    def _on_ready(self, t: float) -> None:
        from trocar.io.igtl import IgtlError

        self.server.pump(0.0)
        for rec in self.server.drain():
            if self.authority.handle(rec):
                self.counts["authority_messages"] += 1
                continue
            if rec.message.device_name != self.devices.servo_jf:
                self.counts["ignored"] += 1
                continue
            if not self.authority.authorise(rec, f"{rec.message.device_name} (servo_jf)"):
                self.counts["servo_jf_unauthorised"] += 1
                continue
            try:
                got = self.codec.decode(rec.message, t)
            except IgtlError as exc:
                self.counts["servo_jf_refused"] += 1
                self.server.log_event(exc.kind, f"{rec.peer} {rec.message.device_name}: {exc}")
                continue
            tau = got.value.effort
            if not np.isfinite(tau).all():
                self.counts["servo_jf_refused"] += 1
                continue
            self.counts["servo_jf_accepted"] += 1
            t_rx = self.executor.to_time(rec.rx_ns)
            if self.t_start_s is None:
                self.t_start_s = t
            self._round_trip(t_rx, got.timestamp_s)
            self.executor.inject("jf_rx", t, TorqueSample(tau, t_rx))

    def _round_trip(self, t_rx_s: float, sent_epoch_s: float) -> None:
        """The wall's delay as the device sees it: this servo_jf's receipt minus the measurement instant of the
        newest measured_js sent before the servo_jf was (a lower bound when the controller answered an older
        one). Same host: one epoch clock."""
        i = bisect.bisect_right(self._js_epoch, sent_epoch_s)
        if i > 0 and sent_epoch_s > 0:
            self._rtt_ms.append(1e3 * (self.executor.to_epoch(t_rx_s) - self._js_epoch[i - 1]))

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float = math.inf) -> dict:
        """Serve until ``duration_s`` (s), :meth:`stop` or SIGINT / SIGTERM; return the summary."""
        self.executor.run(duration_s)
        return self.summary()

    def stop(self, reason: str = "stop") -> None:
        self.executor.stop(reason)

    def truth(self) -> dict:
        """The device's truth since the hand started: the true penetration (link angles, mm), the hand's work and
        the wall's energy into the device (mJ)."""
        if not self._xl:
            return {"max_penetration_mm": None, "hand_work_mj": None, "wall_energy_out_mj": None, "samples": 0}
        pen = _true_penetration(np.array(self._xl), self.prep["r"], self.prep["n_vec"], self.prep["dwall"])
        e = np.array(self._energy)
        return {
            "max_penetration_mm": 1e3 * float(np.max(pen)),
            "hand_work_mj": 1e3 * float(e[-1, 0]),
            "min_hand_work_mj": 1e3 * float(np.min(e[:, 0])),
            "wall_energy_out_mj": 1e3 * float(e[-1, 1]),
            "max_wall_energy_out_mj": 1e3 * float(np.max(e[:, 1])),
            "samples": len(self._xl),
        }

    def summary(self) -> dict:
        rtt = np.array(self._rtt_ms)
        q = (lambda p: round(float(np.percentile(rtt, p)), 4)) if rtt.size else (lambda p: None)
        return {
            "scenario": "haptic",
            "ended": self.executor.stop_reason,
            "t_s": self.executor.t,
            "t_start_s": self.t_start_s,
            "counts": dict(self.counts),
            "round_trip_ms": {"median": q(50), "p99": q(99), "max": q(100), "n": int(rtt.size)},
            "truth": self.truth(),
            "igtl": {k: int(v) for k, v in self.server.stats.items()},
            "authority": self.authority.summary(),
            "timing": self.executor.stats(),
        }


def serve_haptic_bench(
    server, options: HapticBenchOptions, duration_s: float, stages, *, on_listening=None, **executor_kwargs
) -> dict:
    """Warm the haptic bench with ``server`` bound but not listening (a client that comes early is refused and
    retries), apply the real-time options, listen, serve until the duration or a signal.

    Parameters
    ----------
    server : IgtlServer
        Bound with ``listen=False``.
    options : HapticBenchOptions
    duration_s : float
        s (``math.inf``: until SIGINT / SIGTERM).
    stages : RunStages
        The stages ``warming``, ``serving``, ``stopping`` are entered there.
    on_listening : callable, optional
        ``on_listening("HOST:PORT")`` once it listens (``trocar bench-sim`` prints ``bench-sim: serving on
        HOST:PORT``, what ``trocar live --bench-sim`` waits for).
    **executor_kwargs
        Those of :class:`~trocar.system.RealTimeExecutor`.

    Returns
    -------
    dict
        The bench's summary (:meth:`HapticBenchSim.summary`); the server is closed.
    """
    bench = None
    try:
        stages.enter("warming", f"port {server.address} reserved")
        with stages.noting("compiling the haptic kernels, first run only"):
            bench = HapticBenchSim(server, options, **executor_kwargs)
        opts = bench.executor.apply_realtime()
        stages.note("real-time options applied: " + (",".join(k for k, v in opts.items() if v["applied"]) or "none"))
        server.listen()
        stages.enter("serving", server.address)
        if on_listening is not None:
            on_listening(server.address)
        summary = bench.run(duration_s)
        stages.enter("stopping", summary["ended"] or "")
    finally:
        if bench is not None:
            bench.executor.release_realtime()
        server.close()
    return summary
