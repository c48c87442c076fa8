"""Rewrite the Sphinx roles of the docstrings of ``dvr/`` and ``fit/`` as mkdocstrings links.

The API page (``docs/api.md``) renders the docstrings with mkdocstrings, which knows
Markdown cross-references, ``[`name`][identifier]``, and not Sphinx roles: a
``:func:`fit.driver.fit``` shows up raw. This script replaces every
``:func:`` / ``:class:`` / ``:mod:`` / ``:data:`` / ``:meth:`` / ``:attr:`` / ``:obj:`` /
``:exc:`` role by

- ``[`NAME`][ID]`` when NAME resolves to an object that the API page documents (ID its
  canonical dotted path: relative names are looked up from the module of the docstring,
  its packages, the classes of that module, and re-exports such as ``dvr.Volume`` are
  followed to where they are defined — ``dvr.model.volume.Volume``); the set of documented
  IDs is read off a fresh ``mkdocs build`` of the site (the ``id="…"`` anchors of
  ``api.html``), so every link it writes resolves;
- ```NAME``` (a code span, the same text without the role) otherwise — a name the page
  does not document (a private helper, a NumPy function).

The text is otherwise left as it is (``~a.b.c`` shows ``c``, as in Sphinx). The rewrite is
idempotent: run it again after merging branches that added roles.

    .venv/bin/python scripts/docstring_roles.py [--check]

``--check`` changes nothing and exits 1 when any role is left (the count on stdout).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dvr", "fit")
ROLE = re.compile(r":(func|class|mod|data|meth|attr|obj|exc):`([^`]+)`")


def documented_ids() -> set[str]:
    """The identifiers the built API page has anchors for (a ``mkdocs build``)."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
        r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "-q", "-f", str(ROOT / "mkdocs.yml"),
                            "-d", d], cwd=ROOT, env=env, capture_output=True, text=True)
        if r.returncode:
            sys.exit(f"docstring_roles.py: mkdocs build failed:\n{(r.stdout + r.stderr)[-3000:]}")
        api = next(p for p in (Path(d) / "api.html", Path(d) / "api" / "index.html") if p.is_file())
        return set(re.findall(r'id="((?:dvr|fit)(?:\.[\w]+)*)"', api.read_text(encoding="utf-8")))


def _module_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _lookup(dotted: str):
    """The object a dotted path names (module, or attributes of one), or None."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except Exception:  # noqa: BLE001 - not a module: try a shorter prefix
            continue
        try:
            for a in parts[i:]:
                obj = getattr(obj, a)
        except AttributeError:
            return None
        return obj
    return None


def _canonical(dotted: str, obj) -> str:
    """Where ``obj`` (found as ``dotted``) is defined: ``module.qualname`` for classes and
    functions, ``dotted`` itself for modules and data."""
    if inspect.ismodule(obj):
        return obj.__name__
    mod, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    if (inspect.isclass(obj) or inspect.isfunction(obj)) and mod and qual and "<" not in qual:
        return f"{mod}.{qual}"
    # data or a re-exported constant: the defining module is the last one that has it
    parts = dotted.split(".")
    for i in range(len(parts) - 1, 0, -1):
        m = _lookup(".".join(parts[:i]))
        if inspect.ismodule(m):
            return dotted
    return dotted


def resolve(target: str, module: str, ids: set[str]) -> str | None:
    """The documented ID that ``target`` names from a docstring of ``module``, or None."""
    name = target.lstrip("~!.")
    cands = [name]
    parts = module.split(".")
    for i in range(len(parts), 0, -1):
        cands.append(".".join(parts[:i]) + "." + name)
    mod = _lookup(module)
    if inspect.ismodule(mod):
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if getattr(cls, "__module__", None) == module:
                cands.append(f"{module}.{cls.__qualname__}.{name}")
    for c in cands:
        if c in ids:
            return c
        obj = _lookup(c)
        if obj is not None:
            canon = _canonical(c, obj)
            if canon in ids:
                return canon
            # data re-exported from a package: look for it in the documented modules
            if not (inspect.isclass(obj) or inspect.isfunction(obj) or inspect.ismodule(obj)):
                leaf = c.rsplit(".", 1)[-1]
                hits = sorted(i for i in ids if i.endswith("." + leaf) and _lookup(i) is obj)
                if hits:
                    return hits[0]
    return None


def rewrite(text: str, module: str, ids: set[str]) -> tuple[str, int, int]:
    """``(new text, links written, code spans written)``."""
    counts = [0, 0]

    def sub(m):
        target = re.sub(r"\s+", "", m.group(2))
        shown = target.lstrip("~!")
        if target.startswith("~"):
            shown = shown.rsplit(".", 1)[-1]
        ident = resolve(target, module, ids)
        if ident is None:
            counts[1] += 1
            return f"`{shown}`"
        counts[0] += 1
        return f"[`{shown}`][{ident}]"

    return ROLE.sub(sub, text), counts[0], counts[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if any role is left")
    a = ap.parse_args(argv)
    files = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))
    if a.check:
        n = sum(len(ROLE.findall(p.read_text(encoding="utf-8"))) for p in files)
        print(n)
        return 1 if n else 0
    sys.path.insert(0, str(ROOT))
    import dvr  # noqa: F401  (before drjit: the libLLVM set-up)

    ids = documented_ids()
    links = spans = 0
    for p in files:
        text = p.read_text(encoding="utf-8")
        if not ROLE.search(text):
            continue
        new, n_link, n_span = rewrite(text, _module_of(p), ids)
        links, spans = links + n_link, spans + n_span
        if new != text:
            tmp = p.with_name(p.name + ".tmp")
            tmp.write_text(new, encoding="utf-8")
            os.replace(tmp, p)
    print(f"{links} roles became links, {spans} became code spans ({len(ids)} documented ids)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
