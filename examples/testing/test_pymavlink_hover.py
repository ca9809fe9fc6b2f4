"""``pymavlink_flights.takeoff_hover_land`` against the dmrac plant, in two clocks.

In lockstep the plant waits for the script at every frame: ``dmrac_sitl.ack_frames(conn)``
acks each frame as the script reads it, and the run repeats exactly for a given seed.
"""

import pytest
from pymavlink import mavutil
from pymavlink_flights import takeoff_hover_land

from dmrac.testing import assert_landed_disarmed, assert_never_entered, assert_tracked

ALTITUDE_M = 2.5


@pytest.mark.parametrize(
    "dmrac_sitl",
    [{"clock": "lockstep"}, {"clock": "speed", "speed": 5}],
    indirect=True,
    ids=["lockstep", "speed5"],
)
def test_takeoff_hover_land(dmrac_sitl):
    conn = mavutil.mavlink_connection(dmrac_sitl.mavlink_url, source_system=255)
    dmrac_sitl.ack_frames(conn)
    conn.wait_heartbeat(timeout=10)

    flight = takeoff_hover_land(conn, altitude_m=ALTITUDE_M, hover_s=5.0)
    n0, e0, d0 = flight.origin_ned_m  # the local frame's z at rest is not 0 on PX4

    assert_tracked(
        dmrac_sitl.truth_log(),
        lambda t: (n0, e0, d0 - ALTITUDE_M),
        rms_m=0.3,
        max_m=0.4,
        between_s=(flight.hover_start_s, flight.hover_end_s),
    )
    assert_landed_disarmed(dmrac_sitl.truth(), near_ned_m=(n0, e0), within_m=0.5)
    assert_never_entered(dmrac_sitl.mode_log(), "OFFBOARD")
