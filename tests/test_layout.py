"""The layout's backstop, checked on the source tree (issue 29, item 1).

The rule is one of concepts, not of lines: one concept per module, named for it; one definition site per public
name (``tests/test_reexports.py``); a package's ``__init__`` is the only place that re-exports. A module may be long
when it is one concept (its docstring says so); what this file checks is only a generous backstop against a module
or a function that has stopped being one thing. Across ``src/trocar``, no module is longer than ``MODULE_LINES``
lines and no function body longer than ``FUNCTION_LINES`` lines of code, unless the code states why it is kept
whole:

- a module keeps a comment ``# layout: <reason>`` in its first 40 lines;
- a function keeps a comment ``# layout: <reason>`` on one of the three lines above its ``def`` (or above
  its decorators).

A function's body is counted from its first statement after the docstring to its end, without blank and
comment lines: a typer command's option declarations are its signature, not its body. The rules hold for
``src/trocar`` as installed from this checkout; a tree that breaks them fails here with every offender listed.
The size limits are not a reason to split a concept: the numba kernels that must share a file for the on-disk
cache and one concept's classes stay together (``docs/architecture.md``, "Where things live").
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "src" / "trocar"
#: Every package of trocar (the top-level modules are checked too).
SCOPE = tuple(sorted(p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()))
MODULE_LINES = 1000
FUNCTION_LINES = 120
MARKER = "# layout:"


def _modules() -> list[pathlib.Path]:
    return sorted([*ROOT.glob("*.py"), *(p for pkg in SCOPE for p in (ROOT / pkg).rglob("*.py"))])


def _body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef, lines: list[str]) -> int:
    body = node.body
    if (
        body
        and isinstance(body[0], ast.Expr)
        and isinstance(body[0].value, ast.Constant)
        and isinstance(body[0].value.value, str)
    ):
        body = body[1:]
    if not body:
        return 0
    first, last = body[0].lineno, node.end_lineno
    decorators = [d.lineno for d in getattr(body[0], "decorator_list", [])]
    first = min([first, *decorators])
    return sum(1 for text in lines[first - 1 : last] if text.strip() and not text.strip().startswith("#"))


def _stated(node: ast.FunctionDef | ast.AsyncFunctionDef, lines: list[str]) -> bool:
    top = min([node.lineno, *(d.lineno for d in node.decorator_list)])
    return any(MARKER in lines[i] for i in range(max(0, top - 4), top - 1))


def _offenders() -> tuple[list[str], list[str]]:
    long_modules, long_functions = [], []
    for path in _modules():
        text = path.read_text()
        lines = text.splitlines()
        name = path.relative_to(ROOT.parent)
        if len(lines) > MODULE_LINES and not any(MARKER in line for line in lines[:40]):
            long_modules.append(f"{name}: {len(lines)} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = _body_lines(node, lines)
                if n > FUNCTION_LINES and not _stated(node, lines):
                    long_functions.append(f"{name}:{node.lineno} {node.name}: {n} lines")
    return long_modules, long_functions


def test_scope_covers_the_loops_studies_and_layers():
    assert {"sim", "bench", "studies", "runner", "cli", "system", "control", "perception", "io"} <= set(SCOPE)
    assert len(_modules()) > 200


def test_no_long_module_without_a_reason():
    long_modules, _ = _offenders()
    assert not long_modules, "modules over %d lines with no '%s' reason:\n%s" % (
        MODULE_LINES,
        MARKER,
        "\n".join(long_modules),
    )


def test_no_long_function_without_a_reason():
    _, long_functions = _offenders()
    assert not long_functions, "function bodies over %d lines with no '%s' reason:\n%s" % (
        FUNCTION_LINES,
        MARKER,
        "\n".join(long_functions),
    )


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("def f():\n    '''doc'''\n" + "    x = 1\n" * 121, 121),
        ("def f():\n" + "    x = 1\n\n    # c\n" * 10, 10),
        ("def f(\n    a=1,\n    b=2,\n):\n    return a\n", 1),
    ],
)
def test_body_count(source, expected):
    node = ast.parse(source).body[0]
    assert _body_lines(node, source.splitlines()) == expected


def test_reason_is_read_above_the_decorators():
    source = "# layout: one numba kernel\n@njit\ndef f():\n    pass\n"
    node = ast.parse(source).body[0]
    assert _stated(node, source.splitlines())
    assert not _stated(ast.parse("def f():\n    pass\n").body[0], ["def f():", "    pass"])


#: Lines at most this long in ``src/trocar`` (ruff's ``line-length``, ``pyproject.toml``).
LINE_CHARS = 120


def test_no_line_longer_than_the_formatter_width():
    long_lines = [
        f"{path.relative_to(ROOT.parent)}:{i}: {len(line)} characters"
        for path in _modules()
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if len(line) > LINE_CHARS
    ]
    assert not long_lines, "lines over %d characters:\n%s" % (LINE_CHARS, "\n".join(long_lines))


def test_no_fmt_skip_without_a_reason():
    """``# fmt: skip`` only where a table is laid out by hand, the reason on the line (``# fmt: skip -- <why>``):
    issue 29 found 44 of them packing calls onto one line to pass the old line counter."""
    bare = [
        f"{path.relative_to(ROOT.parent)}:{i}"
        for path in _modules()
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if "# fmt: skip" in line and not line.split("# fmt: skip", 1)[1].lstrip().startswith("--")
    ]
    assert not bare, "'# fmt: skip' without a reason ('# fmt: skip -- <why>'):\n" + "\n".join(bare)
