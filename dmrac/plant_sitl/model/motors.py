"""Quad-X mixer (PX4 motor order) and first-order rotor-speed dynamics.

Legend:
    T      normalized collective thrust 0..1           tau    normalized (roll, pitch, yaw) torque
    u_i    normalized motor command 0..1               w_i    rotor speed [rad/s]
    k_f    thrust coefficient [N/(rad/s)^2]            T_i = k_f w_i^2 (thrust along body -z)
    Q_i    rotor drag torque = moment_constant T_i, sign by spin direction

PX4 quad-X order: 1 front right (ccw), 2 rear left (ccw), 3 front left (cw), 4 rear right (cw).
Command to speed: w_cmd^2 = w_idle^2 + u (w_max^2 - w_idle^2), i.e. thrust affine in u
(PX4's thrust-curve compensation THR_MDL_FAC = 1). Lag: w_dot = (w_cmd - w) / tau, with
tau_up when spinning up and tau_down when spinning down (Gazebo motor model).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Mixer rows (roll, pitch, yaw) per motor, PX4 legacy quad_x geometry: rolling right
# (positive) needs more thrust on the left motors, pitching up on the front motors,
# yawing right on the ccw motors (their reaction torque is clockwise seen from above).
MIX_QUAD_X = np.array(
    [
        [-0.707107, 0.707107, 1.0],
        [0.707107, -0.707107, 1.0],
        [0.707107, 0.707107, -1.0],
        [-0.707107, -0.707107, -1.0],
    ]
)


@njit(cache=True, error_model="numpy")
def mix_quad_x(thrust, torque, u):
    """Normalized thrust + torque -> motor commands ``u`` (4) in [0, 1].

    PX4's multirotor mixer with airmode disabled: the collective is never raised to make
    room (so at zero thrust the motors stay at idle), only lowered when a motor would exceed
    1; roll/pitch are scaled down if they still do not fit; yaw gets the room that is left.
    """
    hi = -1e9
    for i in range(4):
        u[i] = thrust + MIX_QUAD_X[i, 0] * torque[0] + MIX_QUAD_X[i, 1] * torque[1]
        hi = max(hi, u[i])
    t = thrust - max(hi - 1.0, 0.0)
    # largest roll/pitch scale s in [0, 1] with 0 <= t + s * rp_i <= 1 for every motor
    s = 1.0
    for i in range(4):
        rp = u[i] - thrust
        if t + rp < 0.0:
            s = min(s, max(t, 0.0) / -rp)
        elif t + rp > 1.0:
            s = min(s, (1.0 - t) / rp)
    yaw_scale = 1.0
    for i in range(4):
        u[i] = t + s * (u[i] - thrust)
        y = MIX_QUAD_X[i, 2] * torque[2]
        room = (1.0 - u[i]) if y > 0.0 else u[i]
        if abs(y) > 1e-12:
            yaw_scale = min(yaw_scale, max(room, 0.0) / abs(y))
    for i in range(4):
        u[i] = min(1.0, max(0.0, u[i] + yaw_scale * MIX_QUAD_X[i, 2] * torque[2]))


@njit(cache=True, error_model="numpy")
def speed_commands(u, armed, w_idle, w_max, w_cmd):
    """Motor commands -> rotor speed commands [rad/s]; disarmed -> 0."""
    for i in range(4):
        if armed:
            w_cmd[i] = math.sqrt(w_idle * w_idle + u[i] * (w_max * w_max - w_idle * w_idle))
        else:
            w_cmd[i] = 0.0


@njit(cache=True, inline="always", error_model="numpy")
def rotor_speed_rate(w, w_cmd, tau_up, tau_down):
    """d/dt of one rotor speed: first-order lag, asymmetric up / down."""
    tau = tau_up if w_cmd > w else tau_down
    return (w_cmd - w) / tau


@njit(cache=True, error_model="numpy")
def rotor_wrench(w, phys):
    """Sum of rotor thrust forces and moments about the CG (body FRD).

    Returns (Fx, Fy, Fz, Mx, My, Mz): thrust -eff_i k_f w^2 e_z at each hub (``rotor_eff``:
    the TRUE rotor's fraction of NOMINAL), moment r x F plus the reaction (drag) torque
    dir * moment_constant * T about body z.
    """
    fz = 0.0
    mx = my = mz = 0.0
    for i in range(4):
        t = phys.k_f * phys.rotor_eff[i] * w[i] * w[i]
        rx, ry = phys.rotor_pos_m[i, 0], phys.rotor_pos_m[i, 1]
        fz -= t
        # r x (0, 0, -t) = (-ry t, rx t, 0)
        mx -= ry * t
        my += rx * t
        mz += phys.rotor_dir[i] * phys.moment_constant_m * t
    return 0.0, 0.0, fz, mx, my, mz
