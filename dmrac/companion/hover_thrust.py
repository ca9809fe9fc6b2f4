"""In-flight estimate of the hover thrust from the collective sent and the specific force
measured (what PX4's hover-thrust estimator does inside PX4, which publishes it nowhere).

Symbols (body FRD, SI):
  T        normalized collective sent [0..1]
  f_up     measured specific force along body up, -f_z [m/s^2]
  T_h      hover thrust: the collective whose thrust balances g
  g        gravity [m/s^2]
Model:     f_up = g T / T_h  (the thrust mapping's own: thrust linear in the collective;
           drag along body z neglected)
Estimate:  T_h = g <T> / <f_up>, <.> first-order averages of time constant tau_s, started
           at <T> = T_h0, <f_up> = g (the value given before the flight), so it moves from
           T_h0 as flown data come in; bounded to [RATIO_MIN, RATIO_MAX] x T_h0. The
           averages, not the mean of the ratio, so that noise in f_up does not bias it.
Take-off:  a vehicle too heavy for T_h0 never leaves the ground, so no sample ever comes
           in; while it is asked to climb and does not, :meth:`ramp` raises T_h at a fixed
           rate (as PX4's take-off ramps its thrust, MPC_TKO_RAMP_T), within the same
           bounds, and the flown data then start from there.
Pure math: no I/O.
"""

from __future__ import annotations

import math

from dmrac.constants import GRAVITY_M_S2

#: the estimate stays within these multiples of the value it started from
RATIO_MIN, RATIO_MAX = 0.5, 2.0
#: samples with a collective outside this range (idle, saturated) say little: skipped
THRUST_RANGE = (0.05, 0.95)
#: samples with f_up outside these multiples of g (free fall, an impact) are skipped
F_UP_RANGE_G = (0.3, 3.0)


class HoverThrustEstimator:
    """``initial``: T_h0, the value before the flight (0 < T_h0 < 1); ``tau_s`` [s]: the
    averaging time constant. :meth:`update` once per control step while airborne."""

    def __init__(self, initial: float, tau_s: float) -> None:
        if not 0.0 < initial < 1.0:
            raise ValueError(f"hover thrust {initial!r}: expected a value in (0, 1)")
        if not tau_s > 0.0:
            raise ValueError(f"time constant {tau_s!r} s: expected > 0")
        self.initial = float(initial)
        self.tau_s = float(tau_s)
        self._thrust = self.initial  # <T>
        self._f_up = GRAVITY_M_S2  # <f_up> [m/s^2]
        self.samples = 0  # samples taken in

    @property
    def value(self) -> float:
        """T_h: the current estimate."""
        ratio = GRAVITY_M_S2 * self._thrust / (self._f_up * self.initial)
        return self.initial * min(max(ratio, RATIO_MIN), RATIO_MAX)

    def update(self, thrust: float, f_up_m_s2: float, dt_s: float) -> float:
        """Take in the collective ``thrust`` that was flying and the specific force
        ``f_up_m_s2`` it made, over ``dt_s``; returns :attr:`value`."""
        usable = (
            math.isfinite(thrust)
            and math.isfinite(f_up_m_s2)
            and dt_s > 0.0
            and THRUST_RANGE[0] <= thrust <= THRUST_RANGE[1]
            and F_UP_RANGE_G[0] * GRAVITY_M_S2 <= f_up_m_s2 <= F_UP_RANGE_G[1] * GRAVITY_M_S2
        )
        if usable:
            weight = 1.0 - math.exp(-dt_s / self.tau_s)
            self._thrust += weight * (thrust - self._thrust)
            self._f_up += weight * (f_up_m_s2 - self._f_up)
            self.samples += 1
        return self.value

    def ramp(self, rate_per_s: float, dt_s: float) -> float:
        """Raise the estimate by ``rate_per_s`` [1/s, normalized collective] over ``dt_s``
        (the vehicle is on the ground and asked to climb), up to RATIO_MAX x T_h0 and the
        top of THRUST_RANGE; returns :attr:`value`."""
        top = min(RATIO_MAX * self.initial, THRUST_RANGE[1])
        raised = min(self.value + max(rate_per_s * dt_s, 0.0), top)
        self._thrust = raised * self._f_up / GRAVITY_M_S2  # value = g <T> / <f_up> = raised
        return self.value
