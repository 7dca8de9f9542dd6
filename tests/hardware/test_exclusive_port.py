"""A Dynamixel bus has one master: the driver and the chain take the emulator's pseudo-terminal for their process
alone (a lock file naming the holder, a check for other openers, TIOCEXCL), a second driver or process is refused in
one line naming the holder's pid, and the port is free again once the first closes."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import time

import pytest

from trocar.hardware._dxl_chain import DynamixelChain
from trocar.hardware.driver import DynamixelPortBusyError, MX106Driver, PortLock
from trocar.hardware.emulator import MX106Emulator
from trocar.sim.homing.bench import TendonBench, TendonBenchConfig

pytest.importorskip("fcntl")


@pytest.fixture
def emu(tmp_path, monkeypatch):
    monkeypatch.setenv("TROCAR_LOCK_DIR", str(tmp_path))  # this test's lock files (the children inherit it)
    e = MX106Emulator(TendonBench.at_start(TendonBenchConfig(), 0.0)).start()
    yield e
    e.stop()


def _connect_in_child(port: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    code = (
        "import sys\n"
        "from trocar.hardware.driver import MX106Driver, DynamixelCommError\n"
        "try:\n"
        f"    MX106Driver({port!r}).connect().close()\n"
        "except DynamixelCommError as exc:\n"
        "    print(exc, file=sys.stderr); sys.exit(2)\n"
        "print('connected')\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout_s)


def test_a_second_driver_or_process_is_refused_naming_the_holder(emu):
    with MX106Driver(emu.port_name) as d:
        assert d.model_number == 321
        with pytest.raises(DynamixelPortBusyError, match=rf"cannot open port {emu.port_name}: in use by this process"):
            MX106Driver(emu.port_name).connect()
        with pytest.raises(DynamixelPortBusyError, match="in use"):
            DynamixelChain(emu.port_name, [1]).connect()
        r = _connect_in_child(emu.port_name)
        assert r.returncode == 2, (r.stdout, r.stderr)
        line = r.stderr.strip()
        assert "\n" not in line and f"cannot open port {emu.port_name}: in use by pid {os.getpid()}" in line, line
        assert d.read_state()[1] > 0  # the holder's bus still works
    r = _connect_in_child(emu.port_name)  # released on close
    assert r.returncode == 0 and "connected" in r.stdout, r.stderr


def test_the_chain_takes_the_port_alone_too(emu):
    chain = DynamixelChain(emu.port_name, [1]).connect()
    try:
        r = _connect_in_child(emu.port_name)
        assert r.returncode == 2 and f"in use by pid {os.getpid()}" in r.stderr, r.stderr
    finally:
        chain.close()
    with MX106Driver(emu.port_name) as d:
        assert d.model_number == 321


def test_another_process_that_has_the_port_open_is_named(tmp_path, monkeypatch):
    # a program that opened the port first without any lock (a terminal program, a modem prober): refused, named.
    # (A pseudo-terminal is not checked: the emulator holds its other end. A plain file stands in for the device.)
    monkeypatch.setenv("TROCAR_LOCK_DIR", str(tmp_path))
    dev = tmp_path / "ttyFAKE"
    dev.write_bytes(b"")
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"import os, time; fd = os.open({str(dev)!r}, os.O_RDWR); print('open', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "open"
        with pytest.raises(DynamixelPortBusyError, match=rf"in use by pid {holder.pid} .*which has it open"):
            PortLock(str(dev)).acquire()
    finally:
        holder.kill()
        holder.wait(10)
    PortLock(str(dev)).acquire().release()  # and free once it has gone


def _open_as(port: str, uid: int | None) -> int:
    """errno of opening ``port`` (0: opened) in this process, or as ``uid`` in a child (root can pass TIOCEXCL)."""
    if uid is None:
        try:
            os.close(os.open(port, os.O_RDWR | os.O_NOCTTY))
            return 0
        except OSError as exc:
            return exc.errno
    code = (
        "import os, sys\n"
        f"os.setgid({uid}); os.setuid({uid})\n"
        "try:\n"
        f"    os.close(os.open({port!r}, os.O_RDWR | os.O_NOCTTY)); print(0)\n"
        "except OSError as exc:\n"
        "    print(exc.errno)\n"
    )
    return int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30).stdout)


def test_tiocexcl_refuses_any_other_open_and_is_cleared_on_close(emu):
    # TIOCEXCL stops every open but a privileged one (CAP_SYS_ADMIN): as root, try it as user nobody
    uid = 65534 if os.geteuid() == 0 else None
    if uid is not None:
        os.chmod(emu.port_name, 0o666)
    assert _open_as(emu.port_name, uid) == 0
    d = MX106Driver(emu.port_name).connect()
    try:
        assert _open_as(emu.port_name, uid) == errno.EBUSY
        if os.geteuid() == 0:
            assert _open_as(emu.port_name, None) == 0  # root passes TIOCEXCL: the lock file is what stops root's trocar
    finally:
        d.close()
    time.sleep(0.05)
    assert _open_as(emu.port_name, uid) == 0  # TIOCNXCL before the close: the emulator's pty outlives the driver


def test_a_symlink_names_the_same_lock(emu, tmp_path):
    link = tmp_path / "ttyDXL"
    link.symlink_to(emu.port_name)
    assert PortLock(str(link)).path == PortLock(emu.port_name).path
    with MX106Driver(str(link)):
        with pytest.raises(DynamixelPortBusyError):
            MX106Driver(emu.port_name).connect()
