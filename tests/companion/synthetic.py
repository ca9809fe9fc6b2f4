"""Synthetic, kinematically consistent sensor streams for the estimator tests.

A figure-8 path with sinusoidal attitude: body rates from the Euler kinematics, specific
force R^T (a - g e3), so an exact filter would see consistent measurements. Noise is
Gaussian with the given standard deviations; the paper's state noise is 0.1 (variance 0.01).
"""

from __future__ import annotations

import numpy as np

from dmrac import rotations as rot
from dmrac.companion.telemetry import AttitudeSample, ImuSample, PositionSample
from dmrac.companion.trajectories import Figure8
from dmrac.constants import GRAVITY_M_S2


def truth(t: float):
    ref = Figure8(np.array([0.0, 0.0, -2.0]), 2.0, 10.0, laps=100).reference(t)
    amp = np.array([0.2, 0.15, 0.3])
    w = np.array([1.3, 0.9, 0.4])
    ph = np.array([0.0, 0.5, 1.0])
    eta = amp * np.sin(w * t + ph)
    eta_dot = amp * w * np.cos(w * t + ph)
    omega = np.linalg.solve(rot.euler_rate_matrix(eta[0], eta[1]), eta_dot)
    R = rot.euler_to_rotation(*eta)
    f_body = R.T @ (ref.accel_m_s2 - GRAVITY_M_S2 * np.array([0.0, 0.0, 1.0]))
    return ref.position_m, ref.velocity_m_s, eta, omega, f_body


def streams(duration_s: float, noise: dict[str, float], seed: int, imu_hz=100, frame_hz=50):
    """Lists of (truth tuple at the frame, [samples of that frame]) per 1/frame_hz."""
    rng = np.random.default_rng(seed)
    frames = []
    n_imu = imu_hz // frame_hz
    for k in range(1, int(duration_s * frame_hz) + 1):
        t = k / frame_hz
        samples = []
        for j in range(n_imu):
            ti = t - (n_imu - 1 - j) / imu_hz
            _, _, _, omega, f = truth(ti)
            samples.append(
                ImuSample(
                    ti,
                    omega + rng.normal(0, noise["gyro"], 3),
                    f + rng.normal(0, noise["accel"], 3),
                )
            )
        p, v, eta, omega, _ = truth(t)
        eta_m = eta + rng.normal(0, noise["attitude"], 3)
        samples.append(
            PositionSample(
                t, p + rng.normal(0, noise["position"], 3), v + rng.normal(0, noise["velocity"], 3)
            )
        )
        att = AttitudeSample(
            t,
            int(round(t * 1000)),
            rot.euler_to_quaternion(*eta_m),
            omega + rng.normal(0, noise["gyro"], 3),
        )
        frames.append(((p, v, eta, omega), samples, att, eta_m))
    return frames
