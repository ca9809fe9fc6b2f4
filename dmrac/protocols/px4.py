"""PX4's flight modes on the wire.

PX4 puts its mode in HEARTBEAT.custom_mode as ``main << 16 | sub << 24`` (px4_custom_mode.h)
and flags it with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in base_mode. MAV_CMD_DO_SET_MODE
carries the same numbers: param1 base_mode, param2 main mode, param3 sub mode; PX4's
commander takes AUTO with sub mode 0 as MISSION.
"""

from __future__ import annotations

from enum import Enum, IntEnum

from dmrac.protocols.mavlink import mavlink2


class MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class FlightMode(Enum):
    """Modes by the names MAVSDK's telemetry reports; value = (main, sub)."""

    MANUAL = (MainMode.MANUAL, 0)
    ALTCTL = (MainMode.ALTCTL, 0)
    POSCTL = (MainMode.POSCTL, 0)
    STABILIZED = (MainMode.STABILIZED, 0)
    ACRO = (MainMode.ACRO, 0)
    OFFBOARD = (MainMode.OFFBOARD, 0)
    READY = (MainMode.AUTO, AutoSubMode.READY)
    TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
    HOLD = (MainMode.AUTO, AutoSubMode.LOITER)
    MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
    RTL = (MainMode.AUTO, AutoSubMode.RTL)
    LAND = (MainMode.AUTO, AutoSubMode.LAND)

    @property
    def ui_name(self) -> str:
        """The name PX4's STATUSTEXT uses (mode_util::nav_state_names)."""
        return _UI_NAMES[self]

    @property
    def main(self) -> int:
        return int(self.value[0])

    @property
    def sub(self) -> int:
        return int(self.value[1])


_BY_NUMBERS = {(m.main, m.sub): m for m in FlightMode}
_UI_NAMES = {
    FlightMode.MANUAL: "Manual",
    FlightMode.ALTCTL: "Altitude",
    FlightMode.POSCTL: "Position",
    FlightMode.STABILIZED: "Stabilized",
    FlightMode.ACRO: "Acro",
    FlightMode.OFFBOARD: "Offboard",
    FlightMode.READY: "Ready",
    FlightMode.TAKEOFF: "Takeoff",
    FlightMode.HOLD: "Hold",
    FlightMode.MISSION: "Mission",
    FlightMode.RTL: "Return",
    FlightMode.LAND: "Land",
}


def encode_custom_mode(mode: FlightMode) -> int:
    return (mode.main << 16) | (mode.sub << 24)


def decode_custom_mode(custom_mode: int) -> FlightMode | None:
    """The mode a HEARTBEAT's custom_mode names, or None if PX4 has no such mode."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main != MainMode.AUTO:
        sub = 0
    return _BY_NUMBERS.get((main, sub))


def mode_from_numbers(main: int, sub: int) -> FlightMode | None:
    """The mode DO_SET_MODE's param2/param3 name (AUTO with no sub mode is MISSION in PX4)."""
    if main == MainMode.AUTO and sub == 0:
        return FlightMode.MISSION
    return _BY_NUMBERS.get((main, sub if main == MainMode.AUTO else 0))


def base_mode(armed: bool) -> int:
    flags = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def is_armed(base_mode_flags: int) -> bool:
    return bool(base_mode_flags & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
