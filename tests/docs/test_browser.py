"""The documentation site as a reader sees it: headless Chromium on the built site.

Method: ``mkdocs build`` of ``mkdocs.yml`` into a temporary folder, served over
``http://127.0.0.1:<free port>`` from a thread (``tests/browser.py``); Debian's Chromium,
driven by Playwright, opens every page of ``docs/*.md`` and must see no console error, no
uncaught exception, no failed request (the site loads nothing from the network: KaTeX is
vendored, Google Fonts are off) and no image that did not load. The theory page's
equations must be typeset: KaTeX elements are present, none is a ``.katex-error``, and
no ``$`` or ``\\(`` delimiter is left in the visible text. The search box, typed into as
a reader would, must list a hit for "transfer function" (MkDocs Material's client-side
search: a web worker that fetches ``search/search_index.json``).

Chromium missing fails these tests (``tests/browser.py``), it does not skip them.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from browser import chromium, inspect, problems, serve

ROOT = Path(__file__).resolve().parents[2]
PAGES = sorted(p.stem for p in (ROOT / "docs").glob("*.md"))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "-f", str(ROOT / "mkdocs.yml"),
                        "-d", str(out)], cwd=ROOT, capture_output=True, text=True, env=env,
                       timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    with serve(out) as url:
        yield url


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


def _url(site: str, stem: str) -> str:
    return f"{site}{stem}.html"


def test_every_page_loads_cleanly(site, browser):
    bad, images = [], 0
    for stem in PAGES:
        r = inspect(browser, _url(site, stem))
        images += r["images"]
        bad += [f"{stem}.md: {line}" for line in problems(r)]
        r["page"].close()
    assert not bad, "\n".join(bad)
    assert images > 20, f"only {images} images on the whole site: are the pages empty?"


def test_theory_equations_are_typeset(site, browser):
    r = inspect(browser, _url(site, "theory"), wait_for=".katex")
    page = r["page"]
    try:
        assert not problems(r), problems(r)
        n = page.evaluate("() => document.querySelectorAll('.katex').length")
        display = page.evaluate("() => document.querySelectorAll('.katex-display').length")
        errors = page.evaluate("() => Array.from(document.querySelectorAll('.katex-error'))"
                               ".map(e => e.title || e.textContent)")
        assert n > 50 and display > 5, f"{n} KaTeX elements, {display} displayed equations"
        assert not errors, f"equations KaTeX could not parse: {errors}"
        text = r["text"]
        for raw in ("$", "\\(", "\\[", "\\frac", "\\kappa"):
            assert raw not in text, f"raw {raw!r} in the theory page's visible text"
    finally:
        page.close()


def test_search_finds_transfer_function(site, browser):
    r = inspect(browser, site)
    page = r["page"]
    try:
        page.click("input.md-search__input", timeout=10000)
        # key by key, as a reader types (Material searches on keyboard events)
        page.locator("input.md-search__input").press_sequentially("transfer function", delay=20)
        page.wait_for_selector(".md-search-result__item", timeout=30000)
        hits = page.evaluate("() => Array.from(document.querySelectorAll('.md-search-result__item'))"
                             ".map(e => e.innerText)")
        assert hits, "no search result for 'transfer function'"
        assert any("transfer function" in h.lower() for h in hits), hits[:5]
        assert not problems(r), problems(r)
    finally:
        page.close()


def test_code_wraps_and_figures_open_full_size(site, browser):
    """At a laptop's width no code line is clipped (long lines wrap: ``docs/assets/
    stylesheets/dvr.css``) and every figure is a link to itself (``docs/hooks/site.py``)."""
    clipped, unlinked = [], []
    for stem in ("tutorial_fit", "index", "install", "gallery"):
        r = inspect(browser, _url(site, stem))
        page = r["page"]
        page.set_viewport_size({"width": 1000, "height": 800})
        clipped += [f"{stem}: {t}" for t in page.evaluate(
            "() => Array.from(document.querySelectorAll('article pre > code'))"
            ".filter(c => c.scrollWidth > c.clientWidth + 1).map(c => c.textContent.slice(0, 60))")]
        unlinked += [f"{stem}: {t}" for t in page.evaluate(
            "() => Array.from(document.querySelectorAll('article img'))"
            ".filter(i => !(i.parentElement.tagName === 'A' && i.parentElement.href === i.src))"
            ".map(i => i.getAttribute('src'))")]
        page.close()
    assert not clipped, "code lines clipped at 1000 px:\n" + "\n".join(clipped)
    assert not unlinked, "figures that do not open full size:\n" + "\n".join(unlinked)


def test_the_site_opens_from_disk(tmp_path_factory, browser):
    """``site/index.html`` opened as a file: a click on a navigation link shows a page, not
    a folder listing."""
    out = tmp_path_factory.mktemp("disk_site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "-f", str(ROOT / "mkdocs.yml"),
                        "-d", str(out)], cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    page = browser.new_page()
    try:
        page.goto((out / "index.html").as_uri(), wait_until="load")
        page.click("a.md-nav__link[href$='tutorial_fit.html']")
        page.wait_for_load_state("load")
        assert page.url.endswith("tutorial_fit.html"), page.url
        assert "Tutorial: fit a transfer function" in page.inner_text("article h1")
    finally:
        page.close()
