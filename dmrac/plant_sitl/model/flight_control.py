"""PX4-style multicopter cascade: position -> velocity -> acceleration -> attitude -> rates.

Follows PX4's PositionControl, AttitudeControl and RateControl (mc_pos_control,
mc_att_control, mc_rate_control); outputs are PX4's normalized thrust and torque.

Legend (NED world, FRD body):
    p, v      position [m], velocity [m/s];   a  acceleration [m/s^2]
    K_p       position gain [1/s];   K_v, K_vi, K_vd  velocity PID [1/s, 1/s^2, -]
    T_h       hover thrust (normalized, NOMINAL vehicle);  g  gravity [m/s^2]
    thr       thrust vector, normalized, NED (up is -z);  b_z = -thr/|thr|  body z setpoint
    q, q_d    attitude and attitude setpoint (body->world);  K_att  attitude P [1/s]
    w, w_d    body rates and setpoint [rad/s];  K_w, K_wi, K_wd  rate PID (-> normalized torque)

Position:  v_d = v_ff + K_p (p_d - p)           (NaN p_d component: v_ff only; both NaN: a_ff)
Velocity:  a_d = a_ff + K_v (v_d - v) + int(K_vi (v_d - v)) - K_vd a
Accel:     b_z ~ (-a_x, -a_y, g) tilted at most tilt_max;  |thr| = (T_h - a_z T_h / g) / b_z . e_z
Attitude:  tilt first (shortest rotation of e_z onto e_z_d), yaw weighted by K_yaw / K_rp,
           w_d = K_att 2 vec(q^-1 q_d) + R^T e_z yawspeed_ff
Rate:      torque = K_w (w_d - w) + int(K_wi (w_d - w)) - K_wd w_dot
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dmrac.constants import GRAVITY_M_S2
from dmrac.plant_sitl.model.rigid_body import QUAT, RATES, VEL, quat_multiply

RATE_I_FULL_ERROR_RAD_S = math.radians(400.0)  # PX4: the rate integrator fades out beyond this


@njit(cache=True, inline="always", error_model="numpy")
def _finite(v):
    return not math.isnan(v)


@njit(cache=True, error_model="numpy")
def _limit_tilt(bx, by, bz, tilt_max):
    """Rotate unit vector b towards e_z so that its angle from e_z is at most ``tilt_max``."""
    angle = math.acos(min(1.0, max(-1.0, bz)))
    if angle <= tilt_max:
        return bx, by, bz
    h = math.sqrt(bx * bx + by * by)
    if h < 1e-9:
        return 0.0, 0.0, 1.0
    s = math.sin(tilt_max)
    return bx / h * s, by / h * s, math.cos(tilt_max)


@njit(cache=True, error_model="numpy")
def thrust_to_attitude(tx, ty, tz, yaw, q_out):
    """PX4 bodyzToAttitude: thrust vector (NED) + yaw -> attitude ``q_out``; returns |thr|."""
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    if norm < 1e-9:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = -tx / norm, -ty / norm, -tz / norm
    # y of the yaw-only frame, x = y_c x z, y = z x x
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    xx, xy, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    # rotation matrix with columns x, y, z -> quaternion (Shepperd)
    tr = xx + yy + zz
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, a, b, c = 0.25 * s, (yz - zy) / s, (zx - xz) / s, (xy - yx) / s
    elif xx > yy and xx > zz:
        s = 2.0 * math.sqrt(1.0 + xx - yy - zz)
        w, a, b, c = (yz - zy) / s, 0.25 * s, (yx + xy) / s, (zx + xz) / s
    elif yy > zz:
        s = 2.0 * math.sqrt(1.0 + yy - xx - zz)
        w, a, b, c = (zx - xz) / s, (yx + xy) / s, 0.25 * s, (zy + yz) / s
    else:
        s = 2.0 * math.sqrt(1.0 + zz - xx - yy)
        w, a, b, c = (xy - yx) / s, (zx + xz) / s, (zy + yz) / s, 0.25 * s
    q_out[0], q_out[1], q_out[2], q_out[3] = w, a, b, c
    return norm


@njit(cache=True, error_model="numpy")
def position_control(c, g, x, accel_ned, landed):
    """One position-loop step: target in ``c`` -> ``c.q_sp``, ``c.thrust_sp``, ``c.yawspeed_ff``."""
    dt = g.pos_dt_s
    vel_sp = np.empty(3)
    for i in range(3):
        vp = g.pos_p[i] * (c.pos_sp[i] - x[i]) if _finite(c.pos_sp[i]) else math.nan
        ff = c.vel_ff[i]
        vel_sp[i] = (ff + vp if _finite(vp) else ff) if _finite(ff) else vp
    # limits: horizontal speed, climb and descent rate
    if _finite(vel_sp[0]) and _finite(vel_sp[1]):
        vh = math.sqrt(vel_sp[0] ** 2 + vel_sp[1] ** 2)
        if vh > g.vel_max_xy_m_s:
            vel_sp[0] *= g.vel_max_xy_m_s / vh
            vel_sp[1] *= g.vel_max_xy_m_s / vh
    if _finite(vel_sp[2]):
        vel_sp[2] = min(max(vel_sp[2], -g.vel_max_up_m_s), g.vel_max_dn_m_s)
    # velocity PID -> acceleration setpoint
    acc = np.empty(3)
    vel_err = np.empty(3)
    for i in range(3):
        if _finite(vel_sp[i]):
            vel_err[i] = vel_sp[i] - x[VEL + i]
            a_v = g.vel_p[i] * vel_err[i] + c.vel_int[i] - g.vel_d[i] * accel_ned[i]
        else:
            vel_err[i] = 0.0
            a_v = 0.0
        acc[i] = a_v + (c.acc_ff[i] if _finite(c.acc_ff[i]) else 0.0)
    # acceleration -> thrust vector (PX4 _accelerationControl)
    gravity = GRAVITY_M_S2
    bn = math.sqrt(acc[0] ** 2 + acc[1] ** 2 + gravity * gravity)
    bx, by, bz = _limit_tilt(-acc[0] / bn, -acc[1] / bn, gravity / bn, g.tilt_max_rad)
    collective = (acc[2] * g.thr_hover / gravity - g.thr_hover) / bz
    collective = min(collective, -g.thr_min)
    tx, ty, tz = bx * collective, by * collective, bz * collective
    # saturation: vertical thrust first, horizontal gets what is left (PX4 _velocityControl)
    tz = max(tz, -g.thr_max)
    xy_max = math.sqrt(max(g.thr_max * g.thr_max - tz * tz, 0.0))
    txy = math.sqrt(tx * tx + ty * ty)
    if txy > xy_max:
        tx *= xy_max / txy
        ty *= xy_max / txy
    # integrators with PX4's anti-windup: tracking in xy, conditional stop in z
    acc_prod_x, acc_prod_y = tx * gravity / g.thr_hover, ty * gravity / g.thr_hover
    if acc[0] ** 2 + acc[1] ** 2 > acc_prod_x**2 + acc_prod_y**2:
        arw = 2.0 / max(g.vel_p[0], 1e-6)
        vel_err[0] -= arw * (acc[0] - acc_prod_x)
        vel_err[1] -= arw * (acc[1] - acc_prod_y)
    if (tz >= -g.thr_min and vel_err[2] >= 0.0) or (tz <= -g.thr_max and vel_err[2] <= 0.0):
        vel_err[2] = 0.0
    # yaw: hold or follow the yaw-rate setpoint
    if _finite(c.yawspeed_sp):
        c.yawspeed_ff = c.yawspeed_sp
        yaw = c.yaw_sp + c.yawspeed_sp * dt
        c.yaw_sp = math.atan2(math.sin(yaw), math.cos(yaw))
    else:
        c.yawspeed_ff = 0.0
    climbing = -tz > g.thr_hover
    if landed and not climbing:
        # on the ground and not asked to climb: idle, level, integrators reset (PX4 land state)
        for i in range(3):
            c.vel_int[i] = 0.0
        tx, ty, tz = 0.0, 0.0, 0.0
    else:
        for i in range(3):
            c.vel_int[i] += g.vel_i[i] * vel_err[i] * dt
    c.thrust_sp = thrust_to_attitude(tx, ty, tz, c.yaw_sp, c.q_sp)


@njit(cache=True, error_model="numpy")
def attitude_control(c, g, x):
    """PX4 quaternion attitude P loop: ``c.q_sp`` (+ feed-forward) -> ``c.rate_sp``."""
    q = x[QUAT : QUAT + 4]
    qd = c.q_sp
    # e_z of current and desired attitude (third column of R)
    ezx = 2.0 * (q[0] * q[2] + q[1] * q[3])
    ezy = 2.0 * (q[2] * q[3] - q[0] * q[1])
    ezz = q[0] ** 2 - q[1] ** 2 - q[2] ** 2 + q[3] ** 2
    edx = 2.0 * (qd[0] * qd[2] + qd[1] * qd[3])
    edy = 2.0 * (qd[2] * qd[3] - qd[0] * qd[1])
    edz = qd[0] ** 2 - qd[1] ** 2 - qd[2] ** 2 + qd[3] ** 2
    # shortest rotation e_z -> e_z_d (world frame), then applied on top of q
    cx, cy, cz = ezy * edz - ezz * edy, ezz * edx - ezx * edz, ezx * edy - ezy * edx
    dot = ezx * edx + ezy * edy + ezz * edz
    red = np.empty(4)
    tilt = np.empty(4)
    tilt[0], tilt[1], tilt[2], tilt[3] = 1.0 + dot, cx, cy, cz
    n = math.sqrt(tilt[0] ** 2 + cx * cx + cy * cy + cz * cz)
    if n < 1e-6:  # opposite e_z (upside down): no tilt-first split, use the full setpoint
        red[:] = qd
    else:
        for i in range(4):
            tilt[i] /= n
        quat_multiply(tilt, q, red)
    # mix in the yaw error with weight K_yaw / K_rp (PX4 yaw_w)
    k_rp = 0.5 * (g.att_p[0] + g.att_p[1])
    yaw_w = min(max(g.att_p[2] / max(k_rp, 1e-9), 0.0), 1.0)
    red_inv = red.copy()
    red_inv[1:] = -red[1:]
    mix = np.empty(4)
    quat_multiply(red_inv, qd, mix)
    if mix[0] < 0.0:
        for i in range(4):
            mix[i] = -mix[i]
    w0 = min(max(mix[0], -1.0), 1.0)
    w3 = min(max(mix[3], -1.0), 1.0)
    yaw_q = np.empty(4)
    yaw_q[0], yaw_q[1], yaw_q[2], yaw_q[3] = (
        math.cos(yaw_w * math.acos(w0)),
        0.0,
        0.0,
        math.sin(yaw_w * math.asin(w3)),
    )
    qd_w = np.empty(4)
    quat_multiply(red, yaw_q, qd_w)
    # attitude error q_e = q^-1 q_d, rates proportional to its vector part (canonical)
    q_inv = q.copy()
    q_inv[1:] = -q[1:]
    qe = np.empty(4)
    quat_multiply(q_inv, qd_w, qe)
    sign = 1.0 if qe[0] >= 0.0 else -1.0
    # world yaw-rate feed-forward expressed in the body frame: R^T e_z
    bzx = 2.0 * (q[1] * q[3] - q[0] * q[2])
    bzy = 2.0 * (q[2] * q[3] + q[0] * q[1])
    for i in range(3):
        ez_i = bzx if i == 0 else (bzy if i == 1 else ezz)
        k = k_rp if i == 2 else g.att_p[i]
        rate = k * 2.0 * sign * qe[i + 1] + ez_i * c.yawspeed_ff + c.rates_ff[i]
        c.rate_sp[i] = min(max(rate, -g.rate_max_rad_s[i]), g.rate_max_rad_s[i])


@njit(cache=True, error_model="numpy")
def rate_control(c, g, x, omega_dot, landed):
    """PX4 rate PID: ``c.rate_sp`` -> normalized ``c.torque_sp``; integrator frozen on ground."""
    dt = g.rate_dt_s
    for i in range(3):
        err = c.rate_sp[i] - x[RATES + i]
        c.torque_sp[i] = g.rate_p[i] * err + c.rate_int[i] - g.rate_d[i] * omega_dot[i]
        if landed:
            c.rate_int[i] = 0.0
            continue
        fade = err / RATE_I_FULL_ERROR_RAD_S
        i_factor = max(0.0, 1.0 - fade * fade)
        lim = g.rate_int_lim
        c.rate_int[i] = min(max(c.rate_int[i] + i_factor * g.rate_i[i] * err * dt, -lim), lim)


@njit(cache=True, error_model="numpy")
def land_detector(env, armed, thrust_sp, thr_hover, dt):
    """PX4-like landed flag with hysteresis.

    Landed after 0.3 s on the ground with low thrust (below 70 % of hover, or disarmed);
    airborne again after 0.1 s off the ground.
    """
    if env.contact > 0.0 and (not armed or thrust_sp < 0.7 * thr_hover):
        env.t_land_s += dt
    else:
        env.t_land_s = 0.0
    if env.contact == 0.0:
        env.t_air_s += dt
    else:
        env.t_air_s = 0.0
    if env.landed == 0.0 and env.t_land_s >= 0.3:
        env.landed = 1.0
    elif env.landed > 0.0 and env.t_air_s >= 0.1:
        env.landed = 0.0
