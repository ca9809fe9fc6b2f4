"""``dmrac bench``: run the registered benchmarks and print / write their figures."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
from pathlib import Path

from dmrac.bench import BENCHES
from dmrac.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", type=Path, help="write figures as flat JSON")
    parser.add_argument(
        "--only", metavar="NAMES", help=f"comma-separated subset of: {', '.join(BENCHES)}"
    )
    parser.add_argument("--quick", action="store_true", help="shorter runs (noisier figures)")


def run(args: argparse.Namespace) -> int:
    names = list(BENCHES)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in BENCHES]
        if unknown:
            raise UserError(
                f"--only: unknown benchmark {unknown[0]!r}; choose from {list(BENCHES)}"
            )
    figures: dict[str, float | str] = {}
    for name in names:
        module_name, func_name = BENCHES[name].split(":")
        module = importlib.import_module(module_name)
        result = getattr(module, func_name)(quick=args.quick)
        _check_figures(name, result, module.FIGURES)
        for key, value in result.items():
            print(f"{key:40s} {value:.6g}" if isinstance(value, float) else f"{key:40s} {value}")
        figures.update(result)
    figures["machine"] = f"{platform.machine()} {platform.processor() or ''} cpus={_cpus()}".strip()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")
    return 0


def _check_figures(name: str, result: dict, registered: tuple[str, ...]) -> None:
    """A part reports exactly the figures it registers (docs/benchmarks.md names them)."""
    missing = [k for k in registered if k not in result]
    unregistered = [k for k in result if k not in registered]
    if missing or unregistered:
        raise RuntimeError(
            f"benchmark {name!r}: missing figures {missing}, unregistered figures {unregistered}"
        )


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0))
