"""A user's pymavlink flights against a PX4 autopilot; they know nothing of dmrac.

- ``takeoff_hover_land``: wait until the autopilot can arm (SYS_STATUS's pre-arm bit; PX4
  needs a few seconds after boot), NAV_TAKEOFF to an altitude, hover, NAV_LAND, wait for
  disarm.
- ``offboard_hover``: climb and hover in OFFBOARD, one position setpoint per
  LOCAL_POSITION_NED. Its failsafe policy: if the autopilot leaves OFFBOARD on its own
  (its offboard-loss failsafe after a lost link, a pilot taking over), stop commanding,
  land, and never ask for OFFBOARD again.

Both wait by reading the autopilot's messages and count time in the autopilot's clock
(``time_boot_ms``), never with ``time.sleep``: so they run the same against real time, a
faster clock, or a lockstep plant.

    python pymavlink_flights.py udpin:0.0.0.0:14540     # PX4 SITL, or `dmrac sitl`
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

from pymavlink import mavutil

mav = mavutil.mavlink
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
POSITION_ONLY = 0b0000_1101_1111_1000  # SET_POSITION_TARGET_LOCAL_NED: x, y, z and yaw used
REACHED_M = 0.2
#: PX4 enters OFFBOARD once a setpoint younger than COM_OF_LOSS_T has arrived; a short stream
#: first is margin against a lost datagram
STREAM_BEFORE_OFFBOARD_S = 0.3
PREARM_OK = mav.MAV_SYS_STATUS_PREARM_CHECK
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_AUTO, PX4_SUB_LAND = 4, 6
WALL_TIMEOUT_S = 60.0  # give up when the autopilot stops talking for this long


class FlightError(RuntimeError):
    pass


@dataclass
class Flight:
    """What happened, in the autopilot's time (seconds since its boot)."""

    hover_start_s: float = math.nan
    hover_end_s: float = math.nan
    failsafe_at_s: float | None = None  # when the autopilot was seen leaving OFFBOARD
    landed_at_s: float = math.nan
    origin_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # where it took off (local)


class Autopilot:
    """A pymavlink connection with the little state these flights need."""

    def __init__(self, conn):
        self.conn = conn
        self.time_s = 0.0  # the autopilot's clock, from the last time_boot_ms seen
        self.mode = ""
        self.armed = False
        self.ready = False  # the autopilot's arming checks pass (SYS_STATUS)
        self.position_ned_m: tuple[float, float, float] | None = None
        self.ground_down_m = 0.0  # local z where the vehicle took off (not 0 on PX4)

    def read(self, kind: str | None = None):
        """The next message (of ``kind``), keeping time, mode, arming and position."""
        while True:
            msg = self.conn.recv_match(blocking=True, timeout=WALL_TIMEOUT_S)
            if msg is None:
                raise FlightError(f"no message from the autopilot for {WALL_TIMEOUT_S:g} s")
            t = msg.get_type()
            if hasattr(msg, "time_boot_ms"):
                self.time_s = msg.time_boot_ms / 1000.0
            if t == "HEARTBEAT" and msg.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1:
                self.mode = mavutil.mode_string_v10(msg)
                self.armed = bool(msg.base_mode & ARMED)
            elif t == "LOCAL_POSITION_NED":
                self.position_ned_m = (msg.x, msg.y, msg.z)
            elif t == "SYS_STATUS":
                self.ready = bool(msg.onboard_control_sensors_health & PREARM_OK)
            if kind is None or t == kind:
                return msg

    def until(self, condition, what: str, within_s: float):
        """Read until ``condition()`` holds, within ``within_s`` of the autopilot's time."""
        start = self.time_s
        while not condition():
            self.read()
            if self.time_s - start > within_s:
                raise FlightError(f"{what}: not within {within_s:g} s")

    def command(self, command: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        conn = self.conn
        conn.mav.command_long_send(conn.target_system, conn.target_component, command, 0, *p)
        ack = None
        deadline = time.monotonic() + WALL_TIMEOUT_S
        while ack is None or ack.command != command:
            ack = self.read("COMMAND_ACK")
            if time.monotonic() > deadline:
                raise FlightError(f"no COMMAND_ACK for command {command}")
        return ack.result

    def set_param(self, name: str, value: float) -> None:
        conn = self.conn
        conn.mav.param_set_send(
            conn.target_system, conn.target_component, name.encode(), value,
            mav.MAV_PARAM_TYPE_REAL32,
        )  # fmt: skip
        while self.read("PARAM_VALUE").param_id != name:
            pass

    def setpoint(self, north: float, east: float, down: float, yaw_rad: float = 0.0) -> None:
        conn = self.conn
        conn.mav.set_position_target_local_ned_send(
            int(self.time_s * 1000), conn.target_system, conn.target_component,
            mav.MAV_FRAME_LOCAL_NED, POSITION_ONLY, north, east, down,
            0, 0, 0, 0, 0, 0, yaw_rad, 0,
        )  # fmt: skip

    def wait_ready(self) -> None:
        """Until the autopilot can arm and has a position; remembers the ground height."""
        self.until(lambda: self.ready and self.position_ned_m is not None, "ready to arm", 30.0)
        self.ground_down_m = self.position_ned_m[2]

    @property
    def altitude_m(self) -> float:
        """Height above the take-off point [m]."""
        if self.position_ned_m is None:
            return -math.inf
        return self.ground_down_m - self.position_ned_m[2]

    def near(self, target, within_m: float = REACHED_M) -> bool:
        return self.position_ned_m is not None and math.dist(self.position_ned_m, target) < within_m

    def land_and_wait(self, flight: Flight) -> None:
        self.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        self.until(lambda: not self.armed, "disarmed after landing", 60.0)
        flight.landed_at_s = self.time_s


def connect(url: str):
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    conn.wait_heartbeat(timeout=WALL_TIMEOUT_S)
    return conn


def takeoff_hover_land(conn, altitude_m: float = 2.5, hover_s: float = 5.0) -> Flight:
    """Take off to ``altitude_m``, hover ``hover_s``, land; the times are in ``Flight``."""
    ap, flight = Autopilot(conn), Flight()
    ap.set_param("MIS_TAKEOFF_ALT", altitude_m)
    ap.wait_ready()
    flight.origin_ned_m = ap.position_ned_m
    if ap.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mav.MAV_RESULT_ACCEPTED:
        raise FlightError("arming refused")
    ap.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    ap.until(lambda: ap.altitude_m > altitude_m - REACHED_M, "take-off altitude", 30.0)
    ap.until(lambda: ap.mode == "LOITER", "hold after take-off", 10.0)  # PX4 says LOITER
    flight.hover_start_s = ap.time_s
    ap.until(lambda: ap.time_s - flight.hover_start_s >= hover_s, "hover", hover_s + 1.0)
    flight.hover_end_s = ap.time_s
    ap.land_and_wait(flight)
    return flight


def offboard_hover(conn, altitude_m: float = 3.0, hover_s: float = 15.0) -> Flight:
    """Climb to ``altitude_m`` and hover in OFFBOARD for ``hover_s``, then land; or, if
    the autopilot leaves OFFBOARD on its own, stop commanding and land at once."""
    ap, flight = Autopilot(conn), Flight()
    ap.wait_ready()
    north, east, down = flight.origin_ned_m = ap.position_ned_m
    target = (north, east, down - altitude_m)
    stream_start = ap.time_s
    while ap.time_s - stream_start < STREAM_BEFORE_OFFBOARD_S:
        ap.setpoint(*target)
        ap.read("LOCAL_POSITION_NED")
    ap.setpoint(*target)
    ap.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD)
    ap.setpoint(*target)
    if ap.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mav.MAV_RESULT_ACCEPTED:
        raise FlightError("arming in OFFBOARD refused")
    in_offboard = False
    while flight.failsafe_at_s is None:
        ap.read("LOCAL_POSITION_NED")
        if ap.mode == "OFFBOARD":
            in_offboard = True
        elif in_offboard:  # the autopilot took over: do not fight it
            flight.failsafe_at_s = ap.time_s
            break
        if math.isnan(flight.hover_start_s) and ap.near(target):
            flight.hover_start_s = ap.time_s
        if ap.time_s - flight.hover_start_s >= hover_s:
            flight.hover_end_s = ap.time_s
            break
        ap.setpoint(*target)
    ap.land_and_wait(flight)
    return flight


if __name__ == "__main__":
    link = connect(sys.argv[1] if len(sys.argv) > 1 else "udpin:0.0.0.0:14540")
    print(takeoff_hover_land(link))
