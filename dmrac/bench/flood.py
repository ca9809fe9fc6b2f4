"""Companion under a datagram flood (issue 12, item 6): does its control period hold?

A real-time hover on ``calm``: the plant in its own process (``dmrac sitl``, real time,
sending to the companion's ``udpin`` port as PX4 SITL does), the companion (pymavlink) in
this one, and a stranger in a third process writing :data:`FLOOD_HZ` datagrams/s to the
companion's port from the first control step to the end of the flight (noise, truncated
frames, another system's heartbeat: :func:`flood_pool`). The same flight without the flood
is the baseline, since the plant's real-time pacing has a jitter of its own.

- Control period: wall time between two consecutive control steps of the fly phase; its
  nominal value is the plant's frame period (``calm``'s ATTITUDE_QUATERNION, 50 Hz:
  20 ms). Target: p99 of |period - nominal| within 2 ms at the flood.
- Frames missed, per flight: the fly phase's frames the loop did not step (a frame lost,
  e.g. in a socket buffer the flood filled, or one the real-time plant did not send).
- Counts at the flood: the datagrams the companion dropped as foreign, the datagrams the
  stranger received (the companion must send it none), and the UDP receive-buffer drops of
  the machine during the flood's flight (``/proc/net/snmp`` ``RcvbufErrors``: every
  socket's, so other processes' too; where the frames missed went).
"""

from __future__ import annotations

import math
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dmrac.net import free_udp_port

FLOOD_HZ = 10_000
SCENARIO = "calm"
CASES = ("clean", "flood")
_QUANTILES = ("p50", "p99", "dev_p99")
#: the figures run() reports (the docstring above defines each): per flight the control
#: period's p50 and p99 and the p99 of its deviation from the nominal period [ms] and the
#: frames missed; at the flood, the rate achieved [1/s], the datagrams dropped as foreign,
#: those the stranger received, the machine's receive-buffer drops
FIGURES = (
    *(f"control_period_{q}_ms_{case}" for case in CASES for q in _QUANTILES),
    *(f"frames_missed_{case}" for case in CASES),
    "flood_datagrams_per_s",
    "flood_foreign_datagrams",
    "flood_replies",
    "flood_rcvbuf_errors",
)
SNMP = Path("/proc/net/snmp")
#: a stranger's datagrams to cycle through: this many of random bytes, then the others
_NOISE_DATAGRAMS = 64
_MAX_NOISE_BYTES = 280
#: the stranger's pacing: a burst every millisecond
_BURSTS_PER_S = 1000
#: its ids: a ground station of another system
_STRANGER_IDS = (42, 190)

#: the stranger's process: argv port, rate, pool file (hex, a datagram a line). It sends
#: until SIGTERM, counting what comes back, then prints "sent received wall_s".
_FLOODER = """
import signal, socket, sys, time
port, rate, pool = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
bursts = int(sys.argv[4])
pool = [bytes.fromhex(line) for line in open(pool).read().split()]
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.setblocking(False)
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
burst = max(1, int(rate / bursts))
sent = received = 0
t0 = time.monotonic()
print("flooding", flush=True)
while not stop:
    for _ in range(burst):
        try:
            sock.sendto(pool[sent % len(pool)], ("127.0.0.1", port))
        except OSError:
            pass
        sent += 1
    while True:
        try:
            sock.recvfrom(65535)
        except OSError:
            break
        received += 1
    pause = t0 + sent / rate - time.monotonic()
    if pause > 0:
        time.sleep(pause)
print(sent, received, time.monotonic() - t0, flush=True)
"""


def flood_pool() -> list[bytes]:
    """What the stranger sends, in turn: noise, a truncated frame, a ground station's
    heartbeat (another system)."""
    from dmrac.protocols.mavlink import codec, mavlink2

    rng = random.Random(0)
    mav = codec(*_STRANGER_IDS)
    beat = mav.heartbeat_encode(
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0
    ).pack(mav)
    noise = [
        bytes(rng.getrandbits(8) for _ in range(rng.randint(1, _MAX_NOISE_BYTES)))
        for _ in range(_NOISE_DATAGRAMS)
    ]
    return [*noise, beat[: len(beat) // 2], beat]


class Flooder:
    """The stranger's process (started by :meth:`start`, stopped by :meth:`stop`)."""

    def __init__(self, port: int, rate_hz: float, pool_file: Path) -> None:
        pool_file.write_text("\n".join(d.hex() for d in flood_pool()) + "\n")
        self.args = [sys.executable, "-c", _FLOODER, str(port), str(rate_hz), str(pool_file)]
        self.args.append(str(_BURSTS_PER_S))
        self.proc: subprocess.Popen | None = None
        self.started = False
        self.sent = self.received = 0
        self.wall_s = 0.0

    def start(self) -> None:
        self.started = True
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != "flooding":
            raise RuntimeError("the flooder did not start")

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.terminate()
        out = self.proc.communicate(timeout=10.0)[0].split()
        if len(out) != 3:
            raise RuntimeError(f"the flooder did not report its counts: {out!r}")
        self.sent, self.received, self.wall_s = int(out[0]), int(out[1]), float(out[2])
        self.proc = None

    @property
    def rate_hz(self) -> float:
        return self.sent / self.wall_s if self.wall_s > 0 else 0.0


def rcvbuf_errors() -> int | None:
    """The machine's UDP datagrams dropped for a full receive buffer so far (Linux; None
    elsewhere)."""
    try:
        lines = [line.split() for line in SNMP.read_text().splitlines() if line.startswith("Udp:")]
    except OSError:
        return None
    head, values = lines[0], lines[1]
    return int(values[head.index("RcvbufErrors")])


@dataclass
class FloodFlight:
    """One hover: its summary, the fly phase's control steps, the flood's counts."""

    summary: dict
    step_wall_s: np.ndarray  # wall time of each fly-phase control step
    step_t_s: np.ndarray  # its telemetry time
    frame_period_s: float
    flood: Flooder | None
    rcvbuf_errors: int | None  # the machine's, during the flight (see rcvbuf_errors())

    @property
    def periods_s(self) -> np.ndarray:
        return np.diff(self.step_wall_s)

    @property
    def frames_missed(self) -> int:
        """Fly-phase frames the loop did not step: gaps of more than one frame period."""
        frames = np.rint(np.diff(self.step_t_s) / self.frame_period_s).astype(int)
        return int(np.sum(np.maximum(frames - 1, 0)))


def hover(duration_s: float, flood_hz: float | None, out: Path) -> FloodFlight:
    """A real-time hover of ``duration_s`` (fly phase), with a stranger flooding the
    companion's port at ``flood_hz`` from its first control step (None: no flood)."""
    from dmrac.companion.config import CompanionConfig
    from dmrac.companion.phases import Phase
    from dmrac.companion.runner import fly
    from dmrac.plant_sitl import load_scenario

    frame_period_s = 1.0 / load_scenario(SCENARIO).telemetry.attitude_quaternion
    port = free_udp_port()
    tag = "clean" if flood_hz is None else "flood"
    plant = subprocess.Popen(
        [sys.executable, "-m", "dmrac", "sitl", "--scenario", SCENARIO]
        + ["--link", f"udpout://127.0.0.1:{port}", "--out", str(out / f"plant-{tag}")],
        stdout=subprocess.PIPE,
        text=True,
    )
    flooder = None if flood_hz is None else Flooder(port, flood_hz, out / "flood.hex")
    wall: list[float] = []
    times: list[float] = []

    def on_step(phase: Phase, t_s: float, error_m: float) -> None:
        if flooder is not None and not flooder.started:
            flooder.start()  # at the first step: the companion has chosen its autopilot
        if phase == Phase.FLY:
            wall.append(time.perf_counter())
            times.append(t_s)

    cfg = CompanionConfig().with_values(
        link__url=f"udpin://127.0.0.1:{port}",
        trajectory__name="hover",
        trajectory__duration_s=duration_s,
        record__plots=False,
        record__out_dir=str(out),
    )
    drops0 = rcvbuf_errors()
    try:
        if not plant.stdout.readline().startswith("dmrac sitl:"):  # its links are bound
            raise RuntimeError("dmrac sitl did not start")
        record = fly(cfg, out / f"companion-{tag}", on_step=on_step)
    finally:
        if flooder is not None:
            flooder.stop()
        plant.terminate()
        plant.wait(10.0)
    drops1 = rcvbuf_errors()
    drops = None if drops0 is None or drops1 is None else drops1 - drops0
    return FloodFlight(
        record.summary, np.array(wall), np.array(times), frame_period_s, flooder, drops
    )


def run(quick: bool = False) -> dict[str, float]:
    duration_s = 5.0 if quick else 30.0
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case in CASES:
            flight = hover(duration_s, FLOOD_HZ if case == "flood" else None, Path(tmp))
            if flight.summary["outcome"] != "completed":
                raise RuntimeError(
                    f"the {case} hover did not complete: {flight.summary['outcome']}"
                )
            ms = flight.periods_s * 1e3
            dev = np.abs(ms - flight.frame_period_s * 1e3)
            figures[f"control_period_p50_ms_{case}"] = float(np.percentile(ms, 50))
            figures[f"control_period_p99_ms_{case}"] = float(np.percentile(ms, 99))
            figures[f"control_period_dev_p99_ms_{case}"] = float(np.percentile(dev, 99))
            figures[f"frames_missed_{case}"] = float(flight.frames_missed)
            if case == "flood":
                figures["flood_datagrams_per_s"] = float(flight.flood.rate_hz)
                figures["flood_foreign_datagrams"] = float(
                    flight.summary["link"]["foreign_datagrams"]
                )
                figures["flood_replies"] = float(flight.flood.received)
                drops = flight.rcvbuf_errors
                figures["flood_rcvbuf_errors"] = math.nan if drops is None else float(drops)
    return figures
