"""Reference trajectories with analytic derivatives, in local NED.

Symbols:
  t        time since the trajectory started [s]
  p_r      reference position, NED [m];  v_r = dp_r/dt [m/s];  a_r = dv_r/dt [m/s^2]
  psi_r    reference yaw [rad] (constant here; yaw rate 0)
  c        centre, NED [m] (north, east of home; down = -altitude)
  w        angular rate of a periodic path, 2 pi / period [rad/s]
  s(tau)   rest-to-rest quintic 10 tau^3 - 15 tau^4 + 6 tau^5, tau in [0, 1]: zero
           velocity and acceleration at both ends (the minimum-jerk segment)

Every trajectory is a pure function of t; after ``duration_s`` it holds its last point.
Pure math: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dmrac.companion.config import TRAJECTORIES, TrajectoryConfig
from dmrac.errors import UserError


@dataclass(frozen=True)
class Reference:
    """The reference at one instant: position, velocity, acceleration (NED, SI) and yaw."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    accel_m_s2: np.ndarray
    yaw_rad: float


def quintic(tau: float) -> tuple[float, float, float]:
    """s, ds/dtau, d2s/dtau2 of the rest-to-rest quintic, tau clamped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    t2, t3 = tau * tau, tau * tau * tau
    return (
        10 * t3 - 15 * t3 * tau + 6 * t3 * t2,
        30 * t2 - 60 * t3 + 30 * t3 * tau,
        60 * tau - 180 * t2 + 120 * t3,
    )


class Trajectory:
    """Base: ``reference(t)`` for t >= 0; ``duration_s``; ``start`` = reference(0)."""

    duration_s: float
    yaw_rad: float

    def reference(self, t_s: float) -> Reference:
        raise NotImplementedError

    @property
    def start_m(self) -> np.ndarray:
        return self.reference(0.0).position_m


def _ref(p, v, a, yaw) -> Reference:
    return Reference(np.asarray(p, float), np.asarray(v, float), np.asarray(a, float), yaw)


class Segment(Trajectory):
    """Rest-to-rest quintic from ``p0`` to ``p1`` over ``duration_s``."""

    def __init__(self, p0: np.ndarray, p1: np.ndarray, duration_s: float, yaw_rad: float = 0.0):
        self.p0 = np.asarray(p0, float)
        self.delta = np.asarray(p1, float) - self.p0
        self.duration_s = float(duration_s)
        self.yaw_rad = yaw_rad

    @classmethod
    def at_speed(cls, p0, p1, speed_m_s: float, yaw_rad: float = 0.0, min_s: float = 0.5):
        """Segment whose mean speed is ``speed_m_s`` (peak 1.875 x that)."""
        dist = float(np.linalg.norm(np.asarray(p1, float) - np.asarray(p0, float)))
        return cls(p0, p1, max(dist / speed_m_s, min_s), yaw_rad)

    def reference(self, t_s: float) -> Reference:
        T = self.duration_s
        s, ds, dds = quintic(t_s / T)
        if t_s >= T or t_s <= 0.0:
            ds = dds = 0.0
        return _ref(
            self.p0 + s * self.delta, ds / T * self.delta, dds / T**2 * self.delta, self.yaw_rad
        )


class Hover(Trajectory):
    def __init__(self, center_m: np.ndarray, duration_s: float, yaw_rad: float = 0.0):
        self.center = np.asarray(center_m, float)
        self.duration_s = duration_s
        self.yaw_rad = yaw_rad

    def reference(self, t_s: float) -> Reference:
        z = np.zeros(3)
        return _ref(self.center, z, z, self.yaw_rad)


class Step(Trajectory):
    """Hover at ``center``, then at ``step_time_s`` a quintic move by ``step_m`` over ``rise_s``."""

    def __init__(self, center_m, step_m, step_time_s, rise_s, duration_s, yaw_rad=0.0):
        self.segment = Segment(center_m, np.asarray(center_m, float) + step_m, rise_s, yaw_rad)
        self.step_time_s = step_time_s
        self.duration_s = max(duration_s, step_time_s + rise_s)
        self.yaw_rad = yaw_rad

    def reference(self, t_s: float) -> Reference:
        return self.segment.reference(t_s - self.step_time_s)


class _Periodic(Trajectory):
    """A closed path of radius R about c, flown ``laps`` times at w = 2 pi / period."""

    def __init__(self, center_m, radius_m, period_s, laps, yaw_rad=0.0):
        self.center = np.asarray(center_m, float)
        self.radius = radius_m
        self.w = 2 * math.pi / period_s
        self.period_s = period_s
        self.duration_s = laps * period_s
        self.yaw_rad = yaw_rad


class Circle(_Periodic):
    """p_r = c + R [cos wt, sin wt, 0]: clockwise seen from above (north -> east)."""

    def reference(self, t_s: float) -> Reference:
        t = min(t_s, self.duration_s)
        R, w = self.radius, self.w
        c, s = math.cos(w * t), math.sin(w * t)
        moving = 0.0 <= t_s < self.duration_s
        v = [-R * w * s, R * w * c, 0.0] if moving else [0.0, 0.0, 0.0]
        a = [-R * w * w * c, -R * w * w * s, 0.0] if moving else [0.0, 0.0, 0.0]
        return _ref(self.center + [R * c, R * s, 0.0], v, a, self.yaw_rad)


class Figure8(_Periodic):
    """Lemniscate of Gerono: p_r = c + [R sin wt, (R/2) sin 2wt, -h(t)]; starts at the centre.

    h(t) = (H/2)(1 - cos w_h t) climbs by the swing H and back over the period 2 pi / w_h
    (H = 0: level).
    """

    def __init__(self, center_m, radius_m, period_s, laps, yaw_rad=0.0, swing_m=0.0, swing_s=30.0):
        super().__init__(center_m, radius_m, period_s, laps, yaw_rad)
        self.swing = swing_m
        self.w_h = 2 * math.pi / swing_s

    def reference(self, t_s: float) -> Reference:
        t = min(t_s, self.duration_s)
        R, w = self.radius, self.w
        H, wh = 0.5 * self.swing, self.w_h
        moving = 0.0 <= t_s < self.duration_s
        p = [R * math.sin(w * t), 0.5 * R * math.sin(2 * w * t), -H * (1 - math.cos(wh * t))]
        v = [R * w * math.cos(w * t), R * w * math.cos(2 * w * t), -H * wh * math.sin(wh * t)]
        a = [
            -R * w * w * math.sin(w * t),
            -2 * R * w * w * math.sin(2 * w * t),
            -H * wh * wh * math.cos(wh * t),
        ]
        if not moving:
            v = a = [0.0, 0.0, 0.0]
        return _ref(self.center + p, v, a, self.yaw_rad)


class Waypoints(Trajectory):
    """Rest-to-rest quintic segments through ``points`` (NED) at mean speed ``speed_m_s``."""

    def __init__(self, points: np.ndarray, speed_m_s: float, yaw_rad: float = 0.0):
        pts = np.asarray(points, float)
        self.segments = [
            Segment.at_speed(a, b, speed_m_s, yaw_rad)
            for a, b in zip(pts[:-1], pts[1:], strict=True)
        ]
        self.starts = np.cumsum([0.0] + [s.duration_s for s in self.segments])
        self.duration_s = float(self.starts[-1])
        self.yaw_rad = yaw_rad

    def reference(self, t_s: float) -> Reference:
        i = int(np.searchsorted(self.starts, t_s, side="right")) - 1
        i = min(max(i, 0), len(self.segments) - 1)
        return self.segments[i].reference(t_s - self.starts[i])


class Shifted(Trajectory):
    """``inner`` moved by ``offset_m`` (NED): a trajectory relative to the take-off point,
    flown in the autopilot's local frame."""

    def __init__(self, inner: Trajectory, offset_m: np.ndarray):
        self.inner = inner
        self.offset_m = np.asarray(offset_m, float)
        self.duration_s = inner.duration_s
        self.yaw_rad = inner.yaw_rad

    def reference(self, t_s: float) -> Reference:
        ref = self.inner.reference(t_s)
        return Reference(
            ref.position_m + self.offset_m, ref.velocity_m_s, ref.accel_m_s2, ref.yaw_rad
        )


def from_config(cfg: TrajectoryConfig) -> Trajectory:
    """The trajectory ``cfg`` names, centred at ``(north, east, -altitude)``."""
    center = np.array([cfg.center_ne_m[0], cfg.center_ne_m[1], -cfg.altitude_m])
    yaw = cfg.yaw_rad
    if cfg.name == "hover":
        return Hover(center, cfg.duration_s, yaw)
    if cfg.name == "step":
        return Step(
            center, np.array(cfg.step_ne_d_m), cfg.step_time_s, cfg.rise_s, cfg.duration_s, yaw
        )
    if cfg.name == "circle":
        return Circle(center, cfg.radius_m, cfg.period_s, cfg.laps, yaw)
    if cfg.name == "figure8":
        return Figure8(
            center,
            cfg.radius_m,
            cfg.period_s,
            cfg.laps,
            yaw,
            cfg.altitude_swing_m,
            cfg.altitude_period_s,
        )
    if cfg.name == "waypoints":
        return Waypoints(center + np.array(cfg.waypoints_ned_m), cfg.speed_m_s, yaw)
    raise UserError(f"unknown trajectory {cfg.name!r}; known: {', '.join(TRAJECTORIES)}")


def check_name(name: str) -> str:
    """``name`` if it is a known trajectory, else a UserError listing the known ones."""
    if name not in TRAJECTORIES:
        raise UserError(f"unknown trajectory {name!r}; known: {', '.join(TRAJECTORIES)}")
    return name
