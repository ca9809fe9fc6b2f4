"""The companion's configuration: dataclasses validated at the edge.

A config is built from a TOML file (``dmrac fly --config FILE``), from a dict, or from the
defaults; every value is checked when its section is built, and a bad one raises
:class:`dmrac.errors.ConfigError` naming the key and the value, e.g.
``config outer_loop.max_tilt_deg: expected a number in [1, 80], got 95``. Past this module
the code trusts its inputs.

Sections (TOML tables):

- ``vehicle``: what the companion knows of the NOMINAL vehicle (a real vehicle offers no
  access to the simulator, so these are the companion's own copies).
- ``autopilot``: which autopilot profile flies (auto-detected by default) and, for
  ArduPilot, what the thrust field means.
- ``link``: backend, connection URL, identities, lockstep acks, stream rate.
- ``session``: per-step timeouts, climb/land speeds, signal action, watchdog.
- ``trajectory``: which reference and its shape.
- ``outer_loop``: dynamic-inversion gains and tilt / thrust / acceleration limits.
- ``controller``: inner-loop configuration (attitude | position), controller name, rate limit.
- ``adaptive``: the core's :class:`dmrac.adaptive.config.AdaptiveConfig` (reference model,
  law, network, buffer, trainer), passed through.
- ``estimator``: EKF noise model, gate, biases.
- ``record``: run directory and plots.

Angles are degrees in the file (a user-facing edge) where the key says ``_deg``; the
properties without ``_deg`` give radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from dmrac.adaptive.config import AdaptiveConfig, broadcast
from dmrac.configtools import Section, Sections, Spec, fail, param, read_toml, vector
from dmrac.errors import ConfigError

BACKENDS = ("pymavlink", "mavsdk")
#: why a signing key and the MAVSDK backend exclude each other
MAVSDK_CANNOT_SIGN = (
    "the MAVSDK backend cannot sign (MAVSDK has no MAVLink 2 signing), so an autopilot that "
    "checks signatures would ignore its setpoints: fly with backend pymavlink, or without a key"
)
CONFIGURATIONS = ("attitude", "position")
#: ``pid`` is the core's ``baseline`` inner loop with the outer loop's integral action: what a
#: practitioner flies instead of an adaptive controller. Only ``pid`` integrates.
#: ``autopilot`` (position configuration only) streams the trajectory as position, velocity
#: and acceleration setpoints and lets the autopilot's own position controller track.
CONTROLLERS = ("baseline", "pid", "mrac", "gpmrac", "dmrac", "autopilot")
SIGNAL_ACTIONS = ("hold", "land")
AUTOPILOTS = ("auto", "px4", "ardupilot")
GUIDED_THRUST = ("vehicle", "thrust")
#: what the position configuration's adaptive element may take as its input z, with each
#: signal's size (NED, SI): ``altitude`` above home [m], the estimated ``velocity`` [m/s],
#: the trajectory's ``reference_acceleration`` [m/s^2], the tracked ``position_error`` [m]
#: and ``velocity_error`` [m/s] (p - p_r, v - v_r: the state x itself), the
#: ``commanded_acceleration`` of the previous step [m/s^2]
POSITION_INPUTS: dict[str, int] = {
    "altitude": 1,
    "velocity": 3,
    "reference_acceleration": 3,
    "position_error": 3,
    "velocity_error": 3,
    "commanded_acceleration": 3,
}
TRAJECTORIES = ("hover", "step", "circle", "figure8", "waypoints")
#: where the vehicle defaults come from (derived in :class:`VehicleConfig`'s docstring)
NOMINAL_IRIS = "the plant's NOMINAL Iris (plant_sitl/model/iris.toml and its autopilot)"


@dataclass(frozen=True)
class VehicleConfig(Section):
    """The NOMINAL vehicle as the companion models it (defaults: the plant's NOMINAL Iris).

    ``hover_thrust``: normalized collective that hovers the NOMINAL vehicle [0..1];
    ``hover_thrust_source``: ``autopilot`` (the profile's parameter, PX4's MPC_THR_HOVER or
    ArduPilot's MOT_THST_HOVER, read before arming; ``hover_thrust`` is the fallback when
    the autopilot does not answer), ``estimate`` (that value to start with, then estimated
    in flight from the collective sent and the specific force measured,
    :mod:`dmrac.companion.hover_thrust`, averaged over ``hover_thrust_time_constant_s``
    [s]; only where the thrust field is a collective, not ArduPilot's climb rate; a vehicle
    that stays on the ground, below its climb's reference, has it raised at a fixed rate
    until it lifts, the session's take-off ramp) or
    ``config`` (always ``hover_thrust``);
    ``rate_loop_time_constant_s``: the autopilot's body-rate loop as a first-order lag per
    axis (roll, pitch, yaw) [s] (one number: every axis);
    ``drag_per_mass_1_s``: linear drag / mass per body axis [1/s] (fuselage + rotor drag at
    hover), fed forward by the outer loop's dynamic inversion;
    ``attitude_time_constant_s``: the autopilot's attitude loop, from an attitude + thrust
    setpoint to the acceleration it gives, as one first-order lag [s] (position
    configuration): the model-error labels compare the measured acceleration with the
    commanded one through it, so that the loop's own lag is not learned as uncertainty.

    Derivation of the defaults from the plant's NOMINAL vehicle (dmrac/plant_sitl/model/
    iris.toml: m = 1.5 kg, k_f = 8.54858e-6 N/(rad/s)^2, w_idle = 100 rad/s, w_max = 1100
    rad/s, I_xx = 0.029125 kg m^2, rotor drag c_r = 8.06428e-5 N/(m/s)/(rad/s), body drag
    D = (0.10, 0.10, 0.15) N/(m/s)) and its autopilot's rate gains; g = 9.80665 m/s^2:
    - hover_thrust = (m g / (4 k_f) - w_idle^2) / (w_max^2 - w_idle^2) = 0.35016 (PX4's
      affine thrust model; the plant's ``VehicleConfig.hover_thrust()`` and MPC_THR_HOVER);
    - rate_loop_time_constant_s = the 63 % rise time of the plant's closed roll-rate loop
      (roll acceleration per unit torque sum_i |mix_i y_i| k_f (w_max^2 - w_idle^2) / I_xx
      = 209 rad/s^2, mean rotor lag 18.75 ms, MC_ROLLRATE_P/I/D 0.15/0.2/0.003 at 400 Hz):
      0.0525 s, the plant's ``Simulator.rate_loop_time_constant_s``, for roll and pitch. The
      yaw entry is a design value, not the plant's: yaw torque is rotor drag, and the yaw
      rate loops of the autopilots are slower than their own roll loops and than each other
      (fitted to flights' commanded and measured yaw rates: plant 0.09 s, PX4 SIH 0.30 s
      plus 0.15 s delay, ArduCopter about 0.6 s plus 0.2 s at large rates); 0.25 s with the
      yaw reference model's 3 rad/s keeps the yaw loop stable on all three, where modelling
      yaw like roll gave a growing yaw oscillation on ArduCopter;
    - drag_per_mass_1_s = ((D_x + 4 c_r w_h) / m, (D_y + 4 c_r w_h) / m, D_z / m) with the
      hover rotor speed w_h = sqrt(m g / (4 k_f)) = 655.9 rad/s: (0.2077, 0.2077, 0.1); rotor
      drag acts in the rotor plane only (plant_sitl/model/aero.py).
    - attitude_time_constant_s = 1 / MC_ROLL_P + the roll-rate loop's time constant: the
      attitude loop (P gain 6.5 1/s, PX4's default and the plant's) in series with the rate
      loop above, two first-order lags taken as one: 1/6.5 + 0.0525 = 0.2063 s. Fitted to
      flights' commanded and measured accelerations (the lag that leaves the least of the
      label unexplained by the velocity): plant 0.15-0.2 s, PX4 SIH 0.2-0.25 s.
    tests/companion/test_vehicle_defaults.py computes each from the plant's model config.
    """

    section: ClassVar[str] = "vehicle"
    hover_thrust: float = param(0.3502, lo=0.05, hi=0.95, source=NOMINAL_IRIS)
    hover_thrust_source: str = param("estimate", choices=("config", "autopilot", "estimate"))
    hover_thrust_time_constant_s: float = param(2.0, positive=True, hi=60.0, unit="s")
    rate_loop_time_constant_s: tuple[float, float, float] = param(
        (0.0525, 0.0525, 0.25),
        size=3,
        scalar=True,
        lo=1e-3,
        hi=1.0,
        unit="s",
        source=NOMINAL_IRIS + " (roll, pitch); yaw a design value",
    )
    drag_per_mass_1_s: tuple[float, float, float] = param(
        (0.208, 0.208, 0.1), size=3, lo=0.0, hi=10.0, unit="1/s", source=NOMINAL_IRIS
    )
    attitude_time_constant_s: float = param(
        0.2063, lo=0.0, hi=2.0, unit="s", source=NOMINAL_IRIS + " (1/MC_ROLL_P + rate loop)"
    )


@dataclass(frozen=True)
class AutopilotConfig(Section):
    """``name``: the autopilot profile, ``auto`` (from the HEARTBEAT's autopilot field),
    ``px4`` or ``ardupilot`` (then the HEARTBEAT must agree); anything without a profile is
    refused before arming.

    ``guided_thrust`` (ArduPilot): ``vehicle`` flies whatever the vehicle's GUID_OPTIONS
    says SET_ATTITUDE_TARGET's thrust means (by default a climb rate, which the companion
    then computes from its reference: ArduPilot's altitude controller closes the vertical
    loop); ``thrust`` is the consent to set GUID_OPTIONS bit 3 for the flight (restored
    afterwards) so that the companion's collective thrust flies the vertical axis too.
    """

    section: ClassVar[str] = "autopilot"
    name: str = param("auto", choices=AUTOPILOTS)
    guided_thrust: str = param("vehicle", choices=GUIDED_THRUST)


@dataclass(frozen=True)
class LinkConfig(Section):
    """``url`` in MAVSDK's spelling; ``target_system``/``target_component`` 0 = take them from
    the first autopilot heartbeat; ``lockstep_ack``: tick frames the companion does not
    command (harmless TIMESYNC requests; needed by the plant in lockstep);
    ``stream_rate_hz``: the rate asked for the state streams (ATTITUDE_QUATERNION, the
    frame; HIGHRES_IMU; LOCAL_POSITION_NED), 0 = the autopilot's own where it streams by
    itself (PX4), 50 Hz where it must be asked (ArduPilot); ``gcs_heartbeat``: send the
    companion's HEARTBEAT as a ground station's (MAV_TYPE_GCS) rather than an onboard
    computer's. PX4 sends STATUSTEXT (e.g. why arming was denied) only to links that hear a
    GCS heartbeat, but a GCS heartbeat also makes PX4 count the companion as the ground
    station whose loss its data-link failsafe (NAV_DLL_ACT) acts on, so it is off by
    default: the session explains refusals from COMMAND_ACK results and SYS_STATUS.

    ``signing_key``: a MAVLink 2 signing key file (32 raw bytes, mode 600; "" none): what
    the companion sends is signed and what the autopilot sends must be signed with it
    (pymavlink backend only: MAVSDK cannot sign). ``budget_share``: on a serial link, the
    share of the line's bytes (baud / 10 per second) the streams asked for may fill; when
    they do not fit, the control rate is lowered until they do
    (:mod:`dmrac.companion.link_budget`). ``stop_unused_streams``: ask an autopilot that
    streams by itself (PX4) to stop the streams the companion does not read (ATTITUDE,
    GLOBAL_POSITION_INT, ...); behind a router that shares the link with a ground station
    set it false: PX4 applies the request to the whole link, and the ground station's map
    and instruments need them."""

    section: ClassVar[str] = "link"
    backend: str = param("pymavlink", choices=BACKENDS)
    url: str = param(
        "udpin://0.0.0.0:14540", expected="a connection URL such as udpin://0.0.0.0:14540"
    )
    target_system: int = param(0, integer=True, lo=0, hi=255, doc="0: the first heartbeat's")
    target_component: int = param(0, integer=True, lo=0, hi=255, doc="0: the first heartbeat's")
    source_system: int = param(1, integer=True, lo=1, hi=255)
    source_component: int = param(
        191, integer=True, lo=1, hi=255, source="MAVLink MAV_COMP_ID_ONBOARD_COMPUTER"
    )
    lockstep_ack: bool = param(True)
    stream_rate_hz: float = param(0.0, lo=0.0, hi=1000.0, unit="Hz")
    gcs_heartbeat: bool = param(False)
    signing_key: str = param("", empty=True, expected='a key file path or ""')
    budget_share: float = param(0.8, lo=0.1, hi=1.0)
    stop_unused_streams: bool = param(True)

    def check(self) -> None:
        if self.signing_key and self.backend == "mavsdk":
            raise ConfigError(f"config {self.section}.signing_key: {MAVSDK_CANNOT_SIGN}")


def _timeout(default: float, clock: str = "telemetry time") -> Any:
    """A session step's timeout [s] in [0.1, 3600]."""
    return param(default, lo=0.1, hi=3600.0, unit=f"s, {clock}")


@dataclass(frozen=True)
class SessionConfig(Section):
    """Timeouts per session step [s]; ``connect_timeout_s`` and ``telemetry_timeout_s`` are
    wall clock (nothing else to count by), the rest telemetry time.

    ``health_timeout_s`` covers the wait for a valid estimate, the arming checks (a real
    ArduCopter needs 30-40 s after boot) and home; ``stream_before_offboard_s``: setpoints
    streamed before the offboard mode is requested (PX4 enters OFFBOARD once one setpoint
    younger than COM_OF_LOSS_T arrived); ``watchdog_periods``: control periods without a
    setpoint after which the stream is stopped; ``on_signal``: what SIGINT/SIGTERM
    requests; ``after_takeover_s``: how long to keep recording after the autopilot left
    OFFBOARD on its own (or the flight was aborted); ``max_position_error_m``: a fly phase
    whose position error (the estimate against the reference) stays above it ends as
    ``diverged``, the autopilot landing the vehicle where it is.
    """

    section: ClassVar[str] = "session"
    connect_timeout_s: float = _timeout(10.0, "wall clock")
    telemetry_timeout_s: float = _timeout(5.0, "wall clock")
    health_timeout_s: float = _timeout(60.0)
    stream_before_offboard_s: float = param(0.5, lo=0.0, hi=60.0, unit="s")
    arm_timeout_s: float = _timeout(5.0)
    offboard_timeout_s: float = _timeout(5.0)
    climb_speed_m_s: float = param(1.0, lo=0.1, hi=5, unit="m/s")
    climb_settle_s: float = param(2.0, lo=0.0, hi=60, unit="s")
    land_speed_m_s: float = param(0.5, lo=0.1, hi=3, unit="m/s")
    land_timeout_s: float = _timeout(30.0)
    takeoff_timeout_s: float = _timeout(30.0)
    disarm_timeout_s: float = _timeout(5.0)
    watchdog_periods: int = param(3, integer=True, lo=1, hi=100, unit="control periods")
    on_signal: str = param("hold", choices=SIGNAL_ACTIONS)
    after_takeover_s: float = param(5.0, lo=0.0, hi=600, unit="s")
    max_position_error_m: float = param(5.0, lo=0.1, hi=10_000.0, unit="m")


def _trajectory_name(key: str, value: Any, spec: Spec) -> str:
    if value not in spec.choices:
        raise ConfigError(
            f"config {key}: unknown trajectory {value!r}; known: {', '.join(spec.choices)}"
        )
    return value


def _points(key: str, value: Any, spec: Spec) -> tuple[tuple[float, ...], ...]:
    """At least 2 points of ``spec.size`` numbers each in [lo, hi]."""
    if not isinstance(value, list | tuple) or len(value) < 2:
        raise fail(key, "a list of at least 2 [n, e, d] points", value)
    return tuple(
        vector(f"{key}[{i}]", p, spec.size, lo=spec.lo, hi=spec.hi) for i, p in enumerate(value)
    )


@dataclass(frozen=True)
class TrajectoryConfig(Section):
    """The reference, in NED relative to the take-off point (where the vehicle rests when
    the session arms it: the local frame's origin is the autopilot's, and its z at rest is
    not 0 on a real one), about ``center_ne_m`` at ``altitude_m`` above that point.

    ``hover``: hold the centre for ``duration_s``. ``step``: hold, then at ``step_time_s``
    move by ``step_ne_d_m`` (NED) along a smooth quintic of ``rise_s``. ``circle``: radius
    ``radius_m``, period ``period_s``, ``laps``. ``figure8``: Gerono lemniscate of
    half-width ``radius_m`` (north) and half-height ``radius_m / 2`` (east), period
    ``period_s``, ``laps``; it climbs from ``altitude_m`` to ``altitude_m +
    altitude_swing_m`` and back, ``1 - cos`` over ``altitude_period_s`` (0: level), so the
    vehicle crosses the wind's boundary layer. ``waypoints``: ``waypoints_ned_m`` relative
    to the centre, joined by rest-to-rest quintic segments at mean speed ``speed_m_s``.
    """

    section: ClassVar[str] = "trajectory"
    name: str = param("figure8", choices=TRAJECTORIES, kind=_trajectory_name)
    altitude_m: float = param(2.0, lo=0.3, hi=500.0, unit="m")
    center_ne_m: tuple[float, float] = param((0.0, 0.0), size=2, unit="m")
    yaw_deg: float = param(0.0, lo=-360.0, hi=360.0, unit="deg")
    radius_m: float = param(2.0, lo=0.05, hi=500.0, unit="m")
    period_s: float = param(10.0, lo=1.0, hi=3600.0, unit="s")
    laps: float = param(2.0, lo=0.1, hi=1000.0)
    duration_s: float = param(20.0, lo=0.1, hi=36000.0, unit="s")
    step_time_s: float = param(5.0, lo=0.0, hi=36000.0, unit="s")
    step_ne_d_m: tuple[float, float, float] = param(
        (1.0, 0.0, 0.0), size=3, lo=-100, hi=100, unit="m"
    )
    rise_s: float = param(1.0, lo=0.05, hi=60.0, unit="s")
    waypoints_ned_m: tuple[tuple[float, float, float], ...] = param(
        (
            (0.0, 0.0, 0.0),
            (2.0, 0.0, 0.0),
            (2.0, 2.0, -1.0),
            (0.0, 2.0, 0.0),
            (0.0, 0.0, 0.0),
        ),
        size=3,
        lo=-1e4,
        hi=1e4,
        unit="m",
        kind=_points,
    )
    speed_m_s: float = param(1.0, lo=0.05, hi=20.0, unit="m/s")
    altitude_swing_m: float = param(0.0, lo=0.0, hi=500.0, unit="m")
    altitude_period_s: float = param(30.0, lo=1.0, hi=3600.0, unit="s")

    @property
    def yaw_rad(self) -> float:
        return math.radians(self.yaw_deg)


@dataclass(frozen=True)
class OuterLoopConfig(Section):
    """Dynamic inversion ``a_cmd = a_r + D v + omega_n^2 e_p + 2 zeta omega_n e_v + k_i int e_p``.

    ``omega_n`` [rad/s], ``zeta`` [-] per axis (north, east, down) set the translational
    error dynamics; ``k_i`` [1/s^3] with ``integral_limit_m_s2`` is the integral action of
    the ``pid`` controller (the others have none, so that only their adaptive element can
    remove a steady error); ``max_accel_m_s2`` bounds the horizontal and vertical command;
    ``max_tilt_deg`` the thrust vector's angle from vertical; ``thrust_min``/``thrust_max``
    the normalized collective.

    Limit-cycle guard (:mod:`dmrac.companion.oscillation`): airborne, a rocking on roll
    and pitch whose body rates exceed ``oscillation_rate_rms_rad_s`` RMS over
    ``oscillation_window_s`` at 0.3-3 Hz is reported, and the horizontal acceleration and
    tilt limits are scaled by ``oscillation_limit_scale`` for the rest of the flight (once;
    1 reports only; a rate of 0 turns the guard off). A smaller swing costs the loop less
    phase where the autopilot's attitude response is slower than assumed.
    """

    section: ClassVar[str] = "outer_loop"
    #: horizontal 2.5 rad/s: a real autopilot's position estimate moves against its own
    #: velocity at 0.1-0.3 Hz (its GPS corrections), which a slower loop leaves as error
    omega_n: tuple[float, float, float] = param(
        (2.5, 2.5, 2.0), size=3, lo=0.05, hi=20.0, unit="rad/s"
    )
    zeta: tuple[float, float, float] = param((0.9, 0.9, 0.9), size=3, lo=0.05, hi=5.0)
    k_i: float = param(0.4, lo=0.0, hi=50.0, unit="1/s^3")
    integral_limit_m_s2: float = param(1.5, lo=0.0, hi=20.0, unit="m/s^2")
    max_accel_m_s2: tuple[float, float] = param(
        (6.0, 4.0), size=2, lo=0.1, hi=50, unit="m/s^2", doc="horizontal, vertical"
    )
    max_tilt_deg: float = param(35.0, lo=1.0, hi=80.0, unit="deg")
    thrust_min: float = param(0.08, lo=0.0, hi=0.5)
    thrust_max: float = param(0.9, lo=0.1, hi=1.0)
    #: normal flights on PX4 SIH and ArduCopter peak at 0.7-1.4 rad/s over 4 s (a step,
    #: the circle's start); the limit cycles seen were 2.5-3.2 rad/s
    oscillation_rate_rms_rad_s: float = param(2.0, lo=0.0, hi=50.0, unit="rad/s")
    oscillation_window_s: float = param(4.0, lo=1.0, hi=60.0, unit="s")
    oscillation_limit_scale: float = param(0.5, lo=0.1, hi=1.0)

    def check(self) -> None:
        if self.thrust_min >= self.thrust_max:
            raise fail(
                f"{self.section}.thrust_min",
                f"a number below thrust_max {self.thrust_max}",
                self.thrust_min,
            )

    @property
    def max_tilt_rad(self) -> float:
        return math.radians(self.max_tilt_deg)


def _signals(key: str, value: Any, spec: Spec) -> tuple[str, ...]:
    """A non-empty list of distinct names from ``spec.choices``."""
    if (
        not isinstance(value, list | tuple)
        or not value
        or any(not isinstance(n, str) or n not in spec.choices for n in value)
        or len(set(value)) != len(value)
    ):
        raise fail(key, f"a list of distinct signals from {list(spec.choices)}", value)
    return tuple(value)


@dataclass(frozen=True)
class ControllerConfig(Section):
    """Inner loop: ``configuration`` attitude (the paper's: DMRAC closes roll/pitch/yaw and
    sends body rates + thrust) or position (DMRAC closes the translational loop and sends
    attitude + thrust); ``name`` of the core's controller; ``max_rate_deg_s`` per axis
    saturates the body-rate command.

    ``position_input``: the signals (:data:`POSITION_INPUTS`, in this order) that make the
    adaptive element's input z in the position configuration (the attitude configuration's
    z is its state x). The default is the tracked error state x itself: on the paper
    scenario it tracked best, the flight state (altitude, velocity, reference acceleration)
    alone worst, and both together in between (docs/results.md).

    ``frozen_checkpoint``: a DMRAC checkpoint file to fly frozen (``dmrac fly --frozen``):
    nu_ad is the trained network's own output, nothing adapts or trains, and the flight
    runs on numpy alone (no torch, no numba); "" flies the controller as configured.

    ``compensate_delay``: step on the state predicted to the instant the command takes
    effect, against the reference there (:mod:`dmrac.companion.latency`; the loop's delay
    measured with TIMESYNC, a backend that cannot send one measures 0); off, the control
    step sees the frame's own estimate."""

    section: ClassVar[str] = "controller"
    configuration: str = param("attitude", choices=CONFIGURATIONS)
    name: str = param("baseline", choices=CONTROLLERS)
    max_rate_deg_s: tuple[float, float, float] = param(
        (220.0, 220.0, 200.0), size=3, lo=1.0, hi=2000, unit="deg/s"
    )
    position_input: tuple[str, ...] = param(
        ("position_error", "velocity_error"), choices=tuple(POSITION_INPUTS), kind=_signals
    )
    frozen_checkpoint: str = param("", empty=True, expected='a path or ""')
    compensate_delay: bool = param(True)

    def check(self) -> None:
        s = self.section
        if self.name == "autopilot" and self.configuration != "position":
            raise fail(
                f"{s}.configuration",
                '"position" for controller "autopilot" (the autopilot tracks positions)',
                self.configuration,
            )
        if self.frozen_checkpoint and self.name != "dmrac":
            raise fail(
                f"{s}.frozen_checkpoint",
                f'"" for controller {self.name!r} (only dmrac flies a checkpoint)',
                self.frozen_checkpoint,
            )

    @property
    def max_rate_rad_s(self) -> tuple[float, float, float]:
        return tuple(math.radians(v) for v in self.max_rate_deg_s)  # type: ignore[return-value]

    @property
    def adaptive_inputs(self) -> dict[str, Any]:
        """What the adaptive element's input z is, as a checkpoint records it."""
        signals = list(self.position_input) if self.configuration == "position" else None
        return {"configuration": self.configuration, "position_input": signals}

    @property
    def adaptive_input_size(self) -> int:
        """n_z, the size of the adaptive element's input z (6 in the attitude configuration:
        z = x)."""
        if self.configuration == "attitude":
            return 6
        return sum(POSITION_INPUTS[n] for n in self.position_input)


def _noise(default: float, unit: str) -> Any:
    """A noise standard deviation (or density) in [1e-6, 1e3]."""
    return param(default, lo=1e-6, hi=1e3, unit=unit)


@dataclass(frozen=True)
class EstimatorConfig(Section):
    """EKF noise model (standard deviations, SI) and gate.

    Measurement noise: ``attitude_rad``, ``gyro_rad_s``, ``position_m``, ``velocity_m_s``;
    the accelerometer (the prediction's input) ``accel_m_s2``. Process noise densities:
    ``accel_model_m_s2`` [m/s^2 per sqrt(Hz)] is the acceleration a held accelerometer
    sample misses (vibration, ground contact between samples); ``position_model_m``
    [m per sqrt(s)] the position change its velocity does not explain (an autopilot's
    estimator corrects its published position apart from its velocity: on PX4 SIH, with
    none, 45 % of LOCAL_POSITION_NED samples were gated);
    ``angular_accel_rad_s2`` drives the body rates, ``gyro_bias_rad_s`` /
    ``accel_bias_m_s2`` per sqrt(s) drive the biases (estimated when ``biases``);
    ``velocity_bias_m_s`` [m/s per sqrt(s)] drives the offset of the published velocity
    from the one its position moves with (0: none, the velocity is taken as it comes);
    ``accel_spike_m_s2``: an accelerometer sample that far from the one held is a spike
    (a touchdown's impact), not held as the prediction's input (for at most 3 in a row).
    ``gate_probability``: chi-square quantile above which an innovation is rejected;
    after ``max_rejections`` in a row from one sensor its states are re-opened (the
    covariance reset) and the next measurement is taken, counted as a reset.
    Gaps [s, telemetry time] in the attitude or position measurements: longer than
    ``gap_s`` is counted; longer than ``max_gap_s`` ends the estimate until both arrive
    again (the prediction's horizon is bounded; nothing flies on no estimate).
    """

    section: ClassVar[str] = "estimator"
    attitude_rad: float = _noise(0.005, "rad")
    gyro_rad_s: float = _noise(0.005, "rad/s")
    position_m: float = _noise(0.02, "m")
    velocity_m_s: float = _noise(0.02, "m/s")
    accel_m_s2: float = _noise(0.05, "m/s^2")
    accel_model_m_s2: float = _noise(0.2, "m/s^2/sqrt(Hz)")
    position_model_m: float = _noise(0.05, "m/sqrt(s)")
    angular_accel_rad_s2: float = _noise(10.0, "rad/s^2/sqrt(Hz)")
    gyro_bias_rad_s: float = _noise(1e-3, "rad/s/sqrt(s)")
    accel_bias_m_s2: float = _noise(1e-2, "m/s^2/sqrt(s)")
    velocity_bias_m_s: float = param(0.1, lo=0.0, hi=1e3, unit="m/s/sqrt(s)")
    accel_spike_m_s2: float = param(30.0, lo=1.0, hi=1e4, unit="m/s^2")
    biases: bool = param(True)
    gate_probability: float = param(0.9999, lo=0.5, hi=1.0 - 1e-12)
    max_rejections: int = param(25, integer=True, lo=1, hi=100000)
    fuse_attitude_rates: bool = param(False)
    gap_s: float = param(0.1, lo=0.001, hi=60.0, unit="s, telemetry time")
    max_gap_s: float = param(0.5, lo=0.01, hi=60.0, unit="s, telemetry time")


@dataclass(frozen=True)
class RecordConfig(Section):
    """``out_dir``: parent of the run directories (one per run, named by start time);
    ``plots``: write PNG plots at the end; ``tlog``: keep the link's telemetry log;
    ``checkpoint``: a DMRAC flight that trains leaves its network in the run directory
    (``dmrac.ckpt``, for ``dmrac fly --frozen``); ``log_events``: print each session event
    (phase changes, the autopilot's messages, refusals) as a line on stderr as it happens,
    which a service's journal keeps.

    Rotation (a companion that flies as a service fills its disk otherwise): when a run
    starts, the earlier run directories in ``out_dir`` are deleted, oldest first, until at
    most ``keep_runs`` runs remain (the new one included) and the earlier ones take at most
    ``keep_mb`` megabytes; 0 switches either limit off. Only directories a run wrote (a
    ``config.toml`` in a ``YYYYMMDD-HHMMSS-*`` folder) are ever deleted."""

    section: ClassVar[str] = "record"
    out_dir: str = param("runs", expected="a directory path")
    plots: bool = param(True)
    tlog: bool = param(True)
    checkpoint: bool = param(True)
    log_events: bool = param(False)
    keep_runs: int = param(0, integer=True, lo=0, hi=1_000_000, doc="0: no limit")
    keep_mb: float = param(0.0, lo=0.0, hi=1e9, unit="MB", doc="0: no limit")


#: The companion's own defaults for the core's config, under whatever a file gives. The
#: attitude reference model (omega_n 10 rad/s, zeta 0.9) is, with the NOMINAL rate-loop lag
#: tau = 0.0525 s, close to PX4's own attitude loop (MC_ROLL_P 6.5 ~ omega_n 11, zeta 0.87):
#: K = tau [omega_n^2, 2 zeta omega_n - 1/tau] leaves almost no rate feedback. The paper's
#: (4 rad/s, 0.5) gives K_rate = -0.79, a positive rate feedback that a 20 ms frame delay
#: on top of the autopilot's rate loop turns into a pitch limit cycle (seen on the plant).
#: Training rounds never block the control step (trainer.lockstep false): a real autopilot
#: does not wait for the companion; flights against the lockstep plant turn it on
#: (:data:`LOCKSTEP_PLANT`) so that a seeded run repeats.
#: Yaw's reference model is slower (3 rad/s): its rate loop is (``vehicle``'s docstring).
#: MRAC's grid is 3 per state: both configurations' inputs have 6 values, 3^6 = 729 centres
#: (the study's grid; the core's 5 would be 15625, over the features' limit).
#: GP-MRAC's label noise is 2.0 (rad/s^2 or m/s^2), not the core's 0.05: the labels difference
#: telemetry at the control rate, and PX4 SIH's body rates differenced at 50 Hz scatter by
#: 4-8 rad/s^2; at 0.05 the GP fitted that scatter and nu_ad swung at its +-10 bound.
ADAPTIVE_DEFAULTS: dict[str, Any] = {
    "reference": {"omega_n": [10.0, 10.0, 3.0], "zeta": [0.9]},
    "trainer": {"lockstep": False},
    "rbf": {"n_per_dim": 3},
    "gp": {"noise": 2.0},
}
#: what a flight against the project's plant in lockstep adds to a config's tables
LOCKSTEP_PLANT: dict[str, Any] = {"adaptive": {"trainer": {"lockstep": True}}}


@dataclass(frozen=True)
class CompanionConfig(Sections):
    """The whole companion configuration; build it with :meth:`from_dict` / :func:`load`.
    ``adaptive``: the core's config over :data:`ADAPTIVE_DEFAULTS`."""

    DEFAULTS: ClassVar[dict[str, Any]] = {"adaptive": ADAPTIVE_DEFAULTS}
    what: ClassVar[str] = "section"

    vehicle: VehicleConfig = VehicleConfig()
    autopilot: AutopilotConfig = AutopilotConfig()
    link: LinkConfig = LinkConfig()
    session: SessionConfig = SessionConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    outer_loop: OuterLoopConfig = OuterLoopConfig()
    controller: ControllerConfig = ControllerConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    record: RecordConfig = RecordConfig()
    adaptive: AdaptiveConfig = AdaptiveConfig.from_dict(ADAPTIVE_DEFAULTS)

    def check(self) -> None:
        # the adaptive element's per-input settings must fit z, checked here, not mid-flight
        n_z = self.controller.adaptive_input_size
        per_input = {
            "dmrac": ("network", ("input_offset", "input_scale")),
            "mrac": ("rbf", ("lower", "upper")),
            "gpmrac": ("gp", ("length_scale",)),
        }.get(self.controller.name)
        if per_input is None:
            return
        section, keys = per_input
        for key in keys:
            values = getattr(getattr(self.adaptive, section), key)
            try:
                broadcast(f"adaptive.{section}.{key}", values, n_z)
            except ConfigError as exc:
                raise ConfigError(
                    f"{exc} (the adaptive input z of the {self.controller.configuration} "
                    f"configuration has {n_z} values: {self._input_names()})"
                ) from None

    def _input_names(self) -> str:
        if self.controller.configuration == "attitude":
            return "roll, pitch, yaw, p, q, r"
        return ", ".join(self.controller.position_input)

    def with_values(self, **dotted: Any) -> CompanionConfig:
        """A copy with ``section__key=value`` overrides, validated like a file."""
        data = self.to_dict()
        for key, value in dotted.items():
            section, _, name = key.partition("__")
            data.setdefault(section, {})[name] = value
        return CompanionConfig.from_dict(data)


def load(path: Path | None) -> CompanionConfig:
    """The defaults, or the defaults overridden by the TOML file at ``path``."""
    if path is None:
        return CompanionConfig()
    return CompanionConfig.from_dict(read_toml(path))
