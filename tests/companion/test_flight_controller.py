"""What the flight controller tells its callers about the inner loop and the core."""

from __future__ import annotations

import pytest

from dmrac.adaptive.controllers import BaselineController, DMRACController
from dmrac.companion.config import CONTROLLERS, CompanionConfig
from dmrac.companion.inner_loop import FlightController
from dmrac.experiment.config import ROLES


@pytest.mark.timeout(60)
@pytest.mark.parametrize("configuration", ["attitude", "position"])
@pytest.mark.parametrize(
    ("name", "core"), [("pid", "baseline"), ("gpmrac", "gpmrac"), ("dmrac", "dmrac")]
)
def test_accessors_name_the_configuration_the_core_and_dmrac(
    configuration: str, name: str, core: str
) -> None:
    cfg = CompanionConfig().with_values(
        controller__name=name,
        controller__configuration=configuration,
        adaptive__trainer={"lockstep": False},
    )
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    try:
        assert controller.configuration == configuration
        assert controller.target is None  # no step yet
        assert isinstance(controller.core, BaselineController) and controller.core.name == core
        if core == "dmrac":
            assert isinstance(controller.dmrac, DMRACController)
            assert controller.dmrac is controller.core
        else:
            assert controller.dmrac is None
    finally:
        controller.close()


def _nav(position, t_s=0.0):
    import numpy as np

    from dmrac.companion.estimator import NavState

    z3 = np.zeros(3)
    return NavState(
        t_s, np.array(position, float), z3, z3, np.array([1.0, 0, 0, 0]), z3, z3, z3, z3
    )


def _ref(position=(0.0, 0.0, -2.0)):
    import numpy as np

    from dmrac.companion.trajectories import Reference

    return Reference(np.array(position), np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]), 0.3)


@pytest.mark.timeout(60)
def test_pid_integrates_in_the_position_configuration_and_only_pid():
    import numpy as np

    integrals = {}
    for name in ("pid", "baseline"):
        cfg = CompanionConfig().with_values(
            controller__name=name, controller__configuration="position"
        )
        controller = FlightController(cfg, cfg.vehicle.hover_thrust)
        controller.reset(_nav([0.0, 0.0, -2.0]), _ref())
        for i in range(40):  # 0.2 m below and behind the reference for 2 s at 20 Hz
            controller.step(_nav([-0.2, 0.0, -1.8], 0.05 * i), _ref(), 0.05)
        integrals[name] = controller.integral
        controller.close()
    assert integrals["baseline"] is None
    # k_i * 0.2 m * 2 s = 0.16 m/s^2 forward and up (NED: -z), within its bound
    np.testing.assert_allclose(integrals["pid"], [0.16, 0.0, -0.16], rtol=0.06)


@pytest.mark.timeout(60)
def test_the_autopilot_controller_sends_the_reference_as_a_position_setpoint():
    import numpy as np

    from dmrac.companion.inner_loop import AttitudeCommand, PositionCommand
    from dmrac.errors import ConfigError

    cfg = CompanionConfig().with_values(
        controller__name="autopilot", controller__configuration="position"
    )
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    assert controller.core is None and controller.dmrac is None and controller.integral is None
    ref = _ref()
    cmd = controller.step(_nav([1.0, 1.0, -1.0]), ref, 0.05)
    assert isinstance(cmd, PositionCommand)
    np.testing.assert_array_equal(cmd.position_m, ref.position_m)
    np.testing.assert_array_equal(cmd.velocity_m_s, ref.velocity_m_s)
    np.testing.assert_array_equal(cmd.accel_m_s2, ref.accel_m_s2)
    assert cmd.yaw_rad == ref.yaw_rad
    assert isinstance(controller.idle_command(), AttitudeCommand)  # on the ground: level, idle
    with pytest.raises(ConfigError, match="position"):
        CompanionConfig().with_values(controller__name="autopilot")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("configuration", ["attitude", "position"])
def test_a_frozen_integrator_keeps_its_value_through_the_climbs_reset(configuration):
    import numpy as np

    cfg = CompanionConfig().with_values(
        controller__name="pid",
        controller__configuration=configuration,
        outer_loop__k_i=0.0,  # frozen: nothing integrates, the loaded value flies
    )
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    controller.integral[:] = [0.1, -0.2, -1.5]
    controller.reset(_nav([0.0, 0.0, -2.0]), _ref())
    controller.step(_nav([-0.2, 0.0, -1.8]), _ref(), 0.05)
    np.testing.assert_array_equal(controller.integral, [0.1, -0.2, -1.5])
    controller.close()


@pytest.mark.timeout(60)
def test_the_labels_compare_with_the_acceleration_the_attitude_loop_realizes():
    """Position configuration: the command a model-error label is read against is the
    commanded (mapped) acceleration through vehicle.attitude_time_constant_s, less the feed-
    forward; with 0 it is the command itself."""
    import numpy as np

    dt = 0.02
    recorded = {}
    for tau in (0.0, 0.2):
        cfg = CompanionConfig().with_values(
            controller__name="gpmrac",
            controller__configuration="position",
            vehicle__attitude_time_constant_s=tau,
        )
        controller = FlightController(cfg, cfg.vehicle.hover_thrust)
        loop = controller.loop
        controller.reset(_nav([0.0, 0.0, -2.0]), _ref())
        accels, commands = [], []
        for i, x in enumerate((0.0, -0.5, -0.5)):  # a step in the position error
            controller.step(_nav([x, 0.0, -2.0], dt * i), _ref(), dt)
            accels.append(loop.target.accel_m_s2.copy())
            feedforward = _ref().accel_m_s2 + loop.drag * 0.0
            commands.append(controller.core.labeler.command + feedforward)
        recorded[tau] = (np.array(accels), np.array(commands))
        controller.close()
    accels, commands = recorded[0.0]
    np.testing.assert_allclose(commands, accels, atol=1e-12)
    accels, commands = recorded[0.2]
    alpha = dt / (0.2 + dt)
    lag = [accels[0]]
    for a in accels[1:]:
        lag.append(lag[-1] + alpha * (a - lag[-1]))
    np.testing.assert_allclose(commands, lag, atol=1e-12)
    assert np.abs(commands[1] - accels[1]).max() > 0.1  # the step is seen lagged


@pytest.mark.timeout(60)
def test_a_reference_that_starts_at_speed_is_no_uncertainty_in_the_labels():
    """A circle starts at full speed: the velocity error jumps by 1.26 m/s in one step. The
    label of that step is the vehicle's acceleration less the realized command and the
    reference's acceleration, not the jump over dt (-63 m/s^2)."""
    import numpy as np

    from dmrac.companion.trajectories import Reference

    dt = 0.02
    cfg = CompanionConfig().with_values(
        controller__name="gpmrac",
        controller__configuration="position",
        vehicle__attitude_time_constant_s=0.0,
        adaptive__derivative_tau_s=0.0,
    )
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    p0 = np.array([0.0, 0.0, -2.0])
    still = Reference(p0, np.zeros(3), np.zeros(3), 0.0)
    moving = Reference(p0, np.array([0.0, 1.26, 0.0]), np.array([-0.79, 0.0, 0.0]), 0.0)
    controller.reset(_nav(p0), still)
    labels, commands = [], []
    for i, ref in enumerate((still, still, moving, moving)):
        controller.step(_nav(p0, dt * i), ref, dt)
        labels.append(controller.core.last_label)
        commands.append(controller.core.labeler.command.copy())  # the realized correction
    controller.close()
    assert labels[0] is None
    # the vehicle held still over the jump: its acceleration 0, the reference's the mean
    # of 0 and a_r, the command the one realized after step 1
    y_jump = labels[2][1]
    np.testing.assert_allclose(y_jump, -commands[1] - 0.5 * moving.accel_m_s2, atol=1e-9)
    assert np.abs(y_jump).max() < 1.0, y_jump  # not 1.26 / 0.02


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "name", sorted(set(CONTROLLERS) | {n for n, role in ROLES.items() if not role.frozen})
)
def test_every_fly_controller_builds_and_steps_from_the_defaults(name: str) -> None:
    """``dmrac fly --controller NAME`` with no config file: every controller name and study
    role (a frozen one flies a checkpoint: ``--frozen``) builds its flight controller and
    gives a finite command (mrac's default RBF grid once asked for 5^6 centres and refused
    to start)."""
    import argparse

    from dmrac.companion.cli import resolve
    from dmrac.companion.inner_loop import check_finite

    args = argparse.Namespace(
        config=None, connect=None, trajectory=None, controller=name, backend=None, out=None
    )
    cfg = resolve(args).with_values(adaptive__trainer={"lockstep": False})
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    try:
        nav, ref = _nav((0.1, -0.1, -1.9)), _ref()
        controller.reset(nav, ref)
        check_finite(controller.step(nav, ref, cfg.adaptive.dt))
    finally:
        controller.close()


@pytest.mark.timeout(60)
def test_gpmrac_from_the_defaults_does_not_fit_the_scatter_of_differenced_rates():
    """Attitude configuration, no config file: a vehicle hovering level whose telemetry body
    rates scatter by 0.05 rad/s (what PX4 SIH's do, differenced at 50 Hz: about 4 rad/s^2 of
    label scatter) has no model error to learn; GP-MRAC's nu_ad stays small. With the core's
    label noise 0.05 it fitted the scatter and swung to its +-10 bound."""
    from dataclasses import replace

    import numpy as np

    from dmrac.companion.trajectories import Reference

    dt, rates_std = 0.02, 0.05
    rng = np.random.default_rng(0)
    cfg = CompanionConfig().with_values(
        controller__name="gpmrac", controller__configuration="attitude"
    )
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    p0 = np.array([0.0, 0.0, -2.0])
    still = Reference(p0, np.zeros(3), np.zeros(3), 0.0)
    controller.reset(_nav(p0), still)
    nu_ad = []
    for i in range(500):  # 10 s
        nav = replace(_nav(p0, dt * i), rates_rad_s=rng.normal(0.0, rates_std, 3))
        controller.step(nav, still, dt)
        nu_ad.append(controller.core.nu_ad.copy())
    controller.close()
    nu_ad = np.array(nu_ad)
    assert controller.core.gp.size >= 5  # it learned from the labels, and they said nothing
    assert np.sqrt(np.mean(nu_ad**2)) < 0.1, np.sqrt(np.mean(nu_ad**2, axis=0))
