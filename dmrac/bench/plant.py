"""Benchmark of the whole plant: real-time factor with its MAVLink streams and record.

``plant_rtf``: simulated seconds per wall second of a :class:`Plant` running flat out
(``speed = inf``) with the default scenario, physics rate and telemetry streams, its full
run record (truth at every step, tlog) and no client: the streams go, as PX4 SITL's do,
to a UDP port where nobody listens. The vehicle rests disarmed on the ground; the
autopilot cycle, every stream and the record run exactly as in flight.
``plant_rtf_steps_per_s`` is the same as physics steps per second.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from dmrac.net import free_udp_port

#: the figures run() reports (the docstring above defines each)
FIGURES = ("plant_rtf", "plant_rtf_steps_per_s")
WARMUP_SIM_S = 1.0  # excludes the compiled model's first call (cache load / JIT)


def run(quick: bool = False) -> dict[str, float]:
    from dmrac.plant_sitl import Plant, load_scenario

    wall_s = 3.0 if quick else 10.0
    with tempfile.TemporaryDirectory(prefix="dmrac-bench-") as tmp:
        plant = Plant(
            load_scenario("default"),
            links=[f"udpout://127.0.0.1:{free_udp_port()}"],
            clock="realtime",
            speed=float("inf"),
            run_dir=Path(tmp) / "run",
        )
        with plant:
            while plant.sim.time_s < WARMUP_SIM_S:
                time.sleep(0.01)
            sim0, wall0 = plant.sim.time_s, time.perf_counter()
            time.sleep(wall_s)
            sim1, wall1 = plant.sim.time_s, time.perf_counter()
        rtf = (sim1 - sim0) / (wall1 - wall0)
    return {"plant_rtf": rtf, "plant_rtf_steps_per_s": rtf / plant.sim.physics_dt_s}
