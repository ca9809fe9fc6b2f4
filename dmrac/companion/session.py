"""The flight session: a state machine stepped once per telemetry frame.

  connect -> heartbeat (the autopilot's profile) -> streams -> health -> stream
  -> arm -> offboard (PX4) | offboard -> arm (ArduPilot: GUIDED first)
  -> climb -> fly -> land -> disarm -> done

The machine is a table (:data:`PHASES`): one small handler per phase, which returns the
frame's command and moves to the next phase when its exit condition holds, and the
session-config key of the phase's timeout. Time limits count telemetry time, except connect
and telemetry silence, which are wall clock; a phase that outlasts its limit fails with a
:class:`SessionError` naming the step and what was missing.
Per frame, in this order (lockstep: everything for frame T goes out before its ack):
events -> EKF -> phase handler -> commands -> setpoint (or a bare tick) stamped with T.

Safety rules:
- An autopilot or vehicle without a profile is refused before anything is armed
  (``refused``); nothing is armed before the arming checks pass and home is known.
- OFFBOARD is requested only in the offboard step, and never again once reached: if the
  autopilot leaves it on its own (ground station, failsafe), the session stops commanding,
  records the event and only watches (``taken_over``).
- A flight that does not happen is never reported completed: a vehicle that disarms in
  the air (``disarmed``), does not leave the ground during the climb (``not_airborne``),
  is on the ground during the fly phase (``landed``) or flies away from its reference
  (``diverged``: ``session.max_position_error_m`` exceeded for DIVERGED_HOLD_S, or a
  vehicle that lifted and came back down during the climb) ends the session with that
  outcome.
- Watchdog: a control step that raises stops the stream for good (the autopilot's
  offboard-loss failsafe then acts, or the profile's fault mode is requested where the
  autopilot would hold the last setpoint); the MAVSDK backend also stops its own resend
  when no setpoint arrives (see its module).
- SIGINT/SIGTERM: request HOLD (or LAND), stop the stream, flush the record, exit 0.
- Every command is saturated and finite-checked before it is sent.

An impaired link (docs/architecture.md, "Impaired links"):
- Frames are taken by their own stamps: dt and the EKF's times are the autopilot's, never
  the arrival's. A frame not newer than the last one stepped (a duplicate, or overtaken) is
  dropped and counted (``stale_frames``); the EKF drops a late sample of any stream.
- A telemetry gap longer than the autopilot's setpoint timeout (PX4 COM_OF_LOSS_T,
  ArduPilot GUID_TIMEOUT) means its failsafe may have acted, and one setpoint would take
  PX4 back to OFFBOARD: no setpoint goes out until a HEARTBEAT received after the gap says
  the mode. The companion's: fly on (controller restarted); another: let go (``taken_over``);
  none within GAP_HEARTBEAT_WAIT_S: ``link_lost``.
- No valid estimate (the EKF's gap bound): no setpoint; in flight for ESTIMATE_WAIT_S:
  ``estimate_lost``. The controller restarts from the estimate when it is back.
- The loop's delay (TIMESYNC) is compensated: the control step sees the state predicted to
  the instant its command takes effect (:mod:`dmrac.companion.latency`).
"""

from __future__ import annotations

import gc
import math
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dmrac.companion.config import CompanionConfig
from dmrac.companion.estimator import Ekf, NavState
from dmrac.companion.hover_thrust import HoverThrustEstimator
from dmrac.companion.inner_loop import (
    AttitudeCommand,
    Command,
    FlightController,
    PositionCommand,
    RateCommand,
    check_finite,
)
from dmrac.companion.latency import LoopDelay, commanded_accel, predict
from dmrac.companion.link import Link, SigningError
from dmrac.companion.link_budget import LinkBudgetError, plan_streams
from dmrac.companion.oscillation import Oscillation, OscillationMonitor
from dmrac.companion.phases import AIRBORNE_PHASES, COMMANDING, Phase
from dmrac.companion.profiles import (
    AutopilotProfile,
    GuidedThrust,
    Mode,
    ProfileError,
    select_profile,
)
from dmrac.companion.record import OSCILLATION_EVENT, step_row
from dmrac.companion.telemetry import (
    AttitudeSample,
    CommandAck,
    Heartbeat,
    HomePosition,
    ImuSample,
    LandedState,
    ParamValue,
    PositionSample,
    StatusText,
    SysStatus,
    TimesyncReply,
)
from dmrac.companion.trajectories import (
    Hover,
    Reference,
    Segment,
    Shifted,
    Trajectory,
    Waypoints,
)
from dmrac.errors import UserError
from dmrac.protocols.ardupilot import GUID_OPTION_THRUST_AS_THRUST
from dmrac.protocols.mavlink import mavlink2
from dmrac.timers import HeldTimer

RESEND_S = 1.0  # commands without the wanted effect are repeated this often
HEARTBEAT_PERIOD_S = 1.0  # the companion's own HEARTBEAT
LANDED_HOLD_S = 1.0  # on-ground evidence must persist this long
DIVERGED_HOLD_S = 1.0  # a position error over session.max_position_error_m this long [s]
#: at rest on the ground: within this height [m] of the take-off point and this vertical
#: speed [m/s]
REST_HEIGHT_M = 0.15
REST_SPEED_M_S = 0.2
#: the descent aims this far [m] below the take-off point, so that it ends on the ground
LAND_BELOW_GROUND_M = 0.5
#: touchdown: once the descent's reference has reached the ground and the vehicle is within
#: this height [m] of it, the thrust is ramped to zero over TOUCHDOWN_RAMP_S [s], level. The
#: autopilot's land detector wants thrust below 70 % of hover on the ground; a controller
#: with integral or adaptive action (the heavy vehicle under pid or DMRAC) held hover thrust
#: there and hopped until the land timeout.
TOUCHDOWN_HEIGHT_M = 0.5
TOUCHDOWN_RAMP_S = 1.0
#: the parameters the flight depends on are waited for this long [s, telemetry time] once
#: the vehicle is otherwise ready; a missing one then takes its fallback (an event says so)
PARAM_WAIT_S = 5.0
#: the autopilot's take-off is done within this fraction of its height
TAKEOFF_REACHED = 0.9
NAV_TAKEOFF = mavlink2.MAV_CMD_NAV_TAKEOFF
#: at the end of the climb the vehicle must be this high [m] above the take-off point (or
#: half the climb, if that is less): lower, it never left the ground (a heavy vehicle
#: under a controller without integral action flies low, but flies)
AIRBORNE_HEIGHT_M = 0.3
#: in the climb, a vehicle still below AIRBORNE_HEIGHT_M and this far [m] below its
#: reference is taken as too heavy to lift off with the hover thrust it flies: with
#: ``hover_thrust_source = "estimate"`` that rises at TAKEOFF_RAMP_PER_S [1/s] until it
#: lifts (the end of the climb still aborts a vehicle that never does: ``not_airborne``)
TAKEOFF_LAG_M = 0.2
TAKEOFF_RAMP_PER_S = 0.1
ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
#: the autopilot's setpoint timeout [s] where its parameter was not read (PX4's default)
SETPOINT_TIMEOUT_S = 1.0
#: after a telemetry gap, a HEARTBEAT must tell the autopilot's mode within this [s]
GAP_HEARTBEAT_WAIT_S = 3.0
#: in flight without a valid estimate this long [s], the session lets go (LAND requested)
ESTIMATE_WAIT_S = 1.0
#: telemetry time between two TIMESYNC probes of the loop's delay [s]
DELAY_PROBE_PERIOD_S = 0.5
#: phases whose handlers fly or read the estimate (HEALTH waits for one itself)
NEEDS_ESTIMATE = (
    Phase.STREAM,
    Phase.ARM,
    Phase.OFFBOARD,
    Phase.TAKEOFF,
    Phase.CLIMB,
    Phase.FLY,
    Phase.LAND,
)


class SessionError(UserError):
    """A session step timed out or was refused; the message names the step and why."""


#: how a session ended; ``completed`` only for a flight flown from take-off to disarm
OUTCOMES = (
    "completed",  # took off, flew the trajectory, landed, disarmed
    "signal",  # SIGINT/SIGTERM: HOLD (or LAND) requested
    "taken_over",  # the autopilot (or a pilot) left the companion's mode
    "fault",  # the control step failed
    "disarmed",  # the vehicle disarmed during the flight
    "not_airborne",  # the vehicle did not leave the ground during the climb
    "landed",  # the vehicle was on the ground during the fly phase
    "refused",  # an autopilot or vehicle the companion has no profile for
    "link_lost",  # after a telemetry gap, no HEARTBEAT told the autopilot's mode
    "estimate_lost",  # in flight without a valid estimate for ESTIMATE_WAIT_S
    "diverged",  # the position error stayed over its bound, or the climb fell back down
    "error",  # a session step timed out or the link failed
)


@dataclass
class SessionResult:
    outcome: str  # one of OUTCOMES
    events: list[tuple[float, str]] = field(default_factory=list)
    fly_start_s: float | None = None
    fly_end_s: float | None = None
    overruns: int = 0
    steps: int = 0
    stale_frames: int = 0  # frames not newer than the last one stepped: dropped
    longest_frame_gap_s: float = 0.0  # between two frames stepped (telemetry time)
    link_gaps: int = 0  # gaps longer than the setpoint timeout (setpoints held back)
    no_estimate_frames: int = 0  # frames without a valid estimate where one was needed
    loop_delay_s: float = 0.0  # the loop's delay measured last (TIMESYNC)


@dataclass(frozen=True)
class Frame:
    """What a phase handler sees of one telemetry frame."""

    t_s: float  # telemetry time [s]
    dt_s: float  # since the previous frame [s] (0 on the first)
    nav: NavState | None  # the EKF's estimate (None until it has attitude and position)


@dataclass(frozen=True)
class PhaseRule:
    """One row of the state machine: the phase's handler, and the SessionConfig key of its
    time limit (None: no limit, e.g. while only watching)."""

    handler: Callable[[Session, Frame], Command | None]
    timeout_key: str | None = None


class Session:
    """Fly ``trajectory`` with ``controller`` over ``link``; ``record`` takes each step."""

    def __init__(
        self,
        cfg: CompanionConfig,
        link: Link,
        controller: FlightController,
        trajectory: Trajectory,
        record: Callable[[dict[str, float]], None] | None = None,
        on_step: Callable[[Phase, float, float], None] | None = None,
        hover_thrust: float | None = None,
    ):
        self.cfg = cfg
        self.link = link
        self.controller = controller
        self.trajectory = trajectory
        self.record = record or (lambda row: None)
        self.on_step = on_step or (lambda phase, t, err: None)
        self.hover_thrust = cfg.vehicle.hover_thrust if hover_thrust is None else hover_thrust
        self.ekf = Ekf(cfg.estimator)
        self.result = SessionResult("completed")
        self.profile: AutopilotProfile | None = None
        self.thrust = GuidedThrust("collective")
        self.phase = Phase.HEALTH
        self._phase_t: float | None = None  # telemetry time the phase began
        self._last_cmd_t = -math.inf
        self._mode = Mode.OTHER
        self._mode_name = "unknown"
        self._armed = False
        self._landed = False
        self._landed_known = False  # the autopilot reports a landed state (its detector)
        self._on_ground_timer = HeldTimer()  # on-ground evidence (fly phase, landing)
        self._diverged_timer = HeldTimer()  # the position error over its bound
        self._acks: dict[int, int] = {}
        self._texts: list[str] = []
        self._params: dict[str, float] = {}
        self._restore: dict[str, float] = {}  # parameters set for the flight, old values
        self._prearm_ok = False
        self._home = False
        self._ready_t: float | None = None  # when estimate, arming checks and home held
        self._offboard_reached = False
        self._segment: Trajectory | None = None
        self._seg_t0 = 0.0
        self._fly_t0 = 0.0
        self._touchdown: tuple[float, float] | None = None  # (t [s], thrust) at its start
        self._handed_over = False  # the touchdown is the autopilot's LAND mode
        self._last_cmd: Command | None = None
        self._hover_estimate: HoverThrustEstimator | None = None  # hover_thrust_source estimate
        self._ramped_from: float | None = None  # the take-off ramp's start, once it ran
        self._peak_height_m = 0.0  # the highest the vehicle has been above the take-off point
        self._ground_m = np.zeros(3)  # the take-off point, local NED
        self._t_prev: float | None = None
        self._ms_prev: int | None = None
        self._last_beat_t = -math.inf
        self._watch_until: float | None = None
        self._stop = threading.Event()
        self._ref: Reference | None = None
        self._delay = LoopDelay()
        # the autopilot controller's setpoints are the reference itself: nothing to predict
        self._predicts = cfg.controller.compensate_delay and cfg.controller.name != "autopilot"
        self._rate_tau_s = np.asarray(cfg.vehicle.rate_loop_time_constant_s, dtype=float)
        self._next_probe_t = -math.inf
        #: (in effect from [s], body rates or acceleration) of the commands sent: those in
        #: flight, for the prediction
        self._in_flight: deque[tuple[float, np.ndarray]] = deque()
        self._gap_at: float | None = None  # a gap held the setpoints back at this time
        self._mode_after_gap = False  # a HEARTBEAT came after that gap
        self._no_estimate_since: float | None = None
        self._restart_control = False  # the controller restarts from the next estimate
        ol = cfg.outer_loop
        self._rocking = OscillationMonitor(ol.oscillation_rate_rms_rad_s, ol.oscillation_window_s)
        self._limits_scaled = False  # the limit-cycle guard has scaled the limits

    # -- bookkeeping --------------------------------------------------------------------

    def _event(self, t: float, text: str) -> None:
        self.result.events.append((t, text))

    def _enter(self, phase: Phase, t: float) -> None:
        self._event(t, f"phase {self.phase.name} -> {phase.name}")
        self.phase = phase
        self._phase_t = t
        self._last_cmd_t = -math.inf

    def _waiting(self, t: float, missing: str) -> None:
        """The phase goes on waiting for ``missing``: fail once its time limit is past."""
        key = PHASES[self.phase].timeout_key
        assert key is not None, f"phase {self.phase.name} has no time limit"
        limit_s = getattr(self.cfg.session, key)
        if t - self._phase_t > limit_s:
            detail = f"; last STATUSTEXT: {self._texts[-1]!r}" if self._texts else ""
            step = self.phase.name.lower()
            raise SessionError(f"session step {step!r}: {missing} within {limit_s:g} s{detail}")

    def _resend_due(self, t: float) -> bool:
        if t - self._last_cmd_t >= RESEND_S:
            self._last_cmd_t = t
            return True
        return False

    # -- main loop ----------------------------------------------------------------------

    @property
    def last_t_s(self) -> float:
        """Telemetry time of the latest frame stepped (0 before the first)."""
        return self._t_prev or 0.0

    def request_stop(self, *_args) -> None:
        """SIGINT/SIGTERM handler (also callable from another thread)."""
        self._stop.set()

    def run(self) -> SessionResult:
        """Connect and fly; returns the outcome or raises SessionError / LinkError."""
        installed = []
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                installed.append((sig, signal.signal(sig, self.request_stop)))
        try:
            self._connect()
            # Start-up is over: what is alive now (modules, torch, the controller) lives for
            # the flight. Frozen, the cyclic GC's full collections no longer walk it; they
            # took tens of ms in the middle of a control step. (No collect() first: it
            # would cost as long once; start-up's few cycles stay, frozen.)
            gc.freeze()
            while self.phase != Phase.DONE:
                if not self._frame():
                    break
        finally:
            for sig, previous in installed:
                signal.signal(sig, previous)
            self._restore_params()
            self.controller.close()
        return self.result

    def _connect(self) -> None:
        """Connect, pick the autopilot's profile (or refuse it), ask for the streams."""
        s = self.cfg.session
        try:
            vehicle = self.link.connect(s.connect_timeout_s)
        except SigningError as exc:
            self._refuse(exc)
            raise
        self._event(0.0, f"heartbeat from {self.link.target}: {vehicle.describe()}")
        try:
            self.profile = select_profile(vehicle, self.cfg.autopilot.name)
        except ProfileError as exc:
            self._refuse(exc)
            raise
        self._event(0.0, f"autopilot profile {self.profile.name}")
        try:
            streams = plan_streams(self.profile, self.cfg.link, signed=self.link.signs)
        except LinkBudgetError as exc:
            self._refuse(exc)
            raise
        if streams.baud is not None:
            self._event(0.0, f"link budget: {streams.describe()}")
        try:
            self.link.configure(self.profile, streams.rates_hz, s.connect_timeout_s)
        except SigningError as exc:
            self._refuse(exc)
            raise
        self._event(0.0, f"MAVLink 2 signing: {self.link.signing_status()}")

    def _refuse(self, exc: Exception) -> None:
        """The vehicle is refused before anything is armed: the outcome, and why."""
        self.result.outcome = "refused"
        self._event(self.last_t_s, f"refused: {exc}")

    def _frame(self) -> bool:
        """One telemetry frame; False when the session is over."""
        silence = self.cfg.session.telemetry_timeout_s
        events = self.link.poll(silence)
        received = time.perf_counter()
        if not events or not isinstance(events[-1], AttitudeSample):
            raise SessionError(
                f"session step {self.phase.name.lower()!r}: no ATTITUDE_QUATERNION telemetry "
                f"frame for {silence:g} s (autopilot silent or link lost)"
            )
        sample: AttitudeSample = events[-1]
        t = sample.t_s
        if self._ms_prev is not None and sample.time_boot_ms <= self._ms_prev:
            # a duplicate, or overtaken by a newer one: not stepped (nor acked: the plant
            # waits for fresh frames only); what came with it is taken
            self.result.stale_frames += 1
            for ev in events[:-1]:
                self._handle(ev, self.last_t_s)
            return True
        # dt from the integer frame stamps: the same period gives the same float every time
        # (the controllers cache their discretisation per dt)
        dt = 0.0 if self._ms_prev is None else (sample.time_boot_ms - self._ms_prev) / 1000.0
        self.result.longest_frame_gap_s = max(self.result.longest_frame_gap_s, dt)
        for ev in events:
            self._handle(ev, t)
        if dt > self._setpoint_timeout_s() and self.phase in COMMANDING and self._offboard_reached:
            self._hold_after_gap(t, dt)
        if self._phase_t is None:
            self._phase_t = t
        nav = self.ekf.estimate(t)
        if self._stop.is_set() and self.phase not in (Phase.STOPPED, Phase.DONE):
            self._on_signal(t)
        cmd = self._advance(Frame(t, dt, nav))
        if t - self._last_beat_t >= HEARTBEAT_PERIOD_S:
            self.link.heartbeat()
            self._last_beat_t = t
        if t >= self._next_probe_t:  # before the ack: in lockstep it must count for this frame
            self.link.timesync(LoopDelay.stamp(sample.time_boot_ms))
            self._next_probe_t = t + DELAY_PROBE_PERIOD_S
        sent_thrust = math.nan
        if cmd is not None:
            sent_thrust = self._send(sample.time_boot_ms, cmd, nav)
        else:
            self.link.tick(sample.time_boot_ms)
        compute_ms = (time.perf_counter() - received) * 1e3
        if dt > 0:
            self._t_prev, self._ms_prev = t, sample.time_boot_ms
            if compute_ms > dt * 1e3:
                self.result.overruns += 1
        elif self._t_prev is None:
            self._t_prev, self._ms_prev = t, sample.time_boot_ms
        self.result.steps += 1
        self._record(t, nav, cmd, compute_ms, sent_thrust)
        if self._watch_until is not None and t >= self._watch_until:
            return False
        return True

    def _handle(self, ev, t: float) -> None:
        if isinstance(ev, ImuSample | PositionSample | AttitudeSample):
            self.ekf.push(ev)
        elif isinstance(ev, Heartbeat):
            if ev.custom_mode is None:
                self._mode = self.profile.mode_of_mavsdk(ev.flight_mode or "")
                self._mode_name = ev.flight_mode or "unknown"
            else:
                self._mode = self.profile.mode_of_heartbeat(ev.custom_mode)
                self._mode_name = self.profile.mode_name(ev.custom_mode)
            self._armed = ev.armed
            self._mode_after_gap = self._gap_at is not None
        elif isinstance(ev, CommandAck):
            self._acks[ev.command] = ev.result
        elif isinstance(ev, LandedState):
            self._landed = ev.on_ground
            self._landed_known = True
        elif isinstance(ev, StatusText):
            self._texts.append(ev.text)
            self._event(t, f"autopilot: {ev.text}")
        elif isinstance(ev, ParamValue):
            self._params[ev.name] = ev.value
        elif isinstance(ev, SysStatus):
            self._prearm_ok = ev.prearm_ok
        elif isinstance(ev, HomePosition):
            self._home = True
        elif isinstance(ev, TimesyncReply):
            self._delay.answer(ev.ts1_ns, ev.tc1_ns)
            self.result.loop_delay_s = self._delay.value_s

    def _setpoint_timeout_s(self) -> float:
        """How long the autopilot goes without a setpoint before its failsafe acts [s]."""
        value = self._params.get(self.profile.setpoint_timeout_param)
        return value if value is not None and value > 0.0 else SETPOINT_TIMEOUT_S

    def _hold_after_gap(self, t: float, gap_s: float) -> None:
        self.result.link_gaps += 1
        self._gap_at, self._mode_after_gap = t, False
        self._event(
            t,
            f"telemetry gap of {gap_s:.2f} s (longer than the autopilot's setpoint timeout): "
            "no setpoint until a HEARTBEAT says its mode",
        )

    # -- the state machine --------------------------------------------------------------

    def _advance(self, f: Frame) -> Command | None:
        if self.phase in COMMANDING and self._offboard_reached:
            expected = (Mode.OFFBOARD, Mode.LAND) if self._handed_over else (Mode.OFFBOARD,)
            disarmed_at_end = self.phase == Phase.DISARM and not self._armed
            if self._mode not in expected and not disarmed_at_end:
                self._taken_over(f.t_s)
                return None
            if not self._armed and self.phase in AIRBORNE_PHASES and not self._on_ground_now(f):
                self._abort(f.t_s, "disarmed", f"the vehicle disarmed in the air ({self._where()})")
                return None
            if self._gap_at is not None and not self._flies_on_after_gap(f.t_s):
                return None
        if f.nav is None and self.phase in NEEDS_ESTIMATE:
            return self._without_estimate(f)
        if self._no_estimate_since is not None:
            self._event(f.t_s, "estimate valid again")
            self._no_estimate_since = None
        return PHASES[self.phase].handler(self, f)

    def _flies_on_after_gap(self, t: float) -> bool:
        """After a gap: True once a HEARTBEAT since says the companion's mode (the mode check
        before this one lets go on any other); False meanwhile (no setpoint)."""
        if self._mode_after_gap:
            self._event(t, f"after the gap the autopilot is in {self._mode_name}: flying on")
            self._gap_at = None
            self._restart_control = True
            return True
        if t - self._gap_at > GAP_HEARTBEAT_WAIT_S:
            self._abort(
                t,
                "link_lost",
                f"no HEARTBEAT within {GAP_HEARTBEAT_WAIT_S:g} s after a telemetry gap",
            )
        return False

    def _without_estimate(self, f: Frame) -> Command | None:
        """No valid estimate where a phase needs one: nothing is flown on it."""
        self.result.no_estimate_frames += 1
        if self._no_estimate_since is None:
            self._no_estimate_since = f.t_s
            self._event(f.t_s, "no valid estimate (a measurement gap): nothing flown on it")
        if self.phase not in COMMANDING:
            return self.controller.idle_command()  # on the ground: the idle stream goes on
        self._restart_control = True
        if f.t_s - self._no_estimate_since > ESTIMATE_WAIT_S:
            self._abort(f.t_s, "estimate_lost", f"no valid estimate for {ESTIMATE_WAIT_S:g} s")
        return None

    def _health(self, f: Frame) -> Command:
        """Wait for a valid estimate, passing arming checks, home, and the parameters the
        flight depends on (each missing one falls back after PARAM_WAIT_S). Idle setpoints
        stream meanwhile: PX4 left in OFFBOARD from an earlier flight counts its arming
        checks as failing until setpoints arrive; a disarmed vehicle ignores them."""
        t = f.t_s
        wanted = self._wanted_params()
        missing_params = [name for name in wanted if name not in self._params]
        if missing_params and self._resend_due(t):
            for name in missing_params:
                self.link.request_param(name)
        ready = f.nav is not None and self._prearm_ok and self._home
        if ready and self._ready_t is None:
            self._ready_t = t
        if not ready:
            self._ready_t = None
        elif not missing_params or t - self._ready_t >= PARAM_WAIT_S:
            if self._set_up_flight(t, missing_params):
                self._enter(Phase.STREAM, t)
            return self.controller.idle_command()
        if f.nav is None:
            missing = "no valid local position (LOCAL_POSITION_NED + attitude)"
        elif not self._prearm_ok:
            missing = "the autopilot's arming checks did not pass (SYS_STATUS PREARM_CHECK)"
        elif not self._home:
            missing = "no home position (HOME_POSITION: no position fix or EKF origin)"
        else:
            missing = f"no PARAM_VALUE for {', '.join(missing_params)}"
        self._waiting(t, missing)
        return self.controller.idle_command()

    def _wanted_params(self) -> tuple[str, ...]:
        names = self.profile.flight_params
        if self.cfg.vehicle.hover_thrust_source != "config":
            names = (self.profile.hover_thrust_param, *names)
        return names

    def _set_up_flight(self, t: float, missing: list[str]) -> bool:
        """Hover thrust and thrust meaning from the parameters; False while a parameter the
        config consented to set has not been echoed yet."""
        p = self.profile
        for name in missing:
            self._event(t, f"no PARAM_VALUE for {name}: flying without it")
        if self.cfg.vehicle.hover_thrust_source != "config":
            value = self._params.get(p.hover_thrust_param)
            if value is not None and 0.0 < value < 1.0:
                self.hover_thrust = value
                self._event(t, f"hover thrust {value:.4f} from {p.hover_thrust_param}")
            else:
                self._event(
                    t,
                    f"hover thrust {self.hover_thrust:.4f} from the config "
                    f"({p.hover_thrust_param} = {value!r} unusable)",
                )
        self.controller.set_hover_thrust(self.hover_thrust)
        want_thrust = self.cfg.autopilot.guided_thrust == "thrust"
        if want_thrust and "GUID_OPTIONS" in p.flight_params and "GUID_OPTIONS" in self._params:
            options = int(self._params["GUID_OPTIONS"])
            if not options & GUID_OPTION_THRUST_AS_THRUST:
                if "GUID_OPTIONS" not in self._restore:
                    self._restore["GUID_OPTIONS"] = float(options)
                    self._event(t, "GUID_OPTIONS: setting bit 3 (thrust) for the flight")
                if self._resend_due(t):
                    self.link.set_param(
                        "GUID_OPTIONS", float(options | GUID_OPTION_THRUST_AS_THRUST)
                    )
                self._waiting(t, "no echo of GUID_OPTIONS with bit 3 set")
                return False
        self.thrust = p.guided_thrust(self._params, want_thrust)
        self._event(t, f"thrust field: {self.thrust.meaning}")
        self._hover_estimate, self._ramped_from = None, None
        if self.cfg.vehicle.hover_thrust_source == "estimate":
            if self.controller.name == "autopilot":
                self._event(t, "hover thrust not estimated: the autopilot flies its own thrust")
            elif self.thrust.meaning == "climb_rate":
                self._event(t, "hover thrust not estimated: the thrust field is a climb rate")
            else:
                tau_s = self.cfg.vehicle.hover_thrust_time_constant_s
                self._hover_estimate = HoverThrustEstimator(self.hover_thrust, tau_s)
                self._event(t, f"hover thrust estimated in flight from {self.hover_thrust:.4f}")
        return True

    def _height_m(self, position_m: np.ndarray) -> float:
        """Height [m] of a local NED position above the take-off point."""
        return float(self._ground_m[2] - position_m[2])

    def _estimate_hover_thrust(self, nav: NavState, dt_s: float) -> None:
        """Airborne in the climb or the fly phase: the last collective sent and the specific
        force it made refine the hover thrust the controller maps with."""
        est = self._hover_estimate
        if est is None or self.phase not in (Phase.CLIMB, Phase.FLY) or self._last_cmd is None:
            return
        height_m = self._height_m(nav.position_m)
        if height_m < AIRBORNE_HEIGHT_M:  # the ground carries part of the weight: no sample
            # a vehicle that has lifted and comes back down is not short of thrust: no ramp
            lifted = self._peak_height_m >= AIRBORNE_HEIGHT_M
            if self.phase is Phase.CLIMB and not lifted and self._lags_take_off(height_m):
                if self._ramped_from is None:
                    self._ramped_from = est.value
                    self._event(
                        self.last_t_s,
                        f"take-off: {max(height_m, 0.0):.2f} m up, below the climb's "
                        f"reference: hover thrust raised from {est.value:.4f} until the "
                        "vehicle lifts",
                    )
                self.controller.set_hover_thrust(est.ramp(TAKEOFF_RAMP_PER_S, dt_s))
            return
        if self._ramped_from is not None:
            self._event(
                self.last_t_s,
                f"airborne at hover thrust {est.value:.4f} (raised from {self._ramped_from:.4f})",
            )
            self._ramped_from = None
        value = est.update(self._last_cmd.thrust, -float(nav.specific_force_m_s2[2]), dt_s)
        self.controller.set_hover_thrust(value)

    def _watch_rocking(self, t: float, nav: NavState) -> None:
        """The limit-cycle guard, airborne in the climb and the fly phase: a rocking is
        reported, and the first one scales the thrust mapping's limits."""
        if self.phase not in (Phase.CLIMB, Phase.FLY) or self.controller.name == "autopilot":
            return
        if self._height_m(nav.position_m) < AIRBORNE_HEIGHT_M:
            return
        found = self._rocking.update(t, nav.rates_rad_s)
        if found is not None:
            self._event(t, OSCILLATION_EVENT + self._answer_rocking(found))

    def _answer_rocking(self, found: Oscillation) -> str:
        ol = self.cfg.outer_loop
        seen = (
            f"roll/pitch rates {found.rms_rad_s:.2f} rad/s RMS over the last "
            f"{ol.oscillation_window_s:g} s at {found.frequency_hz:.2f} Hz (the guard's bound "
            f"{ol.oscillation_rate_rms_rad_s:g} rad/s)"
        )
        if self._limits_scaled or ol.oscillation_limit_scale >= 1.0:
            return seen + "; limits as they are"
        self._limits_scaled = True
        mapping = self.controller.scale_limits(ol.oscillation_limit_scale)
        return (
            f"{seen}; tilt limit {ol.max_tilt_deg:g} -> "
            f"{math.degrees(mapping.max_tilt_rad):.1f} deg, horizontal acceleration "
            f"{ol.max_accel_m_s2[0]:g} -> {mapping.max_accel_h_m_s2:.2f} m/s^2 for the rest of "
            "the flight (the autopilot's attitude response is slower than the loops assume: "
            "docs/results.md)"
        )

    def _lags_take_off(self, height_m: float) -> bool:
        """The climb's reference is TAKEOFF_LAG_M or more above the vehicle's height."""
        ref = self._ref
        return ref is not None and self._height_m(ref.position_m) - height_m >= TAKEOFF_LAG_M

    def _stream(self, f: Frame) -> Command:
        """Stream ground setpoints for a while before the offboard mode is asked for."""
        if f.t_s - self._phase_t >= self.cfg.session.stream_before_offboard_s:
            self._ground_m = f.nav.position_m.copy()
            self._event(f.t_s, f"take-off point {np.round(self._ground_m, 3).tolist()} m (NED)")
            nxt = Phase.OFFBOARD if self.profile.offboard_before_arm else Phase.ARM
            self._enter(nxt, f.t_s)
        return self.controller.idle_command()

    def _arm(self, f: Frame) -> Command | None:
        if self._armed:
            if self._offboard_reached:  # the mode came first (ArduPilot's GUIDED)
                return self._lift_off(f)
            self._enter(Phase.OFFBOARD, f.t_s)
        else:
            if self._offboard_reached and self._mode != Mode.OFFBOARD:
                raise SessionError(
                    f"session step 'arm': the autopilot left {self._offboard_name()} before "
                    f"arming (now {self._mode_name})"
                )
            if self._resend_due(f.t_s):
                self.link.arm(True)
            self._waiting(f.t_s, self._why("no armed HEARTBEAT", ARM_DISARM))
        return self.controller.idle_command()

    def _offboard(self, f: Frame) -> Command | None:
        if self._mode == Mode.OFFBOARD:
            self._offboard_reached = True
            if not self._armed:  # the mode before arming (ArduPilot)
                self._enter(Phase.ARM, f.t_s)
                return self.controller.idle_command()
            return self._lift_off(f)
        if not self._armed and not self.profile.offboard_before_arm:
            raise SessionError(
                f"session step 'offboard': the vehicle disarmed before {self._offboard_name()}"
            )
        if self._resend_due(f.t_s):
            self.link.request_mode(Mode.OFFBOARD)
        self._waiting(f.t_s, self._why(f"no {self._offboard_name()} HEARTBEAT", SET_MODE))
        return self.controller.idle_command()

    def _lift_off(self, f: Frame) -> Command | None:
        """Armed in the companion's mode: climb, or let the autopilot take off first."""
        if not self.profile.takes_off_itself:
            self._start_climb(f.t_s, f.nav)
            return self._control(f)
        self._enter(Phase.TAKEOFF, f.t_s)
        return self._takeoff(f)

    def _takeoff_height_m(self) -> float:
        return -float(self.trajectory.start_m[2])  # the (unshifted) trajectory's start

    def _takeoff(self, f: Frame) -> None:
        """The autopilot's own take-off to the trajectory's height; no setpoints meanwhile
        (ArduCopter's GUIDED would leave its take-off for an attitude target)."""
        t, target_m = f.t_s, self._takeoff_height_m()
        height_m = self._height_m(f.nav.position_m)
        if height_m >= TAKEOFF_REACHED * target_m:
            self._event(t, f"take-off done: {height_m:.2f} m")
            self._start_climb(t, f.nav)
            return None
        if self._acks.get(NAV_TAKEOFF) != mavlink2.MAV_RESULT_ACCEPTED and self._resend_due(t):
            self.link.takeoff(target_m)
        if t - self._phase_t > self.cfg.session.takeoff_timeout_s:
            why = self._why(f"no take-off to {target_m:.2f} m ({height_m:.2f} m)", NAV_TAKEOFF)
            self._abort(t, "not_airborne", f"{why} within {self.cfg.session.takeoff_timeout_s:g} s")
        return None

    def _climb(self, f: Frame) -> Command | None:
        climbed_m = self._height_m(f.nav.position_m)
        self._peak_height_m = max(self._peak_height_m, climbed_m)
        if f.t_s - self._seg_t0 >= self._segment.duration_s:
            planned_m = self._height_m(self.trajectory.start_m)
            if climbed_m < min(AIRBORNE_HEIGHT_M, 0.5 * planned_m):
                peak_m = self._peak_height_m
                if peak_m >= AIRBORNE_HEIGHT_M:  # it flew, and could not stay up
                    self._abort(
                        f.t_s,
                        "diverged",
                        f"the vehicle climbed to {peak_m:.2f} m above the take-off point, then "
                        f"came down to {climbed_m:.2f} m of {planned_m:.2f} m during the climb",
                    )
                    return None
                self._abort(
                    f.t_s,
                    "not_airborne",
                    f"the vehicle did not climb: {climbed_m:.2f} m of {planned_m:.2f} m above "
                    "the take-off point at the end of the climb",
                )
                return None
            self._fly_t0 = f.t_s
            self.result.fly_start_s = f.t_s
            self._enter(Phase.FLY, f.t_s)
        return self._control(f)

    def _fly(self, f: Frame) -> Command | None:
        if self._landed_for(f.t_s):
            self._abort(f.t_s, "landed", "the vehicle is on the ground during the fly phase")
            return None
        if self._diverged(f.t_s, f.nav):
            return None
        if f.t_s - self._fly_t0 >= self.trajectory.duration_s:
            self.result.fly_end_s = f.t_s
            self._start_land(f.t_s, f.nav)
        return self._control(f)

    def _diverged(self, t: float, nav: NavState) -> bool:
        """The estimate has been farther than session.max_position_error_m from the
        reference (the last step's) for DIVERGED_HOLD_S: abort (``diverged``)."""
        bound_m = self.cfg.session.max_position_error_m
        error_m = (
            0.0
            if self._ref is None
            else float(np.linalg.norm(nav.position_m - self._ref.position_m))
        )
        if self._diverged_timer.held_s(error_m > bound_m, t) < DIVERGED_HOLD_S:
            return False
        why = f"position error over {bound_m:g} m for {DIVERGED_HOLD_S:g} s (now {error_m:.2f} m)"
        self._abort(t, "diverged", why)
        return True

    def _land(self, f: Frame) -> Command | None:
        t, nav = f.t_s, f.nav
        if self._on_ground(t, nav):
            self._enter(Phase.DISARM, t)
            return self.controller.idle_command()
        self._waiting(t, "no touchdown (landed state or rest)")
        if self._handed_over:
            if self._mode != Mode.LAND and self._resend_due(t):
                self.link.request_mode(Mode.LAND)
            return None
        if self._touchdown is None and self._touching_down(t, nav):
            thrust = 0.0 if self._last_cmd is None else self._last_cmd.thrust
            if not math.isfinite(thrust):  # the autopilot chose it: ramp from hover
                thrust = self.controller.hover_thrust
            self._touchdown = (t, thrust)
            self._event(t, "touchdown: thrust ramped down")
        if self._touchdown is not None:
            return self._ramp_down(t)
        return self._control(f)

    def _disarm(self, f: Frame) -> Command | None:
        if not self._armed:
            self._enter(Phase.DONE, f.t_s)
            return None
        if self._resend_due(f.t_s):
            self.link.arm(False)
        self._waiting(f.t_s, self._why("no disarmed HEARTBEAT", ARM_DISARM))
        return None if self._handed_over else self.controller.idle_command()

    def _watch(self, f: Frame) -> None:
        """TAKEN_OVER, FAULT, STOPPED, ABORTED: only record what the vehicle does."""
        return None

    def _why(self, missing: str, command: int) -> str:
        result = self._acks.get(command)
        return missing if result is None else f"{missing} (COMMAND_ACK result {result})"

    def _offboard_name(self) -> str:
        return "GUIDED" if self.profile.name == "ardupilot" else "OFFBOARD"

    def _where(self) -> str:
        return f"phase {self.phase.name.lower()}, mode {self._mode_name}"

    def _on_ground_now(self, f: Frame) -> bool:
        """On the ground this frame: the landed state, or resting at the take-off height."""
        if self._landed:
            return True
        if f.nav is None:
            return False
        return self._resting(f.nav)

    def _landed_for(self, t: float) -> bool:
        """The autopilot's landed state has said ON_GROUND for LANDED_HOLD_S."""
        return self._on_ground_timer.held_s(self._landed, t) >= LANDED_HOLD_S

    # -- segments of the flight -----------------------------------------------------------

    def _start_climb(self, t: float, nav: NavState) -> None:
        """Take off: the trajectory is flown relative to the take-off point from now on."""
        s = self.cfg.session
        self.trajectory = Shifted(self.trajectory, self._ground_m)
        p0 = nav.position_m.copy()
        self._peak_height_m = self._height_m(p0)
        start = self.trajectory.start_m
        above = np.array([p0[0], p0[1], start[2]])
        climb = Waypoints(np.array([p0, above, start]), s.climb_speed_m_s, self.trajectory.yaw_rad)
        self._segment = _Then(climb, Hover(start, s.climb_settle_s, self.trajectory.yaw_rad))
        self._seg_t0 = t
        self.controller.reset(nav, self._segment.reference(0.0))
        self._enter(Phase.CLIMB, t)

    def _start_land(self, t: float, nav: NavState) -> None:
        p0 = nav.position_m.copy()
        below = np.array([p0[0], p0[1], self._ground_m[2] + LAND_BELOW_GROUND_M])
        self._segment = Segment.at_speed(
            p0, below, self.cfg.session.land_speed_m_s, self.trajectory.yaw_rad
        )
        self._seg_t0 = t
        self._on_ground_timer.reset()
        self._enter(Phase.LAND, t)
        if self.profile.lands_in_mode:
            self._handed_over = True
            self._event(t, "the autopilot's LAND mode lands the vehicle")
            self.link.request_mode(Mode.LAND)
            self._last_cmd_t = t

    def _touching_down(self, t: float, nav: NavState) -> bool:
        assert self._segment is not None
        height_m = self._height_m(nav.position_m)
        return t - self._seg_t0 >= self._segment.duration_s and height_m < TOUCHDOWN_HEIGHT_M

    def _ramp_down(self, t: float) -> Command:
        """Level (yaw held), thrust from its value at touchdown down to zero."""
        assert self._touchdown is not None
        self._ref = self._reference(t)
        t0, thrust = self._touchdown
        thrust *= max(0.0, 1.0 - (t - t0) / TOUCHDOWN_RAMP_S)
        return self.controller.level_command(thrust, self.trajectory.yaw_rad)

    def _resting(self, nav: NavState) -> bool:
        return (
            abs(nav.position_m[2] - self._ground_m[2]) < REST_HEIGHT_M
            and abs(nav.velocity_m_s[2]) < REST_SPEED_M_S
        )

    def _on_ground(self, t: float, nav: NavState) -> bool:
        """Touched down for LANDED_HOLD_S: by the autopilot's landed state where it reports
        one (PX4 refuses to disarm before its land detector agrees, and a height estimate
        that drifted can look like rest while still descending), else at rest."""
        on_ground = self._landed if self._landed_known else self._resting(nav)
        return self._on_ground_timer.held_s(on_ground, t) >= LANDED_HOLD_S

    def _reference(self, t: float) -> Reference:
        if self.phase == Phase.FLY:
            return self.trajectory.reference(t - self._fly_t0)
        return self._segment.reference(t - self._seg_t0)

    def _control(self, f: Frame) -> Command | None:
        """The guarded control step: a raise stops the stream for good (watchdog)."""
        t = f.t_s
        self._ref = self._reference(t)
        dt = f.dt_s if f.dt_s > 0.0 else self.cfg.adaptive.dt
        if self._restart_control:  # after a gap: from the estimate now, not across the gap
            self.controller.reset(f.nav, self._ref)
            self._in_flight.clear()
            self._restart_control = False
            dt = self.cfg.adaptive.dt
            self._event(t, "controller restarted from the estimate")
        nav, ref = f.nav, self._ref
        self._estimate_hover_thrust(nav, dt)
        self._watch_rocking(t, nav)
        horizon_s = self._delay.value_s if self._predicts else 0.0
        while len(self._in_flight) > 1 and self._in_flight[1][0] <= t:
            self._in_flight.popleft()  # superseded before now
        rates = self.cfg.controller.configuration == "attitude"  # else attitude commands
        if horizon_s > 0.0:
            tau = self._rate_tau_s
            if rates:
                nav = predict(nav, horizon_s, tau, rate_commands=self._in_flight)
            else:
                nav = predict(nav, horizon_s, tau, accel_commands=self._in_flight)
            ref = self._reference(t + horizon_s)
        try:
            cmd = self.controller.step(nav, ref, dt)
            check_finite(cmd)
            self._last_cmd = cmd
            if isinstance(cmd, RateCommand):
                self._in_flight.append((t + horizon_s, np.asarray(cmd.rates_rad_s, float)))
            elif isinstance(cmd, AttitudeCommand):
                value = commanded_accel(cmd.q_wxyz, cmd.thrust, self.controller.hover_thrust)
                self._in_flight.append((t + horizon_s, value))
        except Exception as exc:
            self.link.stop_stream()
            self._event(t, f"control step failed, stream stopped: {exc!r}")
            self._event(t, traceback.format_exc(limit=3))
            if self.profile.fault_mode is not None:
                self.link.request_mode(self.profile.fault_mode)
                self._event(t, f"requested {self.profile.fault_mode.name}")
            self.result.outcome = "fault"
            self._enter(Phase.FAULT, t)
            self._watch_until = t + self.cfg.session.after_takeover_s
            return None
        return cmd

    # -- leaving the flight ---------------------------------------------------------------

    def _taken_over(self, t: float) -> None:
        self.link.stop_stream()
        self._event(t, f"autopilot left OFFBOARD (now {self._mode_name}): stopped commanding")
        self.result.outcome = "taken_over"
        self._enter(Phase.TAKEN_OVER, t)
        self._watch_until = t + self.cfg.session.after_takeover_s

    def _abort(self, t: float, outcome: str, why: str) -> None:
        """The flight did not happen as commanded: stop commanding, let the autopilot land
        an armed vehicle, watch, and end with ``outcome``."""
        self.link.stop_stream()
        self._event(t, f"{outcome}: {why}")
        if self._armed:
            self.link.request_mode(Mode.LAND)
            self._event(t, "requested LAND")
        self.result.outcome = outcome
        self._enter(Phase.ABORTED, t)
        self._watch_until = t + self.cfg.session.after_takeover_s

    def _on_signal(self, t: float) -> None:
        action = Mode.LAND if self.cfg.session.on_signal == "land" else Mode.HOLD
        if self._offboard_reached and self.phase in COMMANDING:
            self.link.request_mode(action)
            self._event(t, f"signal: requested {action.name}, stream stopped")
        else:
            self._event(t, "signal: stream stopped before the vehicle was under control")
        self.link.stop_stream()
        self.result.outcome = "signal"
        self._enter(Phase.STOPPED, t)
        self._watch_until = t  # this frame is the last

    def _restore_params(self) -> None:
        """Put back what the flight set (best effort: the link may be gone)."""
        for name, value in self._restore.items():
            try:
                self.link.set_param(name, value)
                self._event(self.last_t_s, f"{name} restored to {value:g}")
            except Exception as exc:  # the outcome must not be masked by the restore
                self._event(self.last_t_s, f"{name} not restored ({exc!r}): set it to {value:g}")
        self._restore.clear()

    def _thrust_field(self, cmd: Command, nav: NavState | None) -> float:
        """The command's collective as the autopilot's thrust field means it."""
        if self.thrust.meaning == "collective":
            return cmd.thrust
        q = cmd.q_wxyz if isinstance(cmd, AttitudeCommand) else None
        if q is None and nav is not None:
            q = nav.q_wxyz
        ref, height_error_m, climb_m_s = self._ref, 0.0, 0.0
        if ref is not None and nav is not None and self.phase in COMMANDING:
            height_error_m = float(nav.position_m[2] - ref.position_m[2])
            climb_m_s = -float(ref.velocity_m_s[2])
        if self._touchdown is not None:
            climb_m_s, height_error_m = -self.cfg.session.land_speed_m_s, 0.0
        return self.thrust.field(cmd.thrust, q, height_error_m, climb_m_s)

    def _send(self, time_boot_ms: int, cmd: Command, nav: NavState | None) -> float:
        """Send ``cmd``; returns the thrust field sent."""
        if isinstance(cmd, PositionCommand):
            self.link.send_position(
                time_boot_ms, cmd.position_m, cmd.velocity_m_s, cmd.accel_m_s2, cmd.yaw_rad
            )
            return math.nan
        thrust = self._thrust_field(cmd, nav)
        if isinstance(cmd, RateCommand):
            self.link.send_rates(time_boot_ms, cmd.rates_rad_s, thrust)
        else:
            self.link.send_attitude(time_boot_ms, cmd.q_wxyz, thrust)
        return thrust

    def _record(
        self,
        t: float,
        nav: NavState | None,
        cmd: Command | None,
        compute_ms: float,
        sent_thrust: float,
    ) -> None:
        commanding = self.phase in COMMANDING
        ref = self._ref if commanding else None
        row = step_row(
            t,
            self.phase,
            compute_ms,
            cmd=cmd,
            commanding=commanding,
            armed=self._armed,
            offboard=self._mode == Mode.OFFBOARD,
            nav=nav,
            ref=ref,
            attitude_target=self.controller.target if commanding else None,
            internals=self.controller.internals() if commanding else None,
            ekf=self.ekf.counters,
            overruns=self.result.overruns,
        )
        if self.thrust.meaning != "collective":
            row["sent_thrust"] = sent_thrust
        row["hover_thrust"] = self.controller.hover_thrust
        err = math.nan
        if nav is not None and ref is not None:
            err = float(np.linalg.norm(nav.position_m - ref.position_m))
        self.record(row)
        self.on_step(self.phase, t, err)


#: the state machine: each phase's handler and the SessionConfig key of its time limit
PHASES: dict[Phase, PhaseRule] = {
    Phase.HEALTH: PhaseRule(Session._health, "health_timeout_s"),
    Phase.STREAM: PhaseRule(Session._stream),
    Phase.ARM: PhaseRule(Session._arm, "arm_timeout_s"),
    Phase.OFFBOARD: PhaseRule(Session._offboard, "offboard_timeout_s"),
    Phase.CLIMB: PhaseRule(Session._climb),
    Phase.FLY: PhaseRule(Session._fly),
    Phase.LAND: PhaseRule(Session._land, "land_timeout_s"),
    Phase.DISARM: PhaseRule(Session._disarm, "disarm_timeout_s"),
    Phase.TAKEN_OVER: PhaseRule(Session._watch),
    Phase.FAULT: PhaseRule(Session._watch),
    Phase.STOPPED: PhaseRule(Session._watch),
    Phase.ABORTED: PhaseRule(Session._watch),
    Phase.TAKEOFF: PhaseRule(Session._takeoff),
}


class _Then(Trajectory):
    """``first`` then ``second`` (the climb, then a settling hover at the start)."""

    def __init__(self, first: Trajectory, second: Trajectory):
        self.first, self.second = first, second
        self.duration_s = first.duration_s + second.duration_s
        self.yaw_rad = first.yaw_rad

    def reference(self, t_s: float) -> Reference:
        if t_s < self.first.duration_s:
            return self.first.reference(t_s)
        return self.second.reference(t_s - self.first.duration_s)
