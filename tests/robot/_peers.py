"""Test peers of the robot backends: a fake clock, a robot behind a loopback OpenIGTLink server,
an emulated MX-106 chain."""

from __future__ import annotations

import math
import threading
import time

import numpy as np


class FakeClock:
    """A clock for deterministic tests; ``advance`` is also the robot's ``sleep``."""

    def __init__(self, t0: float = 100.0):
        self.t = float(t0)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += float(dt)


class IgtlRobotPeer:
    """A robot behind an OpenIGTLink server on loopback: the PD wrist plant stepped on the wall
    clock at 1 kHz, ``WristToTracker`` streamed at ``rate_hz`` (mm, TransformStatus OK),
    ``WristTargetToTracker`` taken as its setpoint from the client holding command authority on
    ``command_device`` (trocar's protocol, :class:`~trocar.io.igtl.CommandAuthority`); every STRING kept in
    ``strings``."""

    def __init__(
        self,
        p0_world=(0.05, 0.0, 0.1),
        rate_hz: float = 144.0,
        measured_device="WristToTracker",
        servo_device="WristTargetToTracker",
        command_device="RobotCommand",
    ):
        from trocar.io.igtl import CommandAuthority, IgtlServer
        from trocar.sim._wrist import WristPDPlant

        self.server = IgtlServer("127.0.0.1", 0)
        self.authority = CommandAuthority(self.server, device=command_device)
        self.server.on_disconnect_cb = self.authority.disconnected
        self.port = self.server.port
        self.plant = WristPDPlant(np.asarray(p0_world, float), rate_hz=1000.0)
        self.target = np.asarray(p0_world, float).copy()
        self.R = np.eye(3)
        self.rate_hz = rate_hz
        self.measured_device, self.servo_device = measured_device, servo_device
        self.received: list[np.ndarray] = []
        self.strings: list[str] = []
        self.streaming = True
        self.status = "OK"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        return f"igtl://127.0.0.1:{self.port}"

    def _run(self) -> None:
        from trocar.io.igtl import Message, String, Transform
        from trocar.sim._wrist import WristInputs

        t_plant = time.monotonic()
        next_send = t_plant
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            self.server.pump(max(0.0, min(0.002, next_send - time.monotonic())))
            for rec in self.server.drain():
                m = rec.message
                if isinstance(m.content, String):
                    self.strings.append(m.content.text)
                if self.authority.handle(rec):
                    continue
                if m.device_name == self.servo_device and isinstance(m.content, Transform):
                    if not self.authority.authorise(rec, "servo_cp"):
                        continue
                    T = np.array(m.content.matrix)
                    self.target = T[:3, 3] * 1e-3
                    self.R = T[:3, :3]
                    self.received.append(T)
            now = time.monotonic()
            n = int((now - t_plant) * 1000.0)
            u = WristInputs(self.target.copy())
            for _ in range(n):
                self.plant.step(0.0, u)
            t_plant += n * 1e-3
            if now >= next_send:
                next_send += period
                if next_send < now:
                    next_send = now + period
                if self.streaming:
                    T = np.eye(4)
                    T[:3, :3] = self.R
                    T[:3, 3] = self.plant.p * 1e3
                    self.server.send(
                        Message(
                            self.measured_device,
                            Transform(T),
                            time.time(),
                            {"TransformStatus": self.status},
                            header_version=2,
                        )
                    )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.server.close()


def emulated_chain(q_start_rad, step_s: float = 0.005, seed: int = 0, dxl_ids=(1, 2, 3)):
    """An MX-106 emulator bus with one tendon test bed per joint (straight sheath, walls at
    +-53.3 deg about 180 deg), each starting at ``q_start_rad`` from its home. Returns the first
    emulator (the bus), not started."""
    from trocar.hardware.emulator import MX106Emulator
    from trocar.sim.homing.bench import TendonBench, setup_config

    rng = np.random.default_rng(seed)
    emu = None
    for k, (i, q) in enumerate(zip(dxl_ids, q_start_rad)):
        cfg = setup_config("straight", 53.3, np.random.default_rng([seed, k]))
        bench = TendonBench.at_start(cfg, math.degrees(q))
        if emu is None:
            emu = MX106Emulator(bench, dxl_id=i, step_s=step_s, rng=np.random.default_rng([seed, k, 1]))
        else:
            emu.add_servo(bench, i, rng=np.random.default_rng([seed, k, 1]))
    del rng
    return emu
