"""The experiment's statistics, per-run metrics and config, without flying."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from dmrac.companion.config import CompanionConfig
from dmrac.companion.inner_loop import FlightController
from dmrac.errors import ConfigError, UserError
from dmrac.experiment import config as ec
from dmrac.experiment.metrics import mean_ci95, run_metrics
from dmrac.plant_sitl.model import TRUTH_COLUMNS


def test_mean_ci95_is_the_student_t_half_width():
    cell = mean_ci95([1.0, 2.0, 3.0, math.nan])  # NaN (a run that never flew) is dropped
    assert cell["mean"] == pytest.approx(2.0)
    assert cell["ci95"] == pytest.approx(stats.t.ppf(0.975, 2) * 1.0 / math.sqrt(3))
    assert mean_ci95([4.0]) == {"mean": 4.0, "ci95": None}
    assert mean_ci95([]) == {"mean": None, "ci95": None}


def _tables(offset_m: float):
    """20 Hz frames on a fixed reference; truth at 100 Hz, ``offset_m`` north of it for
    the second half, level attitude; rate command 0.3 rad/s about x."""
    t = np.arange(0.0, 10.0, 0.05)
    names = ["t_s", "ref_p0", "ref_p1", "ref_p2", "ctl_x_rm0", "ctl_x_rm1", "ctl_x_rm2"]
    names += ["cmd_rates0", "cmd_rates1", "cmd_rates2"]
    steps = np.zeros((len(t), len(names)))
    steps[:, 0] = t
    steps[:, 3] = -4.0
    steps[:, 7] = 0.3
    tt = np.arange(0.0, 10.0, 0.01)
    truth = np.zeros((len(tt), len(TRUTH_COLUMNS)))
    truth[:, 0] = tt
    truth[:, TRUTH_COLUMNS.index("x_m")] = np.where(tt >= 5.0, offset_m, 0.0)
    truth[:, TRUTH_COLUMNS.index("z_m")] = -4.0
    truth[:, TRUTH_COLUMNS.index("qw")] = 1.0
    return (names, steps), (list(TRUTH_COLUMNS), truth)


def test_run_metrics_on_a_known_error():
    steps, truth = _tables(offset_m=1.0)
    m = run_metrics(steps, truth, (0.0, 9.99), configuration="attitude")
    assert m["rms_position_error_m"] == pytest.approx(math.sqrt(0.5), rel=1e-2)
    assert m["max_position_error_m"] == pytest.approx(1.0)
    assert m["time_above_0p5m_s"] == pytest.approx(5.0, abs=0.02)
    assert m["rms_attitude_error_rad"] == pytest.approx(0.0, abs=1e-12)
    assert m["rms_command"] == pytest.approx(0.3)
    assert all(math.isnan(v) for v in run_metrics(steps, truth, None, "attitude").values())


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
