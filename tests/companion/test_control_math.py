"""Trajectories' analytic derivatives, the thrust mapping, config validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmrac import rotations as rot
from dmrac.companion.config import CompanionConfig, OuterLoopConfig, TrajectoryConfig, load
from dmrac.companion.outer_loop import ThrustMapping
from dmrac.companion.trajectories import from_config
from dmrac.constants import GRAVITY_M_S2
from dmrac.errors import ConfigError, UserError


@pytest.mark.parametrize("name", ["hover", "step", "circle", "figure8", "waypoints"])
def test_derivatives_match_finite_differences(name):
    traj = from_config(TrajectoryConfig(name=name, step_time_s=1.0, duration_s=4.0))
    h = 1e-5
    for t in np.linspace(0.01, traj.duration_s - 0.01, 37):
        a, b, c = traj.reference(t - h), traj.reference(t), traj.reference(t + h)
        assert np.allclose((c.position_m - a.position_m) / (2 * h), b.velocity_m_s, atol=1e-4)
        assert np.allclose((c.velocity_m_s - a.velocity_m_s) / (2 * h), b.accel_m_s2, atol=1e-3)
    end = traj.reference(traj.duration_s + 1.0)
    assert np.allclose(end.velocity_m_s, 0.0) and np.allclose(end.accel_m_s2, 0.0)


def test_unknown_trajectory_lists_the_known_ones():
    with pytest.raises(UserError, match="known: hover, step, circle, figure8, waypoints"):
        TrajectoryConfig(name="spiral")


def test_thrust_mapping_hover_tilt_and_thrust_limits():
    mapping = ThrustMapping(OuterLoopConfig(max_tilt_deg=30.0), hover_thrust=0.35)
    hover = mapping(np.zeros(3), yaw_rad=0.3)
    assert hover.thrust == pytest.approx(0.35)
    assert np.allclose(hover.euler_rad, [0.0, 0.0, 0.3], atol=1e-12)
    assert not hover.saturated
    # 1 m/s^2 north needs pitch down (nose down = negative pitch in FRD/NED) of atan(1/g)
    north = mapping(np.array([1.0, 0.0, 0.0]), yaw_rad=0.0)
    assert north.euler_rad[1] == pytest.approx(-math.atan(1.0 / GRAVITY_M_S2), abs=1e-9)
    assert north.thrust == pytest.approx(0.35 * math.hypot(1.0, GRAVITY_M_S2) / GRAVITY_M_S2)
    steep = mapping(np.array([5.0, 5.0, 0.0]), yaw_rad=0.0)
    R = rot.euler_to_rotation(*steep.euler_rad)
    tilt = math.acos(R[2, 2])
    assert steep.saturated and tilt == pytest.approx(math.radians(30.0), abs=1e-9)
    assert np.allclose(rot.euler_to_quaternion(*steep.euler_rad), steep.q_wxyz, atol=1e-9)
    up = mapping(np.array([0.0, 0.0, -30.0]), 0.0)  # vertical limit 4 m/s^2 first
    assert up.saturated and up.thrust == pytest.approx(0.35 * (GRAVITY_M_S2 + 4.0) / GRAVITY_M_S2)
    strong = ThrustMapping(OuterLoopConfig(max_accel_m_s2=(6.0, 40.0)), hover_thrust=0.35)
    assert strong(np.array([0.0, 0.0, -30.0]), 0.0).thrust == pytest.approx(0.9)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (
            {"outer_loop": {"max_tilt_deg": 95}},
            r"outer_loop.max_tilt_deg: expected a number in \[1, 80\], got 95",
        ),
        (
            {"link": {"backend": "dronekit"}},
            r"link.backend: expected one of \['pymavlink', 'mavsdk'\]",
        ),
        ({"controller": {"nmae": "dmrac"}}, r"controller.nmae: unknown key"),
        ({"session": {"timeouts": 1}}, r"session.timeouts: unknown key"),
        (
            {"vehicle": {"hover_thrust": "half"}},
            r"vehicle.hover_thrust: expected a finite number, got 'half'",
        ),
        (
            {"controller": {"position_input": ["altitude", "airspeed"]}},
            r"controller.position_input: expected a list of distinct signals from "
            r"\['altitude', .*\], got \['altitude', 'airspeed'\]",
        ),
        (
            {
                "controller": {"configuration": "position", "name": "dmrac"},
                "adaptive": {"network": {"input_scale": [1.0, 2.0]}},
            },
            r"adaptive.network.input_scale: expected 1 or 6 values, got \[1.0, 2.0\] "
            r"\(the adaptive input z of the position configuration has 6 values: "
            r"position_error, velocity_error\)",
        ),
        (
            {
                "controller": {
                    "configuration": "position",
                    "name": "gpmrac",
                    "position_input": ["altitude", "velocity"],
                },
                "adaptive": {"gp": {"length_scale": [0.5] * 6}},
            },
            r"adaptive.gp.length_scale: expected 1 or 4 values",
        ),
    ],
)
def test_bad_config_values_name_key_and_value(data, match):
    with pytest.raises(ConfigError, match=match):
        CompanionConfig.from_dict(data)


def test_config_file_round_trip(tmp_path):
    import tomli_w

    cfg = CompanionConfig().with_values(trajectory__name="circle", controller__name="mrac")
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(cfg.to_dict()))
    assert load(path) == cfg
