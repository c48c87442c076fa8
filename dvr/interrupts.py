"""Ctrl-C (SIGINT) during a command and a fit: nothing lost, nothing half-written.

One handler per process (main thread only) with a *mode* that the code switches as a
command goes on, and a count of the presses:

- ``"raise"`` ([`sigint_policy`][dvr.interrupts.sigint_policy], what ``dvr`` runs every command under): every press
  raises ``KeyboardInterrupt``, as Python's own handler does, and is counted, so that an
  interrupt that a library wrapped in another exception (Dr.Jit wraps it in a
  ``RuntimeError``, JAX's ``pure_callback`` in an ``XlaRuntimeError`` whose text may no
  longer say ``KeyboardInterrupt``) is still recognised ([`is_interrupt`][dvr.interrupts.is_interrupt], and
  `Sigint.presses`).
- ``"flag"`` ([`sigint_to_flag`][dvr.interrupts.sigint_to_flag], the fit loop): the first press sets
  ``flag['stop']`` (the loop stops after the current iteration); the second and later ones
  set ``flag['abort']`` and raise ``KeyboardInterrupt`` at once. The driver treats *any*
  exception once ``flag['abort']`` is set as that interrupt, however it was wrapped.
- ``"defer"`` ([`sigint_deferred`][dvr.interrupts.sigint_deferred], writing a result): presses are counted and
  announced, nothing is raised, so a result is never half-written; the caller exits
  with status 130 afterwards.

When a [`sigint_to_flag`][dvr.interrupts.sigint_to_flag] block ends inside a [`sigint_policy`][dvr.interrupts.sigint_policy] block, the mode
becomes ``"defer"`` (not ``"raise"``): from then on a result exists, and the code that
saves and writes it may not be interrupted.

SIGTERM (what ``timeout``, ``docker stop`` and SLURM send) and SIGHUP (the terminal went
away) take the same handler: the same path as Ctrl-C, except that in ``"flag"`` mode they
stop at once (as a second Ctrl-C: the sender may follow with SIGKILL after a few seconds,
so the fit does not finish its iteration first) — the best result is written either way.
The exit status is then 128 + the signal's number ([`Sigint.status`][dvr.interrupts.Sigint.status]: 143 for
SIGTERM, 129 for SIGHUP, 130 for Ctrl-C), as a shell reports a process killed by it.
"""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager

__all__ = ["SIGNALS", "Sigint", "sigint_policy", "sigint_to_flag", "sigint_deferred", "is_interrupt"]

_STOP_NOTE = "[fit] Ctrl-C: stopping after this iteration (again to stop at once)"
_ABORT_NOTE = "[fit] {sig}: stopping now; writing the best result"
_DEFER_NOTE = "[fit] {sig}: writing the result first; exit status {status} follows"

#: the signals handled (SIGINT first); SIGHUP where the platform has it
SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))
_NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM",
          getattr(signal, "SIGHUP", -1): "SIGHUP"}


class Sigint:
    """The SIGINT handler of this module: a mode (module docstring) and the presses
    seen since it was installed; ``deferred``: those of them that came in ``"defer"``
    mode (the caller exits with status 130 when it is > 0)."""

    def __init__(self, mode: str = "raise"):
        self.mode = mode
        self.flag: dict | None = None
        self.presses = 0
        self.deferred = 0
        self.signum: int | None = None  # the first signal received

    @property
    def status(self) -> int:
        """The exit status of a command this handler interrupted: 128 + the number of the
        first signal received (130 for Ctrl-C, 143 for SIGTERM, 129 for SIGHUP; 130 when
        none came, e.g. a ``KeyboardInterrupt`` raised by a callback)."""
        return 128 + (self.signum if self.signum is not None else signal.SIGINT)

    def __call__(self, signum, frame):
        self.presses += 1
        if self.signum is None:
            self.signum = signum
        name = _NAMES.get(signum, f"signal {signum}")
        if self.mode == "defer":
            self.deferred += 1
            if self.deferred == 1:
                print("\n" + _DEFER_NOTE.format(sig=name, status=self.status), file=sys.stderr,
                      flush=True)
            return
        if self.mode == "flag":
            flag = self.flag
            if not flag.get("stop") and signum == signal.SIGINT:
                flag["stop"] = True
                print("\n" + _STOP_NOTE, file=sys.stderr, flush=True)
                return
            flag["stop"] = True
            first_abort = not flag.get("abort")
            flag["abort"] = True
            if first_abort:
                print("\n" + _ABORT_NOTE.format(sig=name), file=sys.stderr, flush=True)
        raise KeyboardInterrupt


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _current() -> Sigint | None:
    h = signal.getsignal(signal.SIGINT)
    return h if isinstance(h, Sigint) else None


@contextmanager
def _mode(mode: str, flag: dict | None = None, after: str | None = None):
    """Run the block in ``mode``; at the end the enclosing handler's mode is restored
    (or set to ``after``), or the previous handler put back if there was none of ours."""
    if not _main_thread():  # signals reach the main thread only
        yield None
        return
    h = _current()
    if h is None:
        h = Sigint(mode)
        h.flag = flag
        prev = {s: signal.getsignal(s) for s in SIGNALS}
        for s in SIGNALS:
            signal.signal(s, h)
        try:
            yield h
        finally:
            for s, p in prev.items():
                signal.signal(s, p if p is not None else
                              (signal.default_int_handler if s == signal.SIGINT else signal.SIG_DFL))
        return
    saved = (h.mode, h.flag)
    h.mode, h.flag = mode, flag
    try:
        yield h
    finally:
        h.mode, h.flag = (after, None) if after is not None else saved


def sigint_policy():
    """Context manager for a whole command: Ctrl-C raises ``KeyboardInterrupt`` (and is
    counted, [`Sigint`][dvr.interrupts.Sigint]); yields the handler (None outside the main thread)."""
    return _mode("raise")


def sigint_deferred():
    """Context manager for writing a result: Ctrl-C is counted and announced, never
    raised (the handler's ``deferred`` says how often it was pressed)."""
    return _mode("defer")


def sigint_to_flag(flag: dict):
    """Context manager for the fit loop: the first Ctrl-C sets ``flag['stop']`` (stop
    after the iteration); a second one sets ``flag['abort']`` and raises
    ``KeyboardInterrupt`` at once. Inside [`sigint_policy`][dvr.interrupts.sigint_policy] the mode is ``"defer"``
    after the block (module docstring); alone, the previous handler is restored."""
    flag.setdefault("stop", False)
    flag.setdefault("abort", False)
    return _mode("flag", flag, after="defer")


def is_interrupt(e: BaseException) -> bool:
    """A KeyboardInterrupt, or an exception that one caused (Dr.Jit and JAX wrap it):
    found in the ``__cause__``/``__context__`` chain by type or by its name in the text.
    A wrapper may drop both (JAX's callback errors can): the fit loop therefore also
    treats any exception after ``flag['abort']`` as the interrupt ([`sigint_to_flag`][dvr.interrupts.sigint_to_flag])."""
    seen = 0
    while e is not None and seen < 20:
        if isinstance(e, KeyboardInterrupt) or "KeyboardInterrupt" in str(e)[:4000]:
            return True
        e = e.__cause__ or e.__context__
        seen += 1
    return False
