"""`dmrac demo`: the plant and the companion flown together on the embedded defaults leave a
run directory whose summary.json carries the tracking metrics from the plant's truth."""

from __future__ import annotations

import json
import math

import pytest

from dmrac import demo
from dmrac.cli import main

METRIC_KEYS = (
    "rms_position_error_m",
    "max_position_error_m",
    "rms_attitude_angle_to_target_rad",
)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_demo_flies_and_writes_its_record(tmp_path):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    (run_dir,) = tmp_path.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    assert (summary["controller"], summary["trajectory"], summary["scenario"]) == (
        demo.CONTROLLER,
        demo.TRAJECTORY,
        demo.SCENARIO,
    )
    assert summary["error_source"] == "truth"
    for key in METRIC_KEYS:
        assert math.isfinite(summary[key]), key
    t0, t1 = summary["metrics_window_s"]
    assert summary["fly_start_s"] < t0 < t1 <= summary["fly_end_s"]  # after the settling lap
    for name in ("steps.npz", "truth.npz", "companion.tlog", "trajectory.png", "plant/run.json"):
        assert (run_dir / name).stat().st_size > 0, name
