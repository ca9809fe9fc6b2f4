"""Telemetry streams and the message-request services, per link as both autopilots do.

Each stream has an interval in integer microseconds of simulated time, per link; after
every physics step the due ones are built from the vehicle's state through the seeded
sensor models and sent to every peer, one datagram per step (as PX4 fills one UDP buffer
per loop), each stamped with the simulated time of that step. The lockstep frame
(ATTITUDE_QUATERNION) goes last among the messages due at one step, so that a client
acking it has everything for that instant.

Starting rates are the personality's: PX4's onboard link (the ``telemetry`` config
section), ArduPilot's nothing but HEARTBEAT and a TIMESYNC request every 10 s.

Services: SET_MESSAGE_INTERVAL (-1 disables, 0 restores the starting rate) and
GET_MESSAGE_INTERVAL for any message this module builds that the autopilot has;
REQUEST_MESSAGE for those and for AUTOPILOT_VERSION; REQUEST_AUTOPILOT_CAPABILITIES;
TIMESYNC replies in simulated time. Local positions are in the estimator's local frame
(true + the personality's offset). Ground truth (SIM_STATE) is only sent when its rate
is set.
"""

from __future__ import annotations

import math

from dmrac.plant_sitl.autopilot import ACCEPTED, DENIED, FAILED, Personality
from dmrac.plant_sitl.battery import CAPACITY_MAH, CELLS
from dmrac.plant_sitl.commands import Request
from dmrac.plant_sitl.endpoint import Endpoints
from dmrac.protocols import lockstep
from dmrac.protocols.geo import Home
from dmrac.protocols.mavlink import mavlink2
from dmrac.rotations import quaternion_to_euler

FRAME = lockstep.FRAME_MESSAGE
VEHICLE_UID = 0x444D524143_0001  # "DMRAC" + 1: stable, so clients recognise the vehicle
PREARM = mavlink2.MAV_SYS_STATUS_PREARM_CHECK

# SYS_STATUS: every simulated sensor and controller is present, enabled and healthy; the
# pre-arm bit is healthy once the autopilot's arming checks pass
_SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink2.MAV_SYS_STATUS_AHRS
    | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
    | PREARM
)
_NO_CELL = 65535  # BATTERY_STATUS.voltages entry for an absent cell
_HIGHRES_ALL_FIELDS = 0x1FFF


class _Stream:
    """One message stream, with its interval and phase per link.

    Rates are per link as in PX4 (one MAVLink instance per link): a companion that stops a
    stream on the offboard link leaves the ground station's link as it was.
    """

    __slots__ = ("name", "msg_id", "default_us", "interval_us", "next_us", "build")

    def __init__(self, name: str, msg_id: int, rate_hz: float, build, links):
        self.name = name
        self.msg_id = msg_id
        self.default_us = _interval_us(rate_hz)
        self.interval_us = {link: self.default_us for link in links}
        self.next_us = {link: 0 for link in links}
        self.build = build


def _interval_us(rate_hz: float) -> int:
    return round(1e6 / rate_hz) if rate_hz > 0 else 0


class Telemetry:
    def __init__(
        self,
        sim,
        sensors,
        autopilot: Personality,
        out: Endpoints,
        origin: Home,
        lockstep_frames: bool,
        profile,
    ):
        """``profile``: the personality's starting rates and answers
        (:class:`dmrac.plant_sitl.personalities.Profile`)."""
        self._sim = sim
        self._sensors = sensors
        self._ap = autopilot
        self._out = out
        self._mav = out.mav
        self._origin = origin
        self._lockstep = lockstep_frames
        self._profile = profile
        builders = {
            "HEARTBEAT": self._heartbeat,
            "TIMESYNC": self._timesync_request,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "HOME_POSITION": self._home_position,
            "GPS_GLOBAL_ORIGIN": self._gps_global_origin,
            "BATTERY_STATUS": self._battery_status,
            "GLOBAL_POSITION_INT": self._global_position_int,
            "GPS_RAW_INT": self._gps_raw_int,
            "LOCAL_POSITION_NED": self._local_position_ned,
            "ALTITUDE": self._altitude,
            "HIGHRES_IMU": self._highres_imu,
            "ATTITUDE": self._attitude,
            "SIM_STATE": self._sim_state,
            FRAME: self._attitude_quaternion,  # last: the lockstep frame closes a step
        }
        self.streams = [
            _Stream(
                name,
                getattr(mavlink2, f"MAVLINK_MSG_ID_{name}"),
                profile.starting_rates_hz.get(name, 0.0),
                build,
                out.links,
            )
            for name, build in builders.items()
            if name not in profile.not_available
        ]
        self._by_id = {s.msg_id: s for s in self.streams}
        self._by_name = {s.name: s for s in self.streams}
        self._frame = self._by_name[FRAME]
        self._next_us = 0
        self._cache_us = -1
        self._cache: dict[str, object] = {}

    # -- streaming -------------------------------------------------------------------------

    def emit_due(self, t_us: int) -> bool:
        """Send the streams due at ``t_us``; True if the frame was among them."""
        if t_us < self._next_us:
            return False
        frame = False
        next_us = math.inf
        self._out.hold()  # the step's messages go out as one datagram per peer
        try:
            for s in self.streams:
                data = None
                for link, interval in s.interval_us.items():
                    if interval <= 0:
                        continue
                    due = s.next_us[link]
                    if t_us >= due:
                        if data is None:  # packed once, whatever the number of links
                            msg = s.build(t_us)
                            if msg is None:  # nothing to say yet (no home, no origin)
                                s.next_us[link] = due + interval
                                next_us = min(next_us, due + interval)
                                continue
                            data = self._out.pack(msg)
                        tag = t_us // 1000 if s is self._frame else None  # lockstep's ack
                        self._out.queue(data, link, tag)
                        due += interval
                        if due <= t_us:  # a rate change or a late step: re-phase from now
                            due = t_us + interval
                        s.next_us[link] = due
                        frame = frame or s is self._frame
                    next_us = min(next_us, due)
        finally:
            self._out.flush()
        self._next_us = next_us
        return frame

    def resend_frame(self) -> None:
        """Heartbeat and frame again, unchanged (lockstep, before a client's first ack); the
        frame only on links that stream it (ArduPilot: once a client asked for it)."""
        t_us = self._now_us()
        self._out.hold()
        self._out.send(self._heartbeat(t_us))
        frame = None
        for link, interval in self._frame.interval_us.items():
            if interval > 0:
                frame = frame or self._out.pack(self._attitude_quaternion(t_us))
                self._out.queue(frame, link)
        self._out.flush(metered=False)

    # -- what personalities ask for (autopilot.Services) -----------------------------------

    def announce(self, name: str) -> None:
        msg = self._by_name[name].build(self._now_us())
        if msg is not None:
            self._out.send(msg)

    def set_rate_hz(self, link_index: int, names: tuple[str, ...], rate_hz: float) -> None:
        link = self._out.links[link_index]
        for name in names:
            stream = self._by_name.get(name)
            if stream is not None:
                self._set_interval(stream, link, _interval_us(rate_hz))

    def _now_us(self) -> int:
        return round(self._sim.time_s * 1e6)

    def _at(self, t_us: int, key: str, compute):
        """One sample per quantity per instant: messages of one step agree with each other."""
        if t_us != self._cache_us:
            self._cache.clear()
            self._cache_us = t_us
        value = self._cache.get(key)
        if value is None:
            value = self._cache[key] = compute()
        return value

    def _state(self, t_us: int):
        return self._at(t_us, "state", lambda: self._sim.state)

    def _att(self, t_us: int):
        return self._at(t_us, "att", lambda: self._sensors.attitude(self._state(t_us)))

    def _pos(self, t_us: int):
        return self._at(t_us, "pos", lambda: self._sensors.local_position(self._state(t_us)))

    def _imu(self, t_us: int):
        return self._at(t_us, "imu", lambda: self._sensors.imu(self._state(t_us)))

    def _euler(self, t_us: int) -> tuple[float, float, float]:
        """Roll, pitch, yaw of the measured attitude (ATTITUDE agrees with the quaternion)."""
        return self._at(t_us, "euler", lambda: quaternion_to_euler(self._att(t_us)[0]))

    # -- message builders ------------------------------------------------------------------

    def _heartbeat(self, t_us: int):
        base, custom, state = self._ap.heartbeat_fields()
        return self._mav.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR, self._ap.mav_autopilot, base, custom, state, 3
        )

    def _timesync_request(self, t_us: int):
        """A TIMESYNC request (tc1 = 0, ts1 = our clock): PX4 sends them at 10 Hz on its
        onboard link, ArduPilot every 10 s."""
        return self._mav.timesync_encode(0, t_us * 1000 + 1)  # never a lockstep tick's value

    def _attitude_quaternion(self, t_us: int):
        q, w = self._att(t_us)
        return self._mav.attitude_quaternion_encode(
            t_us // 1000, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]
        )

    def _attitude(self, t_us: int):
        _, w = self._att(t_us)
        roll, pitch, yaw = self._euler(t_us)
        return self._mav.attitude_encode(t_us // 1000, roll, pitch, yaw, w[0], w[1], w[2])

    def _local(self, t_us: int):
        """Position in the estimator's local frame (true + offset) and velocity."""
        p, v = self._pos(t_us)
        return p + self._ap.local_offset_ned, v

    def _local_position_ned(self, t_us: int):
        if self._ap.local_needs_origin and not self._ap.origin_valid:
            return None
        p, v = self._local(t_us)
        return self._mav.local_position_ned_encode(t_us // 1000, p[0], p[1], p[2], v[0], v[1], v[2])

    def _global_position_int(self, t_us: int):
        p, v = self._pos(t_us)
        lat, lon, alt = self._origin.to_global(p[0], p[1], p[2])
        relative = self._ap.home_ned[2] - p[2]
        _, _, yaw = self._euler(t_us)
        return self._mav.global_position_int_encode(
            t_us // 1000,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            round(relative * 1000.0),
            round(v[0] * 100.0),
            round(v[1] * 100.0),
            round(v[2] * 100.0),
            round(math.degrees(yaw) * 100.0) % 36000,
        )

    def _gps_raw_int(self, t_us: int):
        """A healthy 3D fix (PX4 SITL's simulated GPS: ~10 satellites, HDOP 0.8)."""
        p, v = self._pos(t_us)
        lat, lon, alt = self._origin.to_global(p[0], p[1], p[2])
        ground_speed = math.hypot(v[0], v[1])
        course = math.degrees(math.atan2(v[1], v[0])) % 360.0
        return self._mav.gps_raw_int_encode(
            t_us,
            mavlink2.GPS_FIX_TYPE_3D_FIX,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            80,  # HDOP x 100
            120,  # VDOP x 100
            round(ground_speed * 100.0),
            round(course * 100.0) % 36000,
            10,
            round(alt * 1000.0),  # ellipsoid altitude: geoid separation not modelled
            500,  # horizontal accuracy, mm
            800,  # vertical accuracy, mm
            100,  # speed accuracy, mm/s
            0,
            0,  # no GPS yaw
        )

    def _altitude(self, t_us: int):
        p, _ = self._pos(t_us)
        amsl = self._origin.alt_m - float(p[2])
        local = -float(p[2] + self._ap.local_offset_ned[2])
        return self._mav.altitude_encode(
            t_us,
            amsl,
            amsl,
            local,
            float(self._ap.home_ned[2] - p[2]),
            math.nan,  # no terrain database
            math.nan,  # no distance sensor
        )

    def _highres_imu(self, t_us: int):
        acc, gyro, mag, pressure_hpa, pressure_alt_m, temp_c = self._imu(t_us)
        return self._mav.highres_imu_encode(
            t_us,
            *acc,
            *gyro,
            *mag,
            pressure_hpa,
            0.0,
            pressure_alt_m,
            temp_c,
            _HIGHRES_ALL_FIELDS,
            0,
        )

    def _sys_status(self, t_us: int):
        bat = self._ap.battery
        health = _SENSORS if self._ap.prearm_ok() else _SENSORS & ~PREARM
        return self._mav.sys_status_encode(
            _SENSORS,
            _SENSORS,
            health,
            250,  # load, 0.1 %
            round(bat.voltage_v * 1000.0),
            round(bat.current_a * 100.0),
            round(bat.remaining * 100.0),
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _extended_sys_state(self, t_us: int):
        return self._mav.extended_sys_state_encode(
            mavlink2.MAV_VTOL_STATE_UNDEFINED, self._ap.landed_state
        )

    def _home_position(self, t_us: int):
        if not self._ap.home_valid:
            return None
        lat, lon, alt = self._ap.home_global()
        x, y, z = (float(v) for v in self._ap.home_local())
        return self._mav.home_position_encode(
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            x,
            y,
            z,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            t_us,
        )

    def _gps_global_origin(self, t_us: int):
        """The EKF origin: the local frame's (0, 0, 0), which sits the offset below the
        configured origin (so that AMSL = origin altitude - local z, as in the EKF)."""
        if not self._ap.origin_valid:
            return None
        lat, lon, alt = self._origin.to_global(*(-self._ap.local_offset_ned))
        return self._mav.gps_global_origin_encode(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0), t_us
        )

    def _battery_status(self, t_us: int):
        bat = self._ap.battery
        cell_mv = round(bat.cell_voltage_v * 1000.0)
        return self._mav.battery_status_encode(
            0,
            mavlink2.MAV_BATTERY_FUNCTION_ALL,
            mavlink2.MAV_BATTERY_TYPE_LIPO,
            32767,  # temperature unknown
            [cell_mv] * CELLS + [_NO_CELL] * (10 - CELLS),
            round(bat.current_a * 100.0),
            round(bat.consumed_mah),
            -1,
            round(bat.remaining * 100.0),
            round((CAPACITY_MAH - bat.consumed_mah) / 1000.0 / max(bat.current_a, 0.1) * 3600.0),
            mavlink2.MAV_BATTERY_CHARGE_STATE_OK,
            [0, 0, 0, 0],
            0,
            0,
        )

    def _sim_state(self, t_us: int):
        s = self._state(t_us)
        q = s.q_wxyz
        roll, pitch, yaw = s.euler_rad
        f = s.specific_force_body_m_s2
        w = s.omega_body_rad_s
        p = s.position_ned_m
        v = s.velocity_ned_m_s
        lat, lon, alt = self._origin.to_global(p[0], p[1], p[2])
        return self._mav.sim_state_encode(
            q[0], q[1], q[2], q[3], roll, pitch, yaw, *f, *w, lat, lon, alt, 0.0, 0.0,
            v[0], v[1], v[2], round(lat * 1e7), round(lon * 1e7),
        )  # fmt: skip

    def _autopilot_version(self):
        return self._mav.autopilot_version_encode(
            self._profile.capabilities,
            self._profile.flight_sw_version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            VEHICLE_UID,
            [0] * 18,
        )

    # -- services (command handlers return a MAV_RESULT) -----------------------------------

    def cmd_request_message(self, p: tuple[float, ...], request: Request) -> int:
        msg_id = int(p[0])
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._out.send(self._autopilot_version(), request.peer)
            return ACCEPTED
        stream = self._by_id.get(msg_id)
        if stream is None:
            return self._profile.unknown_request
        msg = stream.build(self._now_us())
        if msg is None:
            return FAILED
        self._out.send(msg, request.peer)
        return ACCEPTED

    def cmd_autopilot_capabilities(self, p: tuple[float, ...], request: Request) -> int:
        self._out.send(self._autopilot_version(), request.peer)
        return ACCEPTED

    def cmd_set_message_interval(self, p: tuple[float, ...], request: Request) -> int:
        msg_id = int(p[0])
        if not math.isfinite(p[1]):
            return DENIED
        refused = self._profile.check_interval(msg_id, p)
        if refused is not None:
            return refused
        stream = self._by_id.get(msg_id)
        if stream is None:
            return self._profile.unknown_interval(msg_id)
        interval = int(p[1])
        link = request.peer.link
        if interval < 0:
            if stream is self._frame and self._lockstep:
                return DENIED  # the lockstep clock runs on this stream
            self._set_interval(stream, link, 0)
        elif interval == 0:
            self._set_interval(stream, link, self._profile.default_interval_us(stream, link))
        else:
            self._set_interval(stream, link, interval)
        return ACCEPTED

    def _set_interval(self, stream: _Stream, link, interval_us: int) -> None:
        stream.interval_us[link] = interval_us
        if interval_us:
            stream.next_us[link] = self._now_us() + interval_us
            self._next_us = min(self._next_us, stream.next_us[link])

    def cmd_get_message_interval(self, p: tuple[float, ...], request: Request) -> int:
        stream = self._by_id.get(int(p[0]))
        if stream is None:
            if self._profile.unknown_request == FAILED:
                return FAILED  # ArduPilot
            # PX4: MESSAGE_INTERVAL with interval -1 (not sent), acknowledged
            reply = self._mav.message_interval_encode(int(p[0]), -1)
            self._out.send(reply, request.peer)
            return ACCEPTED
        link = request.peer.link
        interval = stream.interval_us[link] if stream.interval_us[link] > 0 else -1
        self._out.send(self._mav.message_interval_encode(stream.msg_id, interval), request.peer)
        return ACCEPTED

    def on_timesync(self, msg, peer) -> None:
        if msg.tc1 == 0:  # a request: answer with our (simulated) clock in ns, never 0
            tc1 = max(self._now_us() * 1000, 1)  # at t = 0 a 0 would read as a request
            self._out.send(self._mav.timesync_encode(tc1, msg.ts1), peer)
