"""Vehicle physics: equilibrium, free fall, Euler's equations, integrator, ground, wind."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmrac.constants import GRAVITY_M_S2
from dmrac.errors import ConfigError
from dmrac.plant_sitl.model import (
    TRUTH_COLUMNS,
    AttitudeTarget,
    ModelConfig,
    PositionTarget,
    Simulator,
)
from dmrac.plant_sitl.model.dynamics import N_STATE, vehicle_derivative
from dmrac.plant_sitl.model.wind import w20_for_level

pytestmark = pytest.mark.timeout(60)
RATES = slice(10, 13)


def _sim(config: dict | None = None, seed: int = 0) -> Simulator:
    return Simulator(ModelConfig.from_dict(config or {}), seed=seed)


def _hovering(config: dict | None = None, altitude_m: float = 5.0) -> Simulator:
    sim = _sim(config)
    sim.place_hovering([0.0, 0.0, -altitude_m])
    return sim


def _derivative(sim: Simulator, wind_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    """State derivative of the simulator's TRUE vehicle with the rotor commands = speeds."""
    x = sim._x.copy()
    dx = np.zeros(N_STATE)
    vehicle_derivative(x, x[13:17].copy(), np.array(wind_ned, float), sim._phys[0], dx)
    return dx


def test_hover_equilibrium_at_the_hover_thrust():
    sim = _hovering()
    sim.set_target(AttitudeTarget(body_rates_rad_s=np.zeros(3), thrust=sim.hover_thrust_nominal))
    sim.step(400)
    s = sim.state
    np.testing.assert_allclose(s.motor_speed_rad_s, sim.hover_rotor_speed_rad_s, rtol=1e-9)
    np.testing.assert_allclose(s.specific_force_body_m_s2, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-9)
    np.testing.assert_allclose(s.velocity_ned_m_s, 0.0, atol=1e-9)
    np.testing.assert_allclose(s.omega_body_rad_s, 0.0, atol=1e-9)
    assert abs(s.position_ned_m[2] + 5.0) < 1e-9
    assert not s.landed


def test_free_fall_accelerates_at_g():
    sim = _sim()
    sim.set_state(position_ned_m=[0.0, 0.0, -100.0])
    sim.step()
    s = sim.state
    assert not sim.armed and np.all(s.motor_speed_rad_s == 0.0)
    # at rest in still air there is no drag yet: the accelerometer reads zero, a_d = g
    np.testing.assert_array_equal(s.specific_force_body_m_s2, 0.0)
    assert s.velocity_ned_m_s[2] / sim.physics_dt_s == pytest.approx(GRAVITY_M_S2, rel=2e-4)
    # and later the fall follows v = g / k (1 - exp(-k t)) with the linear drag k = D_z / m
    sim.step(399)
    k = sim.config.vehicle.body_drag_coeff_n_s_m[2] / sim.config.vehicle.mass_kg
    assert sim.state.velocity_ned_m_s[2] == pytest.approx(
        GRAVITY_M_S2 / k * (1 - math.exp(-k)), rel=1e-9
    )
    np.testing.assert_array_equal(s.velocity_ned_m_s[:2], 0.0)
    assert not s.landed


@pytest.mark.parametrize("inertia_scale", [1.0, [2.0, 0.5, 3.0]])
def test_torque_step_gives_inverse_inertia_times_torque(inertia_scale):
    sim = _sim({"true": {"inertia_scale": inertia_scale}})
    w = np.array([600.0, 650.0, 700.0, 560.0])
    sim.set_state(position_ned_m=[0.0, 0.0, -10.0], motor_speed_rad_s=w)
    v = sim.config.vehicle
    thrust = v.motor_constant_n_per_rad2_s2 * w**2
    r = np.array(v.rotor_positions_m)
    # r x (0, 0, -T) summed, plus the rotor reaction torques about body z
    torque = np.array(
        [
            -(r[:, 1] * thrust).sum(),
            (r[:, 0] * thrust).sum(),
            (np.array(v.rotor_directions) * v.moment_constant_m * thrust).sum(),
        ]
    )
    inertia = np.array(v.inertia_kg_m2) * np.array(sim.config.true.inertia_scale)
    np.testing.assert_allclose(_derivative(sim)[RATES], torque / inertia, rtol=1e-12)


def test_quaternion_norm_stays_one_in_an_aggressive_manoeuvre():
    sim = _hovering(altitude_m=2000.0)
    rates = np.array([[4.0, -3.0, 2.0], [-5.0, 2.0, -1.5], [1.0, 5.0, 3.0]])
    worst = 0.0
    for k in range(120):  # 60 s in 0.5 s segments of fast rotation
        sim.set_target(AttitudeTarget(body_rates_rad_s=rates[k % 3], thrust=0.5))
        for _ in range(20):
            sim.step(10)
            worst = max(worst, abs(np.linalg.norm(sim.state.q_wxyz) - 1.0))
    assert np.linalg.norm(sim.state.omega_body_rad_s) > 1.0  # it really was rotating
    assert worst < 1e-12


def test_no_drift_in_still_air_with_position_hold():
    sim = _hovering()
    sim.set_target(None)  # armed and airborne: hold the current position
    sim.step(int(30.0 / sim.physics_dt_s))
    s = sim.state
    assert np.linalg.norm(s.position_ned_m - [0.0, 0.0, -5.0]) < 0.03
    assert np.linalg.norm(s.velocity_ned_m_s) < 0.01


def test_ground_holds_a_disarmed_vehicle_without_sinking():
    sim = _sim()
    lowest = 0.0
    for _ in range(400):
        sim.step(10)
        lowest = max(lowest, sim.state.position_ned_m[2])
    s = sim.state
    assert lowest == 0.0 and s.landed
    np.testing.assert_array_equal(s.velocity_ned_m_s, 0.0)
    np.testing.assert_allclose(s.specific_force_body_m_s2, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-12)


def test_touchdown_does_not_bounce_and_lands():
    sim = _sim()
    sim.set_state(position_ned_m=[0.0, 0.0, -0.5])
    touched = False
    for _ in range(800):
        sim.step()
        z = sim.state.position_ned_m[2]
        assert z <= 0.0  # never below the ground plane
        if touched:
            assert z == 0.0  # and never leaves it again: no bounce
        touched = touched or z == 0.0
    assert touched and sim.state.landed


@pytest.mark.parametrize("armed", [False, True])
def test_ground_friction_holds_the_vehicle_in_6_m_s_wind(armed):
    sim = _sim({"wind": {"mean_speed_m_s": 6.0, "profile": "uniform"}})
    if armed:
        sim.arm()  # motors at idle, rotor drag adds to the fuselage drag
    sim.step(4000)
    s = sim.state
    assert s.wind_ned_m_s[1] == pytest.approx(6.0)
    np.testing.assert_array_equal(s.position_ned_m, 0.0)
    assert s.landed


def test_wind_boundary_layer_power_law():
    cfg = {"wind": {"mean_speed_m_s": 5.0, "direction_from_deg": 270.0, "reference_height_m": 10.0}}
    speeds = {}
    for h in (10.0, 2.5):
        sim = _hovering(cfg, altitude_m=h)
        sim.step()
        wind = sim.state.wind_ned_m_s
        assert wind[0] == pytest.approx(0.0, abs=1e-12) and wind[2] == 0.0  # from the west
        speeds[h] = wind[1]
    assert speeds[10.0] == pytest.approx(5.0, rel=1e-12)
    assert speeds[2.5] == pytest.approx(5.0 * 0.25 ** (1.0 / 7.0), rel=1e-12)


def test_wind_boundary_layer_log_law():
    z0 = 0.03
    cfg = {"wind": {"mean_speed_m_s": 8.0, "profile": "log", "roughness_length_m": z0}}
    sim = _hovering(cfg, altitude_m=3.0)
    sim.step()
    expected = 8.0 * math.log(3.0 / z0) / math.log(10.0 / z0)
    assert np.linalg.norm(sim.state.wind_ned_m_s) == pytest.approx(expected, rel=1e-12)


def _wind_record(seed: int, seconds: float, turbulence: float = 1.0) -> np.ndarray:
    sim = _sim({"wind": {"mean_speed_m_s": 8.0, "profile": "uniform", "turbulence": turbulence}},
               seed=seed)  # fmt: skip
    out = np.empty((int(seconds * 40), 3))
    for k in range(len(out)):
        sim.step(10)
        out[k] = sim.state.wind_ned_m_s
    return out


def test_dryden_turbulence_is_seeded():
    a, b, c = (_wind_record(seed, 5.0) for seed in (3, 3, 4))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05


def test_dryden_turbulence_has_the_configured_intensity():
    # on the ground: MIL-F-8785C at its 10 ft floor; light turbulence W20 = 15 kt
    rec = _wind_record(seed=0, seconds=600.0)[400:]  # drop the filter's 10 s start-up
    h_ft = 10.0
    sigma_w = 0.1 * w20_for_level(1.0)
    sigma_u = sigma_w / (0.177 + 0.000823 * h_ft) ** 0.4
    along, across, vertical = rec[:, 1] - 8.0, rec[:, 0], rec[:, 2]  # wind from the west
    assert np.std(along) == pytest.approx(sigma_u, rel=0.25)
    assert np.std(across) == pytest.approx(sigma_u, rel=0.25)
    assert np.std(vertical) == pytest.approx(sigma_w, rel=0.25)
    assert abs(np.mean(along)) < 0.5 * sigma_u


def test_centre_of_pressure_above_cg_rolls_downwind():
    wind_east = (0.0, 6.0, 0.0)
    base = _hovering({"true": {"cop_offset_m": [0.0, 0.0, 0.0]}})
    high = _hovering({"true": {"cop_offset_m": [0.0, 0.0, -0.05]}})
    d_roll = _derivative(high, wind_east)[10] - _derivative(base, wind_east)[10]
    # fuselage drag 0.1 N/(m/s) * 6 m/s pushes east 0.05 m above the CG: +roll (right down)
    assert d_roll == pytest.approx(0.05 * 0.1 * 6.0 / 0.029125, rel=1e-9)


def test_true_mass_scale_changes_the_hover_thrust():
    sim = _hovering({"true": {"mass_scale": 1.3}})
    sim.set_target(None)
    sim.step(int(20.0 / sim.physics_dt_s))
    s = sim.state
    assert abs(s.position_ned_m[2] + 5.0) < 0.05
    w = s.motor_speed_rad_s.mean()
    assert w == pytest.approx(sim.hover_rotor_speed_rad_s, rel=0.01)
    v = sim.config.vehicle
    u = (w**2 - v.idle_rot_velocity_rad_s**2) / (
        v.max_rot_velocity_rad_s**2 - v.idle_rot_velocity_rad_s**2
    )
    assert u == pytest.approx(v.hover_thrust(mass_kg=1.3 * v.mass_kg), rel=0.02)
    assert u > 1.2 * sim.hover_thrust_nominal


def test_cg_offset_needs_a_rate_integrator_to_hold_attitude():
    sim = _hovering({"true": {"cg_offset_m": [0.03, 0.0, 0.0]}})
    sim.set_target(None)
    sim.step(int(10.0 / sim.physics_dt_s))
    s = sim.state
    # the forward CG is carried by the front motors (1 and 3) and the vehicle stays level
    assert s.motor_speed_rad_s[[0, 2]].mean() > s.motor_speed_rad_s[[1, 3]].mean() + 20.0
    assert np.abs(s.euler_rad[:2]).max() < math.radians(1.0)


def test_a_weak_rotor_gives_less_thrust_and_a_moment_the_autopilot_holds():
    weak = {"true": {"rotor_effectiveness": [0.75, 1.0, 1.0, 1.0]}}
    base, damaged = _hovering(), _hovering(weak)
    dx_base, dx_weak = _derivative(base), _derivative(damaged)
    # rotor 1 (front right, ccw) at 75 %: a quarter of its hover thrust T_h = m g / 4 is lost
    t_h = 1.5 * GRAVITY_M_S2 / 4.0
    assert dx_weak[5] - dx_base[5] == pytest.approx(0.25 * t_h / 1.5, rel=1e-6)  # sinks
    # it sits 0.22 m right of the CG: the lost lift rolls the vehicle right (positive), and,
    # 0.13 m forward, pitches it nose down
    i_xx = 0.029125
    assert dx_weak[10] - dx_base[10] == pytest.approx(0.22 * 0.25 * t_h / i_xx, rel=1e-6)
    assert dx_weak[11] - dx_base[11] < 0.0
    # in closed loop the rate integrator takes it: the vehicle stays level, rotor 1 faster
    damaged.set_target(None)
    damaged.step(int(10.0 / damaged.physics_dt_s))
    s = damaged.state
    assert s.motor_speed_rad_s[0] > s.motor_speed_rad_s[1:].max() + 20.0
    assert np.abs(s.euler_rad[:2]).max() < math.radians(2.0)
    with pytest.raises(ConfigError, match="rotor_effectiveness"):
        ModelConfig.from_dict({"true": {"rotor_effectiveness": [0.75, 1.0, 1.0]}})


def test_same_seed_and_inputs_give_identical_truth():
    cfg = {"wind": {"mean_speed_m_s": 5.0, "turbulence": 2.0, "gust_amplitude_m_s": 3.0,
                    "gust_mean_interval_s": 2.0}}  # fmt: skip
    rows = []
    for _ in range(2):
        sim = _hovering(cfg)
        sim.set_target(PositionTarget(position_ned_m=np.array([1.0, 2.0, -6.0])))
        rec = []
        for _ in range(200):
            sim.step(20)
            rec.append(sim.truth_row())
        rows.append(np.array(rec))
    np.testing.assert_array_equal(rows[0], rows[1])
    assert rows[0].shape[1] == len(TRUTH_COLUMNS)


def test_gusts_are_one_minus_cosine_along_the_wind():
    sim = _sim({"wind": {"mean_speed_m_s": 4.0, "profile": "uniform", "gust_amplitude_m_s": 5.0,
                         "gust_duration_s": 1.0, "gust_mean_interval_s": 3.0}})  # fmt: skip
    east = []
    for _ in range(8000):
        sim.step()
        east.append(sim.state.wind_ned_m_s[1])
    east = np.array(east)
    assert east.max() == pytest.approx(9.0, abs=0.01)  # mean + full gust amplitude
    assert east.min() == pytest.approx(4.0, abs=1e-9)


def test_config_round_trip_and_errors_name_key_and_value():
    cfg = ModelConfig.from_dict({"true": {"inertia_scale": 1.2}, "noise": {"state_variance": 0.01}})
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.vehicle.mass_kg == 1.5 and cfg.true.inertia_scale == (1.2, 1.2, 1.2)
    with pytest.raises(ConfigError, match=r"wind\.mean_speed_m_s: expected a number >= 0.*got -3"):
        ModelConfig.from_dict({"wind": {"mean_speed_m_s": -3}})
    with pytest.raises(ConfigError, match=r"vehicle\.mass_kg.*got 'heavy'"):
        ModelConfig.from_dict({"vehicle": {"mass_kg": "heavy"}})
    with pytest.raises(ConfigError, match=r"gains\.mc_roll_q: unknown key"):
        ModelConfig.from_dict({"gains": {"mc_roll_q": 1.0}})
    with pytest.raises(ConfigError, match=r"sim\.physics_rate_hz.*>= 400.*got 200"):
        ModelConfig.from_dict({"sim": {"physics_rate_hz": 200}})
    with pytest.raises(ConfigError, match=r"wind\.profile: expected one of"):
        ModelConfig.from_dict({"wind": {"profile": "cubic"}})


def test_set_param_applies_live_and_validates():
    sim = _sim()
    assert sim.set_param("SIM_WIND_SPD", 7.5) == 7.5
    assert sim.set_param("SIM_INERTIA_SCL", 1.5) == 1.5
    assert sim.config.true.inertia_scale == (1.5, 1.5, 1.5)
    assert sim.params()["MPC_TILTMAX_AIR"] == 45.0
    assert all(len(name) <= 16 for name in sim.params())
    with pytest.raises(KeyError):
        sim.set_param("NO_SUCH_PARAM", 1.0)
    with pytest.raises(ConfigError, match="SIM_WIND_TURB.*got 4"):
        sim.set_param("SIM_WIND_TURB", 4)
    sim.step()
    assert sim.state.wind_ned_m_s[1] > 0.0  # the new wind blows at the vehicle


@pytest.mark.parametrize(
    "state",
    [
        {"velocity_ned_m_s": [150.0, 0.0, 0.0]},  # beyond any flight envelope
        {"q_wxyz": [math.nan, 0.0, 0.0, 0.0]},  # what a diverged integration leaves
    ],
)
def test_leaving_the_envelope_crashes_the_vehicle_and_the_simulation_goes_on(state):
    sim = _hovering()
    sim.set_state(position_ned_m=[3.0, -2.0, -5.0], **state)
    sim.step(10)
    assert sim.crashes == 1
    s = sim.state
    assert not sim.armed and s.landed
    assert np.all(np.isfinite(sim.truth_row()))
    np.testing.assert_allclose(s.position_ned_m, [3.0, -2.0, 0.0], atol=1e-6)
    sim.step(400)  # lies still on the ground
    assert sim.crashes == 1
    np.testing.assert_allclose(sim.state.position_ned_m, [3.0, -2.0, 0.0], atol=1e-3)
