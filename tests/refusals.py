"""One helper of the bad-input tests: a refusal is one line that says what was wrong."""

from __future__ import annotations

import pytest


def refused(match: str, f, exc=ValueError) -> str:
    """Call ``f()``; it must raise ``exc`` with a one-line message containing ``match``.
    Returns the message."""
    with pytest.raises(exc) as e:
        f()
    msg = str(e.value)
    assert "\n" not in msg and match in msg, msg
    return msg
