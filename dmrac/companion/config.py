"""The companion's configuration: dataclasses validated at the edge.

A config is built from a TOML file (``dmrac fly --config FILE``), from a dict, or from the
defaults; every value is checked when its section is built, and a bad one raises
:class:`dmrac.errors.ConfigError` naming the key and the value, e.g.
``config outer_loop.max_tilt_deg: expected a number in [1, 80], got 95``. Past this module
the code trusts its inputs.

Sections (TOML tables):

- ``vehicle``: what the companion knows of the NOMINAL vehicle (a real vehicle offers no
  access to the simulator, so these are the companion's own copies).
- ``link``: backend, connection URL, identities, lockstep acks.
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from dmrac.configtools import (
    Section,
    choice,
    fail,
    flag,
    integer,
    merge,
    number,
    read_toml,
    table,
    vector,
)
from dmrac.errors import ConfigError

BACKENDS = ("pymavlink", "mavsdk")
CONFIGURATIONS = ("attitude", "position")
#: ``pid`` is the core's ``baseline`` inner loop with the outer loop's integral action: what a
#: practitioner flies instead of an adaptive controller. Only ``pid`` integrates.
CONTROLLERS = ("baseline", "pid", "mrac", "gpmrac", "dmrac")
SIGNAL_ACTIONS = ("hold", "land")
#: what the position configuration's adaptive element may take as its input z, with each
#: signal's size (NED, SI): ``altitude`` above home [m], the estimated ``velocity`` [m/s],
#: the trajectory's ``reference_acceleration`` [m/s^2], the tracked ``position_error`` [m]
#: and ``velocity_error`` [m/s] (p - p_r, v - v_r: the state x itself)
POSITION_INPUTS: dict[str, int] = {
    "altitude": 1,
    "velocity": 3,
    "reference_acceleration": 3,
    "position_error": 3,
    "velocity_error": 3,
}
TRAJECTORIES = ("hover", "step", "circle", "figure8", "waypoints")


@dataclass(frozen=True)
class VehicleConfig(Section):
    """The NOMINAL vehicle as the companion models it (defaults: the plant's NOMINAL Iris).

    ``hover_thrust``: normalized collective that hovers the NOMINAL vehicle [0..1];
    ``hover_thrust_source``: ``config`` (this value) or ``autopilot`` (the profile's
    parameter, e.g. PX4's MPC_THR_HOVER, read at connect);
    ``rate_loop_time_constant_s``: the autopilot's body-rate loop as a first-order lag [s];
    ``drag_per_mass_1_s``: linear drag / mass per body axis [1/s] (fuselage + rotor drag at
    hover), fed forward by the outer loop's dynamic inversion.
    """

    section: ClassVar[str] = "vehicle"
    hover_thrust: float = 0.3502
    hover_thrust_source: str = "config"
    rate_loop_time_constant_s: float = 0.0525
    drag_per_mass_1_s: tuple[float, float, float] = (0.208, 0.208, 0.1)

    def __post_init__(self) -> None:
        s = self.section
        self._set("hover_thrust", number(f"{s}.hover_thrust", self.hover_thrust, lo=0.05, hi=0.95))
        choice(f"{s}.hover_thrust_source", self.hover_thrust_source, ("config", "autopilot"))
        tau = number(
            f"{s}.rate_loop_time_constant_s", self.rate_loop_time_constant_s, lo=1e-3, hi=1.0
        )
        self._set("rate_loop_time_constant_s", tau)
        self._set(
            "drag_per_mass_1_s",
            vector(f"{s}.drag_per_mass_1_s", self.drag_per_mass_1_s, 3, lo=0.0, hi=10.0),
        )


@dataclass(frozen=True)
class LinkConfig(Section):
    """``url`` in MAVSDK's spelling; ``target_system``/``target_component`` 0 = take them from
    the first autopilot heartbeat; ``lockstep_ack``: tick frames the companion does not
    command (harmless TIMESYNC requests; needed by the plant in lockstep)."""

    section: ClassVar[str] = "link"
    backend: str = "pymavlink"
    url: str = "udpin://0.0.0.0:14540"
    target_system: int = 0
    target_component: int = 0
    source_system: int = 1
    source_component: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    lockstep_ack: bool = True

    def __post_init__(self) -> None:
        s = self.section
        choice(f"{s}.backend", self.backend, BACKENDS)
        if not isinstance(self.url, str) or not self.url:
            raise fail(f"{s}.url", "a connection URL such as udpin://0.0.0.0:14540", self.url)
        integer(f"{s}.target_system", self.target_system, lo=0, hi=255)
        integer(f"{s}.target_component", self.target_component, lo=0, hi=255)
        integer(f"{s}.source_system", self.source_system, lo=1, hi=255)
        integer(f"{s}.source_component", self.source_component, lo=1, hi=255)
        flag(f"{s}.lockstep_ack", self.lockstep_ack)


@dataclass(frozen=True)
class SessionConfig(Section):
    """Timeouts per session step [s]; ``connect_timeout_s`` and ``telemetry_timeout_s`` are
    wall clock (nothing else to count by), the rest telemetry time.

    ``stream_before_offboard_s``: setpoints streamed before OFFBOARD is requested (PX4
    wants > 1 s); ``watchdog_periods``: control periods without a setpoint after which the
    stream is stopped; ``on_signal``: what SIGINT/SIGTERM requests; ``after_takeover_s``:
    how long to keep recording after the autopilot left OFFBOARD on its own.
    """

    section: ClassVar[str] = "session"
    connect_timeout_s: float = 10.0
    telemetry_timeout_s: float = 5.0
    health_timeout_s: float = 10.0
    stream_before_offboard_s: float = 1.5
    arm_timeout_s: float = 5.0
    offboard_timeout_s: float = 5.0
    climb_speed_m_s: float = 1.0
    climb_settle_s: float = 2.0
    land_speed_m_s: float = 0.5
    land_timeout_s: float = 30.0
    disarm_timeout_s: float = 5.0
    watchdog_periods: int = 3
    on_signal: str = "hold"
    after_takeover_s: float = 5.0

    def __post_init__(self) -> None:
        s = self.section
        for name in (
            "connect_timeout_s",
            "telemetry_timeout_s",
            "health_timeout_s",
            "arm_timeout_s",
            "offboard_timeout_s",
            "land_timeout_s",
            "disarm_timeout_s",
        ):
            self._set(name, number(f"{s}.{name}", getattr(self, name), lo=0.1, hi=3600.0))
        stream = number(
            f"{s}.stream_before_offboard_s", self.stream_before_offboard_s, lo=1.0, hi=60.0
        )
        self._set("stream_before_offboard_s", stream)
        self._set(
            "climb_speed_m_s", number(f"{s}.climb_speed_m_s", self.climb_speed_m_s, lo=0.1, hi=5)
        )
        self._set(
            "climb_settle_s", number(f"{s}.climb_settle_s", self.climb_settle_s, lo=0.0, hi=60)
        )
        self._set(
            "land_speed_m_s", number(f"{s}.land_speed_m_s", self.land_speed_m_s, lo=0.1, hi=3)
        )
        integer(f"{s}.watchdog_periods", self.watchdog_periods, lo=1, hi=100)
        choice(f"{s}.on_signal", self.on_signal, SIGNAL_ACTIONS)
        self._set(
            "after_takeover_s",
            number(f"{s}.after_takeover_s", self.after_takeover_s, lo=0.0, hi=600),
        )


@dataclass(frozen=True)
class TrajectoryConfig(Section):
    """The reference, in local NED about ``center_ne_m`` at ``altitude_m`` above home.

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
    name: str = "figure8"
    altitude_m: float = 2.0
    center_ne_m: tuple[float, float] = (0.0, 0.0)
    yaw_deg: float = 0.0
    radius_m: float = 2.0
    period_s: float = 10.0
    laps: float = 2.0
    duration_s: float = 20.0
    step_time_s: float = 5.0
    step_ne_d_m: tuple[float, float, float] = (1.0, 0.0, 0.0)
    rise_s: float = 1.0
    waypoints_ned_m: tuple[tuple[float, float, float], ...] = (
        (0.0, 0.0, 0.0),
        (2.0, 0.0, 0.0),
        (2.0, 2.0, -1.0),
        (0.0, 2.0, 0.0),
        (0.0, 0.0, 0.0),
    )
    speed_m_s: float = 1.0
    altitude_swing_m: float = 0.0
    altitude_period_s: float = 30.0

    def __post_init__(self) -> None:
        s = self.section
        if self.name not in TRAJECTORIES:
            raise ConfigError(
                f"config {s}.name: unknown trajectory {self.name!r}; "
                f"known: {', '.join(TRAJECTORIES)}"
            )
        self._set("altitude_m", number(f"{s}.altitude_m", self.altitude_m, lo=0.3, hi=500.0))
        self._set("center_ne_m", vector(f"{s}.center_ne_m", self.center_ne_m, 2))
        self._set("yaw_deg", number(f"{s}.yaw_deg", self.yaw_deg, lo=-360.0, hi=360.0))
        self._set("radius_m", number(f"{s}.radius_m", self.radius_m, lo=0.05, hi=500.0))
        self._set("period_s", number(f"{s}.period_s", self.period_s, lo=1.0, hi=3600.0))
        self._set("laps", number(f"{s}.laps", self.laps, lo=0.1, hi=1000.0))
        self._set("duration_s", number(f"{s}.duration_s", self.duration_s, lo=0.1, hi=36000.0))
        self._set("step_time_s", number(f"{s}.step_time_s", self.step_time_s, lo=0.0, hi=36000.0))
        self._set("step_ne_d_m", vector(f"{s}.step_ne_d_m", self.step_ne_d_m, 3, lo=-100, hi=100))
        self._set("rise_s", number(f"{s}.rise_s", self.rise_s, lo=0.05, hi=60.0))
        wps = self.waypoints_ned_m
        if not isinstance(wps, list | tuple) or len(wps) < 2:
            raise fail(f"{s}.waypoints_ned_m", "a list of at least 2 [n, e, d] points", wps)
        self._set(
            "waypoints_ned_m",
            tuple(
                vector(f"{s}.waypoints_ned_m[{i}]", p, 3, lo=-1e4, hi=1e4)
                for i, p in enumerate(wps)
            ),
        )
        self._set("speed_m_s", number(f"{s}.speed_m_s", self.speed_m_s, lo=0.05, hi=20.0))
        swing = number(f"{s}.altitude_swing_m", self.altitude_swing_m, lo=0.0, hi=500.0)
        self._set("altitude_swing_m", swing)
        period = number(f"{s}.altitude_period_s", self.altitude_period_s, lo=1.0, hi=3600.0)
        self._set("altitude_period_s", period)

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
    """

    section: ClassVar[str] = "outer_loop"
    omega_n: tuple[float, float, float] = (1.5, 1.5, 2.0)
    zeta: tuple[float, float, float] = (0.9, 0.9, 0.9)
    k_i: float = 0.4
    integral_limit_m_s2: float = 1.5
    max_accel_m_s2: tuple[float, float] = (6.0, 4.0)
    max_tilt_deg: float = 35.0
    thrust_min: float = 0.08
    thrust_max: float = 0.9

    def __post_init__(self) -> None:
        s = self.section
        self._set("omega_n", vector(f"{s}.omega_n", self.omega_n, 3, lo=0.05, hi=20.0))
        self._set("zeta", vector(f"{s}.zeta", self.zeta, 3, lo=0.05, hi=5.0))
        self._set("k_i", number(f"{s}.k_i", self.k_i, lo=0.0, hi=50.0))
        self._set(
            "integral_limit_m_s2",
            number(f"{s}.integral_limit_m_s2", self.integral_limit_m_s2, lo=0.0, hi=20.0),
        )
        self._set(
            "max_accel_m_s2", vector(f"{s}.max_accel_m_s2", self.max_accel_m_s2, 2, lo=0.1, hi=50)
        )
        self._set("max_tilt_deg", number(f"{s}.max_tilt_deg", self.max_tilt_deg, lo=1.0, hi=80.0))
        self._set("thrust_min", number(f"{s}.thrust_min", self.thrust_min, lo=0.0, hi=0.5))
        self._set("thrust_max", number(f"{s}.thrust_max", self.thrust_max, lo=0.1, hi=1.0))
        if self.thrust_min >= self.thrust_max:
            raise fail(
                f"{s}.thrust_min", f"a number below thrust_max {self.thrust_max}", self.thrust_min
            )

    @property
    def max_tilt_rad(self) -> float:
        return math.radians(self.max_tilt_deg)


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
    alone worst, and both together in between (docs/results.md)."""

    section: ClassVar[str] = "controller"
    configuration: str = "attitude"
    name: str = "baseline"
    max_rate_deg_s: tuple[float, float, float] = (220.0, 220.0, 200.0)
    position_input: tuple[str, ...] = ("position_error", "velocity_error")

    def __post_init__(self) -> None:
        s = self.section
        choice(f"{s}.configuration", self.configuration, CONFIGURATIONS)
        choice(f"{s}.name", self.name, CONTROLLERS)
        self._set(
            "max_rate_deg_s", vector(f"{s}.max_rate_deg_s", self.max_rate_deg_s, 3, lo=1.0, hi=2000)
        )
        signals = self.position_input
        if (
            not isinstance(signals, list | tuple)
            or not signals
            or any(not isinstance(n, str) or n not in POSITION_INPUTS for n in signals)
            or len(set(signals)) != len(signals)
        ):
            raise fail(
                f"{s}.position_input",
                f"a list of distinct signals from {list(POSITION_INPUTS)}",
                signals,
            )
        self._set("position_input", tuple(signals))

    @property
    def max_rate_rad_s(self) -> tuple[float, float, float]:
        return tuple(math.radians(v) for v in self.max_rate_deg_s)  # type: ignore[return-value]

    @property
    def adaptive_input_size(self) -> int:
        """n_z, the size of the adaptive element's input z (6 in the attitude configuration:
        z = x)."""
        if self.configuration == "attitude":
            return 6
        return sum(POSITION_INPUTS[n] for n in self.position_input)


@dataclass(frozen=True)
class EstimatorConfig(Section):
    """EKF noise model (standard deviations, SI) and gate.

    Measurement noise: ``attitude_rad``, ``gyro_rad_s``, ``position_m``, ``velocity_m_s``;
    the accelerometer (the prediction's input) ``accel_m_s2``. Process noise densities:
    ``accel_model_m_s2`` [m/s^2 per sqrt(Hz)] is the acceleration a held accelerometer
    sample misses (vibration, ground contact between samples);
    ``angular_accel_rad_s2`` drives the body rates, ``gyro_bias_rad_s`` /
    ``accel_bias_m_s2`` per sqrt(s) drive the biases (estimated when ``biases``).
    ``gate_probability``: chi-square quantile above which an innovation is rejected;
    after ``max_rejections`` in a row from one sensor its states are re-opened (the
    covariance reset) and the next measurement is taken, counted as a reset.
    """

    section: ClassVar[str] = "estimator"
    attitude_rad: float = 0.005
    gyro_rad_s: float = 0.005
    position_m: float = 0.02
    velocity_m_s: float = 0.02
    accel_m_s2: float = 0.05
    accel_model_m_s2: float = 0.2
    angular_accel_rad_s2: float = 10.0
    gyro_bias_rad_s: float = 1e-3
    accel_bias_m_s2: float = 1e-2
    biases: bool = True
    gate_probability: float = 0.9999
    max_rejections: int = 25
    fuse_attitude_rates: bool = False

    def __post_init__(self) -> None:
        s = self.section
        for name in (
            "attitude_rad",
            "gyro_rad_s",
            "position_m",
            "velocity_m_s",
            "accel_m_s2",
            "accel_model_m_s2",
            "angular_accel_rad_s2",
            "gyro_bias_rad_s",
            "accel_bias_m_s2",
        ):
            self._set(name, number(f"{s}.{name}", getattr(self, name), lo=1e-6, hi=1e3))
        flag(f"{s}.biases", self.biases)
        p = number(f"{s}.gate_probability", self.gate_probability, lo=0.5, hi=1.0 - 1e-12)
        self._set("gate_probability", p)
        integer(f"{s}.max_rejections", self.max_rejections, lo=1, hi=100000)
        flag(f"{s}.fuse_attitude_rates", self.fuse_attitude_rates)


@dataclass(frozen=True)
class RecordConfig(Section):
    """``out_dir``: parent of the run directories (one per run, named by start time);
    ``plots``: write PNG plots at the end; ``tlog``: keep the link's telemetry log."""

    section: ClassVar[str] = "record"
    out_dir: str = "runs"
    plots: bool = True
    tlog: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.out_dir, str) or not self.out_dir:
            raise fail(f"{self.section}.out_dir", "a directory path", self.out_dir)
        flag(f"{self.section}.plots", self.plots)
        flag(f"{self.section}.tlog", self.tlog)


_SECTIONS: dict[str, type[Section]] = {
    "vehicle": VehicleConfig,
    "link": LinkConfig,
    "session": SessionConfig,
    "trajectory": TrajectoryConfig,
    "outer_loop": OuterLoopConfig,
    "controller": ControllerConfig,
    "estimator": EstimatorConfig,
    "record": RecordConfig,
}


#: The companion's own defaults for the core's config, under whatever a file gives. The
#: attitude reference model (omega_n 10 rad/s, zeta 0.9) is, with the NOMINAL rate-loop lag
#: tau = 0.0525 s, close to PX4's own attitude loop (MC_ROLL_P 6.5 ~ omega_n 11, zeta 0.87):
#: K = tau [omega_n^2, 2 zeta omega_n - 1/tau] leaves almost no rate feedback. The paper's
#: (4 rad/s, 0.5) gives K_rate = -0.79, a positive rate feedback that a 20 ms frame delay
#: on top of the autopilot's rate loop turns into a pitch limit cycle (seen on the plant).
ADAPTIVE_DEFAULTS: dict[str, Any] = {"reference": {"omega_n": [10.0], "zeta": [0.9]}}


def _adaptive(data: Any):
    from dmrac.adaptive.config import AdaptiveConfig

    if not isinstance(data, dict):
        raise fail("adaptive", "a table of keys", data)
    return AdaptiveConfig.from_dict(merge(ADAPTIVE_DEFAULTS, data))


def _adaptive_default():
    return _adaptive({})


@dataclass(frozen=True)
class CompanionConfig:
    """The whole companion configuration; build it with :meth:`from_dict` / :func:`load`."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    session: SessionConfig = field(default_factory=SessionConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    outer_loop: OuterLoopConfig = field(default_factory=OuterLoopConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    adaptive: Any = field(default_factory=_adaptive_default)

    def __post_init__(self) -> None:
        # the adaptive element's per-input settings must fit z, checked here, not mid-flight
        from dmrac.adaptive.config import broadcast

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

    @classmethod
    def from_dict(cls, data: Any) -> CompanionConfig:
        table("(top level)", data, [*_SECTIONS, "adaptive"], what="section", top=True)
        kwargs: dict[str, Any] = {
            name: kind.from_dict(data[name]) for name, kind in _SECTIONS.items() if name in data
        }
        if "adaptive" in data:
            kwargs["adaptive"] = _adaptive(data["adaptive"])
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        out = {name: getattr(self, name).to_dict() for name in _SECTIONS}
        out["adaptive"] = self.adaptive.to_dict()
        return out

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
