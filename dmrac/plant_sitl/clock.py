"""When the plant steps: real time, N times real time, as fast as possible, or lockstep.

- realtime (``speed`` = 1, or N): simulated time follows the wall clock times ``speed``; the
  plant steps physics until it has caught up, then waits for datagrams until the next step
  is due. If it falls more than MAX_LAG_S (wall) behind, it drops the lag rather than
  running a burst of steps (counted as ``realtime_overruns``).
- ``speed = inf``: steps back to back, reading datagrams once per POLL_PERIOD_S simulated.
- lockstep (dmrac.protocols.lockstep): steps to the next frame, then reads datagrams until
  the frame's ack; no ack within ``ack_timeout_s`` (wall) advances anyway and is counted
  (``lockstep_ack_timeouts``). Before the first ack the plant stays at time 0 and repeats
  frame 0 every FIRST_ACK_REPEAT_S, so a client that connects late still finds it.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol

MAX_LAG_S = 0.25
POLL_PERIOD_S = 0.02  # simulated time between reads when running flat out
WAIT_SLICE_S = 0.1  # longest single wait, so that stop() is seen promptly
FIRST_ACK_REPEAT_S = 0.02  # the frame stream's default period: a client waits no longer


class Engine(Protocol):
    """What a clock drives (dmrac.plant_sitl.plant.Engine)."""

    dt_s: float

    @property
    def time_s(self) -> float: ...

    def step(self) -> int | None:
        """One physics step and its telemetry; the frame's time_boot_ms if one was sent."""

    def receive(self, timeout_s: float, ack_ms: int | None = None) -> bool:
        """Handle datagrams for up to ``timeout_s``; True once frame ``ack_ms`` is acked."""

    def resend_frame(self) -> None: ...

    def count(self, name: str) -> None: ...


def run_realtime(engine: Engine, speed: float, stop: threading.Event) -> None:
    dt = engine.dt_s
    steps_per_poll = max(1, round(POLL_PERIOD_S / dt))
    if math.isinf(speed):
        while not stop.is_set():
            for _ in range(steps_per_poll):
                engine.step()
            engine.receive(0.0)
        return
    wall0, sim0 = time.monotonic(), engine.time_s
    while not stop.is_set():
        target = sim0 + (time.monotonic() - wall0) * speed
        for _ in range(steps_per_poll):
            if engine.time_s + 0.5 * dt > target:
                break
            engine.step()
        behind_s = (target - engine.time_s) / speed
        if behind_s > MAX_LAG_S:
            engine.count("realtime_overruns")
            wall0, sim0 = time.monotonic(), engine.time_s
            target = sim0
        wait_s = (engine.time_s + 0.5 * dt - target) / speed
        engine.receive(min(max(wait_s, 0.0), WAIT_SLICE_S))


def run_lockstep(engine: Engine, ack_timeout_s: float, stop: threading.Event) -> None:
    frame_ms = 0
    while not stop.is_set():
        if engine.receive(FIRST_ACK_REPEAT_S, ack_ms=frame_ms):
            break
        engine.resend_frame()
    while not stop.is_set():
        frame = None
        while frame is None and not stop.is_set():  # no frame goes out during a link cut
            frame = engine.step()
        deadline = time.monotonic() + ack_timeout_s
        while not stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                engine.count("lockstep_ack_timeouts")
                break
            if engine.receive(min(remaining, WAIT_SLICE_S), ack_ms=frame):
                break
