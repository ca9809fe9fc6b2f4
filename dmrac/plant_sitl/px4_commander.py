"""The PX4 personality: PX4 main's commander, navigator and MAVLink receiver, as far as this
plant flies (checked against PX4's source: Commander.cpp, UserModeIntention.cpp,
failsafe/, HealthAndArmingChecks/, navigator/rtl_direct.cpp, mavlink_receiver.cpp).

Modes. A DO_SET_MODE is acknowledged twice: ACCEPTED by the MAVLink receiver, then the
commander's result. While disarmed every mode is accepted (arming then checks it); while
armed a mode is accepted if it can run now (LAND always). The heartbeat shows the
navigation state: the user's mode, or the failsafe's while one is active.

- HOLD holds where it was entered (idle on the ground).
- TAKEOFF climbs at MPC_TKO_SPEED to MIS_TAKEOFF_ALT above home (or NAV_TAKEOFF's AMSL
  altitude) and switches to HOLD within NAV_MC_ALT_RAD of it.
- LAND descends over where it was engaged, MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1 down to
  MPC_LAND_SPEED below MPC_LAND_ALT2; LAND and RTL prevent arming.
- RTL (Return, RTL_TYPE 0): climbs to the return altitude (RTL_RETURN_ALT above home,
  lowered near home by the RTL_CONE_ANG cone), flies home at MPC_XY_CRUISE, waits
  RTL_LAND_DELAY at RTL_DESCEND_ALT if that is set, lands.
- OFFBOARD follows the last valid setpoint. It can run while a setpoint is younger than
  COM_OF_LOSS_T (one is enough: no minimum stream); arming in OFFBOARD needs the same.
- POSCTL and the other stick modes need manual control: MANUAL_CONTROL over MAVLink within
  COM_RC_LOSS_T, with COM_RC_IN_MODE taking MAVLink. With it, POSCTL / ALTCTL hold
  position (centred sticks); STABILIZED / MANUAL / ACRO hold level at MPC_THR_HOVER.
- MISSION: accepted while disarmed; no mission can be uploaded, so it never runs.

Failsafe (PX4's mode fallback, re-evaluated every cycle): OFFBOARD without a fresh
setpoint for COM_OF_LOSS_T takes COM_OBL_RC_ACT; its Position choice needs manual control,
without it NAV_RCL_ACT applies (SITL without RC or joystick: Return). A stick mode that
loses manual control takes NAV_RCL_ACT. Fresh setpoints again give OFFBOARD back.

Arming: refused before the arming checks pass (``px4.ready_s``), in a mode that prevents
arming or cannot run, with "Arming denied: Resolve system health failures first"; from
MAVLink the force value 21196 does not skip them (PX4 main). Home is set on arming.
Disarm is refused until landed unless forced; auto-disarm COM_DISARM_LAND after landing,
COM_DISARM_PRFLT after arming without a takeoff. STATUSTEXT goes to peers that sent a
GCS-type HEARTBEAT within PX4's 2.5 s (simulated).
"""

from __future__ import annotations

import math

import numpy as np

from dmrac.plant_sitl import navigation as nav
from dmrac.plant_sitl.autopilot import (
    ACCEPTED,
    TEMPORARILY_REJECTED,
    AutopilotCore,
    attitude_target,
    body_to_ned,
    rotate_xy,
)
from dmrac.plant_sitl.config import (
    OBL_ACT_DISARM,
    OBL_ACT_HOLD,
    OBL_ACT_LAND,
    OBL_ACT_POSITION,
    OBL_ACT_RETURN,
    RC_IN_MODES_WITH_MAVLINK,
    RCL_ACT_DISARM,
    RCL_ACT_HOLD,
    RCL_ACT_LAND,
    RCL_ACT_RETURN,
    Px4Config,
)
from dmrac.plant_sitl.endpoint import Peer
from dmrac.plant_sitl.parameters import ParamTable, model_params, section_params
from dmrac.protocols import setpoints
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.px4 import FlightMode, MainMode, encode_custom_mode, mode_from_numbers

CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL
WARNING = mavlink2.MAV_SEVERITY_WARNING
INFO = mavlink2.MAV_SEVERITY_INFO
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that forces a disarm
GCS_HEARTBEAT_TIMEOUT_S = 2.5  # telemetry_status HEARTBEAT_TIMEOUT_US
MISSION_PLANNER_COMPID = mavlink2.MAV_COMP_ID_MISSIONPLANNER  # the GCS PX4 explains refusals to
REJECT_TEXT_PERIOD_S = 1.0  # printRejectMode's rate limit
MAV_RESULT_UNSUPPORTED_MAV_FRAME = 9  # common.xml (newer than this pymavlink)
NAN_AS_INT = 0x7FF80000  # a NaN sent as COMMAND_INT x / y by mistake
MPC_LAND_ALT1_M = 10.0  # above this LAND descends at MPC_Z_VEL_MAX_DN
MPC_LAND_ALT2_M = 5.0  # below this at MPC_LAND_SPEED
MPC_ACC_UP_MAX = 4.0  # m/s^2: how fast auto-mode setpoints speed up / slow down
MPC_ACC_DOWN_MAX = 3.0
MPC_ACC_HOR = 3.0

STICK_MODES = (
    FlightMode.MANUAL,
    FlightMode.ALTCTL,
    FlightMode.POSCTL,
    FlightMode.STABILIZED,
    FlightMode.ACRO,
)
AUTO_MODES = (FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.LAND, FlightMode.RTL)
PREVENTS_ARMING = (FlightMode.LAND, FlightMode.RTL)
SETTABLE = (*STICK_MODES, *AUTO_MODES, FlightMode.OFFBOARD, FlightMode.MISSION)
DISARM = "disarm"  # a failsafe action that is no mode

_RTL_CLIMB, _RTL_MOVE, _RTL_WAIT, _RTL_LAND, _RTL_IDLE = range(5)


class Px4Commander(AutopilotCore):
    """PX4's side of MAVLink and its mode logic; see the module docstring."""

    name = "px4"
    mav_autopilot = mavlink2.MAV_AUTOPILOT_PX4
    statustext_needs_gcs = True  # only peers that sent a GCS heartbeat get STATUSTEXT
    local_origin_offset = True  # EKF2's origin is not under the vehicle at rest
    local_needs_origin = False  # LOCAL_POSITION_NED flows from the start

    def __init__(self, sim, config, origin, battery, stats, notify, local_offset_ned, links=()):
        super().__init__(sim, origin, battery, stats, notify, local_offset_ned)
        self._cfg: Px4Config = config.px4
        self.params = ParamTable(section_params(self._cfg) + model_params(sim), "bytewise", stats)
        self.user_mode = FlightMode.HOLD  # the user's intention
        self._after_disarm = FlightMode.HOLD  # what the user's intention becomes on disarm
        self.nav_mode = FlightMode.HOLD  # what flies (and what the heartbeat shows)
        self._failsafe: object = None  # the active fallback (a mode or DISARM), None: none
        self._plan = None  # the navigator's target source for nav_mode
        self._rtl_phase = _RTL_IDLE
        self._rtl_wait_until = math.inf
        self._takeoff_alt_amsl_m = math.nan  # NAV_TAKEOFF's altitude; NaN: MIS_TAKEOFF_ALT
        self._offboard_target = None
        self._offboard_rates_only = False
        self._signal_s = -math.inf  # last valid offboard setpoint
        self._signal_needs_position = False
        self._manual_s = -math.inf  # last MANUAL_CONTROL
        self._gcs_heard_s: dict[tuple, float] = {}
        self._armed_at_s = 0.0
        self._landed_since_s: float | None = None
        self._has_flown = False
        self._reject_text_s = -math.inf

    # -- what telemetry reports ------------------------------------------------------------

    @property
    def mode(self) -> FlightMode:
        return self.nav_mode

    @property
    def position_valid(self) -> bool:
        return self.time_s >= self._cfg.home_s

    @property
    def landed_state(self) -> int:
        if self.landed():
            return mavlink2.MAV_LANDED_STATE_ON_GROUND
        if self.nav_mode is FlightMode.TAKEOFF and self.armed:
            return mavlink2.MAV_LANDED_STATE_TAKEOFF
        landing = self.nav_mode is FlightMode.LAND or (
            self.nav_mode is FlightMode.RTL and self._rtl_phase == _RTL_LAND
        )
        if landing and self.armed:
            return mavlink2.MAV_LANDED_STATE_LANDING
        return mavlink2.MAV_LANDED_STATE_IN_AIR

    def heartbeat_fields(self) -> tuple[int, int, int]:
        mode = self.nav_mode
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        if mode in STICK_MODES:
            base |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if mode is not FlightMode.ACRO:
                base |= mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif mode in AUTO_MODES or mode is FlightMode.MISSION:
            base |= (
                mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
                | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
            )
        elif not self._offboard_rates_only:
            base |= mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            state = mavlink2.MAV_STATE_CRITICAL if self._failsafe else mavlink2.MAV_STATE_ACTIVE
        elif self.checks_pass():
            state = mavlink2.MAV_STATE_STANDBY
        else:
            state = mavlink2.MAV_STATE_UNINIT
        return base, encode_custom_mode(mode), state

    def checks_pass(self) -> bool:
        """PX4's preflight checks (the estimator has converged)."""
        return self.time_s >= self._cfg.ready_s

    def prearm_ok(self) -> bool:
        """SYS_STATUS's pre-arm bit: the arming checks pass in this mode (PX4 SIH shows it in
        Position without manual control too, though arming there is refused)."""
        return self.armed or self.can_arm(manual_required=False)

    # -- messages --------------------------------------------------------------------------

    def handles(self) -> tuple[str, ...]:
        return (
            "SET_ATTITUDE_TARGET",
            "SET_POSITION_TARGET_LOCAL_NED",
            "MANUAL_CONTROL",
            "HEARTBEAT",
        )

    def on_message(self, msg, peer: Peer) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == mavlink2.MAV_TYPE_GCS:
                self._gcs_heard_s[peer.address] = self.time_s
        elif kind == "MANUAL_CONTROL":
            if msg.target in (0, 1) and int(self.p("COM_RC_IN_MODE")) in RC_IN_MODES_WITH_MAVLINK:
                self._manual_s = self.time_s
        else:
            self._setpoint(msg)

    def on_set_mode(self, msg) -> tuple[int, ...]:
        """SET_MODE: the receiver makes it a DO_SET_MODE; only the commander answers."""
        if msg.target_system not in (0, 1):
            return ()
        main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
        return (self._set_mode_command(msg.base_mode, main, sub, msg.get_srcComponent()),)

    def wants_statustext(self, peer: Peer) -> bool:
        heard = self._gcs_heard_s.get(peer.address)
        return heard is not None and self.time_s - heard <= GCS_HEARTBEAT_TIMEOUT_S

    # -- commands (each returns the MAV_RESULTs to acknowledge) ----------------------------

    def commands(self) -> dict:
        cmd = mavlink2
        return {
            cmd.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            cmd.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            cmd.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            cmd.MAV_CMD_NAV_LAND: self._cmd_land,
            cmd.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
        }

    def check_command_int(self, msg) -> int | None:
        """PX4's receiver: COMMAND_INT only in MAV_FRAME_GLOBAL_INT, x / y never NaN bits."""
        if msg.x == NAN_AS_INT and msg.y == NAN_AS_INT:
            return mavlink2.MAV_RESULT_DENIED
        if msg.frame != mavlink2.MAV_FRAME_GLOBAL_INT:
            return MAV_RESULT_UNSUPPORTED_MAV_FRAME
        return None

    def _cmd_arm_disarm(self, p: tuple[float, ...], request) -> tuple[int, ...]:
        action = round(p[0])  # NaN raises: the command is denied
        if action not in (0, 1):
            self.notify(f"Unsupported ARM_DISARM param: {p[0]:.3f}\t", CRITICAL)
            return ()  # the commander's result stays UNSUPPORTED, which it never sends
        if action == 1:
            return (self.arm("external command"),)
        force = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
        return (self.disarm("external command", force),)

    def _cmd_set_mode(self, p: tuple[float, ...], request) -> tuple[int, int]:
        result = self._set_mode_command(int(p[0]), int(p[1]), int(p[2]), request.source_component)
        return ACCEPTED, result

    def _set_mode_command(self, base: int, main: int, sub: int, source_component: int) -> int:
        if base & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = mode_from_numbers(main, sub)
            if mode is None or mode not in SETTABLE:
                what = "auto" if main == MainMode.AUTO else "main"
                self.notify(f"Unsupported {what} mode\t", CRITICAL)
                return TEMPORARILY_REJECTED
        elif base & mavlink2.MAV_MODE_FLAG_AUTO_ENABLED:
            mode = FlightMode.MISSION
        elif base & mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
            if base & mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED:
                mode = FlightMode.POSCTL
            elif base & mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED:
                mode = FlightMode.STABILIZED
            else:
                mode = FlightMode.MANUAL
        else:
            self.notify("Unsupported base mode\t", CRITICAL)
            return TEMPORARILY_REJECTED
        self._takeoff_alt_amsl_m = math.nan
        force = mode is FlightMode.LAND  # always available, as an emergency mode
        return ACCEPTED if self.change_mode(mode, force, source_component) else TEMPORARILY_REJECTED

    def _cmd_takeoff(self, p: tuple[float, ...], request) -> tuple[int]:
        previous = self._takeoff_alt_amsl_m
        self._takeoff_alt_amsl_m = p[6] if math.isfinite(p[6]) else math.nan
        already = self.nav_mode is FlightMode.TAKEOFF
        if not self.change_mode(FlightMode.TAKEOFF, False, request.source_component):
            self._takeoff_alt_amsl_m = previous
            return (TEMPORARILY_REJECTED,)
        if already and self.armed:  # a new takeoff altitude while taking off
            self._start_takeoff()
            self._apply()
        return (ACCEPTED,)

    def _cmd_land(self, p: tuple[float, ...], request) -> tuple[int]:
        self.change_mode(FlightMode.LAND, True, request.source_component)
        self.notify("Landing at current position\t", INFO)
        return (ACCEPTED,)

    def _cmd_rtl(self, p: tuple[float, ...], request) -> tuple[int]:
        if not self.change_mode(FlightMode.RTL, False, request.source_component):
            return (TEMPORARILY_REJECTED,)
        self.notify("Returning to launch\t", INFO)
        return (ACCEPTED,)

    # -- mode logic ------------------------------------------------------------------------

    def manual_control(self) -> bool:
        mode_ok = int(self.p("COM_RC_IN_MODE")) in RC_IN_MODES_WITH_MAVLINK
        return mode_ok and self.time_s - self._manual_s <= self.p("COM_RC_LOSS_T")

    def offboard_signal(self) -> bool:
        """A valid setpoint younger than COM_OF_LOSS_T (offboardCheck.cpp)."""
        fresh = self.time_s < self._signal_s + self.p("COM_OF_LOSS_T")
        return fresh and (self.position_valid or not self._signal_needs_position)

    def can_run(self, mode: FlightMode) -> bool:
        if mode is FlightMode.OFFBOARD:
            return self.offboard_signal()
        if mode in STICK_MODES:
            return self.manual_control() and (mode is not FlightMode.POSCTL or self.position_valid)
        if mode is FlightMode.MISSION:
            return False  # no mission on board
        if mode is FlightMode.RTL:
            return self.home_valid and self.position_valid
        return self.position_valid  # HOLD, TAKEOFF, LAND

    def can_arm(self, manual_required: bool = True) -> bool:
        mode = self.nav_mode
        if not self.checks_pass() or mode in PREVENTS_ARMING:
            return False
        return self.can_run(mode) or (mode in STICK_MODES and not manual_required)

    def change_mode(self, mode: FlightMode, force: bool, source_component: int) -> bool:
        """UserModeIntention::change: always while disarmed, else if ``mode`` can run."""
        if not (force or not self.armed or self.can_run(mode)):
            if source_component == MISSION_PLANNER_COMPID:
                self._reject_text(mode)
            return False
        self.user_mode = mode
        if mode not in PREVENTS_ARMING and mode is not FlightMode.TAKEOFF:
            self._after_disarm = mode
        self._update_nav()
        return True

    def _reject_text(self, mode: FlightMode) -> None:
        if self.time_s - self._reject_text_s > REJECT_TEXT_PERIOD_S:
            self._reject_text_s = self.time_s
            self.notify(f"Switching to {mode.ui_name} is currently not available\t", CRITICAL)

    def arm(self, reason: str) -> int:
        if self.armed:
            return ACCEPTED
        if not self.can_arm():
            if not self.checks_pass():  # the estimator's legacy report, as PX4 SIH sends it
                self.notify("Preflight Fail: heading estimate not stable", CRITICAL)
            self.notify("Arming denied: Resolve system health failures first\t", CRITICAL)
            return TEMPORARILY_REJECTED
        if self.landed():
            self.set_home_here()
        self.motors_on()
        self._armed_at_s = self.time_s
        self._landed_since_s = None
        self._has_flown = False
        self.notify(f"Armed by {reason}\t", INFO)
        self._enter_nav(self.nav_mode)
        return ACCEPTED

    def disarm(self, reason: str, force: bool) -> int:
        if not self.armed:
            return ACCEPTED
        if not force and not self.landed():
            self.notify("Disarming denied: not landed\t", CRITICAL)
            return TEMPORARILY_REJECTED
        self.motors_off()
        self.notify(f"Disarmed by {reason}\t", INFO)
        self.user_mode = self._after_disarm
        self._failsafe = None
        self._update_nav()
        self._enter_nav(self.nav_mode)
        return ACCEPTED

    def _fallback(self) -> object:
        """The failsafe action for the user's mode now (None: it flies as asked)."""
        if not self.armed:
            return None
        mode = self.user_mode
        if mode is FlightMode.OFFBOARD and not self.offboard_signal():
            action = int(self.p("COM_OBL_RC_ACT"))
            if action == OBL_ACT_POSITION:
                return FlightMode.POSCTL if self.manual_control() else self._rc_loss_action()
            return {
                OBL_ACT_RETURN: FlightMode.RTL,
                OBL_ACT_LAND: FlightMode.LAND,
                OBL_ACT_HOLD: FlightMode.HOLD,
                OBL_ACT_DISARM: DISARM,
            }[action]
        if mode in STICK_MODES and not self.manual_control():
            return self._rc_loss_action()
        return None

    def _rc_loss_action(self) -> object:
        return {
            RCL_ACT_HOLD: FlightMode.HOLD,
            RCL_ACT_RETURN: FlightMode.RTL,
            RCL_ACT_LAND: FlightMode.LAND,
            RCL_ACT_DISARM: DISARM,
        }[int(self.p("NAV_RCL_ACT"))]

    def _update_nav(self) -> None:
        """Set the navigation state from the user's mode and the failsafe (every cycle)."""
        action = self._fallback()
        if action is not None and action != self._failsafe:
            if self.user_mode is FlightMode.OFFBOARD:
                self.stats["offboard_loss_failsafes"] += 1
            self.notify("Failsafe activated\t", CRITICAL)
        self._failsafe = action
        if action == DISARM:
            self.disarm("failsafe", True)
            return
        mode = self.user_mode if action is None else action
        if mode is not self.nav_mode:
            self.nav_mode = mode
            self._enter_nav(mode)

    # -- the navigator ---------------------------------------------------------------------

    def _enter_nav(self, mode: FlightMode) -> None:
        airborne = self.armed and not self.landed()
        here, yaw = self.position(), self.yaw()
        self._plan = None
        if mode in (FlightMode.HOLD, FlightMode.POSCTL, FlightMode.ALTCTL) and airborne:
            self._plan = nav.Hold(here, yaw)
        elif mode is FlightMode.TAKEOFF and self.armed:
            self._start_takeoff()
        elif mode is FlightMode.LAND:
            self._plan = nav.Descent(here[:2].copy(), yaw, self._land_speed(here))
        elif mode is FlightMode.RTL and airborne:
            self._start_rtl()
        elif mode in (FlightMode.STABILIZED, FlightMode.MANUAL, FlightMode.ACRO) and airborne:
            level = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            self._plan = nav.Fixed(attitude_target(level, None, self.p("MPC_THR_HOVER")))
        if mode is not FlightMode.RTL:
            self._rtl_phase = _RTL_IDLE
        self._apply()

    def _start_takeoff(self) -> None:
        here = self.position()
        if math.isfinite(self._takeoff_alt_amsl_m):
            z_goal = self.origin.alt_m - self._takeoff_alt_amsl_m
        else:
            z_goal = self.home_ned[2] - self.p("MIS_TAKEOFF_ALT")
            self.notify(
                f"Using default takeoff altitude: {self.p('MIS_TAKEOFF_ALT'):.1f} m\t", INFO
            )
        speed = self.p("MPC_TKO_SPEED")
        self._plan = nav.vertical_leg(
            here, min(z_goal, here[2]), speed, self.time_s, self.yaw(), MPC_ACC_UP_MAX
        )

    def _land_speed(self, position) -> float:
        """FlightTaskAuto: MPC_Z_VEL_MAX_DN high up, MPC_LAND_SPEED near the ground."""
        height = self.home_ned[2] - float(position[2])
        slow, fast = self.p("MPC_LAND_SPEED"), self.p("MPC_Z_VEL_MAX_DN")
        share = (height - MPC_LAND_ALT2_M) / (MPC_LAND_ALT1_M - MPC_LAND_ALT2_M)
        return slow + (fast - slow) * min(max(share, 0.0), 1.0)

    def _return_altitude_z(self, here) -> float:
        """RTL::computeReturnAltitude (multicopter, cone), as a true-frame z (NED down)."""
        home_z = self.home_ned[2]
        dist = nav.horizontal_distance_m(here, self.home_ned)
        acc_rad, min_dist = self.p("NAV_ACC_RAD"), self.p("RTL_MIN_DIST")
        top = self.p("RTL_RETURN_ALT")
        cone = self.p("RTL_CONE_ANG")
        if cone <= 0:
            height = top
        elif dist <= acc_rad:
            height = 2.0 * dist
        else:
            height = top
            if dist <= min_dist:
                half_angle = math.radians(min(max(cone, 1.0), 89.0))
                height = min(dist / math.tan(half_angle), top)
            height = max(height, 2.0 * acc_rad)
        current = home_z - float(here[2])
        height = min(max(height, current), max(top, current))
        return home_z - height

    def _start_rtl(self) -> None:
        here = self.position()
        z_rtl = self._return_altitude_z(here)
        self._rtl_z = z_rtl
        self.notify(
            f"RTL: start return at {math.ceil(self.origin.alt_m - z_rtl):d} m "
            f"({math.ceil(self.home_ned[2] - z_rtl):d} m above destination)\t",
            INFO,
        )
        if here[2] > z_rtl:  # below the return altitude: climb first
            self._rtl_phase = _RTL_CLIMB
            self._plan = nav.vertical_leg(
                here, z_rtl, self.p("MPC_Z_V_AUTO_UP"), self.time_s, self.yaw(), MPC_ACC_UP_MAX
            )
        else:
            self._rtl_move(here)

    def _rtl_move(self, here) -> None:
        self._rtl_phase = _RTL_MOVE
        goal = np.array([self.home_ned[0], self.home_ned[1], here[2]])
        speed = self.p("MPC_XY_CRUISE")
        self._plan = nav.Leg(here, goal, speed, self.time_s, self.yaw(), MPC_ACC_HOR)

    def _rtl_step(self) -> None:
        here, t = self.position(), self.time_s
        radius = self.p("NAV_MC_ALT_RAD")
        if self._rtl_phase == _RTL_CLIMB and self._plan.reached(here, t, radius):
            self._rtl_move(self._plan.goal)
        elif self._rtl_phase == _RTL_MOVE and self._plan.reached(here, t, self.p("NAV_ACC_RAD")):
            delay = self.p("RTL_LAND_DELAY")
            if delay != 0.0:
                self._rtl_phase = _RTL_WAIT
                z_wait = max(self.home_ned[2] - self.p("RTL_DESCEND_ALT"), here[2])
                goal = np.array([self.home_ned[0], self.home_ned[1], z_wait])
                speed = self.p("MPC_Z_V_AUTO_DN")
                self._plan = nav.Leg(self._plan.goal, goal, speed, t, self.yaw(), MPC_ACC_DOWN_MAX)
                self._rtl_wait_until = math.inf if delay < 0 else None
            else:
                self._rtl_land()
        elif self._rtl_phase == _RTL_WAIT:
            if self._rtl_wait_until is None and self._plan.reached(here, t, radius):
                self._rtl_wait_until = t + self.p("RTL_LAND_DELAY")
                self.notify("RTL: completed, loitering\t", INFO)
            elif self._rtl_wait_until is not None and t >= self._rtl_wait_until:
                self._rtl_land()
        elif self._rtl_phase == _RTL_LAND:
            self._plan = self._plan.with_speed(self._land_speed(here))

    def _rtl_land(self) -> None:
        self._rtl_phase = _RTL_LAND
        self.notify("RTL: land at destination\t", INFO)
        home = self.home_ned[:2].copy()
        self._plan = nav.Descent(home, self.yaw(), self._land_speed(self.position()))

    def _apply(self) -> None:
        """Give the flight controller the target of the navigation state."""
        target = None
        if self.armed:
            if self.nav_mode is FlightMode.OFFBOARD:
                target = self._offboard_target
            elif self._plan is not None:
                target = self._plan.target(self.time_s)
        self.engage(target)

    def update(self) -> None:
        """One commander / navigator cycle, at UPDATE_PERIOD_S of simulated time."""
        if not self.cycle_due():
            return
        if self.position_valid and not self.home_valid:
            self.set_home_here()
            self.origin_valid = True
            if self.services is not None:
                self.services.announce("GPS_GLOBAL_ORIGIN")
        self._update_nav()
        t, here = self.time_s, self.position()
        mode = self.nav_mode
        if mode is FlightMode.TAKEOFF and isinstance(self._plan, nav.Leg):
            if abs(here[2] - self._plan.goal[2]) < self.p("NAV_MC_ALT_RAD"):
                goal = self._plan.goal
                self.user_mode = FlightMode.HOLD  # the navigator completes: Hold (loiter)
                self._after_disarm = FlightMode.HOLD
                self.nav_mode = FlightMode.HOLD
                self._plan = nav.Hold(goal, self._plan.yaw_rad)
        elif mode is FlightMode.LAND and isinstance(self._plan, nav.Descent):
            self._plan = self._plan.with_speed(self._land_speed(here))
        elif mode is FlightMode.RTL and self._plan is not None:
            self._rtl_step()
        if mode is not FlightMode.OFFBOARD:
            self._apply()
        if self.armed:
            self._auto_disarm(t, self.landed())

    def _auto_disarm(self, t: float, landed: bool) -> None:
        if not landed:
            if not self._has_flown:
                self.notify("Takeoff detected\t", INFO)
            self._has_flown = True
            self._landed_since_s = None
            return
        if self._landed_since_s is None:
            self._landed_since_s = t
            if self._has_flown:
                self.notify("Landing detected\t", INFO)
        if self._has_flown:
            limit, since, why = self.p("COM_DISARM_LAND"), self._landed_since_s, "landing"
        else:
            limit, since = self.p("COM_DISARM_PRFLT"), self._armed_at_s
            why = "auto preflight disarming"
        if limit > 0.0 and t - since >= limit:
            self.disarm(why, True)

    # -- offboard setpoints (mavlink_receiver.cpp) -----------------------------------------

    def _setpoint(self, msg) -> None:
        try:
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                target, needs_position, rates_only = self._from_attitude(
                    setpoints.parse_attitude(msg)
                )
            else:
                target = self._from_position(setpoints.parse_position(msg))
                needs_position, rates_only = True, False
        except setpoints.SetpointError as exc:
            self.count_rejected(str(exc))
            self._complain(msg, str(exc))
            return
        self.stats["setpoints"] += 1
        self._signal_s = self.time_s
        self._signal_needs_position = needs_position
        self._offboard_target = target
        self._offboard_rates_only = rates_only
        if self.nav_mode is FlightMode.OFFBOARD and self.armed:
            self.engage(target)

    def _complain(self, msg, error: str) -> None:
        """The STATUSTEXT PX4's receiver sends for a setpoint it drops."""
        if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
            return
        if "coordinate_frame" in error:
            frame = msg.coordinate_frame
            text = f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported\t"
        elif "FORCE" in error:
            text = "SET_POSITION_TARGET_LOCAL_NED force not supported\t"
        elif "ignores position, velocity and acceleration" in error:
            text = "SET_POSITION_TARGET_LOCAL_NED invalid\t"
        else:
            return
        self.notify_rate_limited(text, CRITICAL)

    def _from_attitude(self, sp: setpoints.AttitudeSetpoint):
        """(target, needs a position estimate, body rates only)."""
        rates = np.array(sp.body_rates_rad_s)
        thrust = 0.0 if math.isnan(sp.thrust) else sp.thrust  # THROTTLE_IGNORE: zero thrust
        if sp.q_wxyz is not None:
            feed_forward = np.array([0.0, 0.0, 0.0 if math.isnan(rates[2]) else rates[2]])
            return attitude_target(sp.q_wxyz, feed_forward, thrust), False, False
        if math.isnan(rates[0]) or math.isnan(rates[1]):
            raise setpoints.SetpointError(
                "SET_ATTITUDE_TARGET.type_mask: body rates need roll and pitch rate in use"
            )
        return attitude_target(None, np.nan_to_num(rates), thrust), False, True

    def _from_position(self, sp: setpoints.PositionSetpoint):
        pos, vel, acc = np.array(sp.position_m), np.array(sp.velocity_m_s), np.array(sp.accel_m_s2)
        if sp.frame == setpoints.FRAME_BODY_NED:
            # PX4: no position; velocity (all three axes or none) in the heading frame,
            # acceleration (likewise) in the body frame; yaw stays absolute
            state = self.sim.state
            pos = np.full(3, math.nan)
            vel = np.full(3, math.nan) if np.isnan(vel).any() else rotate_xy(self.yaw(), vel)
            acc = np.full(3, math.nan) if np.isnan(acc).any() else body_to_ned(state.q_wxyz, acc)
            if np.isnan(np.concatenate((vel, acc))).all():
                raise setpoints.SetpointError(
                    "SET_POSITION_TARGET_LOCAL_NED.type_mask: BODY_NED ignores position, "
                    "velocity and acceleration (a velocity or acceleration needs all 3 axes)"
                )
        else:
            pos = self.to_true(pos)
        from dmrac.plant_sitl.model.targets import PositionTarget

        return PositionTarget(
            position_ned_m=pos,
            velocity_ned_m_s=vel,
            accel_ned_m_s2=acc,
            yaw_rad=sp.yaw_rad,
            yaw_rate_rad_s=sp.yaw_rate_rad_s,
        )
