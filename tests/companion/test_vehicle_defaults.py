"""The companion's NOMINAL vehicle defaults are the plant's NOMINAL vehicle (iris.toml).

Each default of :class:`dmrac.companion.config.VehicleConfig` is computed here again from
the plant's model config, by the derivation its docstring gives; the tolerances are the
rounding of the written defaults (4 decimals for the hover thrust and the rate-loop and
attitude-loop time constants, 3 for the drag).
"""

from __future__ import annotations

import numpy as np
import pytest

from dmrac.companion.config import VehicleConfig
from dmrac.constants import GRAVITY_M_S2
from dmrac.plant_sitl.battery import hover_rotor_speed
from dmrac.plant_sitl.model import ModelConfig, Simulator

ROUNDING_4_DECIMALS = 5e-5
ROUNDING_3_DECIMALS = 5e-4


@pytest.fixture(scope="module")
def nominal() -> ModelConfig:
    """The plant's NOMINAL vehicle and autopilot (no scenario: the model's defaults)."""
    return ModelConfig.from_dict({})


def test_hover_thrust_is_the_plants_nominal_hover_thrust(nominal):
    # PX4's affine thrust model: u_hover = (m g / (4 k_f) - w_idle^2) / (w_max^2 - w_idle^2)
    plant = nominal.vehicle.hover_thrust()
    assert VehicleConfig().hover_thrust == pytest.approx(plant, abs=ROUNDING_4_DECIMALS)
    # the plant's autopilot is tuned with the same value (MPC_THR_HOVER)
    assert nominal.gains.mpc_thr_hover == plant


def test_rate_loop_time_constant_is_the_plants_closed_roll_rate_loop(nominal):
    plant = Simulator(nominal, 0).rate_loop_time_constant_s
    roll, pitch, yaw = VehicleConfig().rate_loop_time_constant_s
    assert roll == pitch == pytest.approx(plant, abs=ROUNDING_4_DECIMALS)
    # yaw: a design value above every autopilot's roll loop (the docstring's reason)
    assert yaw > plant


def test_attitude_time_constant_is_the_plants_attitude_loop_over_its_rate_loop(nominal):
    # 1 / MC_ROLL_P in series with the closed roll-rate loop, two lags taken as one
    plant = 1.0 / nominal.gains.mc_roll_p + Simulator(nominal, 0).rate_loop_time_constant_s
    assert VehicleConfig().attitude_time_constant_s == pytest.approx(plant, abs=ROUNDING_4_DECIMALS)


def test_drag_per_mass_is_the_plants_linear_drag_at_hover(nominal):
    v = nominal.vehicle
    w_hover = hover_rotor_speed(v.mass_kg, v.motor_constant_n_per_rad2_s2, GRAVITY_M_S2)
    # fuselage drag on every axis; rotor drag (4 rotors at hover speed) in the rotor plane only
    rotor = 4.0 * v.rotor_drag_coefficient * w_hover * np.array([1.0, 1.0, 0.0])
    plant = (np.array(v.body_drag_coeff_n_s_m) + rotor) / v.mass_kg
    np.testing.assert_allclose(VehicleConfig().drag_per_mass_1_s, plant, atol=ROUNDING_3_DECIMALS)
