"""Injected faults of the learned element in closed-loop flights against the lockstep plant
over real UDP: each ends in a completed flight on the baseline law, with the supervisor's
fallback in the events, the step record and summary.json (``dmrac fly --fault`` too)."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from dmrac.adaptive.faults import FAULTS, Fault
from dmrac.companion.runner import fly
from tests.support import truth_of

FAULT_AT_S = 6.0  # after take-off: in the fly phase (climb and settle take about 5 s)
#: a short DMRAC flight that trains: rounds every second on a small buffer
DMRAC = {
    "controller__name": "dmrac",
    "trajectory__name": "circle",
    "trajectory__laps": 1.0,
    "adaptive__buffer": {"min_points": 8},
    "adaptive__trainer": {"epochs": 5, "round_period_s": 1.0},
}
REASONS = {
    "learned-nan": "fallback: nu_ad non-finite",
    "learned-bias": "fallback: nu_ad beyond",
    "trainer-crash": "fallback: trainer thread died: InjectedCrash: injected fault: trainer-crash",
}
#: the flight still tracks: the bias flies nu_max (a rate command at its limit) for
#: nu_bound_time_s before the fallback, which throws the vehicle off the circle briefly
RMS_BOUND_M = 0.3


def _steps(run_dir):
    steps = np.load(run_dir / "steps.npz")
    return {str(n): steps["data"][:, i] for i, n in enumerate(steps["names"])}


@pytest.mark.timeout(180)
@pytest.mark.parametrize("name", sorted(FAULTS))
def test_each_injected_fault_ends_in_a_completed_flight_on_the_fallback(plant_link, name):
    plant, cfg = plant_link(**DMRAC)
    record = fly(cfg, truth=truth_of(plant), faults=[Fault(name, FAULT_AT_S)])
    s = record.summary
    print(f"{name}: RMS {s['rms_position_error_m']:.3f} m, supervisor {s['supervisor']}")
    assert s["outcome"] == "completed"
    assert not plant.armed  # landed and disarmed
    assert s["rms_position_error_m"] < RMS_BOUND_M
    assert s["supervisor"]["fallbacks"] == 1
    (event,) = [e for e in s["supervisor"]["events"] if e["reason"].startswith("fallback")]
    assert event["reason"].startswith(REASONS[name])
    # the events have the injection, then the supervisor's fallback, in control time
    events = json.loads((record.run_dir / "events.json").read_text())
    t_fault = next(e["t_s"] for e in events if e["event"] == f"fault injected: {name}@6")
    fallback = next(e for e in events if e["event"].startswith("supervisor: fallback"))
    assert fallback["t_s"] == event["t_s"] and t_fault <= event["t_s"] < t_fault + 1.0
    # the record: the learned term flew before, nu_ad = 0 from the fallback to the end
    col = _steps(record.run_dir)
    commanded = np.isfinite(col["ctl_supervisor_fallback"])
    nu = np.column_stack([col[f"ctl_nu_ad{i}"] for i in range(3)])
    after = commanded & (col["t_s"] >= event["t_s"])
    before = commanded & (col["t_s"] < t_fault)
    assert np.all(col["ctl_supervisor_fallback"][after] == 1.0)
    assert np.all(nu[after] == 0.0) and np.any(nu[before] != 0.0)
    assert np.all(col["ctl_supervisor_fallback"][before] == 0.0)


def _dmrac_fly(*args: str, timeout: float = 150.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dmrac", "fly", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.timeout(180)
def test_dmrac_fly_fault_option_flies_the_fallback_and_reports_it(plant_link, tmp_path):
    plant, cfg = plant_link()
    config = tmp_path / "fly.toml"
    config.write_text(
        "[trajectory]\nname = 'circle'\nlaps = 1.0\n[record]\nplots = false\n"
        "[adaptive.buffer]\nmin_points = 8\n"
        "[adaptive.trainer]\nlockstep = true\nepochs = 5\nround_period_s = 1.0\n"
    )
    out = tmp_path / "cli-runs"
    result = _dmrac_fly(
        *("--connect", cfg.link.url, "--controller", "dmrac", "--config", str(config)),
        *("--out", str(out), "--fault", "learned-bias@6"),
    )
    assert result.returncode == 0, result.stderr
    assert "completed: dmrac on circle" in result.stderr
    (run_dir,) = out.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    assert summary["supervisor"]["fallbacks"] == 1
    assert summary["supervisor"]["events"][0]["reason"].startswith("fallback: nu_ad beyond")


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--fault", "learned-nan"], "--fault 'learned-nan': expected NAME@SECONDS"),
        (["--fault", "melted@3"], "--fault 'melted@3': expected NAME@SECONDS with NAME one of"),
        (
            ["--fault", "learned-nan@3", "--controller", "baseline"],
            "--fault learned-nan@3: the baseline controller has no learned element",
        ),
        (
            ["--fault", "trainer-crash@3", "--controller", "gpmrac"],
            "--fault trainer-crash@3: the gpmrac controller has no training thread",
        ),
    ],
)
def test_a_fault_the_controller_cannot_act_out_is_refused_before_the_flight(
    tmp_path, free_port, args, expected
):
    out = tmp_path / "runs"
    result = _dmrac_fly(
        "--connect", f"udpout://127.0.0.1:{free_port()}", "--out", str(out), *args, timeout=100.0
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dmrac fly: error: "), result.stderr
    assert expected in lines[0]
    assert not out.exists()  # nothing flew, no run directory


def test_the_fly_help_names_every_fault():
    result = _dmrac_fly("--help", timeout=60.0)
    assert result.returncode == 0
    text = re.sub(r"-\s+", "-", " ".join(result.stdout.split()))  # argparse wraps at hyphens
    assert all(name in text for name in FAULTS), text
