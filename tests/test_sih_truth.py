"""PX4 SIH's logged truth put into EKF2's frame (pure math), and a file that is not a ULog
refused by name. The real log is read in tests/conformance/test_clients.py (real PX4)."""

from __future__ import annotations

import numpy as np
import pytest

from dmrac.errors import UserError
from dmrac.realsitl.sih_truth import COLUMNS, EARTH_RADIUS_M, local_ned_m, read_truth, truth_table

LAT0, LON0, ALT0 = 47.397742, 8.545594, 489.4  # SIH's default origin


def test_a_point_north_east_and_above_the_origin() -> None:
    d_lat = np.degrees(10.0 / EARTH_RADIUS_M)  # 10 m north
    d_lon = np.degrees(5.0 / (EARTH_RADIUS_M * np.cos(np.radians(LAT0))))  # 5 m east
    ned = local_ned_m(
        np.array([LAT0 + d_lat]), np.array([LON0 + d_lon]), np.array([ALT0 + 2.0]), LAT0, LON0, ALT0
    )
    assert ned[0] == pytest.approx([10.0, 5.0, -2.0], abs=1e-9)


def _topic(t_s: np.ndarray, **fields) -> dict[str, np.ndarray]:
    return {"timestamp": (np.asarray(t_s) * 1e6).astype(np.uint64), **fields}


def test_the_truth_is_moved_into_ekf2s_frame_from_its_first_origin_on() -> None:
    t = np.arange(0.0, 2.0, 0.02)
    n = len(t)
    sih = _topic(
        t,
        x=np.full(n, 1.0), y=np.full(n, -2.0), z=np.full(n, -3.0),
        vx=np.full(n, 0.5), vy=np.zeros(n), vz=np.zeros(n),
        ref_lat=np.full(n, LAT0), ref_lon=np.full(n, LON0), ref_alt=np.full(n, ALT0),
    )  # fmt: skip
    q = np.array([0.9, 0.1, 0.2, 0.3]) / np.linalg.norm([0.9, 0.1, 0.2, 0.3])
    att = _topic(t, **{f"q[{i}]": np.full(n, q[i]) for i in range(4)})
    # EKF2's origin, set at t = 1 s: 2 m south of SIH's and 0.5 m higher
    t_est = np.arange(0.0, 2.0, 0.008)
    m = len(t_est)
    set_ = t_est >= 1.0
    estimate = _topic(
        t_est,
        ref_lat=np.where(set_, LAT0 - np.degrees(2.0 / EARTH_RADIUS_M), np.nan),
        ref_lon=np.full(m, LON0),
        ref_alt=np.where(set_, ALT0 + 0.5, np.nan),
        xy_global=set_.astype(np.uint8),
        z_global=set_.astype(np.uint8),
    )
    names, data = truth_table(sih, att, estimate)
    assert names == COLUMNS
    assert data[:, 0].min() >= 1.0 and len(data) == np.count_nonzero(t >= 1.0)
    col = {c: data[:, i] for i, c in enumerate(names)}
    # SIH's point (1, -2, -3) seen from an origin 2 m south and 0.5 m up
    assert col["x_m"] == pytest.approx(3.0, abs=1e-6)
    assert col["y_m"] == pytest.approx(-2.0, abs=1e-6)
    assert col["z_m"] == pytest.approx(-2.5, abs=1e-6)
    assert col["vx_m_s"] == pytest.approx(0.5)
    assert np.column_stack([col[k] for k in ("qw", "qx", "qy", "qz")]) == pytest.approx(
        np.tile(q, (len(data), 1))
    )


def test_a_file_that_is_not_a_ulog_is_refused_by_name(tmp_path) -> None:
    bad = tmp_path / "flight.ulg"
    bad.write_bytes(b"not a log")
    with pytest.raises(UserError, match="flight.ulg.*not a readable ULog"):
        read_truth(bad)
