"""Every verb's ``--help`` prints its help strings verbatim: square brackets are text (``trocar[mcap]``,
``[default: the tracker's]``), not rich markup that swallows them."""

from __future__ import annotations

import re

import pytest
import typer
from typer.testing import CliRunner

from trocar.cli import app

_BRACKETS = re.compile(r"\[[^\[\]]+\]")


def _commands(group, path=()):
    """Every command below ``group`` with its path (typer ships its own click: a group is what has commands)."""
    yield path, group
    if getattr(group, "commands", None):
        for name, cmd in group.commands.items():
            yield from _commands(cmd, path + (name,))


def _flat(text: str) -> str:
    return " ".join(text.split())


_ALL = list(_commands(typer.main.get_command(app)))


@pytest.mark.parametrize("path, command", _ALL, ids=lambda v: " ".join(v) if isinstance(v, tuple) else "")
def test_help_keeps_every_bracketed_phrase_of_its_source(path, command):
    result = CliRunner().invoke(app, [*path, "--help"], terminal_width=100)
    assert result.exit_code == 0, result.output
    shown = _flat(result.output)
    texts = [command.help or ""] + [getattr(p, "help", None) or "" for p in command.params]
    phrases = [m for t in texts for m in _BRACKETS.findall(_flat(t))]
    missing = [p for p in phrases if p not in shown]
    assert not missing, f"trocar {' '.join(path)} --help lost {missing}"


def test_the_check_has_phrases_to_check():
    phrases = [
        m
        for _, c in _ALL
        for t in [c.help or ""] + [getattr(p, "help", None) or "" for p in c.params]
        for m in _BRACKETS.findall(t)
    ]
    assert "[mcap]" in phrases and any(p.startswith("[default") for p in phrases), phrases[:10]
