"""`dmrac experiment paper --quick`: 1 seed, 30 s, every controller a real closed loop
(plant + companion over UDP on loopback, lockstep), errors from the plant's truth record."""

from __future__ import annotations

import json
import math

import pytest

from dmrac.cli import main
from dmrac.experiment.config import CONTROLLERS
from dmrac.metrics import STUDY_METRICS

#: the better DMRAC configuration on this plant, measured (docs/results.md)
BEST_DMRAC = ("tuned", "dmrac_position")
#: 16 closed-loop runs (about 45 s here)
#: one xdist worker runs this module, so its module-scoped fixture is set up once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group(__name__)]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment")
    rc = main(["experiment", "paper", "--quick", "--out", str(out), "--jobs", "2"])
    return rc, out


@pytest.mark.timeout(600)
def test_quick_run_completes_with_the_issue_layout(quick):
    rc, out = quick
    assert rc == 0, (out / "runs.json").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "paper"
    assert summary["seeds"] == 1
    for variant in ("paper", "tuned"):
        table = summary["variants"][variant]["controllers"]
        assert set(table) == set(CONTROLLERS)
        for name in CONTROLLERS:
            for metric in STUDY_METRICS:
                cell = table[name][metric]
                assert set(cell) == {"mean", "ci95"}
                assert math.isfinite(cell["mean"]), (variant, name, metric)
    assert summary["controllers"] == summary["variants"]["paper"]["controllers"]
    runs = json.loads((out / "runs.json").read_text())
    assert len(runs) == 2 * len(CONTROLLERS) and all(r["flew_trajectory"] for r in runs)
    for fig in ("fig1_trajectories", "fig2_roll_pitch", "fig3_position_errors", "fig4_dnn_losses"):
        assert (out / "figures" / "tuned" / f"{fig}.png").stat().st_size > 1000


def _table(out, variant):
    return json.loads((out / "summary.json").read_text())["variants"][variant]["controllers"]


@pytest.mark.timeout(600)
def test_dmrac_beats_the_baseline_and_trained(quick):
    _, out = quick
    variant, name = BEST_DMRAC
    table = _table(out, variant)
    rms = {n: table[n]["rms_position_error_m"]["mean"] for n in table}
    assert rms[name] < rms["baseline"], rms
    runs = json.loads((out / "runs.json").read_text())
    trained = next(r for r in runs if r["variant"] == variant and r["controller"] == name)
    assert trained["learning"]["rounds_published"] > 0  # the network did train
    assert trained["learning"]["buffer_size"] > 0


@pytest.mark.timeout(600)
def test_frozen_network_retains_what_it_learned(quick):
    # flown frozen on the circle, the figure-8's network still beats no adaptation at all
    _, out = quick
    table = _table(out, BEST_DMRAC[0])
    frozen = table["dmrac_frozen_circle"]["rms_position_error_m"]["mean"]
    assert frozen < table["baseline"]["rms_position_error_m"]["mean"]


@pytest.mark.timeout(600)
def test_frozen_run_max_error_under_1m(quick):
    # issue 5's bound on the retention circle
    _, out = quick
    table = _table(out, BEST_DMRAC[0])
    assert table["dmrac_frozen_circle"]["max_position_error_m"]["mean"] < 1.0
