"""6-DOF rigid body and quaternion kinematics (NED world, FRD body, q = [w, x, y, z] body->world).

Legend:
    p     position of the CG in NED [m]            v      velocity of the CG in NED [m/s]
    q     attitude quaternion, body -> world       w      body rates (p, q, r) in FRD [rad/s]
    R(q)  rotation matrix body -> world            f_b    specific force, non-gravity [m/s^2], FRD
    J     principal inertia (Ixx, Iyy, Izz) [kg m^2]   M_b    moment about the CG, FRD [N m]
    g     gravity [m/s^2] (NED: +z is down)

Equations:
    p_dot = v
    v_dot = R(q) f_b + g e_z
    q_dot = 1/2 q (x) [0, w]
    w_dot = J^-1 (M_b - w x J w)

Everything here is a pure numba function on scalars or small arrays, so it can be fused into
one compiled physics step.
"""

from __future__ import annotations

import math

from numba import njit

from dmrac.rotations import quaternion_to_euler

# Indices of the 13 rigid-body states inside the vehicle state vector.
POS = 0  # p_n, p_e, p_d
VEL = 3  # v_n, v_e, v_d
QUAT = 6  # q_w, q_x, q_y, q_z
RATES = 10  # p, q, r
N_RIGID = 13


@njit(cache=True, inline="always", error_model="numpy")
def body_to_world(q, x, y, z):
    """R(q) [x, y, z]: rotate a body-frame vector into NED."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    # t = 2 (q_vec x v); v' = v + qw t + q_vec x t  (two cross products, no matrix)
    tx = 2.0 * (qy * z - qz * y)
    ty = 2.0 * (qz * x - qx * z)
    tz = 2.0 * (qx * y - qy * x)
    return (
        x + qw * tx + (qy * tz - qz * ty),
        y + qw * ty + (qz * tx - qx * tz),
        z + qw * tz + (qx * ty - qy * tx),
    )


@njit(cache=True, inline="always", error_model="numpy")
def world_to_body(q, x, y, z):
    """R(q)^T [x, y, z]: rotate a NED vector into the body frame."""
    qw, qx, qy, qz = q[0], -q[1], -q[2], -q[3]
    tx = 2.0 * (qy * z - qz * y)
    ty = 2.0 * (qz * x - qx * z)
    tz = 2.0 * (qx * y - qy * x)
    return (
        x + qw * tx + (qy * tz - qz * ty),
        y + qw * ty + (qz * tx - qx * tz),
        z + qw * tz + (qx * ty - qy * tx),
    )


@njit(cache=True, error_model="numpy")
def quat_multiply(a, b, out):
    """out = a (x) b (Hamilton product, scalar first). ``out`` may not alias ``a`` or ``b``."""
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


@njit(cache=True, error_model="numpy")
def quat_normalize(q):
    """Scale q to unit norm in place (RK4 drifts off the unit sphere slowly)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        q[i] /= n


#: (roll, pitch, yaw) [rad] of q, ZYX as PX4's Eulerf: the shared conversion, compiled
quat_to_euler = njit(cache=True, error_model="numpy")(quaternion_to_euler)


@njit(cache=True, error_model="numpy")
def rigid_body_derivative(x, fx, fy, fz, mx, my, mz, inertia, gravity, dx):
    """Write d/dt of the 13 rigid-body states of ``x`` into ``dx[0:13]``.

    (fx, fy, fz): specific force f_b [m/s^2], (mx, my, mz): moment M_b [N m], both FRD.
    """
    q = x[QUAT : QUAT + 4]
    wp, wq, wr = x[RATES], x[RATES + 1], x[RATES + 2]
    ax, ay, az = body_to_world(q, fx, fy, fz)
    dx[POS] = x[VEL]
    dx[POS + 1] = x[VEL + 1]
    dx[POS + 2] = x[VEL + 2]
    dx[VEL] = ax
    dx[VEL + 1] = ay
    dx[VEL + 2] = az + gravity
    dx[QUAT] = 0.5 * (-q[1] * wp - q[2] * wq - q[3] * wr)
    dx[QUAT + 1] = 0.5 * (q[0] * wp + q[2] * wr - q[3] * wq)
    dx[QUAT + 2] = 0.5 * (q[0] * wq - q[1] * wr + q[3] * wp)
    dx[QUAT + 3] = 0.5 * (q[0] * wr + q[1] * wq - q[2] * wp)
    jx, jy, jz = inertia[0], inertia[1], inertia[2]
    # Euler's equations for principal axes: J w_dot = M - w x (J w)
    dx[RATES] = (mx - (wq * jz * wr - wr * jy * wq)) / jx
    dx[RATES + 1] = (my - (wr * jx * wp - wp * jz * wr)) / jy
    dx[RATES + 2] = (mz - (wp * jy * wq - wq * jx * wp)) / jz
