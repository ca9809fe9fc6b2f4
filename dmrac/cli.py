"""The ``dmrac`` console script: one launcher, subcommands imported lazily.

This is the one place that may start both the plant and the companion (see
docs/architecture.md). Each subcommand lives in its own module, which provides
``add_arguments(parser)`` and ``run(args) -> int``; only the chosen one is imported,
so ``dmrac fly`` on a companion computer never imports the plant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from dmrac import __version__
from dmrac.errors import UserError

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sitl": ("dmrac.plant_sitl.cli", "start the SITL plant (PX4 or ArduCopter + quadrotor)"),
    "fly": ("dmrac.companion.cli", "fly a trajectory against an autopilot at a connection URL"),
    "preflight": (
        "dmrac.companion.preflight.cli",
        "read-only checks of the autopilot, the link and this computer before a flight",
    ),
    "report": ("dmrac.companion.report", "rebuild a run directory's summary and plots"),
    "demo": ("dmrac.demo", "plant + companion closed loop on the embedded defaults, with plots"),
    "experiment": (
        "dmrac.experiment",
        "the quadrotor studies: paper, study, tune, robustness (impairments to failure)",
    ),
    "bench": ("dmrac.bench.cli", "run the performance benchmarks"),
    "autopilot": ("dmrac.realsitl.cli", "build, find and start real PX4 / ArduCopter SITL"),
}


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dmrac",
        description="Deep Model Reference Adaptive Control over MAVLink, with a SITL plant.",
    )
    parser.add_argument("--version", action="version", version=f"dmrac {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SUBCOMMANDS:
        parser = _top_parser()
        if not argv:
            parser.print_help()
            return 2
        parser.parse_args(argv)  # prints usage and exits 2 on an unknown command
        return 2
    name, rest = argv[0], argv[1:]
    module_name, help_text = SUBCOMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            print(
                f"dmrac {name}: not available in this build ({exc.name} missing)", file=sys.stderr
            )
            return 2
        raise
    parser = argparse.ArgumentParser(prog=f"dmrac {name}", description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except UserError as exc:
        print(f"dmrac {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
