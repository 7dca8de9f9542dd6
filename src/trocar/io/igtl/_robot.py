"""A robot seen over OpenIGTLink: ``servo_cp`` goes out as a TRANSFORM, ``measured_cp`` comes in; and, where the
robot has them, ``measured_js`` (NDARRAY), ``measured_cf`` (SENSOR) in and ``servo_jp``, ``servo_jf``, ``servo_cf``,
``servo_cv`` (SENSOR) out, mapped as the dVRK's sawOpenIGTLink maps them (:mod:`trocar.io.igtl._crtk`).

The robot (or the simulated bench, ``trocar bench-sim``) runs an OpenIGTLink server that streams
the wrist pose (default device ``WristToTracker``) and accepts setpoints (``WristTargetToTracker``);
both in the tracker's frame and in millimetres, as PLUS names and scales transforms. Inside trocar
they are metres in the world frame: ``T_world_wrist = T_world_tracker @ T_tracker_wrist`` (wrenches and twists
are rotated the same way). Which devices a robot has is a :class:`~trocar.io.igtl.CrtkDevices`:
``CrtkDevices.namespace("arm", [...])`` for sawOpenIGTLink's ``<namespace>/<command>`` names; its commands are
:attr:`IgtlRobot.capabilities`, every other raises :class:`~trocar.system.RobotCapabilityError`.

Incoming poses go through :class:`~trocar.io.igtl.IgtlTrackerSource` (units, ``TransformStatus``,
the sender's clock mapped onto ``time.monotonic``), so ``measured_cp().t_s`` is the capture time
on this host's monotonic clock; a sample whose status is not OK makes ``measured_cp`` invalid
(t 0). Everything on the wire is untrusted: the transport rejects malformed, non-rigid and
non-finite messages and counts them (``docs/openigtlink.md``); other devices are ignored.

Safety: once ENABLED, a connection that closes, or no valid sample of a measured device (``measured_cp``,
``measured_js``, ``measured_cf``: each that the robot has) for longer than ``peer_timeout_s`` (default 100 ms, the
transport's dead-peer rule at 144 Hz), is a FAULT. On enable, disable, pause and fault the robot stops sending
setpoints and, if the peer is still there, sends the last measured pose once as the setpoint (hold here) and a
zero twist, wrench and joint effort on each of those command devices it has; on ``command_device`` it also
sends a STRING (``ENABLE``, ``DISABLE``, ``PAUSE``, ``FAULT``) for a robot that has a power state. A velocity or
effort command persists at the robot until the next one: the robot's server must stop by itself when commands
stop coming (``docs/openigtlink.md``, "CRTK over OpenIGTLink").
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

import math
import os
import time

import numpy as np

from trocar.errors import ValidationError
from trocar.geometry import check_choice, check_positive, check_transform
from trocar.io.igtl._authority import CLIENT_NAME_KEY, DEFAULT_COMMAND_DEVICE, TOKEN_KEY, sanitize
from trocar.io.igtl._crtk import CrtkCodec, CrtkDevices, check_device_name
from trocar.io.igtl._errors import IgtlError
from trocar.io.igtl._tracker import ClockOffset
from trocar.system._robot import Robot
from trocar.system._robot_values import JointState, RobotError, StampedPose, StampedTwist, StampedWrench

AUTHORITY_MODES = ("required", "none")
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False


class IgtlRobot(Robot):
    """A robot behind an OpenIGTLink server.

    Parameters
    ----------
    address : str
        ``igtl://HOST:PORT`` of the robot's server.
    devices : CrtkDevices, optional
        The device of each CRTK command the robot has (default: ``measured_cp`` from ``measured_device``,
        ``servo_cp`` to ``servo_device``, nothing else: the flexion bench). At least one measured device (the peer
        timeout watches each).
    measured_device, servo_device : str, optional
        Without ``devices``: the device names of the measured wrist pose (in; default ``WristToTracker``) and of
        the setpoint (out; default ``WristTargetToTracker``).
    joint_names : sequence of str
        The robot's joints, required with a ``measured_js``, ``servo_jp`` or ``servo_jf`` device (e.g. the
        haptic interface's ``("pitch", "yaw", "insertion")``).
    joint_units : sequence of {"rad", "m"}, optional
        One per joint (default all ``"rad"``); the efforts are then N*m or N.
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
        Longest silence of each measured device while enabled (default 0.1 s).
    connect_timeout_s : float
        How long :meth:`enable` waits for the connection and a first valid sample of each measured device
        (default 2 s).
    joint_tolerance_rad : float
        When a ``move_jp`` of revolute joints has arrived (default 0.5 deg; prismatic joints use
        ``position_tolerance_m``).
    client : IgtlClient, optional
        An existing client (tests); by default one is made from ``address`` by :meth:`connect`.
    pumped : bool
        ``False`` (default): the client reads in a thread of its own. ``True``: no thread; every
        :meth:`update` (so every ``measured_cp``, ``servo_cp``) reads what arrived, and :meth:`fds` lists the
        sockets for the caller's ``select``. A real-time loop wants this: its ``SCHED_FIFO`` thread spinning
        before each tick starves a normal-priority reader thread on a loaded machine (measured: a 38 ms old
        ``measured_cp`` in 1 of 20 starts of ``trocar live`` beside ``trocar bench-sim`` on 2 cores).
    **kwargs
        ``sleep``, ``poll_s``, ``position_tolerance_m``, ``rotation_tolerance_rad``: as
        :class:`~trocar.system.Robot`; the clock is ``time.monotonic`` (the transport's).
    """

    def __init__(
        self,
        address: str = "igtl://127.0.0.1:18944",
        *,
        devices: CrtkDevices | None = None,
        measured_device: str | None = None,
        servo_device: str | None = None,
        joint_names=(),
        joint_units=None,
        command_device: str | None = None,
        authority: str = "required",
        client_name: str | None = None,
        T_world_tracker=None,
        peer_timeout_s: float = 0.1,
        connect_timeout_s: float = 2.0,
        joint_tolerance_rad: float = math.radians(0.5),
        client=None,
        pumped: bool = False,
        sleep=None,
        **kwargs,
    ):
        from trocar.io.igtl import parse_connect

        self.host, self.port = parse_connect(address, "--robot igtl://HOST:PORT")
        self.devices = self._devices(devices, measured_device, servo_device)
        self.joint_names, self.joint_units = self._joints(self.devices, joint_names, joint_units)
        super().__init__(f"igtl://{self.host}:{self.port}", clock=time.monotonic, sleep=sleep, **kwargs)
        self.measured_device, self.servo_device = self.devices.measured_cp, self.devices.servo_cp
        self.authority = check_choice(authority, "authority", AUTHORITY_MODES)
        if command_device is None and self.authority == "required":
            command_device = DEFAULT_COMMAND_DEVICE
        self.command_device = None if command_device is None else check_device_name(command_device, "command_device")
        if self.command_device is not None and self.devices.command_of(self.command_device) is not None:
            raise ValidationError(
                f"Expected command_device apart from the CRTK devices, got {self.command_device!r} "
                f"(the {self.devices.command_of(self.command_device)} device)"
            )
        name = f"trocar pid {os.getpid()}" if client_name is None else client_name
        if not isinstance(name, str) or not 0 < len(name) <= 64 or sanitize(name) != name:
            raise ValidationError(f"Expected client_name printable ASCII of 1-64 characters, got {client_name!r}")
        self.client_name = name
        self.T_world_tracker = (
            np.eye(4) if T_world_tracker is None else check_transform(T_world_tracker, "T_world_tracker").copy()
        )
        self.T_tracker_world = np.linalg.inv(self.T_world_tracker)
        self.codec = CrtkCodec(self.devices, joint_units=self.joint_units, T_world_base=self.T_world_tracker)
        self.peer_timeout_s = check_positive(peer_timeout_s, "peer_timeout_s")
        self.connect_timeout_s = check_positive(connect_timeout_s, "connect_timeout_s")
        self.joint_tolerance_rad = check_positive(joint_tolerance_rad, "joint_tolerance_rad")
        self._client = client
        self.pumped = bool(pumped)
        self._source = None
        self._started = False
        self._latest = StampedPose.invalid()
        self._latest_js = JointState.invalid(len(self.joint_names))
        self._latest_cf = StampedWrench.invalid()
        self._stream_clock = ClockOffset()  # the server's clock on ours, for measured_js / measured_cf
        #: receive time (monotonic s) of the last valid sample of each measured device (None: never)
        self._last_valid_rx: dict[str, float | None] = {
            d: None for d in (self.devices.measured_cp, self.devices.measured_js, self.devices.measured_cf) if d
        }
        self._was_connected = False
        self.sent = 0
        self._token: str | None = None  # the session token of the command authority we hold
        self._token_conn = 0  # the client's connection count when it was granted (a reconnect voids it)
        self._refusal: str | None = None
        self._grants = 0
        self._intrusion: str | None = None
        self.authority_events: list[tuple[float, str, dict]] = []  # (monotonic s, word, metadata), bounded

    @staticmethod
    def _devices(devices, measured_device, servo_device) -> CrtkDevices:
        if devices is None:
            return CrtkDevices(
                measured_cp=check_device_name(
                    "WristToTracker" if measured_device is None else measured_device, "measured_device (--wrist-device)"
                ),
                servo_cp=check_device_name(
                    "WristTargetToTracker" if servo_device is None else servo_device, "servo_device (--servo-device)"
                ),
            )
        if not isinstance(devices, CrtkDevices):
            raise ValidationError(f"Expected devices a trocar.io.igtl.CrtkDevices, got {devices!r}")
        if measured_device is not None or servo_device is not None:
            raise ValidationError(
                f"Expected devices or measured_device / servo_device, got both ({devices}, "
                f"{measured_device!r}, {servo_device!r})"
            )
        if not (devices.measured_cp or devices.measured_js or devices.measured_cf):
            raise ValidationError(
                f"Expected a measured device (measured_cp, measured_js or measured_cf: the peer timeout watches it), "
                f"got {devices}"
            )
        return devices

    @staticmethod
    def _joints(devices: CrtkDevices, joint_names, joint_units) -> tuple[tuple[str, ...], tuple[str, ...]]:
        names = tuple(joint_names)
        if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            raise ValidationError(f"Expected joint_names distinct non-empty strings, got {joint_names!r}")
        uses = [c for c in ("measured_js", "servo_jp", "servo_jf") if getattr(devices, c)]
        if uses and not names:
            raise ValidationError(f"Expected joint_names for the {', '.join(uses)} device(s), got none")
        units = ("rad",) * len(names) if joint_units is None else tuple(joint_units)
        if len(units) != len(names) or any(u not in ("rad", "m") for u in units):
            raise ValidationError(
                f"Expected joint_units one of 'rad' or 'm' per joint ({len(names)}), got {joint_units!r}"
            )
        return names, units

    # ------------------------------------------------------------------ capabilities
    @property
    def capabilities(self) -> frozenset[str]:
        """The commands of the devices given: ``move_cp`` / ``move_jp`` need the matching measured device too."""
        d, caps = self.devices, set()
        for c in ("measured_cp", "servo_cp", "measured_js", "servo_jp", "servo_jf", "measured_cf", "servo_cf"):
            if getattr(d, c):
                caps.add(c)
        if d.servo_cv:
            caps.add("servo_cv")
        if d.servo_cp and d.measured_cp:
            caps.add("move_cp")
        if d.servo_jp and d.measured_js:
            caps.add("move_jp")
        return frozenset(caps)

    def _capability_hint(self, command: str) -> str:
        if command == "move_cp" and self.devices.servo_cp:
            return "a measured_cp device to tell when it has arrived"
        if command == "move_jp" and self.devices.servo_jp:
            return "a measured_js device to tell when it has arrived"
        return f"no {command} device: give IgtlRobot(devices=CrtkDevices(..., {command}='<device>'))"

    # ------------------------------------------------------------------ link
    def connect(self) -> IgtlRobot:
        """Start the client (reconnecting; in its own thread unless ``pumped``); returns self."""
        if not self._started:
            from trocar.io.igtl import IgtlClient
            from trocar.io.igtl._tracker import IgtlTrackerSource

            if self._client is None:
                self._client = IgtlClient(self.host, self.port, expected_period_s=None)
            if self.measured_device is not None:
                self._source = IgtlTrackerSource(
                    self.name, self.measured_device, T_world_tracker=self.T_world_tracker, client=self._client
                )
            self._started = True
            if not self.pumped:
                self._client.start()
        return self

    def fds(self) -> list[int]:
        """With ``pumped``: the file descriptors to watch for reading (the client's sockets and wake-up pair);
        when one is readable, call :meth:`update`. Empty before :meth:`connect`."""
        return [] if self._client is None or not self._started else self._client.fds()

    @property
    def client(self):
        return self._client

    @property
    def stats(self):
        """The transport's counters (accepted, rejected by kind, sent ...)."""
        return self._client.stats if self._client is not None else {}

    def _stream_time(self, rec) -> float:
        """The capture time (monotonic s) of a measured_js / measured_cf message: the sender's stamp on our clock
        (the offset observed before, :class:`~trocar.io.igtl._tracker.ClockOffset`), never after its receipt."""
        t_rx, t_send = rec.rx_ns * 1e-9, float(rec.message.timestamp_s)
        off = self._stream_clock.offset_s
        return t_rx if t_send <= 0 or off is None else min(t_rx, t_send + off)

    def _take_stream(self, rec) -> None:
        try:
            v = self.codec.decode(rec.message, max(self._stream_time(rec), 1e-9))
        except IgtlError as exc:  # counted and logged as the transport counts a rejected message
            self._client.stats[exc.kind] += 1
            self._client.log_event(exc.kind, f"{rec.peer} {rec.message.device_name}: {exc}", peer=rec.peer)
            return
        if v.command == "measured_js":
            self._latest_js = v.value
        elif v.command == "measured_cf":
            self._latest_cf = v.value
        else:
            return  # a command device of ours echoed back: not a measurement
        self._last_valid_rx[v.device] = rec.rx_ns * 1e-9

    def _refresh(self) -> None:
        if not self._started:
            return
        if self.pumped:
            self._client.pump(0.0)
        recs = self._client.drain()
        if self._source is not None:
            self._source.observe_clock(recs)
        streams = {self.devices.measured_js, self.devices.measured_cf} - {None}
        for rec in recs:
            if rec.message.device_name in streams and rec.message.timestamp_s > 0:
                self._stream_clock.update(rec.rx_ns * 1e-9, float(rec.message.timestamp_s))
        for rec in recs:
            dev = rec.message.device_name
            if self.command_device is not None and dev == self.command_device:
                self._on_authority(rec.message)
                continue
            if dev in streams:
                self._take_stream(rec)
                continue
            if self._source is None:
                continue
            s = self._source.sample_from(rec)
            if s is None:
                continue
            if s.valid:
                self._latest = StampedPose(max(s.t_s, 1e-9), s.T_world_tool)
                self._last_valid_rx[self.measured_device] = s.t_rx_s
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
                raise RobotError(f"connection lost (device {next(iter(self._last_valid_rx))})")
            now = time.monotonic()
            for dev, t_rx in self._last_valid_rx.items():
                age = None if t_rx is None else now - t_rx
                if age is None or age > self.peer_timeout_s:
                    raise RobotError(
                        f"no valid {dev} for {'ever' if age is None else f'{age * 1e3:.0f} ms'} "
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

    def _measured_js(self) -> JointState:
        return self._latest_js

    def _measured_cf(self) -> StampedWrench:
        return self._latest_cf

    def _reached_jp(self, q_goal: np.ndarray) -> bool:
        js = self._latest_js
        if not js.valid:
            return False
        tol = np.where(np.array(self.joint_units) == "m", self.position_tolerance_m, self.joint_tolerance_rad)
        return bool(np.all(np.abs(js.position - q_goal) <= tol))

    # ------------------------------------------------------------------ commands
    def _send(self, message) -> int:
        if self._client is None:
            return 0
        n = self._client.send(message)
        self.sent += n
        return n

    def _send_command(self, device: str, make) -> None:
        """Send the command ``make(timestamp_s, token)`` builds, or raise :class:`RobotError` (not sent)."""
        if self.authority == "required" and self._token is None:
            raise RobotError(f"no command authority (lost or released): {device} not sent")
        if self._send(make(time.time(), self._token)) == 0:
            raise RobotError(f"not connected: {device} not sent")

    def _transform_message(self, T_world: np.ndarray):
        """The ``servo_cp`` TRANSFORM of ``T_world`` as it goes out now (mm, tracker frame, the token if held)."""
        return self.codec.servo_cp(T_world, timestamp_s=time.time(), token=self._token)

    def _send_cp(self, T: np.ndarray) -> None:
        self._send_command(self.servo_device, lambda t, tok: self.codec.servo_cp(T, timestamp_s=t, token=tok))

    def _send_jp(self, q: np.ndarray) -> None:
        self._send_command(self.devices.servo_jp, lambda t, tok: self.codec.servo_jp(q, timestamp_s=t, token=tok))

    def _send_jf(self, effort: np.ndarray) -> None:
        self._send_command(self.devices.servo_jf, lambda t, tok: self.codec.servo_jf(effort, timestamp_s=t, token=tok))

    def _send_cv(self, v_world_m_s: np.ndarray, omega_world_rad_s: np.ndarray) -> None:
        self._send_command(
            self.devices.servo_cv,
            lambda t, tok: self.codec.servo_cv(v_world_m_s, omega_world_rad_s, timestamp_s=t, token=tok),
        )

    def _send_cf(self, force_world_n: np.ndarray, torque_world_nm: np.ndarray) -> None:
        self._send_command(
            self.devices.servo_cf,
            lambda t, tok: self.codec.servo_cf(force_world_n, torque_world_nm, timestamp_s=t, token=tok),
        )

    def _say(self, text: str) -> None:
        if self.command_device is None or (self.authority == "required" and self._token is None):
            return  # a client without authority says nothing (it would be refused and reported to the holder)
        from trocar.io.igtl import Message, String

        meta = {} if self._token is None else {TOKEN_KEY: self._token}
        self._send(Message(self.command_device, String(text), time.time(), meta, header_version=2))

    # ------------------------------------------------------------------ power
    def _enable(self) -> None:
        self.connect()
        deadline = time.monotonic() + self.connect_timeout_s
        while True:
            self._refresh()
            now = time.monotonic()
            stale = [d for d, t in self._last_valid_rx.items() if t is None or now - t > self.peer_timeout_s]
            if not stale and not self._latest.valid and self.measured_device is not None:
                stale = [self.measured_device]  # the last pose was an invalid sample (TransformStatus not OK)
            if self._client.connected and not stale:
                break
            if now >= deadline:
                raise RobotError(
                    f"no valid {(stale or list(self._last_valid_rx))[0]} from {self.name} within "
                    f"{self.connect_timeout_s:g} s "
                    f"({'connected' if self._client.connected else 'not connected'})"
                )
            self._sleep(self.poll_s)
        if self.authority == "required":
            self._claim()
        else:
            self._say("ENABLE")
        self._hold_here()

    def _hold_here(self) -> None:
        """Hold: a zero twist, wrench and joint effort, the last measured joint positions and pose as the setpoints
        (each on its device, if the robot has it); nothing without authority or a link. Never raises."""
        if self.authority == "required" and self._token is None:
            return
        if self._client is None or not self._client.connected:
            return
        now = time.monotonic()
        d = self.devices
        try:
            if d.servo_cv:
                if self._send(self.codec.servo_cv(_ZERO3, _ZERO3, timestamp_s=time.time(), token=self._token)):
                    self._setpoint_cv = StampedTwist(now, _ZERO3, _ZERO3)
            if d.servo_cf:
                if self._send(self.codec.servo_cf(_ZERO3, _ZERO3, timestamp_s=time.time(), token=self._token)):
                    self._setpoint_cf = StampedWrench(now, _ZERO3, _ZERO3)
            if d.servo_jf:
                zero = np.zeros(len(self.joint_names))
                if self._send(self.codec.servo_jf(zero, timestamp_s=time.time(), token=self._token)):
                    nan = np.full(len(zero), np.nan)
                    self._setpoint_js = JointState(now, nan, nan, zero)
            js = self._latest_js
            if d.servo_jp and js.valid and np.all(np.isfinite(js.position)):
                q = np.array(js.position)
                if self._send(self.codec.servo_jp(q, timestamp_s=time.time(), token=self._token)):
                    nan = np.full(len(q), np.nan)
                    self._setpoint_js = JointState(now, q, nan, nan)
            m = self._latest
            if d.servo_cp and m.valid:
                T = np.array(m.T_world_tool)
                if self._send(self.codec.servo_cp(T, timestamp_s=time.time(), token=self._token)):
                    self._setpoint_cp = StampedPose(now, T)
        except (ValidationError, IgtlError) as exc:  # a measured pose the hold cannot send: say so, hold the rest
            self._event("hold_failed", f"{type(exc).__name__}: {exc}")

    def _hold(self, kind: str) -> None:
        self._hold_here()  # the hold setpoints first: a DISABLE releases the authority it is sent with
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
