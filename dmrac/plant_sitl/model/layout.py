"""Record layouts shared by the compiled physics and flight-control functions.

Each is a numpy structured dtype; the simulator holds one-element arrays of them and the
numba functions read fields by name (``phys.mass_kg``) at the cost of a plain array access.
All values SI, angles in radians, frames NED (world) / FRD (body).
"""

from __future__ import annotations

import numpy as np

# TRUE vehicle and environment, as the physics uses them.
PHYS_DTYPE = np.dtype(
    [
        ("mass_kg", "f8"),
        ("inertia_kg_m2", "f8", (3,)),
        ("gravity_m_s2", "f8"),
        ("rotor_pos_m", "f8", (4, 3)),  # rotor hubs relative to the TRUE CG, FRD
        ("rotor_dir", "f8", (4,)),  # +1 ccw seen from above
        ("k_f", "f8"),  # N / (rad/s)^2
        ("rotor_eff", "f8", (4,)),  # per rotor: fraction of k_f (and of its drag torque)
        ("moment_constant_m", "f8"),  # k_m / k_f
        ("w_idle_rad_s", "f8"),
        ("w_max_rad_s", "f8"),
        ("tau_up_s", "f8"),
        ("tau_down_s", "f8"),
        ("rotor_drag", "f8"),  # N / (m/s) / (rad/s)
        ("body_drag_n_s_m", "f8", (3,)),
        ("cop_m", "f8", (3,)),  # centre of pressure relative to the TRUE CG, FRD
        ("friction", "f8"),
        ("wind_speed_m_s", "f8"),  # mean speed at the reference height
        ("wind_to_ned", "f8", (3,)),  # unit vector the wind blows towards
        ("wind_ref_h_m", "f8"),
        ("wind_profile", "f8"),  # 0 power law, 1 log law, 2 uniform
        ("wind_alpha", "f8"),
        ("wind_z0_m", "f8"),
        ("wind_min_h_m", "f8"),
        ("turb_w20_m_s", "f8"),  # MIL-F-8785C wind speed at 20 ft for the chosen intensity
        ("gust_amp_m_s", "f8"),
        ("gust_dur_s", "f8"),
    ]
)

# Autopilot gains in internal units (rad, rad/s), converted from the PX4-named config.
GAINS_DTYPE = np.dtype(
    [
        ("att_p", "f8", (3,)),
        ("rate_p", "f8", (3,)),
        ("rate_i", "f8", (3,)),
        ("rate_d", "f8", (3,)),
        ("rate_int_lim", "f8"),
        ("rate_max_rad_s", "f8", (3,)),
        ("pos_p", "f8", (3,)),
        ("vel_p", "f8", (3,)),
        ("vel_i", "f8", (3,)),
        ("vel_d", "f8", (3,)),
        ("thr_hover", "f8"),
        ("thr_min", "f8"),
        ("thr_max", "f8"),
        ("tilt_max_rad", "f8"),
        ("vel_max_xy_m_s", "f8"),
        ("vel_max_up_m_s", "f8"),
        ("vel_max_dn_m_s", "f8"),
        # loop periods [s]
        ("rate_dt_s", "f8"),
        ("att_dt_s", "f8"),
        ("pos_dt_s", "f8"),
    ]
)

# Target modes of the controller.
MODE_IDLE = 0  # no target: motors at idle (armed) or stopped (disarmed)
MODE_POSITION = 1
MODE_ATTITUDE = 2
MODE_RATES = 3

# Flight controller: target, loop states and outputs.
CTL_DTYPE = np.dtype(
    [
        ("armed", "f8"),
        ("mode", "i8"),
        # position target (NaN component = not controlled, as PX4)
        ("pos_sp", "f8", (3,)),
        ("vel_ff", "f8", (3,)),
        ("acc_ff", "f8", (3,)),
        ("yaw_sp", "f8"),
        ("yawspeed_sp", "f8"),
        # attitude / rate target
        ("q_target", "f8", (4,)),
        ("rates_ff", "f8", (3,)),
        ("thrust_target", "f8"),
        # loop states and outputs
        ("vel_int", "f8", (3,)),
        ("rate_int", "f8", (3,)),
        ("q_sp", "f8", (4,)),  # attitude setpoint fed to the attitude loop
        ("yawspeed_ff", "f8"),  # world-z yaw rate feed-forward into the attitude loop
        ("rate_sp", "f8", (3,)),
        ("thrust_sp", "f8"),  # normalized collective fed to the mixer
        ("torque_sp", "f8", (3,)),  # normalized roll / pitch / yaw torque
        ("motor_u", "f8", (4,)),  # normalized motor commands 0..1
        ("t_next_rate", "f8"),
        ("t_next_att", "f8"),
        ("t_next_pos", "f8"),
    ]
)

# Environment and bookkeeping the physics step carries between calls.
ENV_DTYPE = np.dtype(
    [
        ("time_s", "f8"),
        ("dryden", "f8", (5,)),  # shaping-filter states: u (1), v (2), w (2)
        ("gust_t0_s", "f8"),  # start of the current 1-cosine gust
        ("gust_dir_ned", "f8", (3,)),
        ("wind_ned", "f8", (3,)),  # total wind at the vehicle this step
        ("specific_force_b", "f8", (3,)),  # accelerometer truth (start of the last step)
        ("accel_ned", "f8", (3,)),  # vehicle acceleration (start of the last step)
        ("omega_dot_b", "f8", (3,)),
        ("contact", "f8"),  # resting on (pressed into) the ground plane
        ("landed", "f8"),
        ("t_land_s", "f8"),  # land-detector hysteresis timers
        ("t_air_s", "f8"),
    ]
)
