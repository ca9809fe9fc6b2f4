"""A serial link's byte budget: what the streams asked for cost, and the rates that fit
(pure: no I/O).

Legend:
  B      baud rate [bit/s]; a byte is 10 bits on the wire (8N1), so the line carries B / 10
         bytes/s each way (a UART is full duplex)
  s      the share of B / 10 the plan may fill (``link.budget_share``); the rest is for
         what is not planned: command acks, parameters, texts, bursts
  L_m    message m's longest MAVLink 2 frame [bytes]: 10 header + its payload with every
         extension + 2 CRC (+ 13 when signed); MAVLink 2 trims trailing zero bytes of a
         payload, the budget counts none trimmed
  f_m    its rate [Hz]
  down   sum_m L_m f_m over what the autopilot sends: the streams asked for plus its own
         (``AutopilotProfile.own_streams``: HEARTBEAT, TIMESYNC) [bytes/s]
  up     what the companion sends: a setpoint (or a lockstep tick) per frame and its
         HEARTBEAT [bytes/s]
  f_c    the control rate: ATTITUDE_QUATERNION (the frame the session steps on) and
         HIGHRES_IMU (the estimator's prediction input) stream at it

The plan keeps the rates asked for when down and up both fit s B / 10. Otherwise f_c is
the highest rate of CONTROL_RATES_HZ below the one asked for at which they fit, taken in
this order: LOCAL_POSITION_NED at f_c and the status streams as asked; then
LOCAL_POSITION_NED and the status streams at their least rates (LEAST_HZ: what the
estimator and the session's phases still work with). Below MIN_CONTROL_HZ nothing fits:
the link is too slow to fly on (:class:`LinkBudgetError`). Links without a baud rate
(UDP, TCP) have no budget here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from dmrac.errors import UserError
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.signing import BLOCK_BYTES
from dmrac.protocols.urls import LinkUrl

if TYPE_CHECKING:
    from dmrac.companion.config import LinkConfig
    from dmrac.companion.profiles import AutopilotProfile

BITS_PER_BYTE = 10  # 8N1
FRAMING_BYTES = 12  # MAVLink 2: 10 header + 2 CRC
DEFAULT_SHARE = 0.8
#: control rates the plan chooses from [Hz]: each period a whole number of milliseconds and
#: of the autopilots' 400 Hz (2.5 ms) loops, so every frame interval is the same
CONTROL_RATES_HZ = (250.0, 200.0, 100.0, 50.0, 40.0, 25.0, 20.0)
#: slower, the attitude loop's reference model (10 rad/s) is no longer sampled well
MIN_CONTROL_HZ = 20.0

_ATTITUDE = mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
_IMU = mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU
_POSITION = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
#: streams at the control rate f_c
CONTROL_STREAMS = (_ATTITUDE, _IMU)
#: the least rate [Hz] each stream may be lowered to: the estimator's position update
#: (preflight's POSITION_MIN_HZ) and the status the session reads
LEAST_HZ = {
    _POSITION: 10.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
#: the companion's own messages: one of these per frame (a setpoint, or a lockstep tick)
UPLINK_PER_FRAME = (
    mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    mavlink2.MAVLINK_MSG_ID_TIMESYNC,
)
UPLINK_HEARTBEAT_HZ = 1.0


class LinkBudgetError(UserError):
    """The link cannot carry the least the control loop needs."""


def frame_bytes(msg_id: int, signed: bool = False) -> int:
    """L_m: the longest MAVLink 2 frame of message ``msg_id`` [bytes]."""
    payload = mavlink2.mavlink_map[msg_id].unpacker.size
    return FRAMING_BYTES + payload + (BLOCK_BYTES if signed else 0)


def load_bytes_per_s(rates_hz: dict[int, float], signed: bool = False) -> float:
    """sum_m L_m f_m over ``rates_hz`` (message id -> Hz; off streams, <= 0, cost nothing)."""
    return sum(frame_bytes(m, signed) * f for m, f in rates_hz.items() if f > 0)


def _name(msg_id: int) -> str:
    return mavlink2.mavlink_map[msg_id].msgname


@dataclass(frozen=True)
class StreamPlan:
    """The rates to ask for and, on a link with a baud rate, how they fit it."""

    rates_hz: dict[int, float]  # message id -> Hz (-1: off), what the link asks for
    asked_hz: dict[int, float]  # what the configuration asked for
    baud: int | None = None  # None: no budget (a network link)
    capacity_bytes_per_s: float = 0.0  # s B / 10
    down_bytes_per_s: float = 0.0
    up_bytes_per_s: float = 0.0
    asked_down_bytes_per_s: float = 0.0
    own_hz: dict[int, float] = field(default_factory=dict)

    @property
    def control_hz(self) -> float:
        """f_c as planned (0: the autopilot's own rate, on a link without a budget)."""
        return max(0.0, self.rates_hz.get(_ATTITUDE, 0.0))

    @property
    def lowered(self) -> bool:
        return self.rates_hz != self.asked_hz

    def summary(self) -> str:
        """A short line: the load against the line and the control rate (preflight's row)."""
        line = (
            f"{self.baud} baud: down {self.down_bytes_per_s:.0f} of "
            f"{self.capacity_bytes_per_s:.0f} B/s usable, up {self.up_bytes_per_s:.0f}; "
            f"control rate {self.control_hz:g} Hz"
        )
        if self.lowered:
            asked = self.asked_hz.get(_ATTITUDE, 0.0)
            line += f" ({asked:g} Hz needs {self.asked_down_bytes_per_s:.0f} B/s)"
        return line

    def describe(self) -> str:
        """One line for the session's events: what was chosen and why, stream by stream."""
        if self.baud is None:
            return "no byte budget (a network link)"
        share = self.down_bytes_per_s / self.capacity_bytes_per_s
        line = (
            f"serial at {self.baud} baud: {self.capacity_bytes_per_s:.0f} B/s usable; "
            f"down {self.down_bytes_per_s:.0f} B/s ({share:.0%}), up {self.up_bytes_per_s:.0f} B/s"
        )
        if not self.lowered:
            return f"{line}; the streams fit at the rates asked for ({self.control_hz:g} Hz)"
        changed = ", ".join(
            f"{_name(m)} {self.asked_hz[m]:g} -> {f:g} Hz"
            for m, f in self.rates_hz.items()
            if f != self.asked_hz.get(m)
        )
        return (
            f"{line}; the rates asked for need {self.asked_down_bytes_per_s:.0f} B/s down, "
            f"so the control rate is {self.control_hz:g} Hz: {changed}"
        )


def _uplink(control_hz: float, signed: bool) -> float:
    per_frame = max(frame_bytes(m, signed) for m in UPLINK_PER_FRAME)
    beat = frame_bytes(mavlink2.MAVLINK_MSG_ID_HEARTBEAT, signed) * UPLINK_HEARTBEAT_HZ
    return per_frame * control_hz + beat


def plan(
    asked_hz: dict[int, float],
    own_hz: dict[int, float],
    url: LinkUrl,
    share: float = DEFAULT_SHARE,
    signed: bool = False,
) -> StreamPlan:
    """The plan for the rates ``asked_hz`` on ``url`` (see the module docstring);
    ``own_hz``: what the autopilot sends without being asked."""
    if url.scheme != "serial":
        return StreamPlan(dict(asked_hz), dict(asked_hz))
    capacity = share * url.baud / BITS_PER_BYTE
    own = load_bytes_per_s(own_hz, signed)
    asked_f_c = asked_hz.get(_ATTITUDE, 0.0)

    def make(rates: dict[int, float]) -> StreamPlan:
        f_c = max(0.0, rates.get(_ATTITUDE, 0.0))
        return StreamPlan(
            rates,
            dict(asked_hz),
            url.baud,
            capacity,
            own + load_bytes_per_s(rates, signed),
            _uplink(f_c, signed),
            own + load_bytes_per_s(asked_hz, signed),
            dict(own_hz),
        )

    def fits(p: StreamPlan) -> bool:
        return p.down_bytes_per_s <= capacity and p.up_bytes_per_s <= capacity

    asked = make(dict(asked_hz))
    if fits(asked):
        return asked
    for f_c in (f for f in CONTROL_RATES_HZ if MIN_CONTROL_HZ <= f < asked_f_c):
        at_rate = dict(asked_hz)
        at_rate.update(dict.fromkeys(CONTROL_STREAMS, f_c))
        if _POSITION in at_rate:
            at_rate[_POSITION] = min(at_rate[_POSITION], f_c)
        least = dict(at_rate)
        for m, f in LEAST_HZ.items():
            if m in least and least[m] > 0:
                least[m] = min(least[m], f)
        for rates in (at_rate, least):
            candidate = make(rates)
            if fits(candidate):
                return candidate
    slowest = dict(asked_hz)
    slowest.update(dict.fromkeys(CONTROL_STREAMS, MIN_CONTROL_HZ))
    for m, f in LEAST_HZ.items():
        if m in slowest and slowest[m] > 0:
            slowest[m] = min(slowest[m], f)
    need = make(slowest)
    raise LinkBudgetError(
        f"link {url}: {url.baud} baud carries {capacity:.0f} B/s of MAVLink at "
        f"link.budget_share {share:g}, and the least the control loop needs "
        f"({MIN_CONTROL_HZ:g} Hz frames) is {max(need.down_bytes_per_s, need.up_bytes_per_s):.0f}"
        " B/s: use a faster baud rate (921600)"
    )


def plan_streams(profile: AutopilotProfile, cfg: LinkConfig, signed: bool) -> StreamPlan:
    """The plan for a flight with ``profile`` over the link ``cfg`` describes: on a serial
    link every stream at a rate of ours (``link.stream_rate_hz``, else 50 Hz), fitted to
    the line; elsewhere the profile's rates as they are."""
    url = LinkUrl.parse(cfg.url)
    asked = profile.stream_rates(cfg.stream_rate_hz, explicit=url.scheme == "serial")
    return plan(asked, profile.own_streams, url, cfg.budget_share, signed)
