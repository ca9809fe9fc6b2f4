"""The study's statistics over seeds: per-controller summaries and paired comparisons. Pure.

Legend:
  x_s        a controller's metric on seed s (s over the held-out evaluation seeds)
  d_s        x_s - y_s, the paired difference against the reference controller (DMRAC of
             the same configuration) on the same seed
  capped     a diverged run (fly phase incomplete, or RMS above the cap) counts with the
             cap as its position error, and is listed, never dropped
  ci95       bootstrap: the 2.5 / 97.5 % percentiles of the mean of ``BOOTSTRAP`` resamples
             of the seeds (seeded, so a summary repeats); for one controller's mean the
             half-width of the Student-t interval as before (:func:`dmrac.metrics.mean_ci95`)
  p          two-sided Wilcoxon signed-rank test of d_s (exact for small samples; 1.0 when
             every difference is 0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

from dmrac.metrics import mean_ci95

BOOTSTRAP = 10_000
BOOTSTRAP_SEED = 13
#: position-error metrics a diverged run counts with the cap
CAPPED = ("rms_position_error_m", "max_position_error_m")


def capped(value: float, flew: bool, cap: float) -> tuple[float, bool]:
    """(value to count, diverged?) for a position-error figure: the cap when the run did
    not fly its trajectory or its figure is not finite or above the cap."""
    if not flew or not math.isfinite(value) or value > cap:
        return cap, True
    return value, False


def summary_cell(per_seed: Sequence[float]) -> dict:
    """``{mean, ci95, per_seed}``: mean and the t interval's half-width over the finite
    values, and every seed's value (None where not finite)."""
    cell = mean_ci95(list(per_seed))
    cell["per_seed"] = [float(v) if math.isfinite(v) else None for v in per_seed]
    return cell


def bootstrap_ci(d: np.ndarray, resamples: int = BOOTSTRAP, seed: int = BOOTSTRAP_SEED):
    """[low, high] percentile interval (95 %) of the mean of ``d``."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(d), size=(resamples, len(d)))
    means = d[idx].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return [float(low), float(high)]


def paired(x: Sequence[float], y: Sequence[float]) -> dict:
    """Paired comparison of x against the reference y (same seeds, same order):
    ``{mean_diff, ci95: [low, high], p, rel_diff, n}``; rel_diff = mean(x - y) / mean(y)
    (-0.25: x is 25 % below the reference). Seeds where either is not finite are left out
    (and counted in ``n``)."""
    a, b = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    if d.size == 0:
        return {"mean_diff": None, "ci95": None, "p": None, "rel_diff": None, "n": 0}
    mean_b = float(b[ok].mean())
    if np.all(d == 0.0):
        p = 1.0
    elif d.size < 2:
        p = None
    else:
        p = float(stats.wilcoxon(d).pvalue)
    return {
        "mean_diff": float(d.mean()),
        "ci95": bootstrap_ci(d) if d.size > 1 else None,
        "p": p,
        "rel_diff": float(d.mean() / mean_b) if mean_b != 0.0 else None,
        "n": int(d.size),
    }


def first_failure(values: Sequence[float], failed: Sequence[bool]) -> float | None:
    """The first sweep value whose point failed (None: none did)."""
    for value, bad in zip(values, failed, strict=True):
        if bad:
            return float(value)
    return None
