"""The MAVLink command protocol: COMMAND_LONG / COMMAND_INT in, COMMAND_ACK out.

A command is ours when it targets system 1 (or 0, broadcast) and component 1 (or 0, all),
as both autopilots' receivers check; anything else is left for the component it names.
Each handler takes the seven parameters (COMMAND_INT's x, y as degrees, INT32_MAX as NaN,
z as param 7) and the :class:`Request`, and returns a MAV_RESULT, or a tuple of results to
be acknowledged in that order (PX4 acknowledges DO_SET_MODE twice: its MAVLink receiver at
once, then the commander with the real outcome). A command no handler knows is answered
UNSUPPORTED, one whose parameters cannot be used (NaN where a number is needed) DENIED.
``check_int`` lets the personality refuse a COMMAND_INT by its frame before any handler
runs (PX4 only takes MAV_FRAME_GLOBAL_INT).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from dmrac.plant_sitl.endpoint import Endpoints, Peer
from dmrac.protocols.mavlink import AUTOPILOT_COMPID, AUTOPILOT_SYSID, mavlink2

INT32_MAX = 2**31 - 1
DEG_E7 = 1e7


@dataclass(frozen=True)
class Request:
    """Who asked, over which peer, and (COMMAND_INT only) in which frame."""

    peer: Peer
    source_system: int
    source_component: int
    frame: int | None  # None: COMMAND_LONG

    @property
    def is_int(self) -> bool:
        return self.frame is not None


Handler = Callable[[tuple[float, ...], Request], "int | tuple[int, ...]"]


def for_us(msg) -> bool:
    return msg.target_system in (0, AUTOPILOT_SYSID) and msg.target_component in (
        0,
        AUTOPILOT_COMPID,
    )


def _int_coordinate(value: int) -> float:
    return math.nan if value == INT32_MAX else value / DEG_E7


class Commands:
    def __init__(
        self,
        handlers: dict[int, Handler],
        out: Endpoints,
        stats: Counter,
        check_int: Callable[[object], int | None] | None = None,
    ):
        self._handlers = handlers
        self._out = out
        self._stats = stats
        self._check_int = check_int

    def handle(self, msg, peer: Peer) -> None:
        if not for_us(msg):
            self._stats["commands_not_for_us"] += 1
            return
        if msg.get_type() == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6)
            params = tuple(float(v) for v in (*params, msg.param7))
            frame = None
        else:
            params = tuple(float(v) for v in (msg.param1, msg.param2, msg.param3, msg.param4))
            params += (_int_coordinate(msg.x), _int_coordinate(msg.y), float(msg.z))
            frame = int(msg.frame)
        request = Request(peer, msg.get_srcSystem(), msg.get_srcComponent(), frame)
        results = self._results(msg, params, request)
        for result in results if isinstance(results, tuple) else (results,):
            ack = self._out.mav.command_ack_encode(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
            self._out.send(ack, peer)

    def _results(self, msg, params: tuple[float, ...], request: Request):
        if request.is_int and self._check_int is not None:
            refused = self._check_int(msg)
            if refused is not None:
                self._stats["commands_invalid"] += 1
                return refused
        handler = self._handlers.get(msg.command)
        if handler is None:
            self._stats["commands_unsupported"] += 1
            return mavlink2.MAV_RESULT_UNSUPPORTED
        try:
            results = handler(params, request)
            self._stats["commands"] += 1
            return results
        except (ValueError, OverflowError):  # NaN / inf where a number is needed
            self._stats["commands_invalid"] += 1
            return mavlink2.MAV_RESULT_DENIED
