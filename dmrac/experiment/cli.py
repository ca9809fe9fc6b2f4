"""``dmrac experiment paper | study | tune | robustness``: the quadrotor studies, every run a
real closed loop.

``study`` is the fair study of issue 13 (:mod:`dmrac.experiment.evaluate`), ``tune`` its
equal tuning budget (:mod:`dmrac.experiment.tuning`), ``robustness`` its runs with delay,
loss and wind ramped to failure (issue 12, :mod:`dmrac.experiment.robustness`); ``paper`` is
the earlier comparison of the paper's settings with the first ``tuned`` ones (issue 5), kept
as history. All of them run through one executor (:mod:`dmrac.experiment.engine`):
``--engine local`` (default, a process pool of ``--jobs``) or ``--engine ray [--address
auto|HOST:PORT]``.

The rest of this docstring is ``paper``'s.

Each run is its own plant (lockstep, on a free loopback port) and companion, in a worker
process; ``--jobs`` of them run at once. A frozen-network run starts when the DMRAC run whose
network it flies has finished. The run directory holds every run's record under
``runs/VARIANT/seedS/NAME/``, ``runs.json`` (per-run metrics and what the DMRAC buffer and
trainer did), ``summary.json``, ``results.md`` (the tables) and ``figures/VARIANT/*.png``.

``summary.json``: ``{"scenario", "seeds", "controllers": {NAME: {METRIC: {"mean", "ci95"}}}}``
for the first variant given (``paper`` by default), plus ``"variants": {VARIANT: {"controllers":
...}}`` with every variant's table, ``variant``, ``duration_s``, ``left_out_runs``, ``wall_s``.
A run whose fly phase did not run to its end (a crash, a lost link) is left out of the
statistics and counted; the exit status is 1 if there was one.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from dmrac.errors import UserError

STUDIES = ("paper", "study", "tune", "robustness")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "study",
        choices=STUDIES,
        help="study: the fair study (issue 13); tune: its equal tuning budget; robustness: "
        "delay, loss and wind ramped to failure (issue 12); paper: the earlier paper-vs-tuned "
        "comparison (history)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="seeds per controller (paper: default 5; study: evaluation seeds, default 20; "
        "robustness: per level, default 2)",
    )
    parser.add_argument("--quick", action="store_true", help="a small, short run (CI)")
    parser.add_argument("--out", metavar="DIR", default=None, help="the run directory")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    parser.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool of --jobs (default); ray: Ray tasks (pip install "
        "'dmrac[cluster]')",
    )
    parser.add_argument(
        "--address",
        default=None,
        metavar="auto|HOST:PORT",
        help="--engine ray: the cluster to join (auto: the one this machine's `ray start` "
        "joined); omitted: a private local Ray of --jobs CPUs",
    )
    parser.add_argument(
        "--parts",
        default=None,
        help="study: comma-separated parts (evaluation, attitude, sweeps, retention, "
        "ablations; default all)",
    )
    parser.add_argument(
        "--settings",
        type=Path,
        default=None,
        help="study, robustness: the tuned settings file (default "
        "dmrac/experiment/settings.toml); tune: where to write them besides --out (e.g. that "
        "file)",
    )
    parser.add_argument(
        "--trials", type=int, default=None, help="tune: trials per controller (default: config)"
    )
    parser.add_argument(
        "--variants",
        default=None,
        help="comma-separated controller settings from the config (default: all, paper first)",
    )
    parser.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controllers (paper: default the study's; a probe flies fewer; "
        "mrac_position, gpmrac_position: the baselines in the position configuration; "
        "tune: default every controller with parameters; robustness: default the config's)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="fly-phase seconds of every run (default: the config's; with --quick its "
        "quick_duration_s, and no part of a study longer)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="experiment TOML file (paper: paper.toml; study, tune: study.toml; robustness: "
        "robustness.toml, its runs from study.toml)",
    )
    parser.add_argument(
        "--impairments",
        default=None,
        help="robustness: comma-separated ramps (delay, loss, wind; default all)",
    )


def run(args: argparse.Namespace) -> int:
    if args.jobs < 1:
        raise UserError("--jobs must be at least 1")
    if args.impairments is not None and args.study != "robustness":
        raise UserError("--impairments: only the robustness study ramps impairments")
    if args.study == "paper":
        return run_paper(args)
    from rich.console import Console

    from dmrac.experiment import study as study_config
    from dmrac.experiment.engine import make_executor

    if args.seeds is not None and args.seeds < 1:
        raise UserError("--seeds must be at least 1")
    if args.duration is not None and not args.duration > 0.0:
        raise UserError(f"--duration must be positive, got {args.duration}")
    settings = args.settings if args.study in ("study", "robustness") else None
    cfg = study_config.load(None if args.study == "robustness" else args.config, settings)
    out = Path(args.out or f"runs/experiment-{args.study}-{time.strftime('%Y%m%d-%H%M%S')}")
    args.out = str(out)
    console = Console(stderr=True)
    if args.study == "study":
        from dmrac.experiment.evaluate import run_study
    elif args.study == "robustness":
        from dmrac.experiment.robustness import load_plan, run_robustness

        plan = load_plan(args, cfg, args.config)  # refused before any worker starts
    else:
        names = _tune_names(cfg, args.controllers)
    executor = make_executor(args.engine, args.jobs, args.address)
    try:
        if args.study == "study":
            return run_study(args, cfg, executor, console)
        if args.study == "robustness":
            return run_robustness(args, cfg, plan, executor, console)
        return _run_tune(args, cfg, names, executor, out, console)
    finally:
        executor.close()


def _tune_names(cfg, selection: str | None) -> list[str]:
    from dmrac.experiment.study import ROLES, role_of

    if selection is None:
        return [n for n in ROLES if n in cfg.search]
    names = selection.split(",")
    for name in names:
        role_of(name)  # unknown ones are refused here
    return names


def _run_tune(args, cfg, names, executor, out: Path, console) -> int:
    from dmrac.experiment.tuning import tune

    trials = int(cfg.data["tuning"]["trials"]) if args.trials is None else args.trials
    if trials < 1:
        raise UserError("--trials must be at least 1")
    duration = float(cfg.data["tuning"]["duration_s"])
    if args.quick:
        duration = float(cfg.data["quick_duration_s"])
    if args.duration is not None:
        duration = args.duration
    out.mkdir(parents=True, exist_ok=True)
    result = tune(cfg, names, trials, duration, executor, out, console)
    if args.settings is not None:
        args.settings.write_text((out / "settings.toml").read_text())
    meta = result["meta"]
    console.print(
        f"{trials} trials x {len(names)} controllers in {meta['wall_s']:.0f} s "
        f"({meta['wall_s_per_trial_round']:.1f} s per round of one trial each) on "
        f"{meta['engine']}; best mean RMS: "
        + ", ".join(f"{n} {v:.3f} m" for n, v in meta["best_objective"].items())
    )
    console.print(f"trials and settings: {out}")
    return 0


def _table(summary: dict[str, Any], metrics: tuple[str, ...]) -> str:
    head = "| controller | " + " | ".join(metrics) + " |"
    lines = [head, "|" + "---|" * (len(metrics) + 1)]
    for name, row in summary.items():
        cells = []
        for m in metrics:
            mean, ci = row[m]["mean"], row[m]["ci95"]
            if mean is None:
                cells.append("-")
            else:
                cells.append(f"{mean:.3f}" + ("" if ci is None else f" ± {ci:.3f}"))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_paper(args: argparse.Namespace) -> int:
    from rich.console import Console

    from dmrac.experiment import config as experiment_config
    from dmrac.experiment.engine import ProgressLine, RunFailure, make_executor
    from dmrac.experiment.figures import write_figures
    from dmrac.metrics import STUDY_METRICS, aggregate

    cfg = experiment_config.load(args.config)
    seeds = 1 if args.quick else (cfg.seeds if args.seeds is None else args.seeds)
    if seeds < 1 or args.jobs < 1:
        raise UserError("--seeds and --jobs must be at least 1")
    duration = cfg.quick_duration_s if args.quick else cfg.duration_s
    if args.duration is not None:
        if not args.duration > 0.0:
            raise UserError(f"--duration must be positive, got {args.duration}")
        duration = args.duration
    variants = list(cfg.variants) if args.variants is None else args.variants.split(",")
    unknown = [v for v in variants if v not in cfg.variants]
    if unknown:
        raise UserError(f"unknown variants {unknown}; the config has {list(cfg.variants)}")
    names = cfg.controllers(
        None if args.controllers is None else args.controllers.split(","), variants
    )
    out = Path(args.out or f"runs/experiment-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # inherited by the workers
    specs = cfg.specs(out, seeds, duration, variants, names)

    console = Console(stderr=True)
    executor = make_executor(args.engine, args.jobs, args.address)
    wall0 = time.perf_counter()
    try:
        with ProgressLine(console, len(specs)) as line:

            def on_done(spec, result) -> None:
                line.done(f"{spec.variant}/seed{spec.seed}/{spec.controller}", result)

            results = executor.run(specs, on_done)
    finally:
        engine = executor.describe()
        executor.close()
    wall = time.perf_counter() - wall0

    def flown(result) -> bool:
        return not isinstance(result, RunFailure) and result.flew_trajectory

    tables: dict[str, dict[str, Any]] = {}
    left_out: dict[str, dict[str, int]] = {}
    for variant in variants:
        table, missing = {}, {}
        for name in names:
            mine = [r for s, r in results if s.variant == variant and s.controller == name]
            table[name] = aggregate([r.metrics for r in mine if flown(r)])
            if any(not flown(r) for r in mine):
                missing[name] = sum(not flown(r) for r in mine)
        tables[variant], left_out[variant] = table, missing
    per_run: list[dict[str, Any]] = []
    for spec, result in sorted(results, key=lambda sr: (sr[0].variant, sr[0].seed)):
        if isinstance(result, RunFailure):
            per_run.append({**_spec_info(spec), "outcome": "error", "error": str(result)})
        else:
            info = asdict(result)
            info["run_dir"] = str(result.run_dir)
            per_run.append(info)
    failed = sum(not flown(r) for _, r in results)
    summary = {
        "scenario": cfg.scenario,
        "seeds": seeds,
        "controllers": tables[variants[0]],
        "variant": variants[0],
        "variants": {v: {"controllers": t} for v, t in tables.items()},
        "duration_s": duration,
        "left_out_runs": left_out,  # per variant: runs whose fly phase did not complete
        "wall_s": wall,
        "jobs": args.jobs,
        "engine": engine,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "runs.json").write_text(json.dumps(per_run, indent=1, default=str) + "\n")
    md = [
        f"{seeds} seed(s), {duration:g} s per run, scenario `{cfg.scenario}`, "
        f"{len(specs)} runs in {wall:.0f} s wall with {args.jobs} jobs\n"
    ]
    for variant, table in tables.items():
        md += [f"### `{variant}`\n", _table(table, STUDY_METRICS), ""]
        if left_out[variant]:
            md += [f"left out (fly phase incomplete): {left_out[variant]}", ""]
    (out / "results.md").write_text("\n".join(md) + "\n")

    for variant in variants:
        fig_runs = {}
        for spec, result in results:
            if spec.variant == variant and spec.seed == 0 and not isinstance(result, RunFailure):
                flown = json.loads((result.run_dir / "summary.json").read_text())
                if flown.get("fly_start_s") is not None and flown.get("fly_end_s") is not None:
                    window = (flown["fly_start_s"], flown["fly_end_s"])
                    configuration = spec.companion["controller"]["configuration"]
                    fig_runs[spec.controller] = (result.run_dir, window, configuration)
        periods = {
            s.controller: float(s.companion["trajectory"]["period_s"])
            for s in specs
            if s.variant == variant and s.seed == 0
        }
        write_figures(out / "figures" / variant, fig_runs, cfg.frozen_from[variant], periods)

    console.print("\n".join(md))
    console.print(f"run directory: {out}")
    return 1 if failed else 0


def _spec_info(spec) -> dict[str, Any]:
    return {
        "controller": spec.controller,
        "variant": spec.variant,
        "seed": spec.seed,
        "run_dir": str(spec.run_dir),
    }
