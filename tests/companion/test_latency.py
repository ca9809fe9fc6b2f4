"""The loop's delay from TIMESYNC answers, and the prediction to the instant a command acts."""

from __future__ import annotations

import numpy as np
import pytest

from dmrac import rotations as rot
from dmrac.companion.estimator import NavState
from dmrac.companion.latency import MAX_DELAY_S, LoopDelay, commanded_accel, predict
from dmrac.constants import GRAVITY_M_S2

TAU = np.array([0.05, 0.05, 0.25])


def test_the_delay_is_the_median_of_the_answers_to_our_own_stamps():
    delay = LoopDelay(samples=5)
    assert delay.value_s == 0.0  # nothing measured: no compensation
    for frame_ms, late_ms in [(1000, 100), (1020, 90), (1040, 300), (1060, 110), (1080, 95)]:
        ts1 = LoopDelay.stamp(frame_ms)
        assert ts1 % 1_000_000 == 1  # never a whole millisecond (a lockstep tick)
        delay.answer(ts1, (frame_ms + late_ms) * 1_000_000)
    assert delay.value_s == pytest.approx(0.100)  # the 300 ms outlier does not count
    delay.answer(1_234_567_890, 2_000_000_000)  # someone else's stamp: ignored
    delay.answer(LoopDelay.stamp(5000), 0)  # an answer from before the frame: a reboot
    delay.answer(LoopDelay.stamp(0), int((MAX_DELAY_S + 1) * 1e9))
    assert delay.answered == 5 and delay.value_s == pytest.approx(0.100)


def nav(rates=(0.0, 0.0, 0.0), velocity=(1.0, 0.0, 0.0)) -> NavState:
    return NavState(
        t_s=10.0,
        position_m=np.zeros(3),
        velocity_m_s=np.array(velocity),
        euler_rad=np.zeros(3),
        q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        rates_rad_s=np.array(rates),
        gyro_bias_rad_s=np.zeros(3),
        accel_bias_m_s2=np.zeros(3),
        std=np.zeros(18),
        specific_force_m_s2=np.array([0.0, 0.0, -GRAVITY_M_S2]),  # hover
    )


def test_held_rates_and_velocity_carry_the_state_ahead():
    level = predict(nav(), 0.1, TAU)  # hovering, level, 1 m/s north
    assert level.t_s == pytest.approx(10.1)
    assert level.position_m == pytest.approx([0.1, 0.0, 0.0])
    assert level.velocity_m_s == pytest.approx([1.0, 0.0, 0.0])
    rolling = predict(nav(rates=(0.5, 0.0, 0.0)), 0.1, TAU)
    assert rolling.euler_rad[0] == pytest.approx(0.05, rel=1e-3)
    assert rolling.q_wxyz == pytest.approx(rot.euler_to_quaternion(*rolling.euler_rad))
    assert rolling.velocity_m_s[1] > 0.0  # the tilted thrust pushes it east
    assert predict(nav(), 0.0, TAU).t_s == 10.0  # no delay: the estimate itself


def test_the_commands_in_flight_drive_the_rates_through_the_rate_loop():
    # a roll-rate command of 1 rad/s in effect from 10.05 s: 0.05 s of a 0.05 s lag after it
    commands = [(9.99, np.zeros(3)), (10.05, np.array([1.0, 0.0, 0.0]))]
    ahead = predict(nav(), 0.1, TAU, rate_commands=commands)
    expected = 1.0 - np.exp(-0.05 / 0.05)
    assert ahead.rates_rad_s[0] == pytest.approx(expected, abs=0.03)
    assert ahead.rates_rad_s[1:] == pytest.approx([0.0, 0.0])
    assert 0.0 < ahead.euler_rad[0] < 0.05 * expected + 1e-3


def test_the_accelerations_in_flight_carry_the_position_configuration_ahead():
    hover = commanded_accel(np.array([1.0, 0.0, 0.0, 0.0]), 0.35, 0.35)
    assert hover == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    climb = commanded_accel(np.array([1.0, 0.0, 0.0, 0.0]), 0.7, 0.35)
    assert climb == pytest.approx([0.0, 0.0, -GRAVITY_M_S2])
    # 1 m/s north, a command of 2 m/s^2 east in effect from 10.05 s
    ahead = predict(nav(), 0.1, TAU, accel_commands=[(10.05, np.array([0.0, 2.0, 0.0]))])
    assert ahead.velocity_m_s == pytest.approx([1.0, 0.1, 0.0])
    assert ahead.position_m == pytest.approx([0.1, 0.0025, 0.0], abs=5e-4)  # Euler steps
