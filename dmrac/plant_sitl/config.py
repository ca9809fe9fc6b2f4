"""The plant's configuration: the vehicle model's sections plus the autopilot's own.

A config is a TOML table. The sections ``vehicle``, ``true``, ``wind``, ``noise``, ``gains``
and ``sim`` belong to the vehicle model (:class:`dmrac.plant_sitl.model.ModelConfig`); the
plant adds:

- ``autopilot``: which autopilot the plant plays (``type``: ``px4`` or ``ardupilot``) and
  the local-frame offset at rest its estimator shows (see :class:`AutopilotConfig`).
- ``px4``: parameters of the PX4 personality under PX4's names (lower case here, upper
  case on the wire) and its boot timing (``home_s``, ``ready_s``: not parameters).
- ``ardupilot``: the same for the ArduPilot Copter personality.
- ``telemetry``: stream rates in Hz per message (0 = off), PX4's defaults for its onboard
  link (``mavlink start -m onboard``). ATTITUDE_QUATERNION is the lockstep frame, so its
  rate is the control rate. ArduPilot streams nothing until asked, so the ArduPilot
  personality does not use this section.
- ``home``: the local NED origin and initial home (PX4 SITL's Zurich default).
- ``lockstep``: the wall-clock time the plant waits for a frame's ack.
- ``link``: the MAVLink 2 signing key file (``signing_key``) for every link.
- ``impairment``: the link's loss, delay, jitter, duplication, reordering and an outage
  (:mod:`dmrac.plant_sitl.impairment`; ``dmrac sitl --link-*``).
- ``record``: where a run directory goes and what it holds.

A named scenario (``scenarios/NAME.toml``) is a config; ``--config FILE`` is merged over it.
Unknown keys and bad values raise :class:`ConfigError` naming ``section.key`` and the value.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

from dmrac.configtools import Section, Sections, Spec, fail, merge, param, read_toml, spec_of
from dmrac.errors import UserError

AUTOPILOTS = ("px4", "ardupilot")

# COM_OBL_RC_ACT values this autopilot implements (PX4 numbering): 0 Position (needs
# manual control, else NAV_RCL_ACT applies), 3 Return, 4 Land, 5 Hold, 7 Disarm
OBL_ACT_POSITION = 0
OBL_ACT_RETURN = 3
OBL_ACT_LAND = 4
OBL_ACT_HOLD = 5
OBL_ACT_DISARM = 7
# NAV_RCL_ACT values (manual control loss, and offboard loss without manual control)
RCL_ACT_HOLD = 1
RCL_ACT_RETURN = 2
RCL_ACT_LAND = 3
RCL_ACT_DISARM = 6
# COM_RC_IN_MODE values under which MANUAL_CONTROL over MAVLink counts as manual control
# (1 MAVLink only, 2 RC or MAVLink with fallback, 3 keep first, 5..8 priorities);
# 0 is RC only and 4 disables manual control
RC_IN_MODES_WITH_MAVLINK = (1, 2, 3, 5, 6, 7, 8)

#: where the defaults of the personalities' parameters come from
PX4 = "PX4 main's parameter default"
PX4_MC = "PX4 rc.mc_defaults (multicopter)"
PX4_SIH = "measured on PX4 SIH"
ARDUCOPTER = "ArduCopter's parameter default"
ARDUCOPTER_SITL = "measured on ArduCopter SITL"


def _boot(default: float, source: str, doc: str) -> Any:
    """A boot milestone [s, simulated, from start]: timing, not an autopilot parameter."""
    return param(default, lo=0.0, hi=600.0, parameter=False, unit="s", source=source, doc=doc)


def _typed(key: str, value: Any, spec: Spec) -> Any:
    """A string field with its own wording: ``a str``, ``one of 'a', 'b'``."""
    if not isinstance(value, str):
        raise fail(key, "a str", value)
    if spec.choices and value not in spec.choices:
        raise fail(key, f"one of {', '.join(map(repr, spec.choices))}", value)
    return value


@dataclass(frozen=True)
class AutopilotConfig(Section):
    """Which autopilot the plant plays, and what its estimator shows at rest.

    ``local_z_offset_max_m``: PX4's EKF2 puts the local origin where it initialised, not
    under the vehicle (LOCAL_POSITION_NED.z at rest between -0.56 and +0.52 m was seen on
    PX4 SIH); the plant draws the offset uniformly in +-this from its seed. 0: z = 0 at
    rest."""

    section: ClassVar[str] = "autopilot"
    type: str = param("px4", choices=AUTOPILOTS, kind=_typed, doc="the personality")
    local_z_offset_max_m: float = param(0.55, lo=0.0, hi=5.0, unit="m", source=PX4_SIH)


class _PersonalitySection(Section):
    """What the ``px4`` and ``ardupilot`` sections share: their parameter fields (all but
    those whose spec says ``parameter=False``) by upper-case name, and each one's type and
    validation."""

    def params(self) -> dict[str, float]:
        """The parameter values by their autopilot (upper-case) names."""
        return {
            f.name.upper(): float(getattr(self, f.name))
            for f in fields(self)  # type: ignore[arg-type]
            if spec_of(f).parameter  # type: ignore[union-attr]
        }

    @classmethod
    def _field(cls, param: str):
        return {f.name: f for f in fields(cls)}[param.lower()]  # type: ignore[arg-type]

    @classmethod
    def is_integer(cls, param: str) -> bool:
        """The autopilot stores ``param`` as an integer (else a float)."""
        spec = spec_of(cls._field(param))
        return bool(spec.choices or spec.whole)  # type: ignore[union-attr]

    @classmethod
    def check_param(cls, param: str, value: Any) -> float:
        """``value`` for parameter ``param`` (wire name), validated as in a config file."""
        f = cls._field(param)
        return float(spec_of(f).check(f"{cls.section}.{f.name}", value, f.default))  # type: ignore[union-attr]


@dataclass(frozen=True)
class Px4Config(_PersonalitySection):
    """The PX4 personality: PX4's parameters (defaults of PX4 main; where SITL's rcS or the
    multicopter defaults rc.mc_defaults set their own, those) and its boot timing as
    measured on PX4 SIH."""

    section: ClassVar[str] = "px4"
    com_of_loss_t: float = param(
        1.0, lo=0.0, hi=60.0, unit="s", source=PX4, doc="without a setpoint before the failsafe"
    )
    # offboard-loss action: 0 Position, 3 Return, 4 Land, 5 Hold, 7 Disarm (1 Altitude,
    # 2 Stabilized and 6 Terminate are not implemented)
    com_obl_rc_act: int = param(
        0,
        lo=0,
        hi=7,
        choices=(OBL_ACT_POSITION, OBL_ACT_RETURN, OBL_ACT_LAND, OBL_ACT_HOLD, OBL_ACT_DISARM),
        source=PX4,
        doc="offboard-loss action",
    )
    # manual-control loss action: 1 Hold, 2 Return, 3 Land, 6 Disarm (5 Terminate is not
    # implemented); also taken on offboard loss when COM_OBL_RC_ACT wants manual control
    nav_rcl_act: int = param(
        2,
        lo=1,
        hi=6,
        choices=(RCL_ACT_HOLD, RCL_ACT_RETURN, RCL_ACT_LAND, RCL_ACT_DISARM),
        source=PX4,
        doc="manual-control loss action",
    )
    com_rc_in_mode: int = param(
        1,
        lo=0,
        hi=8,
        choices=tuple(range(9)),
        source="PX4 SITL rcS (PX4's own: 3)",
        doc="manual control source; 1: MAVLink only",
    )
    com_rc_loss_t: float = param(
        0.5,
        lo=0.0,
        hi=35.0,
        unit="s",
        source=PX4,
        doc="without MANUAL_CONTROL: manual control lost",
    )
    mis_takeoff_alt: float = param(
        2.5, lo=0.0, hi=100.0, unit="m", source=PX4, doc="takeoff altitude above home"
    )
    mpc_tko_speed: float = param(
        1.5, lo=0.1, hi=5.0, unit="m/s", source=PX4, doc="climb during takeoff"
    )
    nav_mc_alt_rad: float = param(
        0.8, lo=0.05, hi=10.0, unit="m", source=PX4, doc="takeoff altitude reached within this"
    )
    nav_acc_rad: float = param(
        2.0, lo=0.05, hi=200.0, unit="m", source=PX4_MC, doc="horizontal acceptance radius"
    )
    com_disarm_land: float = param(
        2.0, lo=-1.0, hi=20.0, unit="s", source=PX4, doc="landed before auto-disarm; -1 never"
    )
    com_disarm_prflt: float = param(
        10.0, lo=-1.0, hi=100.0, unit="s", source=PX4, doc="armed without takeoff; -1 never"
    )
    rtl_return_alt: float = param(
        30.0, lo=0.0, hi=150.0, unit="m", source=PX4_MC, doc="above home to return at"
    )
    rtl_descend_alt: float = param(
        10.0, lo=2.0, hi=500.0, unit="m", source=PX4_MC, doc="above home to wait at"
    )
    rtl_land_delay: float = param(
        0.0, lo=-1.0, hi=300.0, unit="s", source=PX4, doc="at RTL_DESCEND_ALT; -1 stay there"
    )
    rtl_min_dist: float = param(
        10.0, lo=0.5, hi=100.0, unit="m", source=PX4, doc="from home within which the cone applies"
    )
    rtl_cone_ang: int = param(
        45, lo=0, hi=90, whole=True, unit="deg", source=PX4, doc="cone half angle; 0: no cone"
    )
    mpc_xy_cruise: float = param(
        5.0, lo=0.5, hi=20.0, unit="m/s", source=PX4, doc="horizontal speed in auto modes"
    )
    mpc_z_v_auto_up: float = param(
        3.0, lo=0.5, hi=8.0, unit="m/s", source=PX4, doc="climb in auto modes"
    )
    mpc_z_v_auto_dn: float = param(
        1.5, lo=0.5, hi=4.0, unit="m/s", source=PX4, doc="descent in auto modes"
    )
    # boot (simulated seconds from start; PX4 SIH: home after 2.5-3 s, ready 4.5-7 s)
    home_s: float = _boot(2.5, PX4_SIH, "position valid, home set")
    ready_s: float = _boot(5.0, PX4_SIH, "arming checks pass")


# FS_GCS_ENABLE values implemented: 0 disabled, 1 RTL, 5 Land
FS_GCS_DISABLED = 0
FS_GCS_RTL = 1
FS_GCS_LAND = 5


@dataclass(frozen=True)
class ArdupilotConfig(_PersonalitySection):
    """The ArduPilot Copter personality: ArduCopter's parameters (its defaults, in its
    units: cm, cm/s, ms) and its boot timing as measured on ArduCopter SITL."""

    section: ClassVar[str] = "ardupilot"
    guid_options: int = param(
        0, lo=0, hi=255, whole=True, source=ARDUCOPTER, doc="bit 3 (8): thrust is thrust"
    )
    guid_timeout: float = param(
        3.0,
        lo=0.1,
        hi=5.0,
        unit="s",
        source=ARDUCOPTER,
        doc="an attitude/velocity setpoint is held",
    )
    disarm_delay: int = param(
        10,
        lo=0,
        hi=127,
        whole=True,
        unit="s",
        source=ARDUCOPTER,
        doc="landed and idle before disarm",
    )
    land_speed: int = param(
        50, lo=30, hi=200, whole=True, unit="cm/s", source=ARDUCOPTER, doc="final descent"
    )
    land_speed_high: int = param(
        0,
        lo=0,
        hi=500,
        whole=True,
        unit="cm/s",
        source=ARDUCOPTER,
        doc="above LAND_ALT_LOW; 0: WPNAV_SPEED_DN",
    )
    land_alt_low: int = param(1000, lo=100, hi=10000, whole=True, unit="cm", source=ARDUCOPTER)
    wpnav_speed: float = param(
        1000.0, lo=20.0, hi=2000.0, unit="cm/s", source=ARDUCOPTER, doc="horizontal"
    )
    wpnav_speed_up: float = param(
        250.0, lo=10.0, hi=1000.0, unit="cm/s", source=ARDUCOPTER, doc="climb"
    )
    wpnav_speed_dn: float = param(
        150.0, lo=10.0, hi=500.0, unit="cm/s", source=ARDUCOPTER, doc="descent"
    )
    wpnav_accel_z: float = param(
        100.0,
        lo=10.0,
        hi=500.0,
        unit="cm/s/s",
        source=ARDUCOPTER,
        doc="vertical speed-up / slow-down (take-off, RTL, a climb-rate request)",
    )
    rtl_alt: int = param(
        1500,
        lo=30,
        hi=300000,
        whole=True,
        unit="cm",
        source=ARDUCOPTER,
        doc="above home; 0: current",
    )
    rtl_alt_final: int = param(
        0, lo=0, hi=1000, whole=True, unit="cm", source=ARDUCOPTER, doc="0: land"
    )
    rtl_loit_time: int = param(
        5000,
        lo=0,
        hi=60000,
        whole=True,
        unit="ms",
        source=ARDUCOPTER,
        doc="above home before landing",
    )
    rtl_speed: int = param(
        0, lo=0, hi=2000, whole=True, unit="cm/s", source=ARDUCOPTER, doc="0: WPNAV_SPEED"
    )
    rtl_climb_min: int = param(
        0, lo=0, hi=3000, whole=True, unit="cm", source=ARDUCOPTER, doc="climbed at least"
    )
    rtl_cone_slope: float = param(
        3.0, lo=0.0, hi=10.0, source=ARDUCOPTER, doc="height / distance near home; 0: no cone"
    )
    mav_gcs_sysid: int = param(
        255, lo=1, hi=255, whole=True, source=ARDUCOPTER, doc="the GCS whose heartbeat counts"
    )
    fs_gcs_enable: int = param(
        0, lo=0, hi=7, choices=(FS_GCS_DISABLED, FS_GCS_RTL, FS_GCS_LAND), source=ARDUCOPTER
    )
    fs_gcs_timeout: float = param(
        5.0, lo=2.0, hi=120.0, unit="s", source=ARDUCOPTER, doc="without a GCS heartbeat"
    )
    # boot (simulated seconds from start; ArduCopter SITL: origin at 20 s, ready 30-40 s)
    origin_s: float = _boot(20.0, ARDUCOPTER_SITL, "EKF origin and home set")
    ready_s: float = _boot(35.0, ARDUCOPTER_SITL, "EKF uses GPS: arming allowed")


def _rate(default: float, hi: float, doc: str = "") -> Any:
    """A stream rate [Hz] in [0, hi]; the default is PX4's for its onboard link."""
    return param(default, lo=0.0, hi=hi, unit="Hz", source="PX4 mavlink onboard", doc=doc)


@dataclass(frozen=True)
class TelemetryConfig(Section):
    """Stream rates [Hz] per message; 0 disables a stream until SET_MESSAGE_INTERVAL asks."""

    section: ClassVar[str] = "telemetry"
    heartbeat: float = _rate(1.0, 100.0)
    attitude_quaternion: float = _rate(50.0, 1000.0, "the lockstep frame / control step")
    attitude: float = _rate(100.0, 1000.0)
    local_position_ned: float = _rate(30.0, 1000.0)
    highres_imu: float = _rate(50.0, 1000.0)
    global_position_int: float = _rate(50.0, 1000.0)
    gps_raw_int: float = _rate(8.0, 100.0, 'PX4: "unlimited", i.e. each GPS sample')
    sys_status: float = _rate(5.0, 100.0)
    extended_sys_state: float = _rate(5.0, 100.0)
    home_position: float = _rate(0.5, 100.0)
    gps_global_origin: float = _rate(0.0, 100.0, "PX4 sends it when the origin is set")
    timesync: float = _rate(10.0, 100.0, "PX4's own TIMESYNC requests")
    battery_status: float = _rate(0.5, 100.0)
    altitude: float = _rate(10.0, 1000.0)
    sim_state: float = param(
        0.0, lo=0.0, hi=1000.0, unit="Hz", doc="ground truth: off unless asked for"
    )

    def rates_hz(self) -> dict[str, float]:
        """Rates by MAVLink message name."""
        return {k.upper(): v for k, v in self.to_dict().items()}


PX4_SITL_HOME = "PX4 SITL's default home (Zurich)"


@dataclass(frozen=True)
class HomeConfig(Section):
    """Local NED origin (and home until the first arming); PX4 SITL's default location."""

    section: ClassVar[str] = "home"
    lat_deg: float = param(47.397742, lo=-90.0, hi=90.0, unit="deg", source=PX4_SITL_HOME)
    lon_deg: float = param(8.545594, lo=-180.0, hi=180.0, unit="deg", source=PX4_SITL_HOME)
    alt_m: float = param(488.0, lo=-500.0, hi=9000.0, unit="m AMSL", source=PX4_SITL_HOME)


@dataclass(frozen=True)
class LockstepConfig(Section):
    section: ClassVar[str] = "lockstep"
    ack_timeout_s: float = param(
        1.0, lo=0.001, hi=60.0, unit="s", doc="wall-clock wait for a frame's ack"
    )


#: the longest outage (and link cut) [s]: the lockstep clock steps through it without acks
MAX_OUTAGE_S = 3600.0


@dataclass(frozen=True)
class ImpairmentConfig(Section):
    """The link's impairment, both directions, every link (dmrac.plant_sitl.impairment):
    probabilities per datagram ``loss``, ``duplicate``, ``reorder``; ``delay_ms`` and
    ``jitter_ms`` (uniform in +-jitter around the delay) in simulated milliseconds; an
    outage cuts every link for ``outage_s`` simulated seconds from ``outage_start_s``
    (0: none), as :meth:`Plant.cut_link` does."""

    section: ClassVar[str] = "impairment"
    loss: float = param(0.0, lo=0.0, hi=1.0, doc="probability per datagram")
    delay_ms: float = param(0.0, lo=0.0, hi=10000.0, unit="ms")
    jitter_ms: float = param(0.0, lo=0.0, hi=10000.0, unit="ms")
    duplicate: float = param(0.0, lo=0.0, hi=1.0, doc="probability per datagram")
    reorder: float = param(0.0, lo=0.0, hi=1.0, doc="probability per datagram")
    outage_start_s: float = param(0.0, lo=0.0, hi=1e6, unit="s")
    outage_s: float = param(0.0, lo=0.0, hi=MAX_OUTAGE_S, unit="s", doc="0: no outage")

    @property
    def active(self) -> bool:
        """Anything for the impairment stage to do (an outage alone is a link cut)."""
        return any((self.loss, self.delay_ms, self.jitter_ms, self.duplicate, self.reorder))


@dataclass(frozen=True)
class LinkConfig(Section):
    """``signing_key``: a MAVLink 2 signing key file (32 raw bytes, mode 600): the plant
    signs what it sends and ignores what is not signed with that key; "" signs nothing
    (``dmrac sitl --signing-key`` sets it)."""

    section: ClassVar[str] = "link"
    signing_key: str = param("", kind=_typed, doc="key file path; empty: no signing")


@dataclass(frozen=True)
class RecordConfig(Section):
    """What a run directory holds; ``dir`` is where ``dmrac sitl`` makes one per run."""

    section: ClassVar[str] = "record"
    dir: str = param("runs", kind=_typed)
    truth: bool = param(True, expected="a bool")
    tlog: bool = param(True, expected="a bool")


def _model_config() -> type:
    from dmrac.plant_sitl.model import ModelConfig  # compiles numba code: imported when used

    return ModelConfig


@dataclass(frozen=True)
class PlantConfig(Sections):
    """The vehicle model's config (``model``: its sections sit at the file's top level
    beside these) and the autopilot emulation's sections."""

    INLINE: ClassVar[dict[str, Any]] = {"model": _model_config}
    where: ClassVar[str] = "plant"
    what: ClassVar[str] = "section"

    model: Any  # dmrac.plant_sitl.model.ModelConfig
    autopilot: AutopilotConfig = AutopilotConfig()
    px4: Px4Config = Px4Config()
    ardupilot: ArdupilotConfig = ArdupilotConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    home: HomeConfig = HomeConfig()
    lockstep: LockstepConfig = LockstepConfig()
    link: LinkConfig = LinkConfig()
    impairment: ImpairmentConfig = ImpairmentConfig()
    record: RecordConfig = RecordConfig()


def scenario_names() -> list[str]:
    folder = resources.files("dmrac.plant_sitl") / "scenarios"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def scenario_dict(name: str) -> dict[str, Any]:
    names = scenario_names()
    if name not in names:
        raise UserError(f"unknown scenario {name!r}; known scenarios: {', '.join(names)}")
    text = (resources.files("dmrac.plant_sitl") / "scenarios" / f"{name}.toml").read_text()
    return tomllib.loads(text)


def load_scenario(
    name: str = "default",
    overrides: Mapping[str, Any] | None = None,
    config_file: Path | None = None,
) -> PlantConfig:
    """Scenario ``name``, with ``config_file`` and then ``overrides`` merged over it."""
    data = scenario_dict(name)
    if config_file is not None:
        data = merge(data, read_toml(config_file))
    if overrides:
        data = merge(data, overrides)
    return PlantConfig.from_dict(data)
