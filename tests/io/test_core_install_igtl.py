"""Without the ``igtl`` extra: ``trocar igtl record`` / ``replay`` say in one line to install it (exit 2),
``trocar igtl monitor`` and the codec need nothing beyond the core install (same import hook as
tests/cli/test_core_install.py)."""

import os
import subprocess
import sys
from pathlib import Path

HOOK = Path(__file__).resolve().parents[1] / "cli" / "_blocked_imports.py"


def _trocar(args, blocked=("pyigtl", "mcap", "crcmod")):
    p = subprocess.run(
        [sys.executable, str(HOOK), ",".join(blocked), "--", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    return p.returncode, p.stdout, p.stderr


def test_record_and_replay_name_the_igtl_extra(tmp_path):
    for args in (
        ["igtl", "record", "igtl://127.0.0.1:1", "--out", str(tmp_path / "run")],
        ["igtl", "replay", str(tmp_path), "--serve", "0"],
    ):
        code, out, err = _trocar(args)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1 and "pip install 'trocar[igtl]'" in lines[0], (args, err)
    assert not (tmp_path / "run").exists()  # refused before a run directory is made


def test_monitor_and_codec_need_no_extra():
    code, out, err = _trocar(
        ["igtl", "monitor", "igtl://127.0.0.1:1", "--duration", "0.3", "--interval", "0.1", "--json"]
    )
    assert code == 0, err
    assert '"connected": false' in out.splitlines()[-1]
    code = subprocess.run(
        [
            sys.executable,
            "-c",
            (
                "import sys; sys.path.insert(0, %r); import _blocked_imports as b; sys.meta_path.insert(0, b._Blocker(['pyigtl', 'mcap', 'crcmod']));"
                "import numpy as np; from trocar.io.igtl import Message, Transform, encode, decode;"
                "assert decode(encode(Message('X', Transform(np.eye(4))))).device_name == 'X'"
            )
            % str(HOOK.parent),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert code.returncode == 0, code.stderr
