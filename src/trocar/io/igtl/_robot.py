"""A robot seen over OpenIGTLink: ``servo_cp`` goes out as a TRANSFORM, ``measured_cp`` comes in.

The robot (or the simulated bench, ``trocar bench-sim``) runs an OpenIGTLink server that streams
the wrist pose (default device ``WristToTracker``) and accepts setpoints (``WristTargetToTracker``);
both in the tracker's frame and in millimetres, as PLUS names and scales transforms. Inside trocar
they are metres in the world frame: ``T_world_wrist = T_world_tracker @ T_tracker_wrist``.

Incoming poses go through :class:`~trocar.io.igtl.IgtlTrackerSource` (units, ``TransformStatus``,
the sender's clock mapped onto ``time.monotonic``), so ``measured_cp().t_s`` is the capture time
on this host's monotonic clock; a sample whose status is not OK makes ``measured_cp`` invalid
(t 0). Everything on the wire is untrusted: the transport rejects malformed, non-rigid and
non-finite messages and counts them (``docs/openigtlink.md``); other devices are ignored.

Safety: once ENABLED, a connection that closes, or no valid ``measured_cp`` for longer than
``peer_timeout_s`` (default 100 ms, the transport's dead-peer rule at 144 Hz), is a FAULT. On
disable, pause and fault the robot stops sending setpoints and, if the peer is still there,
sends the last measured pose once as the setpoint (hold here); on ``command_device`` it also
sends a STRING (``ENABLE``, ``DISABLE``, ``PAUSE``, ``FAULT``) for a robot that has a power state.
Homing is the remote robot's own business: ``is_homed`` is True.

Command authority (``authority="required"``, the default; ``docs/openigtlink.md``, "Command authority"):
:meth:`enable` claims control (``ENABLE`` on ``command_device``, default ``RobotCommand``) after the first
valid ``measured_cp`` and before any setpoint, and waits for the server's ``GRANTED`` and its session token,
which every later ``servo_cp`` (and ``PAUSE`` / ``FAULT`` / ``DISABLE``) carries as ``CommandToken``
metadata; ``DISABLE`` releases it. A ``REFUSED`` claim raises :class:`~trocar.system.RobotError` naming the
holder; an ``INTRUSION`` report (another client tried to command the robot) is a FAULT naming the intruder.
``authority="none"`` speaks to a server without the protocol (a third-party robot server): then nothing
stops another client from commanding that robot, and the user must provide that protection (the docs say how).
"""

from __future__ import annotations

import os
import time

import numpy as np

from trocar.errors import ValidationError
from trocar.geometry import check_choice, check_positive, check_transform
from trocar.io.igtl._authority import CLIENT_NAME_KEY, DEFAULT_COMMAND_DEVICE, TOKEN_KEY, sanitize
from trocar.system._robot import Robot
from trocar.system._robot_values import RobotError, StampedPose

AUTHORITY_MODES = ("required", "none")


def _device(name, what: str) -> str:
    if not isinstance(name, str) or not name or len(name.encode("utf-8")) > 20:
        raise ValidationError(
            f"Expected {what} to be a device name of 1-20 bytes (e.g. 'WristToTracker'), got {name!r}"
        )
    return name


class IgtlRobot(Robot):
    """A robot behind an OpenIGTLink server.

    Parameters
    ----------
    address : str
        ``igtl://HOST:PORT`` of the robot's server.
    measured_device, servo_device : str
        Device names of the measured wrist pose (in) and of the setpoint (out).
    command_device : str, optional
        Device of the STRING power-state commands and of the authority claim (default ``RobotCommand`` with
        ``authority="required"``; with ``"none"``, None: no STRING is sent).
    authority : {"required", "none"}
        ``"required"`` (default): claim command authority in :meth:`enable` and carry its token on every
        command; a server that does not answer the claim within ``connect_timeout_s`` is an error.
        ``"none"``: a server without trocar's authority protocol; no claim, no token (the user must keep
        other clients from commanding that robot: ``docs/openigtlink.md``, "Command authority").
    client_name : str, optional
        How the server names this client to others (default ``"trocar pid <pid>"``; at most 64 characters).
    T_world_tracker : array-like (4, 4), m, optional
        The robot's (tracker's) frame in trocar's world (default identity).
    peer_timeout_s : float
        Longest silence of ``measured_cp`` while enabled (default 0.1 s).
    connect_timeout_s : float
        How long :meth:`enable` waits for the connection and a first valid pose (default 2 s).
    client : IgtlClient, optional
        An existing client (tests); by default one is made from ``address`` by :meth:`connect`.
    pumped : bool
        ``False`` (default): the client reads in a thread of its own. ``True``: no thread; every
        :meth:`update` (so every ``measured_cp``, ``servo_cp``) reads what arrived, and :meth:`fds` lists the
        sockets for the caller's ``select``. A real-time loop wants this: its ``SCHED_FIFO`` thread spinning
        before each tick starves a normal-priority reader thread on a loaded machine (measured: a 38 ms old
        ``measured_cp`` in 1 of 20 starts of ``trocar live`` beside ``trocar bench-sim`` on 2 cores).
    **kwargs
        ``sleep``, ``poll_s``, ``position_tolerance_m``, ``rotation_tolerance_rad``: as :class:`~trocar.system.Robot`; the clock is ``time.monotonic`` (the transport's).
    """

    def __init__(
        self,
        address: str = "igtl://127.0.0.1:18944",
        *,
        measured_device: str = "WristToTracker",
        servo_device: str = "WristTargetToTracker",
        command_device: str | None = None,
        authority: str = "required",
        client_name: str | None = None,
        T_world_tracker=None,
        peer_timeout_s: float = 0.1,
        connect_timeout_s: float = 2.0,
        client=None,
        pumped: bool = False,
        sleep=None,
        **kwargs,
    ):
        from trocar.io.igtl import parse_connect

        self.host, self.port = parse_connect(address, "--robot igtl://HOST:PORT")
        super().__init__(f"igtl://{self.host}:{self.port}", clock=time.monotonic, sleep=sleep, **kwargs)
        self.measured_device = _device(measured_device, "measured_device (--wrist-device)")
        self.servo_device = _device(servo_device, "servo_device (--servo-device)")
        self.authority = check_choice(authority, "authority", AUTHORITY_MODES)
        if command_device is None and self.authority == "required":
            command_device = DEFAULT_COMMAND_DEVICE
        self.command_device = None if command_device is None else _device(command_device, "command_device")
        name = f"trocar pid {os.getpid()}" if client_name is None else client_name
        if not isinstance(name, str) or not 0 < len(name) <= 64 or sanitize(name) != name:
            raise ValidationError(f"Expected client_name printable ASCII of 1-64 characters, got {client_name!r}")
        self.client_name = name
        self.T_world_tracker = (
            np.eye(4) if T_world_tracker is None else check_transform(T_world_tracker, "T_world_tracker").copy()
        )
        self.T_tracker_world = np.linalg.inv(self.T_world_tracker)
        self.peer_timeout_s = check_positive(peer_timeout_s, "peer_timeout_s")
        self.connect_timeout_s = check_positive(connect_timeout_s, "connect_timeout_s")
        self._client = client
        self.pumped = bool(pumped)
        self._source = None
        self._latest = StampedPose.invalid()
        self._last_valid_rx_s = None
        self._was_connected = False
        self.sent = 0
        self._token: str | None = None  # the session token of the command authority we hold
        self._token_conn = 0  # the client's connection count when it was granted (a reconnect voids it)
        self._refusal: str | None = None
        self._grants = 0
        self._intrusion: str | None = None
        self.authority_events: list[tuple[float, str, dict]] = []  # (monotonic s, word, metadata), bounded

    # ------------------------------------------------------------------ link
    def connect(self) -> IgtlRobot:
        """Start the client (reconnecting; in its own thread unless ``pumped``); returns self."""
        if self._source is None:
            from trocar.io.igtl import IgtlClient
            from trocar.io.igtl._tracker import IgtlTrackerSource

            if self._client is None:
                self._client = IgtlClient(self.host, self.port, expected_period_s=None)
            self._source = IgtlTrackerSource(
                self.name, self.measured_device, T_world_tracker=self.T_world_tracker, client=self._client
            )
            if not self.pumped:
                self._client.start()
        return self

    def fds(self) -> list[int]:
        """With ``pumped``: the file descriptors to watch for reading (the client's sockets and wake-up pair);
        when one is readable, call :meth:`update`. Empty before :meth:`connect`."""
        return [] if self._client is None or self._source is None else self._client.fds()

    @property
    def client(self):
        return self._client

    @property
    def stats(self):
        """The transport's counters (accepted, rejected by kind, sent ...)."""
        return self._client.stats if self._client is not None else {}

    def _refresh(self) -> None:
        if self._source is None:
            return
        if self.pumped:
            self._client.pump(0.0)
        recs = self._client.drain()
        self._source.observe_clock(recs)
        for rec in recs:
            if self.command_device is not None and rec.message.device_name == self.command_device:
                self._on_authority(rec.message)
                continue
            s = self._source.sample_from(rec)
            if s is None:
                continue
            if s.valid:
                self._latest = StampedPose(max(s.t_s, 1e-9), s.T_world_tool)
                self._last_valid_rx_s = s.t_rx_s
            else:
                self._latest = StampedPose.invalid()
        connected = self._client.connected
        if connected:
            self._was_connected = True
        if self._token is not None and (not connected or self._client.stats["connected"] != self._token_conn):
            self._token = None  # the server released it when the connection closed
        if self._intrusion is not None and self._state.value in ("ENABLED", "PAUSED"):
            why, self._intrusion = self._intrusion, None
            raise RobotError(why)
        if self._state.value in ("ENABLED", "PAUSED"):
            if self._was_connected and not connected:
                self._was_connected = False
                raise RobotError(f"connection lost (device {self.measured_device})")
            age = None if self._last_valid_rx_s is None else time.monotonic() - self._last_valid_rx_s
            if age is None or age > self.peer_timeout_s:
                raise RobotError(
                    f"no valid {self.measured_device} for {'ever' if age is None else f'{age * 1e3:.0f} ms'} "
                    f"(peer timeout {self.peer_timeout_s * 1e3:.0f} ms)"
                )

    def _on_authority(self, msg) -> None:
        """A reply of the robot's server on the command device (``docs/openigtlink.md``, "Command authority")."""
        text = getattr(msg.content, "text", "")
        word = text.strip().upper()[:16] if isinstance(text, str) else ""
        meta = {k: sanitize(v, 128) for k, v in list((msg.metadata or {}).items())[:8]}
        if len(self.authority_events) < 1000:
            self.authority_events.append((time.monotonic(), word, {k: v for k, v in meta.items() if k != TOKEN_KEY}))
        if self.authority != "required":
            return
        if word == "GRANTED":
            token = (msg.metadata or {}).get(TOKEN_KEY, "")
            if 0 < len(token) <= 64 and sanitize(token) == token:
                self._token, self._token_conn = token, self._client.stats["connected"]
                self._grants += 1
        elif word == "REFUSED":
            holder, reason = meta.get("Holder", ""), meta.get("Reason", "") or "no reason given"
            self._refusal = reason if holder and holder in reason else f"{reason} (holder: {holder or 'none'})"
        elif word == "RELEASED":
            self._token = None
        elif word == "INTRUSION" and meta.get("Kind") == "command" and self._token is not None:
            self._intrusion = (
                f"another client commanded the robot: {meta.get('Intruder', 'unknown')} sent "
                f"{meta.get('Device', 'commands')} (refused by the server: {meta.get('Count', '?')} so far); "
                f"treated as a fault"
            )

    def _claim(self) -> None:
        """Claim command authority and wait for the answer (``connect_timeout_s``)."""
        from trocar.io.igtl import Message, String

        self._refusal = None
        self._refresh()  # older replies (a stale REFUSED, RELEASED) before this claim
        self._refusal = None
        meta = {CLIENT_NAME_KEY: self.client_name}
        if self._token is not None:
            meta[TOKEN_KEY] = self._token  # claiming again (re-enable after a fault): the server keeps the token
        if self._send(Message(self.command_device, String("ENABLE"), time.time(), meta, header_version=2)) == 0:
            raise RobotError(f"not connected: the claim on {self.command_device} was not sent")
        deadline, grants = time.monotonic() + self.connect_timeout_s, self._grants
        while True:
            self._refresh()
            if self._refusal is not None:
                raise RobotError(f"command authority refused on {self.command_device}: {self._refusal}")
            if self._grants > grants and self._token is not None:
                return
            if time.monotonic() >= deadline:
                raise RobotError(
                    f"no answer to the claim of command authority on {self.command_device} within "
                    f"{self.connect_timeout_s:g} s: the server does not speak trocar's authority protocol "
                    f"(docs/openigtlink.md, 'Command authority'); for a third-party robot server use "
                    f"authority='none' and keep other clients from commanding it yourself"
                )
            self._sleep(self.poll_s)

    def _measured_cp(self) -> StampedPose:
        return self._latest

    def _send(self, message) -> int:
        if self._client is None:
            return 0
        n = self._client.send(message)
        self.sent += n
        return n

    def _transform_message(self, T_world: np.ndarray):
        from trocar.io.igtl import Message, Transform

        T = self.T_tracker_world @ T_world
        T[:3, 3] *= 1e3  # m -> mm on the wire
        meta = {"TransformStatus": "OK"}
        if self._token is not None:
            meta[TOKEN_KEY] = self._token
        return Message(self.servo_device, Transform(T), time.time(), meta, header_version=2)

    def _send_cp(self, T: np.ndarray) -> None:
        if self.authority == "required" and self._token is None:
            raise RobotError(f"no command authority (lost or released): {self.servo_device} not sent")
        if self._send(self._transform_message(T)) == 0:
            raise RobotError(f"not connected: {self.servo_device} not sent")

    def _say(self, text: str) -> None:
        if self.command_device is None or (self.authority == "required" and self._token is None):
            return  # a client without authority says nothing (it would be refused and reported to the holder)
        from trocar.io.igtl import Message, String

        meta = {} if self._token is None else {TOKEN_KEY: self._token}
        self._send(Message(self.command_device, String(text), time.time(), meta, header_version=2))

    def _enable(self) -> None:
        self.connect()
        deadline = time.monotonic() + self.connect_timeout_s
        while True:
            self._refresh()
            fresh = (
                self._last_valid_rx_s is not None and time.monotonic() - self._last_valid_rx_s <= self.peer_timeout_s
            )
            if self._client.connected and fresh and self._latest.valid:
                break
            if time.monotonic() >= deadline:
                raise RobotError(
                    f"no valid {self.measured_device} from {self.name} within {self.connect_timeout_s:g} s "
                    f"({'connected' if self._client.connected else 'not connected'})"
                )
            self._sleep(self.poll_s)
        if self.authority == "required":
            self._claim()
        else:
            self._say("ENABLE")
        self._hold_here()

    def _hold_here(self) -> None:
        m = self._latest
        if self.authority == "required" and self._token is None:
            return
        if m.valid and self._client is not None and self._client.connected:
            T = np.array(m.T_world_tool)
            if self._send(self._transform_message(T)):
                self._setpoint_cp = StampedPose(time.monotonic(), T)

    def _hold(self, kind: str) -> None:
        self._hold_here()  # the hold setpoint first: a DISABLE releases the authority it is sent with
        self._say(kind.upper())
        if kind == "disable":
            self._token = None

    def _close(self) -> None:
        if self._client is not None:
            if self.pumped:  # write the last hold (the socket takes it, or it is lost with the link)
                for _ in range(5):
                    self._client.pump(0.001)
            else:
                time.sleep(0.005)  # let the thread flush the last hold
            self._client.close()
