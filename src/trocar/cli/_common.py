"""Helpers shared by CLI verbs: option help texts and a plain/rich table printer."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

OUT_OPTION_HELP = "Run directory to write (manifest.json, summary.json, Parquet tables, figures)."
SEED_OPTION_HELP = "Seed every random draw of the run derives from."


def print_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Print a table with rich (plain text when not a terminal)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for c in columns:
        table.add_column(str(c), justify="right")
    for r in rows:
        table.add_row(*[str(x) for x in r])
    Console(width=max(100, Console().width)).print(table)


def say(text: str) -> None:
    """A status line on stderr (stdout carries what scripts read: ``serving on``, the headline), never raising."""
    try:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
