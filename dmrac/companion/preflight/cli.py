"""``dmrac preflight --connect URL [--config FILE] [--json]``: read-only checks of the
autopilot, the link and this computer before a flight.

    dmrac preflight --connect udpin://0.0.0.0:14540 --config flight.toml
    dmrac preflight --connect serial:///dev/ttyAMA0:921600 --json

It never arms, never sets a parameter and never changes the mode. Each check is a row
with a verdict (ok / warn / block) and the fix. Exit codes: 0 nothing blocks a flight
(warnings allowed), 1 at least one row blocks (those rows are printed last, on stderr),
2 a user error (bad config, unreachable autopilot).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dmrac.companion.cli import add_signing_argument, resolve
from dmrac.companion.preflight.checks import (
    Observation,
    Row,
    Verdict,
    blocking,
    control_period_s,
    evaluate,
    needs,
)
from dmrac.companion.trajectories import from_config
from dmrac.protocols.urls import URL_FORMS

EXIT_OK = 0
EXIT_BLOCKED = 1
#: autopilot time [s] over which the telemetry rates and the round trip are measured
DEFAULT_SECONDS = 3.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", metavar="URL", help=f"the autopilot: {URL_FORMS}")
    parser.add_argument("--config", metavar="FILE", type=Path, help="the flight's TOML config")
    parser.add_argument("--controller", metavar="NAME", help="as for dmrac fly")
    parser.add_argument("--frozen", metavar="CHECKPOINT", help="as for dmrac fly")
    parser.add_argument("--autopilot", metavar="NAME", help="auto|px4|ardupilot")
    add_signing_argument(parser)
    parser.add_argument(
        "--seconds",
        type=float,
        default=DEFAULT_SECONDS,
        help=f"autopilot time to measure rates and round trip over (default {DEFAULT_SECONDS:g})",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from dmrac.errors import UserError

    if not 0.5 <= args.seconds <= 600.0:
        raise UserError(f"--seconds: expected a number in [0.5, 600], got {args.seconds:g}")
    for name in ("trajectory", "backend", "out"):
        setattr(args, name, None)
    obs, rows = preflight(resolve(args), args.seconds)
    blocked = blocking(rows)
    if args.json:
        print(json.dumps(_report(obs, rows), indent=2))
    else:
        print(_table(obs.url, rows))
    if blocked:
        for row in blocked:
            print(f"dmrac preflight: blocks: {row.check}: {row.value}: {row.fix}", file=sys.stderr)
        return EXIT_BLOCKED
    return EXIT_OK


def preflight(cfg, seconds: float, tlog=None) -> tuple[Observation, list[Row]]:
    """Read everything (the link for ``seconds`` of autopilot time, the control step, the
    disk) and judge it: the observation and its rows."""
    from dmrac.companion.preflight.observe import (
        measure_control_step,
        observe_autopilot,
        record_disk,
    )

    obs = observe_autopilot(cfg, seconds, tlog)
    need = needs(
        obs.profile,
        cfg.link.stream_rate_hz,
        cfg.adaptive.dt,
        from_config(cfg.trajectory).duration_s,
        obs.plan,
    )
    if obs.profile is not None and obs.plan is not None:
        obs.compute_ms, obs.compute_label = measure_control_step(cfg, control_period_s(obs, need))
    obs.record_dir = cfg.record.out_dir
    obs.free_bytes, obs.record_writable = record_disk(cfg.record.out_dir)
    return obs, evaluate(obs, need, cfg)


def _report(obs, rows: list[Row]) -> dict:
    return {
        "url": obs.url,
        "autopilot": obs.vehicle.describe() if obs.vehicle is not None else None,
        "profile": obs.profile.name if obs.profile is not None else None,
        "rows": [r.to_dict() for r in rows],
        "blocking": [r.check for r in blocking(rows)],
        "warnings": [r.check for r in rows if r.verdict == Verdict.WARN],
        "ok": not blocking(rows),
    }


def _table(url: str, rows: list[Row]) -> str:
    width = max(len(r.check) for r in rows)
    value_width = min(60, max(len(r.value) for r in rows))
    lines = [f"dmrac preflight: {url}"]
    for r in rows:
        line = f"{r.check:<{width}}  {str(r.verdict):<5}  {r.value:<{value_width}}"
        if r.fix:
            line += f"  -> {r.fix}"
        lines.append(line.rstrip())
    n_block = sum(r.verdict == Verdict.BLOCK for r in rows)
    n_warn = sum(r.verdict == Verdict.WARN for r in rows)
    verdict = "blocked" if n_block else "nothing blocks a flight"
    lines.append(f"result: {n_block} blocking, {n_warn} warnings: {verdict}")
    return "\n".join(lines)
