"""Reading ``trocar home --log FILE``: any CSV sweep log with a header, or one line saying what is wrong with it.

Every unreadable log is refused with a :class:`~trocar.errors.ValidationError` naming the file and what is
wrong (exit 2, bad input), never a traceback: a directory, a missing or unreadable file, an empty file, a
binary file (a NUL byte in it), UTF-16 text (a byte-order mark), text in another encoding than UTF-8 (the
offending byte, its offset and line), a first line of numbers instead of a header, a header without the
needed columns, a cell that is not a number (file:line). A UTF-8 byte-order mark (as spreadsheet programs
write) is accepted.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from trocar.errors import ValidationError

LOG_COLUMNS = ("time_s", "present_position", "present_current", "goal_position")  # == homing_run.LOG_HEADER
_SNIFF_BYTES = 65536  # the start of the file looked at for NUL bytes and byte-order marks


def read_log_text(path, option: str = "--log") -> str:
    """The text of a log file, decoded as UTF-8 (a UTF-8 byte-order mark dropped).

    Parameters
    ----------
    path : path-like
    option : str
        The command-line option the path came from, for the messages.

    Raises
    ------
    ValidationError
        One line naming ``option``, the file and what is wrong: a directory, no such file, unreadable, empty,
        binary (a NUL byte), UTF-16 or UTF-32 (a byte-order mark), not UTF-8 (the first bad byte, its offset and
        line).
    """
    path = Path(path)
    name = repr(str(path))
    if path.is_dir():
        raise ValidationError(f"Expected {option} to be a CSV file, got the directory {name}")
    if path.exists() and not path.is_file():  # a FIFO, a device: reading it could block or never end
        raise ValidationError(f"Expected {option} to be a regular CSV file, got {name} (not a regular file)")
    try:
        with path.open("rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise ValidationError(f"Expected {option} to be an existing CSV file, got {name} (no such file)") from None
    except OSError as exc:
        raise ValidationError(
            f"Expected {option} to be a readable CSV file, got {name} ({exc.strerror or exc})"
        ) from None
    if not data:
        raise ValidationError(f"Expected a header line in {path}, got an empty file (0 bytes; {option})")
    head = data[:_SNIFF_BYTES]
    for bom, enc in (
        (b"\x00\x00\xfe\xff", "UTF-32"),
        (b"\xff\xfe\x00\x00", "UTF-32"),
        (b"\xff\xfe", "UTF-16"),
        (b"\xfe\xff", "UTF-16"),
    ):
        if head.startswith(bom):
            raise ValidationError(
                f"Expected {option} {name} to be UTF-8 text, got {enc} text (its byte-order mark); save it as UTF-8 CSV"
            )
    nul = head.find(b"\x00")
    if nul >= 0:
        raise ValidationError(
            f"Expected {option} {name} to be a CSV text file, got a binary file (a NUL byte at offset {nul})"
        )
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ValidationError(
            f"Expected {option} {name} to be UTF-8 text, got the byte 0x{data[exc.start]:02x} at offset "
            f"{exc.start} (line {line}): a binary file or another encoding; save it as UTF-8 CSV"
        ) from None


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _header(reader, path: Path, column_map: dict[str, str]) -> list[str]:
    """The first non-blank line of the log, which must name its columns."""
    for line in reader:
        if any(c.strip() for c in line):
            header = [h.strip() for h in line]
            break
    else:
        raise ValidationError(f"Expected a header line in {path}, got only blank lines")
    if all(_is_number(h) for h in header if h):
        shown = ",".join(header)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        mapped = ", or yours mapped with --columns" if not column_map else ""
        raise ValidationError(
            f"Expected a header line naming the columns ({','.join(LOG_COLUMNS)}{mapped}) on line "
            f"{reader.line_num} of {path}, got data: {shown}"
        )
    return header


def read_any_log(path: Path, column_map: dict[str, str]) -> dict:
    """Columns of a CSV log with a header: ``{"time_s", "present_position", "present_current", "goal_position"}``
    (None where absent); ``column_map`` renames (our name -> the file's). Raises ValidationError naming the file,
    line and column, or what is wrong with the file (:func:`read_log_text`)."""
    import numpy as np

    path = Path(path)
    reader = csv.reader(io.StringIO(read_log_text(path), newline=""))
    try:
        header = _header(reader, path, column_map)
        names = {k: column_map.get(k, k) for k in LOG_COLUMNS}
        for k in ("present_position", "present_current"):
            if names[k] not in header:
                hint = "" if column_map else " (map other names with --columns, e.g. present_position=pos)"
                raise ValidationError(
                    f"Expected a column {names[k]!r} for {k} in the header of {path}, got the header "
                    f"{','.join(header)}{hint}"
                )
        for k in ("time_s", "goal_position"):
            if k in column_map and names[k] not in header:
                raise ValidationError(
                    f"Expected a column {names[k]!r} for {k} (--columns) in the header of {path}, got "
                    f"{','.join(header)}"
                )
        idx = {k: header.index(v) for k, v in names.items() if v in header}
        cols: dict[str, list[float]] = {k: [] for k in idx}
        for line in reader:
            if not line or all(not c.strip() for c in line):
                continue
            for k, j in idx.items():
                try:
                    cols[k].append(float(line[j]))
                except (ValueError, IndexError):
                    got = line[j] if j < len(line) else "nothing"
                    raise ValidationError(
                        f"{path}:{reader.line_num}: expected a number in column {names[k]!r}, got {got!r}"
                    ) from None
    except csv.Error as exc:
        raise ValidationError(f"{path}:{reader.line_num}: expected CSV, got {exc}") from None
    if not cols["present_position"]:
        raise ValidationError(f"Expected at least one sample in {path}")
    out = {k: (np.asarray(cols[k], dtype=float) if k in cols else None) for k in LOG_COLUMNS}
    out["_header"] = tuple(header)
    return out
