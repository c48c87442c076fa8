"""The ``dvr`` command line: ``dvr <command> [options]``; ``dvr <command> --help``.

Each command lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> exit status``; it is imported only when chosen, so ``dvr render`` does not
load Mitsuba or the fitting code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "render": ("dvr.cmd_render", "render a scene to EXR + PNG (EA or another compositing mode)"),
    "fit": ("fit.cli", "fit a transfer function to target images"),
    "gradcheck": ("dvr.gradcheck", "check Dr.Jit images and gradients against the JAX reference"),
    "crosscheck": ("dvr.crosscheck", "compare with Mitsuba 3 (Monte Carlo) on a scene"),
    "mitsuba-scene": ("dvr.mitsuba", "export a scene as a Mitsuba 3 scene (XML + .vol grids)"),
}


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dvr", description="Differentiable direct volume rendering.")
    p.add_argument("command", choices=sorted(COMMANDS), help="; ".join(f"{k}: {v[1]}" for k, v in COMMANDS.items()))
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        _top_parser().print_help()
        return 0 if argv else 2
    name = argv[0]
    if name not in COMMANDS:
        _top_parser().parse_args(argv[:1])  # prints the valid commands and exits 2
    module, help_text = COMMANDS[name]
    mod = importlib.import_module(module)
    p = argparse.ArgumentParser(prog=f"dvr {name}", description=help_text)
    mod.add_arguments(p)
    args = p.parse_args(argv[1:])
    try:
        return int(mod.run(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"dvr {name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dvr {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
