"""The autopilots the plant can play, and how each answers the telemetry services.

``make(name, ...)`` builds the personality (:mod:`.px4_commander` or :mod:`.ardupilot_copter`)
and its :class:`Profile`: the starting stream rates, AUTOPILOT_VERSION's capabilities and
version, and the answers to stream requests that differ between PX4's MAVLink module
(mavlink_receiver.cpp) and ArduPilot's GCS_MAVLink (GCS_Common.cpp).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from dmrac.plant_sitl.ardupilot_copter import NOT_AVAILABLE, TIMESYNC_PERIOD_S, CopterModes
from dmrac.plant_sitl.autopilot import DENIED, FAILED
from dmrac.plant_sitl.px4_commander import Px4Commander
from dmrac.protocols.mavlink import mavlink2

NAMES = ("px4", "ardupilot")
CLASSES = {"px4": Px4Commander, "ardupilot": CopterModes}

# PX4 v1.14.0 release: major.minor.patch.type (0xff = official release)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 0xFF
PX4_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
# ArduCopter 4.7.0-dev: FIRMWARE_VERSION_TYPE_DEV = 0
ARDUPILOT_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0
ARDUPILOT_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


@dataclass(frozen=True)
class Profile:
    """How one autopilot's MAVLink module answers the telemetry services."""

    starting_rates_hz: dict[str, float]
    capabilities: int
    flight_sw_version: int
    not_available: tuple[str, ...]  # messages the autopilot has no stream for
    unknown_request: int  # REQUEST_MESSAGE / GET_MESSAGE_INTERVAL of a message it lacks
    check_interval: Callable[[int, tuple[float, ...]], int | None]  # refusal before use
    unknown_interval: Callable[[int], int]  # SET_MESSAGE_INTERVAL of a message it lacks
    default_rate_hz: Callable[[int, str], float]  # interval 0: (link index, name) -> Hz

    def default_interval_us(self, stream, link) -> int:
        rate = self.default_rate_hz(link.index, stream.name)
        return round(1e6 / rate) if rate > 0 else 0


def _px4_check_interval(msg_id: int, p: tuple[float, ...]) -> int | None:
    """MavlinkReceiver::set_message_interval: no HEARTBEAT; params 3, 4 and 7 must be 0."""
    if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
        return FAILED
    if any(v == v and round(v) != 0 for v in (p[2], p[3], p[6])):  # v == v: not NaN
        return FAILED
    return None


def _ardupilot_check_interval(msg_id: int, p: tuple[float, ...]) -> int | None:
    """GCS_MAVLINK::handle_command_set_message_interval: param3 0, only -1 stops."""
    if p[2] != 0.0 or p[1] < -1:
        return DENIED
    return None


def make(name: str, sim, config, origin, battery, stats, notify, local_offset_ned, links):
    """(personality, profile) for the autopilot ``name`` (one of NAMES)."""
    args = (sim, config, origin, battery, stats, notify, local_offset_ned, links)
    if name == "px4":
        rates = config.telemetry.rates_hz()
        return Px4Commander(*args), Profile(
            starting_rates_hz=rates,
            capabilities=PX4_CAPABILITIES,
            flight_sw_version=PX4_VERSION,
            not_available=(),
            unknown_request=DENIED,
            check_interval=_px4_check_interval,
            unknown_interval=lambda msg_id: FAILED,
            default_rate_hz=lambda link_index, msg: rates.get(msg, 0.0),
        )
    if name == "ardupilot":
        copter = CopterModes(*args)

        def unknown_interval(msg_id: int) -> int:
            notify(f"No ap_message for mavlink id ({msg_id})", mavlink2.MAV_SEVERITY_INFO)
            return DENIED

        return copter, Profile(
            starting_rates_hz={"HEARTBEAT": 1.0, "TIMESYNC": 1.0 / TIMESYNC_PERIOD_S},
            capabilities=ARDUPILOT_CAPABILITIES,
            flight_sw_version=ARDUPILOT_VERSION,
            not_available=NOT_AVAILABLE,
            unknown_request=FAILED,
            check_interval=_ardupilot_check_interval,
            unknown_interval=unknown_interval,
            default_rate_hz=copter.default_rate_hz,
        )
    raise ValueError(f"unknown autopilot {name!r}: expected one of {', '.join(NAMES)}")
