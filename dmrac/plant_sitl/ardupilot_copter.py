"""The ArduPilot personality: ArduCopter's modes and its side of MAVLink, as far as this
plant flies (checked against ArduPilot's source: ArduCopter/mode_guided.cpp, mode_land.cpp,
mode_rtl.cpp, GCS_MAVLink_Copter.cpp, AP_Arming_Copter.cpp, motors.cpp,
libraries/GCS_MAVLink).

HEARTBEAT autopilot=3 (ARDUPILOTMEGA), custom_mode the flat mode number. A mode is set by
DO_SET_MODE (param1 CUSTOM_MODE_ENABLED, param2 the number; FAILED if it cannot be
entered) or SET_MODE (no answer). While disarmed every implemented mode can be entered;
while armed a mode that needs a position estimate needs one.

- GUIDED (4): entered, it stops and holds (on the ground: idle). NAV_TAKEOFF (param7 m
  above home) climbs at WPNAV_SPEED_UP and holds. SET_POSITION_TARGET_LOCAL_NED: position,
  position+velocity, velocity or acceleration (each vector used whole or not at all, as
  ArduCopter reads the mask); SET_ATTITUDE_TARGET: attitude or all three body rates, with
  the thrust field a climb-rate request (GUID_OPTIONS bit 3 clear: 0.5 holds altitude, 1.0
  climbs at WPNAV_SPEED_UP, 0.0 descends at WPNAV_SPEED_DN) or a thrust 0..1 (bit 3 set,
  with ArduCopter's angle boost). An attitude, rate, velocity or acceleration setpoint is
  held for GUID_TIMEOUT after the stream stops, then the vehicle levels (or stops) with zero
  climb rate, still in GUIDED; a position target is kept. A setpoint GUIDED cannot use
  makes it stop, as ArduCopter's ``init(true)`` does. On the ground GUIDED only leaves with
  NAV_TAKEOFF or a positive climb rate / thrust in an attitude setpoint.
- GUIDED_NOGPS (20): attitude setpoints only.
- LOITER (5), POSHOLD (16), BRAKE (17), ALT_HOLD (2): hold where entered (the plant has no
  RC: centred sticks). STABILIZE (0), ACRO (1): no RC throttle, so the motors idle.
- LAND (9): descends at LAND_SPEED_HIGH (0: WPNAV_SPEED_DN) above LAND_ALT_LOW, LAND_SPEED
  below, and disarms once landed. RTL (6): climbs to RTL_ALT (at least RTL_CLIMB_MIN, RTL_CONE_SLOPE
  near home), returns at RTL_SPEED (0: WPNAV_SPEED), waits RTL_LOIT_TIME over home and
  lands; LAND and RTL cannot be armed in.

Readiness (ArduCopter SITL: origin 20 s, ready 30-40 s after start): at
``ardupilot.origin_s`` the EKF origin and home are set (GPS_GLOBAL_ORIGIN and HOME_POSITION
go out once, LOCAL_POSITION_NED exists from then on), at ``ardupilot.ready_s`` the EKF uses
GPS and arming is allowed (before: FAILED, "Arm: Need Position Estimate"); the local frame's
origin is where the vehicle stood, so z is 0 at rest. Armed on the ground it disarms after
DISARM_DELAY landed. FS_GCS_ENABLE (1 RTL, 5 Land) acts when no HEARTBEAT from
MAV_GCS_SYSID came for FS_GCS_TIMEOUT while armed. Streams: nothing but HEARTBEAT (and a
TIMESYNC request every 10 s) until asked, per link (MAVn_* stream groups via
REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL); STATUSTEXT goes to every peer.
"""

from __future__ import annotations

import math

import numpy as np

from dmrac.constants import GRAVITY_M_S2
from dmrac.plant_sitl import navigation as nav
from dmrac.plant_sitl.autopilot import (
    ACCEPTED,
    DENIED,
    FAILED,
    UPDATE_PERIOD_S,
    AutopilotCore,
    attitude_target,
    rotate_xy,
)
from dmrac.plant_sitl.config import FS_GCS_LAND, FS_GCS_RTL, ArdupilotConfig
from dmrac.plant_sitl.endpoint import Peer
from dmrac.plant_sitl.parameters import (
    INT8,
    INT16,
    INT32,
    Param,
    ParamTable,
    model_params,
    section_params,
)
from dmrac.protocols import setpoints
from dmrac.protocols.ardupilot import (
    FORCE_ARM,
    FORCE_ARM_DISARM,
    GUID_OPTION_THRUST_AS_THRUST,
    MAV_AUTOPILOT,
    CopterMode,
    base_mode,
)
from dmrac.protocols.mavlink import mavlink2

CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL
WARNING = mavlink2.MAV_SEVERITY_WARNING
INFO = mavlink2.MAV_SEVERITY_INFO
CM = 0.01  # m per cm
# ArduCopter SITL disarmed 2.6 s after touching down in LAND (its land detector and the
# spool-down); the model's landed flag comes 0.3 s after touchdown once the thrust is low
LAND_DETECT_EXTRA_S = 1.0
TIMESYNC_PERIOD_S = 10.0
RTL_ALT_MIN_M = 0.3
MIN_CONE_SLOPE = 0.5  # RTL_MIN_CONE_SLOPE
QUAT_UNIT_TOLERANCE = 1e-3  # Quaternion::is_unit_length
MAX_SANE_VEL_M_S = 1e3  # sane_vel_or_acc_vector
WPNAV_ACCEL_M_S2 = 2.5  # WPNAV_ACCEL 250 cm/s^2: horizontal
POS_Z_ERROR_MAX_M = 0.25  # the climb-rate controller's altitude target stays this close

#: ArduPilot's stream groups (MAVn_*) and the plant's messages in each (GCS_MAVLink
#: Parameters: the rest of each group is not simulated)
STREAM_GROUPS: dict[str, tuple[str, ...]] = {
    "RAW_SENS": (),
    "EXT_STAT": ("SYS_STATUS", "GPS_RAW_INT"),
    "RC_CHAN": (),
    "RAW_CTRL": (),
    "POSITION": ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    "EXTRA1": ("ATTITUDE",),
    "EXTRA2": (),
    "EXTRA3": ("BATTERY_STATUS",),
    "PARAMS": (),
    "ADSB": (),
}
#: REQUEST_DATA_STREAM's MAV_DATA_STREAM ids -> group (0, ALL: every group but PARAMS)
DATA_STREAMS = {1: "RAW_SENS", 2: "EXT_STAT", 3: "RC_CHAN", 4: "RAW_CTRL", 6: "POSITION",
                10: "EXTRA1", 11: "EXTRA2", 12: "EXTRA3"}  # fmt: skip
#: messages ArduCopter has no ap_message for (SET_MESSAGE_INTERVAL is DENIED)
NOT_AVAILABLE = ("ALTITUDE",)

#: the integer parameters' MAVLink types (AP_Int8 / AP_Int16 / AP_Int32)
_TYPES = {"DISARM_DELAY": INT8, "FS_GCS_ENABLE": INT8, "GUID_OPTIONS": INT32,
          "RTL_ALT": INT32, "RTL_LOIT_TIME": INT32}  # fmt: skip

MODE_NAMES = {CopterMode.RTL: "RTL", CopterMode.GUIDED_NOGPS: "GUIDED_NOGPS"}

GPS_MODES = (
    CopterMode.GUIDED,
    CopterMode.LOITER,
    CopterMode.RTL,
    CopterMode.POSHOLD,
    CopterMode.BRAKE,
    CopterMode.LAND,
)
HOLD_MODES = (CopterMode.LOITER, CopterMode.POSHOLD, CopterMode.BRAKE, CopterMode.ALT_HOLD)
IDLE_MODES = (CopterMode.STABILIZE, CopterMode.ACRO)
NOT_ARMABLE = (CopterMode.LAND, CopterMode.RTL, CopterMode.BRAKE)
IMPLEMENTED = (
    *HOLD_MODES,
    *IDLE_MODES,
    CopterMode.GUIDED,
    CopterMode.GUIDED_NOGPS,
    CopterMode.LAND,
    CopterMode.RTL,
)
TAKEOFF_MODES = (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.POSHOLD, CopterMode.ALT_HOLD)

# GUIDED's sub-modes
_HOLD, _TAKEOFF, _POS, _POSVEL, _VEL, _ACCEL, _ANGLE = range(7)
# RTL's states
_CLIMB, _RETURN, _LOITER, _LANDING = range(4)


class CopterModes(AutopilotCore):
    """ArduCopter's side of MAVLink and its mode logic; see the module docstring."""

    name = "ardupilot"
    mav_autopilot = MAV_AUTOPILOT
    statustext_needs_gcs = False  # send_text reaches every link
    local_origin_offset = False  # the EKF origin is set where the vehicle stands
    local_needs_origin = True  # no LOCAL_POSITION_NED before the EKF origin

    def __init__(self, sim, config, origin, battery, stats, notify, local_offset_ned, links=()):
        super().__init__(sim, origin, battery, stats, notify, local_offset_ned)
        self._cfg: ArdupilotConfig = config.ardupilot
        self._streams = {
            f"MAV{i + 1}_{group}": 0.0 for i in range(len(links)) for group in STREAM_GROUPS
        }
        own = section_params(self._cfg, _TYPES, INT16)
        streams = [self._stream_param(name) for name in self._streams]
        sim_params = [n for n in sim.params() if n.startswith("SIM_")]
        model = model_params(sim, sim_params) + model_params(
            sim, ["MPC_THR_HOVER"], {"MPC_THR_HOVER": "MOT_THST_HOVER"}
        )
        self.params = ParamTable(own + streams + model, "cast", stats)
        self._mode = CopterMode.STABILIZE
        self._sub = _HOLD
        self._plan = None  # the target source of hold / takeoff / land / rtl
        self._target = None  # GUIDED's position / velocity target (true frame)
        self._target_s = -math.inf  # when the last GUIDED setpoint came
        self._angle: tuple | None = None  # q or None, rates or None, value, use_thrust
        self._angle_timed_out = False
        self._z_target = math.nan  # the climb-rate controller's altitude target (true z)
        self._vz_int = 0.0
        self._rtl_state = _CLIMB
        self._rtl_loiter_until = math.inf
        self._landed_since_s: float | None = 0.0
        self._land_complete = True  # ArduCopter boots landed
        self._idle_since_s: float | None = None  # armed and landed since (DISARM_DELAY)
        self._gcs_seen_s = -math.inf
        self._gcs_failsafe = False
        self._using_gps = False
        self._climb_cmd = 0.0  # the climb rate the altitude controller follows (shaped)

    def _stream_param(self, name: str) -> Param:
        def set_(value: float) -> float:  # stored; like ArduPilot, in force after a reboot
            if not 0 <= value <= 50:
                raise ValueError(f"{name}: expected 0..50 Hz, got {value}")
            self._streams[name] = float(round(value))
            return self._streams[name]

        return Param(name, INT16, lambda: self._streams[name], set_)

    # -- what telemetry reports ------------------------------------------------------------

    @property
    def mode(self) -> CopterMode:
        return self._mode

    @property
    def ready(self) -> bool:
        return self.time_s >= self._cfg.ready_s

    @property
    def origin_due(self) -> bool:
        return self.time_s >= min(self._cfg.origin_s, self._cfg.ready_s)

    @property
    def landed_state(self) -> int:
        if self._land_complete:
            return mavlink2.MAV_LANDED_STATE_ON_GROUND
        landing = self._mode is CopterMode.LAND or (
            self._mode is CopterMode.RTL and self._rtl_state == _LANDING
        )
        if landing:
            return mavlink2.MAV_LANDED_STATE_LANDING
        if self._mode is CopterMode.GUIDED and self._sub == _TAKEOFF and self._plan is not None:
            if not self._plan.reached(self.position(), self.time_s, math.inf):
                return mavlink2.MAV_LANDED_STATE_TAKEOFF
        return mavlink2.MAV_LANDED_STATE_IN_AIR

    def heartbeat_fields(self) -> tuple[int, int, int]:
        position_control = self.armed and not self._land_complete and self._mode in GPS_MODES
        if self._land_complete:
            state = mavlink2.MAV_STATE_STANDBY
        elif self._gcs_failsafe:
            state = mavlink2.MAV_STATE_CRITICAL
        else:
            state = mavlink2.MAV_STATE_ACTIVE
        return base_mode(self.armed, position_control), int(self._mode), state

    def prearm_ok(self) -> bool:
        """ArduPilot's pre-arm checks (the mode's own check comes at arming)."""
        return self.armed or self.ready

    # -- messages --------------------------------------------------------------------------

    def handles(self) -> tuple[str, ...]:
        return (
            "SET_ATTITUDE_TARGET",
            "SET_POSITION_TARGET_LOCAL_NED",
            "HEARTBEAT",
            "REQUEST_DATA_STREAM",
        )

    def on_message(self, msg, peer: Peer) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.get_srcSystem() == int(self.p("MAV_GCS_SYSID")):
                self._gcs_seen_s = self.time_s
        elif kind == "REQUEST_DATA_STREAM":
            self._request_data_stream(msg, peer)
        else:
            self._setpoint(msg)

    def on_set_mode(self, msg) -> tuple[int, ...]:
        """SET_MODE: GCS_MAVLINK::handle_set_mode sets the mode and answers nothing."""
        flag = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if msg.target_system in (0, 1) and msg.base_mode & flag:
            self.set_mode(msg.custom_mode)
        return ()

    def wants_statustext(self, peer: Peer) -> bool:
        return True

    def _request_data_stream(self, msg, peer: Peer) -> None:
        if msg.target_system not in (0, 1) or msg.start_stop not in (0, 1):
            return
        rate = float(msg.req_message_rate) if msg.start_stop == 1 else 0.0
        if msg.req_stream_id == 0:
            groups = [g for g in STREAM_GROUPS if g != "PARAMS"]
        elif msg.req_stream_id in DATA_STREAMS:
            groups = [DATA_STREAMS[msg.req_stream_id]]
        else:
            return
        link = peer.link.index
        for group in groups:
            self._streams[f"MAV{link + 1}_{group}"] = rate
            if self.services is not None and STREAM_GROUPS[group]:
                self.services.set_rate_hz(link, STREAM_GROUPS[group], rate)

    def default_rate_hz(self, link_index: int, name: str) -> float:
        """SET_MESSAGE_INTERVAL 0: the rate of ``name``'s stream group on that link."""
        for group, names in STREAM_GROUPS.items():
            if name in names:
                return self._streams.get(f"MAV{link_index + 1}_{group}", 0.0)
        return 0.0

    # -- commands --------------------------------------------------------------------------

    def commands(self) -> dict:
        cmd = mavlink2
        return {
            cmd.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            cmd.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            cmd.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            cmd.MAV_CMD_NAV_LAND: lambda p, r: self._mode_result(CopterMode.LAND),
            cmd.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, r: self._mode_result(CopterMode.RTL),
        }

    def check_command_int(self, msg) -> int | None:
        return None

    def _mode_result(self, mode: CopterMode) -> int:
        return ACCEPTED if self.set_mode(int(mode)) else FAILED

    def _cmd_set_mode(self, p: tuple[float, ...], request) -> int:
        if not int(p[0]) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED  # ArduCopter only takes custom modes
        return ACCEPTED if self.set_mode(int(p[1])) else FAILED

    def _cmd_arm_disarm(self, p: tuple[float, ...], request) -> int:
        if p[0] == 1.0:
            if self.armed:
                return ACCEPTED
            checks = p[1] not in (FORCE_ARM, FORCE_ARM_DISARM)
            return ACCEPTED if self.arm(checks) else FAILED
        if p[0] == 0.0:
            if not self.armed:
                return ACCEPTED
            if p[1] != FORCE_ARM_DISARM and not self._land_complete:
                return FAILED  # no disarm via MAVLink while flying
            self.disarm()
            return ACCEPTED
        return mavlink2.MAV_RESULT_UNSUPPORTED

    def _cmd_takeoff(self, p: tuple[float, ...], request) -> int:
        if request.is_int and request.frame != mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            return DENIED
        height_m = float(p[6])
        if not math.isfinite(height_m):
            return DENIED
        here = self.position()
        current_height = self.home_ned[2] - here[2]
        ok = (
            self.armed
            and self._land_complete
            and self._mode in TAKEOFF_MODES
            and height_m > current_height
        )
        if not ok:
            return FAILED
        goal_z = self.home_ned[2] - height_m
        speed = self.p("WPNAV_SPEED_UP") * CM
        self._sub = _TAKEOFF
        self._plan = nav.vertical_leg(
            here, goal_z, speed, self.time_s, self.yaw(), self.p("WPNAV_ACCEL_Z") * CM
        )
        self._land_complete = False
        self._landed_since_s = None
        self._apply()
        return ACCEPTED

    # -- modes and arming ------------------------------------------------------------------

    def set_mode(self, number: int) -> bool:
        try:
            mode = CopterMode(number)
        except ValueError:
            self.notify(f"No such mode {number}", WARNING)
            return False
        if mode is self._mode:
            return True
        name = MODE_NAMES.get(mode, mode.name)
        if mode not in IMPLEMENTED:
            self.notify(f"Mode change to {name} failed: not simulated", WARNING)
            return False
        if self.armed and mode in GPS_MODES and not self.ready:
            self.notify(f"Mode change to {name} failed: requires position", WARNING)
            return False
        self._mode = mode
        self._enter(mode)
        return True

    def arm(self, checks: bool = True) -> bool:
        if checks:
            if not self.ready:
                self.notify("Arm: Need Position Estimate", CRITICAL)
                return False
            if self._mode in NOT_ARMABLE:
                self.notify(
                    f"Arm: {MODE_NAMES.get(self._mode, self._mode.name)} mode not armable", CRITICAL
                )
                return False
        if self._land_complete or self.landed():
            self.set_home_here()  # ArduCopter sets home where it arms
            if self.services is not None:
                self.services.announce("HOME_POSITION")
        self.motors_on()
        self._idle_since_s = None
        self.notify("Arming motors", INFO)
        self._enter(self._mode)
        return True

    def disarm(self) -> None:
        self.motors_off()
        self.notify("Disarming motors", INFO)
        self._gcs_failsafe = False
        self._enter(self._mode)

    def _enter(self, mode: CopterMode) -> None:
        """Mode init: what the mode flies from now."""
        here, yaw, t = self.position(), self.yaw(), self.time_s
        airborne = self.armed and not self._land_complete
        self._plan, self._target, self._angle = None, None, None
        self._sub = _HOLD
        if mode in (CopterMode.GUIDED, *HOLD_MODES) and airborne:
            self._plan = nav.Hold(here, yaw)
        elif mode is CopterMode.GUIDED_NOGPS:
            self._start_angle(None, None, 0.0, False)
        elif mode is CopterMode.LAND:
            self._plan = nav.Descent(here[:2].copy(), yaw, self._land_speed(here))
        elif mode is CopterMode.RTL and airborne:
            self._start_rtl(here, yaw, t)
        self._apply()

    # -- GUIDED setpoints (GCS_MAVLink_Copter.cpp) -----------------------------------------

    def _setpoint(self, msg) -> None:
        kind = msg.get_type()
        if self._mode is not CopterMode.GUIDED and not (
            self._mode is CopterMode.GUIDED_NOGPS and kind == "SET_ATTITUDE_TARGET"
        ):
            self.stats["setpoints_ignored_not_guided"] += 1
            return
        try:
            if kind == "SET_ATTITUDE_TARGET":
                self._attitude_setpoint(setpoints.parse_attitude(msg))
            else:
                frames = (
                    setpoints.FRAME_LOCAL_NED,
                    setpoints.FRAME_LOCAL_OFFSET_NED,
                    setpoints.FRAME_BODY_NED,
                    setpoints.FRAME_BODY_OFFSET_NED,
                )
                self._position_setpoint(setpoints.parse_position(msg, frames))
        except setpoints.SetpointError as exc:
            self.count_rejected(str(exc))
            self._stop()  # ModeGuided::init(true): an input it cannot use makes it stop
            return
        self.stats["setpoints"] += 1
        self._target_s = self.time_s
        self._apply()

    def _stop(self) -> None:
        if self._mode is CopterMode.GUIDED:
            self._enter(CopterMode.GUIDED)

    def _attitude_setpoint(self, sp: setpoints.AttitudeSetpoint) -> None:
        name = "SET_ATTITUDE_TARGET"
        if math.isnan(sp.thrust):
            raise setpoints.SetpointError(f"{name}.type_mask: thrust ignored")
        if sp.q_wxyz is not None and abs(sp.q_norm - 1.0) > QUAT_UNIT_TOLERANCE:
            raise setpoints.SetpointError(f"{name}.q: not a unit quaternion (norm {sp.q_norm:g})")
        rates = np.array(sp.body_rates_rad_s)
        if np.isnan(rates).any() and not np.isnan(rates).all():
            raise setpoints.SetpointError(f"{name}.type_mask: body rates need all three or none")
        rates = None if np.isnan(rates).all() else rates
        thrust_as_thrust = bool(int(self.p("GUID_OPTIONS")) & GUID_OPTION_THRUST_AS_THRUST)
        if thrust_as_thrust:
            value = sp.thrust
        elif sp.thrust == 0.5:
            value = 0.0
        elif sp.thrust > 0.5:
            value = (sp.thrust - 0.5) * 2.0 * self.p("WPNAV_SPEED_UP") * CM
        else:
            value = -(0.5 - sp.thrust) * 2.0 * self.p("WPNAV_SPEED_DN") * CM
        self._start_angle(sp.q_wxyz, rates, value, thrust_as_thrust)

    def _start_angle(self, q, rates, value: float, use_thrust: bool) -> None:
        if self._sub != _ANGLE or (self._angle is not None and self._angle[3] != use_thrust):
            self._z_target = float(self.position()[2])
            self._vz_int = 0.0
        self._sub = _ANGLE
        self._plan = None
        self._angle_timed_out = False
        if self._angle is None:  # the altitude controller starts from the vehicle's climb
            self._climb_cmd = -float(self.sim.state.velocity_ned_m_s[2])
        if q is None and rates is None:  # GUIDED_NOGPS's start: level at the current heading
            yaw = self.yaw()
            q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self._angle = (q, rates, value, use_thrust)

    def _position_setpoint(self, sp: setpoints.PositionSetpoint) -> None:
        mask = sp.type_mask
        pos_ignore = bool(mask & sum(setpoints.POS_IGNORE))
        vel_ignore = bool(mask & sum(setpoints.VEL_IGNORE))
        acc_ignore = bool(mask & sum(setpoints.ACC_IGNORE))
        body = sp.frame in (setpoints.FRAME_BODY_NED, setpoints.FRAME_BODY_OFFSET_NED)
        offset = sp.frame != setpoints.FRAME_LOCAL_NED
        heading = self.yaw()
        nan3 = np.full(3, math.nan)
        pos = nan3 if pos_ignore else np.array(sp.position_m)
        vel = nan3 if vel_ignore else np.array(sp.velocity_m_s)
        acc = nan3 if acc_ignore else np.array(sp.accel_m_s2)
        if not vel_ignore and np.abs(vel).max() > MAX_SANE_VEL_M_S:
            raise setpoints.SetpointError("SET_POSITION_TARGET_LOCAL_NED.vx: not a sane velocity")
        if body:
            pos = pos if pos_ignore else rotate_xy(heading, pos)
            vel = vel if vel_ignore else rotate_xy(heading, vel)
            acc = acc if acc_ignore else rotate_xy(heading, acc)
        if not pos_ignore:
            pos = self.position() + pos if offset else self.to_true(pos)
        if (
            pos_ignore
            and vel_ignore
            and acc_ignore
            or (not pos_ignore and vel_ignore and not acc_ignore)
        ):
            raise setpoints.SetpointError(
                f"SET_POSITION_TARGET_LOCAL_NED.type_mask: {mask} is no combination GUIDED takes"
            )
        yaw = sp.yaw_rad
        if not math.isnan(yaw) and body:
            yaw = math.remainder(yaw + heading, math.tau)
        if not pos_ignore:
            self._sub = _POSVEL if not vel_ignore else _POS
        else:
            self._sub = _VEL if not vel_ignore else _ACCEL
        from dmrac.plant_sitl.model.targets import PositionTarget

        self._angle = None
        self._plan = None
        self._target = PositionTarget(
            position_ned_m=pos,
            velocity_ned_m_s=vel,
            accel_ned_m_s2=acc,
            yaw_rad=yaw,
            yaw_rate_rad_s=sp.yaw_rate_rad_s,
        )

    # -- the modes' run (400 Hz in ArduCopter; every cycle here) ---------------------------

    def _angle_target(self):
        q, rates, value, use_thrust = self._angle
        if use_thrust:
            thrust = self._boosted(q, value)
        else:
            thrust = self._climb_rate_thrust(q, self._climb_cmd)
        return attitude_target(q, rates if rates is not None else None, thrust)

    def _cos_tilt(self, q) -> float:
        if q is None:
            q = self.sim.state.q_wxyz
        w, x, y, z = (float(v) for v in q)
        return 1.0 - 2.0 * (x * x + y * y)

    def _boosted(self, q, thrust: float) -> float:
        """AC_AttitudeControl_Multi::get_throttle_boosted: thrust / cos(target tilt)."""
        boost = 1.0 / min(max(self._cos_tilt(q), 0.1), 1.0)
        inverted = min(max(10.0 * self._cos_tilt(None), 0.0), 1.0)
        return min(max(thrust * boost * inverted, 0.0), 1.0)

    def _vz_error(self, climb_m_s: float) -> float:
        """Vertical velocity error [m/s, NED] of the altitude controller (z target + P)."""
        state = self.sim.state
        z_p = self.sim.params()["MPC_Z_P"]
        vz_sp = -climb_m_s + z_p * (self._z_target - float(state.position_ned_m[2]))
        return vz_sp - float(state.velocity_ned_m_s[2])

    def _climb_rate_thrust(self, q, climb_m_s: float) -> float:
        """The altitude controller: a climb rate -> thrust along the commanded tilt."""
        gains = self.sim.params()
        accel_down = gains["MPC_Z_VEL_P_ACC"] * self._vz_error(climb_m_s) + self._vz_int
        hover = gains["MPC_THR_HOVER"]
        thrust = hover * (1.0 - accel_down / GRAVITY_M_S2) / max(self._cos_tilt(q), 0.5)
        return min(max(thrust, 0.0), 1.0)

    def _angle_cycle(self) -> None:
        """GUID_TIMEOUT, the altitude target and its integrator, once per cycle."""
        timeout_s = max(self.p("GUID_TIMEOUT"), 0.1)
        if not self._angle_timed_out and self.time_s - self._target_s > timeout_s:
            # angle_control_run: level (at the current heading), zero climb rate, and a
            # thrust-as-thrust stream hands over to the altitude controller
            self._angle_timed_out = True
            yaw = self.yaw()
            level = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            if self._angle[3]:
                self._z_target = float(self.position()[2])
                self._vz_int = 0.0
            self._angle = (level, None, 0.0, False)
        q, rates, value, use_thrust = self._angle
        if not use_thrust:
            # the request is followed accel-limited
            step = self.p("WPNAV_ACCEL_Z") * CM * UPDATE_PERIOD_S
            self._climb_cmd += min(max(value - self._climb_cmd, -step), step)
            z = float(self.position()[2])
            self._z_target -= self._climb_cmd * UPDATE_PERIOD_S
            self._z_target = min(max(self._z_target, z - POS_Z_ERROR_MAX_M), z + POS_Z_ERROR_MAX_M)
            if self.armed and not self._land_complete:
                gain_i = self.sim.params()["MPC_Z_VEL_I_ACC"]
                self._vz_int += gain_i * self._vz_error(self._climb_cmd) * UPDATE_PERIOD_S

    def _guided_timeout(self) -> None:
        if self._sub in (_VEL, _ACCEL, _POSVEL) and self._target is not None:
            if self.time_s - self._target_s > max(self.p("GUID_TIMEOUT"), 0.1):
                if self._sub == _POSVEL:
                    self._target = nav.position_target(self._target.position_ned_m)
                    self._sub = _POS
                else:
                    self._target = None
                    self._sub = _HOLD
                    self._plan = nav.Hold(self.position(), self.yaw())

    def _land_speed(self, position) -> float:
        height_cm = (self.home_ned[2] - float(position[2])) / CM
        if height_cm > self.p("LAND_ALT_LOW"):
            high = self.p("LAND_SPEED_HIGH")
            return (high if high > 0 else self.p("WPNAV_SPEED_DN")) * CM
        return self.p("LAND_SPEED") * CM

    def _start_rtl(self, here, yaw: float, t: float) -> None:
        current = self.home_ned[2] - float(here[2])
        minimum = max(RTL_ALT_MIN_M, current + max(0.0, self.p("RTL_CLIMB_MIN") * CM))
        target = max(self.p("RTL_ALT") * CM, minimum)
        slope = self.p("RTL_CONE_SLOPE")
        if slope >= MIN_CONE_SLOPE:
            distance = nav.horizontal_distance_m(here, self.home_ned)
            target = min(target, max(distance * slope, minimum))
        target = max(target, current)
        self._rtl_z = self.home_ned[2] - target
        speed = self.p("WPNAV_SPEED_UP") * CM
        self._rtl_state = _CLIMB
        self._plan = nav.vertical_leg(
            here, self._rtl_z, speed, t, yaw, self.p("WPNAV_ACCEL_Z") * CM
        )

    def _rtl_cycle(self) -> None:
        here, t = self.position(), self.time_s
        if self._rtl_state == _CLIMB and self._plan.reached(here, t, 0.5):
            self._rtl_state = _RETURN
            speed = self.p("RTL_SPEED") or self.p("WPNAV_SPEED")
            goal = np.array([self.home_ned[0], self.home_ned[1], self._rtl_z])
            self._plan = nav.Leg(self._plan.goal, goal, speed * CM, t, self.yaw(), WPNAV_ACCEL_M_S2)
        elif self._rtl_state == _RETURN and self._plan.reached(here, t, 2.0):
            self._rtl_state = _LOITER
            self._rtl_loiter_until = t + self.p("RTL_LOIT_TIME") / 1000.0
            self._plan = nav.Hold(self._plan.goal, self.yaw())
        elif self._rtl_state == _LOITER and t >= self._rtl_loiter_until:
            self._rtl_state = _LANDING
            self._plan = nav.Descent(self.home_ned[:2].copy(), self.yaw(), self._land_speed(here))
        elif self._rtl_state == _LANDING:
            self._plan = self._plan.with_speed(self._land_speed(here))

    def _apply(self) -> None:
        """Give the flight controller what the mode flies now."""
        target = None
        on_ground = self._land_complete
        if self.armed:
            if self._sub == _ANGLE and self._angle is not None:
                q, rates, value, use_thrust = self._angle
                if not on_ground or value > 0.0:
                    target = self._angle_target()
            elif self._target is not None and self._sub in (_POS, _POSVEL, _VEL, _ACCEL):
                target = None if on_ground else self._target
            elif self._plan is not None:
                target = self._plan.target(self.time_s)
        self.engage(target)

    def update(self) -> None:
        if not self.cycle_due():
            return
        t = self.time_s
        if self.origin_due and not self.origin_valid:
            self.origin_valid = True
            self.set_home_here()
            self.notify("EKF3 IMU0 origin set", INFO)
            self.notify(f"Field Elevation Set: {round(self.origin.alt_m)}m", INFO)
            if self.services is not None:
                self.services.announce("HOME_POSITION")
                self.services.announce("GPS_GLOBAL_ORIGIN")
        if self.ready and not self._using_gps:
            self._using_gps = True
            self.notify("EKF3 IMU0 is using GPS", INFO)
        self._land_detector(t)
        self._gcs_failsafe_check(t)
        mode = self._mode
        if mode in (CopterMode.GUIDED, CopterMode.GUIDED_NOGPS):
            if self._sub == _ANGLE and self._angle is not None:
                self._angle_cycle()
            self._guided_timeout()
        elif mode is CopterMode.LAND and isinstance(self._plan, nav.Descent):
            here = self.position()
            self._plan = self._plan.with_speed(self._land_speed(here))
        elif mode is CopterMode.RTL and self._plan is not None:
            self._rtl_cycle()
        self._apply()
        if self.armed:
            self._disarm_checks(t)

    def _climb_commanded(self) -> bool:
        """The mode asks to leave the ground (the land detector waits for low throttle)."""
        if self._sub == _TAKEOFF and isinstance(self._plan, nav.Leg):
            return not self._plan.reached(self.position(), self.time_s, math.inf)
        return self._sub == _ANGLE and self._angle is not None and self._angle[2] > 0.0

    def _land_detector(self, t: float) -> None:
        if not self.landed() or (self.armed and self._climb_commanded()):
            self._landed_since_s = None
            self._land_complete = False
            return
        if self._landed_since_s is None:
            self._landed_since_s = t
        if not self._land_complete and t - self._landed_since_s >= LAND_DETECT_EXTRA_S:
            self._land_complete = True
            if self.armed and self._sub in (_TAKEOFF, _ANGLE, _POS, _POSVEL, _VEL, _ACCEL):
                self._enter(self._mode)  # landed in GUIDED: idle until told to take off

    def _disarm_checks(self, t: float) -> None:
        landing = self._mode is CopterMode.LAND or (
            self._mode is CopterMode.RTL and self._rtl_state == _LANDING
        )
        if self._land_complete and landing:
            self.disarm()  # LAND / RTL disarm once landed
            return
        if not self._land_complete:
            self._idle_since_s = None
            return
        if self._idle_since_s is None:
            self._idle_since_s = t
        delay = self.p("DISARM_DELAY")
        if delay > 0 and t - self._idle_since_s >= delay:
            self.disarm()

    def _gcs_failsafe_check(self, t: float) -> None:
        action = int(self.p("FS_GCS_ENABLE"))
        if not self.armed or action not in (FS_GCS_RTL, FS_GCS_LAND) or self._gcs_failsafe:
            return
        if t - self._gcs_seen_s > self.p("FS_GCS_TIMEOUT") and not self._land_complete:
            self._gcs_failsafe = True
            self.notify("GCS Failsafe", CRITICAL)
            self.set_mode(int(CopterMode.RTL if action == FS_GCS_RTL else CopterMode.LAND))
