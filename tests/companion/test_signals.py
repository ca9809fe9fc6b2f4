"""SIGINT/SIGTERM during a flight: ``dmrac fly`` requests HOLD (or LAND, as configured),
stops its stream, flushes the record and exits 0. A real ``dmrac fly`` process against
the lockstep plant over UDP."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from dmrac.companion.phases import Phase
from dmrac.protocols.px4 import FlightMode
from tests.support import run_events, wait_until_climbing

CLIMB_M = 0.5  # well into the flight: OFFBOARD reached and the climb under way


@pytest.mark.parametrize(
    ("sig", "action", "mode"),
    [
        (signal.SIGINT, "hold", FlightMode.HOLD),
        (signal.SIGTERM, "land", FlightMode.LAND),
    ],
)
def test_signal_mid_flight_requests_action_flushes_record_exits_0(
    plant_link, tmp_path, sig, action, mode
):
    plant, cfg = plant_link()
    config = tmp_path / "fly.toml"
    config.write_text(f'[session]\non_signal = "{action}"\n[record]\nplots = false\n')
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "dmrac", "fly", "--connect", cfg.link.url]
        + ["--trajectory", "circle", "--controller", "baseline"]
        + ["--config", str(config), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until_climbing(plant, proc, CLIMB_M)
        assert plant.armed
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "signal: baseline on circle" in err, err
    assert plant.mode == mode
    (run_dir,) = out.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "signal"
    events = run_events(run_dir)
    assert f"signal: requested {mode.name}, stream stopped" in events
    steps = np.load(run_dir / "steps.npz")
    assert len(steps["data"]) == summary["steps"]
    phases = steps["data"][:, list(steps["names"]).index("phase")]
    assert (phases == float(Phase.CLIMB)).sum() > 10  # the record holds the flight
    assert (run_dir / "companion.tlog").stat().st_size > 0
