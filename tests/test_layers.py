"""The packages import only downwards, with no circles.

Method: every module of ``dvr/`` and ``fit/`` is parsed (``ast``, nothing is imported) and
every ``import``/``from … import`` statement in it — module level *and* inside functions,
where upward imports like to hide — is resolved to the project module it names. Each
module has a layer (:data:`LAYERS`, the order of ``dvr/__init__.py``'s docstring); an
import must go to a lower layer or stay inside its own package, and the graph of all
imports must have no cycle. The model layer must import nothing but NumPy and the
standard library.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (module prefix, layer): the longest matching prefix decides
LAYERS = (
    ("dvr.errors", 0), ("dvr._llvm", 0), ("dvr.interrupts", 0),
    ("dvr.model", 1),
    ("dvr.analytic", 2), ("dvr.march", 2),
    ("dvr.render", 3),
    ("dvr.io", 4), ("dvr.jax", 4),
    ("dvr.modes", 5), ("dvr.verify", 5),
    ("fit", 6),
    ("dvr.cli", 7),
    ("dvr", 8),  # the package's public face, dvr/__init__.py
)


def _modules() -> dict[str, Path]:
    out = {}
    for top in ("dvr", "fit"):
        for p in sorted((ROOT / top).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(importer: str, node) -> list[str]:
    """Project modules named by one import statement of ``importer``."""
    names = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            pkg = importer.split(".") if _is_package(importer) else importer.split(".")[:-1]
            pkg = pkg[: len(pkg) - (node.level - 1)]
            base = ".".join(pkg + ([base] if base else []))
        names = [f"{base}.{a.name}" for a in node.names] + [base]
    out = []
    for n in names:
        while n and n not in MODULES:
            n = n.rpartition(".")[0]
        if n:
            out.append(n)
    return sorted(set(out))


def _edges() -> dict[str, set[str]]:
    g = {}
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        targets = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                targets.update(t for t in _resolve(name, node) if t != name)
        # a package's own name listed by "from . import x" is not an import of itself
        g[name] = {t for t in targets if not (name.startswith(t + ".") and _is_package(t))}
    return g


def layer(name: str) -> int:
    best = max((p for p, _ in LAYERS if name == p or name.startswith(p + ".")), key=len)
    return dict(LAYERS)[best]


def _package(name: str) -> str:
    """The layer-level package a module belongs to (``dvr.modes``, ``fit``, …)."""
    return max((p for p, _ in LAYERS if name == p or name.startswith(p + ".")), key=len)


def test_every_module_has_a_layer():
    assert len(MODULES) > 40
    assert all(layer(m) >= 0 for m in MODULES)


def test_imports_go_downwards():
    g = _edges()
    bad = [f"{a} (layer {layer(a)}) imports {b} (layer {layer(b)})"
           for a, targets in sorted(g.items()) for b in sorted(targets)
           if _package(a) != _package(b) and not layer(b) < layer(a)]
    assert not bad, "upward or sideways imports:\n" + "\n".join(bad)


def test_no_import_circles():
    g = _edges()
    state, stack, cycles = {}, [], []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for t in sorted(g.get(n, ())):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[n] = 2

    for n in sorted(g):
        if n not in state:
            visit(n)
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_model_is_numpy_only():
    allowed = {"numpy", "__future__"} | set(sys.stdlib_module_names)
    bad = []
    for name, path in MODULES.items():
        if layer(name) > 1:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                mods = [node.module]
            else:
                continue
            bad += [f"{name} imports {m}" for m in mods if m.split(".")[0] not in allowed]
    assert not bad, "\n".join(bad)


def test_the_check_sees_an_upward_import(tmp_path, monkeypatch):
    """The check is not vacuous: a model module importing the renderer is caught."""
    fake = dict(MODULES)
    p = tmp_path / "bad.py"
    p.write_text("def f():\n    from ..render import render\n    return render\n")
    fake["dvr.model.bad"] = p
    monkeypatch.setattr(sys.modules[__name__], "MODULES", fake)
    g = _edges()
    assert "dvr.render" in g["dvr.model.bad"]
    assert layer("dvr.render") > layer("dvr.model.bad")
