"""A robot speaking CRTK over OpenIGTLink as sawOpenIGTLink maps it (trocar.io.igtl.CrtkCodec, server side), on a
loopback server, for the tests of IgtlRobot's forces, twists and joints."""

from __future__ import annotations

import threading
import time

import numpy as np

from trocar.io.igtl import CRTK_COMMANDS, CommandAuthority, CrtkCodec, CrtkDevices, IgtlError, IgtlServer


class CrtkRobotPeer:
    """The PD wrist plant (1 kHz) behind ``<namespace>/<command>`` devices: three joints, the wrist's base-frame
    x, y, z (prismatic, m; ``joint_units`` only sets the units the codec expects, e.g. revolute for a haptic
    device's efforts in N*m), a handle force/torque sensor, and the commands of the holder of command authority.

    - streams, at ``rate_hz``, ``measured_cp`` (TRANSFORM, mm), ``measured_js`` (NDARRAY (6, 3): position,
      velocity, and the last ``servo_jf`` efforts as the effort row, or none) and ``measured_cf`` (SENSOR 6): the
      handle's wrench, ``bias`` plus a spring of ``stiffness_n_m`` pulling the handle back to where it started (an
      operator holding it there);
    - takes ``servo_cp`` and ``servo_jp`` as position targets, ``servo_cv`` as a velocity (the target moves at it;
      after ``command_timeout_s`` without a new one the velocity is zeroed: the robot's own command watchdog),
      ``servo_jf`` and ``servo_cf`` as efforts (kept, not simulated). Each accepted command is kept in
      ``received`` as ``(command, value)``; refused ones are counted in ``refused``.
    """

    def __init__(
        self,
        namespace: str = "arm",
        commands=tuple(CRTK_COMMANDS),
        *,
        p0_base=(0.05, 0.0, 0.1),
        rate_hz: float = 200.0,
        bias=(0.3, -0.2, 0.1, 0.01, -0.02, 0.005),
        stiffness_n_m: float = 200.0,
        command_timeout_s: float = 0.1,
        joint_units=("m", "m", "m"),
    ):
        from trocar.sim._wrist import WristPDPlant

        self.devices = CrtkDevices.namespace(namespace, commands)
        self.codec = CrtkCodec(self.devices, joint_units=joint_units)
        self.server = IgtlServer("127.0.0.1", 0)
        self.authority = CommandAuthority(self.server)
        self.server.on_disconnect_cb = self.authority.disconnected
        self.port = self.server.port
        self.p_rest = np.asarray(p0_base, float).copy()
        self.plant = WristPDPlant(self.p_rest.copy(), rate_hz=1000.0)
        self.target = self.p_rest.copy()
        self.R = np.eye(3)
        self.v = np.zeros(3)
        self.t_cv = -np.inf
        self.effort: np.ndarray | None = None
        self.bias = np.asarray(bias, float)
        self.stiffness_n_m = float(stiffness_n_m)
        self.command_timeout_s = float(command_timeout_s)
        self.rate_hz = rate_hz
        self.received: list[tuple[str, object]] = []
        self.refused = 0
        self.malformed = 0
        self.streaming = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        return f"igtl://127.0.0.1:{self.port}"

    def commands_of(self, command: str) -> list:
        return [v for c, v in self.received if c == command]

    def _take(self, rec) -> None:
        if self.authority.handle(rec):
            return
        try:
            got = self.codec.decode(rec.message, time.monotonic())
        except IgtlError:
            self.malformed += 1
            return
        if got is None or CRTK_COMMANDS[got.command] != "command":
            return
        if not self.authority.authorise(rec, got.command):
            self.refused += 1
            return
        v = got.value
        self.received.append((got.command, v))
        if got.command == "servo_cp":
            self.target, self.R, self.v = v.T_world_tool[:3, 3].copy(), v.T_world_tool[:3, :3].copy(), np.zeros(3)
        elif got.command == "servo_jp":
            self.target, self.v = np.array(v.position), np.zeros(3)
        elif got.command == "servo_cv":
            self.v, self.t_cv = np.array(v.v_world_m_s), time.monotonic()
        elif got.command == "servo_jf":
            self.effort = np.array(v.effort)

    def _send_state(self) -> None:
        p, t = self.plant.p, time.time()
        if self.devices.measured_cp:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = self.R, p
            self.server.send(self.codec.measured_cp(T, timestamp_s=t))
        if self.devices.measured_js:
            self.server.send(self.codec.measured_js(p, self.plant.v, self.effort, timestamp_s=t))
        if self.devices.measured_cf:
            f = self.bias[:3] + self.stiffness_n_m * (self.p_rest - p)
            self.server.send(self.codec.measured_cf(f, self.bias[3:], timestamp_s=t))

    def _run(self) -> None:
        from trocar.sim._wrist import WristInputs

        t_plant = next_send = time.monotonic()
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            self.server.pump(max(0.0, min(0.002, next_send - time.monotonic())))
            for rec in self.server.drain():
                self._take(rec)
            now = time.monotonic()
            if now - self.t_cv > self.command_timeout_s:
                self.v = np.zeros(3)  # no servo_cv for too long: stop
            n = int((now - t_plant) * 1000.0)
            for _ in range(n):
                self.target = self.target + self.v * 1e-3
                self.plant.step(0.0, WristInputs(self.target.copy()))
            t_plant += n * 1e-3
            if now >= next_send:
                next_send = max(next_send + period, now)
                if self.streaming:
                    self._send_state()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.server.close()
