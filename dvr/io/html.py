"""Self-contained HTML pages: one file, images embedded as ``data:`` URIs, no network.

The fit report (``fit.html_report``) and the Mitsuba cross-check (``dvr.verify.crosscheck``)
write their pages with these helpers. A page is built from small HTML strings
([`table`][dvr.io.html.table], [`figure`][dvr.io.html.figure], [`section`][dvr.io.html.section]) and written by [`write_page`][dvr.io.html.write_page]
(atomically). `SORT_JS` makes every ``<table class="sortable">`` sortable by a click
on a column header (numbers numerically, the rest as text; a second click reverses);
it is a few lines of inline JavaScript, no library. Nothing on a page refers to another
file or host, so it opens the same from disk, a mail attachment or a web server.
"""

from __future__ import annotations

import base64
import html
import json
import math

from ..errors import bad
from .files import atomic_write_bytes

__all__ = ["esc", "data_uri", "img", "figure", "table", "section", "fmt", "page", "write_page",
           "SORT_JS"]


def esc(x) -> str:
    """``str(x)`` with ``& < > " '`` escaped for HTML text and attribute values."""
    return html.escape(str(x), quote=True)


def data_uri(data: bytes, mime: str = "image/png") -> str:
    """``data:<mime>;base64,...`` of ``data`` (bytes)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise bad("data_uri", "data", data, "bytes (the file's contents)", TypeError)
    return f"data:{mime};base64,{base64.b64encode(bytes(data)).decode('ascii')}"


def img(data: bytes, alt: str, *, mime: str = "image/png", width: int | None = None) -> str:
    """An ``<img>`` whose source is ``data`` embedded as a data URI; ``width`` in CSS px."""
    w = f' width="{int(width)}"' if width else ""
    return f'<img src="{data_uri(data, mime)}" alt="{esc(alt)}"{w}>'


def figure(data: bytes, caption: str, *, mime: str = "image/png") -> str:
    """A ``<figure>`` with an embedded image and its caption (plain text, escaped)."""
    return (f'<figure>{img(data, caption, mime=mime)}'
            f'<figcaption>{esc(caption)}</figcaption></figure>')


def fmt(x, digits: int = 4) -> str:
    """A number for a table cell: ``—`` for None/NaN, ``∞`` for infinity (also the JSON
    strings ``"inf"``/``"-inf"``), integers as they are, floats to ``digits`` significant
    figures; anything else as text."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if x in ("inf", "-inf"):
        return "∞" if x == "inf" else "−∞"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "—"
        if math.isinf(x):
            return "∞" if x > 0 else "−∞"
        return f"{x:.{digits}g}"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(fmt(v, digits) for v in x) + "]"
    if isinstance(x, dict):
        return json.dumps(x)
    return str(x)


def table(rows, header=None, *, sortable: bool = False, cls: str = "", raw: bool = False) -> str:
    """An HTML table. ``rows``: sequences of cells; ``header``: column names. Cells are
    escaped text unless ``raw`` (then they are HTML, e.g. an [`img`][dvr.io.html.img]). A cell given as
    ``(html_text, sort_key)`` gets ``data-sort`` for `SORT_JS`. ``sortable`` adds
    the class the script looks for."""
    classes = " ".join(c for c in (cls, "sortable" if sortable else "") if c)
    out = [f'<table class="{classes}">' if classes else "<table>"]
    if header:
        out.append("<thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr></thead>")
    out.append("<tbody>")
    for r in rows:
        cells = []
        for c in r:
            key = None
            if isinstance(c, tuple):
                c, key = c
            text = str(c) if raw else esc(c)
            attr = f' data-sort="{esc(key)}"' if key is not None else ""
            cells.append(f"<td{attr}>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def section(title: str, body: str, *, anchor: str | None = None) -> str:
    """``<section>`` with an ``<h2>`` title (escaped) over ``body`` (HTML)."""
    a = f' id="{esc(anchor)}"' if anchor else ""
    return f"<section{a}><h2>{esc(title)}</h2>{body}</section>"


#: click a header of a table.sortable to sort by that column (numbers by value: a cell's
#: data-sort if it has one, else its text; "—" sorts last); click again to reverse
SORT_JS = """
document.querySelectorAll("table.sortable").forEach(function (tab) {
  tab.querySelectorAll("thead th").forEach(function (th, col) {
    th.title = "sort by this column";
    th.addEventListener("click", function () {
      var body = tab.tBodies[0], rows = Array.from(body.rows);
      var up = th.dataset.dir !== "up";
      tab.querySelectorAll("thead th").forEach(function (h) { delete h.dataset.dir; });
      th.dataset.dir = up ? "up" : "down";
      function key(r) {
        var c = r.cells[col], k = c.dataset.sort !== undefined ? c.dataset.sort : c.textContent.trim();
        var n = parseFloat(k);
        return isNaN(n) ? (k === "\\u2014" ? null : k) : n;
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === y) return 0;
        if (x === null) return 1;
        if (y === null) return -1;
        var o = (typeof x === "number" && typeof y === "number") ? x - y : String(x).localeCompare(String(y));
        return up ? o : -o;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""

_CSS = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
       color: #1d2228; background: #fff; }
header { background: #37474f; color: #fff; padding: 14px 24px; }
header h1 { margin: 0; font-size: 21px; font-weight: 500; }
header p { margin: 4px 0 0; opacity: .85; }
main { padding: 8px 24px 40px; max-width: 1500px; }
h2 { font-size: 18px; font-weight: 600; border-bottom: 1px solid #ddd; padding-bottom: 4px;
     margin-top: 28px; }
table { border-collapse: collapse; margin: 8px 0; }
th, td { border: 1px solid #ddd; padding: 4px 9px; text-align: left; vertical-align: middle; }
th { background: #f3f5f7; font-weight: 600; }
table.sortable th { cursor: pointer; user-select: none; }
table.sortable th[data-dir=up]::after { content: " \\25B2"; }
table.sortable th[data-dir=down]::after { content: " \\25BC"; }
table.headline td:first-child { color: #555; white-space: nowrap; }
table.headline td:nth-child(2) { font-weight: 600; white-space: nowrap; }
table.views td:not(:last-child) { white-space: nowrap; }
figure { display: inline-block; margin: 8px 16px 8px 0; vertical-align: top; }
figure img, td img { max-width: 100%; height: auto; }
figcaption { color: #555; font-size: 13px; max-width: 900px; }
code, pre { font: 13px/1.4 ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; }
pre { background: #f6f8fa; padding: 10px; overflow-x: auto; white-space: pre-wrap; }
.pass { color: #1b7f3b; font-weight: 700; }
.fail { color: #b3261e; font-weight: 700; }
.note { color: #555; font-size: 13px; }
details summary { cursor: pointer; color: #37474f; }
"""


def page(title: str, body: str, *, subtitle: str = "", script: str = SORT_JS) -> str:
    """A whole HTML document: ``title`` (escaped) in the header and ``<title>``, ``body``
    (HTML) in ``<main>``, the stylesheet inline and ``script`` (default `SORT_JS`)
    at the end of the body."""
    sub = f"<p>{esc(subtitle)}</p>" if subtitle else ""
    js = f"<script>{script}</script>" if script else ""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>"
            f"<header><h1>{esc(title)}</h1>{sub}</header><main>{body}</main>{js}</body></html>\n")


def write_page(path, document: str) -> None:
    """Write the HTML ``document`` (str) to ``path`` atomically, UTF-8."""
    if not isinstance(document, str):
        raise bad("write_page", "document", document, "an HTML document as str", TypeError)
    atomic_write_bytes(path, document.encode("utf-8"))
