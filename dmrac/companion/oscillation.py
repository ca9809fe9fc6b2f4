"""Attitude limit-cycle detector: the vehicle rocking on roll and pitch while it flies.

Symbols:
  p, q       estimated body roll and pitch rates [rad/s]
  W          the window [s]: the detector judges the last W seconds of samples
  rms        sqrt(mean(p^2 + q^2)) over the window [rad/s]
  f          the rocking's frequency [Hz]: zero crossings of the mean-removed rate of the
             axis with the larger RMS, / (2 x the window's span)

A limit cycle is a sustained, periodic rocking: ``rms`` above the threshold and ``f``
within [F_MIN_HZ, F_MAX_HZ]. A manoeuvre (a step, the circle's start at speed) swings the
rates as much for a second or two but crosses zero once or twice in W, so it reads as a
frequency below F_MIN_HZ. The companion's loops limit-cycle where the autopilot's attitude
response is slower than they assume (docs/results.md: PX4 SIH with 2-3x its inertia on
PX4's default rate gains rocked at 0.7-1.1 Hz, 13-27 deg RMS of roll). After a detection
the window starts empty: the next one judges samples taken after it. Pure logic: no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

#: the band of a limit cycle [Hz]; slower swings are manoeuvres, faster ones vibration
F_MIN_HZ = 0.3
F_MAX_HZ = 3.0
#: the window counts as full once its samples span this share of W (frames come at the
#: telemetry rate, not exactly W apart)
FULL_SHARE = 0.95


@dataclass(frozen=True)
class Oscillation:
    """One detection: at telemetry time ``t_s`` [s], ``rms_rad_s`` of p, q over the
    window and its frequency ``frequency_hz``."""

    t_s: float
    rms_rad_s: float
    frequency_hz: float


def zero_crossings(x: np.ndarray) -> int:
    """Sign changes of ``x`` (exact zeros carry the previous sign)."""
    signs = np.sign(x)
    nonzero = signs[signs != 0]
    return int(np.count_nonzero(nonzero[1:] != nonzero[:-1]))


class OscillationMonitor:
    """Feed it every airborne frame's body rates; :meth:`update` returns an
    :class:`Oscillation` when the last ``window_s`` hold a limit cycle above
    ``rms_threshold_rad_s`` (0: never). The window's sum of p^2 + q^2 is kept as samples
    come and go, so a frame below the threshold costs O(1); the frequency is only counted
    over a window above it."""

    def __init__(self, rms_threshold_rad_s: float, window_s: float):
        self.threshold = float(rms_threshold_rad_s)
        self.window_s = float(window_s)
        self._samples: deque[tuple[float, float, float]] = deque()
        self._sum_sq = 0.0  # sum of p^2 + q^2 over the samples held [rad^2/s^2]

    def _clear(self) -> None:
        self._samples.clear()
        self._sum_sq = 0.0

    def update(self, t_s: float, rates_rad_s: np.ndarray) -> Oscillation | None:
        if self.threshold <= 0.0:
            return None
        samples = self._samples
        p, q = float(rates_rad_s[0]), float(rates_rad_s[1])
        samples.append((t_s, p, q))
        self._sum_sq += p * p + q * q
        while samples[0][0] < t_s - self.window_s:
            _, p_old, q_old = samples.popleft()
            self._sum_sq -= p_old * p_old + q_old * q_old
        span_s = t_s - samples[0][0]
        if span_s < FULL_SHARE * self.window_s:
            return None
        rms = math.sqrt(max(self._sum_sq, 0.0) / len(samples))
        if rms <= self.threshold:
            return None
        pq = np.array([(p, q) for _, p, q in samples])
        axis = int(np.argmax(np.std(pq, axis=0)))
        swing = pq[:, axis] - np.mean(pq[:, axis])
        frequency_hz = zero_crossings(swing) / (2.0 * span_s)
        if not F_MIN_HZ <= frequency_hz <= F_MAX_HZ:
            return None
        self._clear()
        return Oscillation(t_s, rms, frequency_hz)
