"""``trocar live --bench-sim``: the simulated bench (``trocar bench-sim``) as a child process on a free loopback port.

The child is started in a session of its own, so a Ctrl-C at the terminal reaches ``live`` only (which then
disables the robot, writes its run and ends the child): the bench never dies under a running loop because of the
same keypress. It cannot outlive ``live``: it gets SIGTERM when its parent dies (Linux ``PR_SET_PDEATHSIG``; a
SIGKILL of ``live`` included) and runs for a bounded ``--duration`` anyway. Its status lines go to the same stderr
(``bench-sim: ...``); its one stdout line, ``bench-sim: serving on HOST:PORT``, says where it listens, once warm.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time

from trocar.errors import TrocarError

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass  # not Linux: the bounded --duration still ends it


class BenchSimChild:
    """A ``trocar bench-sim --serve 127.0.0.1:0`` child; :meth:`address` waits for its port.

    Parameters
    ----------
    args : sequence of str
        bench-sim's own options (``--surface breathing``, ``--seed 3``, ...).
    duration_s : float
        Its ``--duration``: an upper bound on its life, whatever happens to this process.
    """

    def __init__(self, args=(), *, duration_s: float):
        cmd = [sys.executable, "-m", "trocar", "bench-sim", "--serve", "127.0.0.1:0"]
        cmd += ["--duration", f"{float(duration_s):g}", *args]
        self.command = cmd
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        self._lines: list[str] = []
        self._got = threading.Event()
        self._reader = threading.Thread(target=self._read, name="bench-sim-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._lines.append(line.rstrip("\n"))
            if "serving on" in line:
                self._got.set()
        self._got.set()  # its stdout closed: it ended

    @property
    def pid(self) -> int:
        return self.proc.pid

    def address(self, timeout_s: float, note=None) -> tuple[str, int]:
        """``(host, port)`` once the child listens (it warms first: seconds, up to a minute on an empty numba
        cache); ``note(text)`` every 2 s while waiting. Raises :class:`~trocar.errors.TrocarError` if it ends
        first or takes longer than ``timeout_s``."""
        t0 = time.monotonic()
        while not self._got.wait(2.0):
            if time.monotonic() - t0 >= timeout_s:
                self.stop()
                raise TrocarError(f"bench-sim (pid {self.pid}) did not listen within {timeout_s:g} s: see its lines")
            if note is not None:
                note(f"waiting for bench-sim (pid {self.pid}) to warm and listen")
        for line in self._lines:
            if "serving on" in line:
                host, port = line.rsplit(" ", 1)[-1].rsplit(":", 1)
                return host, int(port)
        code = self.proc.wait(5.0)
        raise TrocarError(f"bench-sim (pid {self.pid}) ended with exit code {code} before it listened: see its lines")

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns its exit code (idempotent)."""
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
            except ProcessLookupError:
                pass
        self._reader.join(1.0)
        return self.proc.returncode
