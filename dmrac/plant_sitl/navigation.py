"""What the autopilot's own modes fly: hold a point, slide a setpoint along a leg, descend.

Both personalities (PX4's navigator, ArduCopter's modes) steer the shared flight-control
cascade with these position targets; they differ in which they chain and with what speeds.
Pure: a target is a function of simulated time, the vehicle state enters only through the
arguments. Positions are in the simulator's true NED frame [m], speeds [m/s], yaw [rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_NAN3 = np.full(3, math.nan)


def position_target(position, velocity=_NAN3, yaw_rad: float = math.nan):
    """The cascade's PositionTarget (imported here, not at module level: the model package
    compiles its numba code on import, which only a running plant should pay for)."""
    from dmrac.plant_sitl.model.targets import PositionTarget

    return PositionTarget(
        position_ned_m=np.asarray(position, dtype=float),
        velocity_ned_m_s=np.asarray(velocity, dtype=float),
        accel_ned_m_s2=_NAN3,
        yaw_rad=yaw_rad,
        yaw_rate_rad_s=math.nan,
    )


@dataclass(frozen=True)
class Hold:
    """Hold ``position`` at heading ``yaw_rad``."""

    position: np.ndarray
    yaw_rad: float

    def target(self, t_s: float):
        return position_target(self.position, yaw_rad=self.yaw_rad)


@dataclass(frozen=True)
class Leg:
    """A setpoint that leaves ``start`` at ``t0_s`` and slides to ``goal`` at ``speed_m_s``
    (with that velocity as feed-forward), speeding up and slowing down at ``accel_m_s2``
    (a trapezoid, as the autopilots shape their auto-mode setpoints), then stays there;
    heading ``yaw_rad``."""

    start: np.ndarray
    goal: np.ndarray
    speed_m_s: float
    t0_s: float
    yaw_rad: float
    accel_m_s2: float = math.inf

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.goal - self.start))

    def _profile(self, t_s: float) -> tuple[float, float]:
        """(distance along the leg [m], speed [m/s]) at ``t_s``."""
        length, a = self.length_m, self.accel_m_s2
        t = max(t_s - self.t0_s, 0.0)
        v = min(self.speed_m_s, math.sqrt(length * a)) if math.isfinite(a) else self.speed_m_s
        if v <= 0.0:
            return length, 0.0
        t_ramp = v / a if math.isfinite(a) else 0.0
        d_ramp = 0.5 * v * t_ramp
        t_cruise = (length - 2.0 * d_ramp) / v
        if t < t_ramp:
            return 0.5 * a * t * t, a * t
        if t < t_ramp + t_cruise:
            return d_ramp + v * (t - t_ramp), v
        t_left = 2.0 * t_ramp + t_cruise - t
        if t_left <= 0.0:
            return length, 0.0
        return length - 0.5 * a * t_left * t_left, a * t_left if math.isfinite(a) else v

    def setpoint(self, t_s: float) -> np.ndarray:
        length = self.length_m
        if length <= 0.0:
            return self.goal.copy()
        return self.start + (self.goal - self.start) * (self._profile(t_s)[0] / length)

    def target(self, t_s: float):
        length = self.length_m
        if length <= 0.0:
            return position_target(self.goal, np.zeros(3), self.yaw_rad)
        _, speed = self._profile(t_s)
        velocity = (self.goal - self.start) / length * speed
        return position_target(self.setpoint(t_s), velocity, self.yaw_rad)

    def reached(self, position, t_s: float, radius_m: float) -> bool:
        """The setpoint has arrived and the vehicle is within ``radius_m`` of the goal."""
        at_goal = self._profile(t_s)[0] >= self.length_m
        return at_goal and float(np.linalg.norm(np.asarray(position) - self.goal)) < radius_m


def vertical_leg(
    position,
    z_goal_m: float,
    speed_m_s: float,
    t0_s: float,
    yaw_rad: float,
    accel_m_s2: float = math.inf,
) -> Leg:
    """Climb or descend over ``position`` to ``z_goal_m`` (NED down)."""
    start = np.asarray(position, dtype=float).copy()
    goal = start.copy()
    goal[2] = z_goal_m
    return Leg(start, goal, speed_m_s, t0_s, yaw_rad, accel_m_s2)


@dataclass(frozen=True)
class Descent:
    """Descend at ``speed_m_s`` over the horizontal point ``north_east``, heading
    ``yaw_rad``, until the ground stops it (the land detector ends it)."""

    north_east: np.ndarray
    yaw_rad: float
    speed_m_s: float

    def with_speed(self, speed_m_s: float) -> Descent:
        return Descent(self.north_east, self.yaw_rad, speed_m_s)

    def target(self, t_s: float):
        position = np.array([self.north_east[0], self.north_east[1], math.nan])
        return position_target(position, [math.nan, math.nan, self.speed_m_s], self.yaw_rad)


@dataclass(frozen=True)
class Fixed:
    """A target that does not change (e.g. an attitude the mode holds)."""

    fixed: object

    def target(self, t_s: float):
        return self.fixed


def horizontal_distance_m(a, b) -> float:
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))
