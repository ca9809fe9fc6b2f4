"""Wing-rock closed-loop tests of issue 4 (sign, benefit, learning, retention).

The DMRAC runs take 10-30 s each on a 2-core machine and are marked ``slow``; the
baseline, MRAC and GP-MRAC runs and the short lockstep run stay in the fast subset.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dmrac.adaptive.checkpoint import load_checkpoint, save_checkpoint
from dmrac.adaptive.config import SupervisorConfig
from dmrac.adaptive.controllers import make_controller
from dmrac.adaptive.plants import fly, sinusoid_commands, step_commands
from tests.adaptive.conftest import RESULTS
from tests.adaptive.wing_rock import (
    DT,
    PLANT,
    config,
    final_rms,
    held_out_states,
    normalized_rms,
    rms_tracking_error,
    run,
)

#: one xdist worker runs this module, so its module-scoped fixture is set up once
pytestmark = pytest.mark.xdist_group(__name__)

SINUSOID = sinusoid_commands(30.0, DT, amplitude=0.6, period_s=10.0)

_CASES = {
    "baseline": ("baseline", {}),
    "mrac": ("mrac", {}),
    "gpmrac": ("gpmrac", {}),
    "dmrac_model_error": ("dmrac", {}),
    "dmrac_model_error_sgd": ("dmrac", {"optimizer": "sgd", "lr": 0.01}),
    "dmrac_dmrgen": ("dmrac", {"label": "dmrgen"}),
    "dmrac_composite": ("dmrac", {"composite_gain": 1.0}),
}


class _Runs:
    """Each closed-loop run once per module, on first use."""

    def __init__(self) -> None:
        self._runs: dict[str, tuple] = {}

    def __call__(self, case: str):
        if case not in self._runs:
            name, kwargs = _CASES[case]
            composite = kwargs.pop("composite_gain", 0.0)
            cfg = config(**kwargs)
            cfg = cfg.replace(law=dataclasses.replace(cfg.law, composite_gain=composite))
            controller, trajectory = run(name, cfg)
            controller.close()
            self._runs[case] = (controller, trajectory)
        return self._runs[case]

    def reduction(self, case: str) -> float:
        base = rms_tracking_error(self("baseline")[1])
        value = 1.0 - rms_tracking_error(self(case)[1]) / base
        RESULTS[f"wing_rock RMS reduction vs nu_ad=0: {case}"] = value
        return value


@pytest.fixture(scope="module")
def runs() -> _Runs:
    return _Runs()


@pytest.mark.timeout(60)
def test_wing_rock_mrac_reduces_tracking_error(runs: _Runs) -> None:
    assert runs.reduction("mrac") >= 0.40


@pytest.mark.timeout(60)
def test_wing_rock_gpmrac_reduces_tracking_error(runs: _Runs) -> None:
    assert runs.reduction("gpmrac") >= 0.40


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_wing_rock_dmrac_model_error_reduces_tracking_error(runs: _Runs) -> None:
    assert runs.reduction("dmrac_model_error") >= 0.50
    controller = runs("dmrac_model_error")[0]
    assert controller.fallbacks == 0
    assert controller.rounds.published >= 20


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_wing_rock_composite_term_learns_delta_sooner(runs: _Runs) -> None:
    """law.composite_gain 1: W also descends the labels' prediction error, so the first
    seconds, before the network has trained, track closer than with the law alone."""
    early = {
        case: rms_tracking_error({k: v[: int(round(5.0 / DT))] for k, v in runs(case)[1].items()})
        for case in ("baseline", "dmrac_model_error", "dmrac_composite")
    }
    for case, value in early.items():
        RESULTS[f"wing_rock RMS, first 5 s: {case}"] = value
    assert early["dmrac_composite"] < 0.8 * early["dmrac_model_error"], early
    assert runs.reduction("dmrac_composite") >= runs.reduction("dmrac_model_error") - 0.05
    assert runs("dmrac_composite")[0].fallbacks == 0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_wing_rock_dmrac_dmrgen_reduces_tracking_error(runs: _Runs) -> None:
    assert runs.reduction("dmrac_dmrgen") >= 0.25


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("case", ["dmrac_model_error", "dmrac_dmrgen", "dmrac_model_error_sgd"])
def test_wing_rock_dmrac_dnn_approximates_delta(runs: _Runs, case: str) -> None:
    """The full DNN f_theta against the true Delta on held-out states near the trajectory.

    Only model_error labels are required to learn Delta (< 0.2 with Adam); the paper's
    plain SGD (eta = 0.01) learns more slowly than Adam (< 0.5). dmrgen labels are
    W^T Phi, which without persistent excitation does not converge to Delta: its network
    is only held to twice the error it was measured at (predicting 0 would give 1.0).
    """
    controller, trajectory = runs(case)
    X = held_out_states(trajectory)
    error = normalized_rms(controller.snapshot.predict(X), PLANT.delta(X))
    RESULTS[f"wing_rock DNN normalized RMS error vs Delta: {case}"] = error
    bound = {"dmrac_model_error": 0.2, "dmrac_model_error_sgd": 0.5, "dmrac_dmrgen": 2.5}[case]
    assert error < bound
    if case == "dmrac_model_error_sgd":
        assert runs.reduction(case) >= 0.50


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_wing_rock_publish_jump_is_bounded(runs: _Runs) -> None:
    """At a publish W := theta_n; nu_ad's jump at the current state stays below half the size
    of Delta, and the typical (median) jump below a tenth. The largest jumps come at publishes
    just after a step command, when W has adapted away from theta_n during the transient."""
    controller, trajectory = runs("dmrac_model_error")
    jumps = [r.nu_jump for r in controller.rounds.log if r.nu_jump is not None]
    delta_max = float(np.max(np.abs(trajectory["delta"])))
    RESULTS["wing_rock max |nu_ad jump| at publish / max|Delta|"] = max(jumps) / delta_max
    RESULTS["wing_rock median |nu_ad jump| at publish / max|Delta|"] = (
        float(np.median(jumps)) / delta_max
    )
    assert max(jumps) <= 0.5 * delta_max
    assert np.median(jumps) <= 0.1 * delta_max


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_wing_rock_retention_frozen_network(runs: _Runs, tmp_path) -> None:
    """The network trained on steps, frozen and flown on a sinusoid: at least 2x better than
    nu_ad = 0 and no worse than a cold-start adaptive DMRAC on that sinusoid."""
    baseline, baseline_run = run("baseline", config(), SINUSOID)
    cold, cold_run = run("dmrac", config(), SINUSOID)
    cold.close()
    e_base, e_cold = rms_tracking_error(baseline_run), rms_tracking_error(cold_run)
    frozen_errors = {}
    for case in ("dmrac_model_error", "dmrac_dmrgen"):
        trained = runs(case)[0]
        path = save_checkpoint(tmp_path / f"{case}.pt", trained)
        frozen = make_controller("dmrac", PLANT.A, PLANT.B, config(frozen=True))
        load_checkpoint(path, frozen)
        frozen_run = fly(frozen, PLANT, SINUSOID, DT)
        assert frozen.rounds.published == 0 and not frozen.trainer.alive
        frozen_errors[case] = rms_tracking_error(frozen_run)
        RESULTS[f"wing_rock retention RMS: frozen {case}"] = frozen_errors[case]
    RESULTS["wing_rock retention RMS: nu_ad=0"] = e_base
    RESULTS["wing_rock retention RMS: cold-start dmrac (model_error)"] = e_cold
    assert frozen_errors["dmrac_model_error"] <= 0.5 * e_base
    assert frozen_errors["dmrac_model_error"] <= e_cold


@pytest.mark.timeout(180)
@pytest.mark.parametrize("name", ["mrac", pytest.param("dmrac", marks=pytest.mark.slow)])
def test_wing_rock_flipped_sign_is_worse_than_no_adaptation(runs: _Runs, name: str) -> None:
    """W_dot = -Gamma Phi e^T P B (projection off): the tracking error ends above nu_ad = 0's.
    The supervisor is off: it would catch the diverging law (tests/adaptive/test_supervisor.py)
    and fly nu_ad = 0, which is what this test compares against."""
    unsupervised = config(projection=False, supervisor=SupervisorConfig(enabled=False))
    with np.errstate(all="ignore"):  # the flipped loop diverges, as it should
        controller, flipped = run(name, unsupervised, flip=True)
    controller.close()
    e_flip, e_base = final_rms(flipped), final_rms(runs("baseline")[1])
    RESULTS[f"wing_rock final-10s RMS, flipped sign: {name}"] = e_flip
    RESULTS["wing_rock final-10s RMS: nu_ad=0"] = e_base
    assert e_flip > e_base


@pytest.mark.timeout(120)
def test_wing_rock_lockstep_run_is_reproducible() -> None:
    """Same seed and config, lockstep publishes: the same trajectory, bit for bit."""
    commands = step_commands(20.0, DT, seed=0)
    cfg = config()
    cfg = cfg.replace(trainer=type(cfg.trainer)(optimizer="adam", lr=1e-3, epochs=20))
    outputs = []
    for _ in range(2):
        controller, trajectory = run("dmrac", cfg, commands)
        controller.close()
        assert controller.rounds.published >= 3
        outputs.append(trajectory["u"])
    np.testing.assert_array_equal(outputs[0], outputs[1])
