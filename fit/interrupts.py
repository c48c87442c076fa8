"""Ctrl-C during a fit: the first stops after the current iteration, the second at once.

:func:`sigint_to_flag` installs a SIGINT handler for a block (main thread only);
:func:`is_interrupt` recognises a KeyboardInterrupt also when it surfaced wrapped in an
exception of a JAX callback.
"""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager

__all__ = ["sigint_to_flag", "is_interrupt"]


@contextmanager
def sigint_to_flag(flag: dict):
    """First Ctrl-C sets ``flag['stop']`` (the loop stops after the iteration); a second
    one raises KeyboardInterrupt at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    prev = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        if flag.get("stop"):
            raise KeyboardInterrupt
        flag["stop"] = True
        print("\n[fit] Ctrl-C: stopping after this iteration (again to stop at once)",
              file=sys.stderr, flush=True)

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, prev)


def is_interrupt(e: BaseException) -> bool:
    """A KeyboardInterrupt, or one that surfaced through a JAX callback."""
    if isinstance(e, KeyboardInterrupt):
        return True
    seen = 0
    while e is not None and seen < 10:
        if isinstance(e, KeyboardInterrupt) or "KeyboardInterrupt" in str(e)[:2000]:
            return True
        e = e.__cause__ or e.__context__
        seen += 1
    return False
