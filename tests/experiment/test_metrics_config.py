"""The experiment's config, without flying (its metrics: tests/test_metrics.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from dmrac.companion.config import CompanionConfig
from dmrac.companion.inner_loop import FlightController
from dmrac.errors import ConfigError, UserError
from dmrac.experiment import config as ec


def test_the_study_config_builds_every_run():
    cfg = ec.load()
    specs = cfg.specs(Path("/tmp/x"), 2, 150.0, ["paper", "tuned"])
    assert len(specs) == 2 * 2 * len(ec.CONTROLLERS)
    by = {(s.variant, s.seed, s.controller): s for s in specs}
    for variant, trainer in cfg.frozen_from.items():
        frozen = by[(variant, 1, ec.FROZEN)]
        assert frozen.checkpoint_in == by[(variant, 1, trainer)].checkpoint_out
        assert frozen.companion["adaptive"]["frozen"] is True
        assert frozen.companion["trajectory"]["name"] == "circle"
        assert (
            frozen.companion["controller"]["configuration"] == ec.CONTROLLERS[trainer].configuration
        )
    # figure-8 of the issue: 6 m x 3 m, 12 s, altitude 2 -> 6 m over 30 s, 150 s of laps
    traj = by[("tuned", 0, "dmrac")].companion["trajectory"]
    assert (traj["radius_m"], traj["period_s"], traj["laps"] * traj["period_s"]) == (3, 12, 150)
    assert (traj["altitude_m"], traj["altitude_swing_m"], traj["altitude_period_s"]) == (2, 4, 30)
    # longest first: every training run is queued before any other, so the pool's tail is
    # short runs, not a lone DMRAC run
    trains = [s.controller in ec.TRAINERS for s in specs]
    assert trains == sorted(trains, reverse=True)
    probe = cfg.controllers(["dmrac_frozen_circle", "dmrac_position", "baseline"], ["tuned"])
    assert probe == ["baseline", "dmrac_position", "dmrac_frozen_circle"]
    paper = by[("paper", 0, "dmrac")].companion["adaptive"]
    assert paper["reference"] == {"omega_n": [4.0], "zeta": [0.5]}
    assert paper["trainer"]["optimizer"] == "sgd" and paper["trainer"]["lr"] == 0.01


def test_only_pid_integrates():
    cfg = ec.load()
    k_i = {}
    for name in ("baseline", "pid", "dmrac"):
        companion = CompanionConfig.from_dict(cfg.companion_dict("tuned", name, 30.0, 0))
        controller = FlightController(companion, companion.vehicle.hover_thrust)
        k_i[name] = controller.loop.outer.k_i
        controller.close()
    assert k_i == {"baseline": 0.0, "pid": 0.4, "dmrac": 0.0}


def test_bad_experiment_configs_are_rejected():
    import tomllib

    data = tomllib.loads(ec.DEFAULT_CONFIG.read_text())
    data["variants"]["tuned"]["frozen_from"] = "mrac"
    with pytest.raises(ConfigError, match="frozen_from"):
        ec.ExperimentConfig.from_dict(data)
    data = tomllib.loads(ec.DEFAULT_CONFIG.read_text())
    data["variants"]["paper"]["companion"]["adaptive"]["law"]["gamma"] = -1.0
    with pytest.raises(ConfigError, match="gamma"):
        ec.ExperimentConfig.from_dict(data)
    data = tomllib.loads(ec.DEFAULT_CONFIG.read_text())
    data["seeds"] = 0
    with pytest.raises(ConfigError, match="seeds"):
        ec.ExperimentConfig.from_dict(data)


@pytest.mark.parametrize(
    "argv",
    [
        ["--seeds", "0"],
        ["--jobs", "0"],
        ["--variants", "paper,nope"],
        ["--controllers", "baseline,nope"],
        ["--controllers", "baseline,dmrac_frozen_circle"],  # without the run it flies from
        ["--duration", "0"],
    ],
)
def test_cli_rejects_bad_arguments_before_flying(argv, tmp_path, capsys):
    from dmrac.cli import main

    assert main(["experiment", "paper", "--out", str(tmp_path / "out"), *argv]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_supplementary_baselines_fly_the_position_configuration_on_request():
    cfg = ec.load()
    assert cfg.controllers(None, ["tuned"]) == list(ec.CONTROLLERS)
    names = cfg.controllers(["gpmrac_position", "dmrac_position", "mrac_position"], ["tuned"])
    assert names == ["dmrac_position", "mrac_position", "gpmrac_position"]
    specs = {s.controller: s for s in cfg.specs(Path("/tmp/x"), 1, 150.0, ["tuned"], names)}
    # DMRAC's network also sees the velocity (drag); MRAC's RBF grid is over the error
    assert specs["dmrac_position"].companion["controller"]["position_input"] == [
        "velocity",
        "position_error",
        "velocity_error",
    ]
    for name, controller in (("mrac_position", "mrac"), ("gpmrac_position", "gpmrac")):
        assert specs[name].companion["controller"] == {
            "name": controller,
            "configuration": "position",
        }
        # the same position-configuration settings as dmrac_position
        assert (
            specs[name].companion["adaptive"]["law"]
            == specs["dmrac_position"].companion["adaptive"]["law"]
        )
    with pytest.raises(UserError, match="mrac_position"):
        cfg.controllers(["lqr"], ["tuned"])


@pytest.mark.parametrize(
    ("quick", "duration", "main_s", "sweep_s", "retention_s"),
    [
        (False, None, 30.0, 20.0, 20.0),  # each part its own (study.toml)
        (True, None, 12.0, 12.0, 12.0),  # --quick: no part longer than quick_duration_s
        (True, 4.0, 4.0, 4.0, 4.0),  # --duration: every run
        (False, 25.0, 25.0, 25.0, 25.0),
    ],
)
def test_every_part_of_a_study_flies_the_duration_it_was_asked(
    quick, duration, main_s, sweep_s, retention_s
):
    from argparse import Namespace

    from dmrac.experiment import study
    from dmrac.experiment.evaluate import build_specs, protocol, study_plan

    cfg = study.load()
    plan = study_plan(cfg, Namespace(quick=quick, seeds=1, duration=duration))
    specs = build_specs(cfg, Path("/tmp/x"), list(study.PARTS), plan)
    want = {"evaluation": main_s, "attitude": main_s, "ablations": main_s}
    want |= {"sweeps": sweep_s, "retention": retention_s}
    for part, runs in specs.items():
        trajectories = [s.companion["trajectory"] for s in runs]
        fly_s = {round(t["laps"] * t["period_s"], 9) for t in trajectories}
        assert fly_s == {want[part]}, part
    told = protocol(cfg, plan, list(study.PARTS))  # what summary.json says they flew
    assert (told["sweeps"]["duration_s"], told["retention"]["duration_s"]) == (sweep_s, retention_s)
