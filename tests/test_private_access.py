"""No reach-in to another module's private state: ``obj._name`` in ``src/trocar`` only where ``_name`` belongs
to the module that reads it.

A private name (one leading underscore, not a dunder) belongs to the module that defines it: assigns it
(``self._x = ...``, ``_x = ...``), defines it (``def _x``, ``class _X``) or declares it (a class attribute, a
dataclass field). Reading ``anything._x`` is then allowed in that module only -- a class reads its own
instances' state, ``other._x`` inside ``__eq__`` -- and a test fails on any other module doing it: a private
attribute of an object made elsewhere (``robot._state``, ``client._sel``) or a private function of another
module (``_mod._helper``). Import paths are not attribute reads: ``from trocar.x._y import name`` is fine.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "trocar"
_PRIVATE = re.compile(r"^_[A-Za-z0-9][A-Za-z0-9_]*$")  # _x, not __x__ and not _ alone
_ALLOWED_BASES = {"self", "cls", "mcs"}
# Python's own private names that are public API in practice (namedtuple, sys, numpy)
_STDLIB_PRIVATE = {"_replace", "_asdict", "_fields", "_make", "_getframe", "_exit", "_current_frames"}


def _owned_names(tree: ast.AST) -> set[str]:
    """Private names this module defines, assigns or declares."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and _PRIVATE.match(node.name):
            names.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, (ast.Store, ast.Del)):
            if _PRIVATE.match(node.attr):
                names.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store) and _PRIVATE.match(node.id):
            names.add(node.id)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and _PRIVATE.match(node.target.id):
            names.add(node.target.id)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("setattr", "getattr"):
            if len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
                if node.func.id == "setattr" and _PRIVATE.match(node.args[1].value):
                    names.add(node.args[1].value)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "__setattr__":
            if len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str):
                names.add(node.args[1].value)
    return names


def _base_allowed(value: ast.AST) -> bool:
    if isinstance(value, ast.Name) and value.id in _ALLOWED_BASES:
        return True
    if isinstance(value, ast.Call) and isinstance(value.func, ast.Name) and value.func.id in ("super", "type"):
        return True
    return False


def reach_ins(path: Path, root: Path = SRC.parent) -> list[str]:
    """``file:line: expr._name`` for each read of a private name the module does not own (paths from ``root``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    owned = _owned_names(tree)
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not _PRIVATE.match(node.attr):
            continue
        if node.attr in owned or node.attr in _STDLIB_PRIVATE or _base_allowed(node.value):
            continue
        out.append(f"{path.relative_to(root)}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_no_module_reads_another_modules_private_state():
    found = [hit for path in sorted(SRC.rglob("*.py")) for hit in reach_ins(path)]
    assert not found, f"{len(found)} reach-in(s) to private state owned by another module:\n" + "\n".join(found)


def test_the_check_catches_a_reach_in(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text(
        "class A:\n"
        "    def __init__(self):\n"
        "        self._mine = 1\n"
        "    def same(self, other):\n"
        "        return other._mine\n"
        "def f(robot):\n"
        "    return robot._state, robot.state\n"
    )
    hits = reach_ins(bad, tmp_path)
    assert len(hits) == 1 and "robot._state" in hits[0], hits
