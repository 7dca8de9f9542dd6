"""The real-time options of a wall-clock run, applied where the OS permits and put back after.

``SCHED_FIFO`` (a priority), CPU affinity, ``mlockall(MCL_CURRENT | MCL_FUTURE)`` and ``gc.freeze()``: each is
tried, and one the OS refuses is reported (``{"requested", "applied": False, "error"}``), never raised. They act
on the calling thread (``sched_setscheduler(0, ...)`` and ``sched_setaffinity(0, ...)`` on Linux) and on the whole
process (``mlockall``, ``gc.freeze``).

``mlockall`` in a process of ``trocar live``'s size takes 100-200 ms (measured: 167 ms), during which the process
(every thread) stalls: it must be applied before any peer's watchdog is armed, which is why
:meth:`~trocar.system.RealTimeExecutor.apply_realtime` exists apart from :meth:`~trocar.system.RealTimeExecutor.run`.
"""

from __future__ import annotations

import ctypes
import gc
import os
from collections.abc import Callable

_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _refused(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def apply_realtime_options(
    sched_fifo_priority: int | None, cpu: int | None, mlockall: bool, gc_freeze: bool
) -> tuple[dict, list[Callable[[], None]]]:
    """Apply the requested options; return what took effect (per option: ``requested``, ``applied``, ``error``)
    and the calls that put each applied one back, in the order they were applied."""
    undo: list[Callable[[], None]] = []
    opts: dict = {}
    if sched_fifo_priority is not None:
        try:
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(sched_fifo_priority))
            undo.append(lambda: os.sched_setscheduler(0, policy, param))
            opts["sched_fifo"] = {"requested": sched_fifo_priority, "applied": True}
        except (OSError, AttributeError) as exc:
            opts["sched_fifo"] = {"requested": sched_fifo_priority, "applied": False, "error": _refused(exc)}
    else:
        opts["sched_fifo"] = {"requested": None, "applied": False}
    if cpu is not None:
        try:
            before = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            undo.append(lambda: os.sched_setaffinity(0, before))
            opts["affinity"] = {"requested": cpu, "applied": True}
        except (OSError, AttributeError) as exc:
            opts["affinity"] = {"requested": cpu, "applied": False, "error": _refused(exc)}
    else:
        opts["affinity"] = {"requested": None, "applied": False}
    if mlockall:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                e = ctypes.get_errno()
                raise OSError(e, os.strerror(e))
            undo.append(lambda: libc.munlockall())
            opts["mlockall"] = {"requested": True, "applied": True}
        except (OSError, AttributeError) as exc:
            opts["mlockall"] = {"requested": True, "applied": False, "error": _refused(exc)}
    else:
        opts["mlockall"] = {"requested": False, "applied": False}
    if gc_freeze:
        gc.freeze()
        undo.append(gc.unfreeze)
        opts["gc_freeze"] = {"requested": True, "applied": True}
    else:
        opts["gc_freeze"] = {"requested": False, "applied": False}
    return opts, undo


def undo_realtime_options(undo: list[Callable[[], None]]) -> None:
    """Put the applied options back, last first (an option that cannot be undone is left as it is)."""
    for u in reversed(undo):
        try:
            u()
        except OSError:
            pass
