"""What a test reads from the SITL harness: the true state, its log, the mode changes.

Units: SI; positions in the autopilot's local NED frame (m; ``altitude_m`` is the height
above the ground, up),
quaternions body (FRD) -> NED as (w, x, y, z), times in simulated seconds since start.
Pure data: no plant, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Truth:
    """The true state of the simulated vehicle at ``time_s`` (what no sensor reports).
    ``position_ned_m`` is in the autopilot's local frame (the frame of LOCAL_POSITION_NED and
    of a client's setpoints: the PX4 personality's z at rest is not 0)."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    q_wxyz: np.ndarray
    euler_rad: np.ndarray  # roll, pitch, yaw (ZYX)
    omega_body_rad_s: np.ndarray
    wind_ned_m_s: np.ndarray
    armed: bool
    landed: bool
    mode: str  # the autopilot's mode name, e.g. "OFFBOARD", "HOLD", "LAND"
    ground_down_m: float = 0.0  # the ground's local z (the frame's offset at rest)

    @property
    def altitude_m(self) -> float:
        """Height above the ground [m]."""
        return self.ground_down_m - float(self.position_ned_m[2])

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.velocity_ned_m_s))

    def describe(self) -> str:
        n, e, d = (float(v) for v in self.position_ned_m)
        state = "armed" if self.armed else "disarmed"
        where = "on the ground" if self.landed else "in the air"
        return (
            f"t={self.time_s:.2f} s, NED ({n:.2f}, {e:.2f}, {d:.2f}) m, "
            f"{self.speed_m_s:.2f} m/s, {self.mode}, {state}, {where}"
        )


@dataclass(frozen=True)
class ModeChange:
    """From ``time_s`` on, the autopilot was in ``mode`` (and armed or not)."""

    time_s: float
    mode: str
    armed: bool


class TruthLog:
    """The true state at every physics step: rows of ``columns`` (the plant's TRUTH_COLUMNS)."""

    def __init__(self, rows: np.ndarray, columns: Sequence[str]):
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or (rows.size and rows.shape[1] != len(columns)):
            raise ValueError(f"truth rows of shape {rows.shape} for {len(columns)} columns")
        self.rows = rows
        self.columns = list(columns)
        self._index = {name: i for i, name in enumerate(self.columns)}

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def column(self, name: str) -> np.ndarray:
        if name not in self._index:
            raise KeyError(f"truth column {name!r}: known columns {self.columns}")
        return self.rows[:, self._index[name]]

    def _block(self, *names: str) -> np.ndarray:
        return np.column_stack([self.column(n) for n in names])

    @property
    def time_s(self) -> np.ndarray:
        return self.column("t_s")

    @property
    def position_ned_m(self) -> np.ndarray:
        return self._block("x_m", "y_m", "z_m")

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        return self._block("vx_m_s", "vy_m_s", "vz_m_s")

    @property
    def landed(self) -> np.ndarray:
        return self.column("landed") > 0.5

    def between(self, start_s: float = -math.inf, end_s: float = math.inf) -> TruthLog:
        """The rows with ``start_s <= t <= end_s``."""
        t = self.time_s
        return TruthLog(self.rows[(t >= start_s) & (t <= end_s)], self.columns)
