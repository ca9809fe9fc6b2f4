"""dmrac.testing's assertions on made-up records: what passes, what fails, what they say."""

import math

import numpy as np
import pytest

from dmrac.plant_sitl.model import TRUTH_COLUMNS
from dmrac.protocols.px4 import FlightMode
from dmrac.testing import (
    ModeChange,
    Truth,
    TruthLog,
    assert_landed_disarmed,
    assert_never_entered,
    assert_tracked,
)

DT_S = 0.01


def make_log(position_of_t, duration_s=10.0) -> TruthLog:
    t = np.arange(0.0, duration_s + DT_S / 2, DT_S)
    rows = np.zeros((len(t), len(TRUTH_COLUMNS)))
    rows[:, TRUTH_COLUMNS.index("t_s")] = t
    pos = np.array([position_of_t(ti) for ti in t])
    for k, name in enumerate(("x_m", "y_m", "z_m")):
        rows[:, TRUTH_COLUMNS.index(name)] = pos[:, k]
    return TruthLog(rows, TRUTH_COLUMNS)


def circle(t):
    return (2.0 * math.cos(0.5 * t), 2.0 * math.sin(0.5 * t), -3.0)


def test_tracked_within_bounds_returns_the_measured_error():
    log = make_log(lambda t: np.add(circle(t), (0.1, 0.0, 0.0)))
    err = assert_tracked(log, circle, rms_m=0.15, max_m=0.15)
    assert err.rms_m == pytest.approx(0.1) and err.max_m == pytest.approx(0.1)
    assert err.samples == len(log)


def test_tracking_error_beyond_bounds_names_rms_max_and_when():
    log = make_log(lambda t: np.add(circle(t), (0.0, 0.0, 0.5 if 4.0 <= t <= 5.0 else 0.0)))
    with pytest.raises(AssertionError, match=r"max error 0\.500 m > 0\.3 m.*at t=4\.00 s"):
        assert_tracked(log, circle, max_m=0.3)
    with pytest.raises(AssertionError, match=r"RMS error 0\.159 m > 0\.1 m"):
        assert_tracked(log, circle, rms_m=0.1)


def test_window_and_axes_select_what_is_compared():
    log = make_log(lambda t: np.add(circle(t), (0.0, 0.0, 1.0 if t < 2.0 else 0.0)))
    assert_tracked(log, circle, max_m=1e-9, between_s=(2.0, 10.0))
    assert_tracked(log, circle, max_m=1e-9, axes="ne")
    with pytest.raises(AssertionError, match=r"\(d\) in t = \[0, 3\] s"):
        assert_tracked(log, circle, max_m=0.5, axes="d", between_s=(0.0, 3.0))


def test_reference_rows_are_interpolated():
    log = make_log(lambda t: (t, 0.0, -2.0))
    rows = np.array([[0.0, 0.0, 0.0, -2.0], [10.0, 10.0, 0.0, -2.0]])
    assert_tracked(log, rows, max_m=1e-9)
    with pytest.raises(ValueError, match="sorted by time"):
        assert_tracked(log, rows[::-1], max_m=1.0)
    with pytest.raises(ValueError, match=r"\(t_s, north_m, east_m, down_m\)"):
        assert_tracked(log, rows[:, :3], max_m=1.0)


def test_tracked_needs_a_bound_and_rows():
    log = make_log(circle)
    with pytest.raises(ValueError, match="rms_m, max_m"):
        assert_tracked(log, circle)
    with pytest.raises(AssertionError, match="no truth rows in t = \\[20, 30\\] s"):
        assert_tracked(log, circle, rms_m=1.0, between_s=(20.0, 30.0))
    with pytest.raises(ValueError, match="axes 'xy'"):
        assert_tracked(log, circle, rms_m=1.0, axes="xy")


def truth(**changes) -> Truth:
    base = dict(
        time_s=12.0,
        position_ned_m=np.array([0.2, 0.1, 0.0]),
        velocity_ned_m_s=np.zeros(3),
        q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        euler_rad=np.zeros(3),
        omega_body_rad_s=np.zeros(3),
        wind_ned_m_s=np.zeros(3),
        armed=False,
        landed=True,
        mode="LAND",
    )
    base.update(changes)
    return Truth(**base)


def test_landed_disarmed():
    assert_landed_disarmed(truth(), near_ned_m=(0.0, 0.0), within_m=0.5)
    with pytest.raises(AssertionError, match="still armed"):
        assert_landed_disarmed(truth(armed=True))
    with pytest.raises(AssertionError, match=r"not on the ground \(altitude 1\.50 m\)"):
        assert_landed_disarmed(truth(landed=False, position_ned_m=np.array([0.0, 0.0, -1.5])))
    with pytest.raises(AssertionError, match="moving at 0.50 m/s"):
        assert_landed_disarmed(truth(velocity_ned_m_s=np.array([0.5, 0.0, 0.0])))
    with pytest.raises(AssertionError, match=r"1\.80 m from \(2, 0\)"):
        assert_landed_disarmed(truth(), near_ned_m=(2.0, 0.0, 0.0))


LOG = [
    ModeChange(0.0, "HOLD", False),
    ModeChange(1.0, "TAKEOFF", True),
    ModeChange(4.0, "OFFBOARD", True),
    ModeChange(9.0, "POSCTL", True),
    ModeChange(11.0, "LAND", True),
    ModeChange(16.0, "LAND", False),
]


def test_never_entered_over_the_run_and_in_windows():
    assert_never_entered(LOG, "RTL")
    assert_never_entered(LOG, "OFFBOARD", between_s=(9.5, math.inf))
    assert_never_entered(LOG, "OFFBOARD", between_s=(9.0, 20.0))  # it ended at 9.0
    with pytest.raises(AssertionError, match=r"entered LAND at t=11\.00 s.*POSCTL@9\.00s"):
        assert_never_entered(LOG, "LAND")
    # a mode already in force when the window opens counts
    with pytest.raises(AssertionError, match="entered OFFBOARD at t=4.00 s"):
        assert_never_entered(LOG, FlightMode.OFFBOARD, between_s=(8.0, 8.5))
    with pytest.raises(ValueError, match="empty mode log"):
        assert_never_entered([], "LAND")
