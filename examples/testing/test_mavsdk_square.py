"""The MAVSDK mission of ``mavsdk_square.py`` flown against the dmrac plant.

Run it like any pytest file once dmrac is installed (``pip install dmrac pytest``):
``pytest test_mavsdk_square.py``. MAVSDK keeps its own (wall) clock, so the plant runs in
real time or faster (``clock="speed"``), not in lockstep.
"""

import math

import pytest
from mavsdk_square import ALTITUDE_M, REACHED_M, fly_square, square_corners

from dmrac.testing import assert_landed_disarmed, assert_tracked

pytestmark = pytest.mark.dmrac_sitl(scenario="calm", clock="speed", speed=4)


@pytest.mark.timeout(120)
async def test_square_is_flown_and_the_vehicle_lands(dmrac_sitl):
    origin = await fly_square(dmrac_sitl.client_url)

    assert_landed_disarmed(dmrac_sitl.truth(), near_ned_m=origin[:2], within_m=0.5)
    log = dmrac_sitl.truth_log()
    for corner in square_corners(origin=origin):
        closest = min(math.dist(p, corner) for p in log.position_ned_m)
        assert closest < REACHED_M, f"corner {corner} missed by {closest:.2f} m"

    # the altitude is held while the square is flown in OFFBOARD
    modes = dmrac_sitl.mode_log()
    start = next(m.time_s for m in modes if m.mode == "OFFBOARD")
    end = next(m.time_s for m in modes if m.time_s > start and m.mode != "OFFBOARD")
    assert_tracked(
        log,
        lambda t: (0.0, 0.0, origin[2] - ALTITUDE_M),
        axes="d",
        rms_m=0.15,
        max_m=0.4,
        between_s=(start, end),
    )
    # no failsafe on the way: only the modes the mission asked for
    assert {m.mode for m in modes} <= {"HOLD", "TAKEOFF", "OFFBOARD", "LAND"}, modes
