"""MX-106 (Protocol 2.0) driver on the real ``dynamixel-sdk`` (I/O).

The constructor only stores parameters; :meth:`MX106Driver.connect` opens the port by name
(``/dev/ttyUSB0`` or the emulator's pseudo-terminal, ``PortHandler`` does not care), pings the
servo and checks its model number. :meth:`configure` switches torque off, sets current-based
position mode (Operating Mode 5), the goal-current cap and the bus watchdog. State is read with
one ``GroupSyncRead`` of addresses 120-135 (Realtime Tick .. Present Position).

Every SDK result is checked: a communication failure (no status packet, corrupt status packet,
wrong id answering) is retried up to ``retries`` times and then raised as
:class:`DynamixelTimeoutError` / :class:`DynamixelCommError` naming the register, its address,
the servo id and the port. A status packet with the alert bit set raises
:class:`DynamixelHardwareError` with the decoded Hardware Error Status. Torque goes off on
:meth:`close`, on leaving a ``with`` block and before any error propagates out of
:meth:`configure`.

A bus has one master: :meth:`MX106Driver.connect` (and :class:`~trocar.hardware._dxl_chain.DynamixelChain`)
take the port for this process alone (:class:`PortLock`): a lock file (``flock``, which every trocar process
takes, root's too, and which names the holder's pid), a check that no other process has the port open, and
``TIOCEXCL`` on the open tty, so that any other program's ``open`` fails with EBUSY (root's excepted: the kernel
lets ``CAP_SYS_ADMIN`` past ``TIOCEXCL``, which is why the lock file is there as well). A second process gets one
line: :class:`DynamixelPortBusyError`, ``cannot open port /dev/ttyUSB0: in use by pid N (its command)``.
"""

from __future__ import annotations

import errno
import math
import os
import tempfile

from trocar._optional import require
from trocar.devices import dynamixel as dx
from trocar.devices.dynamixel import MX106, RegisterItem
from trocar.errors import TrocarError, ValidationError

__all__ = [
    "DynamixelError",
    "DynamixelCommError",
    "DynamixelTimeoutError",
    "DynamixelModelError",
    "DynamixelHardwareError",
    "DynamixelPortBusyError",
    "MX106Driver",
    "PortLock",
    "STATE_START_ADDRESS",
    "STATE_LENGTH",
]

STATE_START_ADDRESS = MX106.REALTIME_TICK.address  # 120
STATE_LENGTH = MX106.PRESENT_POSITION.address + 4 - STATE_START_ADDRESS  # 16 bytes: 120..135
SUPPORTED_BAUDRATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)


class DynamixelError(TrocarError, RuntimeError):
    """A Dynamixel servo or bus error."""


class DynamixelCommError(DynamixelError, ConnectionError):
    """Communication with the servo failed (after the allowed retries)."""


class DynamixelTimeoutError(DynamixelCommError, TimeoutError):
    """No (valid) status packet arrived in time."""


class DynamixelPortBusyError(DynamixelCommError):
    """The serial port is in use by another process (or another driver in this one)."""


class DynamixelModelError(DynamixelError):
    """The servo answering is not the expected model."""


class DynamixelHardwareError(DynamixelError):
    """The servo reports a hardware error (alert bit / Hardware Error Status)."""


def _sdk():
    return require("dynamixel_sdk", "Dynamixel servos")


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            raw = f.read(400)
    except OSError:
        return ""
    text = " ".join(a.decode("utf-8", "replace") for a in raw.split(b"\0") if a)
    return "".join(c if " " <= c <= "~" else "?" for c in text)[:120]


def _openers(path: str, limit: int = 5) -> list[int]:
    """Other processes that have ``path`` open (those whose ``/proc/PID/fd`` this user may read; Linux)."""
    found: list[int] = []
    try:
        pids = [int(d) for d in os.listdir("/proc") if d.isdigit()]
    except OSError:
        return found
    me = os.getpid()
    for pid in pids:
        if pid == me:
            continue
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{pid}/fd/{fd}") == path:
                    found.append(pid)
                    break
            except OSError:
                continue
        if len(found) >= limit:
            break
    return found


def _who(pid: int | None) -> str:
    if pid is None:
        return "another process (holder unknown)"
    cmd = _cmdline(pid)
    return f"pid {pid}" + (f" ({cmd})" if cmd else "")


class PortLock:
    """This process's exclusive use of a serial port (see the module docstring).

    Parameters
    ----------
    port : str
        The device (``/dev/ttyUSB0``; a symlink such as ``/dev/serial/by-id/...`` is resolved, so both name
        one lock).
    lock_dir : str, optional
        Where the lock file is kept (default ``$TROCAR_LOCK_DIR`` or the system's temporary directory, shared
        by every user: ``trocar-port-dev_ttyUSB0.lock``).

    Notes
    -----
    Without ``fcntl`` (Windows) nothing is locked: Windows opens a COM port exclusively by itself.
    """

    def __init__(self, port: str, lock_dir: str | None = None):
        self.port = port
        self.device = os.path.realpath(port)
        d = lock_dir or os.environ.get("TROCAR_LOCK_DIR") or tempfile.gettempdir()
        self.path = os.path.join(d, "trocar-port-" + self.device.strip("/").replace("/", "_") + ".lock")
        self._fd: int | None = None
        self._tty_fd: int | None = None

    def _busy(self, holder: str) -> DynamixelPortBusyError:
        return DynamixelPortBusyError(
            f"cannot open port {self.port}: in use by {holder} (a Dynamixel bus has one master)"
        )

    def acquire(self) -> PortLock:
        """Take the lock file and check that no other process has the device open; raises
        :class:`DynamixelPortBusyError` naming the holder."""
        try:
            import fcntl
        except ImportError:  # Windows
            return self
        if not os.path.exists(self.device):
            return self  # nothing to share: opening it fails with its own reason
        fd = None
        for flags in (os.O_RDWR, os.O_RDONLY, os.O_RDWR | os.O_CREAT):  # an existing file first: /tmp is sticky
            try:
                fd = os.open(self.path, flags, 0o666)
                break
            except OSError:
                continue
        if fd is None:
            raise DynamixelCommError(f"cannot open port {self.port}: cannot create its lock file {self.path}")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise DynamixelCommError(f"cannot open port {self.port}: lock file {self.path}: {exc}") from None
            try:
                pid = int(os.pread(fd, 32, 0).split(b"\n", 1)[0])
            except (OSError, ValueError):
                pid = None
            os.close(fd)
            raise self._busy(_who(pid) if pid != os.getpid() else f"this process (pid {pid}): another driver") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n{_cmdline(os.getpid())}\n".encode(), 0)
        except OSError:
            pass  # a read-only lock file (another user's): locked all the same, the holder's pid not recorded
        self._fd = fd
        # (not for a pseudo-terminal: its other end is another party by design, e.g. the emulator holding both ends)
        others = [] if self.device.startswith("/dev/pts/") else _openers(self.device)
        if others:
            self.release()
            raise self._busy(", ".join(_who(p) for p in others) + ", which has it open")
        return self

    def exclusive(self, port_handler) -> None:
        """``TIOCEXCL`` (and a ``flock``, as pyserial's ``exclusive=True``) on the port handler's open tty: call
        it after the last ``setBaudRate`` (which reopens the port)."""
        try:
            import fcntl
            import termios
        except ImportError:
            return
        ser = getattr(port_handler, "ser", None)
        if ser is None:
            return
        fd = ser.fileno()
        try:
            fcntl.ioctl(fd, termios.TIOCEXCL)
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            raise self._busy(f"another program ({exc.strerror or exc})") from None
        self._tty_fd = fd

    def release(self, port_handler=None) -> None:
        """``TIOCNXCL`` (the tty outlives this fd when another end holds it, e.g. the emulator's pty), the port
        handler closed (if given), then the lock file unlocked (left in place: removing it would race a process
        that opens it now)."""
        try:
            import fcntl
            import termios
        except ImportError:
            fcntl = None
        if self._tty_fd is not None and fcntl is not None:
            try:
                fcntl.ioctl(self._tty_fd, termios.TIOCNXCL)
            except OSError:
                pass
        self._tty_fd = None
        try:
            if port_handler is not None:
                port_handler.closePort()
        finally:
            self._unlock()

    def _unlock(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:
                pass
            os.close(self._fd)  # closing it releases the flock
            self._fd = None


def _busy_reason(port: str, exc: Exception) -> str:
    """Why opening ``port`` failed, naming the holder when it is an exclusive open (EBUSY)."""
    if getattr(exc, "errno", None) == errno.EBUSY or "Device or resource busy" in str(exc):
        others = _openers(os.path.realpath(port))
        holder = ", ".join(_who(p) for p in others) if others else "another program (holder unknown)"
        return f"in use by {holder} (opened exclusively)"
    return str(exc)


class MX106Driver:
    """One MX-106 on a Protocol 2.0 bus.

    Parameters
    ----------
    port : str
        Serial device name (``/dev/ttyUSB0``, ``COM3`` or a pseudo-terminal path).
    dxl_id : int
        Servo id, 0..252.
    baudrate : int
        Bus baud rate (the servo's Baud Rate register must match).
    retries : int
        Extra attempts for a transient communication failure (timeout, corrupt packet).
    expected_model : int or None
        Model number checked after ping (321 for the MX-106(2.0)); None skips the check.
    """

    def __init__(
        self,
        port: str,
        dxl_id: int = 1,
        baudrate: int = 1_000_000,
        retries: int = 3,
        expected_model: int | None = dx.MX106_MODEL_NUMBER,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise ValidationError(f"Expected port to be a device name such as /dev/ttyUSB0, got {port!r}")
        if not 0 <= int(dxl_id) <= 252:
            raise ValidationError(f"Expected dxl_id in [0, 252], got {dxl_id}")
        if int(baudrate) not in SUPPORTED_BAUDRATES:
            raise ValidationError(f"Expected baudrate in {SUPPORTED_BAUDRATES}, got {baudrate}")
        if not 0 <= int(retries) <= 20:
            raise ValidationError(f"Expected retries in [0, 20], got {retries}")
        self.port = port
        self.dxl_id = int(dxl_id)
        self.baudrate = int(baudrate)
        self.retries = int(retries)
        self.torque_off_confirmed: bool | None = None  # set by a best-effort torque-off
        self.expected_model = expected_model
        self.model_number: int | None = None
        self.firmware_version: int | None = None
        self.retry_count = 0  # transient failures recovered so far
        self._port = None
        self._lock: PortLock | None = None
        self._ph = None
        self._sync = None
        self._tick_last: int | None = None
        self._tick_wraps = 0

    # ------------------------------------------------------------------ plumbing
    @property
    def is_connected(self) -> bool:
        return self._port is not None

    def _where(self, what: str) -> str:
        return f"{what} of servo id {self.dxl_id} on {self.port}"

    def _check(self, result: int, error: int, what: str) -> bool:
        """True when the call must be retried; raises on a permanent failure."""
        sdk = _sdk()
        if result != sdk.COMM_SUCCESS:
            return True
        if error:
            if error & 0x80:
                status = self._read_hw_status_noraise()
                raise DynamixelHardwareError(
                    f"hardware error during {self._where(what)}: Hardware Error Status 0x{status:02X} "
                    f"({dx.describe_hardware_error(status)})"
                    if status is not None
                    else f"hardware alert during {self._where(what)} (Hardware Error Status unreadable)"
                )
            code = error & 0x7F
            if code == 0x03:  # CRC error seen by the servo: transient
                return True
            raise DynamixelError(
                f"servo rejected {self._where(what)}: {self._ph.getRxPacketError(error)} (error 0x{code:02X})"
            )
        return False

    def _fail(self, result: int, what: str, attempts: int) -> DynamixelCommError:
        sdk = _sdk()
        if result == sdk.COMM_SUCCESS:
            text = "the servo reported CRC errors"
        else:
            text = self._ph.getTxRxResult(result).replace("[TxRxResult] ", "") if self._ph is not None else str(result)
        cls = DynamixelTimeoutError if result == sdk.COMM_RX_TIMEOUT else DynamixelCommError
        return cls(f"{text.strip()} during {self._where(what)} after {attempts} attempt(s)")

    def _call(self, fn, what: str):
        """Run an SDK call returning (..., result, error) with bounded retries."""
        if self._port is None:
            raise DynamixelError(f"not connected: call connect() before {self._where(what)}")
        last = None
        for attempt in range(self.retries + 1):
            out = fn()
            *values, result, error = out if len(out) == 3 else (None, *out)
            if not self._check(result, error, what):
                return values[0] if values else None
            last = result
            if attempt < self.retries:
                self.retry_count += 1
                self._port.clearPort()
        raise self._fail(last, what, self.retries + 1)

    def _read_hw_status_noraise(self) -> int | None:
        try:
            v, res, err = self._ph.read1ByteTxRx(self._port, self.dxl_id, MX106.HARDWARE_ERROR_STATUS.address)
            return int(v) if res == _sdk().COMM_SUCCESS else None
        except Exception:  # noqa: BLE001 - best effort inside an error path
            return None

    # ------------------------------------------------------------------ public API
    def connect(self) -> MX106Driver:
        """Open the port, ping the servo, check the model; returns self."""
        sdk = _sdk()
        lock = PortLock(self.port).acquire()
        port = None
        try:
            port = sdk.PortHandler(self.port)
            try:
                opened = port.openPort()
            except Exception as exc:  # pyserial raises SerialException for a missing device
                raise DynamixelCommError(f"cannot open port {self.port}: {_busy_reason(self.port, exc)}") from exc
            if not opened:
                raise DynamixelCommError(f"cannot open port {self.port}")
            if not port.setBaudRate(self.baudrate):
                port.closePort()
                raise DynamixelCommError(f"cannot set {self.baudrate} baud on port {self.port}")
            lock.exclusive(port)
        except BaseException:
            lock.release(port if port is not None and port.is_open else None)
            raise
        self._lock = lock
        self._port = port
        self._ph = sdk.PacketHandler(2.0)
        try:
            model = self._call(lambda: self._ph.ping(self._port, self.dxl_id), "ping")
            self.model_number = int(model)
            if self.expected_model is not None and self.model_number != self.expected_model:
                raise DynamixelModelError(
                    f"servo id {self.dxl_id} on {self.port} is model {self.model_number}, expected "
                    f"{self.expected_model} (MX-106, Protocol 2.0)"
                )
            self.firmware_version = self.read(MX106.FIRMWARE_VERSION)
            self._sync = sdk.GroupSyncRead(self._port, self._ph, STATE_START_ADDRESS, STATE_LENGTH)
            self._sync.addParam(self.dxl_id)
        except BaseException:
            self._close_port()
            raise
        return self

    def read(self, item: RegisterItem) -> int:
        """Read one item; returns the decoded (signed if the item is) integer value."""
        ph, port, i = self._ph, self._port, self.dxl_id
        fn = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}[item.size] if ph else None
        raw = self._call(lambda: fn(port, i, item.address), f"read of {item.name} (address {item.address})")
        return item.decode(int(raw))

    def write(self, item: RegisterItem, value: int) -> None:
        """Write one item (value range-checked against the item)."""
        if not item.writable:
            raise ValidationError(f"{item.name} (address {item.address}) is read-only")
        raw = item.encode(value)
        ph, port, i = self._ph, self._port, self.dxl_id
        fn = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[item.size] if ph else None
        self._call(lambda: fn(port, i, item.address, raw), f"write of {item.name} = {value} (address {item.address})")

    def hardware_error_status(self) -> int:
        """Hardware Error Status (address 70); 0 when healthy."""
        return self.read(MX106.HARDWARE_ERROR_STATUS)

    def configure(
        self,
        goal_current_a: float,
        watchdog_s: float | None = 0.1,
        mode: int = dx.OPERATING_MODE_CURRENT_BASED_POSITION,
    ) -> None:
        """Torque off, operating mode, goal-current cap, bus watchdog; raises on hardware error."""
        if not (math.isfinite(goal_current_a) and 0 < goal_current_a <= 2047 * dx.CURRENT_A_PER_UNIT):
            raise ValidationError(
                f"Expected goal_current_a in (0, {2047 * dx.CURRENT_A_PER_UNIT:.2f}] A, got {goal_current_a}"
            )
        if watchdog_s is not None and not (0.02 <= watchdog_s <= 127 * 0.02):
            raise ValidationError(f"Expected watchdog_s in [0.02, 2.54] s or None, got {watchdog_s}")
        try:
            self.torque_off()
            status = self.hardware_error_status()
            if status:
                raise DynamixelHardwareError(
                    f"servo id {self.dxl_id} on {self.port} reports Hardware Error Status 0x{status:02X} "
                    f"({dx.describe_hardware_error(status)}); reboot it before homing"
                )
            if self.read(MX106.OPERATING_MODE) != mode:
                self.write(MX106.OPERATING_MODE, mode)
            units = int(round(goal_current_a / dx.CURRENT_A_PER_UNIT))
            limit = self.read(MX106.CURRENT_LIMIT)
            if units > limit:
                raise ValidationError(
                    f"Expected goal_current_a <= Current Limit {limit * dx.CURRENT_A_PER_UNIT:.3f} A "
                    f"of servo id {self.dxl_id}, got {goal_current_a}"
                )
            self.write(MX106.GOAL_CURRENT, units)
            self.write(MX106.BUS_WATCHDOG, 0)  # clears a previous watchdog error
            if watchdog_s is not None:
                self.write(MX106.BUS_WATCHDOG, int(round(watchdog_s / dx.BUS_WATCHDOG_S_PER_UNIT)))
        except BaseException:
            self.torque_off(best_effort=True)
            raise

    def torque_on(self) -> None:
        self.write(MX106.TORQUE_ENABLE, 1)

    def torque_off(self, best_effort: bool = False) -> None:
        """Switch torque off; with ``best_effort`` never raise (used on error paths)."""
        if self._port is None:
            return
        if best_effort:  # the bus may be what failed: retry, clearing the port between tries
            for _ in range(self.retries + 1):
                try:
                    res = self._ph.write1ByteTxRx(self._port, self.dxl_id, MX106.TORQUE_ENABLE.address, 0)[
                        0
                    ]  # (result, error)
                    if res == _sdk().COMM_SUCCESS:
                        self.torque_off_confirmed = True
                        return
                except Exception:  # noqa: BLE001 - best effort inside an error path
                    pass
                try:
                    self._port.clearPort()
                except Exception:  # noqa: BLE001
                    pass
            self.torque_off_confirmed = False
            return
        self.write(MX106.TORQUE_ENABLE, 0)

    def set_goal(self, position_rad: float | None = None, profile_velocity_rad_s: float | None = None) -> int | None:
        """Write Profile Velocity then Goal Position; returns the goal in ticks (or None)."""
        if profile_velocity_rad_s is not None:
            self.write(MX106.PROFILE_VELOCITY, max(1, abs(dx.velocity_raw_from_rad_s(profile_velocity_rad_s))))
        if position_rad is not None:
            ticks = dx.ticks_from_rad(position_rad)
            self.write(MX106.GOAL_POSITION, ticks)
            return ticks
        return None

    def read_state(self) -> tuple[float, int, int]:
        """One GroupSyncRead of 120..135: (device time s, Present Position as unsigned 32-bit,
        Present Current as unsigned 16-bit), raw words as on the bus."""
        sync = self._sync
        if sync is None:
            raise DynamixelError(
                f"not connected: call connect() before reading the state of servo id {self.dxl_id} on {self.port}"
            )
        sdk = _sdk()
        what = (
            "sync read of Realtime Tick..Present Position "
            f"(addresses {STATE_START_ADDRESS}-{STATE_START_ADDRESS + STATE_LENGTH - 1})"
        )
        last = None
        for attempt in range(self.retries + 1):
            res = sync.txRxPacket()
            if res == sdk.COMM_SUCCESS and sync.isAvailable(self.dxl_id, STATE_START_ADDRESS, STATE_LENGTH):
                tick = sync.getData(self.dxl_id, MX106.REALTIME_TICK.address, 2)
                pos = sync.getData(self.dxl_id, MX106.PRESENT_POSITION.address, 4)
                cur = sync.getData(self.dxl_id, MX106.PRESENT_CURRENT.address, 2)
                if self._tick_last is not None and tick < self._tick_last:
                    self._tick_wraps += 1
                self._tick_last = tick
                return (self._tick_wraps * 32768 + tick) * 1e-3, int(pos), int(cur)
            last = res
            if attempt < self.retries:
                self.retry_count += 1
                self._port.clearPort()
        raise self._fail(last, what, self.retries + 1)

    def _close_port(self) -> None:
        if self._port is not None:
            try:
                if self._lock is not None:
                    self._lock.release(self._port)  # TIOCNXCL, close, unlock: in this order
                else:
                    self._port.closePort()
            finally:
                self._port = None
                self._sync = None
                self._lock = None

    def close(self) -> None:
        """Torque off (best effort) and close the port."""
        if self._port is None:
            return
        self.torque_off(best_effort=True)
        self._close_port()

    def __enter__(self) -> MX106Driver:
        if self._port is None:
            self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
