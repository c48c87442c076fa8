"""The ``dvr`` command line: ``dvr <command> [options]``; ``dvr <command> --help``.

Each command lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> exit status``; it is imported only when chosen, so ``dvr render`` does not
load Mitsuba or the fitting code. Bad input of any kind (a ``ValueError``, a missing or
unwritable file, too little memory) becomes a one-line message naming the command and
exit status 2; Ctrl-C exits with 130, SIGTERM with 143 and SIGHUP with 129
(``dvr.interrupts``: a fit writes its best result first).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import warnings

COMMANDS = {
    "render": ("dvr.cli.render", "render a scene to EXR + PNG (EA or another compositing mode)"),
    "fit": ("fit.cli", "fit a transfer function to target images"),
    "gradcheck": ("dvr.cli.gradcheck", "check Dr.Jit images and gradients against the JAX reference"),
    "crosscheck": ("dvr.cli.crosscheck", "compare with Mitsuba 3 (Monte Carlo) on a scene"),
    "mitsuba-scene": ("dvr.cli.mitsuba_scene", "export a scene as a Mitsuba 3 scene (XML + .vol grids)"),
    "scene-from-paraview": ("dvr.cli.scene_from_paraview",
                            "a dvr scene with the cameras, background and transfer function of a "
                            "ParaView state (.pvsm) and camera files (.pvcc)"),
    "report": ("fit.report_cli", "rebuild a fit's report.html from its run folder"),
    "sweep": ("fit.sweep_cli", "independent fits over a grid of dvr fit options, with a summary table"),
    "export": ("dvr.cli.export", "a fit's transfer function as a ParaView preset, 3D Slicer .vp or CSV"),
}


def version() -> str:
    """The installed package's version (``pyproject.toml``)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _v

    try:
        return _v("dvr")
    except PackageNotFoundError:  # a source tree that is not installed
        return "unknown (not installed)"


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dvr", description="Differentiable direct volume rendering.")
    p.add_argument("--version", action="version", version=f"dvr {version()}")
    p.add_argument("command", choices=sorted(COMMANDS),
                   help="; ".join(f"{k}: {v[1]}" for k, v in COMMANDS.items()))
    return p


def error_message(e: BaseException) -> str:
    """One line for an error that reached the command line."""
    if isinstance(e, MemoryError):
        return (f"out of memory ({str(e) or 'the arrays of this run do not fit'}); make the run "
                "smaller: fewer or smaller views, fewer knots, a smaller volume")
    if isinstance(e, OSError) and e.filename is not None and not str(e).startswith(("load", "read")):
        return f"{e.filename}: {e.strerror or e}"
    return " ".join(str(e).split()) or type(e).__name__


def _parser(name: str, help_text: str) -> argparse.ArgumentParser:
    from .args import HelpFormatter

    return argparse.ArgumentParser(prog=f"dvr {name}", description=help_text,
                                   formatter_class=HelpFormatter)


def main(argv=None) -> int:
    """Run ``dvr`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Every command runs under ``dvr.interrupts.sigint_policy``: Ctrl-C exits with 130, also
    when a library wrapped the ``KeyboardInterrupt`` (Dr.Jit and JAX do). Warnings print
    as one line, ``dvr <command>: warning: …`` (no source path and line). Called as the
    program (``argv`` None), a Ctrl-C after the command has finished (while Python shuts
    down) is ignored, so it cannot turn the exit status into a kill by SIGINT."""
    program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "--version"):
        if argv and argv[0] == "--version":
            print(f"dvr {version()}")
            return 0
        _top_parser().print_help()
        return 0 if argv else 2
    name = argv[0]
    if name not in COMMANDS:
        _top_parser().parse_args(argv[:1])  # prints the valid commands and exits 2
    module, help_text = COMMANDS[name]
    mod = importlib.import_module(module)
    p = _parser(name, help_text)
    mod.add_arguments(p)
    args = p.parse_args(argv[1:])
    if program:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # what is left once the command ends
    fmt = warnings.formatwarning
    warnings.formatwarning = lambda message, *a, **k: f"dvr {name}: warning: {message}\n"
    try:
        return _run(mod, name, args)
    finally:
        warnings.formatwarning = fmt


def _run(mod, name: str, args) -> int:
    """``mod.run(args)`` with bad input as a one-line message (2) and Ctrl-C as 130
    (SIGTERM 143, SIGHUP 129: [`dvr.interrupts.Sigint.status`][dvr.interrupts.Sigint.status])."""
    from ..interrupts import is_interrupt, sigint_policy

    with sigint_policy() as sig:
        pressed = (lambda: sig is not None and sig.presses > 0)
        status = (lambda: 130 if sig is None else sig.status)
        try:
            return int(mod.run(args) or 0)
        except (ValueError, OSError, MemoryError) as e:
            if pressed():
                print(f"dvr {name}: interrupted", file=sys.stderr)
                return status()
            print(f"dvr {name}: error: {error_message(e)}", file=sys.stderr)
            return 2
        except (KeyboardInterrupt, RuntimeError) as e:  # RuntimeError: Dr.Jit/JAX-wrapped
            if not (isinstance(e, KeyboardInterrupt) or pressed() or is_interrupt(e)):
                raise
            print(f"dvr {name}: interrupted", file=sys.stderr)
            return status()


if __name__ == "__main__":
    sys.exit(main())
