"""``dmrac experiment paper``: the paper's quadrotor study, every run a real closed loop.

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
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from pathlib import Path
from typing import Any

from dmrac.errors import UserError

STUDIES = ("paper",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("study", choices=STUDIES, help="which study (the paper's quadrotor one)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per controller (default 5)")
    parser.add_argument("--quick", action="store_true", help="1 seed, 30 s runs (CI)")
    parser.add_argument("--out", metavar="DIR", default=None, help="the run directory")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    parser.add_argument(
        "--variants",
        default=None,
        help="comma-separated controller settings from the config (default: all, paper first)",
    )
    parser.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controllers (default: the study's; a probe flies fewer; "
        "mrac_position, gpmrac_position: the baselines in the position configuration)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="fly-phase seconds per run (default: the config's, 30 s with --quick)",
    )
    parser.add_argument("--config", type=Path, default=None, help="experiment TOML file")


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one BLAS/torch thread per run: the runs are the parallelism


def _fly(spec):
    from dmrac.experiment.flight import fly_one

    return fly_one(spec)


def _execute(specs, jobs: int, on_done) -> list:
    """Run ``specs`` in ``jobs`` processes; a spec with ``checkpoint_in`` waits for the run
    that writes it. ``on_done(result_or_exc, spec)`` is called as each finishes."""
    import multiprocessing

    writers = {s.checkpoint_out: s for s in specs if s.checkpoint_out is not None}
    waiting = [s for s in specs if s.checkpoint_in in writers]
    ready = [s for s in specs if s not in waiting]
    results = []
    ctx = multiprocessing.get_context("spawn")  # no forked copies of threads or sockets
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init) as pool:
        running: dict[Future, Any] = {pool.submit(_fly, s): s for s in ready}
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                spec = running.pop(future)
                try:
                    result = future.result()
                except Exception as exc:  # a failed run is reported, the others go on
                    result = exc
                results.append((spec, result))
                on_done(result, spec)
                for dep in [w for w in waiting if w.checkpoint_in == spec.checkpoint_out]:
                    waiting.remove(dep)
                    if isinstance(result, Exception):
                        results.append((dep, RuntimeError(f"trainer run failed: {result}")))
                        on_done(results[-1][1], dep)
                    else:
                        running[pool.submit(_fly, dep)] = dep
    return results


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


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from dmrac.experiment import config as experiment_config
    from dmrac.experiment.figures import write_figures
    from dmrac.experiment.metrics import METRICS, aggregate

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
    wall0 = time.perf_counter()
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
    ) as progress:
        task = progress.add_task("runs", total=len(specs))

        def on_done(result, spec) -> None:
            tag = f"{spec.variant}/seed{spec.seed}/{spec.controller}"
            if isinstance(result, Exception):
                progress.console.print(f"[red]{tag}: failed: {result}")
            progress.update(task, advance=1, description=tag)

        results = _execute(specs, args.jobs, on_done)
    wall = time.perf_counter() - wall0

    def flown(result) -> bool:
        return not isinstance(result, Exception) and result.flew_trajectory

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
        if isinstance(result, Exception):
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
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "runs.json").write_text(json.dumps(per_run, indent=1, default=str) + "\n")
    md = [
        f"{seeds} seed(s), {duration:g} s per run, scenario `{cfg.scenario}`, "
        f"{len(specs)} runs in {wall:.0f} s wall with {args.jobs} jobs\n"
    ]
    for variant, table in tables.items():
        md += [f"### `{variant}`\n", _table(table, METRICS), ""]
        if left_out[variant]:
            md += [f"left out (fly phase incomplete): {left_out[variant]}", ""]
    (out / "results.md").write_text("\n".join(md) + "\n")

    for variant in variants:
        fig_runs = {}
        for spec, result in results:
            if spec.variant == variant and spec.seed == 0 and not isinstance(result, Exception):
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
