"""Dynamic-inversion outer loop: position/velocity error -> thrust vector -> attitude + thrust.

Symbols (world NED, body FRD, SI):
  p, v         estimated position [m] and velocity [m/s]
  p_r, v_r, a_r  reference position, velocity, acceleration (feed-forward)
  e_p, e_v     p_r - p, v_r - v
  D            NOMINAL linear drag per unit mass [1/s] (diagonal, body ~ world at small tilt)
  a_cmd        commanded acceleration = a_r + D v + K_p e_p + K_d e_v + K_i int(e_p)
               with K_p = omega_n^2, K_d = 2 zeta omega_n per axis (error dynamics
               e'' + 2 zeta omega_n e' + omega_n^2 e = 0 on the NOMINAL model)
  g            gravity, +9.80665 m/s^2 along NED down (e3)
  f            specific force the rotors must produce: f = a_cmd - g e3
  z_b          body z axis (down) in world: z_b = -f / |f|  (thrust acts along -z_b)
  T_h          NOMINAL hover thrust (normalized collective that balances g)
  thrust       T_h |f| / g  (PX4's collective is affine in rotor thrust, so linear here)
  psi_r        yaw reference; R = [x_b y_b z_b] with x_b orthogonal to the yaw frame's y axis

Limits, in order: |a_cmd| horizontal and vertical, tilt of -f from up (the horizontal part
is shrunk, the vertical kept), collective thrust; the integrator stops (anti-windup) while
any limit is active. Pure math: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dmrac.companion.config import OuterLoopConfig, VehicleConfig
from dmrac.companion.trajectories import Reference
from dmrac.constants import GRAVITY_M_S2
from dmrac.rotations import rotation_to_euler, rotation_to_quaternion

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class AttitudeTarget:
    """Attitude reference and collective: quaternion [w, x, y, z] body-to-NED, ZYX Euler
    (roll, pitch, yaw) [rad], normalized thrust 0..1, and the acceleration it realises."""

    q_wxyz: np.ndarray
    euler_rad: np.ndarray
    thrust: float
    accel_m_s2: np.ndarray
    saturated: bool


def attitude_from_thrust(f: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Body-to-world rotation whose -z axis is along ``f`` and whose ZYX yaw is ``yaw_rad``
    (x_b is kept orthogonal to the horizontal y axis of the yaw frame, as PX4 does)."""
    z_b = -f / np.linalg.norm(f)
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x_b = np.cross(y_c, z_b)
    x_b /= np.linalg.norm(x_b)  # non-zero while the tilt limit keeps z_b off horizontal
    y_b = np.cross(z_b, x_b)
    return np.column_stack([x_b, y_b, z_b])


class ThrustMapping:
    """Acceleration command -> (attitude, collective) with tilt and thrust limits."""

    def __init__(self, cfg: OuterLoopConfig, hover_thrust: float):
        self.cfg = cfg
        self.hover_thrust = hover_thrust
        self.max_tilt_rad = cfg.max_tilt_rad
        self.tan_tilt = math.tan(cfg.max_tilt_rad)
        self.max_accel_h_m_s2 = cfg.max_accel_m_s2[0]

    def scale_limits(self, scale: float) -> None:
        """Scale the horizontal acceleration and tilt limits (the limit-cycle guard's
        response) from the config's values."""
        self.max_tilt_rad = self.cfg.max_tilt_rad * scale
        self.tan_tilt = math.tan(self.max_tilt_rad)
        self.max_accel_h_m_s2 = self.cfg.max_accel_m_s2[0] * scale

    def __call__(self, accel_m_s2: np.ndarray, yaw_rad: float) -> AttitudeTarget:
        cfg = self.cfg
        a = np.array(accel_m_s2, float)
        saturated = False
        a_h_max, a_v_max = self.max_accel_h_m_s2, cfg.max_accel_m_s2[1]
        a_h = math.hypot(a[0], a[1])
        if a_h > a_h_max:
            a[:2] *= a_h_max / a_h
            saturated = True
        if abs(a[2]) > a_v_max:
            a[2] = math.copysign(a_v_max, a[2])
            saturated = True
        f = a - GRAVITY_M_S2 * E3
        up = max(-f[2], 0.1 * GRAVITY_M_S2)  # never command thrust pointing down
        f_h = math.hypot(f[0], f[1])
        if f_h > up * self.tan_tilt:
            f[:2] *= up * self.tan_tilt / f_h
            saturated = True
        f[2] = -up
        thrust = self.hover_thrust * float(np.linalg.norm(f)) / GRAVITY_M_S2
        if not cfg.thrust_min <= thrust <= cfg.thrust_max:
            thrust = min(max(thrust, cfg.thrust_min), cfg.thrust_max)
            saturated = True
        R = attitude_from_thrust(f, yaw_rad)
        realised = f * (thrust / self.hover_thrust * GRAVITY_M_S2 / np.linalg.norm(f))
        return AttitudeTarget(
            rotation_to_quaternion(R),
            rotation_to_euler(R),
            thrust,
            realised + GRAVITY_M_S2 * E3,
            saturated,
        )


class OuterLoop:
    """Dynamic inversion with the NOMINAL drag fed forward and a bounded integrator."""

    def __init__(
        self,
        cfg: OuterLoopConfig,
        vehicle: VehicleConfig,
        hover_thrust: float,
        integrate: bool = True,
    ):
        w = np.array(cfg.omega_n)
        z = np.array(cfg.zeta)
        self.k_p = w * w
        self.k_d = 2.0 * z * w
        self.k_i = cfg.k_i if integrate else 0.0
        self.i_limit = cfg.integral_limit_m_s2
        self.drag = np.array(vehicle.drag_per_mass_1_s)
        self.mapping = ThrustMapping(cfg, hover_thrust)
        self.integral = np.zeros(3)  # K_i int(e_p) [m/s^2]

    def reset(self) -> None:
        """A new flight segment: the integrator starts from 0; one that does not integrate
        (k_i = 0: a frozen integrator flies the value it was given) keeps its value."""
        if self.k_i > 0.0:
            self.integral[:] = 0.0

    def acceleration(self, p: np.ndarray, v: np.ndarray, ref: Reference) -> np.ndarray:
        """a_cmd without the integral step (also the position configuration's feed-forward)."""
        e_p = ref.position_m - p
        e_v = ref.velocity_m_s - v
        return ref.accel_m_s2 + self.drag * v + self.k_p * e_p + self.k_d * e_v + self.integral

    def step(self, p: np.ndarray, v: np.ndarray, ref: Reference, dt_s: float) -> AttitudeTarget:
        target = self.mapping(self.acceleration(p, v, ref), ref.yaw_rad)
        if not target.saturated:
            self.integral += self.k_i * (ref.position_m - p) * dt_s
            np.clip(self.integral, -self.i_limit, self.i_limit, out=self.integral)
        return target
