"""The limit-cycle guard's detector and the thrust mapping's scaled limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmrac.companion.config import OuterLoopConfig
from dmrac.companion.oscillation import OscillationMonitor, zero_crossings
from dmrac.companion.outer_loop import ThrustMapping

FRAME_S = 0.02  # 50 Hz telemetry
WINDOW_S = 4.0
BOUND_RAD_S = 2.0
FULL_WINDOW_S = 0.95 * WINDOW_S  # oscillation.FULL_SHARE of it


def feed(monitor: OscillationMonitor, rates, duration_s: float):
    """Every detection of ``rates(t) -> (p, q)`` fed at the telemetry rate."""
    found = []
    for k in range(int(round(duration_s / FRAME_S)) + 1):
        t = k * FRAME_S
        hit = monitor.update(t, np.array([*rates(t), 0.0]))
        if hit is not None:
            found.append(hit)
    return found


def rocking(amplitude_rad_s: float, frequency_hz: float):
    w = 2 * math.pi * frequency_hz
    return lambda t: (amplitude_rad_s * math.sin(w * t), 0.3 * amplitude_rad_s * math.cos(w * t))


def test_a_sustained_rocking_is_found_once_per_window_with_its_rate_and_frequency():
    # 3.5 rad/s at 0.8 Hz: PX4 SIH with twice its inertia rocked so (docs/results.md)
    found = feed(OscillationMonitor(BOUND_RAD_S, WINDOW_S), rocking(3.5, 0.8), 10.0)
    assert len(found) == 2  # at the first full window, then a whole window later
    assert found[0].t_s == pytest.approx(FULL_WINDOW_S, abs=2 * FRAME_S)
    assert found[1].t_s - found[0].t_s >= WINDOW_S * 0.95
    rms = 3.5 * math.sqrt((1 + 0.3**2) / 2)
    assert found[0].rms_rad_s == pytest.approx(rms, rel=0.05)
    assert found[0].frequency_hz == pytest.approx(0.8, abs=0.15)


def test_a_manoeuvre_as_large_but_not_periodic_is_no_rocking():
    # one swing out and back (a step's roll in and out) then level: the same rates, no cycle
    def step(t):
        return (6.0 * math.sin(2 * math.pi * 0.25 * t), 0.0) if t < 4.0 else (0.0, 0.0)

    assert feed(OscillationMonitor(BOUND_RAD_S, WINDOW_S), step, 12.0) == []


def test_a_small_rocking_or_a_guard_turned_off_finds_nothing():
    assert feed(OscillationMonitor(BOUND_RAD_S, WINDOW_S), rocking(1.2, 0.8), 12.0) == []
    assert feed(OscillationMonitor(0.0, WINDOW_S), rocking(5.0, 0.8), 12.0) == []


def test_vibration_above_the_band_is_not_a_limit_cycle():
    assert feed(OscillationMonitor(BOUND_RAD_S, WINDOW_S), rocking(4.0, 8.0), 12.0) == []


def test_zero_crossings_count_sign_changes_and_skip_exact_zeros():
    assert zero_crossings(np.array([1.0, -1.0, 0.0, -2.0, 3.0])) == 2
    assert zero_crossings(np.array([0.0, 0.0])) == 0


def test_scaled_limits_bound_the_tilt_and_the_horizontal_acceleration():
    cfg = OuterLoopConfig()
    mapping = ThrustMapping(cfg, hover_thrust=0.5)
    far = np.array([50.0, 0.0, 0.0])  # beyond every horizontal limit
    full = mapping(far, 0.0)
    assert full.saturated and full.accel_m_s2[0] == pytest.approx(cfg.max_accel_m_s2[0])
    mapping.scale_limits(0.5)
    half = mapping(far, 0.0)
    assert half.accel_m_s2[0] == pytest.approx(0.5 * cfg.max_accel_m_s2[0])
    # sinking at 3 m/s^2 leaves less lift, so the tilt limit binds before the acceleration's
    tilt = mapping(np.array([50.0, 0.0, 3.0]), 0.0)
    assert math.degrees(abs(tilt.euler_rad[1])) == pytest.approx(0.5 * cfg.max_tilt_deg)
