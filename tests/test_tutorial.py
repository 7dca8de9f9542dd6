"""``docs/tutorial.md`` runs: its Python blocks, executed in order in one namespace (a new user pastes them in
that order), and its shell block names the docs extra and the command that builds the site."""

from __future__ import annotations

import re
from pathlib import Path

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", TUTORIAL.read_text(), flags=re.S)


def test_the_tutorials_python_runs_in_order(capsys):
    blocks = _blocks("python")
    assert len(blocks) >= 4
    namespace: dict = {"__name__": "tutorial"}
    for k, code in enumerate(blocks):
        # dont_inherit: this test module's `from __future__ import annotations` must not turn the page's annotations into strings
        exec(compile(code, f"{TUTORIAL.name}[block {k}]", "exec", dont_inherit=True), namespace)  # noqa: S102
    assert "updates, max depth beyond the wall" in capsys.readouterr().out


def test_the_tutorial_says_how_to_build_the_docs():
    (sh,) = _blocks("sh")
    assert "[docs]" in sh and "mkdocs serve" in sh
