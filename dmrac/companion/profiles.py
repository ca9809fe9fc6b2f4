"""What differs between autopilots, in one place: identity, mode numbers, how offboard
control is entered, what the thrust field means, which streams must be asked for, which
parameters matter.

The session and the controllers speak in :class:`Mode` roles and normalized collective
thrust; a profile turns those into one autopilot family's numbers and back. The profile is
picked from the autopilot's HEARTBEAT (``autopilot`` and ``type`` fields) unless the config
names one (``autopilot.name``); an autopilot or vehicle with no profile is refused before
anything is armed.

PX4 (MAV_AUTOPILOT_PX4): OFFBOARD is entered after arming, once fresh setpoints stream (one
younger than COM_OF_LOSS_T is enough); the thrust field of SET_ATTITUDE_TARGET is the
normalized collective along body z; offboard loss is PX4's own failsafe (COM_OBL_RC_ACT /
NAV_RCL_ACT); hover thrust MPC_THR_HOVER; PX4 streams its onboard-link messages by itself.

ArduPilot Copter (MAV_AUTOPILOT_ARDUPILOTMEGA with a multirotor type): GUIDED (custom_mode 4)
plays OFFBOARD and is entered before arming; LOITER holds, LAND lands, RTL returns; nothing
is streamed until asked (SET_MESSAGE_INTERVAL per link). SET_ATTITUDE_TARGET's thrust is a
climb-rate request unless GUID_OPTIONS bit 3 is set (then it is thrust, to which ArduPilot
adds its own tilt compensation): see :class:`GuidedThrust`. GUID_TIMEOUT holds the last
attitude setpoint for seconds after the stream stops, so a failed control step asks LOITER
at once rather than relying on that timeout. Hover thrust MOT_THST_HOVER.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from dmrac.errors import UserError
from dmrac.protocols import px4
from dmrac.protocols.ardupilot import GUID_OPTION_THRUST_AS_THRUST, CopterMode, decode_custom_mode
from dmrac.protocols.mavlink import mavlink2


class Mode(enum.Enum):
    """Flight modes the session needs, by role."""

    OFFBOARD = "offboard"  # the companion commands (PX4 OFFBOARD, ArduPilot GUIDED)
    HOLD = "hold"  # the autopilot holds position by itself (PX4 Hold, ArduPilot LOITER)
    LAND = "land"
    RETURN = "return"  # return to launch (PX4 Return, ArduPilot RTL)
    OTHER = "other"  # anything else (manual, mission, ...)


class ProfileError(UserError):
    """The autopilot at the other end has no profile: the companion will not fly it."""


@dataclass(frozen=True)
class VehicleIdentity:
    """What the autopilot's HEARTBEAT says it is."""

    autopilot: int  # MAV_AUTOPILOT
    vehicle_type: int  # MAV_TYPE

    def describe(self) -> str:
        ap = mavlink2.enums["MAV_AUTOPILOT"].get(self.autopilot)
        kind = mavlink2.enums["MAV_TYPE"].get(self.vehicle_type)
        return (
            f"autopilot {ap.name if ap else self.autopilot} ({self.autopilot}), "
            f"vehicle {kind.name if kind else self.vehicle_type} ({self.vehicle_type})"
        )


#: the vehicle types the controllers can fly: multirotors
MULTIROTORS = (
    mavlink2.MAV_TYPE_QUADROTOR,
    mavlink2.MAV_TYPE_HEXAROTOR,
    mavlink2.MAV_TYPE_OCTOROTOR,
    mavlink2.MAV_TYPE_TRICOPTER,
    mavlink2.MAV_TYPE_DECAROTOR,
    mavlink2.MAV_TYPE_DODECAROTOR,
)

#: the companion's state streams, asked for at the telemetry rate when the autopilot does
#: not stream them by itself (ATTITUDE_QUATERNION is the frame the session steps on)
STATE_STREAMS = (
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
)
#: status streams and the rate [Hz] they are asked for at
STATUS_STREAMS = {
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
}
#: the state-stream rate [Hz] asked of an autopilot that streams nothing by itself
DEFAULT_STATE_RATE_HZ = 50.0


@dataclass(frozen=True)
class GuidedThrust:
    """How the thrust field of SET_ATTITUDE_TARGET is filled.

    ``collective``: the normalized collective along body z (PX4). ``boosted``: ArduPilot's
    thrust meaning (GUID_OPTIONS bit 3): it divides the field by cos(tilt) itself, so the
    field is the collective times cos(tilt). ``climb_rate``: ArduPilot's default meaning,
    0.5 + 0.5 w / W with the requested climb rate w [m/s, up] and W = WPNAV_SPEED_UP above,
    WPNAV_SPEED_DN below; w is the reference's climb rate plus a correction of the height
    error (:func:`sqrt_correction` with ``k_z_1_s`` and ``accel_z_m_s2``, WPNAV_ACCEL_Z: the
    rate at which ArduCopter changes the climb rate it follows, so a larger correction would
    overshoot), and a zero collective (idle, the end of a touchdown) asks for the full
    descent rate (stay on the ground).
    """

    meaning: str  # collective | boosted | climb_rate
    speed_up_m_s: float = 2.5
    speed_down_m_s: float = 1.5
    accel_z_m_s2: float = 1.0
    k_z_1_s: float = 1.0

    def field(
        self,
        thrust: float,
        q_wxyz: np.ndarray | None,
        height_error_m: float,
        ref_climb_m_s: float,
    ) -> float:
        """The field's value for collective ``thrust`` at attitude ``q_wxyz`` (None: level),
        the reference's height minus the vehicle's [m] and the reference's climb rate [m/s]."""
        if self.meaning == "collective":
            return thrust
        if self.meaning == "boosted":
            return thrust * (1.0 if q_wxyz is None else _cos_tilt(q_wxyz))
        if thrust <= 0.0:
            return 0.0
        w = ref_climb_m_s + sqrt_correction(height_error_m, self.k_z_1_s, self.accel_z_m_s2)
        scale = self.speed_up_m_s if w >= 0.0 else self.speed_down_m_s
        return min(1.0, max(0.0, 0.5 + 0.5 * w / scale))


def sqrt_correction(error_m: float, gain_1_s: float, accel_m_s2: float) -> float:
    """The rate [m/s] that closes ``error_m``: ``gain_1_s`` times the error within
    accel / gain^2 of the target, beyond it the speed from which ``accel_m_s2`` stops at the
    target, sqrt(2 accel (|error| - accel / (2 gain^2))) (continuous at the joint). A vehicle
    that follows it never needs more than ``accel_m_s2`` to do so."""
    linear_m = accel_m_s2 / gain_1_s**2
    if abs(error_m) <= linear_m:
        return gain_1_s * error_m
    return math.copysign(math.sqrt(2.0 * accel_m_s2 * (abs(error_m) - 0.5 * linear_m)), error_m)


def _cos_tilt(q_wxyz: np.ndarray) -> float:
    """cos of the angle between body z and world z (R[2, 2] of the quaternion's rotation)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return max(0.0, 1.0 - 2.0 * (x * x + y * y))


COLLECTIVE = GuidedThrust("collective")


class AutopilotProfile:
    """How to talk flight modes, streams, parameters and thrust with one autopilot family.

    ``offboard_before_arm``: the companion's mode is entered on the ground, then the vehicle
    is armed (ArduPilot) rather than armed first (PX4); ``prestream_s``: setpoints streamed
    before the mode is asked for; ``streams_itself``: the autopilot sends its telemetry
    without being asked; ``fault_mode``: what a failed control step requests (None: stop the
    stream and let the autopilot's offboard-loss failsafe act); ``setpoint_timeout_param``:
    the parameter after which the autopilot acts on a stopped stream.
    """

    name: ClassVar[str]
    mav_autopilot: ClassVar[int]
    hover_thrust_param: ClassVar[str]
    setpoint_timeout_param: ClassVar[str]
    offboard_before_arm: ClassVar[bool]
    prestream_s: ClassVar[float]
    streams_itself: ClassVar[bool]
    fault_mode: ClassVar[Mode | None]
    #: PARAM_VALUE carries integer parameters bytewise (PX4) rather than as their value
    params_bytewise: ClassVar[bool]
    #: the descent is the autopilot's LAND mode rather than the companion's: its land detector
    #: trusts its own landing (ArduCopter after a descent in GUIDED never detected the
    #: touchdown and refused to disarm; PX4 SIH's estimate drifted up to 1 m and 0.4 m/s
    #: on the ground after an offboard descent, so no touchdown was seen within 30 s)
    lands_in_mode: ClassVar[bool] = True
    #: the climb starts with the autopilot's own take-off (MAV_CMD_NAV_TAKEOFF) to the
    #: trajectory's height: ArduCopter in GUIDED took 3.4 s to leave the ground on a
    #: climb-rate request while its altitude target ran on, then overshot by 1.6 m
    takes_off_itself: ClassVar[bool] = False
    #: parameters read before arming (besides the hover thrust's)
    flight_params: ClassVar[tuple[str, ...]] = ()
    #: what the autopilot sends on the link without being asked, message id -> Hz (a link
    #: budget counts it)
    own_streams: ClassVar[dict[int, float]] = {mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
    #: MAVSDK's flight-mode names by role (its telemetry reports names, not numbers)
    mavsdk_modes: ClassVar[dict[str, Mode]] = {
        "HOLD": Mode.HOLD,
        "LAND": Mode.LAND,
        "RETURN_TO_LAUNCH": Mode.RETURN,
    }

    def accepts(self, vehicle: VehicleIdentity) -> bool:
        return vehicle.autopilot == self.mav_autopilot and vehicle.vehicle_type in MULTIROTORS

    def mode_of_heartbeat(self, custom_mode: int) -> Mode:
        raise NotImplementedError

    def mode_of_mavsdk(self, flight_mode: str) -> Mode:
        """The role of a mode MAVSDK's telemetry names."""
        return self.mavsdk_modes.get(flight_mode, Mode.OTHER)

    def mode_name(self, custom_mode: int) -> str:
        raise NotImplementedError

    def set_mode_command(self, mode: Mode) -> tuple[int, tuple[float, ...]]:
        """(MAV_CMD, 7 params) that requests ``mode``."""
        raise NotImplementedError

    def guided_thrust(self, params: dict[str, float], want_thrust: bool) -> GuidedThrust:
        """The thrust meaning given the parameters read (and whether the config wants the
        collective where the vehicle offers a choice)."""
        return COLLECTIVE

    def stream_rates(self, state_rate_hz: float, explicit: bool = False) -> dict[int, float]:
        """Message id -> rate [Hz] to ask for; ``state_rate_hz`` 0: the autopilot's own.
        ``explicit``: ask for every stream at a rate of ours even where the autopilot
        streams by itself (a link with a byte budget: its own rates are not known)."""
        rates: dict[int, float] = {}
        own = self.streams_itself and not explicit
        rate = state_rate_hz or (0.0 if own else DEFAULT_STATE_RATE_HZ)
        if rate > 0.0:
            rates.update(dict.fromkeys(STATE_STREAMS, rate))
        if not own:
            rates.update(STATUS_STREAMS)
        return rates


class Px4Profile(AutopilotProfile):
    name = "px4"
    mav_autopilot = mavlink2.MAV_AUTOPILOT_PX4
    hover_thrust_param = "MPC_THR_HOVER"
    setpoint_timeout_param = "COM_OF_LOSS_T"
    offboard_before_arm = False
    prestream_s = 0.5
    streams_itself = True
    fault_mode = None
    params_bytewise = True
    flight_params = ("COM_OF_LOSS_T",)
    # its TIMESYNC requests (10 Hz in the onboard and normal stream sets, mavlink_main.cpp)
    own_streams = {**AutopilotProfile.own_streams, mavlink2.MAVLINK_MSG_ID_TIMESYNC: 10.0}
    mavsdk_modes = {**AutopilotProfile.mavsdk_modes, "OFFBOARD": Mode.OFFBOARD}

    _MODES: ClassVar[dict[Mode, px4.FlightMode]] = {
        Mode.OFFBOARD: px4.FlightMode.OFFBOARD,
        Mode.HOLD: px4.FlightMode.HOLD,
        Mode.LAND: px4.FlightMode.LAND,
        Mode.RETURN: px4.FlightMode.RTL,
    }
    _ROLES: ClassVar[dict[px4.FlightMode, Mode]] = {v: k for k, v in _MODES.items()}

    def mode_of_heartbeat(self, custom_mode: int) -> Mode:
        return self._ROLES.get(px4.decode_custom_mode(custom_mode), Mode.OTHER)

    def mode_name(self, custom_mode: int) -> str:
        mode = px4.decode_custom_mode(custom_mode)
        return mode.name if mode is not None else f"custom_mode {custom_mode:#x}"

    def set_mode_command(self, mode: Mode) -> tuple[int, tuple[float, ...]]:
        if mode not in self._MODES:
            raise ValueError(f"no PX4 mode for {mode}")
        target = self._MODES[mode]
        base = float(px4.base_mode(False))
        return (
            mavlink2.MAV_CMD_DO_SET_MODE,
            (base, float(target.main), float(target.sub)) + _ZERO4,
        )


class ArduCopterProfile(AutopilotProfile):
    name = "ardupilot"
    mav_autopilot = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    hover_thrust_param = "MOT_THST_HOVER"
    setpoint_timeout_param = "GUID_TIMEOUT"
    offboard_before_arm = True
    prestream_s = 0.0
    streams_itself = False
    fault_mode = Mode.HOLD
    params_bytewise = False
    takes_off_itself = True
    flight_params = (
        "GUID_TIMEOUT",
        "GUID_OPTIONS",
        "WPNAV_SPEED_UP",
        "WPNAV_SPEED_DN",
        "WPNAV_ACCEL_Z",
    )
    # a TIMESYNC request every 10 s (GCS_MAVLINK's timesync, before anything is asked for)
    own_streams = {**AutopilotProfile.own_streams, mavlink2.MAVLINK_MSG_ID_TIMESYNC: 0.1}
    # MAVSDK names ArduCopter's GUIDED "GUIDED" (newer) or "OFFBOARD" (older releases)
    mavsdk_modes = {
        **AutopilotProfile.mavsdk_modes,
        "GUIDED": Mode.OFFBOARD,
        "OFFBOARD": Mode.OFFBOARD,
    }

    _MODES: ClassVar[dict[Mode, CopterMode]] = {
        Mode.OFFBOARD: CopterMode.GUIDED,
        Mode.HOLD: CopterMode.LOITER,
        Mode.LAND: CopterMode.LAND,
        Mode.RETURN: CopterMode.RTL,
    }
    _ROLES: ClassVar[dict[int, Mode]] = {int(v): k for k, v in _MODES.items()}

    def mode_of_heartbeat(self, custom_mode: int) -> Mode:
        return self._ROLES.get(int(custom_mode), Mode.OTHER)

    def mode_name(self, custom_mode: int) -> str:
        mode = decode_custom_mode(int(custom_mode))
        return f"custom_mode {custom_mode}" if mode is None else mode.name

    def set_mode_command(self, mode: Mode) -> tuple[int, tuple[float, ...]]:
        if mode not in self._MODES:
            raise ValueError(f"no ArduCopter mode for {mode}")
        base = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        return (mavlink2.MAV_CMD_DO_SET_MODE, (base, float(self._MODES[mode]), 0.0) + _ZERO4)

    def guided_thrust(self, params: dict[str, float], want_thrust: bool) -> GuidedThrust:
        options = int(params.get("GUID_OPTIONS", 0.0))
        if options & GUID_OPTION_THRUST_AS_THRUST:
            return GuidedThrust("boosted")
        # WPNAV_SPEED_UP / _DN are in cm/s, WPNAV_ACCEL_Z in cm/s^2
        return GuidedThrust(
            "climb_rate",
            speed_up_m_s=params.get("WPNAV_SPEED_UP", 250.0) / 100.0,
            speed_down_m_s=params.get("WPNAV_SPEED_DN", 150.0) / 100.0,
            accel_z_m_s2=params.get("WPNAV_ACCEL_Z", 100.0) / 100.0,
        )


_ZERO4 = (0.0, 0.0, 0.0, 0.0)
PX4 = Px4Profile()
ARDUPILOT = ArduCopterProfile()
PROFILES: dict[str, AutopilotProfile] = {p.name: p for p in (PX4, ARDUPILOT)}
AUTOPILOT_CHOICES = ("auto", *PROFILES)


def select_profile(vehicle: VehicleIdentity, wanted: str = "auto") -> AutopilotProfile:
    """The profile for ``vehicle``; ``wanted`` (auto | px4 | ardupilot) must agree with what
    the HEARTBEAT says. Raises :class:`ProfileError` for anything else."""
    if wanted != "auto":
        profile = PROFILES[wanted]
        if not profile.accepts(vehicle):
            raise ProfileError(
                f"autopilot.name is {wanted!r} but the vehicle reports {vehicle.describe()}; "
                "refusing to fly it"
            )
        return profile
    for profile in PROFILES.values():
        if profile.accepts(vehicle):
            return profile
    known = ", ".join(f"{p.name} (MAV_AUTOPILOT {p.mav_autopilot})" for p in PROFILES.values())
    raise ProfileError(
        f"no profile for {vehicle.describe()}: the companion flies multirotors under {known}; "
        "refusing to arm"
    )
