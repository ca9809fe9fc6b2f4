"""What the link backends deliver, in SI and the autopilot's own time base.

Each backend turns its wire format (pymavlink messages, MAVSDK telemetry objects) into
these, so the session, the estimator and the controllers never see MAVLink. ``t_s`` is
the autopilot's boot time of the sample (``time_boot_ms`` / ``time_usec``), never the
companion's wall clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImuSample:
    """HIGHRES_IMU: body-frame (FRD) gyro [rad/s] and specific force [m/s^2]."""

    t_s: float
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray


@dataclass(frozen=True)
class AttitudeSample:
    """ATTITUDE_QUATERNION: body-to-NED attitude and FRD body rates. This is the *frame*:
    the control step runs on it; ``time_boot_ms`` stamps the setpoint that answers it."""

    t_s: float
    time_boot_ms: int
    q_wxyz: np.ndarray
    rates_rad_s: np.ndarray


@dataclass(frozen=True)
class PositionSample:
    """LOCAL_POSITION_NED: position [m] and velocity [m/s] in local NED."""

    t_s: float
    position_m: np.ndarray
    velocity_m_s: np.ndarray


@dataclass(frozen=True)
class Heartbeat:
    """The autopilot's HEARTBEAT: mode and armed flag. The mode is the raw custom_mode
    (pymavlink) or, where a backend only reports names (MAVSDK), None with ``flight_mode``
    the backend's name for it."""

    custom_mode: int | None
    armed: bool
    flight_mode: str | None = None


@dataclass(frozen=True)
class CommandAck:
    command: int
    result: int


@dataclass(frozen=True)
class LandedState:
    """EXTENDED_SYS_STATE.landed_state: True on the ground."""

    on_ground: bool


@dataclass(frozen=True)
class StatusText:
    text: str


@dataclass(frozen=True)
class SysStatus:
    """SYS_STATUS: whether the autopilot's arming checks pass (its PREARM_CHECK health bit;
    PX4 sets only the health bit, ArduPilot also the present bit), and its sensor bitmasks
    (MAV_SYS_STATUS_SENSOR; 0 where a backend does not report them)."""

    prearm_ok: bool
    sensors_present: int = 0
    sensors_health: int = 0


@dataclass(frozen=True)
class HomePosition:
    """HOME_POSITION: home in the local NED frame [m] (the autopilot has a position fix and
    an origin)."""

    position_m: np.ndarray


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float


@dataclass(frozen=True)
class AutopilotVersion:
    """AUTOPILOT_VERSION: ``flight_sw_version`` packs major << 24 | minor << 16 | patch << 8
    | FIRMWARE_VERSION_TYPE; ``capabilities`` is MAV_PROTOCOL_CAPABILITY bits."""

    flight_sw_version: int
    capabilities: int
    uid: int


@dataclass(frozen=True)
class TimesyncReply:
    """TIMESYNC answering the companion's request: ``ts1_ns`` is the request's own stamp
    echoed, ``tc1_ns`` the autopilot's clock when it answered."""

    ts1_ns: int
    tc1_ns: int


@dataclass(frozen=True)
class GpsFix:
    """GPS_RAW_INT: fix type (GPS_FIX_TYPE, 3 = 3D) and satellites visible (255: unknown)."""

    fix_type: int
    satellites: int


Event = (
    ImuSample
    | AttitudeSample
    | PositionSample
    | Heartbeat
    | CommandAck
    | LandedState
    | StatusText
    | ParamValue
    | SysStatus
    | HomePosition
    | AutopilotVersion
    | TimesyncReply
    | GpsFix
)
