"""Rotations: the one home of attitude conversions for the plant, the companion and the tools.

Legend (every function here uses these conventions):
    world frame   NED: x north, y east, z down
    body frame    FRD: x forward, y right, z down
    q             unit quaternion [w, x, y, z] (Hamilton, scalar first), body -> world
    R             3 x 3 rotation matrix body -> world: v_world = R v_body
    eta           ZYX Euler angles (roll phi, pitch theta, yaw psi) [rad], PX4's Eulerf:
                  R(phi, theta, psi) = R_z(psi) R_y(theta) R_x(phi)
    omega         body rates (p, q, r) [rad/s], FRD
    eta_dot = T(phi, theta) omega   (Euler-rate kinematics, singular at theta = +-90 deg)

Pure math: no I/O, no state. :func:`quaternion_to_euler` uses scalar arithmetic and indexing
only, so the plant compiles this same function into its numba physics step
(``dmrac.plant_sitl.model.rigid_body.quat_to_euler``).
"""

from __future__ import annotations

import math

import numpy as np


def wrap_pi(angle: float | np.ndarray):
    """Angle(s) [rad] wrapped to [-pi, pi)."""
    if isinstance(angle, float):  # the same IEEE arithmetic as numpy's, without its overhead
        return (angle + math.pi) % (2 * math.pi) - math.pi
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def euler_to_rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R(phi, theta, psi), body -> world."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


def rotation_derivatives(phi: float, theta: float, psi: float) -> tuple[np.ndarray, ...]:
    """dR/dphi, dR/dtheta, dR/dpsi."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    Rx = np.array([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    Ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    Rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    dRx = np.array([[0, 0, 0], [0, -sf, -cf], [0, cf, -sf]])
    dRy = np.array([[-st, 0, ct], [0, 0, 0], [-ct, 0, -st]])
    dRz = np.array([[-sp, -cp, 0], [cp, -sp, 0], [0, 0, 0]])
    return Rz @ Ry @ dRx, Rz @ dRy @ Rx, dRz @ Ry @ Rx


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """T(phi, theta): Euler-angle rates from body rates (singular at theta = +-90 deg)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def euler_rate_jacobian(phi: float, theta: float, omega: np.ndarray) -> np.ndarray:
    """d(T omega)/d(phi, theta, psi), 3 x 3 (no psi dependence)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st, tt = math.cos(theta), math.sin(theta), math.tan(theta)
    _, w2, w3 = omega
    sec2 = 1.0 / (ct * ct)
    J = np.zeros((3, 3))
    J[:, 0] = [cf * tt * w2 - sf * tt * w3, -sf * w2 - cf * w3, (cf * w2 - sf * w3) / ct]
    J[:, 1] = [(sf * w2 + cf * w3) * sec2, 0.0, (sf * w2 + cf * w3) * st * sec2]
    return J


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a unit quaternion; pitch clipped into asin's domain."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def euler_to_quaternion(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion of R(phi, theta, psi)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """R(q), body -> world, of a unit quaternion."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (body -> world) -> unit quaternion [w, x, y, z], w >= 0."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-12))
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q if q[0] >= 0 else -q


def rotation_to_euler(R: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) [rad] of a body -> world rotation."""
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def attitude_error_angle(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle [rad] of the rotation between two attitudes (0..pi); either sign of q."""
    dot = abs(float(np.dot(q_a, q_b)) / (np.linalg.norm(q_a) * np.linalg.norm(q_b)))
    return 2.0 * math.acos(min(1.0, dot))
