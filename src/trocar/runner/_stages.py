"""The named stages a live run goes through, each with its time, in the run's manifest and on its status line.

A run that drives hardware (``trocar live``, ``trocar bench-sim``, ``trocar home --port``) starts in stages, so
that a user (and the manifest) can tell where a start-up stopped and how long each part took::

    connecting -> warming -> waiting -> armed -> running -> stopping

- ``connecting``: the peers' connections (the tracker, the robot, the master);
- ``warming``: every compiled kernel the loop will call compiled (or loaded from numba's cache) and run once,
  and the real-time options (``SCHED_FIFO``, ``mlockall``, ``gc.freeze``) applied;
- ``waiting``: for the first complete sample of each peer (its watchdog arms on it, not at connect);
- ``armed``: the robot enabled and holding where it is;
- ``running``: the loop's clock runs;
- ``stopping``: the robot disabled, the records closed.

A verb may use its own names for what lies between (``homing``); each stage is entered once, in order.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime

from trocar.errors import ValidationError

#: The stages of a live run, in order (:mod:`trocar.runner._stages`).
LIVE_STAGES = ("connecting", "warming", "waiting", "armed", "running", "stopping")


class RunStages:
    """Records the stages of a run: the manifest's ``stages`` list and one status line per stage.

    Parameters
    ----------
    run : RunDirectory, optional
        Its manifest gets ``stages``: ``[{"stage", "t_s", "at", "detail"}, ...]`` (``t_s`` since this
        object was made, on the monotonic clock; ``at`` ISO 8601 UTC), saved at each stage, so a run that
        dies mid-start says where.
    say : callable(str), optional
        Where the status line goes (``"live: warming: compiling ..."``); default: nowhere.
    prefix : str
        The verb's name at the start of each line.
    names : tuple of str
        The stages allowed, in order (default :data:`LIVE_STAGES`).
    clock : callable() -> float
        Seconds (default ``time.monotonic``).
    """

    def __init__(
        self,
        run=None,
        say: Callable[[str], None] | None = None,
        *,
        prefix: str = "live",
        names: tuple[str, ...] = LIVE_STAGES,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not names or len(set(names)) != len(names):
            raise ValidationError(f"Expected names a non-empty tuple of distinct stage names, got {names!r}")
        self.run, self.say, self.prefix, self.names, self.clock = run, say, str(prefix), tuple(names), clock
        self.t0 = clock()
        self.entered: list[dict] = []
        if run is not None:
            run.manifest["stages"] = self.entered

    @property
    def current(self) -> str | None:
        """The stage entered last (None before the first)."""
        return self.entered[-1]["stage"] if self.entered else None

    def elapsed_s(self) -> float:
        """Seconds since the current stage was entered (0 before the first)."""
        return self.clock() - self.t0 - self.entered[-1]["t_s"] if self.entered else 0.0

    def enter(self, stage: str, detail: str = "") -> None:
        """Enter ``stage`` (one of :attr:`names`, after the current one); record it and say it."""
        if stage not in self.names:
            raise ValidationError(f"Expected stage in {self.names}, got {stage!r}")
        if self.current is not None and self.names.index(stage) <= self.names.index(self.current):
            raise ValidationError(f"Expected stage {stage!r} after {self.current!r} (order {self.names})")
        entry = {
            "stage": stage,
            "t_s": round(self.clock() - self.t0, 6),
            "at": datetime.now(UTC).isoformat(timespec="milliseconds"),
            "detail": str(detail),
        }
        self.entered.append(entry)
        if self.run is not None:
            try:
                self.run.save_manifest()
            except OSError:
                pass  # the stage stays in memory and in the final manifest
        self.note(detail)

    def note(self, text: str) -> None:
        """One status line in the current stage: ``"<prefix>: <stage> <t> s: <text>"``."""
        if self.say is None or self.current is None:
            return
        t = self.entered[-1]["t_s"] + self.elapsed_s()
        self.say(f"{self.prefix}: {self.current} ({t:.1f} s)" + (f": {text}" if text else ""))

    @contextlib.contextmanager
    def noting(self, text: str, *, after_s: float = 1.0, every_s: float = 2.0) -> Iterator[None]:
        """While the block runs: once it has taken ``after_s``, a status line ``text (N s)`` every ``every_s``
        (from a thread, since the block may hold the interpreter for seconds, e.g. compiling numba kernels).
        A block that ends sooner says nothing: a warm cache loads the kernels in well under a second."""
        done = threading.Event()
        t0 = time.monotonic()

        def notes():
            if done.wait(after_s):
                return
            while not done.is_set():
                self.note(f"{text} ({time.monotonic() - t0:.0f} s)")
                done.wait(every_s)

        th = threading.Thread(target=notes, name="run-stage-notes", daemon=True)
        th.start()
        try:
            yield
        finally:
            done.set()
            th.join(1.0)

    def durations_s(self) -> dict[str, float]:
        """Each stage entered and how long it lasted (the last one: until now)."""
        now = self.clock() - self.t0
        out = {}
        for k, e in enumerate(self.entered):
            end = self.entered[k + 1]["t_s"] if k + 1 < len(self.entered) else now
            out[e["stage"]] = round(end - e["t_s"], 6)
        return out
