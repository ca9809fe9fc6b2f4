"""Noisy measurements of the true state, one seeded generator per message kind.

Legend: sigma_* standard deviations from :class:`NoiseConfig`; delta_theta a small rotation
vector [rad] applied in the body frame, q_meas = q (x) exp(delta_theta / 2); B_ned the Earth's
field [gauss]; ISA the standard atmosphere (troposphere).

``state_variance`` (the paper's 0.01) replaces sigma^2 of the state channels: attitude,
body rates, position and velocity in :meth:`Sensors.attitude` / :meth:`Sensors.local_position`.
The IMU channels keep their own sigmas.
"""

from __future__ import annotations

import math

import numpy as np

from dmrac.plant_sitl.model.params import NoiseConfig
from dmrac.plant_sitl.model.truth import TrueState
from dmrac.rotations import quaternion_to_rotation

# Typical mid-latitude geomagnetic field (NED) [gauss], e.g. central Europe (WMM 2020).
MAG_FIELD_NED_GAUSS = np.array([0.21, 0.015, 0.43])
ISA_P0_HPA = 1013.25
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = 5.25588  # g M / (R L)


def pressure_hpa(altitude_amsl_m: float) -> float:
    """ISA static pressure [hPa] at an altitude above mean sea level [m]."""
    return ISA_P0_HPA * (1.0 - ISA_LAPSE_K_M * altitude_amsl_m / ISA_T0_K) ** ISA_EXPONENT


class Sensors:
    """Seeded sensor models; the streams of different message kinds are independent."""

    def __init__(self, noise: NoiseConfig, seed: int = 0, home_alt_amsl_m: float = 0.0) -> None:
        att_seed, pos_seed, imu_seed = np.random.SeedSequence(seed).spawn(3)
        self._rng_att = np.random.default_rng(att_seed)
        self._rng_pos = np.random.default_rng(pos_seed)
        self._rng_imu = np.random.default_rng(imu_seed)
        self._noise = noise
        self._home_alt_m = home_alt_amsl_m
        state_sigma = None if noise.state_variance is None else math.sqrt(noise.state_variance)
        self.sigma_attitude_rad = state_sigma if state_sigma is not None else noise.attitude_rad
        self.sigma_rates_rad_s = state_sigma if state_sigma is not None else noise.gyro_rad_s
        self.sigma_position_m = state_sigma if state_sigma is not None else noise.position_m
        self.sigma_velocity_m_s = state_sigma if state_sigma is not None else noise.velocity_m_s

    def attitude(self, state: TrueState) -> tuple[np.ndarray, np.ndarray]:
        """(q_wxyz, omega_body_rad_s) with a small random body-frame rotation and rate noise."""
        d = self._rng_att.normal(0.0, self.sigma_attitude_rad, 3)
        angle = float(np.linalg.norm(d))
        half = 0.5 * angle
        axis = d / angle if angle > 0.0 else d
        dq = np.concatenate(([math.cos(half)], math.sin(half) * axis))
        w0, x0, y0, z0 = state.q_wxyz
        w1, x1, y1, z1 = dq
        q = np.array(
            [
                w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
                w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
                w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
            ]
        )
        omega = state.omega_body_rad_s + self._rng_att.normal(0.0, self.sigma_rates_rad_s, 3)
        return q / np.linalg.norm(q), omega

    def local_position(self, state: TrueState) -> tuple[np.ndarray, np.ndarray]:
        """(position_ned_m, velocity_ned_m_s) with Gaussian noise."""
        pos = state.position_ned_m + self._rng_pos.normal(0.0, self.sigma_position_m, 3)
        vel = state.velocity_ned_m_s + self._rng_pos.normal(0.0, self.sigma_velocity_m_s, 3)
        return pos, vel

    def imu(self, state: TrueState):
        """(accel_body [m/s^2], gyro_body [rad/s], mag_body [gauss], abs_pressure [hPa],
        pressure_alt [m AMSL], temperature [deg C]), as HIGHRES_IMU carries them."""
        n, rng = self._noise, self._rng_imu
        accel = state.specific_force_body_m_s2 + rng.normal(0.0, n.accel_m_s2, 3)
        gyro = state.omega_body_rad_s + rng.normal(0.0, n.gyro_rad_s, 3)
        mag = quaternion_to_rotation(state.q_wxyz).T @ MAG_FIELD_NED_GAUSS + rng.normal(
            0.0, n.mag_gauss, 3
        )
        alt = self._home_alt_m - float(state.position_ned_m[2]) + rng.normal(0.0, n.baro_alt_m)
        temperature = ISA_T0_K - ISA_LAPSE_K_M * alt - 273.15 + rng.normal(0.0, n.temperature_c)
        return accel, gyro, mag, pressure_hpa(alt), alt, temperature
