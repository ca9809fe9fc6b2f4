"""Benchmark of the test harness behind the ``dmrac_sitl`` fixture (``dmrac.testing``).

- ``sitl_fixture_start_s``: median wall time of ``start_sitl()`` with the fixture's default
  options (default scenario, real time): config, plant, ports, thread, until the plant's
  HEARTBEAT arrives on the harness's link. ``sitl_fixture_start_first_s`` is the first
  start in this process, which also imports the plant and loads its compiled model.
- ``sitl_client_heartbeat_s_lockstep`` / ``_realtime``: median wall time from the start
  to a pymavlink client's first HEARTBEAT on ``mavlink_url``. In real time the plant
  sends HEARTBEAT at 1 Hz as PX4 does, so a client that binds after the start waits for
  the next one; in lockstep the plant repeats it with frame 0 until the first ack.
- ``sitl_lockstep_takeoff_hover_land_s``: median wall time of the example test
  ``examples/testing/test_pymavlink_hover.py[lockstep]`` (start, take off to 2.5 m, hover
  5 s, land, disarm, stop), run in this process; only where the examples are (a checkout).
"""

from __future__ import annotations

import importlib.util
import math
import statistics
import sys
import time
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "testing" / "pymavlink_flights.py"


def _client_heartbeat_s(clock: str) -> float:
    from pymavlink import mavutil

    from dmrac.testing import SitlOptions, start_sitl

    t0 = time.perf_counter()
    with start_sitl(SitlOptions(clock=clock)) as sitl:
        conn = mavutil.mavlink_connection(sitl.mavlink_url, source_system=255)
        try:
            if conn.wait_heartbeat(timeout=5.0) is None:
                raise RuntimeError(f"no HEARTBEAT on {sitl.mavlink_url} ({clock})")
            return time.perf_counter() - t0
        finally:
            conn.close()


def _example_flights():
    """The example's module (``pymavlink_flights``), imported from its file."""
    name = "pymavlink_flights"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, EXAMPLE)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # before running it: its dataclasses look it up
        spec.loader.exec_module(module)
    return sys.modules[name]


def _lockstep_flight_s() -> float:
    from pymavlink import mavutil

    from dmrac.testing import SitlOptions, assert_landed_disarmed, start_sitl

    flights = _example_flights()
    t0 = time.perf_counter()
    with start_sitl(SitlOptions(clock="lockstep")) as sitl:
        conn = mavutil.mavlink_connection(sitl.mavlink_url, source_system=255)
        sitl.ack_frames(conn)
        conn.wait_heartbeat(timeout=10.0)
        flights.takeoff_hover_land(conn, altitude_m=2.5, hover_s=5.0)
        assert_landed_disarmed(sitl.truth())
        conn.close()
    return time.perf_counter() - t0


#: the figures run() reports (the docstring above defines each); the lockstep flight needs
#: the repository's examples/testing (NaN from an installed package without them)
FIGURES = (
    "sitl_fixture_start_s",
    "sitl_fixture_start_first_s",
    "sitl_client_heartbeat_s_lockstep",
    "sitl_client_heartbeat_s_realtime",
    "sitl_lockstep_takeoff_hover_land_s",
)


def run(quick: bool = False) -> dict[str, float]:
    from dmrac.testing import SitlOptions, start_sitl

    starts = []
    for _ in range(5 if quick else 10):
        with start_sitl(SitlOptions()) as sitl:
            starts.append(sitl.start_wall_s)
    repeats = 3 if quick else 10
    out = {
        "sitl_fixture_start_s": statistics.median(starts),
        "sitl_fixture_start_first_s": starts[0],
        "sitl_client_heartbeat_s_lockstep": statistics.median(
            _client_heartbeat_s("lockstep") for _ in range(repeats)
        ),
        "sitl_client_heartbeat_s_realtime": statistics.median(
            _client_heartbeat_s("realtime") for _ in range(3)
        ),
    }
    out["sitl_lockstep_takeoff_hover_land_s"] = (
        statistics.median(_lockstep_flight_s() for _ in range(1 if quick else 3))
        if EXAMPLE.exists()
        else math.nan
    )
    return out
