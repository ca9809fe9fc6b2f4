"""dmrac.metrics on tables with known errors: each figure is the quantity its legend names."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from dmrac import rotations as rot
from dmrac.metrics import (
    STUDY_METRICS,
    aggregate,
    mean_ci95,
    study_metrics,
    tracking_metrics,
)
from dmrac.plant_sitl.model import TRUTH_COLUMNS

FRAME_S = 0.05  # 20 Hz frames
TRUTH_S = 0.01  # 100 Hz truth
DURATION_S = 10.0
ROLL_RAD = 0.1  # the vehicle's roll in the second half
X_RM_ROLL_RAD = 0.2  # the reference model's roll, all along


def _tables(offset_m: float):
    """Frames on a fixed reference at 4 m altitude with a level attitude target, the
    reference model rolled by X_RM_ROLL_RAD, a rate command of 0.3 rad/s about x; truth at
    100 Hz, ``offset_m`` north of the reference and rolled by ROLL_RAD in the second half."""
    t = np.arange(0.0, DURATION_S, FRAME_S)
    names = ["t_s", "ref_p0", "ref_p1", "ref_p2", "ctl_x_rm0", "ctl_x_rm1", "ctl_x_rm2"]
    names += ["cmd_rates0", "cmd_rates1", "cmd_rates2"]
    names += ["att_ref_q0", "att_ref_q1", "att_ref_q2", "att_ref_q3"]
    names += ["est_p0", "est_p1", "est_p2", "est_euler0", "est_euler1", "est_euler2"]
    steps = np.zeros((len(t), len(names)))
    col = {n: i for i, n in enumerate(names)}
    steps[:, col["t_s"]] = t
    steps[:, col["ref_p2"]] = -4.0
    steps[:, col["ctl_x_rm0"]] = X_RM_ROLL_RAD
    steps[:, col["cmd_rates0"]] = 0.3
    steps[:, col["att_ref_q0"]] = 1.0
    second_half = t >= DURATION_S / 2
    steps[:, col["est_p0"]] = np.where(second_half, offset_m, 0.0)
    steps[:, col["est_p2"]] = -4.0
    steps[:, col["est_euler0"]] = np.where(second_half, ROLL_RAD, 0.0)
    tt = np.arange(0.0, DURATION_S, TRUTH_S)
    truth = np.zeros((len(tt), len(TRUTH_COLUMNS)))
    truth[:, 0] = tt
    late = tt >= DURATION_S / 2
    truth[:, TRUTH_COLUMNS.index("x_m")] = np.where(late, offset_m, 0.0)
    truth[:, TRUTH_COLUMNS.index("z_m")] = -4.0
    rolled = rot.euler_to_quaternion(ROLL_RAD, 0.0, 0.0)
    for i, c in enumerate(("qw", "qx", "qy", "qz")):
        truth[:, TRUTH_COLUMNS.index(c)] = np.where(late, rolled[i], 1.0 if i == 0 else 0.0)
    return (names, steps), (list(TRUTH_COLUMNS), truth)


WINDOW = (0.0, DURATION_S - TRUTH_S)


def test_mean_ci95_is_the_student_t_half_width():
    cell = mean_ci95([1.0, 2.0, 3.0, math.nan])  # NaN (a run that never flew) is dropped
    assert cell["mean"] == pytest.approx(2.0)
    assert cell["ci95"] == pytest.approx(stats.t.ppf(0.975, 2) * 1.0 / math.sqrt(3))
    assert mean_ci95([4.0]) == {"mean": 4.0, "ci95": None}
    assert mean_ci95([]) == {"mean": None, "ci95": None}


def test_study_metrics_on_a_known_error():
    steps, truth = _tables(offset_m=1.0)
    m = study_metrics(steps, truth, WINDOW, configuration="attitude")
    assert set(m) == set(STUDY_METRICS)
    assert m["rms_position_error_m"] == pytest.approx(math.sqrt(0.5), rel=1e-2)
    assert m["max_position_error_m"] == pytest.approx(1.0)
    assert m["time_above_0p5m_s"] == pytest.approx(5.0, abs=0.02)
    # against the reference model's roll: 0.2 rad in the first half, 0.1 rad in the second
    expected = math.sqrt(0.5 * X_RM_ROLL_RAD**2 + 0.5 * (X_RM_ROLL_RAD - ROLL_RAD) ** 2)
    assert m["rms_euler_error_to_inner_reference_rad"] == pytest.approx(expected, rel=1e-2)
    assert m["rms_command"] == pytest.approx(0.3)
    assert all(math.isnan(v) for v in study_metrics(steps, truth, None, "attitude").values())
    assert aggregate([m])["rms_command"] == {"mean": pytest.approx(0.3), "ci95": None}


@pytest.mark.parametrize("source", ["truth", "estimate"])
def test_tracking_metrics_on_a_known_error(source):
    steps, truth = _tables(offset_m=1.0)
    m = tracking_metrics(steps, truth if source == "truth" else None, WINDOW)
    assert m["error_source"] == source
    assert m["metrics_window_s"] == list(WINDOW)
    assert m["rms_position_error_m"] == pytest.approx(math.sqrt(0.5), rel=1e-2)
    assert m["max_position_error_m"] == pytest.approx(1.0)
    # against the level target: 0 in the first half, the roll in the second
    expected = math.sqrt(0.5) * ROLL_RAD
    assert m["rms_attitude_angle_to_target_rad"] == pytest.approx(expected, rel=1e-2)


def test_the_two_attitude_figures_are_different_quantities():
    # the vehicle flies its target exactly while the reference model is rolled: the angle to
    # the target is zero, the error to the inner loop's reference is the model's roll
    steps, truth = _tables(offset_m=0.0)
    first_half = (0.0, DURATION_S / 2 - FRAME_S)
    tracked = tracking_metrics(steps, truth, first_half)
    study = study_metrics(steps, truth, first_half, "attitude")
    assert tracked["rms_attitude_angle_to_target_rad"] == pytest.approx(0.0, abs=1e-7)
    assert study["rms_euler_error_to_inner_reference_rad"] == pytest.approx(X_RM_ROLL_RAD)
    # the old shared name is gone from both, so no reader can take one for the other
    assert "rms_attitude_error_rad" not in tracked and "rms_attitude_error_rad" not in study


def test_no_window_means_no_figures():
    steps, truth = _tables(offset_m=1.0)
    m = tracking_metrics(steps, truth, None)
    assert m["error_source"] == "none" and "metrics_window_s" not in m
    assert math.isnan(m["rms_position_error_m"])
    assert math.isnan(m["rms_attitude_angle_to_target_rad"])
