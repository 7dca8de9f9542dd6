"""``trocar live``'s start, stage by stage (:class:`~trocar.runner.RunStages`): connecting, warming, waiting, armed.

- **connecting** (:func:`wait_connected`, :func:`geometry_from_bench`): each peer's connection, then the bench's
  geometry from ``BenchSimInfo`` (trocar bench-sim sends it at connect) unless ``--geometry`` gave it. A peer
  that does not appear is one line (:class:`PeerError`): which peer, how long it was waited for, what to check.
- **warming** (:func:`warm`): every compiled kernel the loop will call compiled (or loaded from numba's cache)
  and run once, then the real-time options applied (``mlockall`` stalls the whole process for 100-200 ms: it
  must happen before any watchdog is armed). On an empty numba cache this takes seconds to a minute, and the
  status line says so.
- **waiting** (:func:`wait_for_peers`): what queued while warming (the start-up backlog) is read and superseded,
  never fed to the controller; then the first complete, fresh sample of each peer is awaited: the tip, the
  wrist sensor (Flex controllers), the master, the robot's ``measured_cp``, and with ``--wall tracked`` a stereo
  pair with its calibration.
- **armed** (:meth:`~trocar.bench.live.LiveLoop.arm`): the robot enabled, holding where it is.

The watchdogs arm after this: the tracker's at the first tick of the run (its peer has delivered by then), the
robot's at ``enable`` (after its first valid sample).
"""

from __future__ import annotations

import json
import time

from trocar.bench._live_geometry import LiveGeometry
from trocar.errors import TrocarError, ValidationError

__all__ = ["PeerError", "drain_backlog", "geometry_from_bench", "wait_connected", "wait_for_peers", "warm"]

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
