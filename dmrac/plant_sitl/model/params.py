"""Configuration of the simulated vehicle: dataclasses validated at the edge.

Sections (keys of the mapping given to :meth:`ModelConfig.from_dict`):

- ``vehicle``: the NOMINAL vehicle (defaults from ``iris.toml``); the autopilot is tuned for it.
- ``true``: deviations of the simulated (TRUE) vehicle from NOMINAL.
- ``wind``: mean wind, boundary layer, Dryden turbulence, gusts.
- ``noise``: sensor noise standard deviations.
- ``gains``: autopilot parameters, named as PX4's (lower case; MPC_TILTMAX_AIR in degrees).
- ``sim``: physics and loop rates.

Every value error is a :class:`dmrac.errors.ConfigError` naming ``section.key`` and the value.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

from dmrac.configtools import Section, Sections, fail, param
from dmrac.constants import GRAVITY_M_S2

IRIS_TOML = Path(__file__).with_name("iris.toml")
with IRIS_TOML.open("rb") as _fh:
    _IRIS = tomllib.load(_fh)

#: a vehicle-model field: its ranges are worded ``a number >= lo and <= hi``
_param = partial(param, interval=False)
IRIS = "iris.toml"
PX4 = "PX4 main's parameter default"


def _iris(key: str, lo: float, hi: float, unit: str, **spec: Any) -> Any:
    """A NOMINAL vehicle field whose default is ``iris.toml``'s (cited there)."""
    return _param(_IRIS[key], lo=lo, hi=hi, unit=unit, source=IRIS, **spec)


@dataclass(frozen=True)
class VehicleConfig(Section):
    """NOMINAL quadrotor (body FRD, SI). Defaults are those of ``iris.toml`` (cited there)."""

    section: ClassVar[str] = "vehicle"
    mass_kg: float = _iris("mass_kg", 0.05, 100.0, "kg")
    inertia_kg_m2: tuple[float, float, float] = _iris(
        "inertia_kg_m2", 1e-6, 100.0, "kg m^2", size=3
    )
    rotor_positions_m: tuple = _iris("rotor_positions_m", -5.0, 5.0, "m", rows=4, size=3)
    rotor_directions: tuple = _iris("rotor_directions", -1.0, 1.0, "", size=4)
    motor_constant_n_per_rad2_s2: float = _iris(
        "motor_constant_n_per_rad2_s2", 1e-9, 1.0, "N/(rad/s)^2"
    )
    moment_constant_m: float = _iris("moment_constant_m", 0.0, 1.0, "m")
    max_rot_velocity_rad_s: float = _iris("max_rot_velocity_rad_s", 1.0, 1e5, "rad/s")
    idle_rot_velocity_rad_s: float = _iris("idle_rot_velocity_rad_s", 0.0, 1e5, "rad/s")
    motor_time_constant_up_s: float = _iris("motor_time_constant_up_s", 1e-4, 1.0, "s")
    motor_time_constant_down_s: float = _iris("motor_time_constant_down_s", 1e-4, 1.0, "s")
    rotor_drag_coefficient: float = _iris("rotor_drag_coefficient", 0.0, 1.0, "N/(m/s)/(rad/s)")
    body_drag_coeff_n_s_m: tuple = _iris("body_drag_coeff_n_s_m", 0.0, 100.0, "N s/m", size=3)
    ground_friction_coeff: float = _iris("ground_friction_coeff", 0.0, 5.0, "")

    def check(self) -> None:
        if self.idle_rot_velocity_rad_s >= self.max_rot_velocity_rad_s:
            raise fail(
                "vehicle.idle_rot_velocity_rad_s",
                "a number below max_rot_velocity_rad_s",
                self.idle_rot_velocity_rad_s,
            )

    def hover_thrust(self, mass_kg: float | None = None, thrust_scale: float = 1.0) -> float:
        """Normalized collective (0..1) that hovers ``mass_kg`` (default: this vehicle).

        Motor command u in [0, 1] maps to w^2 = w_idle^2 + u (w_max^2 - w_idle^2), so thrust
        is affine in u (PX4's THR_MDL_FAC compensation); hover needs 4 k_f w^2 = m g.
        """
        m = self.mass_kg if mass_kg is None else mass_kg
        kf = self.motor_constant_n_per_rad2_s2 * thrust_scale
        w2_hover = m * GRAVITY_M_S2 / (4.0 * kf)
        w2_idle, w2_max = self.idle_rot_velocity_rad_s**2, self.max_rot_velocity_rad_s**2
        return (w2_hover - w2_idle) / (w2_max - w2_idle)


@dataclass(frozen=True)
class TrueConfig(Section):
    """Deviations of the TRUE (simulated) vehicle from NOMINAL; the defaults make them equal."""

    section: ClassVar[str] = "true"

    mass_scale: float = _param(1.0, lo=0.2, hi=5.0)
    inertia_scale: tuple[float, float, float] = _param(
        (1.0, 1.0, 1.0), lo=0.2, hi=5.0, size=3, scalar=True
    )
    cg_offset_m: tuple[float, float, float] = _param((0.0, 0.0, 0.0), lo=-0.5, hi=0.5, size=3)
    cop_offset_m: tuple[float, float, float] = _param((0.0, 0.0, 0.0), lo=-1.0, hi=1.0, size=3)
    thrust_coeff_scale: float = _param(1.0, lo=0.3, hi=3.0)
    # per rotor, PX4 motor order (1 front right, 2 rear left, 3 front left, 4 rear right):
    # the fraction of its NOMINAL thrust (and drag torque) a rotor gives at a given speed,
    # e.g. 0.75 for a damaged propeller or a weak motor
    rotor_effectiveness: tuple[float, float, float, float] = _param(
        (1.0,) * 4, lo=0.05, hi=1.5, size=4
    )
    motor_time_constant_s: float | None = _param(None, lo=1e-4, hi=1.0, optional=True)
    drag_scale: float = _param(1.0, lo=0.0, hi=20.0)


@dataclass(frozen=True)
class WindConfig(Section):
    """Mean wind (direction it blows FROM, meteorological), profile, turbulence and gusts."""

    section: ClassVar[str] = "wind"

    mean_speed_m_s: float = _param(0.0, lo=0.0, hi=40.0)
    direction_from_deg: float = _param(270.0, lo=0.0, hi=360.0)
    reference_height_m: float = _param(10.0, lo=0.1, hi=1000.0)
    profile: str = _param("power", choices=("power", "log", "uniform"))
    power_law_exponent: float = _param(1.0 / 7.0, lo=0.0, hi=1.0)
    roughness_length_m: float = _param(0.03, lo=1e-5, hi=10.0)
    # floor of the height at which the profile is evaluated: the airframe sits above the gear
    min_height_m: float = _param(0.3, lo=0.01, hi=10.0)
    # 0 none, 1 light, 2 moderate, 3 severe (MIL-F-8785C W20 = 15 / 30 / 45 kt)
    turbulence: float = _param(0.0, lo=0.0, hi=3.0)
    gust_amplitude_m_s: float = _param(0.0, lo=0.0, hi=30.0)
    gust_duration_s: float = _param(2.0, lo=0.05, hi=60.0)
    gust_mean_interval_s: float = _param(20.0, lo=0.1, hi=3600.0)


@dataclass(frozen=True)
class NoiseConfig(Section):
    """Sensor noise standard deviations (SI); ``state_variance`` overrides the state channels."""

    section: ClassVar[str] = "noise"

    position_m: float = _param(0.02, lo=0.0, hi=100.0)
    velocity_m_s: float = _param(0.02, lo=0.0, hi=100.0)
    attitude_rad: float = _param(0.005, lo=0.0, hi=1.0)
    gyro_rad_s: float = _param(0.005, lo=0.0, hi=10.0)
    accel_m_s2: float = _param(0.05, lo=0.0, hi=100.0)
    mag_gauss: float = _param(0.005, lo=0.0, hi=1.0)
    baro_alt_m: float = _param(0.1, lo=0.0, hi=100.0)
    temperature_c: float = _param(0.05, lo=0.0, hi=10.0)
    # Gaussian noise of this variance on attitude [rad^2], rates [(rad/s)^2], position [m^2]
    # and velocity [(m/s)^2] (the paper's 0.01); None keeps the per-channel values above.
    state_variance: float | None = _param(None, lo=0.0, hi=100.0, optional=True)


@dataclass(frozen=True)
class GainsConfig(Section):
    """Autopilot parameters with PX4's names and meaning (normalized torque / thrust outputs)."""

    section: ClassVar[str] = "gains"

    mc_roll_p: float = _param(6.5, lo=0.0, hi=20.0)
    mc_pitch_p: float = _param(6.5, lo=0.0, hi=20.0)
    mc_yaw_p: float = _param(2.8, lo=0.0, hi=10.0, source=PX4)
    mc_rollrate_p: float = _param(0.15, lo=0.0, hi=2.0, source=PX4)
    mc_rollrate_i: float = _param(0.2, lo=0.0, hi=10.0, source=PX4)
    mc_rollrate_d: float = _param(0.003, lo=0.0, hi=0.1, source=PX4)
    mc_pitchrate_p: float = _param(0.15, lo=0.0, hi=2.0, source=PX4)
    mc_pitchrate_i: float = _param(0.2, lo=0.0, hi=10.0, source=PX4)
    mc_pitchrate_d: float = _param(0.003, lo=0.0, hi=0.1, source=PX4)
    mc_yawrate_p: float = _param(1.0, lo=0.0, hi=5.0)
    mc_yawrate_i: float = _param(0.2, lo=0.0, hi=10.0)
    mc_yawrate_d: float = _param(0.0, lo=0.0, hi=0.1, source=PX4)
    mc_rr_int_lim: float = _param(0.3, lo=0.0, hi=1.0, source=PX4)
    mc_rollrate_max: float = _param(220.0, lo=0.0, hi=1800.0, unit="deg/s", source=PX4)
    mc_pitchrate_max: float = _param(220.0, lo=0.0, hi=1800.0, unit="deg/s", source=PX4)
    mc_yawrate_max: float = _param(200.0, lo=0.0, hi=1800.0, unit="deg/s", source=PX4)
    mpc_xy_p: float = _param(0.95, lo=0.0, hi=10.0, source=PX4)
    mpc_z_p: float = _param(1.0, lo=0.0, hi=10.0, source=PX4)
    mpc_xy_vel_p_acc: float = _param(1.8, lo=0.0, hi=20.0, source=PX4)
    mpc_xy_vel_i_acc: float = _param(0.4, lo=0.0, hi=20.0, source=PX4)
    mpc_xy_vel_d_acc: float = _param(0.2, lo=0.0, hi=10.0, source=PX4)
    mpc_z_vel_p_acc: float = _param(4.0, lo=0.0, hi=30.0, source=PX4)
    mpc_z_vel_i_acc: float = _param(2.0, lo=0.0, hi=30.0, source=PX4)
    mpc_z_vel_d_acc: float = _param(0.0, lo=0.0, hi=10.0, source=PX4)
    # None: filled by ModelConfig with the NOMINAL vehicle's hover thrust
    mpc_thr_hover: float | None = _param(None, lo=0.05, hi=0.95, optional=True)
    mpc_thr_min: float = _param(0.12, lo=0.0, hi=0.5, source=PX4)
    mpc_thr_max: float = _param(1.0, lo=0.1, hi=1.0, source=PX4)
    mpc_tiltmax_air: float = _param(45.0, lo=1.0, hi=89.0, unit="deg", source=PX4)
    mpc_xy_vel_max: float = _param(12.0, lo=0.0, hi=40.0, unit="m/s", source=PX4)
    mpc_z_vel_max_up: float = _param(3.0, lo=0.1, hi=20.0, unit="m/s", source=PX4)
    mpc_z_vel_max_dn: float = _param(1.5, lo=0.1, hi=20.0, unit="m/s", source=PX4)
    mpc_land_speed: float = _param(0.7, lo=0.1, hi=5.0, unit="m/s", source=PX4)


@dataclass(frozen=True)
class SimConfig(Section):
    """Integrator and loop rates [Hz]; loops run decimated from the physics clock."""

    section: ClassVar[str] = "sim"

    physics_rate_hz: float = _param(400.0, lo=400.0, hi=10000.0)
    rate_loop_hz: float = _param(400.0, lo=50.0, hi=10000.0)
    attitude_loop_hz: float = _param(250.0, lo=10.0, hi=10000.0)
    position_loop_hz: float = _param(50.0, lo=1.0, hi=1000.0)


@dataclass(frozen=True)
class ModelConfig(Sections):
    """Everything the vehicle model needs; build it with :meth:`from_dict` (missing sections
    and keys take the defaults, the vehicle's ``iris.toml``'s). ``gains.mpc_thr_hover``
    None is the NOMINAL vehicle's hover thrust."""

    where: ClassVar[str] = "model"
    what: ClassVar[str] = "section"

    vehicle: VehicleConfig = VehicleConfig()
    true: TrueConfig = TrueConfig()
    wind: WindConfig = WindConfig()
    noise: NoiseConfig = NoiseConfig()
    gains: GainsConfig = GainsConfig()
    sim: SimConfig = SimConfig()

    def check(self) -> None:
        if self.gains.mpc_thr_hover is None:
            # derived, so not range-checked: a vehicle too heavy to hover keeps its value
            gains = copy.copy(self.gains)
            gains._set("mpc_thr_hover", self.vehicle.hover_thrust())
            self._set("gains", gains)

    def replace_value(self, section: str, key: str, value: Any) -> ModelConfig:
        """A copy with ``section.key = value``, validated like :meth:`from_dict`."""
        data = self.to_dict()
        data[section][key] = value
        return ModelConfig.from_dict(data)
