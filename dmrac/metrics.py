"""Flight metrics: the one definition of every error figure ``dmrac fly``, ``dmrac demo`` and
``dmrac experiment`` report. Pure functions over tables, no I/O.

Tables are ``(names, data)``: column names and a float array with one row per sample.
    steps   the companion's record (one row per telemetry frame, :mod:`dmrac.companion.record`):
            ``t_s``, the reference ``ref_p0..2`` [m], the attitude target ``att_ref_q0..3``
            and its Euler angles ``att_ref0..2`` [rad], the estimate ``est_p0..2``,
            ``est_euler0..2``, the core's reference-model state ``ctl_x_rm0..``, the commands
            ``cmd_rates0..2`` [rad/s] or ``cmd_q0..3``
    truth   the plant's TRUE states (one row per physics step, ``TRUTH_COLUMNS``): ``t_s``,
            ``x_m, y_m, z_m`` (NED) [m], ``qw, qx, qy, qz`` (body -> NED)
Window: ``window_s = (t0, t1)`` [s, telemetry time], both ends included; the caller takes it
from the fly phase (after its settling skip; a run summary's ``metrics_window_s``).
Held reference: at each truth sample the companion's frame in force is the latest frame at
or before it, so truth-based figures compare the vehicle with what the companion flew against.

Per run, by key (conventions of :mod:`dmrac.rotations`):

  rms_position_error_m, max_position_error_m
      |p - p_ref| over the window: p from the truth at every truth sample, or from the EKF
      estimate at every frame when there is no truth (``error_source`` says which).
  rms_attitude_angle_to_target_rad                                   (:func:`tracking_metrics`)
      RMS of the rotation angle between the vehicle's attitude and the attitude target the
      companion computed at that frame (``att_ref_q``: the outer loop's target in the attitude
      configuration, the commanded attitude in the position configuration); frames without a
      target are left out. From the truth, or the estimate as above.
  rms_euler_error_to_inner_reference_rad                                (:func:`study_metrics`)
      RMS over truth samples of |wrap_pi(eta - eta_ref)| (roll, pitch, yaw together) against
      the reference the inner loop tracks: in the attitude configuration the core's reference
      model x_rm (roll, pitch, yaw); in the position configuration (whose reference model is
      translational) the commanded attitude, which the autopilot's attitude loop tracks.
  time_above_0p5m_s
      simulated time with the TRUE |p - p_ref| > 0.5 m.
  rms_command
      RMS |body-rate command| [rad/s] over the window's frames: sent in the attitude
      configuration; in the position configuration the rate of the commanded attitude (angle
      between consecutive commands / dt), so both read in the same unit.

Before these names, both attitude figures were called ``rms_attitude_error_rad``: in a run's
summary.json the first, in the study's runs.json / summary.json (and docs/results/*.json)
the second.

Per controller over seeds: :func:`aggregate`, the mean and the half-width of its 95 %
Student-t confidence interval (``None`` for a single seed, where it is undefined).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

from dmrac import rotations as rot

Table = tuple[list[str], np.ndarray]

#: the per-run figures of the study, in the order of its tables
STUDY_METRICS = (
    "rms_position_error_m",
    "max_position_error_m",
    "rms_euler_error_to_inner_reference_rad",
    "time_above_0p5m_s",
    "rms_command",
)
ERROR_THRESHOLD_M = 0.5
_NO_TRACKING = ("rms_position_error_m", "max_position_error_m", "rms_attitude_angle_to_target_rad")


def columns(table: Table, *cols: str) -> np.ndarray:
    """The named columns, side by side (NaN for a column the table lacks)."""
    names, data = table
    return np.column_stack(
        [data[:, names.index(c)] if c in names else np.full(len(data), np.nan) for c in cols]
    )


def _cols(table: Table, prefix: str, count: int) -> np.ndarray:
    names, data = table
    return data[:, [names.index(f"{prefix}{i}") for i in range(count)]]


def inner_reference_prefix(configuration: str) -> str:
    """Steps columns of the attitude reference the inner loop tracks (see the legend)."""
    return "ctl_x_rm" if configuration == "attitude" else "att_ref"


def _truth_in_window(steps: Table, truth: Table, t0: float, t1: float):
    """(held frame index, TRUE position, TRUE quaternion, truth times) of the samples in
    [t0, t1]."""
    names, data = steps
    t = data[:, names.index("t_s")]
    tn, td = truth
    tt = td[:, tn.index("t_s")]
    sel = (tt >= t0) & (tt <= t1)
    idx = np.clip(np.searchsorted(t, tt[sel], side="right") - 1, 0, len(t) - 1)
    pos = td[sel][:, [tn.index(c) for c in ("x_m", "y_m", "z_m")]]
    quat = td[sel][:, [tn.index(c) for c in ("qw", "qx", "qy", "qz")]]
    return idx, pos, quat, tt[sel]


def _position_errors(steps: Table, idx: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return np.linalg.norm(pos - columns(steps, "ref_p0", "ref_p1", "ref_p2")[idx], axis=1)


def tracking_metrics(
    steps: Table, truth: Table | None, window_s: tuple[float, float] | None
) -> dict[str, float | str | list[float]]:
    """Position error and attitude angle to target over ``window_s`` (a run's summary).

    No window (the run never flew): NaN figures, ``error_source: none``.
    """
    if window_s is None:
        return {**dict.fromkeys(_NO_TRACKING, math.nan), "error_source": "none"}
    t0, t1 = window_s
    if truth is not None:
        idx, pos, quat, _ = _truth_in_window(steps, truth, t0, t1)
        source = "truth"
    else:
        names, data = steps
        t = data[:, names.index("t_s")]
        sel = (t >= t0) & (t <= t1)
        idx = np.flatnonzero(sel)
        pos = columns(steps, "est_p0", "est_p1", "est_p2")[sel]
        eul = columns(steps, "est_euler0", "est_euler1", "est_euler2")[sel]
        quat = np.array([rot.euler_to_quaternion(*e) for e in eul]).reshape(-1, 4)
        source = "estimate"
    if len(idx) == 0:
        return {**dict.fromkeys(_NO_TRACKING, math.nan), "error_source": source}
    e_p = _position_errors(steps, idx, pos)
    q_target = columns(steps, "att_ref_q0", "att_ref_q1", "att_ref_q2", "att_ref_q3")[idx]
    ok = np.all(np.isfinite(q_target), axis=1)
    e_att = np.array(
        [rot.attitude_error_angle(a, b) for a, b in zip(quat[ok], q_target[ok], strict=True)]
    )
    return {
        "rms_position_error_m": float(np.sqrt(np.mean(e_p**2))),
        "max_position_error_m": float(np.max(e_p)),
        "rms_attitude_angle_to_target_rad": (
            float(np.sqrt(np.mean(e_att**2))) if e_att.size else math.nan
        ),
        "error_source": source,
        "metrics_window_s": [float(t0), float(t1)],
    }


def study_metrics(
    steps: Table, truth: Table, window_s: tuple[float, float] | None, configuration: str
) -> dict[str, float]:
    """The :data:`STUDY_METRICS` of one run from its truth (NaN when it never flew)."""
    if window_s is None:
        return dict.fromkeys(STUDY_METRICS, math.nan)
    names, data = steps
    t0, t1 = window_s
    t = data[:, names.index("t_s")]
    frames = np.flatnonzero((t >= t0) & (t <= t1))
    idx, pos, quat, tt = _truth_in_window(steps, truth, t0, t1)
    if len(frames) < 2 or len(tt) == 0:
        return dict.fromkeys(STUDY_METRICS, math.nan)
    e_p = _position_errors(steps, idx, pos)
    dt_truth = np.diff(tt, append=tt[-1])

    out = {
        "rms_position_error_m": float(np.sqrt(np.mean(e_p**2))),
        "max_position_error_m": float(np.max(e_p)),
        "rms_euler_error_to_inner_reference_rad": math.nan,
        "time_above_0p5m_s": float(np.sum(dt_truth[e_p > ERROR_THRESHOLD_M])),
        "rms_command": math.nan,
    }
    prefix = inner_reference_prefix(configuration)
    if f"{prefix}0" not in names:  # a position setpoint: the autopilot's own loops
        return out
    euler = np.array([rot.quaternion_to_euler(q) for q in quat])
    eta_ref = _cols(steps, prefix, 3)[idx]
    e_att = rot.wrap_pi(euler - eta_ref)

    if configuration == "attitude":
        rates = _cols(steps, "cmd_rates", 3)[frames]
    else:
        q_cmd = _cols(steps, "cmd_q", 4)[frames]
        dt = np.diff(t[frames])
        angle = np.array(
            [rot.attitude_error_angle(a, b) for a, b in zip(q_cmd[:-1], q_cmd[1:], strict=True)]
        )
        rates = (angle / dt)[:, None]
    out["rms_euler_error_to_inner_reference_rad"] = float(
        np.sqrt(np.mean(np.sum(e_att**2, axis=1)))
    )
    out["rms_command"] = float(np.sqrt(np.mean(np.sum(rates**2, axis=1))))
    return out


def mean_ci95(values: Sequence[float]) -> dict[str, float | None]:
    """Mean and the half-width of the 95 % Student-t interval (None for one value)."""
    x = np.asarray([v for v in values if math.isfinite(v)], float)
    if x.size == 0:
        return {"mean": None, "ci95": None}
    if x.size == 1:
        return {"mean": float(x[0]), "ci95": None}
    half = stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)
    return {"mean": float(x.mean()), "ci95": float(half)}


def aggregate(per_run: Sequence[dict[str, float]]) -> dict[str, dict[str, float | None]]:
    """``{metric: {"mean", "ci95"}}`` of the :data:`STUDY_METRICS` over one controller's runs."""
    return {m: mean_ci95([r[m] for r in per_run]) for m in STUDY_METRICS}
