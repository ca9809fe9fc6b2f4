"""`dmrac experiment robustness` (dmrac/experiment/robustness.py): the executor's follow-up
runs, a ramp's bookkeeping (next level, stop, margin), the config and options refused, and
the quick ramps end to end as real lockstep flights (plant + companion over UDP)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from dmrac.cli import main
from dmrac.errors import ConfigError, UserError
from dmrac.experiment import study
from dmrac.experiment.engine import RunFailure, make_executor
from dmrac.experiment.flight import FlightResult
from dmrac.experiment.robustness import IMPAIRMENTS, Ramps, failure, load_plan, passed

LIMIT_M = 1.0


@dataclass(frozen=True)
class Step:
    """A stand-in spec: link ``index`` of a chain ``chain`` of ``length`` links."""

    chain: str
    index: int
    length: int


def step(spec: Step) -> str:
    return f"{spec.chain}{spec.index}"


def test_follow_up_runs_start_when_their_run_is_done_and_come_back_like_the_others():
    started: list[str] = []

    def follow_up(spec: Step, outcome) -> list[Step]:
        assert outcome == step(spec)  # called with the run's own result
        if spec.index + 1 == spec.length:
            return []
        nxt = Step(spec.chain, spec.index + 1, spec.length)
        started.append(step(nxt))
        return [nxt]

    executor = make_executor("local", 2)
    try:
        results = executor.run([Step("a", 0, 3), Step("b", 0, 2)], fn=step, follow_up=follow_up)
    finally:
        executor.close()
    done = [outcome for _, outcome in results]
    assert sorted(done) == ["a0", "a1", "a2", "b0", "b1"]
    # every follow-up ran, each chain in order (a1 and b1 run at once: either may end first)
    assert sorted(started) == sorted(s for s in done if not s.endswith("0"))
    for chain in "ab":
        mine = [s for s in done if s.startswith(chain)]
        assert mine == sorted(mine)
        assert [s for s in started if s.startswith(chain)] == mine[1:]


def _args(**over) -> argparse.Namespace:
    base = {
        "quick": False,
        "controllers": None,
        "impairments": None,
        "seeds": None,
        "duration": None,
    }
    return argparse.Namespace(**{**base, **over})


def _result(seed: int, rms: float, outcome: str = "completed", flew: bool = True):
    return FlightResult(
        controller="baseline",
        variant="robustness",
        seed=seed,
        run_dir=Path("unused"),
        outcome=outcome,
        flew_trajectory=flew,
        wall_s=1.0,
        metrics={"rms_position_error_m": rms},
        error=None if outcome == "completed" else "SessionError: session step 'land': no touchdown",
    )


def test_a_ramp_flies_its_next_level_once_every_seed_passed_and_stops_at_a_failure(tmp_path):
    cfg = study.load()
    plan = load_plan(_args(seeds=2, controllers="baseline", impairments="delay"), cfg)
    assert plan.seeds == (100, 101)  # the study's held-out evaluation seeds
    ramps = Ramps(cfg, plan, tmp_path)
    levels = plan.ramps["delay"]
    first = ramps.first_specs()
    assert [(s.seed, s.tags["level"]) for s in first] == [(100, levels[0]), (101, levels[0])]
    assert first[0].plant_overrides["impairment"] == {"delay_ms": levels[0]}
    assert first[0].plant_overrides["telemetry"]["attitude_quaternion"] == 20.0  # plan.plant
    assert ramps.record(first[0], _result(100, 0.2)) == ([], 0)  # seed 101 still flying
    nxt, dropped = ramps.record(first[1], _result(101, 0.3))
    assert dropped == 0 and [s.tags["level"] for s in nxt] == [levels[1], levels[1]]
    assert nxt[0].run_dir.parts[-4:] == ("delay", f"{levels[1]:g}", "seed100", "baseline")
    assert ramps.record(nxt[0], _result(100, 0.4)) == ([], 0)
    # one seed fails: the level fails, the ramp stops, its other levels are never flown
    nxt2, dropped = ramps.record(nxt[1], _result(101, 0.5, outcome="error"))
    assert nxt2 == [] and dropped == (len(levels) - 2) * 2
    row = ramps.summary()["baseline"]["delay"]
    assert row["margin"] == levels[0] and row["failed_at"] == levels[1]
    assert row["failure"] == (
        "seed 101: error after the fly phase (session step 'land': no touchdown)"
    )
    assert [e["passed"] for e in row["levels"]] == [True, False]
    assert row["levels"][0]["rms_m"] == pytest.approx(0.25)
    assert row["levels"][1]["per_seed"] == [0.4, 0.5]


def test_what_passes_and_why_a_run_failed():
    assert passed(_result(0, LIMIT_M), LIMIT_M)
    assert not passed(_result(0, 1.01), LIMIT_M)
    assert failure(_result(0, 1.01)) == "RMS 1.01 m"
    assert not passed(_result(0, float("nan")), LIMIT_M)
    assert not passed(_result(0, 0.2, outcome="taken_over", flew=False), LIMIT_M)
    gone = RunFailure("LinkError: no heartbeat", 2)
    assert not passed(gone, LIMIT_M)
    assert failure(gone) == "run failed (no heartbeat)"


def test_bad_ramps_and_options_are_refused_by_name(tmp_path, capsys):
    cfg = study.load()
    default = Path("dmrac/experiment/robustness.toml").read_text()
    with pytest.raises(UserError, match="--impairments: unknown \\['rain'\\]"):
        load_plan(_args(impairments="delay,rain"), cfg)
    with pytest.raises(UserError, match="unknown controller 'lqr'"):
        load_plan(_args(controllers="baseline,lqr"), cfg)
    cases = {
        "ramps.delay": default.replace("delay = [0.0, 50.0,", "delay = [0.0, 0.0,"),
        "ramps.gust": default.replace("[ramps]\n", "[ramps]\ngust = [1.0]\n"),
        "ramps.loss": default.replace("loss = [0.0, 0.1,", "loss = [-0.1, 0.1,"),
        "duration_s": default.replace("duration_s = 24.0", "duration_s = 0.0"),
        "seeds": default.replace("seeds = 2", "seeds = 0"),
        # the plant's own bound (40 m/s), refused before any run starts
        "ramps.wind level 45": default.replace("36.0, 40.0]", "36.0, 45.0]"),
        "plant": default.replace("noise = {", "noise = { gust = 1.0,"),
    }
    for key, text in cases.items():
        path = tmp_path / f"{key}.toml"
        path.write_text(text)
        with pytest.raises(ConfigError, match=f"config {key}"):
            load_plan(_args(), cfg, path)
    assert main(["experiment", "study", "--impairments", "delay"]) == 2
    assert "only the robustness study ramps impairments" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_quick_ramps_find_each_controllers_failure(tmp_path):
    out = tmp_path / "robustness"
    assert main(["experiment", "robustness", "--quick", "--jobs", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    plan = load_plan(_args(quick=True), study.load())
    assert set(summary["ramps"]) == set(IMPAIRMENTS) == set(plan.ramps)
    assert list(summary["controllers"]) == list(plan.controllers)
    assert summary["protocol"]["seeds"] == [100]
    assert summary["failed_runs"] == []
    for name, row in summary["controllers"].items():
        for imp, entry in row.items():
            levels = plan.ramps[imp]
            # the quick ramps: the unimpaired flight passes, the top level fails
            assert entry["margin"] == levels[0], (name, imp, entry)
            assert entry["failed_at"] == levels[-1], (name, imp, entry)
            assert entry["failure"].startswith("seed 100: "), entry
            assert [e["level"] for e in entry["levels"]] == list(levels)
            assert entry["levels"][0]["rms_m"] < LIMIT_M
    runs = json.loads((out / "runs.json").read_text())
    assert len(runs) == summary["runs"] == plan_runs(plan)
    for run in runs:
        assert (Path(run["run_dir"]) / "summary.json").exists(), run  # a real flight's record
    md = (out / "results.md").read_text()
    assert "| `baseline` |" in md and "fails at 0.95" in md
    assert (out / "robustness.png").stat().st_size > 0


def plan_runs(plan) -> int:
    return len(plan.controllers) * sum(len(v) for v in plan.ramps.values()) * len(plan.seeds)
