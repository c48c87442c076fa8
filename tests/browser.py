"""Headless Chromium for the tests that look at pages the way a reader does.

Method: Debian's ``chromium`` (``/usr/bin/chromium``, or ``$DVR_CHROMIUM``) driven by
Playwright's Python client (``playwright`` in the ``test`` extra) with
``executable_path`` — Playwright's own browser downloads are never used (the machines
reach no network but package registries). ``scripts/setup.sh`` installs the package as
root with apt-get; when the browser is missing, :func:`chromium` **fails** the test with
the install command (a browser check that cannot run is not a passed check).

:func:`serve` serves a folder on ``http://127.0.0.1:<free port>`` from a thread (the docs
site needs a server: its search index is fetched by a web worker); :func:`inspect` opens
one URL and returns what went wrong on it — console errors, uncaught exceptions, failed
requests, images that did not load — plus the page's visible text.
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import os
import shutil
import tempfile
import threading
from pathlib import Path

import pytest

#: the flags the machines need: no sandbox as root, no GPU, nothing that phones home
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]

INSTALL_HINT = ("headless Chromium is needed for the browser tests and was not found: as root run "
                "`bash scripts/setup.sh` (it runs `apt-get install chromium`), or install it with "
                "`sudo apt-get install chromium` (Debian/Ubuntu), or point $DVR_CHROMIUM at a "
                "Chromium/Chrome binary")


def chromium_path() -> str:
    """The Chromium binary, or fail the calling test with :data:`INSTALL_HINT`."""
    exe = os.environ.get("DVR_CHROMIUM") or "/usr/bin/chromium"
    if not (Path(exe).is_file() and os.access(exe, os.X_OK)):
        exe = shutil.which("chromium") or shutil.which("chromium-browser") or ""
    if not exe:
        pytest.fail(INSTALL_HINT)
    return exe


@contextlib.contextmanager
def chromium():
    """A Playwright ``BrowserContext`` on Debian's Chromium with a fresh profile folder
    (``context.new_page()`` opens a tab)."""
    exe = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("the Python package playwright is missing: pip install -e '.[test]' "
                    "(or bash scripts/setup.sh)")
    with tempfile.TemporaryDirectory(prefix="dvr-chromium-") as profile, sync_playwright() as p:
        # a persistent context on a fresh, empty profile folder (Playwright passes it to
        # Chromium as --user-data-dir; it refuses that flag in args)
        context = p.chromium.launch_persistent_context(profile, executable_path=exe, headless=True,
                                                       args=CHROMIUM_ARGS)
        # generous: the suite runs on two busy cores, two test processes at once
        context.set_default_timeout(120_000)
        try:
            yield context
        finally:
            context.close()


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):  # no request log on the test output
        pass


@contextlib.contextmanager
def serve(folder):
    """Serve ``folder`` over HTTP on 127.0.0.1 at a free port; yields the base URL."""
    handler = functools.partial(_Quiet, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)


#: after load: every <img> that did not decode (naturalWidth 0) or is not complete
_BROKEN_IMAGES = """() => Array.from(document.images)
    .filter(im => !im.complete || im.naturalWidth === 0)
    .map(im => im.currentSrc || im.src || im.outerHTML.slice(0, 120))"""


def inspect(browser, url: str, *, wait_for: str | None = None, timeout_ms: int = 120000) -> dict:
    """Open ``url`` in a new page and report on it.

    Returns a dict: ``console_errors`` (console messages of type error), ``page_errors``
    (uncaught exceptions), ``failed_requests`` (``"URL: reason"``, HTTP status >= 400
    included), ``broken_images`` (sources of images that did not load), ``images`` (how
    many there are), ``text`` (``document.body.innerText``), and ``page`` (still open:
    the caller closes it)."""
    page = browser.new_page()
    out = {"console_errors": [], "page_errors": [], "failed_requests": []}
    page.on("console", lambda m: out["console_errors"].append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: out["page_errors"].append(str(e)))
    page.on("requestfailed", lambda r: out["failed_requests"].append(f"{r.url}: {r.failure}"))
    page.on("response", lambda r: out["failed_requests"].append(f"{r.url}: HTTP {r.status}")
            if r.status >= 400 else None)
    page.goto(url, wait_until="load", timeout=timeout_ms)
    if wait_for:
        page.wait_for_selector(wait_for, timeout=timeout_ms, state="attached")
    try:  # no request for 500 ms; on a saturated machine it may never be quiet that long
        page.wait_for_load_state("networkidle", timeout=min(timeout_ms, 20000))
    except Exception:  # playwright's TimeoutError: then every image must have finished
        page.wait_for_function("() => Array.from(document.images).every(im => im.complete)",
                               timeout=timeout_ms)
    out["broken_images"] = page.evaluate(_BROKEN_IMAGES)
    out["images"] = page.evaluate("() => document.images.length")
    out["text"] = page.evaluate("() => document.body.innerText")
    out["page"] = page
    return out


def problems(report: dict) -> list[str]:
    """The failures of an :func:`inspect` report, one line each (empty: the page is fine)."""
    lines = [f"console error: {m}" for m in report["console_errors"]]
    lines += [f"uncaught exception: {m}" for m in report["page_errors"]]
    lines += [f"failed request: {m}" for m in report["failed_requests"]]
    lines += [f"image did not load: {m}" for m in report["broken_images"]]
    return lines
