"""Link impairment: the plant's datagrams lost, delayed, jittered, duplicated, reordered.

A stage between the plant and its sockets, both directions, every peer of every link
(``[impairment]`` in the plant's config, ``dmrac sitl --link-*``). Each direction of each
peer is one :class:`Channel`, a queue in simulated time with a generator of its own, seeded
from the plant's seed and the channel's order of appearance: in lockstep a run repeats
datagram for datagram. Per datagram, in this order:

  loss       dropped with probability ``loss``
  delay      delivered ``delay_ms`` + U(-``jitter_ms``, +``jitter_ms``) later (never before
             it was sent), in simulated time: a datagram sent at T arrives at T + delay.
             A channel is a queue: a datagram never overtakes the one before it (jitter
             changes the spacing, not the order)
  duplicate  with probability ``duplicate`` a copy arrives right after it
  reorder    with probability ``reorder`` it is held back until the next datagram of its
             channel has been delivered (at most REORDER_HOLD_MAX_S), which overtakes it

Every datagram draws the same four numbers whatever the settings, so runs that differ only
in a rate (a robustness ramp) lose nested sets of datagrams under one seed. Counters, in the
plant's stats: ``impairment.<direction>.{datagrams, lost, duplicated, reordered}``, direction
``downlink`` (plant -> client) or ``uplink`` (client -> plant). An outage (the link cut
entirely) is not this module's: :meth:`dmrac.plant_sitl.plant.Plant.cut_link`.

Lockstep (docs/plant.md): a frame's ack is the simulation's clock, not the link's traffic.
The plant takes it when the datagram arrives, even one the uplink then loses or delays;
the datagram's messages (the setpoint among them) take effect when the uplink delivers
them. The plant waits for an ack only when a fresh frame has been delivered to the client.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections import Counter
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np

#: longest simulated time a reordered datagram waits for the next one to overtake it
REORDER_HOLD_MAX_S = 0.1
_IMPAIRMENT_STREAM = 3  # SeedSequence key (the plant's 1 and 2 are sensor noise and origin)
DIRECTIONS = ("downlink", "uplink")
_MS = 1e-3
#: simulated time is a float sum of physics steps: due within this is due [s]
_DUE_TOL_S = 1e-9


class Channel:
    """One direction of one peer: items submitted at simulated time t come out of
    :meth:`release` at t + their delay, in order, or never, or twice (module docstring)."""

    def __init__(self, cfg, rng: random.Random, stats: Counter, direction: str):
        self._cfg = cfg
        self._rng = rng
        self._stats = stats
        self._key = f"impairment.{direction}."
        self._queue: list[tuple[float, int, Any]] = []
        self._order = itertools.count()
        self._last_at = -np.inf  # delivery time of the latest item queued (FIFO)
        self._held: tuple[float, Any] | None = None  # (since, item) of a reordered one

    def submit(self, now_s: float, item: Any) -> None:
        cfg, draw = self._cfg, self._rng.random
        u_loss, u_delay, u_dup, u_reorder = draw(), draw(), draw(), draw()
        self._stats[self._key + "datagrams"] += 1
        if u_loss < cfg.loss:
            self._stats[self._key + "lost"] += 1
            return
        delay_s = max(0.0, cfg.delay_ms + cfg.jitter_ms * (2.0 * u_delay - 1.0)) * _MS
        at = max(now_s + delay_s, self._last_at)
        copies = 2 if u_dup < cfg.duplicate else 1
        if copies == 2:
            self._stats[self._key + "duplicated"] += 1
        if u_reorder < cfg.reorder and self._held is None:
            self._stats[self._key + "reordered"] += 1
            self._held = (now_s, item)
            for _ in range(copies - 1):
                self._push(at, item)
            return
        for _ in range(copies):
            self._push(at, item)
        if self._held is not None:  # overtaken: it comes right after this one
            self._push(at, self._held[1])
            self._held = None

    def _push(self, at: float, item: Any) -> None:
        self._last_at = at
        heapq.heappush(self._queue, (at, next(self._order), item))

    def release(self, now_s: float) -> list[Any]:
        """Items due at ``now_s``, in their order."""
        if self._held is not None and now_s - self._held[0] >= REORDER_HOLD_MAX_S - _DUE_TOL_S:
            self._push(max(now_s, self._last_at), self._held[1])
            self._held = None
        out = []
        queue = self._queue
        while queue and queue[0][0] <= now_s + _DUE_TOL_S:
            out.append(heapq.heappop(queue)[2])
        return out

    def release_all(self) -> list[Any]:
        """Everything queued, due or not (the lockstep plant before its first ack, whose
        simulated time stands still: no delay can pass)."""
        held, self._held = self._held, None
        out = [item for _, _, item in sorted(self._queue)]
        self._queue.clear()
        if held is not None:
            out.append(held[1])
        return out


class LinkImpairment:
    """Every peer's two channels; ``now_s`` is the plant's simulated time.

    ``send`` takes a datagram the plant sends (downlink) and ``transmit(item)`` puts it on
    the wire once due; ``receive`` takes one that arrived (uplink), and :meth:`delivered`
    hands it back once due.
    """

    def __init__(
        self,
        cfg,
        seed: int,
        stats: Counter,
        now_s: Callable[[], float],
        transmit: Callable[[Any], None],
    ):
        self.cfg = cfg
        self._seed = int(seed)
        self._stats = stats
        self._now_s = now_s
        self._transmit = transmit
        self._channels: dict[tuple[str, Hashable], Channel] = {}
        self._count = dict.fromkeys(DIRECTIONS, 0)

    def _channel(self, direction: str, peer: Hashable) -> Channel:
        channel = self._channels.get((direction, peer))
        if channel is None:
            index = self._count[direction]
            self._count[direction] += 1
            key = (self._seed, _IMPAIRMENT_STREAM, DIRECTIONS.index(direction), index)
            state = int(np.random.SeedSequence(key).generate_state(1)[0])
            channel = Channel(self.cfg, random.Random(state), self._stats, direction)
            self._channels[(direction, peer)] = channel
        return channel

    def send(self, peer: Hashable, item: Any) -> None:
        """A datagram for ``peer`` (downlink); transmitted now if it is due now."""
        now = self._now_s()
        channel = self._channel("downlink", peer)
        channel.submit(now, item)
        for due in channel.release(now):
            self._transmit(due)

    def receive(self, peer: Hashable, item: Any) -> None:
        """A datagram from ``peer`` (uplink), delivered by :meth:`delivered` once due."""
        self._channel("uplink", peer).submit(self._now_s(), item)

    def delivered(self) -> list[Any]:
        """Transmit the downlink's due datagrams; return the uplink's, in order."""
        now = self._now_s()
        out: list[Any] = []
        for (direction, _), channel in self._channels.items():
            if direction == "downlink":
                for due in channel.release(now):
                    self._transmit(due)
            else:
                out.extend(channel.release(now))
        return out

    def release_all(self) -> list[Any]:
        """Put every queued downlink datagram on the wire now and return every queued
        uplink one, due or not (see Channel.release_all)."""
        out: list[Any] = []
        for (direction, _), channel in self._channels.items():
            if direction == "downlink":
                for item in channel.release_all():
                    self._transmit(item)
            else:
                out.extend(channel.release_all())
        return out
