"""The companion's flights against the real autopilot builds: docs/results.md, "Real autopilots".

    .venv/bin/python scripts/real_flights.py OUT_DIR [--families px4,ardupilot]
        [--backends pymavlink,mavsdk] [--controllers baseline,dmrac_position]
        [--trajectories circle] [--param NAME=VALUE ...] [--ardupilot-model quad]
        [--config FILE]

For each autopilot found (``dmrac autopilot list``) one fresh instance flies every backend x
controller x trajectory in turn (``dmrac fly --trajectory NAME``; by default the 2 m circle),
each flight a subprocess of its own; the table printed (markdown) is each flight's outcome
and the RMS position error from summary.json, which on a real autopilot is measured against the
autopilot's own estimate (there is no truth on the wire); a PX4 SIH flight is also scored
against the truth SIH logs (the instance's newest ULog, ``dmrac report --truth``'s reader;
with pyulog installed, else "n/a"). Every flight's run directory stays under OUT_DIR.
``--param`` sets an autopilot parameter at boot (as ``dmrac autopilot run --param``): e.g.
``SIH_MASS=1.3`` flies a heavier PX4 SIH vehicle than its MPC_THR_HOVER says;
``--ardupilot-model hexa --param FRAME_CLASS=2`` an ArduCopter hexacopter. ``--config`` gives
every flight the companion's config file (``dmrac fly --config``).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import math
import subprocess
import sys
import time
from pathlib import Path

from dmrac.companion.record import read_npz
from dmrac.errors import UserError
from dmrac.metrics import tracking_metrics
from dmrac.net import free_udp_port
from dmrac.realsitl.builds import find_ardupilot, find_px4
from dmrac.realsitl.cli import parse_params
from dmrac.realsitl.launch import start_ardupilot, start_px4

#: wall seconds an instance gets after start before the first flight (the session then waits
#: for the arming checks itself)
SETTLE_S = 2.0


def fly(
    out: Path, port: int, backend: str, controller: str, trajectory: str, config: Path | None
) -> dict:
    run_dir = out / f"{backend}-{controller}-{trajectory}"
    cmd = [
        sys.executable,
        "-m",
        "dmrac",
        "fly",
        "--connect",
        f"udpin://127.0.0.1:{port}",
        "--backend",
        backend,
        "--controller",
        controller,
        "--trajectory",
        trajectory,
        "--out",
        str(run_dir),
        *(["--config", str(config)] if config is not None else []),
    ]
    started = time.monotonic()
    rc = subprocess.call(cmd, stdout=subprocess.DEVNULL)
    wall_s = time.monotonic() - started
    summaries = sorted(run_dir.glob("**/summary.json"))
    summary = json.loads(summaries[-1].read_text()) if summaries else {}
    return {
        "rc": rc,
        "wall_s": wall_s,
        "outcome": summary.get("outcome", "no record"),
        "rms_m": summary.get("rms_position_error_m", float("nan")),
        "max_m": summary.get("max_position_error_m", float("nan")),
    }


def truth_rms_m(run_dir: Path, logs_dir: Path) -> float:
    """The flight's RMS position error against PX4 SIH's logged truth (its instance's newest
    ULog); NaN where there is none or it cannot be read (the reason printed)."""
    from dmrac.realsitl.sih_truth import newest_ulog, read_truth

    log = newest_ulog(logs_dir)
    runs = sorted(run_dir.glob("**/summary.json"))
    if log is None or not runs:
        return float("nan")
    summary = json.loads(runs[-1].read_text())
    window = summary.get("metrics_window_s")
    if window is None:
        return float("nan")
    try:
        truth = read_truth(log)
    except UserError as exc:
        print(f"no truth: {exc}", flush=True)
        return float("nan")
    steps = read_npz(runs[-1].parent / "steps.npz")
    return float(tracking_metrics(steps, truth, tuple(window))["rms_position_error_m"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--families", default="px4,ardupilot")
    parser.add_argument("--backends", default="pymavlink,mavsdk")
    parser.add_argument("--controllers", default="baseline,dmrac_position")
    parser.add_argument("--trajectories", default="circle")
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an autopilot parameter at boot, for every family flown (name one family with it)",
    )
    parser.add_argument("--ardupilot-model", default="quad", help="ArduCopter SITL's model")
    parser.add_argument(
        "--config", type=Path, help="the companion's TOML config file, for every flight"
    )
    args = parser.parse_args()
    params = parse_params(args.param)
    start_copter = functools.partial(start_ardupilot, model=args.ardupilot_model)
    finders = {"px4": (find_px4, start_px4), "ardupilot": (find_ardupilot, start_copter)}
    rows = []
    for family in args.families.split(","):
        find, start = finders[family]
        if find() is None:
            print(f"{family}: NOT RUN (no build; dmrac autopilot build {family} SOURCE)")
            continue
        port = free_udp_port()
        autopilot = start(args.out / family / "autopilot", companion_port=port, params=params)
        try:
            time.sleep(SETTLE_S)
            flights = itertools.product(
                args.backends.split(","), args.controllers.split(","), args.trajectories.split(",")
            )
            for backend, controller, trajectory in flights:
                got = fly(args.out / family, port, backend, controller, trajectory, args.config)
                got["truth_rms_m"] = float("nan")
                if family == "px4":
                    run_dir = args.out / family / f"{backend}-{controller}-{trajectory}"
                    got["truth_rms_m"] = truth_rms_m(run_dir, args.out / family / "autopilot")
                rows.append((family, backend, controller, trajectory, got))
                print(family, backend, controller, trajectory, got, flush=True)
        finally:
            autopilot.stop()
    columns = (
        "autopilot | backend | controller | trajectory | outcome | RMS [m] | max [m] "
        "| RMS, truth [m] | wall [s]"
    )
    print(f"\n| {columns} |")
    print("|---|---|---|---|---|---|---|---|---|")
    for family, backend, controller, trajectory, got in rows:
        truth = got["truth_rms_m"]
        print(
            f"| {family} | {backend} | {controller} | {trajectory} | {got['outcome']} "
            f"| {got['rms_m']:.3f} | {got['max_m']:.3f} "
            f"| {'n/a' if math.isnan(truth) else f'{truth:.3f}'} | {got['wall_s']:.0f} |"
        )
    # nothing flown (no build found) is not a success
    return 0 if rows and all(g["outcome"] == "completed" for *_, g in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
