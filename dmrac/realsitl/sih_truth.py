"""PX4 SIH's ground truth from its ULog, in EKF2's local frame: the truth table of
:mod:`dmrac.metrics` for a flight against real PX4 SIH (``dmrac report RUN_DIR --truth
LOG.ulg``).

SIH publishes the simulated vehicle's true state (``vehicle_local_position_groundtruth``,
``vehicle_attitude_groundtruth``) and PX4's logger records it in SITL; none of it goes over
MAVLink. The true position is in SIH's own local frame (origin SIH_LOC_LAT0 / LON0 / H0,
the topic's ``ref_lat``, ``ref_lon`` [deg], ``ref_alt`` [m AMSL]); the companion flies in
EKF2's (LOCAL_POSITION_NED), whose origin is ``vehicle_local_position``'s reference point,
set from a GPS fix, metres away. One origin's place in the other's frame, on the local
tangent plane with PX4's Earth radius R:

  north = R (lat - lat0),  east = R cos(lat0) (lon - lon0),  down = alt0 - alt   (angles in rad)

(its error against PX4's own azimuthal projection is below 1e-6 of the distance). Times
are PX4's boot clock, which is the companion's ``t_s`` (the telemetry's time_boot_ms). Pure
math apart from :func:`read_truth`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dmrac.errors import UserError

#: PX4's CONSTANTS_RADIUS_OF_EARTH [m]
EARTH_RADIUS_M = 6371000.0
LOCAL_TRUTH = "vehicle_local_position_groundtruth"
ATTITUDE_TRUTH = "vehicle_attitude_groundtruth"
ESTIMATE = "vehicle_local_position"
TOPICS = (LOCAL_TRUTH, ATTITUDE_TRUTH, ESTIMATE)
#: the truth table's columns (a subset of the plant's TRUTH_COLUMNS, same names)
COLUMNS = ["t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz"]

Topic = dict[str, np.ndarray]


def local_ned_m(
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    alt_m: np.ndarray,
    ref_lat_deg: np.ndarray,
    ref_lon_deg: np.ndarray,
    ref_alt_m: np.ndarray,
) -> np.ndarray:
    """(north, east, down) [m] of the points (lat, lon [deg], alt [m]) from the reference
    point(s), on the local tangent plane (module docstring); shape (n, 3)."""
    lat0 = np.radians(ref_lat_deg)
    north = EARTH_RADIUS_M * (np.radians(lat_deg) - lat0)
    east = EARTH_RADIUS_M * np.cos(lat0) * (np.radians(lon_deg) - np.radians(ref_lon_deg))
    return np.column_stack([north, east, np.asarray(ref_alt_m) - np.asarray(alt_m)])


def _held(t_from: np.ndarray, t_at: np.ndarray) -> np.ndarray:
    """Index of the latest sample of ``t_from`` at or before each of ``t_at`` (-1: none)."""
    return np.searchsorted(t_from, t_at, side="right") - 1


def truth_table(
    local_truth: Topic, attitude_truth: Topic, estimate: Topic
) -> tuple[list[str], np.ndarray]:
    """The truth table (:data:`COLUMNS`) at the local truth's samples, in the frame of the
    estimate's reference point then in force; samples before EKF2 had one are left out.
    SIH's local truth is in a frame of its own (its own reference point, the topic's
    ``ref_lat``, ``ref_lon``, ``ref_alt``): it is moved by that point's place in EKF2's frame.
    Topics are ULog data: ``timestamp`` [us] and the fields by name."""
    t = local_truth["timestamp"] * 1e-6
    t_est = estimate["timestamp"] * 1e-6
    has_origin = (estimate["xy_global"] != 0) & (estimate["z_global"] != 0)
    i_ref = _held(t_est[has_origin], t)
    keep = i_ref >= 0
    ekf_ref = [estimate[k][has_origin][i_ref[keep]] for k in ("ref_lat", "ref_lon", "ref_alt")]
    sih_ref = [local_truth[k][keep] for k in ("ref_lat", "ref_lon", "ref_alt")]
    p = np.column_stack([local_truth[k][keep] for k in ("x", "y", "z")])
    p = p + local_ned_m(*sih_ref, *ekf_ref)
    v = np.column_stack([local_truth[k][keep] for k in ("vx", "vy", "vz")])
    t = t[keep]
    i_q = np.clip(_held(attitude_truth["timestamp"] * 1e-6, t), 0, None)
    q = np.column_stack([attitude_truth[f"q[{i}]"][i_q] for i in range(4)])
    table = np.column_stack([t, p, v, q]).astype(float)
    return list(COLUMNS), table[np.all(np.isfinite(table), axis=1)]


def newest_ulog(folder: Path) -> Path | None:
    """The ULog PX4 wrote last under ``folder`` (an instance's working folder), or None."""
    logs = sorted(folder.glob("**/*.ulg"), key=lambda p: p.stat().st_mtime)
    return logs[-1] if logs else None


def read_truth(path: Path) -> tuple[list[str], np.ndarray]:
    """The truth table of a PX4 SIH ULog (``pip install pyulog`` to read one)."""
    try:
        from pyulog import ULog
    except ImportError:
        raise UserError(
            f"truth {str(path)!r}: reading a PX4 ULog needs pyulog (pip install pyulog, or "
            "pip install 'dmrac[sih]')"
        ) from None
    try:
        log = ULog(str(path), list(TOPICS))
    except Exception as exc:  # pyulog raises whatever its parser meets
        raise UserError(f"truth {str(path)!r}: not a readable ULog ({exc})") from None
    found = {d.name: d.data for d in log.data_list if d.multi_id == 0}
    missing = [name for name in TOPICS if name not in found]
    if missing:
        raise UserError(
            f"truth {str(path)!r}: no {', '.join(missing)} in the log (a PX4 SIH flight's "
            "log has them; a real vehicle has no truth)"
        )
    names, data = truth_table(*(found[name] for name in TOPICS))
    if not len(data):
        raise UserError(f"truth {str(path)!r}: no finite true state while EKF2 had a local origin")
    return names, data
