"""An MX-106 (Protocol 2.0) emulated on a pseudo-terminal, with the test bed's physics behind it.

:class:`MX106Emulator` opens a pty pair (``os.openpty``) and serves Protocol 2.0 on the master
side in a thread; the slave's name (``/dev/pts/N``) is handed to the *unchanged* driver, which
opens it with ``dynamixel_sdk.PortHandler`` exactly as it would open ``/dev/ttyUSB0``.

Served instructions: PING, READ, WRITE, SYNC READ, SYNC WRITE (others answer with an
Instruction Error). Writes follow the control table's rules: EEPROM items only with torque off,
read-only items refused (Access Error), Goal Current above Current Limit refused (Data Limit
Error). The bus watchdog stops the motor and reads -1 when no instruction arrives within its
period while torque is on.

Clock: in ``"lockstep"`` mode the physics advances by ``step_s`` at every read of the present
values (a sync read or a read touching addresses 120-135), so a run is deterministic and as fast
as the link allows; the Realtime Tick register reports this simulated time. In ``"realtime"`` mode
the physics follows the wall clock.

Fault injection (link): ``drop_rate`` (status packet not sent), ``corrupt_rate`` (one byte of
the status packet flipped, so the CRC fails), ``stalled`` (the device stops answering; on the
first emulator of a bus, the whole bus), and ``hardware_error`` (Hardware Error Status bits;
status packets then carry the alert bit).

Several servos on one bus: :meth:`MX106Emulator.add_servo` adds another MX-106 (its own control
table and bench) behind the same pseudo-terminal, as a daisy chain shares one half-duplex line.
Every instruction packet reaches every servo; each answers what is addressed to it, and the status
packets of a SYNC READ (or a broadcast PING) go out in the order of the ids in the instruction,
as the servos on a real bus answer in turn.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty

import numpy as np

from trocar.devices import dynamixel as dx
from trocar.devices.dynamixel import MX106
from trocar.errors import ValidationError
from trocar.hardware import _protocol2 as p2

__all__ = ["MX106Emulator"]


class MX106Emulator:
    """Protocol 2.0 MX-106 on a pty, backed by a :class:`trocar.sim.homing.bench.TendonBench`.

    Parameters
    ----------
    bench : TendonBench
        The physics; the emulator owns it while running.
    dxl_id : int
    mode : {"lockstep", "realtime"}
    step_s : float
        Simulated time per present-value read in lockstep mode.
    drop_rate, corrupt_rate : float
        Probabilities per status packet.
    rng : numpy.random.Generator, optional
        Source of measurement noise and of the link faults.
    """

    def __init__(
        self,
        bench,
        dxl_id: int = 1,
        mode: str = "lockstep",
        step_s: float = 0.01,
        drop_rate: float = 0.0,
        corrupt_rate: float = 0.0,
        rng: np.random.Generator | None = None,
        current_limit_a: float = 2047 * dx.CURRENT_A_PER_UNIT,
    ) -> None:
        if mode not in ("lockstep", "realtime"):
            raise ValidationError(f"Expected mode in ('lockstep', 'realtime'), got {mode!r}")
        for name, v in (("drop_rate", drop_rate), ("corrupt_rate", corrupt_rate)):
            if not 0.0 <= v <= 1.0:
                raise ValidationError(f"Expected {name} in [0, 1], got {v}")
        if not 0 < step_s <= 0.1:
            raise ValidationError(f"Expected step_s in (0, 0.1], got {step_s}")
        self.bench = bench
        self.dxl_id = int(dxl_id)
        self.mode = mode
        self.step_s = float(step_s)
        self.drop_rate = float(drop_rate)
        self.corrupt_rate = float(corrupt_rate)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.stalled = False
        self.ignore_next = 0  # instruction packets to ignore before answering again
        self.hardware_error = 0
        self.model_number = dx.MX106_MODEL_NUMBER
        self.packets_in = 0
        self.packets_dropped = 0
        self.packets_corrupted = 0
        self._table = bytearray(dx.CONTROL_TABLE_SIZE)
        self._init_table(current_limit_a)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._master = self._slave = None
        self.port_name: str | None = None
        self._last_wall = None
        self._last_instruction_t = 0.0
        self._devices: list[MX106Emulator] = [self]  # the servos behind this bus (the first is self)
        self._bus: MX106Emulator = self

    def add_servo(self, bench, dxl_id: int, **kwargs) -> MX106Emulator:
        """Another MX-106 with id ``dxl_id`` on this emulator's bus (same pseudo-terminal), backed by
        ``bench``; ``kwargs`` as the constructor's (mode defaults to this bus's). Returns the new servo
        (its fault-injection attributes work per servo). Add servos before or while serving."""
        if any(d.dxl_id == int(dxl_id) for d in self._bus._devices):
            raise ValidationError(
                f"Expected a dxl_id not yet on the bus {[d.dxl_id for d in self._bus._devices]}, got {dxl_id}"
            )
        kwargs.setdefault("mode", self.mode)
        kwargs.setdefault("step_s", self.step_s)
        dev = MX106Emulator(bench, dxl_id=dxl_id, **kwargs)
        dev._bus = self._bus
        with self._bus._lock:
            self._bus._devices.append(dev)
        return dev

    @property
    def servos(self) -> list[MX106Emulator]:
        """Every servo on this bus, the first emulator first."""
        return list(self._bus._devices)

    # ------------------------------------------------------------------ table
    def _put(self, item, value: int) -> None:
        self._table[item.address : item.address + item.size] = dx.encode_le(item.encode(value), item.size)

    def _get(self, item) -> int:
        return item.decode(dx.decode_le(self._table[item.address : item.address + item.size]))

    def _init_table(self, current_limit_a: float) -> None:
        self._put(MX106.MODEL_NUMBER, self.model_number)
        self._put(MX106.FIRMWARE_VERSION, 41)
        self._put(MX106.ID, self.dxl_id)
        self._put(MX106.BAUD_RATE, 3)
        self._put(MX106.RETURN_DELAY_TIME, 0)
        self._put(MX106.OPERATING_MODE, 3)
        self._put(MX106.CURRENT_LIMIT, int(round(current_limit_a / dx.CURRENT_A_PER_UNIT)))
        self._put(MX106.GOAL_CURRENT, int(round(current_limit_a / dx.CURRENT_A_PER_UNIT)))
        self._put(MX106.GOAL_POSITION, dx.ticks_from_rad(self.bench.q_motor))
        self._refresh_present()

    def _refresh_present(self) -> None:
        b = self.bench
        pos, cur, vel = b.read_raw(self.rng)
        self._put(MX106.PRESENT_POSITION, pos)
        self._table[126:128] = dx.encode_le(cur, 2)
        self._put(MX106.PRESENT_VELOCITY, max(-(2**31), min(2**31 - 1, vel)))
        self._put(MX106.REALTIME_TICK, int(round(b.time_s * 1000.0)) % 32768)
        self._put(MX106.MOVING, 1 if abs(b.velocity_rad_s) > 1e-3 else 0)
        self._put(MX106.HARDWARE_ERROR_STATUS, self.hardware_error)

    def _advance(self, dt: float) -> None:
        self.bench.advance(dt)

    def _check_watchdog(self) -> None:
        """Trip the bus watchdog if the interval since the previous instruction exceeds it."""
        b = self.bench
        wd = self._get(MX106.BUS_WATCHDOG)
        if wd > 0 and b.torque_enabled and b.time_s - self._last_instruction_t > wd * dx.BUS_WATCHDOG_S_PER_UNIT + 1e-9:
            self._put(MX106.BUS_WATCHDOG, -1)
            b.set_goal(b.q_motor)
        self._last_instruction_t = b.time_s

    def _apply_write(self, address: int, data: bytes) -> int:
        """Write ``data`` at ``address``; returns a Protocol 2.0 error code (0 = ok)."""
        end = address + len(data)
        if address < 0 or end > len(self._table):
            return p2.ERR_DATA_RANGE
        torque_on = self._table[MX106.TORQUE_ENABLE.address] == 1
        touched = [it for it in MX106.items() if it.address < end and address < it.address + it.size]
        for it in touched:
            if not it.writable or (it.eeprom and torque_on):
                return p2.ERR_ACCESS
            if it.address < address or it.address + it.size > end:
                return p2.ERR_DATA_LENGTH
        wd_tripped = self._get(MX106.BUS_WATCHDOG) == -1
        new = bytearray(self._table)
        new[address:end] = data
        for it in touched:
            v = it.decode(dx.decode_le(new[it.address : it.address + it.size]))
            if it is MX106.GOAL_CURRENT and abs(v) > self._get(MX106.CURRENT_LIMIT):
                return p2.ERR_DATA_LIMIT
            if it is MX106.OPERATING_MODE and v not in (0, 1, 3, 4, 5, 16):
                return p2.ERR_DATA_RANGE
            if it is MX106.TORQUE_ENABLE and v not in (0, 1):
                return p2.ERR_DATA_RANGE
            if it is MX106.BUS_WATCHDOG and not 0 <= v <= 127:
                return p2.ERR_DATA_RANGE
            if wd_tripped and it in (MX106.GOAL_POSITION, MX106.GOAL_CURRENT, MX106.PROFILE_VELOCITY):
                return p2.ERR_ACCESS
        self._table[:] = new
        b = self.bench
        for it in touched:
            v = self._get(it)
            if it is MX106.TORQUE_ENABLE:
                b.set_torque(v == 1)
                if v == 1:
                    self._put(MX106.GOAL_POSITION, dx.ticks_from_rad(b.q_motor))
            elif it is MX106.GOAL_POSITION:
                b.set_goal(dx.rad_from_ticks(v))
            elif it is MX106.PROFILE_VELOCITY:
                b.profile_velocity_rad_s = abs(dx.rad_s_from_velocity_raw(v))
            elif it is MX106.GOAL_CURRENT:
                b.goal_current_a = abs(v) * dx.CURRENT_A_PER_UNIT
            elif it is MX106.ID:
                self.dxl_id = v
        return 0

    # ------------------------------------------------------------------ packets
    def _status(self, error: int = 0, params: bytes = b"") -> bytes:
        if self.hardware_error:
            error |= p2.ERRBIT_ALERT
        return p2.build_status(self.dxl_id, error, params)

    def handle(self, pkt: p2.Packet) -> bytes | None:
        """The status packet answering ``pkt`` (None when no answer is due). Pure w.r.t. the link."""
        mine = pkt.dxl_id == self.dxl_id
        bcast = pkt.dxl_id == p2.BROADCAST_ID
        if not (mine or bcast):
            return None
        self.packets_in += 1
        if not pkt.crc_ok:
            return self._status(p2.ERR_CRC) if mine else None
        inst, prm = pkt.instruction, pkt.params
        if self.mode == "realtime":
            now = time.monotonic()
            if self._last_wall is not None:
                self._advance(min(1.0, now - self._last_wall))
            self._last_wall = now
        self._check_watchdog()
        if inst == p2.INST_PING:
            return self._status(0, bytes(self._table[0:2]) + bytes([self._table[6]]))
        if inst == p2.INST_READ and mine:
            if len(prm) != 4:
                return self._status(p2.ERR_DATA_LENGTH)
            addr, n = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            if addr + n > len(self._table):
                return self._status(p2.ERR_DATA_RANGE)
            if addr < 136 and addr + n > 120:
                if self.mode == "lockstep":
                    self._advance(self.step_s)
                self._refresh_present()
            elif addr <= MX106.HARDWARE_ERROR_STATUS.address < addr + n:
                self._refresh_present()
            return self._status(0, bytes(self._table[addr : addr + n]))
        if inst == p2.INST_WRITE and mine:
            if len(prm) < 3:
                return self._status(p2.ERR_DATA_LENGTH)
            addr = prm[0] | prm[1] << 8
            return self._status(self._apply_write(addr, bytes(prm[2:])))
        if inst == p2.INST_SYNC_READ and bcast:
            if len(prm) < 5:
                return None
            addr, n = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            if self.dxl_id not in prm[4:]:
                return None
            if self.mode == "lockstep":
                self._advance(self.step_s)
            self._refresh_present()
            if addr + n > len(self._table):
                return self._status(p2.ERR_DATA_RANGE)
            return self._status(0, bytes(self._table[addr : addr + n]))
        if inst == p2.INST_SYNC_WRITE and bcast:
            if len(prm) < 4:
                return None
            addr, n = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            k = 4
            while k + 1 + n <= len(prm):
                if prm[k] == self.dxl_id:
                    self._apply_write(addr, bytes(prm[k + 1 : k + 1 + n]))
                k += 1 + n
            return None
        if bcast:
            return None
        return self._status(p2.ERR_INSTRUCTION)

    def _inject(self, reply: bytes) -> bytes | None:
        if self.drop_rate > 0 and self.rng.random() < self.drop_rate:
            self.packets_dropped += 1
            return None
        if self.corrupt_rate > 0 and self.rng.random() < self.corrupt_rate:
            self.packets_corrupted += 1
            buf = bytearray(reply)
            j = int(self.rng.integers(7, len(buf)))
            buf[j] ^= 0x5A
            return bytes(buf)
        return reply

    # ------------------------------------------------------------------ thread
    def _serve(self) -> None:
        parser = p2.PacketParser()
        master = self._master
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([master], [], [], 0.05)
            except (OSError, ValueError):
                break
            if not r:
                continue
            try:
                data = os.read(master, 4096)
            except OSError:
                break
            if not data:
                continue
            for pkt in parser.feed(data):
                with self._lock:
                    if self.stalled:
                        continue
                    if self.ignore_next > 0:  # a transient outage of a set number of packets
                        self.ignore_next -= 1
                        self.packets_dropped += 1
                        continue
                    replies = []
                    for dev in self._devices:
                        if dev is not self and dev.stalled:
                            continue
                        reply = dev.handle(pkt)
                        if reply is not None:
                            reply = dev._inject(reply)
                        if reply is not None:
                            replies.append((dev.dxl_id, reply))
                    if len(replies) > 1:  # answer in the order the instruction lists the ids (then by id)
                        order = list(pkt.params[4:]) if pkt.instruction == p2.INST_SYNC_READ else []
                        replies.sort(key=lambda r: (order.index(r[0]) if r[0] in order else len(order), r[0]))
                for _, reply in replies:
                    try:
                        os.write(master, reply)
                    except OSError:
                        return

    def start(self) -> MX106Emulator:
        """Open the pty and start serving; returns self (``port_name`` is then set)."""
        if self._thread is not None:
            return self
        self._master, self._slave = os.openpty()
        try:
            tty.setraw(self._slave)
            tty.setraw(self._master)
            self.port_name = os.ttyname(self._slave)
        except BaseException:  # do not leak the pty
            os.close(self._master)
            os.close(self._slave)
            self._master = self._slave = None
            raise
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=f"mx106-emulator-{self.port_name}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the pty."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._thread = None
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = None

    def __enter__(self) -> MX106Emulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # convenience for tests and the CLI
    @property
    def torque_enabled(self) -> bool:
        return bool(self.bench.torque_enabled)

    @property
    def operating_mode(self) -> int:
        return self._get(MX106.OPERATING_MODE)

    @property
    def goal_current_a(self) -> float:
        return self._get(MX106.GOAL_CURRENT) * dx.CURRENT_A_PER_UNIT

    @property
    def bus_watchdog(self) -> int:
        return self._get(MX106.BUS_WATCHDOG)

    def true_home_deg(self) -> float:
        return math.degrees(self.bench.true_home_rad)
