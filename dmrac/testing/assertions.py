"""Assertions for closed-loop tests, as plain functions over the harness's records.

    log = sitl.truth_log()
    assert_tracked(log, reference, rms_m=0.3, max_m=0.8, between_s=(5.0, 25.0))
    assert_landed_disarmed(sitl.truth())
    assert_never_entered(sitl.mode_log(), "LAND")

Legend: e(t) = p(t) - r(t), the true position minus the reference (NED, m), over the
selected ``axes``; rms = sqrt(mean |e|^2), max = max |e| over the truth rows in the window.
Each raises AssertionError saying what was measured against what was allowed. Pure: no
plant, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from dmrac.testing.records import ModeChange, Truth, TruthLog

_AXES = {"n": 0, "e": 1, "d": 2}
LANDED_SPEED_M_S = 0.3  # at rest on the ground: slower than this


@dataclass(frozen=True)
class TrackingError:
    """What :func:`assert_tracked` measured."""

    rms_m: float
    max_m: float
    max_at_s: float
    samples: int


def _reference_positions(reference, t: np.ndarray) -> np.ndarray:
    """``reference`` at times ``t``: a callable ``r(t_s) -> (3,)`` or rows ``(t, n, e, d)``
    (linear interpolation; held constant outside its span)."""
    if callable(reference):
        out = np.array([np.asarray(reference(float(ti)), dtype=float) for ti in t])
        if out.shape != (len(t), 3):
            raise ValueError(f"reference(t) must give 3 NED coordinates, got shape {out.shape}")
        return out
    table = np.asarray(reference, dtype=float)
    if table.ndim != 2 or table.shape[1] != 4 or len(table) == 0:
        raise ValueError(
            f"reference rows must be (t_s, north_m, east_m, down_m), got shape {table.shape}"
        )
    if np.any(np.diff(table[:, 0]) < 0):
        raise ValueError("reference rows must be sorted by time")
    return np.column_stack([np.interp(t, table[:, 0], table[:, k]) for k in (1, 2, 3)])


def assert_tracked(
    truth_log: TruthLog,
    reference: Callable[[float], Sequence[float]] | np.ndarray,
    *,
    rms_m: float | None = None,
    max_m: float | None = None,
    between_s: tuple[float, float] | None = None,
    axes: str = "ned",
) -> TrackingError:
    """The vehicle followed ``reference`` within ``rms_m`` (RMS) and ``max_m`` (worst case).

    ``between_s`` limits the check to a window of simulated time (e.g. after the climb);
    ``axes`` picks the coordinates compared (``"ne"``: horizontal only). Returns the
    measured :class:`TrackingError`.
    """
    if rms_m is None and max_m is None:
        raise ValueError("assert_tracked: give rms_m, max_m or both")
    if not axes or any(a not in _AXES for a in axes):
        raise ValueError(f"assert_tracked axes {axes!r}: use letters of 'ned'")
    log = truth_log if between_s is None else truth_log.between(*between_s)
    window = "" if between_s is None else f" in t = [{between_s[0]:g}, {between_s[1]:g}] s"
    if len(log) == 0:
        raise AssertionError(f"assert_tracked: no truth rows{window}")
    t = log.time_s
    cols = [_AXES[a] for a in axes]
    err = (log.position_ned_m - _reference_positions(reference, t))[:, cols]
    dist = np.linalg.norm(err, axis=1)
    worst = int(np.argmax(dist))
    measured = TrackingError(
        rms_m=float(math.sqrt(np.mean(dist**2))),
        max_m=float(dist[worst]),
        max_at_s=float(t[worst]),
        samples=len(t),
    )
    problems = []
    if rms_m is not None and not measured.rms_m <= rms_m:
        problems.append(f"RMS error {measured.rms_m:.3f} m > {rms_m:g} m")
    if max_m is not None and not measured.max_m <= max_m:
        problems.append(f"max error {measured.max_m:.3f} m > {max_m:g} m")
    if problems:
        raise AssertionError(
            f"reference not tracked ({axes}){window}: " + ", ".join(problems) + f" (worst "
            f"{measured.max_m:.3f} m at t={measured.max_at_s:.2f} s, {measured.samples} rows)"
        )
    return measured


def assert_landed_disarmed(
    truth: Truth,
    *,
    near_ned_m: Sequence[float] | None = None,
    within_m: float = 1.0,
    max_speed_m_s: float = LANDED_SPEED_M_S,
) -> None:
    """The vehicle is on the ground, at rest and disarmed (and, with ``near_ned_m``,
    within ``within_m`` horizontally of that point)."""
    problems = []
    if not truth.landed:
        problems.append(f"not on the ground (altitude {truth.altitude_m:.2f} m)")
    if truth.armed:
        problems.append("still armed")
    if not truth.speed_m_s <= max_speed_m_s:
        problems.append(f"moving at {truth.speed_m_s:.2f} m/s (> {max_speed_m_s:g})")
    if near_ned_m is not None:
        target = np.asarray(near_ned_m, dtype=float)
        off = float(np.linalg.norm(truth.position_ned_m[:2] - target[:2]))
        if not off <= within_m:
            problems.append(f"{off:.2f} m from ({target[0]:g}, {target[1]:g}) (> {within_m:g})")
    if problems:
        raise AssertionError(
            "not landed and disarmed: " + "; ".join(problems) + f" [{truth.describe()}]"
        )


def _mode_name(mode) -> str:
    return mode if isinstance(mode, str) else getattr(mode, "name", str(mode))


def assert_never_entered(
    mode_log: Sequence[ModeChange],
    mode,
    *,
    between_s: tuple[float, float] | None = None,
) -> None:
    """``mode`` (a name such as ``"LAND"``, or a FlightMode) was never in force, at any
    instant of the run or of the window ``between_s`` of simulated time."""
    name = _mode_name(mode)
    start, end = (-math.inf, math.inf) if between_s is None else between_s
    if not mode_log:
        raise ValueError("assert_never_entered: empty mode log")
    for i, change in enumerate(mode_log):
        until = mode_log[i + 1].time_s if i + 1 < len(mode_log) else math.inf
        if change.mode == name and change.time_s <= end and until > start:
            window = "" if between_s is None else f" (checked t = [{start:g}, {end:g}] s)"
            history = ", ".join(f"{c.mode}@{c.time_s:.2f}s" for c in mode_log)
            raise AssertionError(
                f"entered {name} at t={change.time_s:.2f} s{window}; modes: {history}"
            )
