"""The simulated vehicle with its autopilot: one compiled step = loops (decimated) + RK4 physics.

:class:`Simulator` owns the state and hands the compiled step plain arrays and records
(``layout.py``), so a step costs one dispatch from Python. The TRUE vehicle (NOMINAL with
the ``true`` deviations) drives the physics; the autopilot gains and hover thrust are those
of the NOMINAL vehicle. All stochastic inputs (turbulence, gusts) come from generators seeded
at construction: the same seed, config and call sequence give bit-identical results.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from dmrac.constants import GRAVITY_M_S2
from dmrac.errors import ConfigError
from dmrac.plant_sitl.model.dynamics import MOTORS, N_STATE, physics_step
from dmrac.plant_sitl.model.flight_control import (
    attitude_control,
    land_detector,
    position_control,
    rate_control,
)
from dmrac.plant_sitl.model.layout import (
    CTL_DTYPE,
    ENV_DTYPE,
    GAINS_DTYPE,
    MODE_ATTITUDE,
    MODE_IDLE,
    MODE_POSITION,
    MODE_RATES,
    PHYS_DTYPE,
)
from dmrac.plant_sitl.model.motors import MIX_QUAD_X, mix_quad_x, speed_commands
from dmrac.plant_sitl.model.params import GainsConfig, ModelConfig
from dmrac.plant_sitl.model.rigid_body import POS, QUAT, RATES, VEL, quat_to_euler
from dmrac.plant_sitl.model.targets import AttitudeTarget, PositionTarget
from dmrac.plant_sitl.model.truth import TRUTH_COLUMNS, TrueState
from dmrac.plant_sitl.model.wind import w20_for_level

NOISE_BLOCK = 4096  # steps of turbulence white noise drawn at a time
_LOOP_EPS_S = 1e-9
# Beyond these the vehicle has left any flight envelope (a diverged controller): it crashes.
CRASH_SPEED_M_S = 100.0
CRASH_RATE_RAD_S = 100.0
CRASH_DISTANCE_M = 10_000.0
_PROFILES = {"power": 0.0, "log": 1.0, "uniform": 2.0}


@njit(cache=True, error_model="numpy")
def _in_envelope(x) -> bool:
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    for i in range(3):
        if abs(x[POS + i]) > CRASH_DISTANCE_M or abs(x[VEL + i]) > CRASH_SPEED_M_S:
            return False
        if abs(x[RATES + i]) > CRASH_RATE_RAD_S:
            return False
    return True


@njit(cache=True, error_model="numpy")
def _advance(n, dt, x, w_cmd, phys_a, gains_a, ctl_a, env_a, noise, i0, work, f_body):
    """``n`` physics steps, each running the loops that are due first (decimated by time).

    Returns ``(steps done, left the envelope)``: it stops after the step whose state is
    non-finite or beyond the CRASH_* bounds, for the caller to crash the vehicle.
    """
    phys, g, c, env = phys_a[0], gains_a[0], ctl_a[0], env_a[0]
    for k in range(n):
        t = env.time_s + _LOOP_EPS_S
        armed = c.armed > 0.0
        on_ground = env.landed > 0.0
        if c.mode == MODE_POSITION and t >= c.t_next_pos:
            position_control(c, g, x, env.accel_ned, on_ground)
            c.t_next_pos += g.pos_dt_s
        if t >= c.t_next_att:
            if c.mode == MODE_POSITION or c.mode == MODE_ATTITUDE:
                attitude_control(c, g, x)
            c.t_next_att += g.att_dt_s
        if t >= c.t_next_rate:
            rate_control(c, g, x, env.omega_dot_b, on_ground or not armed)
            if c.mode == MODE_IDLE:
                c.motor_u[:] = 0.0
            else:
                mix_quad_x(c.thrust_sp, c.torque_sp, c.motor_u)
            c.t_next_rate += g.rate_dt_s
        speed_commands(c.motor_u, armed, phys.w_idle_rad_s, phys.w_max_rad_s, w_cmd)
        north, east = x[POS], x[POS + 1]
        physics_step(x, w_cmd, phys, env, dt, noise[i0 + k], work, f_body)
        land_detector(env, armed, c.thrust_sp, g.thr_hover, dt)
        if not _in_envelope(x):
            x[POS], x[POS + 1] = north, east  # where it was last inside the envelope
            return k + 1, True
    return n, False


def _gains_record(gains: GainsConfig, sim_rates: tuple[float, float, float], out) -> None:
    """PX4-named gains -> internal units (rad, rad/s) in the GAINS record ``out``."""
    out["att_p"] = (gains.mc_roll_p, gains.mc_pitch_p, gains.mc_yaw_p)
    out["rate_p"] = (gains.mc_rollrate_p, gains.mc_pitchrate_p, gains.mc_yawrate_p)
    out["rate_i"] = (gains.mc_rollrate_i, gains.mc_pitchrate_i, gains.mc_yawrate_i)
    out["rate_d"] = (gains.mc_rollrate_d, gains.mc_pitchrate_d, gains.mc_yawrate_d)
    out["rate_int_lim"] = gains.mc_rr_int_lim
    out["rate_max_rad_s"] = np.radians(
        (gains.mc_rollrate_max, gains.mc_pitchrate_max, gains.mc_yawrate_max)
    )
    out["pos_p"] = (gains.mpc_xy_p, gains.mpc_xy_p, gains.mpc_z_p)
    out["vel_p"] = (gains.mpc_xy_vel_p_acc, gains.mpc_xy_vel_p_acc, gains.mpc_z_vel_p_acc)
    out["vel_i"] = (gains.mpc_xy_vel_i_acc, gains.mpc_xy_vel_i_acc, gains.mpc_z_vel_i_acc)
    out["vel_d"] = (gains.mpc_xy_vel_d_acc, gains.mpc_xy_vel_d_acc, gains.mpc_z_vel_d_acc)
    out["thr_hover"] = gains.mpc_thr_hover
    out["thr_min"] = gains.mpc_thr_min
    out["thr_max"] = gains.mpc_thr_max
    out["tilt_max_rad"] = math.radians(gains.mpc_tiltmax_air)
    out["vel_max_xy_m_s"] = gains.mpc_xy_vel_max
    out["vel_max_up_m_s"] = gains.mpc_z_vel_max_up
    out["vel_max_dn_m_s"] = gains.mpc_z_vel_max_dn
    out["rate_dt_s"], out["att_dt_s"], out["pos_dt_s"] = (1.0 / r for r in sim_rates)


def _phys_record(cfg: ModelConfig, out) -> None:
    """NOMINAL vehicle + TRUE deviations + wind -> the PHYS record ``out``."""
    v, tr, wind = cfg.vehicle, cfg.true, cfg.wind
    out["mass_kg"] = v.mass_kg * tr.mass_scale
    out["inertia_kg_m2"] = np.array(v.inertia_kg_m2) * np.array(tr.inertia_scale)
    out["gravity_m_s2"] = GRAVITY_M_S2
    # thrust acts at the hubs; the moment arms are measured from the TRUE CG
    out["rotor_pos_m"] = np.array(v.rotor_positions_m) - np.array(tr.cg_offset_m)
    out["rotor_dir"] = v.rotor_directions
    out["k_f"] = v.motor_constant_n_per_rad2_s2 * tr.thrust_coeff_scale
    out["rotor_eff"] = tr.rotor_effectiveness
    out["moment_constant_m"] = v.moment_constant_m
    out["w_idle_rad_s"] = v.idle_rot_velocity_rad_s
    out["w_max_rad_s"] = v.max_rot_velocity_rad_s
    tau_up = v.motor_time_constant_up_s
    if tr.motor_time_constant_s is not None:  # keep the nominal down/up ratio
        tau_up = tr.motor_time_constant_s
    out["tau_up_s"] = tau_up
    out["tau_down_s"] = tau_up * v.motor_time_constant_down_s / v.motor_time_constant_up_s
    out["rotor_drag"] = v.rotor_drag_coefficient * tr.drag_scale
    out["body_drag_n_s_m"] = np.array(v.body_drag_coeff_n_s_m) * tr.drag_scale
    out["cop_m"] = tr.cop_offset_m
    out["friction"] = v.ground_friction_coeff
    out["wind_speed_m_s"] = wind.mean_speed_m_s
    # meteorological "from" direction: from 270 deg (west) blows towards the east
    psi = math.radians(wind.direction_from_deg)
    out["wind_to_ned"] = (-math.cos(psi), -math.sin(psi), 0.0)
    out["wind_ref_h_m"] = wind.reference_height_m
    out["wind_profile"] = _PROFILES[wind.profile]
    out["wind_alpha"] = wind.power_law_exponent
    out["wind_z0_m"] = wind.roughness_length_m
    out["wind_min_h_m"] = wind.min_height_m
    out["turb_w20_m_s"] = w20_for_level(wind.turbulence)
    out["gust_amp_m_s"] = wind.gust_amplitude_m_s
    out["gust_dur_s"] = wind.gust_duration_s


def _param_table() -> dict[str, tuple[str, str, int | None]]:
    """Live parameter name -> (config section, key, vector index or None)."""
    table: dict[str, tuple[str, str, int | None]] = {
        f.name.upper(): ("gains", f.name, None) for f in dataclasses.fields(GainsConfig)
    }
    table.update(
        {
            "SIM_MASS_SCL": ("true", "mass_scale", None),
            "SIM_INERTIA_SCL": ("true", "inertia_scale", -1),  # all three axes
            "SIM_IXX_SCL": ("true", "inertia_scale", 0),
            "SIM_IYY_SCL": ("true", "inertia_scale", 1),
            "SIM_IZZ_SCL": ("true", "inertia_scale", 2),
            "SIM_CG_X": ("true", "cg_offset_m", 0),
            "SIM_CG_Y": ("true", "cg_offset_m", 1),
            "SIM_CG_Z": ("true", "cg_offset_m", 2),
            "SIM_COP_X": ("true", "cop_offset_m", 0),
            "SIM_COP_Y": ("true", "cop_offset_m", 1),
            "SIM_COP_Z": ("true", "cop_offset_m", 2),
            "SIM_THRUST_SCL": ("true", "thrust_coeff_scale", None),
            **{f"SIM_MOT{i + 1}_EFF": ("true", "rotor_effectiveness", i) for i in range(4)},
            "SIM_MOT_TAU": ("true", "motor_time_constant_s", None),
            "SIM_DRAG_SCL": ("true", "drag_scale", None),
            "SIM_WIND_SPD": ("wind", "mean_speed_m_s", None),
            "SIM_WIND_DIR": ("wind", "direction_from_deg", None),
            "SIM_WIND_REFH": ("wind", "reference_height_m", None),
            "SIM_WIND_TURB": ("wind", "turbulence", None),
            "SIM_GUST_AMP": ("wind", "gust_amplitude_m_s", None),
            "SIM_GUST_DUR": ("wind", "gust_duration_s", None),
            "SIM_GUST_INT": ("wind", "gust_mean_interval_s", None),
        }
    )
    return table


PARAMS = _param_table()


class Simulator:
    """Quadrotor + PX4-like autopilot, advanced one fixed physics step at a time."""

    def __init__(self, cfg: ModelConfig, seed: int = 0) -> None:
        self._cfg = cfg
        self.physics_dt_s = 1.0 / cfg.sim.physics_rate_hz
        turb_seed, gust_seed = np.random.SeedSequence(seed).spawn(2)
        self._turb_rng = np.random.default_rng(turb_seed)
        self._gust_rng = np.random.default_rng(gust_seed)
        self._x = np.zeros(N_STATE)
        self._x[QUAT] = 1.0
        self._w_cmd = np.zeros(4)
        self._work = np.zeros((6, N_STATE))
        self._f_body = np.zeros(3)
        self._phys = np.zeros(1, PHYS_DTYPE)
        self._gains = np.zeros(1, GAINS_DTYPE)
        self._ctl = np.zeros(1, CTL_DTYPE)
        self._env = np.zeros(1, ENV_DTYPE)
        self._ctl[0]["q_sp"] = (1.0, 0.0, 0.0, 0.0)
        env = self._env[0]
        env["contact"] = env["landed"] = 1.0
        env["specific_force_b"] = (0.0, 0.0, -GRAVITY_M_S2)
        self._step_count = 0
        self.crashes = 0  # times the state left the flight envelope (see _crash)
        self._noise = np.zeros((NOISE_BLOCK, 3))
        self._noise_i = NOISE_BLOCK  # empty: drawn on the first step
        self._gust_end_step = 0
        self._apply(cfg)
        self.hover_thrust_nominal = cfg.vehicle.hover_thrust()
        self.rate_loop_time_constant_s = _rate_loop_time_constant(cfg)
        # Compile the step now (or load it from numba's cache, ~6 s the first time on a new
        # machine), so that a running clock's first step does not stall its clients.
        _advance(0, self.physics_dt_s, self._x, self._w_cmd, self._phys, self._gains,
                 self._ctl, self._env, self._noise, 0, self._work, self._f_body)  # fmt: skip

    # --- configuration -------------------------------------------------------------------
    @property
    def config(self) -> ModelConfig:
        return self._cfg

    def _apply(self, cfg: ModelConfig) -> None:
        self._cfg = cfg
        _phys_record(cfg, self._phys[0])
        rates = (cfg.sim.rate_loop_hz, cfg.sim.attitude_loop_hz, cfg.sim.position_loop_hz)
        _gains_record(cfg.gains, rates, self._gains[0])
        self._plan_gust()

    def params(self) -> dict[str, float]:
        """Live-tunable parameters by PX4-style name (degrees and m/s as PX4 shows them)."""
        out = {}
        for name, (section, key, index) in PARAMS.items():
            value = getattr(getattr(self._cfg, section), key)
            if value is None:  # SIM_MOT_TAU unset: the nominal motor time constant is in force
                value = self._cfg.vehicle.motor_time_constant_up_s
            elif index == -1:
                value = sum(value) / 3.0
            elif index is not None:
                value = value[index]
            out[name] = float(value)
        return out

    def set_param(self, name: str, value: float) -> float:
        """Set a parameter live; returns the value now in force.

        Unknown name -> KeyError(name); a bad value -> ConfigError naming the parameter.
        """
        section, key, index = PARAMS[name]
        if index is not None:
            current = list(getattr(getattr(self._cfg, section), key))
            if index == -1:
                current = [value] * 3
            else:
                current[index] = value
            value = current
        try:
            cfg = self._cfg.replace_value(section, key, value)
        except ConfigError as err:
            raise ConfigError(f"{name}: {err}") from None
        self._apply(cfg)
        return self.params()[name]

    # --- arming and targets --------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self._ctl[0]["armed"])

    def arm(self) -> None:
        self._ctl[0]["armed"] = 1.0

    def disarm(self) -> None:
        ctl = self._ctl[0]
        ctl["armed"] = 0.0
        ctl["mode"] = MODE_IDLE
        ctl["motor_u"] = 0.0

    def set_target(self, target: PositionTarget | AttitudeTarget | None) -> None:
        """Follow ``target`` from the next step; None holds position if armed and airborne."""
        ctl = self._ctl[0]
        if target is None:
            if not (self.armed and not self._env[0]["landed"]):
                ctl["mode"] = MODE_IDLE
                ctl["thrust_sp"] = 0.0
                return
            target = PositionTarget(position_ned_m=self._x[POS : POS + 3].copy())
        if isinstance(target, PositionTarget):
            self._set_position_target(target)
        elif isinstance(target, AttitudeTarget):
            self._set_attitude_target(target)
        else:
            raise TypeError(f"unsupported target {target!r}")

    def _set_position_target(self, t: PositionTarget) -> None:
        ctl = self._ctl[0]
        if ctl["mode"] != MODE_POSITION:
            ctl["vel_int"] = 0.0
            ctl["t_next_pos"] = self._env[0]["time_s"]
            ctl["yaw_sp"] = self._yaw()
        ctl["mode"] = MODE_POSITION
        for key, value in (("pos_sp", t.position_ned_m), ("vel_ff", t.velocity_ned_m_s),
                           ("acc_ff", t.accel_ned_m_s2)):  # fmt: skip
            ctl[key] = np.nan if value is None else np.asarray(value, dtype=float)
        rate = np.nan if t.yaw_rate_rad_s is None else float(t.yaw_rate_rad_s)
        ctl["yawspeed_sp"] = rate
        if t.yaw_rad is not None and not math.isnan(t.yaw_rad):
            ctl["yaw_sp"] = float(t.yaw_rad)
        elif math.isnan(rate):  # neither: hold the current heading
            ctl["yaw_sp"] = self._yaw()

    def _set_attitude_target(self, t: AttitudeTarget) -> None:
        ctl = self._ctl[0]
        rates = np.zeros(3) if t.body_rates_rad_s is None else np.asarray(t.body_rates_rad_s)
        limit = self._gains[0]["rate_max_rad_s"]
        ctl["thrust_sp"] = min(max(float(t.thrust), 0.0), 1.0)
        ctl["yawspeed_ff"] = 0.0
        if t.q_wxyz is None:
            ctl["mode"] = MODE_RATES
            ctl["rates_ff"] = 0.0
            ctl["rate_sp"] = np.clip(rates, -limit, limit)
            return
        q = np.asarray(t.q_wxyz, dtype=float)
        ctl["mode"] = MODE_ATTITUDE
        ctl["q_sp"] = q / np.linalg.norm(q)
        ctl["rates_ff"] = rates

    # --- stepping ------------------------------------------------------------------------
    def step(self, n_steps: int = 1) -> None:
        """Advance ``n_steps`` physics steps (default one) of ``physics_dt_s`` each."""
        while n_steps > 0:
            if self._noise_i >= NOISE_BLOCK:
                self._noise = self._turb_rng.standard_normal((NOISE_BLOCK, 3))
                self._noise_i = 0
            if self._step_count >= self._gust_end_step:
                self._plan_gust()
            k = min(n_steps, NOISE_BLOCK - self._noise_i, self._gust_end_step - self._step_count)
            done, crashed = _advance(k, self.physics_dt_s, self._x, self._w_cmd, self._phys,
                            self._gains, self._ctl, self._env, self._noise, self._noise_i,
                            self._work, self._f_body)  # fmt: skip
            self._noise_i += done
            self._step_count += done
            n_steps -= done
            if crashed:
                self._crash()

    def _crash(self) -> None:
        """The state left the flight envelope: the vehicle lies disarmed on the ground.

        Like a crash in a PX4 SITL world: the simulation goes on (a diverged controller must
        not kill the plant), the vehicle rests level below where it was before the step that
        left the envelope, and ``crashes`` counts it for the autopilot to report.
        """
        x, env = self._x, self._env[0]
        north_east = x[POS : POS + 2]
        if not (np.all(np.isfinite(north_east)) and np.all(np.abs(north_east) < CRASH_DISTANCE_M)):
            north_east = np.zeros(2)
        self.disarm()
        self.set_state(
            position_ned_m=[north_east[0], north_east[1], 0.0],
            velocity_ned_m_s=np.zeros(3),
            q_wxyz=[1.0, 0.0, 0.0, 0.0],
            omega_body_rad_s=np.zeros(3),
            motor_speed_rad_s=np.zeros(4),
        )
        env["landed"] = 1.0
        self.crashes += 1

    def _plan_gust(self) -> None:
        """Schedule the next 1-cosine gust (Poisson arrivals) once the current one is over."""
        if self._step_count < self._gust_end_step and self._gust_end_step < 2**62:
            return
        wind, env, dt = self._cfg.wind, self._env[0], self.physics_dt_s
        if wind.gust_amplitude_m_s <= 0.0:
            env["gust_t0_s"] = math.inf
            self._gust_end_step = 2**62
            return
        start = self._step_count + int(self._gust_rng.exponential(wind.gust_mean_interval_s) / dt)
        heading = self._gust_rng.uniform(0.0, 2.0 * math.pi)
        if wind.mean_speed_m_s > 0.0:  # along the mean wind; a random heading in calm air
            env["gust_dir_ned"] = self._phys[0]["wind_to_ned"]
        else:
            env["gust_dir_ned"] = (math.cos(heading), math.sin(heading), 0.0)
        env["gust_t0_s"] = start * dt
        self._gust_end_step = start + math.ceil(wind.gust_duration_s / dt) + 1

    # --- state ---------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return float(self._env[0]["time_s"])

    def _yaw(self) -> float:
        return quat_to_euler(self._x[QUAT : QUAT + 4])[2]

    @property
    def state(self) -> TrueState:
        x, env = self._x, self._env[0]
        q = x[QUAT : QUAT + 4].copy()
        return TrueState(
            time_s=float(env["time_s"]),
            position_ned_m=x[POS : POS + 3].copy(),
            velocity_ned_m_s=x[VEL : VEL + 3].copy(),
            q_wxyz=q,
            omega_body_rad_s=x[RATES : RATES + 3].copy(),
            motor_speed_rad_s=x[MOTORS : MOTORS + 4].copy(),
            specific_force_body_m_s2=env["specific_force_b"].copy(),
            landed=bool(env["landed"]),
            wind_ned_m_s=env["wind_ned"].copy(),
            euler_rad=np.array(quat_to_euler(q)),
        )

    def truth_row(self) -> np.ndarray:
        """The true state as one float64 row in the order of ``TRUTH_COLUMNS``."""
        env = self._env[0]
        row = np.empty(len(TRUTH_COLUMNS))
        row[0] = env["time_s"]
        row[1:18] = self._x
        row[18:21] = env["wind_ned"]
        row[21] = env["landed"]
        return row

    def set_state(
        self,
        position_ned_m=None,
        velocity_ned_m_s=None,
        q_wxyz=None,
        omega_body_rad_s=None,
        motor_speed_rad_s=None,
    ) -> None:
        """Place the vehicle (e.g. start in the air); arguments left None keep their value."""
        x = self._x
        for start, n, value in ((POS, 3, position_ned_m), (VEL, 3, velocity_ned_m_s),
                                (QUAT, 4, q_wxyz), (RATES, 3, omega_body_rad_s),
                                (MOTORS, 4, motor_speed_rad_s)):  # fmt: skip
            if value is not None:
                x[start : start + n] = np.asarray(value, dtype=float)
        x[QUAT : QUAT + 4] /= np.linalg.norm(x[QUAT : QUAT + 4])
        airborne = x[POS + 2] < 0.0
        env = self._env[0]
        env["contact"] = env["landed"] = 0.0 if airborne else 1.0
        env["t_land_s"] = env["t_air_s"] = 0.0

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which the TRUE vehicle's thrust equals its weight."""
        phys = self._phys[0]
        return math.sqrt(phys["mass_kg"] * phys["gravity_m_s2"] / (4.0 * phys["k_f"]))

    def place_hovering(self, position_ned_m, yaw_rad: float = 0.0) -> None:
        """Put the vehicle in the air at rest, rotors at the TRUE hover speed, and arm it."""
        half = 0.5 * yaw_rad
        self.set_state(
            position_ned_m=position_ned_m,
            velocity_ned_m_s=np.zeros(3),
            q_wxyz=[math.cos(half), 0.0, 0.0, math.sin(half)],
            omega_body_rad_s=np.zeros(3),
            motor_speed_rad_s=[self.hover_rotor_speed_rad_s] * 4,
        )
        self.arm()


def _rate_loop_time_constant(cfg: ModelConfig) -> float:
    """63 % rise time of the closed roll-rate loop on the NOMINAL vehicle.

    Linear model at hover: normalized torque -> motor lag (mean of up / down) -> roll
    acceleration b = sum_i |mix_i y_i| k_f (w_max^2 - w_idle^2) / I_xx, closed with the rate
    PID at the rate-loop period; the step response's 63 % time is the first-order equivalent.
    """
    v, gains = cfg.vehicle, cfg.gains
    arm = sum(-MIX_QUAD_X[i, 0] * v.rotor_positions_m[i][1] for i in range(4))
    b = (
        arm
        * v.motor_constant_n_per_rad2_s2
        * (v.max_rot_velocity_rad_s**2 - v.idle_rot_velocity_rad_s**2)
        / v.inertia_kg_m2[0]
    )
    tau_m = 0.5 * (v.motor_time_constant_up_s + v.motor_time_constant_down_s)
    dt = 1.0 / cfg.sim.rate_loop_hz
    kp, ki, kd = gains.mc_rollrate_p, gains.mc_rollrate_i, gains.mc_rollrate_d
    rate = torque_lagged = integral = omega_dot = 0.0
    for k in range(int(2.0 / dt)):
        err = 1.0 - rate
        u = kp * err + integral - kd * omega_dot
        integral += ki * err * dt
        torque_lagged += (u - torque_lagged) * (1.0 - math.exp(-dt / tau_m))
        omega_dot = b * torque_lagged
        rate += omega_dot * dt
        if rate >= 1.0 - math.exp(-1.0):
            return (k + 1) * dt
    return 2.0
