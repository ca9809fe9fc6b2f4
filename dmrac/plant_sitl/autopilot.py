"""The autopilot emulation: the interface the Engine wires and the core both personalities share.

A *personality* plays one real autopilot's side of MAVLink and its mode logic:
:class:`dmrac.plant_sitl.px4_commander.Px4Commander` (PX4's commander and navigator, the
default) and :class:`dmrac.plant_sitl.ardupilot_copter.CopterModes` (ArduCopter's modes).
Both steer the same flight-control cascade of the vehicle model with the same targets
(:mod:`dmrac.plant_sitl.navigation`, the cascade's PositionTarget / AttitudeTarget); what
the Engine, the telemetry and the parameter service ask of one is :class:`Personality`.

The core (:class:`AutopilotCore`) holds what both need: the vehicle, the 50 Hz cycle, the
battery, home, the boot clock (position valid, ready to arm) and the estimator's local
frame, whose origin sits ``local_offset_ned`` below (NED) the true one: a local value is
the true value plus the offset, so a setpoint in the local frame is flown where the
autopilot's estimate says it is.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from dmrac.plant_sitl.battery import Battery
from dmrac.plant_sitl.endpoint import Peer
from dmrac.protocols.geo import Home
from dmrac.protocols.mavlink import mavlink2

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink2.MAV_RESULT_DENIED
UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
FAILED = mavlink2.MAV_RESULT_FAILED

UPDATE_PERIOD_S = 0.02  # commander / navigator cycle (simulated)
TEXT_REPEAT_S = 1.0  # the same complaint about a setpoint stream at most once a second (wall)

Notify = Callable[[str, int], None]
#: a command handler: the seven parameters and the request -> one MAV_RESULT, or several
#: results to be acknowledged in order (PX4's receiver acks DO_SET_MODE before the commander)
CommandHandler = Callable[[tuple[float, ...], Any], "int | tuple[int, ...]"]


class Personality(Protocol):
    """What the Engine, Telemetry and Plant use of an autopilot personality."""

    name: str  # "px4" | "ardupilot"
    mav_autopilot: int  # HEARTBEAT.autopilot
    statustext_needs_gcs: bool  # STATUSTEXT only to peers wants_statustext() names
    local_origin_offset: bool  # the local frame's origin is offset from the vehicle at rest
    local_needs_origin: bool  # LOCAL_POSITION_NED only once origin_valid
    params: Any  # dmrac.plant_sitl.parameters.ParamTable
    home_valid: bool
    origin_valid: bool

    @property
    def mode(self) -> Any: ...  # the personality's mode enum member

    @property
    def mode_name(self) -> str: ...

    @property
    def armed(self) -> bool: ...

    @property
    def landed_state(self) -> int: ...  # MAV_LANDED_STATE

    def heartbeat_fields(self) -> tuple[int, int, int]: ...  # base_mode, custom_mode, state

    def prearm_ok(self) -> bool: ...  # SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health

    def home_global(self) -> tuple[float, float, float]: ...

    def home_local(self) -> np.ndarray: ...

    def commands(self) -> dict[int, CommandHandler]: ...

    def check_command_int(self, msg) -> int | None: ...  # a refusal of a COMMAND_INT, or None

    def on_message(self, msg, peer: Peer) -> None: ...  # setpoints (for us), heartbeats, ...

    def on_set_mode(self, msg) -> tuple[int, ...]: ...  # SET_MODE -> DO_SET_MODE acks to send

    def handles(self) -> tuple[str, ...]: ...  # the message types on_message takes

    def wants_statustext(self, peer: Peer) -> bool: ...

    def update(self) -> None: ...


class Services(Protocol):
    """What a personality may ask of the telemetry (the Engine sets ``core.services``)."""

    def announce(self, name: str) -> None:
        """Send the message ``name`` (e.g. HOME_POSITION) to every peer now."""

    def set_rate_hz(self, link_index: int, names: tuple[str, ...], rate_hz: float) -> None:
        """Stream ``names`` on link ``link_index`` at ``rate_hz`` (0: off)."""


class AutopilotCore:
    """The vehicle, clock, battery, home and local frame a personality works on."""

    def __init__(
        self,
        sim,
        origin: Home,
        battery: Battery,
        stats: Counter,
        notify: Notify,
        local_offset_ned: np.ndarray,
    ):
        self.sim = sim
        self.origin = origin
        self.battery = battery
        self.stats = stats
        self._notify = notify
        self.local_offset_ned = np.asarray(local_offset_ned, dtype=float)
        self.home_ned = np.zeros(3)  # true frame
        self.home_valid = False
        self.origin_valid = False
        self._next_update_s = 0.0
        self._last_update_s = 0.0
        self._text_times: dict[str, float] = {}
        self.services: Services | None = None
        self.params: Any = None  # the personality's ParamTable

    def p(self, name: str) -> float:
        """A parameter's value now."""
        return self.params.get(name)

    @property
    def mode_name(self) -> str:
        return self.mode.name

    # -- the vehicle -----------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    @property
    def armed(self) -> bool:
        return bool(self.sim.armed)

    def position(self) -> np.ndarray:
        return np.array(self.sim.state.position_ned_m, dtype=float)

    def yaw(self) -> float:
        return float(self.sim.state.euler_rad[2])

    def landed(self) -> bool:
        return bool(self.sim.state.landed)

    def to_true(self, local_ned) -> np.ndarray:
        """A point of the estimator's local frame in the true frame (NaN components stay)."""
        return np.asarray(local_ned, dtype=float) - self.local_offset_ned

    def to_local(self, true_ned) -> np.ndarray:
        return np.asarray(true_ned, dtype=float) + self.local_offset_ned

    def home_global(self) -> tuple[float, float, float]:
        return self.origin.to_global(*self.home_ned)

    def home_local(self) -> np.ndarray:
        return self.to_local(self.home_ned)

    def set_home_here(self) -> None:
        self.home_ned = self.position()
        self.home_valid = True

    def engage(self, target) -> None:
        """Fly ``target`` (a cascade target) from the next step; None: idle / hold."""
        self.sim.set_target(target)

    def motors_on(self) -> None:
        self.sim.arm()

    def motors_off(self) -> None:
        self.sim.disarm()

    # -- messages --------------------------------------------------------------------------

    def notify(self, text: str, severity: int) -> None:
        self._notify(text, severity)

    def notify_rate_limited(self, text: str, severity: int) -> None:
        """``text``, unless the same text went out less than TEXT_REPEAT_S (wall) ago: a
        bad 50 Hz setpoint stream complains, it does not flood the link."""
        now = time.monotonic()
        if now - self._text_times.get(text, -math.inf) >= TEXT_REPEAT_S:
            self._text_times[text] = now
            self._notify(text, severity)

    def count_rejected(self, reason: str) -> None:
        self.stats["rejected_setpoints"] += 1
        self.stats["rejected_setpoints." + reason.split(":", 1)[0]] += 1

    # -- the cycle -------------------------------------------------------------------------

    def cycle_due(self) -> bool:
        """True once per UPDATE_PERIOD_S of simulated time; updates the battery then."""
        t = self.time_s
        if t < self._next_update_s:
            return False
        self._next_update_s = t + UPDATE_PERIOD_S
        self.battery.update(t - self._last_update_s, np.asarray(self.sim.state.motor_speed_rad_s))
        self._last_update_s = t
        return True


def attitude_target(q_wxyz, body_rates_rad_s, thrust: float):
    """The cascade's AttitudeTarget (imported lazily, see navigation.position_target)."""
    from dmrac.plant_sitl.model.targets import AttitudeTarget

    rates = None if body_rates_rad_s is None else np.asarray(body_rates_rad_s, dtype=float)
    q = None if q_wxyz is None else np.asarray(q_wxyz, dtype=float)
    return AttitudeTarget(q_wxyz=q, body_rates_rad_s=rates, thrust=float(thrust))


def rotate_xy(yaw_rad: float, vec) -> np.ndarray:
    """Rotate the horizontal part of ``vec`` by ``yaw_rad`` (heading frame -> NED); z stays."""
    out = np.array(vec, dtype=float)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out[0], out[1] = c * vec[0] - s * vec[1], s * vec[0] + c * vec[1]
    return out


def body_to_ned(q_wxyz, vec) -> np.ndarray:
    """Rotate the body-frame (FRD) vector ``vec`` into NED with the attitude ``q_wxyz``."""
    w, x, y, z = (float(v) for v in q_wxyz)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r @ np.asarray(vec, dtype=float)
