"""A chain of MX-106 on one Protocol 2.0 bus, through dynamixel-sdk (I/O).

One ``PortHandler`` and ``PacketHandler`` for the whole chain; the joint state of every servo in
one ``GroupSyncRead`` of addresses 120-135 (Realtime Tick .. Present Position), the goals of every
servo in one ``GroupSyncWrite`` of Goal Position (116, 4 bytes): two packets per control tick,
whatever the number of joints (ROBOTIS e-Manual, Protocol 2.0 Sync Read / Sync Write). The port is this
process's alone while connected (:class:`~trocar.hardware.driver.PortLock`: lock file, ``TIOCEXCL``).

Single-register reads and writes are retried as :class:`~trocar.hardware.driver.MX106Driver` does
(a missing or corrupt status packet, a CRC error seen by the servo), then raised naming the
register, its address, the id and the port, with the driver's exception classes. A sync write has
no status packet: a lost one is caught by the next sync read (the goal not reached) and, if the
host stops sending, by each servo's bus watchdog (it stops the motor).

:class:`ChainJointServo` is the homing runner's servo interface (``read_raw``, ``command``,
``torque_off``; :mod:`trocar.hardware.homing_run`) for one joint of the chain.
"""

from __future__ import annotations

from trocar._optional import require
from trocar.devices import dynamixel as dx
from trocar.devices.dynamixel import MX106
from trocar.errors import ValidationError

STATE_START = MX106.REALTIME_TICK.address  # 120
STATE_LENGTH = MX106.PRESENT_POSITION.address + 4 - STATE_START  # 16 bytes: 120..135
SUPPORTED_BAUDRATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)


def _sdk():
    return require("dynamixel_sdk", "Dynamixel servos")


class DynamixelChain:
    """MX-106 servos ``ids`` on the bus at ``port``.

    Parameters
    ----------
    port : str
        ``/dev/ttyUSB0``, ``COM3`` or the emulator's pseudo-terminal.
    ids : sequence of int
        Servo ids (0-252), distinct, in joint order.
    baudrate : int
    retries : int
        Extra attempts after a transient failure (0-20).
    """

    def __init__(self, port: str, ids, baudrate: int = 1_000_000, retries: int = 3):
        if not isinstance(port, str) or not port:
            raise ValidationError(f"Expected port to be a device name such as /dev/ttyUSB0, got {port!r}")
        ids = [int(i) for i in ids]
        if not ids or len(set(ids)) != len(ids) or not all(0 <= i <= 252 for i in ids):
            raise ValidationError(f"Expected ids to be distinct servo ids in [0, 252], got {ids}")
        if int(baudrate) not in SUPPORTED_BAUDRATES:
            raise ValidationError(f"Expected baudrate in {SUPPORTED_BAUDRATES}, got {baudrate}")
        if not 0 <= int(retries) <= 20:
            raise ValidationError(f"Expected retries in [0, 20], got {retries}")
        self.port, self.ids, self.baudrate, self.retries = port, ids, int(baudrate), int(retries)
        self._port = self._ph = self._sync_read = self._sync_write = self._lock = None
        self._single_reads: dict[int, object] = {}
        self._tick: dict[int, tuple[int, int]] = {}  # id -> (last tick, wraps)
        self.retry_count = 0

    # ------------------------------------------------------------------ plumbing
    @property
    def is_connected(self) -> bool:
        return self._port is not None

    def _where(self, what: str, dxl_id) -> str:
        return f"{what} of servo id {dxl_id} on {self.port}"

    def _call(self, fn, what: str, dxl_id: int):
        from trocar.hardware.driver import (
            DynamixelCommError,
            DynamixelError,
            DynamixelHardwareError,
            DynamixelTimeoutError,
        )

        sdk = _sdk()
        if self._port is None:
            raise DynamixelError(f"not connected: call connect() before {self._where(what, dxl_id)}")
        last = None
        for attempt in range(self.retries + 1):
            out = fn()
            *values, result, error = out if len(out) == 3 else (None, *out)
            if result == sdk.COMM_SUCCESS:
                if not error:
                    return values[0] if values else None
                if error & 0x80:
                    raise DynamixelHardwareError(f"hardware alert during {self._where(what, dxl_id)}")
                if error & 0x7F != 0x03:  # not a CRC error seen by the servo: permanent
                    raise DynamixelError(
                        f"servo rejected {self._where(what, dxl_id)}: {self._ph.getRxPacketError(error)} "
                        f"(error 0x{error & 0x7F:02X})"
                    )
            last = result
            if attempt < self.retries:
                self.retry_count += 1
                self._port.clearPort()
        text = (
            self._ph.getTxRxResult(last).replace("[TxRxResult] ", "").strip()
            if last != sdk.COMM_SUCCESS
            else "CRC errors"
        )
        cls = DynamixelTimeoutError if last == sdk.COMM_RX_TIMEOUT else DynamixelCommError
        raise cls(f"{text} during {self._where(what, dxl_id)} after {self.retries + 1} attempt(s)")

    # ------------------------------------------------------------------ public
    def connect(self) -> DynamixelChain:
        """Open the port, ping every id and check it is an MX-106 (Protocol 2.0); returns self."""
        from trocar.hardware.driver import DynamixelCommError, DynamixelModelError, PortLock, _busy_reason

        sdk = _sdk()
        lock = PortLock(self.port).acquire()
        port = None
        try:
            port = sdk.PortHandler(self.port)
            try:
                opened = port.openPort()
            except Exception as exc:  # pyserial raises SerialException for a missing device
                raise DynamixelCommError(f"cannot open port {self.port}: {_busy_reason(self.port, exc)}") from exc
            if not opened or not port.setBaudRate(self.baudrate):
                raise DynamixelCommError(f"cannot open port {self.port} at {self.baudrate} baud")
            lock.exclusive(port)
        except BaseException:
            lock.release(port if port is not None and port.is_open else None)
            raise
        self._lock, self._port, self._ph = lock, port, sdk.PacketHandler(2.0)
        try:
            for i in self.ids:
                model = int(self._call(lambda i=i: self._ph.ping(self._port, i), "ping", i))
                if model != dx.MX106_MODEL_NUMBER:
                    raise DynamixelModelError(
                        f"servo id {i} on {self.port} is model {model}, expected "
                        f"{dx.MX106_MODEL_NUMBER} (MX-106, Protocol 2.0)"
                    )
            self._sync_read = sdk.GroupSyncRead(self._port, self._ph, STATE_START, STATE_LENGTH)
            for i in self.ids:
                self._sync_read.addParam(i)
            self._sync_write = sdk.GroupSyncWrite(self._port, self._ph, MX106.GOAL_POSITION.address, 4)
        except BaseException:
            self.close(torque_off=False)
            raise
        return self

    def read(self, item, dxl_id: int) -> int:
        ph, port = self._ph, self._port
        fn = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[item.size] if ph else None
        return item.decode(
            int(
                self._call(
                    lambda: fn(port, dxl_id, item.address), f"read of {item.name} (address {item.address})", dxl_id
                )
            )
        )

    def write(self, item, dxl_id: int, value: int) -> None:
        if not item.writable:
            raise ValidationError(f"{item.name} (address {item.address}) is read-only")
        raw = item.encode(value)
        ph, port = self._ph, self._port
        fn = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[item.size] if ph else None
        self._call(
            lambda: fn(port, dxl_id, item.address, raw),
            f"write of {item.name} = {value} (address {item.address})",
            dxl_id,
        )

    def _decode_state(self, group, dxl_id: int) -> tuple[float, int, int, int]:
        tick = group.getData(dxl_id, MX106.REALTIME_TICK.address, 2)
        last, wraps = self._tick.get(dxl_id, (None, 0))
        if last is not None and tick < last:
            wraps += 1
        self._tick[dxl_id] = (tick, wraps)
        pos = group.getData(dxl_id, MX106.PRESENT_POSITION.address, 4)
        cur = group.getData(dxl_id, MX106.PRESENT_CURRENT.address, 2)
        vel = group.getData(dxl_id, MX106.PRESENT_VELOCITY.address, 4)
        return (wraps * 32768 + tick) * 1e-3, int(pos), int(cur), int(vel)

    def _txrx(self, group, ids, what: str) -> list[tuple[float, int, int, int]]:
        from trocar.hardware.driver import (
            DynamixelCommError,
            DynamixelError,
            DynamixelTimeoutError,
        )

        sdk = _sdk()
        if group is None:
            raise DynamixelError(f"not connected: call connect() before the {what} on {self.port}")
        last = None
        for attempt in range(self.retries + 1):
            res = group.txRxPacket()
            if res == sdk.COMM_SUCCESS and all(group.isAvailable(i, STATE_START, STATE_LENGTH) for i in ids):
                return [self._decode_state(group, i) for i in ids]
            last = res
            if attempt < self.retries:
                self.retry_count += 1
                self._port.clearPort()
        text = self._ph.getTxRxResult(last).replace("[TxRxResult] ", "").strip()
        cls = DynamixelTimeoutError if last == sdk.COMM_RX_TIMEOUT else DynamixelCommError
        raise cls(
            f"{text} during the {what} (addresses {STATE_START}-{STATE_START + STATE_LENGTH - 1}) of servo ids "
            f"{list(ids)} on {self.port} after {self.retries + 1} attempt(s)"
        )

    def read_states(self) -> list[tuple[float, int, int, int]]:
        """One GroupSyncRead of every servo: per id (device time s, Present Position u32, Present
        Current u16, Present Velocity u32), raw words as on the bus."""
        return self._txrx(self._sync_read, self.ids, "sync read")

    def read_state(self, dxl_id: int) -> tuple[float, int, int, int]:
        """The same for one servo (its own GroupSyncRead)."""
        if dxl_id not in self._single_reads:
            g = _sdk().GroupSyncRead(self._port, self._ph, STATE_START, STATE_LENGTH)
            g.addParam(dxl_id)
            self._single_reads[dxl_id] = g
        return self._txrx(self._single_reads[dxl_id], [dxl_id], "sync read")[0]

    def write_goals(self, ticks_by_id: dict[int, int]) -> None:
        """One GroupSyncWrite of Goal Position (ticks) for the given servos (no status packet)."""
        from trocar.hardware.driver import DynamixelCommError

        sdk, g = _sdk(), self._sync_write
        g.clearParam()
        for i, t in ticks_by_id.items():
            raw = MX106.GOAL_POSITION.encode(int(t))
            g.addParam(i, list(dx.encode_le(raw, 4)))
        res = g.txPacket()
        if res != sdk.COMM_SUCCESS:
            raise DynamixelCommError(
                f"{self._ph.getTxRxResult(res).strip()} during the sync write of Goal Position to servo ids "
                f"{list(ticks_by_id)} on {self.port}"
            )

    def torque_off_all(self) -> bool:
        """Best effort, never raises: Torque Enable 0 on every servo; True if every servo confirmed."""
        ok = True
        if self._port is None:
            return False
        sdk = _sdk()
        for i in self.ids:
            done = False
            for _ in range(self.retries + 1):
                try:
                    if self._ph.write1ByteTxRx(self._port, i, MX106.TORQUE_ENABLE.address, 0)[0] == sdk.COMM_SUCCESS:
                        done = True
                        break
                except Exception:  # noqa: BLE001 - best effort on an error path
                    pass
                try:
                    self._port.clearPort()
                except Exception:  # noqa: BLE001
                    pass
            ok &= done
        return ok

    def close(self, torque_off: bool = True) -> None:
        if self._port is None:
            return
        if torque_off:
            self.torque_off_all()
        try:
            self._lock.release(self._port)  # TIOCNXCL, close, unlock: in this order
        finally:
            self._port = self._ph = self._sync_read = self._sync_write = self._lock = None
            self._single_reads.clear()


class ChainJointServo:
    """One joint of a :class:`DynamixelChain` as the homing runner's servo (``read_raw``, ``command``,
    ``torque_off``), like :class:`~trocar.hardware.homing_run.DriverServo` for a single driver."""

    def __init__(self, chain: DynamixelChain, dxl_id: int, hardware_check_every: int = 200):
        self.chain, self.dxl_id = chain, int(dxl_id)
        self.hardware_check_every = int(hardware_check_every)
        self._reads = 0
        self._torque = False

    def read_raw(self) -> tuple[float, int, int]:
        t, pos, cur, _ = self.chain.read_state(self.dxl_id)
        self._reads += 1
        if self.hardware_check_every and self._reads % self.hardware_check_every == 0:
            status = self.chain.read(MX106.HARDWARE_ERROR_STATUS, self.dxl_id)
            if status:
                from trocar.hardware.driver import DynamixelHardwareError

                raise DynamixelHardwareError(
                    f"servo id {self.dxl_id} on {self.chain.port} reports Hardware Error Status "
                    f"0x{status:02X} ({dx.describe_hardware_error(status)})"
                )
        return t, pos, cur

    def command(self, cmd) -> int | None:
        c = self.chain
        if cmd.torque is False:
            c.write(MX106.TORQUE_ENABLE, self.dxl_id, 0)
            self._torque = False
            return None
        if cmd.torque is True and not self._torque:
            c.write(MX106.TORQUE_ENABLE, self.dxl_id, 1)  # torque-on sets the goal to the present position
            self._torque = True
        if cmd.profile_velocity_rad_s is not None:
            c.write(
                MX106.PROFILE_VELOCITY, self.dxl_id, max(1, abs(dx.velocity_raw_from_rad_s(cmd.profile_velocity_rad_s)))
            )
        if cmd.goal_position_rad is not None:
            ticks = dx.ticks_from_rad(cmd.goal_position_rad)
            c.write(MX106.GOAL_POSITION, self.dxl_id, ticks)
            return ticks
        return None

    def torque_off(self) -> None:
        try:
            self.chain.write(MX106.TORQUE_ENABLE, self.dxl_id, 0)
        except Exception:  # noqa: BLE001 - best effort on an error path
            pass
