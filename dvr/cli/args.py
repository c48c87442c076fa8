"""Argument helpers shared by the ``dvr`` subcommands: checks that name the flag, the
value given and what is valid (``dvr.errors.bad``)."""

from __future__ import annotations

import math

from ..errors import bad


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
                             "points (.csv)")
