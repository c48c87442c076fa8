"""Argument helpers shared by the ``dvr`` subcommands: checks that name the flag, the
value given and what is valid (``dvr.errors.bad``), the output-folder check
([`writable_dir`][dvr.io.rundir.writable_dir], [`writable_file`][dvr.io.rundir.writable_file], from [`dvr.io.rundir`][dvr.io.rundir], which ``dvr fit``
uses too) and the help
formatter that shows every default."""

from __future__ import annotations

import argparse
import math

from dvr.io.rundir import writable_dir, writable_file

from ..errors import bad

__all__ = ["positive", "nonnegative", "transfer_argument", "writable_dir", "writable_file",
           "HelpFormatter"]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default: ``(default: X)`` is appended where X is a
    value; an option whose default is None (not set) or whose help already says its
    default in words is shown as written (its help says what happens without it)."""

    def _get_help_string(self, action):
        h = action.help or ""
        if ("default" in h or action.required or action.default is None
                or action.default is False or action.default is argparse.SUPPRESS):
            return h
        if not action.option_strings and action.nargs not in (argparse.OPTIONAL,
                                                              argparse.ZERO_OR_MORE):
            return h
        return h + " (default: %(default)s)"


def positive(cmd: str, flag: str, value, kind=float):
    """``value`` unless it is not a finite number > 0 (an integer for ``kind=int``); None
    passes (an option not given)."""
    if value is None:
        return None
    ok = isinstance(value, (int, float)) and math.isfinite(value) and value > 0
    if kind is int:
        ok = ok and float(value).is_integer()
    if not ok:
        raise bad(cmd, flag, value, "a positive integer" if kind is int else "a finite number > 0")
    return value


def nonnegative(cmd: str, flag: str, value):
    """``value`` unless it is NaN, infinite or negative; None passes."""
    if value is None:
        return None
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise bad(cmd, flag, value, "a finite number >= 0")
    return value


def transfer_argument(parser) -> None:
    """``--transfer FILE``: a TOML ``[transfer]`` table, a ParaView JSON preset or CSV
    control points (``dvr.io.load_transfer``)."""
    parser.add_argument("--transfer", metavar="FILE",
                        help="transfer function replacing the scene's: a TOML file with a "
                             "[transfer] table, a ParaView preset (.json) or CSV control "
                             "points (.csv) (default: the scene's [transfer])")
