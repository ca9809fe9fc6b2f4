"""The in-flight hover-thrust estimate (pure math): it converges on the collective that
holds the vehicle, skips samples that say nothing, and stays within its bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmrac.companion.hover_thrust import RATIO_MAX, THRUST_RANGE, HoverThrustEstimator
from dmrac.constants import GRAVITY_M_S2

DT = 0.02


def fly(est: HoverThrustEstimator, true_hover: float, seconds: float, seed: int = 0) -> float:
    """A vehicle whose collective T gives f_up = g T / true_hover, T swinging as in a
    manoeuvre, f_up measured with 0.5 m/s^2 of noise."""
    rng = np.random.default_rng(seed)
    for i in range(int(seconds / DT)):
        thrust = true_hover * (1.0 + 0.2 * math.sin(2.0 * math.pi * 0.3 * i * DT))
        f_up = GRAVITY_M_S2 * thrust / true_hover + rng.normal(0.0, 0.5)
        est.update(thrust, f_up, DT)
    return est.value


def test_it_starts_at_the_given_value_and_converges_on_the_true_one() -> None:
    est = HoverThrustEstimator(0.50, tau_s=2.0)
    assert est.value == 0.50
    assert fly(est, 0.38, 20.0) == pytest.approx(0.38, rel=0.02)  # from 32 % off
    assert est.samples == 1000


def test_samples_that_say_nothing_are_skipped() -> None:
    est = HoverThrustEstimator(0.35, tau_s=2.0)
    for thrust, f_up in (
        (0.0, GRAVITY_M_S2),  # idle
        (1.0, 2.0 * GRAVITY_M_S2),  # saturated
        (0.4, 0.1),  # free fall
        (0.4, 40.0 * GRAVITY_M_S2),  # an impact
        (math.nan, GRAVITY_M_S2),
        (0.4, math.inf),
    ):
        assert est.update(thrust, f_up, DT) == 0.35
    assert est.update(0.4, GRAVITY_M_S2, 0.0) == 0.35  # no time passed
    assert est.samples == 0


def test_the_estimate_stays_within_its_bounds() -> None:
    est = HoverThrustEstimator(0.2, tau_s=0.5)
    for _ in range(500):  # a collective of 0.9 that only just holds the vehicle
        est.update(0.9, GRAVITY_M_S2 * 0.8, DT)
    assert est.value == pytest.approx(RATIO_MAX * 0.2)


def test_the_take_off_ramp_raises_it_and_the_flown_data_start_from_there() -> None:
    est = HoverThrustEstimator(0.50, tau_s=2.0)
    for _ in range(100):  # 2 s on the ground at 0.1 /s
        est.ramp(0.1, DT)
    assert est.value == pytest.approx(0.70)
    assert est.samples == 0
    assert fly(est, 0.78, 20.0) == pytest.approx(0.78, rel=0.02)  # airborne: from 0.70 on
    for _ in range(1000):  # a ramp never passes the bounds
        est.ramp(0.1, DT)
    assert est.value == pytest.approx(min(RATIO_MAX * 0.50, THRUST_RANGE[1]))
    assert HoverThrustEstimator(0.3, 2.0).ramp(-1.0, DT) == 0.3  # never lowered


@pytest.mark.parametrize(("initial", "tau_s"), [(0.0, 2.0), (1.0, 2.0), (0.4, 0.0), (0.4, -1.0)])
def test_bad_arguments_are_refused_with_the_value(initial: float, tau_s: float) -> None:
    with pytest.raises(ValueError, match=repr(initial) if not 0 < initial < 1 else repr(tau_s)):
        HoverThrustEstimator(initial, tau_s)
