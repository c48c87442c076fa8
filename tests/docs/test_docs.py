"""The documentation builds, warning-free, and everything it points at exists.

Method: ``mkdocs build --strict`` of ``mkdocs.yml`` into a temporary folder, exactly what
``make docs`` runs. In strict mode every warning fails the build: a broken link or
anchor between pages, a page missing from the navigation, a missing snippet include
(``pymdownx.snippets`` with ``check_paths``), and every ``::: module`` reference of
``docs/api.md`` that mkdocstrings cannot resolve or whose docstring griffe cannot parse.
The cheaper checks below name the offending file directly: every image referenced from
``docs/*.md`` exists (and stays small), every ``::: name`` names a module or object of
the source tree, and every page is in the navigation. The Python examples of the quick
pages (:data:`RUNNABLE`) are run as written, each block in a fresh interpreter, in a
temporary folder that links ``scenes/`` (so their ``out/…`` files land there), and what a
block prints must be what the ```` ```text ```` block right after it shows (the same
words, every number to a few units of its last digit: ``tests/test_examples.py``'s
``same_printout``); the fit tutorial's printed lines are checked by
``test_tutorial_fit.py``, the gradcheck and crosscheck tutorials' by
``test_tutorial_checks.py``.

MkDocs comes with the ``test`` extra (``pip install -e ".[test]"``, what the test set-up
installs), so the build is never skipped.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md"))

IMAGE_MD = re.compile(r"!\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
IMAGE_HTML = re.compile(r"<img\b[^>]*\bsrc=[\"']([^\"']+)[\"']", re.I)
MKDOCSTRINGS = re.compile(r"^:::\s+([A-Za-z_][\w.]*)\s*$", re.M)
PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
#: a python block and, when the page shows what it prints, that text block (only blank
#: lines and prose between them, no other fence)
PYTHON_AND_OUTPUT = re.compile(r"^```python\n(.*?)^```\n((?:(?!```)[^\n]*\n)*?)(?:```text\n(.*?)^```|(?=```|\Z))",
                               re.S | re.M)

#: pages whose Python blocks run in seconds
RUNNABLE = ("index.md", "scenes.md", "tutorial_render.md")


def _images(text: str) -> list[str]:
    refs = IMAGE_MD.findall(text) + IMAGE_HTML.findall(text)
    return [r for r in refs if not re.match(r"^[a-z]+://", r) and not r.startswith("data:")]


def test_referenced_images_exist_and_are_small():
    missing, large = [], []
    for page in PAGES:
        for ref in _images(page.read_text(encoding="utf-8")):
            path = (page.parent / ref.split("#")[0]).resolve()
            if not path.is_file():
                missing.append(f"{page.name}: {ref}")
            elif path.stat().st_size > 400 * 1024:
                large.append(f"{page.name}: {ref} ({path.stat().st_size // 1024} KB)")
    assert not missing, "images referenced but not found (run docs/figures/make.py):\n" + "\n".join(missing)
    assert not large, "images over 400 KB:\n" + "\n".join(large)


def _resolves(name: str) -> bool:
    """``name`` is a module of the source tree, or an attribute defined in one."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        base = ROOT.joinpath(*parts[:i])
        if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file():
            if i == len(parts):
                return True
            src = (base.with_suffix(".py") if base.with_suffix(".py").is_file()
                   else base / "__init__.py").read_text(encoding="utf-8")
            attr = parts[i]
            pattern = (rf"^(?:class|def)\s+{attr}\b|^{attr}\s*[:=]"
                       rf"|^\s*from\s+\S+\s+import\s+[^#\n]*\b{attr}\b")
            return re.search(pattern, src, re.M) is not None
    return False


def test_api_references_name_existing_modules():
    refs = [(p.name, m) for p in PAGES for m in MKDOCSTRINGS.findall(p.read_text(encoding="utf-8"))]
    assert refs, "docs/api.md has no ::: references"
    bad = [f"{page}: ::: {name}" for page, name in refs if not _resolves(name)]
    assert not bad, "mkdocstrings references to nothing in the source tree:\n" + "\n".join(bad)


def test_every_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    listed = set(re.findall(r":\s*([\w./-]+\.md)\s*$", nav, re.M))
    orphans = [p.name for p in PAGES if p.name not in listed]
    absent = sorted(n for n in listed if not (DOCS / n).is_file())
    assert not orphans, f"pages not in mkdocs.yml's nav: {orphans}"
    assert not absent, f"nav entries without a page in docs/: {absent}"


def test_mkdocs_build_strict(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", PYTHONUNBUFFERED="1")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                        "-f", str(ROOT / "mkdocs.yml"), "-d", str(tmp_path / "site")],
                       cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    log = (r.stdout + r.stderr).strip()
    assert r.returncode == 0, f"mkdocs build --strict failed (status {r.returncode}):\n{log[-6000:]}"
    site = tmp_path / "site"
    for page in PAGES:
        out = site / f"{page.stem}.html"
        assert out.is_file(), f"{page.name} was not built ({out} missing)"
    api = (site / "api.html").read_text(encoding="utf-8")
    for name in MKDOCSTRINGS.findall((DOCS / "api.md").read_text(encoding="utf-8")):
        assert f'id="{name}"' in api, f"::: {name} rendered no section in api.html"
    # opened from disk, every link lands on a page, not on a directory listing
    for page in PAGES:
        html = (site / f"{page.stem}.html").read_text(encoding="utf-8")
        for href in re.findall(r'<a\b[^>]*\bhref="([^"#]+)(?:#[^"]*)?"', html):
            if re.match(r"^[a-z]+:", href):
                continue
            assert not href.endswith("/"), f"{page.stem}.html links to the folder {href!r}"
            assert (site / page.stem).parent.joinpath(href).resolve().exists(), f"{page.stem}.html: {href}"
    # the version of pyproject.toml is on every page (the footer)
    import tomllib

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert f"dvr {version}" in (site / "index.html").read_text(encoding="utf-8")
    # no raw Sphinx roles left on the API page
    roles = re.findall(r":(?:func|class|mod|data|meth|attr|obj|exc):(?:`|<code>)", api)
    assert not roles, f"api.html shows {len(roles)} raw Sphinx roles (run scripts/docstring_roles.py)"


@pytest.mark.parametrize("page", RUNNABLE)
def test_python_examples_run(page, tmp_path):
    from test_examples import same_printout

    text = (DOCS / page).read_text(encoding="utf-8")
    blocks = [(m.group(1), m.group(3)) for m in PYTHON_AND_OUTPUT.finditer(text)]
    assert blocks and len(blocks) == len(PYTHON_BLOCK.findall(text)), f"{page}: python blocks not found"
    (tmp_path / "scenes").symlink_to(ROOT / "scenes", target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for i, (code, expected) in enumerate(blocks):
        r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                           text=True, env=env, timeout=300)
        assert r.returncode == 0, (f"{page}, python block {i + 1} failed:\n{code}\n"
                                   f"--- output ---\n{(r.stdout + r.stderr)[-3000:]}")
        if expected is not None:
            problems = same_printout(expected, r.stdout)
            assert not problems, f"{page}, python block {i + 1} prints otherwise:\n" + "\n".join(problems)
        else:
            assert not r.stdout.strip(), (f"{page}, python block {i + 1} prints lines the page does not "
                                          f"show:\n{r.stdout[-1000:]}")


def test_dir_lists_every_public_name():
    """``dir(dvr)`` / ``dir(fit)`` list the lazy names too, and every ``dvr.NAME`` that
    the API page says is re-exported is public (in ``__all__``) and resolves."""
    import dvr
    import fit

    for mod in (dvr, fit):
        assert set(mod.__all__) <= set(dir(mod)), sorted(set(mod.__all__) - set(dir(mod)))
    lazy = set(dvr.__all__) - set(vars(dvr))
    assert lazy, "dvr has no lazy names left to test"
    block = PYTHON_BLOCK.findall((DOCS / "api.md").read_text(encoding="utf-8"))[0]
    named = set(re.findall(r"\bdvr\.(\w+)", block)) - {"_llvm"}
    assert named and named <= set(dvr.__all__), sorted(named - set(dvr.__all__))
    assert all(getattr(dvr, n) is not None for n in named)
