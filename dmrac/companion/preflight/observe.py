"""What preflight reads: the autopilot over the companion's own link, the control step on
this computer, and the record's disk. Read-only towards the vehicle: it never arms, never
sets a parameter and never asks for a mode.

On the link it does what a flight does before arming (connect, pick the profile, ask for
the streams with SET_MESSAGE_INTERVAL, read parameters, ack lockstep frames with bare
ticks) plus three requests a flight does not make: AUTOPILOT_VERSION, GPS_RAW_INT and
HOME_POSITION once (MAV_CMD_REQUEST_MESSAGE), and TIMESYNC requests for the round trip.

It always reads through the pymavlink backend whatever ``link.backend`` says: the
autopilot, its parameters and the link are the same for either backend, and MAVSDK
answers and sends TIMESYNC by itself, giving no access to the round trip.

Rates are counted over a window of the autopilot's own time (from the first frame to the
last), so they mean the same against a real-time autopilot and against the lockstep
plant; the round trip and the control step are wall-clock times of this computer.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from pathlib import Path

import numpy as np

from dmrac.companion.config import CompanionConfig
from dmrac.companion.estimator import Ekf
from dmrac.companion.link import SigningError
from dmrac.companion.link.pymavlink_link import PymavlinkLink
from dmrac.companion.link_budget import LinkBudgetError, plan_streams
from dmrac.companion.preflight.checks import Observation
from dmrac.companion.profiles import ProfileError, select_profile
from dmrac.companion.telemetry import (
    AttitudeSample,
    AutopilotVersion,
    GpsFix,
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
from dmrac.companion.trajectories import from_config
from dmrac.constants import GRAVITY_M_S2
from dmrac.protocols.mavlink import mavlink2

#: the message each counted event comes from
_STREAM_OF = {
    AttitudeSample: "ATTITUDE_QUATERNION",
    ImuSample: "HIGHRES_IMU",
    PositionSample: "LOCAL_POSITION_NED",
    Heartbeat: "HEARTBEAT",
    SysStatus: "SYS_STATUS",
    LandedState: "EXTENDED_SYS_STATE",
    HomePosition: "HOME_POSITION",
}
#: the failsafe parameters each profile's checks read (besides its own flight parameters)
FAILSAFE_PARAMS = {
    "px4": ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_RCL_ACT", "COM_RC_IN_MODE"),
    "ardupilot": ("GUID_TIMEOUT", "FS_GCS_ENABLE", "GUID_OPTIONS"),
}
#: one-off requests (MAV_CMD_REQUEST_MESSAGE), repeated until answered
_REQUESTED = (
    mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
)
PING_PERIOD_S = 0.1  # autopilot time between TIMESYNC requests
RESEND_S = 0.5  # autopilot time between repeats of unanswered requests
GRACE_S = 2.0  # autopilot time past the window for parameters still missing
POLL_S = 0.2  # wall seconds per poll
HEARTBEAT_S = 1.0  # the companion's own HEARTBEAT, wall clock
#: steps of the offline control-step run, and the reference's noise (position [m]) so
#: the controller works as in flight
COMPUTE_STEPS = 500
COMPUTE_NOISE_M = 0.02


class _ByteCount:
    """A tlog that counts what a flight's tlog would hold (and passes each message on to
    ``also``, a tlog of what preflight itself said and heard, when given)."""

    def __init__(self, also=None) -> None:
        self.bytes = 0
        self.also = also

    def write(self, buf: bytes) -> None:
        self.bytes += len(buf) + 8  # the tlog's 8-byte timestamp
        if self.also is not None:
            self.also.write(buf)


def observe_autopilot(cfg: CompanionConfig, seconds: float, tlog=None) -> Observation:
    """Connect, identify, ask for the flight's streams and measure for ``seconds`` of
    autopilot time; ``tlog`` (a :class:`dmrac.companion.record.Tlog`) records the link. A
    link that cannot be opened, or an autopilot that never sends a HEARTBEAT, raises
    :class:`dmrac.companion.link.LinkError`."""
    counter = _ByteCount(tlog)
    link = PymavlinkLink(dataclasses.replace(cfg.link, backend="pymavlink"), tlog=counter)
    obs = Observation(url=cfg.link.url, signing_key=cfg.link.signing_key)
    try:
        try:
            obs.vehicle = link.connect(cfg.session.connect_timeout_s)
        except SigningError as exc:
            obs.signing_error = str(exc)
            return obs
        try:
            obs.profile = select_profile(obs.vehicle, cfg.autopilot.name)
        except ProfileError as exc:
            obs.profile_error = str(exc)
            return obs
        try:
            obs.plan = plan_streams(obs.profile, cfg.link, signed=link.signs)
        except LinkBudgetError as exc:
            obs.budget_error = str(exc)
            return obs
        try:
            link.configure(obs.profile, obs.plan.rates_hz, cfg.session.connect_timeout_s)
        except SigningError as exc:
            obs.signing_error = str(exc)
            return obs
        _measure(link, cfg, seconds, obs, counter)
    finally:
        obs.autopilot_signs = link.autopilot_signs
        obs.signature_verdicts = dict(link.verdicts)
        link.close()
    return obs


def _measure(
    link: PymavlinkLink, cfg: CompanionConfig, seconds: float, obs: Observation, counter
) -> None:
    profile = obs.profile
    wanted = (profile.hover_thrust_param, *profile.flight_params, *FAILSAFE_PARAMS[profile.name])
    wanted = tuple(dict.fromkeys(wanted))
    pending = set(_REQUESTED)
    ekf = Ekf(cfg.estimator)
    t0: float | None = None
    t_last = 0.0
    bytes0 = 0
    next_ping = next_resend = 0.0
    next_beat = 0.0
    counting = False
    # a stalled link: the window in wall time, plus the telemetry timeout
    wall_end = time.monotonic() + seconds + GRACE_S + cfg.session.telemetry_timeout_s
    while time.monotonic() < wall_end:
        if time.monotonic() >= next_beat:
            link.heartbeat()
            next_beat = time.monotonic() + HEARTBEAT_S
        events = link.poll(POLL_S)
        for ev in events:
            if counting:
                name = _STREAM_OF.get(type(ev))
                if name is not None:
                    obs.counts[name] = obs.counts.get(name, 0) + 1
            _take(ev, obs, ekf, pending)
        if not events or not isinstance(events[-1], AttitudeSample):
            continue
        frame = events[-1]
        t = frame.t_s
        obs.frames.append((frame.time_boot_ms, time.monotonic_ns()))
        if t0 is None:
            t0, bytes0, counting = t, counter.bytes, True
            next_ping = next_resend = t
        elif counting:
            t_last = t
            if t - t0 >= seconds:
                counting = False
                obs.window_s = t_last - t0
                obs.link_bytes_per_s = (counter.bytes - bytes0) / obs.window_s
        missing = [n for n in wanted if n not in obs.params]
        unanswered = obs.pings > len(obs.rtt_s)
        if not counting and (not (missing or pending or unanswered) or t - t0 >= seconds + GRACE_S):
            break
        if t >= next_resend:
            for name in missing:
                link.request_param(name)
            for msg_id in pending:
                link.request_message(msg_id)
            next_resend = t + RESEND_S
        if counting and t >= next_ping:
            ping = time.monotonic_ns()
            link.timesync(ping + 1 if ping % 1_000_000 == 0 else ping)
            obs.pings += 1
            next_ping = t + PING_PERIOD_S
        link.tick(frame.time_boot_ms)
    if counting and t0 is not None and t_last > t0:  # the stream stopped inside the window
        obs.window_s = t_last - t0
        obs.link_bytes_per_s = (counter.bytes - bytes0) / obs.window_s
    obs.estimate = ekf.estimate() is not None
    fused = sum(ekf.counters.fused.values())
    gated = sum(ekf.counters.gated.values())
    obs.ekf_gated_fraction = gated / (fused + gated) if fused + gated else 0.0


def _take(ev, obs: Observation, ekf: Ekf, pending: set[int]) -> None:
    if isinstance(ev, AttitudeSample | ImuSample | PositionSample):
        ekf.push(ev)
    elif isinstance(ev, ParamValue):
        obs.params[ev.name] = ev.value
    elif isinstance(ev, SysStatus):
        obs.prearm_ok = ev.prearm_ok
        obs.sensors_present, obs.sensors_health = ev.sensors_present, ev.sensors_health
    elif isinstance(ev, HomePosition):
        obs.home = True
        pending.discard(mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
    elif isinstance(ev, GpsFix):
        obs.gps_fix_type, obs.gps_satellites = ev.fix_type, ev.satellites
        pending.discard(mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT)
    elif isinstance(ev, AutopilotVersion):
        obs.flight_sw_version = ev.flight_sw_version
        pending.discard(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    elif isinstance(ev, TimesyncReply):
        obs.rtt_s.append((time.monotonic_ns() - ev.ts1_ns) * 1e-9)
        obs.answers.append((ev.ts1_ns, ev.tc1_ns))
    elif isinstance(ev, StatusText):
        obs.texts.append(ev.text)


def measure_control_step(
    cfg: CompanionConfig, period_s: float, steps: int = COMPUTE_STEPS
) -> tuple[list[float], str]:
    """The configured controller flown offline on the configured trajectory: each step's
    estimator update plus control step [ms], and a label naming the controller."""
    from dmrac.companion.inner_loop import FlightController

    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    ekf = Ekf(cfg.estimator)
    trajectory = from_config(cfg.trajectory)
    rng = np.random.default_rng(0)
    level = np.array([1.0, 0.0, 0.0, 0.0])
    hover_force = np.array([0.0, 0.0, -GRAVITY_M_S2])
    times: list[float] = []
    started = False
    try:
        for k in range(steps + 1):
            t = k * period_s
            ref = trajectory.reference(t)
            position = ref.position_m + rng.normal(0.0, COMPUTE_NOISE_M, 3)
            ekf.push(ImuSample(t, np.zeros(3), hover_force))
            ekf.push(PositionSample(t, position, ref.velocity_m_s))
            ekf.push(AttitudeSample(t, int(round(t * 1e3)), level, np.zeros(3)))
            t_start = time.perf_counter()
            nav = ekf.estimate(t)
            if nav is None:
                continue
            if not started:
                controller.reset(nav, ref)
                started = True
            controller.step(nav, ref, period_s)
            times.append((time.perf_counter() - t_start) * 1e3)
    finally:
        controller.close()
    label = f"{cfg.controller.name} ({cfg.controller.configuration}"
    if cfg.controller.frozen_checkpoint:
        label += ", frozen"
    return times, label + ")"


def record_disk(out_dir: str) -> tuple[int | None, bool]:
    """(free bytes, writable) where the run records go (its nearest existing parent)."""
    path = Path(out_dir).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    writable = os.access(path, os.W_OK)
    try:
        return shutil.disk_usage(path).free, writable
    except OSError:
        return None, False
