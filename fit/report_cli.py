"""``dvr report RUN_DIR``: rebuild a fit's ``report.html`` from its run folder
([`fit.html_report.write_html`][fit.html_report.write_html]); prints the page's path. Works on run folders of
older versions (what ``metrics.json`` lacks is left out of the page). A ``metrics.json``
whose entries have the wrong types is a one-line error naming the run folder (exit 2)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN_DIR", help="run folder of dvr fit (with metrics.json)")
    parser.add_argument("--out", metavar="FILE", default=None,
                        help="page to write (default: RUN_DIR/report.html)")


def run(args) -> int:
    from .html_report import write_html

    from dvr.errors import bad

    if args.out is not None and not str(args.out).endswith((".html", ".htm")):
        raise bad("dvr report", "--out", args.out, "a file name ending in .html")
    try:
        page = write_html(args.run, args.out)
    except (TypeError, KeyError, AttributeError, IndexError) as e:
        # a metrics.json whose entries have other types than dvr fit writes (edited, or
        # from another program): one line naming it, not a traceback from the page builder
        raise bad("dvr report", "RUN_DIR", str(args.run),
                  f"a run folder whose metrics.json is as dvr fit writes it (reading it failed "
                  f"with {type(e).__name__}: {e})") from None
    print(page)
    return 0
