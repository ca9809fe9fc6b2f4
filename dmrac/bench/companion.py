"""Companion benchmark: control-step latency and the closed-loop real-time factor.

Each flight is a lockstep baseline circle against the plant in its own process
(``dmrac sitl --lockstep``: two processes, as on a vehicle): in one process the plant's
thread and the companion would take turns on the GIL, so neither figure would be the
companion's alone. Both processes share one CPU: a lockstep loop is sequential (each side
waits for the other), so a second CPU adds nothing but cross-CPU wake-ups, which cost here
(a VM) more than the frame's work; the other CPU stays free (for a trainer, other load).
The plant runs under SCHED_BATCH, which only stops its wake-up from preempting: woken by
the setpoint, it would otherwise take the CPU inside the companion's ``sendto`` and run its
whole frame there, inside the companion's latency figure.

- Latency: time from a telemetry frame's receipt (the link's poll returns it) to the
  setpoint for it sent, per step, at 50, 100 and 250 Hz telemetry (frame, IMU and local
  position at that rate). Targets: p99 < 2 ms.
- Closed loop: simulated seconds per wall second of the whole flight (``fly``: connect to
  the written record; module imports done before), 50 Hz control. Target: >= 15x real time.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dmrac.net import free_udp_port

RATES_HZ = (50, 100, 250)
_QUANTILES = ("p50", "p99", "max")
#: the figures run() reports (the docstring above defines each): latency per rate, the
#: closed-loop real-time factor at 50 Hz, and the 100 Hz p50 / p99 under short names
FIGURES = (
    *(f"control_latency_{q}_ms_{rate}hz" for rate in RATES_HZ for q in _QUANTILES),
    "closed_loop_rtf",
    "control_latency_p50_ms",
    "control_latency_p99_ms",
)
_STREAMS = ("attitude_quaternion", "highres_imu", "local_position_ned")


def _one_cpu() -> set[int]:
    return {min(os.sched_getaffinity(0))}


def _plant_scheduling() -> None:
    if hasattr(os, "SCHED_BATCH"):  # Linux
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        os.sched_setaffinity(0, _one_cpu())


def _flight(rate_hz: int, laps: float, out: Path) -> tuple[dict, float, float]:
    """(summary, simulated s, wall s) of one lockstep baseline circle."""
    import pymavlink.mavutil  # noqa: F401 - imported by the link on connect; not flight time

    from dmrac.companion.config import CompanionConfig
    from dmrac.companion.runner import fly

    config = out / f"telemetry-{rate_hz}.toml"
    config.write_text("[telemetry]\n" + "".join(f"{s} = {rate_hz}\n" for s in _STREAMS))
    port = free_udp_port()
    plant = subprocess.Popen(
        [sys.executable, "-m", "dmrac", "sitl", "--lockstep", "--scenario", "calm"]
        + ["--config", str(config), "--link", f"udpin://127.0.0.1:{port}"]
        + ["--out", str(out / f"plant-{rate_hz}")],
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=_plant_scheduling,
    )
    cfg = CompanionConfig().with_values(
        link__url=f"udpout://127.0.0.1:{port}",
        trajectory__name="circle",
        trajectory__laps=laps,
        controller__name="baseline",
        record__plots=False,
        record__out_dir=str(out),
    )
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_setaffinity") else None
    try:
        if not plant.stdout.readline().startswith("dmrac sitl:"):  # its links are bound
            raise RuntimeError("dmrac sitl did not start")
        if cpus is not None:
            os.sched_setaffinity(0, _one_cpu())
        wall0 = time.perf_counter()
        record = fly(cfg, out / f"companion-{rate_hz}")
        wall = time.perf_counter() - wall0
    finally:
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
        plant.terminate()
        plant.wait(10.0)
    # lockstep starts at frame 0, so the last frame's time is the simulated time flown
    return record.summary, record.summary["duration_s"], wall


def run(quick: bool = False) -> dict[str, float]:
    laps = 0.25 if quick else 2.0
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for rate in RATES_HZ:
            summary, sim, wall = _flight(rate, laps, out)
            for q in _QUANTILES:
                figures[f"control_latency_{q}_ms_{rate}hz"] = summary[f"compute_ms_{q}"]
            if rate == 50:
                figures["closed_loop_rtf"] = sim / wall
    figures["control_latency_p50_ms"] = figures["control_latency_p50_ms_100hz"]
    figures["control_latency_p99_ms"] = figures["control_latency_p99_ms_100hz"]
    return figures
