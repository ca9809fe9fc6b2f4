"""The flight session: a state machine stepped once per telemetry frame.

  connect -> heartbeat -> health -> stream -> arm -> offboard -> climb -> fly -> land
  -> disarm -> done

Each step has a timeout (telemetry time, except connect and telemetry silence, which are
wall clock) and fails with a :class:`SessionError` naming the step and what was missing.
Per frame, in this order (lockstep: everything for frame T goes out before its ack):
events -> EKF -> phase logic -> commands -> setpoint (or a bare tick) stamped with T.

Safety rules:
- OFFBOARD is requested only in the offboard step, and never again once reached: if the
  autopilot leaves it on its own (ground station, failsafe), the session stops commanding,
  records the event and only watches (``taken_over``).
- Watchdog: a control step that raises stops the stream for good (the autopilot's
  offboard-loss failsafe then acts); the MAVSDK backend also stops its own resend when no
  setpoint arrives (see its module).
- SIGINT/SIGTERM: request HOLD (or LAND), stop the stream, flush the record, exit 0.
- Every command is saturated and finite-checked before it is sent.
"""

from __future__ import annotations

import enum
import functools
import gc
import math
import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dmrac.companion.config import CompanionConfig
from dmrac.companion.estimator import Ekf, NavState
from dmrac.companion.inner_loop import AttitudeCommand, Command, FlightController, RateCommand
from dmrac.companion.link import Link
from dmrac.companion.profiles import Mode
from dmrac.companion.telemetry import (
    AttitudeSample,
    CommandAck,
    Heartbeat,
    ImuSample,
    LandedState,
    ParamValue,
    PositionSample,
    StatusText,
)
from dmrac.companion.trajectories import Hover, Reference, Segment, Trajectory, Waypoints
from dmrac.errors import UserError
from dmrac.protocols.mavlink import mavlink2

RESEND_S = 1.0  # commands without the wanted effect are repeated this often
LANDED_HOLD_S = 1.0  # on-ground evidence must persist this long
#: touchdown: once the descent's reference has reached the ground and the vehicle is within
#: this height [m] of it, the thrust is ramped to zero over TOUCHDOWN_RAMP_S [s], level. The
#: autopilot's land detector wants thrust below 70 % of hover on the ground; a controller
#: with integral or adaptive action (the heavy vehicle under pid or DMRAC) held hover thrust
#: there and hopped until the land timeout.
TOUCHDOWN_HEIGHT_M = 0.5
TOUCHDOWN_RAMP_S = 1.0
ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE


class Phase(enum.IntEnum):
    HEALTH = 1
    STREAM = 2
    ARM = 3
    OFFBOARD = 4
    CLIMB = 5
    FLY = 6
    LAND = 7
    DISARM = 8
    DONE = 9
    TAKEN_OVER = 10  # the autopilot left OFFBOARD on its own: watch only
    FAULT = 11  # the control step failed: stream stopped, watch only
    STOPPED = 12  # signal: HOLD/LAND requested, stream stopped


COMMANDING = (Phase.CLIMB, Phase.FLY, Phase.LAND, Phase.DISARM)


class SessionError(UserError):
    """A session step timed out or was refused; the message names the step and why."""


@dataclass
class SessionResult:
    outcome: str  # completed | taken_over | fault | signal
    events: list[tuple[float, str]] = field(default_factory=list)
    fly_start_s: float | None = None
    fly_end_s: float | None = None
    overruns: int = 0
    steps: int = 0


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
        self.phase = Phase.HEALTH
        self._phase_t: float | None = None  # telemetry time the phase began
        self._last_cmd_t = -math.inf
        self._mode = Mode.OTHER
        self._mode_name = "unknown"
        self._armed = False
        self._landed = False
        self._landed_since: float | None = None
        self._acks: dict[int, int] = {}
        self._texts: list[str] = []
        self._params: dict[str, float] = {}
        self._offboard_reached = False
        self._segment: Trajectory | None = None
        self._seg_t0 = 0.0
        self._fly_t0 = 0.0
        self._touchdown: tuple[float, float] | None = None  # (t [s], thrust) at its start
        self._last_cmd: Command | None = None
        self._ground_down_m = 0.0
        self._t_prev: float | None = None
        self._ms_prev: int | None = None
        self._last_beat_t = -math.inf
        self._watch_until: float | None = None
        self._stop = threading.Event()
        self._ref: Reference | None = None

    # -- bookkeeping --------------------------------------------------------------------

    def _event(self, t: float, text: str) -> None:
        self.result.events.append((t, text))

    def _enter(self, phase: Phase, t: float) -> None:
        self._event(t, f"phase {self.phase.name} -> {phase.name}")
        self.phase = phase
        self._phase_t = t
        self._last_cmd_t = -math.inf

    def _timeout(self, t: float, limit_s: float, step: str, missing: str) -> None:
        if t - self._phase_t > limit_s:
            detail = f"; last STATUSTEXT: {self._texts[-1]!r}" if self._texts else ""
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
            self.link.connect(self.cfg.session.connect_timeout_s)
            self._event(0.0, f"heartbeat from autopilot {self.link.target}")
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
            self.controller.close()
        return self.result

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
        frame: AttitudeSample = events[-1]
        t = frame.t_s
        for ev in events:
            self._handle(ev, t)
        # dt from the integer frame stamps: the same period gives the same float every time
        # (the controllers cache their discretisation per dt)
        dt = 0.0 if self._ms_prev is None else (frame.time_boot_ms - self._ms_prev) / 1000.0
        if self._phase_t is None:
            self._phase_t = t
        nav = self.ekf.estimate(t)
        if self._stop.is_set() and self.phase not in (Phase.STOPPED, Phase.DONE):
            self._on_signal(t)
        cmd = self._advance(t, dt, nav)
        if t - self._last_beat_t >= 1.0:
            self.link.heartbeat()
            self._last_beat_t = t
        if cmd is not None:
            self._send(frame.time_boot_ms, cmd)
        else:
            self.link.tick(frame.time_boot_ms)
        compute_ms = (time.perf_counter() - received) * 1e3
        if dt > 0:
            self._t_prev, self._ms_prev = t, frame.time_boot_ms
            if compute_ms > dt * 1e3:
                self.result.overruns += 1
        elif self._t_prev is None:
            self._t_prev, self._ms_prev = t, frame.time_boot_ms
        self.result.steps += 1
        self._record(t, nav, cmd, compute_ms)
        if self._watch_until is not None and t >= self._watch_until:
            return False
        return True

    def _handle(self, ev, t: float) -> None:
        if isinstance(ev, ImuSample | PositionSample | AttitudeSample):
            self.ekf.push(ev)
        elif isinstance(ev, Heartbeat):
            self._mode = self.link.profile.mode_of_heartbeat(ev.custom_mode)
            self._armed = ev.armed
            self._mode_name = self.link.profile.mode_name(ev.custom_mode)
        elif isinstance(ev, CommandAck):
            self._acks[ev.command] = ev.result
        elif isinstance(ev, LandedState):
            self._landed = ev.on_ground
        elif isinstance(ev, StatusText):
            self._texts.append(ev.text)
            self._event(t, f"autopilot: {ev.text}")
        elif isinstance(ev, ParamValue):
            self._params[ev.name] = ev.value

    # -- the state machine --------------------------------------------------------------

    def _advance(self, t: float, dt: float, nav: NavState | None) -> Command | None:
        s = self.cfg.session
        ph = self.phase
        if ph in COMMANDING and self._offboard_reached and self._mode != Mode.OFFBOARD:
            if not (ph == Phase.DISARM and not self._armed):
                self._taken_over(t)
                return None
        if ph == Phase.HEALTH:
            need_param = self.cfg.vehicle.hover_thrust_source == "autopilot"
            param = self.link.profile.hover_thrust_param
            if need_param and param not in self._params and self._resend_due(t):
                self.link.request_param(param)
            if nav is not None and (not need_param or param in self._params):
                if need_param:
                    self.hover_thrust = self._params[param]
                    self._event(t, f"hover thrust {self.hover_thrust:.4f} from {param}")
                self._enter(Phase.STREAM, t)
            else:
                missing = "no valid local position (LOCAL_POSITION_NED + attitude)"
                if nav is not None:
                    missing = f"no PARAM_VALUE for {param}"
                self._timeout(t, s.health_timeout_s, "health", missing)
            return None
        if ph == Phase.STREAM:
            if t - self._phase_t >= s.stream_before_offboard_s:
                self._ground_down_m = float(nav.position_m[2])
                self._enter(Phase.ARM, t)
            return self._idle()
        if ph == Phase.ARM:
            if self._armed:
                self._enter(Phase.OFFBOARD, t)
            else:
                if self._resend_due(t):
                    self.link.arm(True)
                self._timeout(
                    t, s.arm_timeout_s, "arm", self._why("no armed HEARTBEAT", ARM_DISARM)
                )
            return self._idle()
        if ph == Phase.OFFBOARD:
            if self._mode == Mode.OFFBOARD:
                self._offboard_reached = True
                self._start_climb(t, nav)
                return self._control(t, dt, nav)
            if not self._armed:
                raise SessionError("session step 'offboard': the vehicle disarmed before OFFBOARD")
            if self._resend_due(t):
                self.link.request_mode(Mode.OFFBOARD)
            self._timeout(
                t, s.offboard_timeout_s, "offboard", self._why("no OFFBOARD HEARTBEAT", SET_MODE)
            )
            return self._idle()
        if ph == Phase.CLIMB:
            if t - self._seg_t0 >= self._segment.duration_s:
                self._fly_t0 = t
                self.result.fly_start_s = t
                self._enter(Phase.FLY, t)
            return self._control(t, dt, nav)
        if ph == Phase.FLY:
            if t - self._fly_t0 >= self.trajectory.duration_s:
                self.result.fly_end_s = t
                self._start_land(t, nav)
            return self._control(t, dt, nav)
        if ph == Phase.LAND:
            if self._on_ground(t, nav):
                self._enter(Phase.DISARM, t)
                return self._idle()
            self._timeout(t, s.land_timeout_s, "land", "no touchdown (landed state or rest)")
            if self._touchdown is None and self._touching_down(t, nav):
                thrust = 0.0 if self._last_cmd is None else self._last_cmd.thrust
                self._touchdown = (t, thrust)
                self._event(t, "touchdown: thrust ramped down")
            if self._touchdown is not None:
                return self._ramp_down(t)
            return self._control(t, dt, nav)
        if ph == Phase.DISARM:
            if not self._armed:
                self._enter(Phase.DONE, t)
                return None
            if self._resend_due(t):
                self.link.arm(False)
            self._timeout(
                t, s.disarm_timeout_s, "disarm", self._why("no disarmed HEARTBEAT", ARM_DISARM)
            )
            return self._idle()
        return None  # TAKEN_OVER, FAULT, STOPPED: watch only

    def _why(self, missing: str, command: int) -> str:
        result = self._acks.get(command)
        return missing if result is None else f"{missing} (COMMAND_ACK result {result})"

    def _idle(self) -> Command:
        """Ground setpoint before the controller engages: level, zero rates, zero thrust."""
        if self.controller.loop.configuration == "attitude":
            return RateCommand(np.zeros(3), 0.0)
        return AttitudeCommand(np.array([1.0, 0.0, 0.0, 0.0]), 0.0)

    def _start_climb(self, t: float, nav: NavState) -> None:
        s = self.cfg.session
        p0 = nav.position_m.copy()
        start = self.trajectory.start_m
        above = np.array([p0[0], p0[1], start[2]])
        climb = Waypoints(np.array([p0, above, start]), s.climb_speed_m_s, self.trajectory.yaw_rad)
        self._segment = _Then(climb, Hover(start, s.climb_settle_s, self.trajectory.yaw_rad))
        self._seg_t0 = t
        self.controller.reset(nav, self._segment.reference(0.0))
        self._enter(Phase.CLIMB, t)

    def _start_land(self, t: float, nav: NavState) -> None:
        p0 = nav.position_m.copy()
        # aim half a metre below the take-off point so the descent ends on the ground
        below = np.array([p0[0], p0[1], self._ground_down_m + 0.5])
        self._segment = Segment.at_speed(
            p0, below, self.cfg.session.land_speed_m_s, self.trajectory.yaw_rad
        )
        self._seg_t0 = t
        self._landed_since = None
        self._enter(Phase.LAND, t)

    def _touching_down(self, t: float, nav: NavState) -> bool:
        assert self._segment is not None
        height_m = self._ground_down_m - float(nav.position_m[2])
        return t - self._seg_t0 >= self._segment.duration_s and height_m < TOUCHDOWN_HEIGHT_M

    def _ramp_down(self, t: float) -> Command:
        """Level (yaw held), thrust from its value at touchdown down to zero."""
        assert self._touchdown is not None
        self._ref = self._reference(t)
        t0, thrust = self._touchdown
        thrust *= max(0.0, 1.0 - (t - t0) / TOUCHDOWN_RAMP_S)
        if self.controller.loop.configuration == "attitude":
            return RateCommand(np.zeros(3), thrust)
        half_yaw = 0.5 * self.trajectory.yaw_rad
        return AttitudeCommand(np.array([math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)]), thrust)

    def _on_ground(self, t: float, nav: NavState) -> bool:
        resting = (
            abs(nav.position_m[2] - self._ground_down_m) < 0.15 and abs(nav.velocity_m_s[2]) < 0.2
        )
        if not (self._landed or resting):
            self._landed_since = None
            return False
        if self._landed_since is None:
            self._landed_since = t
        return t - self._landed_since >= LANDED_HOLD_S

    def _reference(self, t: float) -> Reference:
        if self.phase == Phase.FLY:
            return self.trajectory.reference(t - self._fly_t0)
        return self._segment.reference(t - self._seg_t0)

    def _control(self, t: float, dt: float, nav: NavState) -> Command | None:
        """The guarded control step: a raise stops the stream for good (watchdog)."""
        self._ref = self._reference(t)
        if dt <= 0.0:
            dt = self.cfg.adaptive.dt
        try:
            cmd = self.controller.step(nav, self._ref, dt)
            _check_finite(cmd)
            self._last_cmd = cmd
        except Exception as exc:
            self.link.stop_stream()
            self._event(t, f"control step failed, stream stopped: {exc!r}")
            self._event(t, traceback.format_exc(limit=3))
            self.result.outcome = "fault"
            self._enter(Phase.FAULT, t)
            self._watch_until = t + self.cfg.session.after_takeover_s
            return None
        return cmd

    def _taken_over(self, t: float) -> None:
        self.link.stop_stream()
        self._event(t, f"autopilot left OFFBOARD (now {self._mode_name}): stopped commanding")
        self.result.outcome = "taken_over"
        self._enter(Phase.TAKEN_OVER, t)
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

    def _send(self, time_boot_ms: int, cmd: Command) -> None:
        if isinstance(cmd, RateCommand):
            self.link.send_rates(time_boot_ms, cmd.rates_rad_s, cmd.thrust)
        else:
            self.link.send_attitude(time_boot_ms, cmd.q_wxyz, cmd.thrust)

    def _record(
        self, t: float, nav: NavState | None, cmd: Command | None, compute_ms: float
    ) -> None:
        row: dict[str, float] = {"t_s": t, "phase": float(self.phase), "compute_ms": compute_ms}
        row["commanding"] = float(cmd is not None and self.phase in COMMANDING)
        row["armed"] = float(self._armed)
        row["offboard"] = float(self._mode == Mode.OFFBOARD)
        err = math.nan
        if nav is not None:
            _put(row, "est_p", nav.position_m)
            _put(row, "est_v", nav.velocity_m_s)
            _put(row, "est_euler", nav.euler_rad)
            _put(row, "est_rates", nav.rates_rad_s)
        if self._ref is not None and self.phase in COMMANDING:
            _put(row, "ref_p", self._ref.position_m)
            _put(row, "ref_v", self._ref.velocity_m_s)
            _put(row, "ref_a", self._ref.accel_m_s2)
            if nav is not None:
                err = float(np.linalg.norm(nav.position_m - self._ref.position_m))
        if isinstance(cmd, RateCommand):
            _put(row, "cmd_rates", cmd.rates_rad_s)
            row["cmd_thrust"] = cmd.thrust
        elif isinstance(cmd, AttitudeCommand):
            _put(row, "cmd_q", cmd.q_wxyz)
            row["cmd_thrust"] = cmd.thrust
        target = getattr(self.controller.loop, "target", None)
        if target is not None and self.phase in COMMANDING:
            _put(row, "att_ref_q", target.q_wxyz)
        if self.phase in COMMANDING:
            row.update(self.controller.internals())
        c = self.ekf.counters
        row["ekf_gated"] = float(sum(c.gated.values()))
        row["ekf_non_finite"] = float(c.non_finite)
        row["ekf_late"] = float(c.late)
        row["ekf_resets"] = float(c.resets)
        row["overruns"] = float(self.result.overruns)
        self.record(row)
        self.on_step(self.phase, t, err)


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


@functools.cache
def _column_names(name: str, size: int) -> tuple[str, ...]:
    return tuple(f"{name}{i}" for i in range(size))


def _put(row: dict[str, float], name: str, vec: np.ndarray) -> None:
    """``name0``, ``name1``, ... = the elements of ``vec`` (names built once per shape)."""
    values = np.asarray(vec, dtype=float).tolist()
    row.update(zip(_column_names(name, len(values)), values, strict=True))


def _check_finite(cmd: Command) -> None:
    values = np.concatenate(
        [cmd.rates_rad_s if isinstance(cmd, RateCommand) else cmd.q_wxyz, [cmd.thrust]]
    )
    if not np.all(np.isfinite(values)):
        raise FloatingPointError(f"non-finite command {values.tolist()}")
