"""PX4-style flight control on the NOMINAL vehicle: targets tracked, limits respected."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmrac.plant_sitl.model import AttitudeTarget, ModelConfig, PositionTarget, Simulator
from dmrac.rotations import euler_to_quaternion

pytestmark = pytest.mark.timeout(60)


def _hovering(config: dict | None = None, altitude_m: float = 5.0) -> Simulator:
    sim = Simulator(ModelConfig.from_dict(config or {}), seed=0)
    sim.place_hovering([0.0, 0.0, -altitude_m])
    return sim


def _run(sim: Simulator, seconds: float) -> None:
    sim.step(round(seconds / sim.physics_dt_s))


def _body_z_angle(q1: np.ndarray, q2: np.ndarray) -> float:
    """Angle [rad] between the body z axes (thrust axes) of two attitudes."""

    def body_z(q):
        w, x, y, z = q
        return np.array([2 * (w * y + x * z), 2 * (y * z - w * x), w * w - x * x - y * y + z * z])

    return math.acos(min(1.0, float(body_z(q1) @ body_z(q2))))


def test_position_step_is_reached():
    sim = _hovering()
    target = np.array([2.0, -1.0, -7.0])
    sim.set_target(PositionTarget(position_ned_m=target, yaw_rad=0.5))
    overshoot = 0.0
    for _ in range(100):
        _run(sim, 0.1)
        overshoot = max(overshoot, sim.state.position_ned_m[0] - target[0])
    s = sim.state
    assert np.linalg.norm(s.position_ned_m - target) < 0.1
    assert s.euler_rad[2] == pytest.approx(0.5, abs=math.radians(2.0))
    assert overshoot < 0.5


def test_take_off_from_the_ground_to_a_position_target():
    sim = Simulator(ModelConfig.from_dict({}))
    assert sim.state.landed
    sim.arm()
    sim.set_target(PositionTarget(position_ned_m=np.array([0.0, 0.0, -3.0])))
    _run(sim, 10.0)
    s = sim.state
    assert not s.landed
    assert np.linalg.norm(s.position_ned_m - [0.0, 0.0, -3.0]) < 0.1


def test_velocity_target_is_tracked():
    sim = _hovering()
    vel = np.array([1.5, -0.5, -0.3])
    sim.set_target(PositionTarget(velocity_ned_m_s=vel))
    _run(sim, 6.0)
    np.testing.assert_allclose(sim.state.velocity_ned_m_s, vel, atol=0.05)


def test_velocity_with_nan_position_components_holds_the_controlled_ones():
    sim = _hovering()
    sim.set_target(
        PositionTarget(
            position_ned_m=np.array([np.nan, np.nan, -6.0]),
            velocity_ned_m_s=np.array([1.0, 0.0, np.nan]),
        )
    )
    _run(sim, 8.0)
    s = sim.state
    assert s.velocity_ned_m_s[0] == pytest.approx(1.0, abs=0.05)
    assert s.position_ned_m[2] == pytest.approx(-6.0, abs=0.1)


def test_yaw_rate_target_turns_the_heading():
    sim = _hovering()
    sim.set_target(PositionTarget(position_ned_m=np.array([0.0, 0.0, -5.0]), yaw_rate_rad_s=0.5))
    _run(sim, 4.0)
    assert sim.state.omega_body_rad_s[2] == pytest.approx(0.5, abs=0.05)


def test_attitude_target_is_tracked():
    sim = _hovering(altitude_m=50.0)
    roll, pitch, yaw = math.radians(10.0), math.radians(-5.0), math.radians(30.0)
    thrust = sim.hover_thrust_nominal / (math.cos(roll) * math.cos(pitch))
    sim.set_target(AttitudeTarget(q_wxyz=euler_to_quaternion(roll, pitch, yaw), thrust=thrust))
    _run(sim, 0.5)
    # PX4 tilts first: the thrust axis is there while the slower yaw is still turning
    assert _body_z_angle(sim.state.q_wxyz, euler_to_quaternion(roll, pitch, yaw)) < math.radians(
        1.0
    )
    _run(sim, 2.5)
    e = sim.state.euler_rad
    np.testing.assert_allclose(e, [roll, pitch, yaw], atol=math.radians(1.5))


def test_body_rate_target_is_tracked():
    sim = _hovering(altitude_m=50.0)
    sim.set_target(AttitudeTarget(body_rates_rad_s=np.array([1.0, 0.0, 0.0]), thrust=0.4))
    _run(sim, 0.2)
    assert sim.state.omega_body_rad_s[0] == pytest.approx(1.0, rel=0.08)  # PX4 gains: ~5 % over
    sim.set_target(AttitudeTarget(body_rates_rad_s=np.array([0.0, -0.5, 0.8]), thrust=0.4))
    _run(sim, 1.5)
    np.testing.assert_allclose(sim.state.omega_body_rad_s, [0.0, -0.5, 0.8], atol=0.05)


def test_rate_loop_time_constant_matches_the_closed_loop():
    sim = _hovering(altitude_m=50.0)
    tau = sim.rate_loop_time_constant_s
    assert 0.01 < tau < 0.2
    sim.set_target(AttitudeTarget(body_rates_rad_s=np.array([1.0, 0.0, 0.0]), thrust=0.4))
    _run(sim, tau)
    assert sim.state.omega_body_rad_s[0] == pytest.approx(1.0 - math.exp(-1.0), abs=0.1)


def test_tilt_speed_and_climb_limits_are_respected():
    gains = {"mpc_tiltmax_air": 20.0, "mpc_xy_vel_max": 3.0, "mpc_z_vel_max_up": 1.0}
    sim = _hovering({"gains": gains})
    sim.set_target(PositionTarget(position_ned_m=np.array([40.0, 30.0, -25.0])))
    max_tilt = max_speed = max_climb = 0.0
    for _ in range(800):
        _run(sim, 0.025)
        s = sim.state
        roll, pitch = s.euler_rad[:2]
        tilt = math.acos(min(1.0, math.cos(roll) * math.cos(pitch)))
        max_tilt = max(max_tilt, tilt)
        max_speed = max(max_speed, float(np.linalg.norm(s.velocity_ned_m_s[:2])))
        max_climb = max(max_climb, -s.velocity_ned_m_s[2])
    assert max_tilt < math.radians(21.0)
    assert max_tilt > math.radians(10.0)  # the limit was really approached
    assert 2.5 < max_speed < 3.2
    assert 0.9 < max_climb < 1.1


def test_thrust_and_rate_commands_are_clipped():
    sim = _hovering(altitude_m=50.0)
    sim.set_target(AttitudeTarget(body_rates_rad_s=np.array([50.0, 0.0, 0.0]), thrust=3.0))
    _run(sim, 0.5)
    s = sim.state
    assert np.all(s.motor_speed_rad_s <= sim.config.vehicle.max_rot_velocity_rad_s)
    assert s.omega_body_rad_s[0] < math.radians(220.0) * 1.05


def test_disarmed_means_motors_stop():
    sim = _hovering()
    sim.set_target(PositionTarget(position_ned_m=np.array([0.0, 0.0, -5.0])))
    _run(sim, 1.0)
    sim.disarm()
    _run(sim, 0.5)
    assert np.all(sim.state.motor_speed_rad_s < 1.0)
    assert sim.state.velocity_ned_m_s[2] > 3.0  # falling


def test_wind_from_the_west_drifts_an_attitude_hold_vehicle_east():
    sim = _hovering({"wind": {"mean_speed_m_s": 5.0, "direction_from_deg": 270.0}})
    sim.set_target(
        AttitudeTarget(q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), thrust=sim.hover_thrust_nominal)
    )
    _run(sim, 5.0)
    s = sim.state
    assert s.position_ned_m[1] > 2.0 and s.velocity_ned_m_s[1] > 1.0
    assert abs(s.position_ned_m[0]) < 0.05 * s.position_ned_m[1]


def test_position_hold_rejects_wind_and_param_change_moves_the_drift():
    sim = _hovering()
    sim.set_target(None)
    _run(sim, 2.0)
    sim.set_param("SIM_WIND_SPD", 8.0)
    sim.set_param("SIM_WIND_DIR", 0.0)  # from the north: pushes the vehicle south (-x)
    _run(sim, 0.5)
    assert sim.state.velocity_ned_m_s[0] < -0.05
    _run(sim, 15.0)
    s = sim.state
    assert np.linalg.norm(s.position_ned_m - [0.0, 0.0, -5.0]) < 0.1
    assert s.euler_rad[1] < math.radians(-3.0)  # nose down: thrust tilted north, into the wind


def test_land_detector_on_descent():
    sim = _hovering(altitude_m=1.0)
    sim.set_target(
        PositionTarget(
            position_ned_m=np.array([0.0, 0.0, np.nan]), velocity_ned_m_s=np.array([0, 0, 0.7])
        )
    )
    _run(sim, 2.0)
    assert not sim.state.landed or sim.state.position_ned_m[2] == 0.0
    _run(sim, 2.0)
    s = sim.state
    assert s.landed and s.position_ned_m[2] == 0.0
    assert np.all(s.motor_speed_rad_s < sim.config.vehicle.idle_rot_velocity_rad_s + 1.0)
