"""CRTK over OpenIGTLink: which message type, layout, unit and frame each CRTK command travels as.

The mapping follows the dVRK's bridge, sawOpenIGTLink (``mtsIGTLCRTKBridge.cpp``, ``mtsCISSTToIGTL.cpp``,
``mtsIGTLToCISST.cpp``), where it has one, with device names ``<namespace>/<command>`` (``arm/measured_js``):

- ``measured_cp`` (to the client), ``servo_cp`` (to the robot): TRANSFORM, the tool frame in the robot's base
  frame, translation in **mm**, with ``TransformStatus`` metadata (header version 2), as PLUS sends poses;
- ``measured_js`` (to the client): NDARRAY, float64 of shape (6, n), rows position flag, position, velocity flag,
  velocity, effort flag, effort (flag 1: measured; 0: not, the value 0 on the wire and NaN here); SI: rad or m,
  rad/s or m/s, N*m or N;
- ``servo_jp`` (to the robot): SENSOR, n joint positions, unit rad (all joints revolute), m (all prismatic) or
  none;
- ``servo_jf`` (to the robot): SENSOR, n joint efforts, unit N*m (all revolute), N (all prismatic) or none;
- ``measured_cf`` (to the client): SENSOR, 6 values ``fx fy fz tx ty tz`` in N and N*m without a unit (a SENSOR
  has one unit for its whole array, so the wrench's order and units are the convention, as for
  sawOpenIGTLink's ``prmForceCartesianGet``), base frame, the torque about the sensor's origin;
- ``servo_cf`` (to the robot): SENSOR, the same 6 values: the wrench the robot applies at its tool frame;
- ``servo_cv`` (to the robot): SENSOR, 6 values ``vx vy vz wx wy wz`` in m/s and rad/s without a unit, base frame
  (the order of sawOpenIGTLink's ``measured_cv``).

A received SENSOR whose unit is set is converted by its prefix (``mm`` to m) when its dimension is the
expected one, and refused (:class:`UnitsError`) otherwise; one without a unit is taken as SI. Commands carry the
command authority's ``CommandToken`` metadata (``docs/openigtlink.md``, "Command authority"), so they are sent with
header version 2.

:class:`CrtkCodec` is both sides: a robot's server (``trocar bench-sim``) encodes its measurements and decodes
the commands it receives; :class:`~trocar.io.igtl.IgtlRobot` encodes commands and decodes measurements. Values
are the robot interface's records (:class:`~trocar.system.StampedPose`, :class:`~trocar.system.JointState`,
:class:`~trocar.system.StampedWrench`, :class:`~trocar.system.StampedTwist`) in the holder's world frame,
``T_world_base`` (identity by default: for a robot's own server the world is its base frame) mapping the wire's
base frame into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from trocar._contract import freeze_array
from trocar._validation import check_array, check_transform
from trocar.errors import ValidationError
from trocar.io.igtl._authority import TOKEN_KEY
from trocar.io.igtl._codec import Message
from trocar.io.igtl._content import DEFAULT_RIGID_ATOL, Transform
from trocar.io.igtl._errors import MalformedBodyError, UnitsError
from trocar.io.igtl._ndarray import NDArray
from trocar.io.igtl._sensor import Sensor
from trocar.io.igtl._unit import Unit
from trocar.system._robot_values import EFFORT_UNITS, JointState, StampedPose, StampedTwist, StampedWrench

#: The CRTK commands that travel, each with its direction: ``"measurement"`` (robot to client) or ``"command"``.
CRTK_COMMANDS = {
    "measured_cp": "measurement",
    "measured_js": "measurement",
    "measured_cf": "measurement",
    "servo_cp": "command",
    "servo_jp": "command",
    "servo_jf": "command",
    "servo_cf": "command",
    "servo_cv": "command",
}
_NO_UNIT = Unit()


def check_device_name(name, what: str) -> str:
    """``name`` if it is a device name of 1-20 bytes (the header's ``char[20]``), else :class:`ValidationError`."""
    if not isinstance(name, str) or not name or len(name.encode("utf-8")) > 20:
        raise ValidationError(
            f"Expected {what} to be a device name of 1-20 bytes (e.g. 'WristToTracker'), got {name!r}"
        )
    return name


@dataclass(frozen=True)
class CrtkDevices:
    """The OpenIGTLink device of each CRTK command a robot speaks (None: not on this wire).

    The defaults are trocar's flexion bench (PLUS-style names: ``WristToTracker`` in, ``WristTargetToTracker``
    out); :meth:`namespace` gives sawOpenIGTLink's ``<namespace>/<command>`` names.
    """

    measured_cp: str | None = "WristToTracker"
    servo_cp: str | None = "WristTargetToTracker"
    measured_js: str | None = None
    servo_jp: str | None = None
    servo_jf: str | None = None
    measured_cf: str | None = None
    servo_cf: str | None = None
    servo_cv: str | None = None

    def __post_init__(self):
        seen: dict[str, str] = {}
        for f in fields(self):
            name = getattr(self, f.name)
            if name is None:
                continue
            check_device_name(name, f"the {f.name} device")
            if name in seen:
                raise ValidationError(f"Expected one device per command, got {name!r} for {seen[name]} and {f.name}")
            seen[name] = f.name

    @classmethod
    def namespace(cls, namespace: str, commands) -> CrtkDevices:
        """sawOpenIGTLink's names, ``<namespace>/<command>``, for each of ``commands`` (the others None); e.g.
        ``CrtkDevices.namespace("haptic", ["measured_js", "servo_jf"])``. The whole name holds at most 20 bytes."""
        if not isinstance(namespace, str) or not namespace or "/" in namespace:
            raise ValidationError(f"Expected a namespace without '/' (e.g. 'arm'), got {namespace!r}")
        commands = tuple(commands)
        unknown = [c for c in commands if c not in CRTK_COMMANDS]
        if unknown or not commands:
            raise ValidationError(f"Expected commands among {list(CRTK_COMMANDS)}, got {list(commands)}")
        return cls(**{c: (f"{namespace}/{c}" if c in commands else None) for c in CRTK_COMMANDS})

    @property
    def commands(self) -> tuple[str, ...]:
        """The commands on this wire, in :data:`CRTK_COMMANDS`' order."""
        return tuple(c for c in CRTK_COMMANDS if getattr(self, c) is not None)

    def command_of(self, device: str) -> str | None:
        """The CRTK command a device carries (None: not one of this robot's)."""
        for c in CRTK_COMMANDS:
            if getattr(self, c) == device:
                return c
        return None


class CrtkValue(NamedTuple):
    """A decoded CRTK message: the command, its device, the record (the holder's world frame, SI) and the
    sender's timestamp (s since 1970; 0: none)."""

    command: str
    device: str
    value: StampedPose | JointState | StampedWrench | StampedTwist
    timestamp_s: float


def _uniform_unit(units: tuple[str, ...]) -> Unit:
    """The SENSOR unit of a joint vector: the joints' common unit, none when they differ (or none are given)."""
    return Unit.parse(units[0]) if units and all(u == units[0] for u in units) and units[0] else _NO_UNIT


class CrtkCodec:
    """Encode and decode the CRTK commands of one robot (the module's table).

    Parameters
    ----------
    devices : CrtkDevices
        The device of each command.
    joint_units : sequence of {"rad", "m"}, optional
        One per joint: the joint count that joint vectors and ``measured_js`` must have, and the SENSOR units
        (``servo_jp``: rad or m; ``servo_jf``: N*m or N). Empty: any count, SI assumed.
    T_world_base : array-like (4, 4), m, optional
        The robot's base frame (the wire's frame) in the holder's world frame (default identity).
    header_version : {1, 2}
        Of the measurements sent (commands are always version 2: they carry the command token). Default 2.
    """

    def __init__(self, devices: CrtkDevices, *, joint_units=(), T_world_base=None, header_version: int = 2):
        if not isinstance(devices, CrtkDevices):
            raise ValidationError(f"Expected devices a CrtkDevices, got {devices!r}")
        units = tuple(joint_units)
        bad = [u for u in units if u not in EFFORT_UNITS]
        if bad:
            raise ValidationError(f"Expected joint_units each in {sorted(EFFORT_UNITS)}, got {list(units)}")
        if header_version not in (1, 2):
            raise ValidationError(f"Expected header_version 1 or 2, got {header_version!r}")
        self.devices, self.joint_units, self.header_version = devices, units, header_version
        self.T_world_base = np.eye(4) if T_world_base is None else check_transform(T_world_base, "T_world_base").copy()
        self.T_base_world = np.linalg.inv(self.T_world_base)
        self._R_wb, self._R_bw = self.T_world_base[:3, :3].copy(), self.T_base_world[:3, :3].copy()
        self._scales: dict[tuple[Unit, Unit], float] = {}  # (received, expected) -> the prefix's scale
        self.position_unit = _uniform_unit(units)
        self.effort_unit = _uniform_unit(tuple(EFFORT_UNITS[u] for u in units))

    # ------------------------------------------------------------------ helpers
    def _device(self, command: str) -> str:
        d = getattr(self.devices, command)
        if d is None:
            raise ValidationError(f"Expected a device for {command} in {self.devices}, got None")
        return d

    def _joints(self, v, name: str) -> np.ndarray:
        n = len(self.joint_units)
        return check_array(v, name, (n,) if n else (None,))

    def _message(self, command: str, content, timestamp_s: float, token: str | None, metadata=None) -> Message:
        meta = dict(metadata or {})
        if token is not None:
            meta[TOKEN_KEY] = token
        version = 2 if CRTK_COMMANDS[command] == "command" or meta else self.header_version
        return Message(self._device(command), content, float(timestamp_s), meta, header_version=version)

    def _pose_content(self, T_world_tool) -> Transform:
        # rigid within the receiver's tolerance (what is sent must be accepted; a measured pose held is float32)
        T = self.T_base_world @ check_transform(T_world_tool, "T_world_tool", atol=DEFAULT_RIGID_ATOL)
        T[:3, 3] *= 1e3  # m -> mm on the wire
        return Transform(T)

    # ------------------------------------------------------------------ encode
    def measured_cp(self, T_world_tool, *, timestamp_s: float = 0.0, status: str = "OK") -> Message:
        """The robot's measured pose (4x4, m, world) as a TRANSFORM (mm, base frame) with ``TransformStatus``."""
        return self._message(
            "measured_cp", self._pose_content(T_world_tool), timestamp_s, None, {"TransformStatus": status}
        )

    def servo_cp(self, T_world_tool, *, timestamp_s: float = 0.0, token: str | None = None) -> Message:
        """A Cartesian setpoint (4x4, m, world) as a TRANSFORM (mm, base frame), ``TransformStatus`` OK."""
        return self._message(
            "servo_cp", self._pose_content(T_world_tool), timestamp_s, token, {"TransformStatus": "OK"}
        )

    def measured_js(self, position, velocity=None, effort=None, *, timestamp_s: float = 0.0) -> Message:
        """The joint state as sawOpenIGTLink's NDARRAY (6, n) (flags 0 and values 0 for what is NaN or None)."""
        n = len(self.joint_units) or np.asarray(position, dtype=np.float64).size
        rows = []
        for v, name in ((position, "position"), (velocity, "velocity"), (effort, "effort")):
            if v is None:
                rows += [[0.0] * n, [0.0] * n]
                continue
            a = np.asarray(v, dtype=np.float64)
            if a.shape != (n,):
                raise ValidationError(f"Expected {name} with shape ({n},), finite or NaN (not measured), got {v!r}")
            vals = a.tolist()
            if any(math.isinf(x) for x in vals):
                raise ValidationError(f"Expected {name} with shape ({n},), finite or NaN (not measured), got {v!r}")
            ok = [x == x for x in vals]  # NaN: not measured
            rows += [[1.0 if k else 0.0 for k in ok], [x if k else 0.0 for x, k in zip(vals, ok)]]
        rows = np.array(rows, dtype=np.float64)
        return self._message("measured_js", NDArray(rows), timestamp_s, None)

    def servo_jp(self, q, *, timestamp_s: float = 0.0, token: str | None = None) -> Message:
        """Joint positions (rad or m) as a SENSOR (the joints' common unit)."""
        return self._message("servo_jp", Sensor(self._joints(q, "q"), self.position_unit), timestamp_s, token)

    def servo_jf(self, effort, *, timestamp_s: float = 0.0, token: str | None = None) -> Message:
        """Joint efforts (N*m or N) as a SENSOR (the joints' common effort unit)."""
        return self._message("servo_jf", Sensor(self._joints(effort, "effort"), self.effort_unit), timestamp_s, token)

    def _six(self, a, b, names) -> Sensor:
        a = self._R_bw @ check_array(a, names[0], (3,))
        b = self._R_bw @ check_array(b, names[1], (3,))
        return Sensor(np.concatenate([a, b]))

    def measured_cf(self, force_world_n, torque_world_nm, *, timestamp_s: float = 0.0) -> Message:
        """A measured wrench (N, N*m, world) as a SENSOR of 6 without unit (base frame)."""
        content = self._six(force_world_n, torque_world_nm, ("force_world_n", "torque_world_nm"))
        return self._message("measured_cf", content, timestamp_s, None)

    def servo_cf(self, force_world_n, torque_world_nm, *, timestamp_s: float = 0.0, token: str | None = None):
        """A wrench setpoint (N, N*m, world) as a SENSOR of 6 without unit (base frame)."""
        content = self._six(force_world_n, torque_world_nm, ("force_world_n", "torque_world_nm"))
        return self._message("servo_cf", content, timestamp_s, token)

    def servo_cv(self, v_world_m_s, omega_world_rad_s, *, timestamp_s: float = 0.0, token: str | None = None):
        """A twist setpoint (m/s, rad/s, world) as a SENSOR of 6 without unit (base frame)."""
        content = self._six(v_world_m_s, omega_world_rad_s, ("v_world_m_s", "omega_world_rad_s"))
        return self._message("servo_cv", content, timestamp_s, token)

    # ------------------------------------------------------------------ decode
    def decode(self, message: Message, t_s: float) -> CrtkValue | None:
        """The CRTK value of a received message on one of this robot's devices, stamped ``t_s`` (the receiver's
        clock; the sender's is kept in :attr:`CrtkValue.timestamp_s`); None for another device.

        Raises :class:`MalformedBodyError` (wrong type, length, flags, a non-rigid pose) or :class:`UnitsError`
        (a unit of the wrong dimension), naming the device: the caller counts and drops it, as the transport does.
        """
        command = self.devices.command_of(message.device_name)
        if command is None:
            return None
        c, dev = message.content, message.device_name
        if command in ("measured_cp", "servo_cp"):
            value = self._decode_pose(c, dev, t_s)
        elif command == "measured_js":
            value = self._decode_js(c, dev, t_s)
        elif command in ("servo_jp", "servo_jf"):
            v = self._decode_sensor(
                c, dev, len(self.joint_units) or None, self.position_unit if command == "servo_jp" else self.effort_unit
            )
            nan = np.full(v.size, np.nan)
            value = JointState(t_s, v, nan, nan) if command == "servo_jp" else JointState(t_s, nan, nan, v)
        else:
            v = self._decode_sensor(c, dev, 6, _NO_UNIT)
            a, b = self._R_wb @ v[:3], self._R_wb @ v[3:]
            value = StampedTwist(t_s, a, b) if command == "servo_cv" else StampedWrench(t_s, a, b)
        return CrtkValue(command, dev, value, float(message.timestamp_s))

    def _decode_pose(self, c, dev: str, t_s: float) -> StampedPose:
        if not isinstance(c, Transform):
            raise MalformedBodyError(f"Expected a TRANSFORM on {dev!r}, got {getattr(c, 'TYPE', type(c).__name__)}")
        T = np.array(c.matrix, dtype=np.float64)
        T[:3, 3] *= 1e-3  # mm on the wire -> m
        return StampedPose(t_s, self.T_world_base @ T)

    def _decode_sensor(self, c, dev: str, n: int | None, unit: Unit) -> np.ndarray:
        if not isinstance(c, Sensor):
            raise MalformedBodyError(f"Expected a SENSOR on {dev!r}, got {getattr(c, 'TYPE', type(c).__name__)}")
        if n is not None and c.values.size != n:
            raise MalformedBodyError(f"Expected a SENSOR of {n} values on {dev!r}, got {c.values.size}")
        if c.unit == _NO_UNIT:
            return c.values
        scale = self._scales.get((c.unit, unit))
        if scale is None:
            if unit == _NO_UNIT or not Unit(factors=c.unit.factors).equivalent(unit):
                want = f"no unit or {unit}" if unit != _NO_UNIT else "no unit (SI values in the stated order)"
                raise UnitsError(f"Expected {want} on {dev!r}, got unit {c.unit} (code {c.unit.code:#018x})")
            if len(self._scales) >= 64:
                self._scales.clear()
            scale = self._scales[(c.unit, unit)] = c.unit.scale
        return freeze_array(c.values * scale, copy=False)

    def _decode_js(self, c, dev: str, t_s: float) -> JointState:
        if not isinstance(c, NDArray):
            raise MalformedBodyError(f"Expected an NDARRAY on {dev!r}, got {getattr(c, 'TYPE', type(c).__name__)}")
        a = c.array
        n = len(self.joint_units)
        if a.ndim != 2 or a.shape[0] != 6 or (n and a.shape[1] != n) or a.dtype.kind != "f":
            want = f"(6, {n})" if n else "(6, n)"
            raise MalformedBodyError(f"Expected a float NDARRAY of shape {want} on {dev!r}, got {a.dtype} {a.shape}")
        rows = a.tolist()  # a handful of floats: Python is faster than numpy's per-call cost here
        out = []
        for k in range(3):
            r = []
            for flag, v in zip(rows[2 * k], rows[2 * k + 1]):
                if flag == 1.0 and math.isfinite(v):
                    r.append(v)
                elif flag == 0.0:
                    r.append(math.nan)
                elif flag == 1.0:
                    raise MalformedBodyError(
                        f"Expected finite joint values where flagged on {dev!r}, got {rows[2 * k + 1]}"
                    )
                else:
                    raise MalformedBodyError(f"Expected flags 0 or 1 in rows 0, 2, 4 of {dev!r}, got {rows[2 * k]}")
            out.append(freeze_array(np.array(r, dtype=np.float64), copy=False))
        return JointState(t_s, out[0], out[1], out[2])
