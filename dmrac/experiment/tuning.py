"""``dmrac experiment tune``: the same Optuna TPE budget for every controller.

For each role with a search space (``study.toml``'s ``search.NAME``; an ablation
``dmrac_position:ABLATION`` searches dmrac_position's) a seeded TPE study proposes
``trials`` settings; a trial flies the role on every tuning seed (never an evaluation
seed) and scores the mean RMS position error (a diverged run counts with the cap). The
trials are asked in rounds, one per role at a time, so all roles' runs of a round go to
the executor together and every worker stays busy. Written to ``--out``: ``trials.json``
(every trial: parameters, per-seed RMS, objective, wall time) and ``settings.toml`` (each
role's best trial as companion-config overrides, what ``dmrac experiment study`` reads with
``--settings``; ``--write-settings`` also replaces the package's default file).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import tomli_w

from dmrac.errors import UserError
from dmrac.experiment import statistics as st
from dmrac.experiment.engine import RunFailure
from dmrac.experiment.evaluate import run_cost
from dmrac.experiment.study import ABLATION_SEP, StudyConfig, settings_from_params

#: TPE's random start: a third of the budget, at least 3 trials
MIN_STARTUP_TRIALS = 3


def _space(cfg: StudyConfig, name: str) -> dict[str, dict]:
    base = name.split(ABLATION_SEP, 1)[0]
    return cfg.search.get(name) or cfg.search.get(base) or {}


def _suggest(trial, name: str, spec: dict) -> float:
    low, high = float(spec["low"]), float(spec["high"])
    if spec.get("int"):
        return float(trial.suggest_int(name, int(low), int(high)))
    return trial.suggest_float(name, low, high, log=bool(spec.get("log")))


def tune(
    cfg: StudyConfig,
    names: list[str],
    trials: int,
    duration_s: float,
    executor,
    out: Path,
    console,
    seed: int = 0,
) -> dict[str, Any]:
    import optuna

    from dmrac.experiment.engine import ProgressLine

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    names = [n for n in names if _space(cfg, n)]
    if not names:
        raise UserError("nothing to tune: none of the controllers has a search space")
    startup = max(MIN_STARTUP_TRIALS, trials // 3)
    studies = {
        name: optuna.create_study(
            direction="minimize",
            sampler=optuna.samplers.TPESampler(seed=seed + i, n_startup_trials=startup),
        )
        for i, name in enumerate(names)
    }
    seeds = cfg.tuning_seeds
    history: dict[str, list[dict[str, Any]]] = {name: [] for name in names}
    wall0 = time.perf_counter()
    with ProgressLine(console, trials * len(names) * len(seeds), "tuning runs") as line:
        for index in range(trials):
            asked, specs = {}, []
            for name, study in studies.items():
                trial = study.ask()
                space = _space(cfg, name)
                params = {p: _suggest(trial, p, spec) for p, spec in space.items()}
                settings = settings_from_params(space, params)
                asked[name] = (trial, params, settings)
                for s in seeds:
                    specs.append(
                        cfg.spec(
                            out,
                            name,
                            s,
                            duration_s,
                            part="tuning",
                            folder=f"trial{index}",
                            params=settings,
                            keep_record=False,
                        )
                    )
            specs.sort(key=lambda s: -run_cost(s))
            t0 = time.perf_counter()
            results = executor.run(
                specs,
                lambda spec, r, i=index: line.done(
                    f"trial {i}/{spec.controller}/seed{spec.seed}", r
                ),
            )
            round_wall = time.perf_counter() - t0
            for name, (trial, params, settings) in asked.items():
                per_seed = {}
                for spec, result in results:
                    if spec.controller != name:
                        continue
                    if isinstance(result, RunFailure):
                        value = cfg.cap_m
                    else:
                        rms = result.metrics.get("rms_position_error_m", math.nan)
                        value, _ = st.capped(rms, result.flew_trajectory, cfg.cap_m)
                    per_seed[spec.seed] = value
                objective = sum(per_seed.values()) / len(per_seed)
                studies[name].tell(trial, objective)
                history[name].append(
                    {
                        "trial": index,
                        "params": params,
                        "settings": settings,
                        "per_seed_rms_m": [per_seed[s] for s in seeds],
                        "objective": objective,
                        "round_wall_s": round_wall,
                    }
                )
    wall = time.perf_counter() - wall0
    best = {name: min(history[name], key=lambda h: h["objective"]) for name in names}
    meta = {
        "trials_per_controller": trials,
        "seeds": seeds,
        "duration_s": duration_s,
        "sampler": f"optuna TPESampler(seed={seed} + role index, n_startup_trials={startup})",
        "engine": executor.describe(),
        "wall_s": wall,
        "wall_s_per_trial_round": wall / trials,
        "best_objective": {name: b["objective"] for name, b in best.items()},
    }
    result = {"meta": meta, "trials": history}
    (out / "trials.json").write_text(json.dumps(result, indent=1) + "\n")
    settings = {"meta": _toml_safe(meta)}
    settings.update({name: b["settings"] for name, b in best.items()})
    (out / "settings.toml").write_text(
        "# written by `dmrac experiment tune`: each controller's best trial (trials.json)\n"
        + tomli_w.dumps(settings)
    )
    return result


def _toml_safe(value):
    if isinstance(value, dict):
        return {k: _toml_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_toml_safe(v) for v in value]
    return value
