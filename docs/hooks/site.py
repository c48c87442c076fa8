"""MkDocs hooks of the documentation site (``mkdocs.yml`` ``hooks:``).

- the version: ``project.version`` of ``pyproject.toml`` goes into ``config.extra.version``
  and the footer (``copyright``), so the built site says which dvr it documents;
- figures open full size: every ``<img>`` of a page that is not inside a link already is
  wrapped in ``<a href="SRC">`` to itself (the figures are wider than the text column;
  their legends are legible at full size).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_IMG = re.compile(r'(<a\b[^>]*>\s*)?(<img\b[^>]*?\bsrc="([^"]+)"[^>]*>)')


def version() -> str:
    """``project.version`` of the repository's ``pyproject.toml``."""
    with open(ROOT / "pyproject.toml", "rb") as f:
        return str(tomllib.load(f)["project"]["version"])


def on_config(config, **kwargs):
    v = version()
    config.extra["version"] = v
    config["copyright"] = f"dvr {v} (pyproject.toml) · built with MkDocs"
    return config


def link_images(html: str) -> str:
    """``html`` with each ``<img src="X">`` that no ``<a>`` encloses wrapped in
    ``<a href="X" class="dvr-full-size">`` (data URIs left alone)."""
    def wrap(m):
        if m.group(1) or m.group(3).startswith("data:"):
            return m.group(0)
        return (f'<a href="{m.group(3)}" class="dvr-full-size" title="open the figure at full '
                f'size">{m.group(2)}</a>')
    return _IMG.sub(wrap, html)


def on_page_content(html, page, config, files, **kwargs):
    return link_images(html)
