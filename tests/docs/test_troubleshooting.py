"""The troubleshooting page is the red-team log's, and the log is still the code's.

``docs/troubleshooting.md`` must be exactly what ``docs/figures/troubleshooting.py`` makes
of ``docs/generated/red_team.md`` (the committed output of ``scripts/red_team.py``), as
the benchmark tables are checked against their JSON. The log itself is checked against
today's code without rerunning the command-line tests (that takes minutes): every message
of the form ``FUNC(): parameter 'P' got …`` must still be raisable — the function's name
and the parameter's name both appear in one source file of ``dvr/`` or ``fit/`` — and
every failing call exits with status 2 and one ``dvr COMMAND: error:`` line, except the
Ctrl-C runs (130) and the calls where the test itself raised.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "docs" / "figures"))

import troubleshooting  # noqa: E402

SOURCES = {p: p.read_text(encoding="utf-8") for pkg in ("dvr", "fit") for p in (ROOT / pkg).rglob("*.py")}


def _raisable(func: str, param: str) -> bool:
    """Some source file names the function (its last dotted part: ``Rays.from_cameras`` →
    ``from_cameras``, ``dvr fit`` → ``fit``) and has the parameter's last part
    (``[transfer].knots`` → ``knots``) inside a string literal (parameters are often
    built with f-strings)."""
    name = func.split(".")[-1].removeprefix("dvr ")
    leaf = re.split(r"[.\]]", param)[-1]
    lit = re.compile(r"[\"'][^\"'\n]*" + re.escape(leaf) + r"[^\"'\n]*[\"']")
    return any(re.search(rf"\b{re.escape(name)}\b", src) and lit.search(src) for src in SOURCES.values())


def test_the_page_is_generated_from_the_log():
    log = troubleshooting.LOG.read_text(encoding="utf-8")
    assert troubleshooting.PAGE.read_text(encoding="utf-8") == troubleshooting.page(log), (
        "docs/troubleshooting.md is stale: run `.venv/bin/python docs/figures/troubleshooting.py`")


def test_every_logged_message_can_still_be_raised():
    rs = troubleshooting.rows(troubleshooting.LOG.read_text(encoding="utf-8"))
    assert len(rs) >= 30, "the red-team log has fewer rows than the tests make bad calls"
    stale = []
    for r in rs:
        m = troubleshooting.MESSAGE.match(r["message"])
        if not m:
            continue
        if not _raisable(m["func"], m["param"]):
            stale.append(f"{m['func']}(): parameter '{m['param']}' ({r['command']})")
    assert not stale, ("messages of docs/generated/red_team.md that no source file can raise any more; "
                       "rerun scripts/red_team.py --out docs/generated/red_team.md:\n" + "\n".join(stale))


def test_bad_input_gives_one_line_and_exit_2():
    rs = troubleshooting.rows(troubleshooting.LOG.read_text(encoding="utf-8"))
    for r in rs:
        if r["exit"] in ("130", "exception"):
            continue
        cmd = r["command"].split()[1]
        assert r["exit"] == "2" and r["message"].startswith(f"dvr {cmd}: error: "), r


def test_the_stale_check_can_fail():
    row = "| `dvr fit s.toml --frobnicate 3` | 2 | dvr fit: error: dvr fit(): parameter '--frobnicate-xyz' got 3; valid: x |"
    table = "| command | exit | what |\n|---|---|---|\n" + row + "\n"
    r = troubleshooting.rows(table)[0]
    m = troubleshooting.MESSAGE.match(r["message"])
    assert m and m["param"] == "--frobnicate-xyz"
    assert not _raisable(m["func"], m["param"]) and _raisable("dvr fit", "--max-steps")
    assert "`--frobnicate-xyz` (`dvr fit`)" in troubleshooting.page(table)
