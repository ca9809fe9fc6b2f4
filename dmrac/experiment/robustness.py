"""``dmrac experiment robustness``: how much delay, loss and wind each controller flies through.

For each controller and each impairment (:data:`IMPAIRMENTS`) the levels of its ramp
(``robustness.toml``) are flown in order, each level on every seed, each run a real closed
loop of the fair study's (:meth:`dmrac.experiment.study.StudyConfig.spec`: its settings,
trajectory and evaluation seeds; lockstep plant, the study's executor), with the plant's
link impairment or wind set to the level. A run passes when its flight completed and its
RMS position error against the plant's TRUTH is at most the study's ``failure_rms_m``; a
level passes when every seed's run does. A ramp starts its next level when its level has
passed (the executor's ``follow_up``) and stops at the first that does not: its margin is
the last level passed, ``failed_at`` the first failed (None: it flew the whole ramp).

The run directory: ``runs/robustness/IMPAIRMENT/LEVEL/seedS/CONTROLLER/`` (every run's
record), ``runs.json`` (each run), ``summary.json``::

    {protocol, ramps: {IMPAIRMENT: {key, unit, levels}},
     controllers: {NAME: {IMPAIRMENT: {margin, failed_at, failure,
                                      levels: [{level, rms_m, per_seed, passed}]}}},
     engine, wall_s, runs, failed_runs}

``results.md`` (the margins table and each ramp's RMS per level) and ``robustness.png``
(RMS against level, one panel per impairment).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from dmrac.configtools import fail, integer, merge, number, read_toml, table
from dmrac.errors import ConfigError, UserError
from dmrac.experiment.engine import ProgressLine, RunFailure
from dmrac.experiment.evaluate import run_cost
from dmrac.experiment.flight import FlightSpec
from dmrac.experiment.study import StudyConfig, role_of

DEFAULT_CONFIG = Path(__file__).with_name("robustness.toml")
PART = "robustness"
#: where a run that has no finite RMS is drawn, relative to the failure bound
_PLOT_CEILING = 3.0
#: a failure's error message in the table, at most this long
_BRIEF_CHARS = 90


@dataclass(frozen=True)
class Impairment:
    """One ramped impairment: the plant config key a level sets, its unit, what it is."""

    key: str
    unit: str
    what: str

    def plant(self, level: float) -> dict[str, Any]:
        section, name = self.key.split(".")
        return {section: {name: level}}

    def label(self, level: float) -> str:
        return f"{level:g}" + (f" {self.unit}" if self.unit else "")


IMPAIRMENTS: dict[str, Impairment] = {
    "delay": Impairment("impairment.delay_ms", "ms", "one-way delay, both directions"),
    "loss": Impairment("impairment.loss", "", "datagram loss rate, each direction"),
    "wind": Impairment("wind.mean_speed_m_s", "m/s", "mean wind at 10 m"),
}


@dataclass(frozen=True)
class Plan:
    """What one invocation flies (the config's, ``--quick``'s, or the options')."""

    scenario: str
    plant: dict[str, Any]
    controllers: tuple[str, ...]
    duration_s: float
    seeds: tuple[int, ...]
    ramps: dict[str, tuple[float, ...]]


def _ramps(key: str, data: Any) -> dict[str, tuple[float, ...]]:
    out = {}
    for name, levels in table(key, data, IMPAIRMENTS, what="impairment").items():
        if not isinstance(levels, list) or not levels:
            raise fail(f"{key}.{name}", "a list of levels", levels)
        values = tuple(number(f"{key}.{name}", v, nonneg=True) for v in levels)
        if any(b <= a for a, b in zip(values, values[1:], strict=False)):
            raise fail(f"{key}.{name}", "increasing levels", list(values))
        out[name] = values
    return out


def _controllers(key: str, names: Any) -> tuple[str, ...]:
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise fail(key, "a list of controller names", names)
    for name in names:
        role_of(name)  # an unknown one is refused, naming the known
    return tuple(names)


def _check_plant(scenario: str, plant: dict[str, Any], ramps) -> None:
    """Every level's plant config builds (refused here, not in every worker)."""
    from dmrac.plant_sitl import load_scenario

    try:
        load_scenario(scenario, overrides=plant)
    except ConfigError as exc:
        raise ConfigError(f"config plant (over scenario {scenario!r}): {exc}") from None
    for name, levels in ramps.items():
        for level in levels:
            try:
                load_scenario(scenario, overrides=merge(plant, IMPAIRMENTS[name].plant(level)))
            except ConfigError as exc:
                raise ConfigError(f"config ramps.{name} level {level:g}: {exc}") from None


def load_plan(args, study: StudyConfig, path: Path | None = None) -> Plan:
    """``robustness.toml`` (or ``path``), its ``quick`` table with ``--quick``, then the
    options: ``--controllers``, ``--impairments``, ``--seeds``, ``--duration``."""
    data = read_toml(DEFAULT_CONFIG if path is None else path)
    top = ("scenario", "controllers", "duration_s", "seeds", "plant", "ramps", "quick")
    table("robustness", data, top, top=True)
    missing = [k for k in top if k not in data]
    if missing:
        raise fail("robustness", f"the keys {missing}", sorted(data))
    if not isinstance(data["plant"], dict):
        raise fail("plant", "a table of plant config sections", data["plant"])
    plant = dict(data["plant"])
    quick = table("quick", data["quick"], ("controllers", "duration_s", "seeds", "ramps"))
    use = {**data, **quick} if args.quick else data
    section = "quick." if args.quick else ""
    controllers = _controllers(f"{section}controllers", use["controllers"])
    ramps = _ramps(f"{section}ramps", use["ramps"])
    duration = number(f"{section}duration_s", use["duration_s"], positive=True)
    count = integer(f"{section}seeds", use["seeds"], lo=1)
    if args.controllers is not None:
        controllers = _controllers("--controllers", args.controllers.split(","))
    if getattr(args, "impairments", None) is not None:
        wanted = args.impairments.split(",")
        unknown = [w for w in wanted if w not in ramps]
        if unknown:
            raise UserError(f"--impairments: unknown {unknown}; known: {', '.join(ramps)}")
        ramps = {k: v for k, v in ramps.items() if k in wanted}
    if args.seeds is not None:
        count = args.seeds
    if args.duration is not None:
        duration = number("--duration", args.duration, positive=True)
    scenario = str(data["scenario"])
    _check_plant(scenario, plant, ramps)
    return Plan(
        scenario=scenario,
        plant=plant,
        controllers=controllers,
        duration_s=duration,
        seeds=tuple(study.evaluation_seeds(count)),
        ramps=ramps,
    )


def passed(outcome, failure_rms_m: float) -> bool:
    """The flight completed, its fly phase ran to its end, and it tracked within the bound."""
    if isinstance(outcome, RunFailure) or not outcome.flew_trajectory:
        return False
    rms = outcome.metrics.get("rms_position_error_m", math.nan)
    return outcome.outcome == "completed" and math.isfinite(rms) and rms <= failure_rms_m


def _brief(error: str | None) -> str:
    """An error's message without its type, cut to :data:`_BRIEF_CHARS` (runs.json keeps
    it whole)."""
    if not error:
        return ""
    head, sep, rest = error.partition(": ")
    text = rest if sep and " " not in head else error  # "SessionError: ..." -> "..."
    if len(text) > _BRIEF_CHARS:
        text = text[:_BRIEF_CHARS].rsplit(" ", 1)[0] + " ..."
    return f" ({text})"


def failure(outcome) -> str:
    """Why a run that did not pass failed, in a few words."""
    if isinstance(outcome, RunFailure):
        return f"run failed{_brief(outcome.error)}"
    if not outcome.flew_trajectory:
        return f"{outcome.outcome} in the fly phase or before{_brief(outcome.error)}"
    if outcome.outcome != "completed":
        return f"{outcome.outcome} after the fly phase{_brief(outcome.error)}"
    return f"RMS {outcome.metrics['rms_position_error_m']:.2f} m"


def _rms(outcome) -> float:
    if isinstance(outcome, RunFailure):
        return math.nan
    return float(outcome.metrics.get("rms_position_error_m", math.nan))


@dataclass
class Ramp:
    """One controller's ramp of one impairment: the level flown now and what each gave."""

    controller: str
    impairment: str
    levels: tuple[float, ...]
    seeds: tuple[int, ...]
    index: int = 0
    #: level index -> seed -> the run's result (or its RunFailure)
    outcomes: dict[int, dict[int, Any]] = field(default_factory=dict)


class Ramps:
    """Every ramp of a plan, its specs, and what to fly after each run."""

    def __init__(self, study: StudyConfig, plan: Plan, out: Path) -> None:
        self.study, self.plan, self.out = study, plan, out
        self.limit_m = study.failure_rms_m
        self.ramps = {
            (name, imp): Ramp(name, imp, levels, plan.seeds)
            for name in plan.controllers
            for imp, levels in plan.ramps.items()
        }

    @property
    def most_runs(self) -> int:
        return sum(len(r.levels) * len(r.seeds) for r in self.ramps.values())

    def first_specs(self) -> list[FlightSpec]:
        specs = [spec for ramp in self.ramps.values() for spec in self._level_specs(ramp)]
        return sorted(specs, key=lambda s: -run_cost(s))  # longest first, as the study

    def _level_specs(self, ramp: Ramp) -> list[FlightSpec]:
        level = ramp.levels[ramp.index]
        imp = IMPAIRMENTS[ramp.impairment]
        return [
            self.study.spec(
                self.out,
                ramp.controller,
                seed,
                self.plan.duration_s,
                scenario=self.plan.scenario,
                part=PART,
                folder=f"{ramp.impairment}/{level:g}",
                plant=merge(self.plan.plant, imp.plant(level)),
                tags={"impairment": ramp.impairment, "level": level, "index": ramp.index},
            )
            for seed in ramp.seeds
        ]

    def record(self, spec: FlightSpec, outcome) -> tuple[list[FlightSpec], int]:
        """Take a run's outcome: (the ramp's next level's specs once this level is in and
        passed, the runs of the ramp that will not be flown once it stops)."""
        ramp = self.ramps[(spec.controller, spec.tags["impairment"])]
        index = spec.tags["index"]
        got = ramp.outcomes.setdefault(index, {})
        got[spec.seed] = outcome
        if len(got) < len(ramp.seeds):
            return [], 0
        if not all(passed(o, self.limit_m) for o in got.values()):
            return [], (len(ramp.levels) - index - 1) * len(ramp.seeds)
        if index + 1 == len(ramp.levels):
            return [], 0
        ramp.index = index + 1
        return self._level_specs(ramp), 0

    def summary(self) -> dict[str, dict[str, dict[str, Any]]]:
        """Per controller and impairment: margin, failed_at, failure and each level's RMS."""
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for ramp in self.ramps.values():
            margin = failed_at = why = None
            levels = []
            for index in sorted(ramp.outcomes):  # passed, passed, ..., the one that failed
                runs = [ramp.outcomes[index][s] for s in ramp.seeds]
                per_seed = [_rms(o) for o in runs]
                finite = [v for v in per_seed if math.isfinite(v)]
                ok = all(passed(o, self.limit_m) for o in runs)
                levels.append(
                    {
                        "level": ramp.levels[index],
                        "rms_m": sum(finite) / len(finite) if finite else None,
                        "per_seed": [v if math.isfinite(v) else None for v in per_seed],
                        "passed": ok,
                    }
                )
                if ok:
                    margin = ramp.levels[index]
                else:
                    failed_at = ramp.levels[index]
                    why = "; ".join(
                        f"seed {s}: {failure(o)}"
                        for s, o in zip(ramp.seeds, runs, strict=True)
                        if not passed(o, self.limit_m)
                    )
            out.setdefault(ramp.controller, {})[ramp.impairment] = {
                "margin": margin,
                "failed_at": failed_at,
                "failure": why,
                "levels": levels,
            }
        return out


# -- the report ---------------------------------------------------------------------------


def _cell(entry: dict[str, Any], imp: Impairment) -> str:
    margin = "none" if entry["margin"] is None else imp.label(entry["margin"])
    if entry["failed_at"] is None:
        top = entry["levels"][-1]["level"] if entry["levels"] else None
        return f"**{margin}** (flew the whole ramp, to {imp.label(top)})"
    return f"**{margin}** (fails at {imp.label(entry['failed_at'])}: {entry['failure']})"


def results_markdown(summary: dict[str, Any]) -> str:
    """The margins table and each ramp's mean RMS per level (docs/results.md quotes them)."""
    proto = summary["protocol"]
    ramps = summary["ramps"]
    names = list(ramps)
    md = [
        f"{summary['runs']} runs in {summary['wall_s']:.0f} s wall on {summary['engine']}; "
        f"scenario `{proto['scenario']}` with {json.dumps(proto['plant'])}, "
        f"{proto['duration_s']:g} s fly phase ({proto['trajectory']}), seeds "
        f"{proto['seeds']}; {proto['failure']}.",
        "",
        "Each cell: the last level passed (the first failed, and why).",
        "",
        "| controller | " + " | ".join(f"{n}: {IMPAIRMENTS[n].what}" for n in names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for controller, row in summary["controllers"].items():
        cells = [_cell(row[n], IMPAIRMENTS[n]) for n in names]
        md.append(f"| `{controller}` | " + " | ".join(cells) + " |")
    md.append("")
    for name in names:
        imp, levels = IMPAIRMENTS[name], ramps[name]["levels"]
        md += [f"### RMS position error [m] against {imp.what} [{imp.unit or 'rate'}]", ""]
        md.append("| controller | " + " | ".join(f"{v:g}" for v in levels) + " |")
        md.append("|---|" + "---|" * len(levels))
        for controller, row in summary["controllers"].items():
            flown = {e["level"]: e for e in row[name]["levels"]}
            cells = []
            for v in levels:
                e = flown.get(v)
                if e is None:
                    cells.append("")
                else:
                    rms = "-" if e["rms_m"] is None else f"{e['rms_m']:.2f}"
                    cells.append(rms + ("" if e["passed"] else " x"))
            md.append(f"| `{controller}` | " + " | ".join(cells) + " |")
        md.append("")
    md.append("x: the level failed (RMS above the bound, or a flight that did not complete).")
    return "\n".join(md) + "\n"


def plot(summary: dict[str, Any], path: Path) -> None:
    """Mean RMS against level, one panel per impairment, a line per controller, a cross at
    the level that failed (at the panel's ceiling where no RMS came)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    limit = summary["protocol"]["failure_rms_m"]
    ceiling = _PLOT_CEILING * limit
    ramps = summary["ramps"]
    fig, axes = plt.subplots(1, len(ramps), figsize=(4.6 * len(ramps), 3.8), squeeze=False)
    for ax, (name, ramp) in zip(axes[0], ramps.items(), strict=True):
        imp = IMPAIRMENTS[name]
        for i, (controller, row) in enumerate(summary["controllers"].items()):
            entries = row[name]["levels"]
            xs = [e["level"] for e in entries]
            ys = [ceiling if e["rms_m"] is None else min(e["rms_m"], ceiling) for e in entries]
            style = "-" if controller.endswith("_position") else "--"
            (line,) = ax.plot(
                xs, ys, style, marker="o", ms=3, lw=1, color=plt.cm.tab10(i % 10), label=controller
            )
            bad = [(x, y) for x, y, e in zip(xs, ys, entries, strict=True) if not e["passed"]]
            if bad:
                ax.plot(*zip(*bad, strict=True), "x", ms=9, mew=2, color=line.get_color())
        ax.axhline(limit, color="k", ls=":", lw=0.8)
        ax.set_yscale("log")
        ax.set_ylim(0.05, ceiling * 1.2)
        ax.set_xlabel(f"{imp.what}" + (f" [{imp.unit}]" if imp.unit else ""))
        ax.set_ylabel("RMS position error [m] (x: fails)")
        ax.set_xticks(ramp["levels"])
        ax.tick_params(axis="x", labelrotation=60, labelsize=7)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _per_run(results) -> list[dict[str, Any]]:
    rows = []
    for spec, outcome in results:
        base = {
            "controller": spec.controller,
            "impairment": spec.tags["impairment"],
            "level": spec.tags["level"],
            "seed": spec.seed,
            "run_dir": str(spec.run_dir),
        }
        if isinstance(outcome, RunFailure):
            rows.append({**base, "outcome": "error", "error": str(outcome), "passed": False})
            continue
        info = asdict(outcome)
        info["run_dir"] = str(outcome.run_dir)
        info["deterministic"] = outcome.deterministic
        rows.append({**base, **info})
    return rows


def run_robustness(args, study: StudyConfig, plan: Plan, executor, console) -> int:
    """Fly ``plan``'s ramps on ``executor``; write the run directory ``args.out``. Exit
    status 1 when a run failed to run (an error, not a failed flight)."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ramps = Ramps(study, plan, out)
    wall0 = time.perf_counter()
    with ProgressLine(console, ramps.most_runs) as line:

        def on_done(spec, outcome) -> None:
            tag = f"{spec.tags['impairment']} {spec.tags['level']:g}/seed{spec.seed}"
            line.done(f"{tag}/{spec.controller}", outcome)

        def follow_up(spec, outcome) -> list[FlightSpec]:
            nxt, dropped = ramps.record(spec, outcome)
            line.drop(dropped)
            return nxt

        results = executor.run(ramps.first_specs(), on_done, follow_up=follow_up)
    wall = time.perf_counter() - wall0
    failed = [(s, r) for s, r in results if isinstance(r, RunFailure)]
    summary = {
        "protocol": {
            "scenario": plan.scenario,
            "plant": plan.plant,
            "trajectory": study.data["training"]["name"],
            "duration_s": plan.duration_s,
            "skip_s": min(study.skip_s, 0.5 * plan.duration_s),
            "seeds": list(plan.seeds),
            "failure_rms_m": study.failure_rms_m,
            "failure": f"a run fails with RMS > {study.failure_rms_m:g} m (TRUTH) or a flight "
            "that did not complete; a level fails if any seed does; a ramp stops there",
            "settings": {name: study.tuned(name)[1] for name in plan.controllers},
            "settings_file": str(study.settings_path),
        },
        "ramps": {
            name: {
                "key": IMPAIRMENTS[name].key,
                "unit": IMPAIRMENTS[name].unit,
                "levels": list(levels),
            }
            for name, levels in plan.ramps.items()
        },
        "controllers": ramps.summary(),
        "engine": executor.describe(),
        "wall_s": wall,
        "runs": len(results),
        "failed_runs": [
            {
                "controller": s.controller,
                "impairment": s.tags["impairment"],
                "level": s.tags["level"],
                "seed": s.seed,
                "error": str(r),
            }
            for s, r in failed
        ],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "runs.json").write_text(json.dumps(_per_run(results), indent=1, default=str) + "\n")
    md = results_markdown(summary)
    (out / "results.md").write_text(md)
    plot(summary, out / "robustness.png")
    console.print(md, markup=False, highlight=False, soft_wrap=True)
    console.print(f"run directory: {out}")
    return 1 if failed else 0
