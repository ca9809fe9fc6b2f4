"""A scripted autopilot behind the :class:`dmrac.companion.link.Link` interface, for the
session's unit tests: every phase's exit, timeout and refusal path without a plant.

The fake flies a vertical point mass (the companion's collective against gravity, NED
down, level attitude) at a 50 Hz frame; what it does with the session's requests is set by
:class:`Script` (arms or not, enters the companion's mode or not, is ready or not, ...), and
``at_s`` events change the vehicle mid-flight (disarm, mode taken away, landed, silence).
The frames' telemetry time is its own simulated time, so the tests run as fast as the
session steps and repeat exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dmrac.companion.link import Link
from dmrac.companion.profiles import PX4, AutopilotProfile, Mode, VehicleIdentity
from dmrac.companion.telemetry import (
    AttitudeSample,
    CommandAck,
    Heartbeat,
    HomePosition,
    ImuSample,
    LandedState,
    ParamValue,
    PositionSample,
    SysStatus,
)
from dmrac.constants import GRAVITY_M_S2
from dmrac.protocols.ardupilot import GUID_OPTION_THRUST_AS_THRUST
from dmrac.protocols.mavlink import mavlink2

FRAME_S = 0.02
HOVER_THRUST = 0.5  # the fake vehicle's, and its MPC_THR_HOVER / MOT_THST_HOVER
#: the fake's parameters (ArduPilot's WPNAV speeds in cm/s, as ArduPilot has them)
PARAMS = {
    "MPC_THR_HOVER": HOVER_THRUST,
    "MOT_THST_HOVER": HOVER_THRUST,
    "COM_OF_LOSS_T": 1.0,
    "GUID_TIMEOUT": 3.0,
    "GUID_OPTIONS": 0.0,
    "WPNAV_SPEED_UP": 250.0,
    "WPNAV_SPEED_DN": 150.0,
    "WPNAV_ACCEL_Z": 100.0,
}
BLOWN_AWAY_M = 10.0  # the "blown_away" event's jump [m]
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass
class Script:
    """What the fake autopilot does (defaults: everything a flight needs)."""

    vehicle: VehicleIdentity = field(
        default_factory=lambda: VehicleIdentity(
            mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_TYPE_QUADROTOR
        )
    )
    position: bool = True  # sends LOCAL_POSITION_NED
    prearm_ok: bool = True
    home: bool = True
    arms: bool = True  # accepts ARM (else TEMPORARILY_REJECTED)
    disarms: bool = True  # accepts DISARM on the ground
    enters_offboard: bool = True
    lifts: bool = True  # the thrust lifts the vehicle (False: stuck on the ground)
    takes_off: bool = True  # NAV_TAKEOFF climbs (ArduPilot)
    ground_contact: bool = True  # the ground stops a descent (False: it never touches down)
    #: seconds on the ground before the land detector says ON_GROUND (until then DISARM is
    #: refused, as PX4 refuses it); None: no land detector, no landed state is sent
    land_detect_s: float | None = 0.0
    #: telemetry time [s] -> what happens then: "disarm", "takeover", "land", "silence",
    #: "blown_away" (10 m north of where it was, and staying there)
    at_s: dict[float, str] = field(default_factory=dict)


class FakeLink(Link):
    def __init__(self, script: Script | None = None, profile: AutopilotProfile = PX4):
        self.script = script or Script()
        self.profile_for_modes = profile
        self.profile = None
        self.target = (1, 1)
        self.t_s = 0.0
        self.z_m = 0.0  # NED down; 0 on the ground
        self.north_m = 0.0  # the fake only moves vertically, unless blown away
        self._ground_since: float | None = 0.0  # telemetry time [s] of the touchdown
        self.refused_disarms = 0
        self.vz_m_s = 0.0
        self.armed = False
        self.mode = Mode.OTHER
        self.thrust = 0.0
        self.silent = False
        self.sent: list[tuple[str, object]] = []  # (what, value): every request from the session
        self._pending: list = []
        self._takeoff_to: float | None = None
        self.params = dict(PARAMS)

    # -- the interface ----------------------------------------------------------------------

    def connect(self, timeout_s: float) -> VehicleIdentity:
        return self.script.vehicle

    def configure(self, profile, rates_hz, timeout_s: float) -> None:
        self.profile = profile
        self.sent.append(("streams", dict(rates_hz)))

    def poll(self, timeout_s: float) -> list:
        if self.silent:
            return []
        self._step()
        out, self._pending = self._pending, []
        return out

    def send_rates(self, time_boot_ms: int, rates_rad_s, thrust: float) -> None:
        self.thrust = float(thrust)

    def send_attitude(self, time_boot_ms: int, q_wxyz, thrust: float) -> None:
        self.thrust = float(thrust)

    def send_position(self, time_boot_ms: int, position_m, velocity_m_s, accel_m_s2, yaw_rad):
        self.thrust = float("nan")

    def tick(self, time_boot_ms: int) -> None:
        pass

    def stop_stream(self) -> None:
        self.sent.append(("stop_stream", None))
        self.thrust = 0.0

    def arm(self, arm: bool) -> None:
        self.sent.append(("arm", arm))
        ok = (self.script.arms if arm else self.script.disarms and self.detected_landed) or (
            not arm and not self.armed
        )
        if ok:
            self.armed = arm
        elif not arm:
            self.refused_disarms += 1
        result = mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
        self._pending.append(CommandAck(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, result))

    def request_mode(self, mode: Mode) -> None:
        self.sent.append(("mode", mode))
        ok = mode != Mode.OFFBOARD or self.script.enters_offboard
        if ok:
            self.mode = mode
        result = mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
        self._pending.append(CommandAck(mavlink2.MAV_CMD_DO_SET_MODE, result))

    def takeoff(self, height_m: float) -> None:
        self.sent.append(("takeoff", height_m))
        self._pending.append(CommandAck(mavlink2.MAV_CMD_NAV_TAKEOFF, mavlink2.MAV_RESULT_ACCEPTED))
        if self.script.takes_off:
            self._takeoff_to = -height_m

    def request_param(self, name: str) -> None:
        if name in self.params:
            self._pending.append(ParamValue(name, self.params[name]))

    def set_param(self, name: str, value: float) -> None:
        self.sent.append(("param", (name, value)))
        self.params[name] = value
        self._pending.append(ParamValue(name, value))

    @property
    def climb_rate_field(self) -> bool:
        """ArduPilot's default: SET_ATTITUDE_TARGET's thrust is a climb-rate request."""
        guided = self.profile_for_modes.name == "ardupilot"
        return guided and not int(self.params["GUID_OPTIONS"]) & GUID_OPTION_THRUST_AS_THRUST

    def heartbeat(self) -> None:
        pass

    def close(self) -> None:
        pass

    # -- the fake vehicle -------------------------------------------------------------------

    @property
    def on_ground(self) -> bool:
        return self.z_m >= 0.0 and self.script.ground_contact

    @property
    def detected_landed(self) -> bool:
        """What the land detector says (the truth where there is none)."""
        wait_s = self.script.land_detect_s
        if wait_s is None or not self.on_ground:
            return self.on_ground
        return self._ground_since is not None and self.t_s - self._ground_since >= wait_s

    def _step(self) -> None:
        self.t_s = round(self.t_s + FRAME_S, 6)
        for at, what in self.script.at_s.items():
            if abs(self.t_s - at) < FRAME_S / 2:
                self._happen(what)
        commanded = self.armed and self.mode == Mode.OFFBOARD
        if self._takeoff_to is not None and self.armed:
            self.vz_m_s = -1.0 if self.z_m > self._takeoff_to else 0.0
            if self.z_m <= self._takeoff_to:
                self._takeoff_to = None
        elif self.climb_rate_field and commanded and self.script.lifts:
            up = (self.thrust - 0.5) * 2.0  # of WPNAV_SPEED_UP above 0.5, _DN below
            speed_cm_s = self.params["WPNAV_SPEED_UP" if up > 0 else "WPNAV_SPEED_DN"]
            self.vz_m_s = -up * speed_cm_s / 100.0
        else:
            thrust = self.thrust if commanded and self.script.lifts else 0.0
            accel = GRAVITY_M_S2 * (1.0 - thrust / HOVER_THRUST)
            self.vz_m_s += accel * FRAME_S
        self.z_m += self.vz_m_s * FRAME_S
        if self.on_ground and self.z_m > 0.0:
            self.z_m, self.vz_m_s = 0.0, 0.0
        if not self.on_ground:
            self._ground_since = None
        elif self._ground_since is None:
            self._ground_since = self.t_s
        specific_z = -GRAVITY_M_S2 if self.on_ground else -GRAVITY_M_S2 * self.thrust / HOVER_THRUST
        p, v = np.array([self.north_m, 0.0, self.z_m]), np.array([0.0, 0.0, self.vz_m_s])
        ms = round(self.t_s * 1000)
        custom = self._custom_mode()
        self._pending.append(Heartbeat(custom, self.armed))
        if self.script.land_detect_s is not None:
            self._pending.append(LandedState(self.detected_landed))
        self._pending.append(SysStatus(self.script.prearm_ok))
        if self.script.home:
            self._pending.append(HomePosition(np.zeros(3)))
        self._pending.append(ImuSample(self.t_s, np.zeros(3), np.array([0.0, 0.0, specific_z])))
        if self.script.position:
            self._pending.append(PositionSample(self.t_s, p, v))
        self._pending.append(AttitudeSample(self.t_s, ms, LEVEL, np.zeros(3)))

    def _custom_mode(self) -> int:
        if self.mode == Mode.OTHER:
            return 0
        command, params = self.profile_for_modes.set_mode_command(self.mode)
        if self.profile_for_modes.name == "px4":
            from dmrac.protocols import px4

            main, sub = int(params[1]), int(params[2])
            mode = px4.mode_from_numbers(main, sub)
            return px4.encode_custom_mode(mode)
        return int(params[1])

    def _happen(self, what: str) -> None:
        if what == "disarm":
            self.armed = False
        elif what == "takeover":
            self.mode = Mode.HOLD
        elif what == "land":
            self.z_m, self.vz_m_s = 0.0, 0.0
            self.script.lifts = False
        elif what == "silence":
            self.silent = True
        elif what == "blown_away":
            self.north_m += BLOWN_AWAY_M
        else:
            raise ValueError(f"unknown scripted event {what!r}")
