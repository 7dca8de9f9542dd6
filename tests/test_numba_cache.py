"""No cached numba kernel calls a kernel of another source file.

numba's on-disk cache (``cache=True``) is keyed on the source file of the function it compiles; a kernel
compiles into itself every kernel it calls. A cached kernel that calls a kernel of another file therefore keeps
the old callee after that file is edited, until its own file changes: a stale result with no error. Checked by
hand on the rod solver, whose solve went on returning the old equilibrium after its energy moved to another file
and was edited. So the kernels that call each other share one file; this test reads every module of
``src/trocar`` and fails on a cached kernel whose body calls a jitted function imported from another module.
"""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "src" / "trocar"


def _is_jit(decorator: ast.expr) -> bool:
    text = ast.unparse(decorator)
    return "njit" in text or text.endswith("jit") or "jit(" in text or "vectorize" in text


def _module_name(path: pathlib.Path, root: pathlib.Path) -> str:
    parts = path.with_suffix("").relative_to(root.parent).parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _kernels(tree: ast.Module) -> dict[str, ast.FunctionDef]:
    return {
        n.name: n for n in tree.body if isinstance(n, ast.FunctionDef) and any(_is_jit(d) for d in n.decorator_list)
    }


def cross_file_calls(root: pathlib.Path = ROOT) -> list[str]:
    """``module.kernel -> callee (from module)`` for every cached kernel calling another file's kernel."""
    trees = {p: ast.parse(p.read_text()) for p in sorted(root.rglob("*.py"))}
    jitted = {_module_name(p, root): set(_kernels(t)) for p, t in trees.items()}
    found = []
    for path, tree in trees.items():
        imported = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module in jitted:
                for alias in node.names:
                    if alias.name in jitted[node.module]:
                        imported[alias.asname or alias.name] = node.module
        for name, kernel in _kernels(tree).items():
            if not any("cache=True" in ast.unparse(d) for d in kernel.decorator_list):
                continue
            for call in ast.walk(kernel):
                if isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id in imported:
                    found.append(f"{_module_name(path, root)}.{name} -> {call.func.id} (from {imported[call.func.id]})")
    return sorted(set(found))


def test_no_cached_kernel_calls_a_kernel_of_another_file():
    found = cross_file_calls()
    assert not found, "cached kernels calling kernels of other files (stale after an edit):\n" + "\n".join(found)


def test_the_check_finds_a_cross_file_call(tmp_path):
    pkg = tmp_path / "trocar"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from numba import njit\n\n@njit(cache=True)\ndef f(x):\n    return x\n")
    (pkg / "b.py").write_text(
        "from numba import njit\nfrom trocar.a import f\n\n@njit(cache=True)\ndef g(x):\n    return f(x) + 1\n"
    )
    assert cross_file_calls(pkg) == ["trocar.b.g -> f (from trocar.a)"]
