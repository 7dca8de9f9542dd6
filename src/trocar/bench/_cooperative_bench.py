"""bench-sim's cooperative arm (``trocar bench-sim --scenario cooperative``): Hager et al.'s Steady-Hand arm on the
wall clock, speaking CRTK over one OpenIGTLink port as a real cooperative robot would.

What it simulates, at 100 Hz (the study's blocks, :func:`trocar.sim.cooperative.make_cooperative_arm`): the
admittance-controlled arm (IV-A: it integrates the commanded tool twist, saturated as the study's), the 6-axis
handle force/torque sensor **with its bias and the handle's weight** (:class:`~trocar.sim.cooperative.HandleModel`:
the client must tare it and compensate gravity), and the synthetic operator pushing the handle toward the task
(surface following, alignment or targeting on the plane or the concave phantom). The operator's hand is off the
handle until a client holds command authority (its ``ENABLE``); ``grip_delay_s`` later the operator grips the
handle and holds the deadman enable, and the task's clock starts.

The wire (``docs/openigtlink.md``, "The scenarios' devices"), on one port under the one-controller rule
(:class:`~trocar.io.igtl.CommandAuthority`):

- out, each tick: ``arm/measured_cp`` (TRANSFORM, mm), ``arm/measured_cf`` (SENSOR of 6, no unit: N then N*m,
  base frame, bias and weight included), ``arm/deadman`` (SENSOR of 1, sawOpenIGTLink's button convention: 1 held,
  0 released); at connect and every second, ``CooperativeInfo`` (STRING, JSON: the task, the phantom, the offset
  and target, the handle's mass and centre of mass -- what a real bench's configuration would say; not the bias);
- in: ``arm/servo_cv`` (SENSOR of 6, m/s then rad/s, base frame, with the holder's ``CommandToken``); the arm
  moves only while a client holds authority, the deadman is held and the last ``servo_cv`` is at most
  ``command_timeout_s`` old (the arm's own watchdog: zero velocity after that silence).
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time

import numpy as np

from trocar.errors import ValidationError
from trocar.io.igtl import (
    CommandAuthority,
    CrtkCodec,
    CrtkDevices,
    IgtlError,
    IgtlServer,
    Message,
    Sensor,
    String,
    parse_serve,
)
from trocar.sim.cooperative import SURFACES, TASKS, GripInputs, HandleModel, RobotInputs, make_cooperative_arm

INFO_DEVICE = "CooperativeInfo"
INFO_PROTOCOL = "trocar-cooperative/1"
DEADMAN_COMMAND = "deadman"


def cooperative_devices(namespace: str = "arm") -> CrtkDevices:
    """The cooperative arm's CRTK devices: ``<namespace>/measured_cp``, ``measured_cf`` and ``servo_cv``."""
    return CrtkDevices.namespace(namespace, ["measured_cp", "measured_cf", "servo_cv"])


def deadman_device(namespace: str = "arm") -> str:
    """The deadman's device name (a button as sawOpenIGTLink sends one: ``<namespace>/<button>``)."""
    return f"{namespace}/{DEADMAN_COMMAND}"


def _info(arm, task: str, phantom: str, duration_s: float | None) -> dict:
    sc, h = arm.scene, arm.handle
    return {
        "protocol": INFO_PROTOCOL,
        "task": task,
        "phantom": phantom,
        "offset_m": sc.offset_m,
        "target_m": None if sc.target_m is None else [float(x) for x in sc.target_m],
        "task_duration_s": sc.duration_s,
        "rate_hz": arm.rate_hz,
        "handle": {"mass_kg": h.mass_kg, "p_com_tool_m": list(h.p_com_tool_m)},
        "duration_s": duration_s,
    }


class _Signals:
    """SIGINT / SIGTERM set the stop event for the run (main thread only), put back after."""

    def __init__(self, stop: threading.Event, enabled: bool):
        self.stop, self.enabled, self.old, self.reason = stop, enabled, {}, None

    def __enter__(self):
        if self.enabled and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.old[s] = signal.signal(s, self._handler)
        return self

    def _handler(self, signum, frame):
        self.reason = signal.Signals(signum).name
        self.stop.set()

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)


def _sched_fifo(priority: int) -> dict:
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return {"requested": True, "applied": True, "old": old}
    except (OSError, AttributeError) as exc:
        return {"requested": True, "applied": False, "error": str(exc)}


# layout: one 100 Hz loop, its steps in tick order (commands in, operator, sensor, arm, stream out), top to bottom
def serve_cooperative_bench(
    serve: str = "127.0.0.1:18944",
    *,
    task: str = "alignment",
    phantom: str = "plane",
    seed: int = 0,
    duration_s: float | None = None,
    grip_delay_s: float = 0.5,
    command_timeout_s: float = 0.1,
    rt: bool = False,
    on_listening=None,
    stop_event: threading.Event | None = None,
    handle_signals: bool = True,
    handle: HandleModel | None = None,
) -> dict:
    """Serve the simulated cooperative arm on ``serve`` until ``duration_s``, ``stop_event`` or a signal.

    Parameters
    ----------
    serve : str
        ``[HOST:]PORT`` to listen on (host 127.0.0.1 unless given; port 0: a free one).
    task : {"surface_following", "alignment", "targeting"}
        The synthetic operator's task (the study's, ``docs/fixtures.md``).
    phantom : {"plane", "concave"}
        The study's phantom.
    seed : int
        The operator's and the sensor's draws (:func:`~trocar.sim.cooperative.make_cooperative_arm`).
    duration_s : float, optional
        Serve this long (s from listening); default until stopped.
    grip_delay_s : float
        After a client's ENABLE, the operator grips the handle (deadman held) this much later, s.
    command_timeout_s : float
        The servo_cv watchdog, s: no new ``servo_cv`` for this long stops the arm.
    rt : bool
        Run under ``SCHED_FIFO`` (priority 50) where the OS grants it.
    on_listening : callable(int), optional
        Called with the port once the bench listens.
    stop_event : threading.Event, optional
        Set it to stop (a thread serving the bench, in tests).
    handle_signals : bool
        SIGINT / SIGTERM stop the bench (main thread only).
    handle : HandleModel, optional
        The handle's mass, centre of mass and sensor bias (default :class:`~trocar.sim.cooperative.HandleModel`).

    Returns
    -------
    dict
        The run's summary: ``ended`` (``duration``, ``stop``, ``SIGINT``, ``SIGTERM``), ``t_s``, ``ticks``,
        ``timing`` (lateness, overruns, the real-time options), ``counts`` (``servo_cv`` accepted, refused,
        malformed, watchdog stops, ticks the arm moved), the grip time, the authority's summary.
    """
    if task not in TASKS:
        raise ValidationError(f"Expected task in {TASKS}, got {task!r}")
    if phantom not in SURFACES:
        raise ValidationError(f"Expected phantom in {SURFACES}, got {phantom!r}")
    if duration_s is not None and not (isinstance(duration_s, (int, float)) and 0 < duration_s < math.inf):
        raise ValidationError(f"Expected duration_s > 0 s and finite, or None, got {duration_s!r}")
    for name, v in (("grip_delay_s", grip_delay_s), ("command_timeout_s", command_timeout_s)):
        if not (isinstance(v, (int, float)) and 0 <= v <= 60):
            raise ValidationError(f"Expected {name} in [0, 60] s, got {v!r}")
    host, port = parse_serve(serve, "--serve [HOST:]PORT")
    arm = make_cooperative_arm(task, phantom, seed, grip_s=None, handle=handle)
    devices = cooperative_devices()
    codec = CrtkCodec(devices)
    dead_dev = deadman_device()
    info_msg = Message(INFO_DEVICE, String(json.dumps(_info(arm, task, phantom, duration_s))))
    server = IgtlServer(host, port, listen=False)
    authority = CommandAuthority(server)
    server.on_disconnect_cb = authority.disconnected
    server.on_connect_cb = lambda conn: server.send(info_msg, to=conn)
    stop = stop_event or threading.Event()
    counts = {"servo_cv": 0, "refused": 0, "malformed": 0, "watchdog_stops": 0, "moving_ticks": 0}
    period = 1.0 / arm.rate_hz
    lateness: list[float] = []
    overruns = 0
    cmd = (np.zeros(3), np.zeros(3))
    t_cmd = -math.inf
    grip_t = None
    enabled_at = None
    rt_info = _sched_fifo(50) if rt else {"requested": False}
    robot = arm.robot

    def take(rec) -> None:
        nonlocal cmd, t_cmd
        if authority.handle(rec):
            return
        try:
            got = codec.decode(rec.message, time.monotonic())
        except IgtlError:
            counts["malformed"] += 1
            return
        if got is None or got.command != "servo_cv":
            return
        if not authority.authorise(rec, "servo_cv"):
            counts["refused"] += 1
            return
        cmd, t_cmd = (np.array(got.value.v_world_m_s), np.array(got.value.omega_world_rad_s)), time.monotonic()
        counts["servo_cv"] += 1

    with _Signals(stop, handle_signals) as sig:
        server.listen()
        if on_listening is not None:
            on_listening(server.port)
        t0 = time.monotonic()
        k, next_info, was_fresh = 0, 0.0, False
        try:
            while not stop.is_set():
                due = t0 + k * period
                while True:
                    now = time.monotonic()
                    if now >= due:
                        break
                    server.pump(min(due - now, 0.005))
                    for rec in server.drain():
                        take(rec)
                lateness.append(now - due)
                t = k * period
                if duration_s is not None and t >= duration_s:
                    break
                holder = authority.holder is not None
                if holder and enabled_at is None:
                    enabled_at = t
                    grip_t = t + grip_delay_s
                    arm.operator.grip(grip_t)
                elif not holder and enabled_at is not None:
                    enabled_at, arm.operator.grip_s = None, None  # released: the operator lets go
                R = robot.R
                hand = arm.operator.step(t, GripInputs(robot.p.copy(), R[:, 2].copy()))
                reading = arm.sensor.reading(hand.force_world, hand.torque_world, R)
                fresh = now - t_cmd <= command_timeout_s
                if was_fresh and not fresh:
                    counts["watchdog_stops"] += 1
                was_fresh = fresh
                if holder and hand.deadman and fresh:
                    v, w = cmd
                    counts["moving_ticks"] += 1
                else:
                    v, w = np.zeros(3), np.zeros(3)
                out = robot.step(t, RobotInputs(v, w))
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = out.R_world_tool, out.p_tip_world
                stamp = time.time()
                server.send(codec.measured_cp(T, timestamp_s=stamp))
                server.send(codec.measured_cf(reading.force_world, reading.torque_world, timestamp_s=stamp))
                server.send(Message(dead_dev, Sensor(np.array([1.0 if hand.deadman else 0.0])), stamp))
                if t >= next_info:
                    server.send(info_msg)
                    next_info = t + 1.0
                k += 1
                behind = int((time.monotonic() - t0) / period) - k
                if behind > 0:  # overrun: skip the missed instants, never burst
                    overruns += 1
                    k += behind
        finally:
            server.close()
            if rt_info.get("applied"):
                try:
                    os.sched_setscheduler(0, rt_info["old"][0], rt_info["old"][1])
                except OSError:
                    pass
    lat = np.array(lateness) * 1e3 if lateness else np.zeros(1)
    return {
        "scenario": "cooperative",
        "task": task,
        "phantom": phantom,
        "seed": int(seed),
        "port": server.port,
        "ticks": len(lateness),
        "rate_hz": arm.rate_hz,
        "ended": sig.reason or ("stop" if stop.is_set() else "duration"),
        "t_s": len(lateness) * period,
        "grip_s": grip_t,
        "timing": {
            "lateness_median_ms": float(np.median(lat)),
            "lateness_p99_ms": float(np.percentile(lat, 99)),
            "lateness_max_ms": float(lat.max()),
            "overruns": overruns,
            "rt_options": {"sched_fifo": {k: v for k, v in rt_info.items() if k != "old"}},
        },
        "counts": counts,
        "authority": authority.summary(),
        "p_tip_final_world_m": [float(x) for x in robot.p],
    }
