"""Suite-wide set-up: the red-team log.

With ``DVR_RED_TEAM_LOG=FILE`` set, every call of ``dvr.cli.main`` made by a test (the
``dvr`` command in-process: the bad-input cases of ``tests/cli`` and ``tests/fit``) appends
one JSON line to FILE: the command line, the exit status and the last line it wrote to
stderr, with the test's temporary folder shown as ``$TMP``. ``scripts/red_team.py`` turns
that into the table of what each bad input prints. Without the variable nothing changes.
"""

from __future__ import annotations

import io
import json
import os
import re
import sys

LOG = os.environ.get("DVR_RED_TEAM_LOG")

if LOG:
    import dvr.cli

    _main = dvr.cli.main

    def _tmp(text) -> str:
        """``text`` with the test's temporary folder written ``$TMP``."""
        return re.sub(r"/tmp/pytest-of-[^/]+/pytest-\d+/[^/ ']+", "$TMP", str(text))

    class _Tee(io.TextIOBase):
        def __init__(self, a):
            self.a, self.buf = a, io.StringIO()

        def write(self, s):
            self.buf.write(s)
            return self.a.write(s)

        def flush(self):
            self.a.flush()

    def _logged_main(argv=None):
        tee = _Tee(sys.stderr)
        sys.stderr = tee
        rc = "exception"
        try:
            rc = _main(argv)
            return rc
        except SystemExit as e:  # argparse's own errors (exit 2) and --help/--version (0)
            rc = e.code
            raise
        finally:
            sys.stderr = tee.a
            lines = [ln for ln in tee.buf.getvalue().splitlines() if ln.strip()]
            args = [_tmp(a) for a in (argv if argv is not None else sys.argv[1:])]
            with open(LOG, "a", encoding="utf-8") as f:
                f.write(json.dumps({"test": os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0],
                                    "argv": args, "rc": rc,
                                    "stderr_last": _tmp(lines[-1]) if lines else ""}) + "\n")

    dvr.cli.main = _logged_main


def pytest_collection_modifyitems(config, items):
    """Tests marked ``long`` (a second shipped CT where one already runs, extra scenes of a
    study the benchmark covers) run only with ``DVR_LONG=1``: CI's budget is 12 minutes on
    2 cores, set-up included."""
    if os.environ.get("DVR_LONG") == "1":
        return
    import pytest

    skip = pytest.mark.skip(reason="long check: DVR_LONG=1 runs it")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
