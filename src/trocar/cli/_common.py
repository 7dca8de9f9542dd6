"""Helpers shared by CLI verbs: option help texts and a plain/rich table printer."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

OUT_OPTION_HELP = "Run directory to write (manifest.json, summary.json, Parquet tables, figures)."
SEED_OPTION_HELP = "Seed every random draw of the run derives from."


#: Piped, a table is printed at its natural width up to this many columns, and wrapped beyond it.
PIPED_TABLE_WIDTH = 200


def print_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Print a table with rich on stdout; no cell or header is ever cut short.

    On a terminal the table fits the terminal (at least 100 columns). Piped (stdout not a terminal), it is
    printed at its natural width, up to :data:`PIPED_TABLE_WIDTH` columns; a wider table wraps its cells onto
    more lines (a word longer than its column folds) instead of ending them with an ellipsis, and no colour
    codes are written.

    Parameters
    ----------
    title : str
        Printed above the table, left-justified.
    columns : sequence of str
        The column headers.
    rows : sequence of sequences
        The cells, one sequence per row (each shown with ``str``).
    """
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    # Text, not str: a cell's brackets ("settling time [s]") are its text, not rich markup
    table = Table(title=Text(title), title_justify="left")
    for c in columns:
        table.add_column(Text(str(c)), justify="right", overflow="fold")
    for r in rows:
        table.add_row(*[Text(str(x)) for x in r])
    console = Console()
    if console.is_terminal:
        console.width = max(100, console.width)
    else:
        natural = Console(width=10_000, file=console.file).measure(table).maximum
        console = Console(width=max(100, min(natural, PIPED_TABLE_WIDTH)), no_color=True)
    console.print(table)


def say(text: str) -> None:
    """A status line on stderr (stdout carries what scripts read: ``serving on``, the headline), never raising."""
    try:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
