"""Preflight verdicts: small pure functions over what :mod:`.observe` read (no I/O).

Each check turns one observed quantity into a :class:`Row`: what was checked, the value
read, a verdict and the fix. ``block`` means a flight started now would fail or would
leave the vehicle unsafe when the companion stops; ``warn`` means it flies, with a risk
the operator should know; ``ok`` means nothing to do.

Symbols:
  T_c        control period [s]: one ATTITUDE_QUATERNION frame (the session steps on it)
  f_need     the rate [Hz] a stream must reach for the configured control rate
  f_got      the rate achieved, counted over the measuring window of autopilot time
  RTT        TIMESYNC round trip [s] (request sent -> answer received, companion clock).
             The answer also waits for the autopilot's next send, which a setpoint does
             not: PX4 SIH and ArduCopter SITL answered about 20 ms after the request on
             loopback, whatever the link
  t_link     a frame's way down plus its setpoint's way up [s], from the answer's own stamp:
             the autopilot's clock when it took the request (tc1) against the companion's,
             whose offset is the smallest (received - time_boot_ms) of the frames:
             ``t_link = tc1 - ts1 + min_f (r_f - t_f)`` is the way up plus the fastest
             frame's way down. Where the autopilot's clock does not run at wall-clock rate
             (the lockstep plant) there is no offset, and RTT / 2 stands in
  t_step     one control step's compute time [s] (estimator + controller, offline)
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from dmrac.companion.link_budget import StreamPlan
from dmrac.companion.profiles import (
    ARDUPILOT,
    DEFAULT_STATE_RATE_HZ,
    PX4,
    AutopilotProfile,
    VehicleIdentity,
)
from dmrac.protocols.ardupilot import GUID_OPTION_THRUST_AS_THRUST
from dmrac.protocols.mavlink import mavlink2


class Verdict(enum.IntEnum):
    OK = 0
    WARN = 1
    BLOCK = 2

    def __str__(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class Row:
    check: str
    value: str
    verdict: Verdict
    fix: str = ""

    def to_dict(self) -> dict[str, str]:
        verdict = str(self.verdict)
        return {"check": self.check, "value": self.value, "verdict": verdict, "fix": self.fix}


@dataclass
class Observation:
    """Everything preflight read, for :func:`evaluate`; None / empty: not received."""

    url: str
    vehicle: VehicleIdentity | None = None
    profile: AutopilotProfile | None = None
    profile_error: str | None = None
    plan: StreamPlan | None = None  # the streams asked for, fitted to a serial line
    budget_error: str | None = None  # the line cannot carry what the control loop needs
    signing_key: str = ""  # link.signing_key
    signing_error: str | None = None  # SigningError: a side's signatures are refused
    autopilot_signs: bool = False  # the autopilot's heartbeat came signed
    signature_verdicts: dict[str, int] = field(default_factory=dict)  # with a key
    flight_sw_version: int | None = None
    params: dict[str, float] = field(default_factory=dict)
    window_s: float = 0.0  # autopilot time the counts cover
    counts: dict[str, int] = field(default_factory=dict)  # message name -> received
    rtt_s: list[float] = field(default_factory=list)
    pings: int = 0  # TIMESYNC requests sent
    answers: list[tuple[int, int]] = field(default_factory=list)  # (ts1, tc1) [ns] answered
    frames: list[tuple[int, int]] = field(default_factory=list)  # (time_boot_ms, received [ns])
    prearm_ok: bool | None = None
    sensors_present: int = 0
    sensors_health: int = 0
    home: bool = False
    gps_fix_type: int | None = None
    gps_satellites: int | None = None
    estimate: bool = False  # the companion's EKF produced an estimate
    ekf_gated_fraction: float = 0.0
    texts: list[str] = field(default_factory=list)
    link_bytes_per_s: float = 0.0  # in and out, what a tlog would hold
    compute_ms: list[float] = field(default_factory=list)
    compute_label: str = ""
    free_bytes: int | None = None
    record_dir: str = ""
    record_writable: bool = True


@dataclass(frozen=True)
class Needs:
    """What the configured flight needs of the link: its control rate and per-stream rates."""

    control_hz: float
    stream_hz: dict[str, float]
    run_s: float  # a flight's length [s]: trajectory plus take-off and landing
    frame_bytes: float  # steps record per frame [bytes]


# -- thresholds ---------------------------------------------------------------------------

#: a stream at or above this share of its needed rate is ok; below BLOCK_RATE_SHARE blocks
OK_RATE_SHARE = 0.9
BLOCK_RATE_SHARE = 0.5
#: LOCAL_POSITION_NED feeds the estimator's update; it predicts in between, so this rate
#: [Hz] is enough whatever the control rate (PX4 SIH sends 29 Hz)
POSITION_MIN_HZ = 10.0
#: status streams the session reads and the least rate [Hz] it needs of each
STATUS_MIN_HZ = {"HEARTBEAT": 0.5, "SYS_STATUS": 0.5, "EXTENDED_SYS_STATE": 0.5}
#: one-way link time (half the median RTT) and compute time: ok up to this share of the
#: control period, block above one period
OK_PERIOD_SHARE = 0.5
#: the p99 round trip over this many control periods (or the p99 link time, where it is
#: known, over one): a warning (late setpoints now and then)
RTT_P99_WARN_PERIODS = 2.0
#: the autopilot's clock keeps wall-clock rate within this share (else it is simulated
#: faster or slower, and its stamps say nothing about the link)
CLOCK_RATE_TOL = 0.05
#: setpoint-loss timeouts (COM_OF_LOSS_T, GUID_TIMEOUT): shorter than this many control
#: periods, ordinary jitter of a few frames trips the failsafe; longer than the MAX [s], a
#: dead companion's last setpoint stays in force that long
LOSS_TIMEOUT_MIN_PERIODS = 3.0
LOSS_TIMEOUT_MAX_S = 1.0
#: TIMESYNC answers missing beyond this share: the link loses messages
PING_LOSS_WARN = 0.1
#: the companion's EKF rejecting more than this share of measurements
GATED_WARN = 0.1
#: plausible hover thrust (normalized collective); a config value this far off the
#: autopilot's (relative) is probably for another vehicle
HOVER_RANGE = (0.1, 0.8)
HOVER_MISMATCH = 0.25
#: free disk: block below this many runs' records, warn below RUNS_WANTED
RUNS_MIN = 2
RUNS_WANTED = 20
#: a flight's take-off, climb, settle and landing beyond the trajectory [s]
FLIGHT_OVERHEAD_S = 40.0
#: the steps record of one frame: about 100 columns as CSV text and compressed npz [bytes]
STEP_ROW_BYTES = 2500.0

# PX4 enumerations (src/modules/commander/commander_params.c)
PX4_OBL_ACTIONS = {
    0: "Position mode",
    1: "Altitude mode",
    2: "Stabilized",
    3: "Return mode",
    4: "Land mode",
    5: "Hold mode",
    6: "Terminate",
    7: "Disarm",
}
PX4_OBL_NEEDS_STICKS = (0, 1, 2)
PX4_OBL_DROPS = (6, 7)
PX4_RCL_ACTIONS = {1: "Hold mode", 2: "Return mode", 3: "Land mode", 5: "Terminate", 6: "Disarm"}
PX4_RCL_DROPS = (5, 6)
PX4_RC_IN_MODES = {
    0: "RC only",
    1: "MAVLink only",
    2: "RC or MAVLink with fallback",
    3: "RC or MAVLink keep first",
    4: "manual control disabled",
    5: "RC > MAVLink 1 > MAVLink 2",
    6: "MAVLink 1 > MAVLink 2 > RC",
    7: "RC > MAVLink 2 > MAVLink 1",
    8: "MAVLink 2 > MAVLink 1 > RC",
}
PX4_RC_IN_DISABLED = 4
# ArduCopter FS_GCS_ENABLE (ArduCopter/Parameters.cpp)
AP_FS_GCS = {
    0: "disabled",
    1: "RTL",
    2: "RTL or continue mission (removed in 4.0)",
    3: "SmartRTL or RTL",
    4: "SmartRTL or Land",
    5: "Land",
    6: "DO_LAND_START or RTL",
    7: "Brake or Land",
}
_VERSION_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}


# -- what the configuration needs -----------------------------------------------------------


def needs(
    profile: AutopilotProfile | None,
    stream_rate_hz: float,
    dt_s: float,
    run_s: float,
    plan: StreamPlan | None = None,
):
    """The rates the configured flight needs: the state streams at the rate asked for
    (``link.stream_rate_hz``), or where the autopilot streams by itself (0), at the
    controller's nominal rate 1 / ``adaptive.dt``; on a serial link, at the control rate
    its byte budget gave (``plan``)."""
    asked = stream_rate_hz or (
        DEFAULT_STATE_RATE_HZ if profile is not None and not profile.streams_itself else 0.0
    )
    if plan is not None and plan.control_hz > 0:
        asked = plan.control_hz
    control_hz = asked or 1.0 / dt_s
    stream_hz = {
        "ATTITUDE_QUATERNION": control_hz,
        "HIGHRES_IMU": control_hz,
        "LOCAL_POSITION_NED": min(control_hz, POSITION_MIN_HZ),
        **STATUS_MIN_HZ,
    }
    return Needs(control_hz, stream_hz, run_s + FLIGHT_OVERHEAD_S, STEP_ROW_BYTES)


def control_period_s(obs: Observation, need: Needs) -> float:
    """T_c: the frame period achieved, else the one needed."""
    frames = obs.counts.get("ATTITUDE_QUATERNION", 0)
    if frames > 1 and obs.window_s > 0:
        return obs.window_s / frames
    return 1.0 / need.control_hz


# -- identity --------------------------------------------------------------------------------


def describe_version(flight_sw_version: int) -> str:
    v = flight_sw_version
    kind = _VERSION_TYPES.get(v & 0xFF, f"type {v & 0xFF}")
    return f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF} {kind}"


def check_autopilot(obs: Observation) -> list[Row]:
    rows = []
    who = obs.vehicle.describe() if obs.vehicle is not None else "no HEARTBEAT"
    if obs.profile is not None:
        rows.append(Row("autopilot", f"{who}; profile {obs.profile.name}", Verdict.OK))
    else:
        rows.append(
            Row(
                "autopilot",
                who,
                Verdict.BLOCK,
                obs.profile_error or "no profile flies this vehicle",
            )
        )
    if obs.flight_sw_version is None:
        rows.append(
            Row(
                "version",
                "no AUTOPILOT_VERSION answer",
                Verdict.WARN,
                "the autopilot did not answer MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION)",
            )
        )
    else:
        text = describe_version(obs.flight_sw_version)
        if obs.flight_sw_version >> 8 == 0:
            text += " (a build without release tags)"
        rows.append(Row("version", text, Verdict.OK))
    return rows


# -- parameters ------------------------------------------------------------------------------


def _missing(name: str, why: str) -> Row:
    return Row(
        name,
        "no PARAM_VALUE",
        Verdict.WARN,
        f"the autopilot did not answer for {name}: check it by hand ({why})",
    )


def check_loss_timeout(name: str, value: float | None, period_s: float, what: str) -> Row:
    """COM_OF_LOSS_T / GUID_TIMEOUT [s] against the control period."""
    if value is None:
        return _missing(name, what)
    shortest = LOSS_TIMEOUT_MIN_PERIODS * period_s
    text = f"{value:g} s"
    if value < shortest:
        return Row(
            name,
            text,
            Verdict.BLOCK,
            f"shorter than {LOSS_TIMEOUT_MIN_PERIODS:g} control periods ({shortest:.3f} s): a "
            f"few late setpoints trip the failsafe; set {name} to 0.5-{LOSS_TIMEOUT_MAX_S:g} s",
        )
    if value > LOSS_TIMEOUT_MAX_S:
        return Row(
            name,
            text,
            Verdict.WARN,
            f"a stopped companion's last setpoint stays in force for {value:g} s ({what}); "
            f"0.5-{LOSS_TIMEOUT_MAX_S:g} s is enough",
        )
    return Row(name, text, Verdict.OK)


def _sticks_present(obs: Observation) -> bool:
    rc = mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    return bool(obs.sensors_present & rc and obs.sensors_health & rc)


def check_px4_failsafes(obs: Observation, period_s: float) -> list[Row]:
    p = obs.params
    rows = [
        check_loss_timeout(
            "COM_OF_LOSS_T",
            p.get("COM_OF_LOSS_T"),
            period_s,
            "then PX4 acts as COM_OBL_RC_ACT says",
        )
    ]
    rc_mode = p.get("COM_RC_IN_MODE")
    no_sticks = rc_mode == PX4_RC_IN_DISABLED or not _sticks_present(obs)
    rcl = p.get("NAV_RCL_ACT")
    obl = p.get("COM_OBL_RC_ACT")
    if obl is None:
        rows.append(_missing("COM_OBL_RC_ACT", "PX4's action when the companion stops"))
    else:
        a = int(obl)
        name = PX4_OBL_ACTIONS.get(a, f"unknown value {a}")
        if a in PX4_OBL_DROPS:
            rows.append(
                Row(
                    "COM_OBL_RC_ACT",
                    f"{a} ({name})",
                    Verdict.BLOCK,
                    "a stopped companion would cut the motors in the air: set 5 (Hold), 4 "
                    "(Land) or 3 (Return)",
                )
            )
        elif a in PX4_OBL_NEEDS_STICKS and no_sticks:
            then = "not read" if rcl is None else PX4_RCL_ACTIONS.get(int(rcl), f"{rcl:g}")
            rows.append(
                Row(
                    "COM_OBL_RC_ACT",
                    f"{a} ({name})",
                    Verdict.WARN,
                    f"{name} needs stick input, which this vehicle lacks: PX4 falls back to "
                    f"NAV_RCL_ACT ({then}); set 5 (Hold) or 4 (Land) to say what happens",
                )
            )
        elif a in PX4_OBL_ACTIONS:
            rows.append(Row("COM_OBL_RC_ACT", f"{a} ({name})", Verdict.OK))
        else:
            rows.append(Row("COM_OBL_RC_ACT", name, Verdict.WARN, "not a PX4 value: set 5 (Hold)"))
    if rcl is None:
        rows.append(_missing("NAV_RCL_ACT", "PX4's action when manual control is lost"))
    else:
        r = int(rcl)
        name = PX4_RCL_ACTIONS.get(r, f"value {r}")
        if r in PX4_RCL_DROPS:
            rows.append(
                Row(
                    "NAV_RCL_ACT",
                    f"{r} ({name})",
                    Verdict.BLOCK,
                    "losing (or never having) manual control would cut the motors in the "
                    "air: set 1 (Hold), 2 (Return) or 3 (Land)",
                )
            )
        elif r in PX4_RCL_ACTIONS:
            rows.append(Row("NAV_RCL_ACT", f"{r} ({name})", Verdict.OK))
        else:
            rows.append(
                Row(
                    "NAV_RCL_ACT",
                    f"{r} ({name})",
                    Verdict.WARN,
                    "no action on manual-control loss: set 1 (Hold), 2 (Return) or 3 (Land)",
                )
            )
    if rc_mode is None:
        rows.append(_missing("COM_RC_IN_MODE", "where PX4 expects stick input from"))
    else:
        m = int(rc_mode)
        name = PX4_RC_IN_MODES.get(m, f"value {m}")
        if m == PX4_RC_IN_DISABLED:
            rows.append(Row("COM_RC_IN_MODE", f"{m} ({name})", Verdict.OK))
        elif _sticks_present(obs):
            rows.append(Row("COM_RC_IN_MODE", f"{m} ({name}), RC receiver healthy", Verdict.OK))
        else:
            rows.append(
                Row(
                    "COM_RC_IN_MODE",
                    f"{m} ({name}), no RC receiver",
                    Verdict.WARN,
                    "PX4 expects stick input and sees none: arming may be refused and "
                    "NAV_RCL_ACT acts on its loss; set 4 on a companion-only vehicle, or "
                    "connect the transmitter",
                )
            )
    return rows


def check_ardupilot_failsafes(obs: Observation, period_s: float, guided_thrust: str) -> list[Row]:
    p = obs.params
    rows = [
        check_loss_timeout(
            "GUID_TIMEOUT",
            p.get("GUID_TIMEOUT"),
            period_s,
            "then ArduCopter levels with zero climb, still in GUIDED",
        )
    ]
    fs = p.get("FS_GCS_ENABLE")
    if fs is None:
        rows.append(_missing("FS_GCS_ENABLE", "ArduCopter's action on ground-station loss"))
    else:
        f = int(fs)
        name = AP_FS_GCS.get(f, f"value {f}")
        if f == 0:
            rows.append(
                Row(
                    "FS_GCS_ENABLE",
                    f"{f} ({name})",
                    Verdict.WARN,
                    "nothing happens when the ground station's link is lost (the companion's "
                    "heartbeat does not count as the GCS's): set 5 (Land) or 1 (RTL)",
                )
            )
        elif f == 2 or f not in AP_FS_GCS:
            rows.append(
                Row("FS_GCS_ENABLE", f"{f} ({name})", Verdict.WARN, "set 5 (Land) or 1 (RTL)")
            )
        else:
            rows.append(Row("FS_GCS_ENABLE", f"{f} ({name})", Verdict.OK))
    options = p.get("GUID_OPTIONS")
    if options is None:
        rows.append(_missing("GUID_OPTIONS", "what SET_ATTITUDE_TARGET's thrust means"))
    else:
        o = int(options)
        if o & GUID_OPTION_THRUST_AS_THRUST:
            meaning = "bit 3 set: the thrust field is thrust"
        elif guided_thrust == "thrust":
            meaning = "bit 3 clear: the flight sets it and restores it (autopilot.guided_thrust)"
        else:
            meaning = "bit 3 clear: the thrust field is a climb rate (ArduCopter flies height)"
        rows.append(Row("GUID_OPTIONS", f"{o}; {meaning}", Verdict.OK))
    return rows


def check_hover_thrust(
    profile: AutopilotProfile, value: float | None, source: str, config_value: float
) -> Row:
    name = profile.hover_thrust_param
    if value is None or not 0.0 < value < 1.0:
        got = "no PARAM_VALUE" if value is None else f"{value:g}"
        if source != "config":
            return Row(
                name,
                got,
                Verdict.WARN,
                f"unusable: the flight takes vehicle.hover_thrust = {config_value:g} instead",
            )
        return Row(name, got, Verdict.OK, "")
    lo, hi = HOVER_RANGE
    if not lo <= value <= hi:
        return Row(
            name,
            f"{value:.3f}",
            Verdict.WARN,
            f"outside {lo:g}-{hi:g}: little thrust margin, or the value is not this vehicle's",
        )
    if source == "config" and abs(config_value - value) > HOVER_MISMATCH * value:
        return Row(
            name,
            f"{value:.3f}, config {config_value:.3f}",
            Verdict.WARN,
            "the config's vehicle.hover_thrust is far from the autopilot's: set "
            'vehicle.hover_thrust_source = "autopilot" or correct it',
        )
    used = {
        "autopilot": "used by the flight",
        "estimate": "the flight's start, estimated in flight",
    }.get(source, f"config {config_value:.3f}")
    return Row(name, f"{value:.3f} ({used})", Verdict.OK)


# -- link ------------------------------------------------------------------------------------


def check_rates(obs: Observation, need: Needs) -> list[Row]:
    """Each stream the flight reads: f_got against f_need."""
    rows = []
    lowered = _lowered_by_budget(obs.plan)
    for name, f_need in need.stream_hz.items():
        count = obs.counts.get(name, 0)
        f_got = count / obs.window_s if obs.window_s > 0 else 0.0
        share = f_got / f_need
        note = ""
        if name in lowered:
            asked, planned = lowered[name]
            note = f"; lowered from {asked:g} to {planned:g} Hz to fit the link"
        text = f"{f_got:.1f} Hz (needs {f_need:.3g}{note})"
        if share >= OK_RATE_SHARE:
            rows.append(Row(f"rate {name}", text, Verdict.OK))
            continue
        verdict = Verdict.WARN if share >= BLOCK_RATE_SHARE else Verdict.BLOCK
        if name in STATUS_MIN_HZ:
            fix = f"the autopilot sends too little {name}: the session reads its state from it"
        elif name == "ATTITUDE_QUATERNION":
            fix = "the session steps once per frame: raise the stream or link.stream_rate_hz"
        else:
            fix = f"the estimator needs {name}: raise its rate on this link"
        if count == 0:
            fix = f"none received: the stream is off on this link. {fix}"
        rows.append(Row(f"rate {name}", text, verdict, fix))
    return rows


def _lowered_by_budget(plan: StreamPlan | None) -> dict[str, tuple[float, float]]:
    """Message name -> (asked, planned) Hz for the streams the link budget lowered."""
    if plan is None:
        return {}
    return {
        mavlink2.mavlink_map[m].msgname: (plan.asked_hz[m], f)
        for m, f in plan.rates_hz.items()
        if f != plan.asked_hz.get(m)
    }


def check_link_budget(obs: Observation) -> Row | None:
    """The serial line's byte budget (no row on a network link)."""
    if obs.budget_error is not None:
        return Row("link budget", "too slow", Verdict.BLOCK, obs.budget_error)
    if obs.plan is None or obs.plan.baud is None:
        return None
    if obs.plan.lowered:
        return Row(
            "link budget",
            obs.plan.summary(),
            Verdict.WARN,
            f"the control rate is {obs.plan.control_hz:g} Hz, not the "
            f"{max(obs.plan.asked_hz.values()):g} Hz asked for: a faster baud rate (921600) "
            "flies at the rate asked",
        )
    return Row("link budget", obs.plan.summary(), Verdict.OK)


def check_signing(obs: Observation, backend: str) -> Row:
    """MAVLink 2 signing between the autopilot and this companion."""
    if obs.signing_error is not None:
        return Row("signing", "refused", Verdict.BLOCK, obs.signing_error)
    v = obs.signature_verdicts
    if obs.signing_key:
        refused = sum(n for k, n in v.items() if k not in ("accepted", "unsigned_allowed"))
        detail = f"; {refused} refused ({', '.join(f'{n} {k}' for k, n in v.items())})"
        return Row(
            "signing",
            f"on, key {obs.signing_key}: {v.get('accepted', 0)} autopilot messages verified"
            + (detail if refused else "")
            + ", commands acknowledged",
            Verdict.OK,
        )
    if obs.autopilot_signs:
        cannot = " (and the MAVSDK backend cannot sign)" if backend == "mavsdk" else ""
        return Row(
            "signing",
            "the autopilot signs; this companion does not" + cannot,
            Verdict.WARN,
            "the autopilot takes unsigned commands on this link, so setpoints are not "
            "authenticated: give the companion its key (--signing-key FILE)",
        )
    return Row("signing", "off: neither side signs", Verdict.OK)


def percentile_ms(values_s: list[float] | np.ndarray, q: float) -> float:
    return float(np.percentile(np.asarray(values_s), q)) * 1e3


def link_s(obs: Observation) -> list[float] | None:
    """t_link for each answered TIMESYNC (see the legend), or None where the autopilot's clock
    does not keep wall-clock rate over the window (within CLOCK_RATE_TOL)."""
    if len(obs.frames) < 2 or not obs.answers:
        return None
    (t0_ms, r0_ns), (t1_ms, r1_ns) = obs.frames[0], obs.frames[-1]
    if t1_ms <= t0_ms or abs((r1_ns - r0_ns) / ((t1_ms - t0_ms) * 1e6) - 1.0) > CLOCK_RATE_TOL:
        return None
    offset_ns = min(r_ns - t_ms * 1_000_000 for t_ms, r_ns in obs.frames)
    return [(tc1 + offset_ns - ts1) * 1e-9 for ts1, tc1 in obs.answers]


def check_round_trip(obs: Observation, period_s: float) -> Row:
    answered = len(obs.rtt_s)
    if answered == 0:
        return Row(
            "round trip",
            f"0 of {obs.pings} TIMESYNC answered",
            Verdict.WARN,
            "unknown link delay: the autopilot does not answer TIMESYNC on this link",
        )
    p50, p99 = percentile_ms(obs.rtt_s, 50), percentile_ms(obs.rtt_s, 99)
    text = f"p50 {p50:.2f} ms, p99 {p99:.2f} ms ({answered} of {obs.pings})"
    up = link_s(obs)
    if up is None:
        one_way_ms, slowest_ms, slow_limit = p50 / 2.0, p99, RTT_P99_WARN_PERIODS
        text += "; one way taken as half"
    else:  # the link's own time: the answers' wait for the autopilot's next send is out
        one_way_ms = max(0.0, percentile_ms(up, 50))
        slowest_ms, slow_limit = max(0.0, percentile_ms(up, 99)), 1.0
        text += (
            f"; frame down + setpoint up p50 {one_way_ms:.1f} ms, p99 {slowest_ms:.1f} ms (+-1 ms)"
        )
    period_ms = period_s * 1e3
    if one_way_ms > period_ms:
        return Row(
            "round trip",
            text,
            Verdict.BLOCK,
            f"the link takes over a control period ({period_ms:.1f} ms): setpoints reach the "
            "autopilot after the next frame; use a faster link (serial at 921600, a wired "
            "network)",
        )
    if one_way_ms > OK_PERIOD_SHARE * period_ms:
        return Row(
            "round trip",
            text,
            Verdict.WARN,
            "the link takes over half a control period: setpoints arrive late in the frame",
        )
    if slowest_ms > slow_limit * period_ms:
        return Row(
            "round trip",
            text,
            Verdict.WARN,
            f"the slowest (p99) over {slow_limit:g} control period(s): a busy computer or "
            "link now and then delays setpoints by a frame or more",
        )
    if answered < (1.0 - PING_LOSS_WARN) * obs.pings:
        return Row("round trip", text, Verdict.WARN, "the link loses messages")
    return Row("round trip", text, Verdict.OK)


# -- readiness -------------------------------------------------------------------------------


def check_readiness(obs: Observation) -> list[Row]:
    rows = []
    if obs.prearm_ok is None:
        rows.append(
            Row(
                "arming checks",
                "no SYS_STATUS",
                Verdict.BLOCK,
                "the session waits for SYS_STATUS's PREARM_CHECK bit before it arms",
            )
        )
    elif obs.prearm_ok:
        rows.append(Row("arming checks", "passing (SYS_STATUS PREARM_CHECK)", Verdict.OK))
    else:
        last = f" (last message: {obs.texts[-1]!r})" if obs.texts else ""
        rows.append(
            Row(
                "arming checks",
                "failing" + last,
                Verdict.BLOCK,
                "the autopilot would refuse to arm: see its messages in a ground station; "
                "an autopilot that just booted needs up to a minute",
            )
        )
    if obs.home:
        rows.append(Row("home position", "received (HOME_POSITION)", Verdict.OK))
    else:
        rows.append(
            Row(
                "home position",
                "none",
                Verdict.BLOCK,
                "no HOME_POSITION: the autopilot has no position fix or estimator origin yet",
            )
        )
    if obs.gps_fix_type is None:
        rows.append(
            Row(
                "GPS",
                "no GPS_RAW_INT",
                Verdict.WARN,
                "fix unknown (fine where the position comes from vision or motion capture)",
            )
        )
    else:
        fix = mavlink2.enums["GPS_FIX_TYPE"].get(obs.gps_fix_type)
        text = f"{fix.name if fix else obs.gps_fix_type}, {obs.gps_satellites} satellites"
        if obs.gps_fix_type >= mavlink2.GPS_FIX_TYPE_3D_FIX:
            rows.append(Row("GPS", text, Verdict.OK))
        else:
            rows.append(
                Row(
                    "GPS",
                    text,
                    Verdict.WARN,
                    "no 3D fix: fine only where another source gives the position",
                )
            )
    if not obs.estimate:
        rows.append(
            Row(
                "estimate",
                "none",
                Verdict.BLOCK,
                "the companion's estimator got no attitude and local position "
                "(ATTITUDE_QUATERNION, LOCAL_POSITION_NED)",
            )
        )
    else:
        text = f"companion EKF running, {obs.ekf_gated_fraction:.1%} of measurements gated"
        if obs.ekf_gated_fraction > GATED_WARN:
            rows.append(
                Row(
                    "estimate",
                    text,
                    Verdict.WARN,
                    "the estimator rejects many measurements: loosen its [estimator] noise "
                    "settings for this autopilot",
                )
            )
        else:
            rows.append(Row("estimate", text, Verdict.OK))
    return rows


# -- the companion computer -------------------------------------------------------------------


def check_compute(obs: Observation, period_s: float) -> Row:
    if not obs.compute_ms:
        return Row("control step", "not measured", Verdict.BLOCK, "the controller did not run")
    ms = np.asarray(obs.compute_ms)
    p50, p99 = float(np.percentile(ms, 50)), float(np.percentile(ms, 99))
    period_ms = period_s * 1e3
    text = f"{obs.compute_label}: p50 {p50:.2f} ms, p99 {p99:.2f} ms of {period_ms:.1f} ms"
    if p99 > period_ms:
        return Row(
            "control step",
            text,
            Verdict.BLOCK,
            "this computer cannot keep the control rate: a lighter controller, a frozen "
            "network (--frozen), or a lower link.stream_rate_hz",
        )
    if p99 > OK_PERIOD_SHARE * period_ms:
        return Row("control step", text, Verdict.WARN, "over half the control period")
    return Row("control step", text, Verdict.OK)


def run_bytes(obs: Observation, need: Needs, period_s: float) -> float:
    """One run's record [bytes]: the tlog at the link's byte rate plus the steps table."""
    return need.run_s * (obs.link_bytes_per_s + need.frame_bytes / period_s)


def check_disk(obs: Observation, need: Needs, period_s: float) -> Row:
    size = run_bytes(obs, need, period_s)
    where = obs.record_dir
    if obs.free_bytes is None or not obs.record_writable:
        return Row(
            "record disk",
            f"{where}: not writable",
            Verdict.BLOCK,
            "the run record cannot be written: set record.out_dir to a writable directory",
        )
    runs = obs.free_bytes / size if size > 0 else math.inf
    text = f"{obs.free_bytes / 1e6:.0f} MB free in {where}, about {size / 1e6:.1f} MB per run"
    if runs < RUNS_MIN:
        return Row(
            "record disk",
            text,
            Verdict.BLOCK,
            "no room for a run's record: free space, or rotate records ([record] keep_runs)",
        )
    if runs < RUNS_WANTED:
        return Row(
            "record disk",
            text,
            Verdict.WARN,
            f"room for {runs:.0f} runs: rotate records ([record] keep_runs / keep_mb)",
        )
    return Row("record disk", text, Verdict.OK)


# -- all together --------------------------------------------------------------------------------


def evaluate(obs: Observation, need: Needs, cfg) -> list[Row]:
    """Every row for ``obs`` under the companion config ``cfg``
    (:class:`dmrac.companion.config.CompanionConfig`)."""
    if obs.signing_error is not None:  # nothing past the heartbeat can be trusted
        identity = check_autopilot(obs)[:1] if obs.vehicle is not None else []
        return [*identity, check_signing(obs, cfg.link.backend)]
    rows = check_autopilot(obs)
    if obs.profile is None:
        return rows
    rows.append(check_signing(obs, cfg.link.backend))
    budget = check_link_budget(obs)
    if budget is not None:
        rows.append(budget)
    if obs.budget_error is not None:
        return rows
    period_s = control_period_s(obs, need)
    if obs.profile is PX4:
        rows += check_px4_failsafes(obs, period_s)
    elif obs.profile is ARDUPILOT:
        rows += check_ardupilot_failsafes(obs, period_s, cfg.autopilot.guided_thrust)
    hover = obs.params.get(obs.profile.hover_thrust_param)
    rows.append(
        check_hover_thrust(
            obs.profile, hover, cfg.vehicle.hover_thrust_source, cfg.vehicle.hover_thrust
        )
    )
    rows += check_rates(obs, need)
    rows.append(check_round_trip(obs, period_s))
    rows += check_readiness(obs)
    rows.append(check_compute(obs, period_s))
    rows.append(check_disk(obs, need, period_s))
    return rows


def blocking(rows: list[Row]) -> list[Row]:
    return [r for r in rows if r.verdict == Verdict.BLOCK]
