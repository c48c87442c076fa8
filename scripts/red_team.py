"""The red-team list: what every bad input of the test suite makes ``dvr`` print.

Runs the command-line tests (``tests/cli``, ``tests/fit/test_reliability.py``,
``tests/fit/test_fit_cli.py``, ``tests/fit/test_red_team_api.py``: the red team's cases of
round 3) with ``DVR_RED_TEAM_LOG`` set (``tests/conftest.py`` logs
every in-process ``dvr`` call), then writes a Markdown table of the calls that failed —
command line, exit status, the one line printed — to ``--out`` (default stdout), and a
summary (how many, how many exit 2 with one line starting ``dvr CMD: error:``) on the
last line of stdout as JSON.

    .venv/bin/python scripts/red_team.py [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ["tests/cli", "tests/fit/test_reliability.py", "tests/fit/test_fit_cli.py",
         "tests/fit/test_red_team_api.py"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write the Markdown table here")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "calls.jsonl"
        env = dict(os.environ, DVR_RED_TEAM_LOG=str(log))
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *TESTS],
                           cwd=ROOT, env=env, capture_output=True, text=True)
        calls = [json.loads(ln) for ln in log.read_text().splitlines()] if log.exists() else []
    bad = [c for c in calls if c["rc"] not in (0, None)]
    seen, rows = set(), []
    for c in bad:
        key = (tuple(c["argv"]), c["stderr_last"])
        if key in seen:
            continue
        seen.add(key)
        cmd = " ".join(c["argv"]).replace("|", "\\|")
        msg = c["stderr_last"].replace("|", "\\|")
        rows.append(f"| `dvr {cmd}` | {c['rc']} | {msg} |")
    table = "| command | exit | what it prints (last line of stderr) |\n|---|---|---|\n" + "\n".join(rows) + "\n"
    if a.out:
        Path(a.out).write_text(table)
    else:
        print(table)
    one_line = sum(1 for c in bad if c["rc"] == 2 and c["stderr_last"].startswith(f"dvr {c['argv'][0]}: error:"))
    print(json.dumps({"tests_rc": r.returncode, "calls": len(calls), "failing_calls": len(bad),
                      "distinct_failing_calls": len(rows), "exit_2_with_one_error_line": one_line,
                      "other_exit_codes": sorted({str(c["rc"]) for c in bad} - {"2"}),
                      "tracebacks": sum(1 for c in calls if c["rc"] == "exception")}))
    return r.returncode


if __name__ == "__main__":
    sys.exit(main())
