"""`dmrac experiment study --quick` and `dmrac experiment tune`: every part of the fair
study as real closed loops (plant + companion over UDP on loopback, lockstep), small."""

from __future__ import annotations

import json
import math
import tomllib

import pytest

from dmrac.cli import main
from dmrac.experiment import study
from dmrac.metrics import STUDY_METRICS

#: one xdist worker runs this module, so its module-scoped fixture is set up once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group(__name__)]
QUICK_S = "4"  # fly-phase seconds of a quick run here (2 training rounds in it)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    rc = main(["experiment", "study", "--quick", "--duration", QUICK_S, "--out", str(out)])
    return rc, out, json.loads((out / "summary.json").read_text())


@pytest.mark.timeout(900)
def test_the_quick_study_has_the_issue_layout(quick):
    rc, out, summary = quick
    assert rc == 0, summary["failed_runs"]
    for key in (
        "protocol",
        "scenario",
        "seeds",
        "controllers",
        "paired",
        "sweeps",
        "retention",
        "ablations",
        "engine",
        "wall_s",
    ):
        assert key in summary, key
    seeds = summary["seeds"]
    assert seeds["evaluation"] == [100, 101]
    assert not set(seeds["tuning"]) & set(seeds["evaluation"])  # held out
    assert set(summary["controllers"]) == set(study.ROLES)
    for name, row in summary["controllers"].items():
        for metric in STUDY_METRICS:
            assert set(row[metric]) == {"mean", "ci95", "per_seed"}
            assert len(row[metric]["per_seed"]) == 2
        assert math.isfinite(row["rms_position_error_m"]["mean"]), name
    # every controller against the DMRAC of its configuration, seed by seed
    assert set(summary["paired"]) == set(study.ROLES) - {"dmrac", "dmrac_position"}
    cell = summary["paired"]["gpmrac_position"]["rms_position_error_m"]
    assert set(cell) == {"mean_diff", "ci95", "p", "rel_diff", "n"} and cell["n"] == 2
    assert summary["paired"]["autopilot_position"]["reference"] == "dmrac_position"
    attitude = summary["attitude"]
    assert attitude["scenario"] == "paper_attitude"
    assert set(attitude["controllers"]) == set(study.ATTITUDE_ROLES)
    wind = summary["sweeps"]["wind"]
    assert wind["values"] == [0.0, 2.0]
    assert set(wind["controllers"]) == set(study.ROLES)
    assert all("failure_value" in row for row in wind["controllers"].values())
    assert set(summary["retention"]) == {"circle", "high_figure8", "south_wind"}
    frozen = summary["retention"]["circle"]["controllers"]
    for learner in study.LEARNERS:
        assert f"{learner}_frozen" in frozen and f"{learner}_position_frozen" in frozen
    assert "early_stopping" in summary["ablations"]
    assert summary["engine"]["name"] == "local"
    # the plant waited for every ack and every round came on time: runs repeat
    assert summary["nondeterministic_runs"] == []
    assert (out / "figures" / "sweep_wind.png").stat().st_size > 1000
    assert (out / "figures" / "forest_paired.png").stat().st_size > 1000


@pytest.mark.timeout(900)
def test_the_autopilot_tracks_and_the_learners_learn(quick):
    _, out, summary = quick
    rows = summary["controllers"]
    assert rows["autopilot_position"]["diverged_seeds"] == []
    assert math.isnan(rows["autopilot_position"]["rms_command"]["mean"] or math.nan)
    runs = json.loads((out / "runs.json").read_text())
    trained = [r for r in runs if r["part"] == "evaluation" and r["controller"] == "dmrac_position"]
    assert all(r["learning"]["rounds_published"] > 0 for r in trained)
    frozen = [r for r in runs if r["part"] == "retention" and r["tags"]["frozen"]]
    assert frozen and all(r["flew_trajectory"] for r in frozen)


@pytest.mark.timeout(600)
def test_tune_writes_the_trials_and_settings_the_study_reads(tmp_path):
    out = tmp_path / "tune"
    argv = ["experiment", "tune", "--trials", "2", "--controllers", "pid_position,mrac"]
    assert main([*argv, "--duration", "4", "--out", str(out)]) == 0
    trials = json.loads((out / "trials.json").read_text())
    assert trials["meta"]["seeds"] == [0, 1, 2, 3, 4]  # the tuning seeds only
    for name in ("pid_position", "mrac"):
        history = trials["trials"][name]
        assert len(history) == 2  # the same budget for each
        assert all(len(h["per_seed_rms_m"]) == 5 for h in history)
    settings = tomllib.loads((out / "settings.toml").read_text())
    best = min(trials["trials"]["pid_position"], key=lambda h: h["objective"])
    assert settings["pid_position"]["outer_loop"]["k_i"] == best["params"]["k_i"]
    upper = settings["mrac"]["adaptive"]["rbf"]["upper"]
    assert settings["mrac"]["adaptive"]["rbf"]["lower"] == [-v for v in upper]
    cfg = study.load(settings=out / "settings.toml")
    run = cfg.companion_dict("pid_position", 30.0, 100)
    assert run["outer_loop"]["k_i"] == best["params"]["k_i"]
    assert cfg.tuned("pid_position")[1] == "tuned"
    assert cfg.tuned("gpmrac_position")[1] == "untuned (no settings)"
    assert not list((out / "runs").rglob("truth.npz"))  # trials keep no records
