"""The failsafe handling of ``pymavlink_flights.offboard_hover`` when the link drops for 2 s.

The plant cuts the link at a chosen simulated time; the autopilot's offboard-loss failsafe
(COM_OF_LOSS_T = 1 s without a setpoint, then COM_OBL_RC_ACT, set to Hold here as the
vehicle's owner would) takes over during the cut. The test checks what the user's code
promises: it does not fight the autopilot (never OFFBOARD again after the cut) and lands;
and that the vehicle held its position meanwhile.
"""

import pytest
from pymavlink import mavutil
from pymavlink_flights import offboard_hover

from dmrac.testing import assert_landed_disarmed, assert_tracked

ALTITUDE_M = 3.0
CUT_AT_S, CUT_S = 8.0, 2.0


OFFBOARD_LOSS_HOLD = 5  # COM_OBL_RC_ACT: 0 Position, 4 Land, 5 Hold


@pytest.mark.dmrac_sitl(
    clock="lockstep",
    scenario="calm",
    seed=1,
    overrides={"px4": {"com_of_loss_t": 1.0, "com_obl_rc_act": OFFBOARD_LOSS_HOLD}},
)
def test_link_cut_hands_over_and_lands(dmrac_sitl):
    conn = mavutil.mavlink_connection(dmrac_sitl.mavlink_url, source_system=255)
    dmrac_sitl.ack_frames(conn)
    conn.wait_heartbeat(timeout=10)
    cut_start, cut_end = dmrac_sitl.fail_link(CUT_S, at_s=CUT_AT_S)

    flight = offboard_hover(conn, altitude_m=ALTITUDE_M, hover_s=20.0)
    n0, e0, d0 = flight.origin_ned_m  # the local frame's z at rest is not 0 on PX4

    assert flight.hover_start_s < cut_start, "the hover should have begun before the cut"
    assert flight.failsafe_at_s is not None and flight.failsafe_at_s >= cut_end
    modes = dmrac_sitl.mode_log()
    took_over = next(m for m in modes if m.time_s > cut_start and m.mode != "OFFBOARD")
    assert took_over.mode == "HOLD" and took_over.time_s < cut_end, modes
    assert_tracked(
        dmrac_sitl.truth_log(),
        lambda t: (n0, e0, d0 - ALTITUDE_M),
        max_m=0.3,
        between_s=(cut_start, cut_end),
    )
    # the script never asked for OFFBOARD again: no OFFBOARD while armed after the cut (once
    # disarmed, PX4 itself shows the mode the user last chose, OFFBOARD, which flies nothing)
    armed_again = [m for m in modes if m.time_s > cut_end and m.mode == "OFFBOARD" and m.armed]
    assert not armed_again, modes
    assert any(m.mode == "LAND" and m.time_s > cut_end for m in modes), modes
    assert_landed_disarmed(dmrac_sitl.truth(), near_ned_m=(n0, e0), within_m=0.5)
    assert dmrac_sitl.stats["link_cut_tx_dropped"] > 0
