"""ArduPilot Copter's flight modes and magic numbers on the wire.

ArduCopter puts its mode number, flat, in HEARTBEAT.custom_mode (ArduCopter/mode.h,
``Mode::Number``) with HEARTBEAT.autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA. A mode is set
with MAV_CMD_DO_SET_MODE (param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = the
number) or with the SET_MODE message; a mode it cannot enter is answered FAILED.
"""

from __future__ import annotations

from enum import IntEnum

from dmrac.protocols.mavlink import mavlink2

MAV_AUTOPILOT = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
#: COMPONENT_ARM_DISARM param2: 2989 arms without the checks, 21196 also disarms in flight
FORCE_ARM = 2989
FORCE_ARM_DISARM = 21196
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust (0..1), not a climb rate
GUID_OPTION_THRUST_AS_THRUST = 1 << 3


class CopterMode(IntEnum):
    """ArduCopter's mode numbers (Mode::Number); the names are those STATUSTEXT uses."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


def decode_custom_mode(custom_mode: int) -> CopterMode | None:
    """The mode a HEARTBEAT's custom_mode names, or None if ArduCopter has no such mode."""
    try:
        return CopterMode(int(custom_mode))
    except ValueError:
        return None


def set_mode_params(mode: CopterMode) -> tuple[float, ...]:
    """The seven MAV_CMD_DO_SET_MODE parameters that request ``mode``."""
    flag = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    return (flag, float(int(mode)), 0.0, 0.0, 0.0, 0.0, 0.0)


def base_mode(armed: bool, position_control: bool) -> int:
    """HEARTBEAT.base_mode as ArduCopter fills it (GCS_MAVLINK_Copter::base_mode)."""
    flags = (
        mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        | mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    )
    if position_control:
        flags |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return flags
