"""``dmrac experiment study``: fly the fair study's parts and write its summary.

Parts (``--parts``, default all): ``evaluation`` (every role on the held-out seeds of
``scenario``), ``attitude`` (the attitude configuration's roles on ``attitude_scenario``),
``sweeps``, ``retention`` (frozen learners from the evaluation's runs), ``ablations``.
All runs of all parts go to one executor at once (longest first).

``summary.json``::

    {protocol, scenario, seeds: {tuning, evaluation},
     controllers: {NAME: {METRIC: {mean, ci95, per_seed}, diverged_seeds, settings}},
     paired: {NAME: {METRIC: {mean_diff, ci95, p, rel_diff, n}}},      # NAME - its DMRAC
     attitude: {scenario, controllers, paired},
     sweeps: {SWEEP: {key, values, controllers: {NAME: {rms_position_error_m, failed,
              failure_value}}}},
     retention: {TRAJECTORY: {NAME: {METRIC: cell}, NAME_frozen: ..., paired}},
     ablations: {NAME: {METRIC: cell, paired: {METRIC: ...}, settings}},
     engine, wall_s, runs, failed_runs, nondeterministic_runs}
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from dmrac.experiment import statistics as st
from dmrac.experiment.engine import RunFailure
from dmrac.experiment.study import (
    ABLATION_BASE,
    ABLATION_SEP,
    ATTITUDE_ROLES,
    LEARNERS,
    PARTS,
    ROLES,
    StudyConfig,
    evaluation_specs,
    retention_specs,
    role_of,
    sweep_specs,
)
from dmrac.metrics import STUDY_METRICS

#: --quick: the first sweep's first points only
QUICK_SWEEP_VALUES = 2
#: relative wall time of a run, for longest-first scheduling: a training DMRAC run waits
#: for each round in lockstep and takes several times the others
_TRAINING_COST = 8.0


def run_cost(spec) -> float:
    laps = float(spec.companion["trajectory"].get("laps", 1.0))
    duration = laps * float(spec.companion["trajectory"]["period_s"])
    trains = role_of(spec.controller).controller == "dmrac" and spec.checkpoint_in is None
    return duration * (_TRAINING_COST if trains else 1.0)


def _value(result, metric: str, cap: float) -> tuple[float, bool]:
    """One run's metric as the study counts it, and whether the run diverged."""
    if isinstance(result, RunFailure):
        return (cap if metric in st.CAPPED else math.nan), True
    flew = result.flew_trajectory
    value = result.metrics.get(metric, math.nan)
    if metric in st.CAPPED:
        return st.capped(value, flew, cap)
    return (value if flew else math.nan), not flew


def _table(results: dict, names: list[str], seeds: list[int], cap: float) -> dict[str, Any]:
    """``{NAME: {METRIC: cell, diverged_seeds}}`` over ``seeds``; ``results``: (name, seed)
    -> result."""
    out: dict[str, Any] = {}
    for name in names:
        row: dict[str, Any] = {}
        diverged = set()
        for metric in STUDY_METRICS:
            values = []
            for seed in seeds:
                value, bad = _value(results[(name, seed)], metric, cap)
                values.append(value)
                if bad and metric == "rms_position_error_m":
                    diverged.add(seed)
            row[metric] = st.summary_cell(values)
        row["diverged_seeds"] = sorted(diverged)
        out[name] = row
    return out


def _paired(table: dict, names: list[str], reference_of) -> dict[str, Any]:
    out = {}
    for name in names:
        ref = reference_of(name)
        if ref == name or ref not in table:
            continue
        out[name] = {
            m: st.paired(_nan(table[name][m]["per_seed"]), _nan(table[ref][m]["per_seed"]))
            for m in STUDY_METRICS
        }
        out[name]["reference"] = ref
    return out


def _nan(values):
    return [math.nan if v is None else v for v in values]


def build_specs(cfg: StudyConfig, out: Path, parts: list[str], plan: dict[str, Any]) -> dict:
    """The specs of each part; ``plan``: the sizes (seeds, durations) of this run."""
    eval_seeds = plan["evaluation_seeds"]
    specs: dict[str, list] = {}
    retention = "retention" in parts
    if "evaluation" in parts or retention or "ablations" in parts:
        specs["evaluation"] = evaluation_specs(
            cfg,
            out,
            list(ROLES),
            eval_seeds,
            plan["duration_s"],
            cfg.scenario,
            "evaluation",
            keep_learned=retention,
        )
    if "attitude" in parts:
        specs["attitude"] = evaluation_specs(
            cfg,
            out,
            ATTITUDE_ROLES,
            eval_seeds,
            plan["duration_s"],
            cfg.attitude_scenario,
            "attitude",
        )
    if "sweeps" in parts:
        specs["sweeps"] = sweep_specs(
            cfg,
            out,
            list(ROLES),
            plan["sweeps"],
            plan["sweep_duration_s"],
            plan.get("sweep_values"),
        )
    if retention:
        seeds = eval_seeds[: plan["retention_seeds"]]
        trainers = {
            (s.controller, s.seed): s
            for s in specs["evaluation"]
            if s.checkpoint_out is not None and s.seed in seeds
        }
        baselines = ["baseline", "baseline_position"]
        specs["retention"] = retention_specs(
            cfg, out, trainers, baselines, plan["retention_duration_s"]
        )
    if "ablations" in parts:
        seeds = eval_seeds[: plan["ablation_seeds"]]
        specs["ablations"] = [
            cfg.spec(
                out, f"{ABLATION_BASE}{ABLATION_SEP}{a}", seed, plan["duration_s"], part="ablations"
            )
            for a in plan["ablations"]
            for seed in seeds
        ]
    return specs


def summarise(cfg: StudyConfig, parts: list[str], plan, specs, results) -> dict[str, Any]:
    by_part: dict[str, dict] = {}
    for spec, result in results:
        key = (spec.controller, spec.seed)
        tags = spec.tags
        if tags["part"] == "sweeps":
            key = (spec.controller, spec.seed, tags["sweep"], tags["value"])
        elif tags["part"] == "retention":
            name = spec.controller + ("_frozen" if tags["frozen"] else "")
            key = (name, spec.seed, tags["retention"])
        by_part.setdefault(tags["part"], {})[key] = result
    cap = cfg.cap_m
    seeds = plan["evaluation_seeds"]
    summary: dict[str, Any] = {}

    def reference_of(name: str) -> str:
        return role_of(name).reference

    if "evaluation" in by_part:
        table = _table(by_part["evaluation"], list(ROLES), seeds, cap)
        for name in table:
            table[name]["settings"] = cfg.tuned(name)[1]
        summary["controllers"] = table
        summary["paired"] = _paired(table, list(ROLES), reference_of)
    if "attitude" in by_part:
        table = _table(by_part["attitude"], ATTITUDE_ROLES, seeds, cap)
        summary["attitude"] = {
            "scenario": cfg.attitude_scenario,
            "controllers": table,
            "paired": _paired(table, ATTITUDE_ROLES, reference_of),
        }
    if "sweeps" in by_part:
        summary["sweeps"] = _sweeps(cfg, plan, by_part["sweeps"])
    if "retention" in by_part:
        summary["retention"] = _retention(cfg, plan, by_part["retention"])
    if "ablations" in by_part and "evaluation" in by_part:
        abl_seeds = seeds[: plan["ablation_seeds"]]
        results_ab = dict(by_part["ablations"])
        names = [f"{ABLATION_BASE}{ABLATION_SEP}{a}" for a in plan["ablations"]]
        for seed in abl_seeds:
            results_ab[(ABLATION_BASE, seed)] = by_part["evaluation"][(ABLATION_BASE, seed)]
        table = _table(results_ab, [ABLATION_BASE, *names], abl_seeds, cap)
        pair = _paired(table, names, lambda n: ABLATION_BASE)
        summary["ablations"] = {
            name.split(ABLATION_SEP, 1)[1]: {
                **table[name],
                "paired": pair[name],
                "settings": cfg.tuned(name)[1],
            }
            for name in names
        }
        summary["ablations"]["reference"] = {ABLATION_BASE: table[ABLATION_BASE]}
    return summary


def _sweeps(cfg: StudyConfig, plan, results: dict) -> dict[str, Any]:
    out: dict[str, Any] = {}
    run = cfg.data["sweep_run"]
    seeds = cfg.evaluation_seeds(int(run["seeds"]))
    for sweep in plan["sweeps"]:
        sw = cfg.data["sweeps"][sweep]
        values = [float(v) for v in sw["values"]][: plan.get("sweep_values")]
        rows: dict[str, Any] = {}
        for name in ROLES:
            rms, failed = [], []
            for value in values:
                runs = [results[(name, seed, sweep, value)] for seed in seeds]
                per = [_value(r, "rms_position_error_m", cfg.cap_m) for r in runs]
                mean = sum(v for v, _ in per) / len(per)
                rms.append(mean)
                failed.append(any(bad for _, bad in per) or mean > cfg.failure_rms_m)
            rows[name] = {
                "rms_position_error_m": rms,
                "failed": failed,
                "failure_value": st.first_failure(values, failed),
            }
        out[sweep] = {"key": sw["key"], "values": values, "seeds": seeds, "controllers": rows}
    return out


def _retention(cfg: StudyConfig, plan, results: dict) -> dict[str, Any]:
    out: dict[str, Any] = {}
    seeds = plan["evaluation_seeds"][: plan["retention_seeds"]]
    trajectories = sorted({key[2] for key in results})
    for traj in trajectories:
        mine = {(k[0], k[1]): v for k, v in results.items() if k[2] == traj}
        names = sorted({k[0] for k in mine})
        table = _table(mine, names, seeds, cfg.cap_m)

        def baseline_of(name: str) -> str:
            conf = role_of(name.removesuffix("_frozen")).configuration
            return "baseline" if conf == "attitude" else "baseline_position"

        frozen = [n for n in names if n.endswith("_frozen")]
        out[traj] = {
            "controllers": table,
            "paired": _paired(table, frozen, baseline_of),  # frozen learner - baseline
        }
    return out


def run_study(args, cfg: StudyConfig, executor, console) -> int:
    from dmrac.experiment.engine import ProgressLine
    from dmrac.experiment.figures import write_study_figures

    parts = PARTS if args.parts is None else args.parts.split(",")
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        from dmrac.errors import UserError

        raise UserError(f"unknown study parts {unknown}; known: {', '.join(PARTS)}")
    plan = study_plan(cfg, args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    specs = build_specs(cfg, out, list(parts), plan)
    every = sorted((s for part in specs.values() for s in part), key=lambda s: -run_cost(s))
    wall0 = time.perf_counter()
    with ProgressLine(console, len(every)) as line:

        def on_done(spec, outcome) -> None:
            line.done(f"{spec.variant}/seed{spec.seed}/{spec.controller}", outcome)

        results = executor.run(every, on_done)
    wall = time.perf_counter() - wall0
    summary = summarise(cfg, list(parts), plan, specs, results)
    failed = [(s, r) for s, r in results if isinstance(r, RunFailure)]
    nondet = [s for s, r in results if not isinstance(r, RunFailure) and not r.deterministic]
    summary = {
        "protocol": protocol(cfg, plan, list(parts)),
        "scenario": cfg.scenario,
        "seeds": {"tuning": cfg.tuning_seeds, "evaluation": plan["evaluation_seeds"]},
        **summary,
        "engine": executor.describe(),
        "wall_s": wall,
        "runs": len(results),
        "failed_runs": [
            {"controller": s.controller, "part": s.variant, "seed": s.seed, "error": str(r)}
            for s, r in failed
        ],
        "nondeterministic_runs": [
            {"controller": s.controller, "part": s.variant, "seed": s.seed} for s in nondet
        ],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "runs.json").write_text(json.dumps(_per_run(results), indent=1, default=str) + "\n")
    (out / "results.md").write_text(results_markdown(summary))
    write_study_figures(out / "figures", summary)
    console.print(f"{len(results)} runs in {wall:.0f} s wall on {executor.describe()}")
    console.print(f"run directory: {out}")
    return 1 if failed else 0


def study_plan(cfg: StudyConfig, args) -> dict[str, Any]:
    """The sizes of this run: the config's, or ``--quick`` (CI: 2 seeds, short runs, one
    point per sweep, one ablation), or ``--seeds`` / ``--duration`` overrides.

    The sweeps and retention have fly phases of their own (``sweep_run``, ``retention``);
    ``--duration`` sets every run's, and under ``--quick`` no part flies longer than the
    quick duration."""
    quick = bool(getattr(args, "quick", False))
    count = 2 if quick else args.seeds
    seeds = cfg.evaluation_seeds(count)
    duration = float(cfg.data["quick_duration_s" if quick else "duration_s"])
    part_s = {
        "sweeps": float(cfg.data["sweep_run"]["duration_s"]),
        "retention": float(cfg.data["retention"]["duration_s"]),
    }
    if args.duration is not None:
        duration = float(args.duration)
        part_s = dict.fromkeys(part_s, duration)
    elif quick:
        part_s = {part: min(s, duration) for part, s in part_s.items()}
    sweeps = list(cfg.data.get("sweeps", {}))
    ablations = list(cfg.ablations)
    plan = {
        "evaluation_seeds": seeds,
        "duration_s": duration,
        "sweep_duration_s": part_s["sweeps"],
        "retention_duration_s": part_s["retention"],
        "sweeps": sweeps,
        "retention_seeds": min(int(cfg.data["retention"]["seeds"]), len(seeds)),
        "ablation_seeds": min(int(cfg.data["ablation_run"]["seeds"]), len(seeds)),
        "ablations": ablations,
    }
    if quick:
        plan["sweeps"] = sweeps[:1]
        plan["sweep_values"] = QUICK_SWEEP_VALUES
        plan["ablations"] = ablations[:1]
        plan["retention_seeds"] = 1
    return plan


def protocol(cfg: StudyConfig, plan, parts: list[str]) -> dict[str, Any]:
    return {
        "parts": parts,
        "tuning": {
            "sampler": "optuna TPE (seeded)",
            "trials_per_controller": int(cfg.data["tuning"]["trials"]),
            "objective": "mean RMS position error on the tuning seeds",
            "seeds": cfg.tuning_seeds,
            "settings_file": str(cfg.settings_path),
            "settings": {name: cfg.tuned(name)[1] for name in ROLES},
        },
        "evaluation": {
            "seeds": plan["evaluation_seeds"],
            "duration_s": plan["duration_s"],
            "skip_s": cfg.skip_s,
            "error_cap_m": cfg.cap_m,
            "paired": "controller minus DMRAC of its configuration, per seed; bootstrap "
            f"95 % CI of the mean ({st.BOOTSTRAP} resamples), Wilcoxon signed-rank p",
        },
        "sweeps": {
            "failure": f"RMS > {cfg.failure_rms_m} m or a failsafe",
            **cfg.data["sweep_run"],
            "duration_s": plan["sweep_duration_s"],
        },
        "retention": {
            "learners": list(LEARNERS),
            "seeds": plan["evaluation_seeds"][: plan["retention_seeds"]],
            "duration_s": plan["retention_duration_s"],
        },
        "ablations": {
            "base": ABLATION_BASE,
            "seeds": plan["evaluation_seeds"][: plan["ablation_seeds"]],
            "names": plan["ablations"],
        },
    }


def _per_run(results) -> list[dict[str, Any]]:
    rows = []
    for spec, result in results:
        base = {
            "controller": spec.controller,
            "part": spec.variant,
            "seed": spec.seed,
            "tags": spec.tags,
            "run_dir": str(spec.run_dir),
        }
        if isinstance(result, RunFailure):
            rows.append({**base, "outcome": "error", "error": str(result)})
        else:
            info = asdict(result)
            info["run_dir"] = str(result.run_dir)
            info["deterministic"] = result.deterministic
            rows.append({**base, **info})
    return rows


def _num(value, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _controllers_md(table: dict) -> list[str]:
    lines = [
        "| controller | RMS pos. error [m] | max pos. error [m] | RMS att. error [rad] "
        "| time > 0.5 m [s] | RMS command | diverged | settings |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in table.items():
        cells = []
        for m in STUDY_METRICS:
            mean, ci = row[m]["mean"], row[m]["ci95"]
            cells.append(
                "-" if mean is None else _num(mean) + ("" if ci is None else f" ± {_num(ci)}")
            )
        diverged = len(row.get("diverged_seeds", []))
        lines.append(
            f"| `{name}` | " + " | ".join(cells) + f" | {diverged} | {row.get('settings', '')} |"
        )
    return lines


def _paired_md(paired: dict) -> list[str]:
    lines = [
        "| controller - reference | mean diff. RMS [m] | 95 % CI (bootstrap) | relative to "
        "the reference | Wilcoxon p | n |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in paired.items():
        cell = row["rms_position_error_m"]
        ci = cell["ci95"]
        ci_text = "-" if ci is None else f"[{_num(ci[0])}, {_num(ci[1])}]"
        rel = cell["rel_diff"]
        rel_text = "-" if rel is None else f"{100 * rel:+.0f} %"
        p = cell["p"]
        lines.append(
            f"| `{name}` - `{row.get('reference', '')}` | {_num(cell['mean_diff'])} | {ci_text} "
            f"| {rel_text} | {'-' if p is None else f'{p:.2g}'} | {cell['n']} |"
        )
    return lines


def results_markdown(summary: dict) -> str:
    """The study's tables (docs/results.md quotes them)."""
    md = [f"{summary['runs']} runs in {summary['wall_s']:.0f} s wall on {summary['engine']}", ""]
    if "controllers" in summary:
        md += [f"### Evaluation on `{summary['scenario']}`", ""]
        md += _controllers_md(summary["controllers"]) + [""]
        md += ["Paired (seed by seed) against DMRAC of the same configuration:", ""]
        md += _paired_md(summary["paired"]) + [""]
    if "attitude" in summary:
        att = summary["attitude"]
        md += [f"### Attitude configuration on `{att['scenario']}`", ""]
        md += _controllers_md(att["controllers"]) + [""] + _paired_md(att["paired"]) + [""]
    for sweep, data in summary.get("sweeps", {}).items():
        md += [f"### Sweep `{sweep}` ({data['key']})", ""]
        head = "| controller | " + " | ".join(f"{v:g}" for v in data["values"]) + " | fails at |"
        md += [head, "|---|" + "---|" * (len(data["values"]) + 1)]
        for name, row in data["controllers"].items():
            cells = [
                _num(v, 2) + (" x" if bad else "")
                for v, bad in zip(row["rms_position_error_m"], row["failed"], strict=True)
            ]
            fails = row["failure_value"]
            md.append(
                f"| `{name}` | "
                + " | ".join(cells)
                + f" | {'-' if fails is None else f'{fails:g}'} |"
            )
        md.append("")
    for traj, data in summary.get("retention", {}).items():
        md += [f"### Retention: `{traj}` (frozen learners, baselines)", ""]
        md += _controllers_md(data["controllers"]) + [""] + _paired_md(data["paired"]) + [""]
    if "ablations" in summary:
        md += ["### Ablations of `dmrac_position`", ""]
        rows = {k: v for k, v in summary["ablations"].items() if k != "reference"}
        table = {**summary["ablations"]["reference"], **rows}
        md += _controllers_md(table) + [""]
        md += _paired_md(
            {k: {**v["paired"], "reference": "dmrac_position"} for k, v in rows.items()}
        )
        md.append("")
    return "\n".join(md) + "\n"
