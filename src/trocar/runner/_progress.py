"""The progress of ``trocar reproduce``: trials done / total, failures, elapsed time and ETA.

On a terminal it is a rich progress bar. Piped or in CI (stderr not a terminal, or ``CI`` set) it is one
plain line on stderr at the start, after each tenth of the trials, at least every ``interval_s`` while trials
finish, every ``heartbeat_s`` while none does, and at the end::

    flexion: 3/8 trials, 0 failed, elapsed 0:00:41, ETA 0:01:08
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import TextIO


def _clock(seconds: float) -> str:
    s = int(round(max(0.0, seconds)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def progress_line(title: str, done: int, total: int, failed: int, elapsed_s: float, eta_s: float | None) -> str:
    """One progress line: ``"<title>: <done>/<total> trials, <failed> failed, elapsed H:MM:SS, ETA H:MM:SS"``
    (ETA ``?`` before the first trial of this run has finished)."""
    eta = "?" if eta_s is None else _clock(eta_s)
    return f"{title}: {done}/{total} trials, {failed} failed, elapsed {_clock(elapsed_s)}, ETA {eta}"


class TrialProgress:
    """The progress of one study's trials: a rich bar on a terminal, plain lines otherwise, nothing when disabled.

    Parameters
    ----------
    enabled : bool
        Show progress at all (``trocar reproduce --no-progress``: ``False``).
    title : str
        The study's name, at the start of the bar and of every line.
    total, done : int
        The trials of the run and those already finished (resumed) before it starts.
    stream : text stream, optional
        Where the lines go (default ``sys.stderr``); a terminal there (and no ``CI`` in the environment) gets
        the bar instead.
    interval_s : float
        While trials finish, a line at least this often (besides one per tenth of the trials).
    heartbeat_s : float
        While no trial finishes (one long trial), a line this often, so a piped run is never silent for long.
    """

    def __init__(
        self,
        enabled: bool,
        title: str,
        total: int,
        done: int,
        *,
        stream: TextIO | None = None,
        interval_s: float = 5.0,
        heartbeat_s: float = 30.0,
    ):
        self.enabled = enabled
        self.failed = 0
        self.title, self.total, self.done = title, int(total), int(done)
        self._stream = stream if stream is not None else sys.stderr
        self._interval_s, self._heartbeat_s = float(interval_s), float(heartbeat_s)
        self._resumed = self.done
        self._written = -1  # the done count of the last line written
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._heart: threading.Thread | None = None
        self._t0 = self._last = time.monotonic()
        self._next_step = self._step_after(self.done)
        tty = getattr(self._stream, "isatty", lambda: False)()
        self.mode = "off" if not enabled else ("bar" if tty and os.environ.get("CI") is None else "lines")
        if self.mode == "bar":
            self._progress, self._task = _rich_bar(title, total, done)

    def _step_after(self, done: int) -> int:
        """The next count at which a tenth of the trials is complete (always past ``done``)."""
        step = max(1, -(-self.total // 10))
        return (done // step + 1) * step

    def _eta_s(self, now: float) -> float | None:
        ran = self.done - self._resumed
        if ran <= 0:
            return None
        return (now - self._t0) / ran * max(0, self.total - self.done)

    def _write_line(self, now: float) -> None:
        line = progress_line(self.title, self.done, self.total, self.failed, now - self._t0, self._eta_s(now))
        try:
            self._stream.write(line + "\n")
            self._stream.flush()
        except (OSError, ValueError):  # a closed pipe must not stop the study
            pass
        self._last, self._written = now, self.done

    def _beat(self) -> None:
        while not self._stop.wait(min(self._heartbeat_s, 1.0)):
            with self._lock:
                now = time.monotonic()
                if now - self._last >= self._heartbeat_s:
                    self._write_line(now)

    def __enter__(self):
        self._t0 = self._last = time.monotonic()
        if self.mode == "bar":
            self._progress.start()
        elif self.mode == "lines":
            with self._lock:
                self._write_line(time.monotonic())
            self._heart = threading.Thread(target=self._beat, name=f"progress-{self.title}", daemon=True)
            self._heart.start()
        return self

    def __exit__(self, *exc):
        if self.mode == "bar":
            self._progress.stop()
        elif self.mode == "lines":
            self._stop.set()
            if self._heart is not None:
                self._heart.join()
            with self._lock:
                if self._written != self.done:
                    self._write_line(time.monotonic())
        return False

    def advance(self, ok: bool) -> None:
        """One trial finished (``ok``: it succeeded); updates the bar, or writes a line when one is due."""
        with self._lock:
            self.done += 1
            self.failed += 0 if ok else 1
            if self.mode == "bar":
                self._progress.update(self._task, advance=1, failed=self.failed)
            if self.mode != "lines":
                return
            now = time.monotonic()
            if self.done >= self._next_step or self.done >= self.total or now - self._last >= self._interval_s:
                self._next_step = self._step_after(self.done)
                self._write_line(now)


def _rich_bar(title: str, total: int, done: int):
    """A started-later rich ``Progress`` with one task: description, bar, done / total, failures, elapsed, ETA."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[failed]} failed"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        transient=False,
    )
    return progress, progress.add_task(title, total=total, completed=done, failed=0)
