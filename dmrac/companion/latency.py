"""The loop's delay, and the state at the instant a command takes effect (a Smith predictor).

Symbols (SI; times on the autopilot's clock, the frames' stamps):
  F          stamp of the frame a command is computed from [s]
  L          loop delay: from F to when the autopilot acts on that command (the frame's way
             down, the companion's step, the command's way up) [s]
  tc1        the autopilot's clock when it handled a TIMESYNC request [ns]
  p, v       position [m], velocity [m/s] (NED)
  eta        ZYX Euler angles [rad];  R(eta) body-to-NED;  T(eta) body rates -> eta'
  omega      FRD body rates [rad/s];  omega_c a body-rate command, in effect from F_c + L
  tau        NOMINAL time constants of the autopilot's rate loop, per axis [s]
  f          specific force, body frame [m/s^2] (held over the horizon)

Measurement: a TIMESYNC request stamped ``F_ms * 1e6 + 1`` ns goes out with the command
for frame F; the autopilot answers with tc1, its clock when it handled the request, so
L = tc1 - F. The estimate is the median of the last :data:`DELAY_SAMPLES` answers (robust
to a jittered or lost one); 0 until one arrives.

Prediction over [F, F + L] (Euler sub-steps of at most PREDICT_STEP_S), with the commands
already sent, each in effect from its own F_c + L (the commands in flight):
  attitude configuration (body-rate commands omega_c):
    omega' = (omega_c(t) - omega) / tau,  eta' = T(eta) omega,  v' = R(eta) f + g e3
  position configuration (attitude + collective commands: their acceleration a_c, what the
  autopilot's attitude loop flies to; its own lag is no link's and is not predicted):
    v' = a_c(t) = R(q_c) (-c_c g / c_h) e3 + g e3   (c: collective, c_h: hover collective)
    omega' = 0,  eta' = T(eta) omega
  p' = v in both; before the first command in effect, v' = R(eta) f + g e3.
The controller then steps on the predicted state against the reference at F + L, so that
the command it computes fits the instant it acts. Pure: no I/O.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections import deque
from collections.abc import Sequence

import numpy as np

from dmrac import rotations as rot
from dmrac.companion.estimator import NavState
from dmrac.constants import GRAVITY_M_S2

#: answers the delay estimate is the median of
DELAY_SAMPLES = 9
#: a loop delay beyond this [s] is no delay but a clock that jumped (reboot): ignored
MAX_DELAY_S = 2.0
#: longest Euler sub-step of the prediction [s]
PREDICT_STEP_S = 0.005
_NS_PER_MS = 1_000_000
_GRAVITY = np.array([0.0, 0.0, GRAVITY_M_S2])


class LoopDelay:
    """L from TIMESYNC answers (module docstring)."""

    def __init__(self, samples: int = DELAY_SAMPLES):
        self._delays_s: deque[float] = deque(maxlen=samples)
        self.answered = 0

    @staticmethod
    def stamp(frame_ms: int) -> int:
        """The TIMESYNC request's ``ts1`` [ns] for frame ``frame_ms``: the frame's time and
        1 ns (a whole millisecond would read as a lockstep tick)."""
        return int(frame_ms) * _NS_PER_MS + 1

    def answer(self, ts1_ns: int, tc1_ns: int) -> None:
        """A TIMESYNC answer to one of :meth:`stamp`'s requests."""
        if ts1_ns % _NS_PER_MS != 1:
            return  # not one of ours (the preflight's stamps are its clock's)
        delay_s = (tc1_ns - (ts1_ns - 1)) * 1e-9
        if 0.0 <= delay_s <= MAX_DELAY_S:
            self._delays_s.append(delay_s)
            self.answered += 1

    @property
    def value_s(self) -> float:
        """The loop delay now [s] (0 before any answer)."""
        return statistics.median(self._delays_s) if self._delays_s else 0.0


def commanded_accel(q_wxyz: np.ndarray, thrust: float, hover_thrust: float) -> np.ndarray:
    """a_c [m/s^2, NED] of an attitude + collective command (the thrust mapping's inverse:
    the collective scales the hover thrust's g)."""
    R = rot.quaternion_to_rotation(np.asarray(q_wxyz, float))
    return R @ np.array([0.0, 0.0, -GRAVITY_M_S2 * thrust / hover_thrust]) + _GRAVITY


def predict(
    nav: NavState,
    horizon_s: float,
    tau_s: np.ndarray,
    rate_commands: Sequence[tuple[float, np.ndarray]] = (),
    accel_commands: Sequence[tuple[float, np.ndarray]] = (),
) -> NavState:
    """``nav`` carried ``horizon_s`` ahead (module docstring). The commands in flight, in
    time order, as (time from which it is in effect [s], value): ``rate_commands`` omega_c
    [rad/s] (attitude configuration), ``accel_commands`` a_c [m/s^2] (position)."""
    if horizon_s <= 0.0:
        return nav
    p, v = nav.position_m.copy(), nav.velocity_m_s.copy()
    eta, omega = nav.euler_rad.copy(), nav.rates_rad_s.copy()
    f = nav.specific_force_m_s2
    n = max(1, math.ceil(horizon_s / PREDICT_STEP_S))
    h = horizon_s / n
    rates = _InEffect(rate_commands)
    accel = _InEffect(accel_commands)
    for i in range(n):
        t = nav.t_s + i * h
        omega_c, a_c = rates.at(t), accel.at(t)
        if omega_c is not None:
            omega = omega + (omega_c - omega) * (h / tau_s)
        if a_c is None:
            a_c = rot.euler_to_rotation(*eta) @ f + _GRAVITY
        p = p + h * v
        v = v + h * a_c
        eta = eta + h * (rot.euler_rate_matrix(eta[0], eta[1]) @ omega)
    eta[2] = rot.wrap_pi(eta[2])
    return dataclasses.replace(
        nav,
        t_s=nav.t_s + horizon_s,
        position_m=p,
        velocity_m_s=v,
        euler_rad=eta,
        q_wxyz=rot.euler_to_quaternion(*eta),
        rates_rad_s=omega,
    )


class _InEffect:
    """The value of time-ordered (from [s], value) commands in effect at a time."""

    def __init__(self, commands: Sequence[tuple[float, np.ndarray]]):
        self._commands = commands
        self._next = 0
        self._value: np.ndarray | None = None

    def at(self, t_s: float) -> np.ndarray | None:
        commands = self._commands
        while self._next < len(commands) and commands[self._next][0] <= t_s + 1e-9:
            self._value = commands[self._next][1]
            self._next += 1
        return self._value
