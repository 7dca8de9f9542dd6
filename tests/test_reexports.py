"""One definition site per public name: only a package's ``__init__`` re-exports (issue 29, item 1).

Across ``src/trocar``, a module other than a package ``__init__`` lists in ``__all__`` only names it defines
(``def``, ``class``, an assignment), never a name it imports; and a private module (``_name.py``) has no
``__all__`` at all: its names reach users through its package's ``__init__``. So a reader goes from an import
path to the definition in one step.

No module is exempt (the allowlist the rule started with, of modules still being reworked, is empty and gone).
"""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "src" / "trocar"


def _all_names(tree: ast.Module) -> list[str] | None:
    """The names of a module-level ``__all__ = [...]`` (or tuple), ``None`` without one."""
    for node in tree.body:
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets) and node.value is not None:
            return [e.value for e in getattr(node.value, "elts", []) if isinstance(e, ast.Constant)]
    return None


def _imported(tree: ast.Module) -> set[str]:
    """Names bound at module level by an import (``import a.b`` binds ``a``), ``try``/``if`` blocks included."""
    out: set[str] = set()
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.update(a.asname or a.name.split(".")[0] for a in node.names)
        elif isinstance(node, (ast.If, ast.Try)):
            stack.extend(node.body + node.orelse + getattr(node, "finalbody", []))
            stack.extend(s for h in getattr(node, "handlers", []) for s in h.body)
    return out


def violations(path: pathlib.Path, root: pathlib.Path = ROOT) -> list[str]:
    """What breaks the rule in one module: ``"<path>: re-exports a, b"`` and/or ``"<path>: private module has
    __all__"`` (paths from ``root``); empty for a package ``__init__`` or a module that keeps the rule."""
    if path.name == "__init__.py":
        return []
    tree = ast.parse(path.read_text(), filename=str(path))
    names = _all_names(tree)
    if names is None:
        return []
    rel = path.relative_to(root).as_posix()
    out = []
    if path.name.startswith("_"):
        out.append(f"{rel}: private module has __all__")
    reexported = sorted(set(names) & _imported(tree))
    if reexported:
        out.append(f"{rel}: re-exports {', '.join(reexported)}")
    return out


def _offenders(root: pathlib.Path = ROOT) -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for path in sorted(root.rglob("*.py")):
        v = violations(path, root)
        if v:
            found[path.relative_to(root).as_posix()] = v
    return found


def test_only_package_inits_re_export_and_private_modules_have_no_all():
    found = _offenders()
    new = [line for lines in found.values() for line in lines]
    assert not new, "modules that re-export names they do not define, or private modules with __all__:\n" + "\n".join(
        new
    )


def test_the_check_catches_a_synthetic_shim(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('from pkg.impl import f\n\n__all__ = ["f"]\n')
    (pkg / "impl.py").write_text('def f():\n    return 1\n\n\n__all__ = ["f"]\n')
    (pkg / "shim.py").write_text(
        'from pkg.impl import f\nfrom pkg import impl as g\n\n\ndef h():\n    return 2\n\n\n__all__ = ["f", "g", "h"]\n'
    )
    (pkg / "_private.py").write_text('X = 1\n\n__all__ = ["X"]\n')
    (pkg / "_plain.py").write_text("from pkg.impl import f\n\nY = f()\n")
    found = _offenders(tmp_path)
    assert found == {
        "pkg/_private.py": ["pkg/_private.py: private module has __all__"],
        "pkg/shim.py": ["pkg/shim.py: re-exports f, g"],
    }, found
