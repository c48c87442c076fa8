"""The ``dvr`` command line: ``dvr <command> [options]``; ``dvr <command> --help``.

Each command lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> exit status``; it is imported only when chosen, so ``dvr render`` does not
load Mitsuba or the fitting code. Bad input of any kind (a ``ValueError``, a missing or
unwritable file, too little memory) becomes a one-line message naming the command and
exit status 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "render": ("dvr.cli.render", "render a scene to EXR + PNG (EA or another compositing mode)"),
    "fit": ("fit.cli", "fit a transfer function to target images"),
    "gradcheck": ("dvr.cli.gradcheck", "check Dr.Jit images and gradients against the JAX reference"),
    "crosscheck": ("dvr.cli.crosscheck", "compare with Mitsuba 3 (Monte Carlo) on a scene"),
    "mitsuba-scene": ("dvr.cli.mitsuba_scene", "export a scene as a Mitsuba 3 scene (XML + .vol grids)"),
    "report": ("dvr.cli.report", "rebuild a fit's report.html from its run folder"),
    "sweep": ("dvr.cli.sweep", "independent fits over a grid of dvr fit options, with a summary table"),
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
        return f"out of memory ({e or 'the arrays of this run do not fit'}); use fewer or smaller views"
    if isinstance(e, OSError) and e.filename is not None and not str(e).startswith(("load", "read")):
        return f"{e.strerror or e} : {e.filename}"
    return str(e)


def main(argv=None) -> int:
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
    p = argparse.ArgumentParser(prog=f"dvr {name}", description=help_text,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    mod.add_arguments(p)
    args = p.parse_args(argv[1:])
    try:
        return int(mod.run(args) or 0)
    except (ValueError, OSError, MemoryError) as e:
        print(f"dvr {name}: error: {error_message(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dvr {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
