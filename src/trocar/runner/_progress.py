"""The progress bar of ``trocar reproduce``: trials done / total, failures, elapsed time and ETA."""

from __future__ import annotations

__all__ = ["TrialProgress"]


class TrialProgress:
    """A rich progress bar (done / total, elapsed, ETA), or nothing when disabled."""

    def __init__(self, enabled: bool, title: str, total: int, done: int):
        self.enabled = enabled
        self.failed = 0
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                transient=False,
            )
            self._task = self._progress.add_task(title, total=total, completed=done, failed=0)

    def __enter__(self):
        if self.enabled:
            self._progress.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._progress.stop()
        return False

    def advance(self, ok: bool) -> None:
        if not ok:
            self.failed += 1
        if self.enabled:
            self._progress.update(self._task, advance=1, failed=self.failed)
