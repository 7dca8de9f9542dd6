"""``trocar home --log`` on a log it cannot read: one line naming the file and what is wrong, exit 2 (bad input)."""

import json
import os

import pytest

from trocar.cli import main
from trocar.errors import ValidationError
from trocar.hardware.homing_run import read_log

HEADER = "time_s,present_position,present_current,goal_position\n"


def _write(path, kind):
    if kind == "binary":
        path.write_bytes(b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)) * 4)
    elif kind == "parquet":
        path.write_bytes(b"PAR1\x15\x04\x15\x10\x15\x14L\x15\x04\x15\x00\x12\x00\x00")
    elif kind == "utf-16":
        path.write_bytes((HEADER + "0.0,2048,0,2048\n").encode("utf-16"))
    elif kind == "latin-1":
        path.write_bytes("time_s,position (\u00b0),current\n0.0,180.0,0.1\n".encode("latin-1"))
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "blank":
        path.write_text("\n  \n\n")
    elif kind == "no header":
        path.write_text("0.0,2048,0,2048\n0.005,2050,1,2048\n")
    elif kind == "header only":
        path.write_text(HEADER)
    elif kind == "directory":
        path.mkdir()
    elif kind == "missing":
        pass
    elif kind == "fifo":
        os.mkfifo(path)
    return path


@pytest.mark.parametrize(
    "kind, needle",
    [
        ("binary", "got a binary file (a NUL byte at offset 7)"),
        ("parquet", "got a binary file (a NUL byte at offset"),
        ("utf-16", "to be UTF-8 text, got UTF-16 text (its byte-order mark)"),
        ("latin-1", "to be UTF-8 text, got the byte 0xb0 at offset 17 (line 1)"),
        ("empty", "got an empty file (0 bytes"),
        ("blank", "got only blank lines"),
        ("no header", "Expected a header line naming the columns"),
        ("header only", "Expected at least one sample"),
        ("directory", "to be a CSV file, got the directory"),
        ("missing", "(no such file)"),
        ("fifo", "(not a regular file)"),
    ],
)
def test_an_unreadable_log_is_one_line_naming_the_file_exit_2(tmp_path, capsys, kind, needle):
    p = _write(tmp_path / "sweep.csv", kind)
    assert main(["home", "--log", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("trocar: error: "), err
    assert needle in err[0] and "sweep.csv" in err[0]
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "ValidationError" in manifest["error"]


def test_an_unreadable_file_says_why(tmp_path, capsys, monkeypatch):
    """A file the user may not read (simulated: the tests may run as root, who reads any file)."""
    import pathlib

    p = tmp_path / "sweep.csv"
    p.write_text(HEADER)
    real_open = pathlib.Path.open

    def refuse(self, *args, **kwargs):
        if self == p:
            raise PermissionError(13, "Permission denied", str(self))
        return real_open(self, *args, **kwargs)

    monkeypatch.setattr(pathlib.Path, "open", refuse)
    assert main(["home", "--log", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "to be a readable CSV file" in err[0] and "(Permission denied)" in err[0]


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    """Spreadsheet programs write one: the first column's name is read without it."""
    from trocar.cli._home_log import read_any_log

    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + (HEADER + "0.0,2048,0,2048\n").encode())
    cols = read_any_log(p, {})
    assert cols["_header"][0] == "time_s" and cols["time_s"].tolist() == [0.0]


def test_a_bad_cell_names_its_line_after_leading_blank_lines(tmp_path):
    from trocar.cli._home_log import read_any_log

    p = tmp_path / "a.csv"
    p.write_text("\n" + HEADER + "0.0,2048,0,2048\n0.005,x,0,2048\n")
    with pytest.raises(ValidationError, match=r"a\.csv:4: expected a number in column 'present_position', got 'x'"):
        read_any_log(p, {})


def test_read_log_refuses_a_binary_file_in_one_line(tmp_path):
    p = _write(tmp_path / "b.csv", "latin-1")
    with pytest.raises(ValidationError, match="to be a UTF-8 CSV log, got the byte 0xb0"):
        read_log(p)
