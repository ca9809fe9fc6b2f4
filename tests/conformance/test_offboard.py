"""The companion's mode: how it is entered and refused, and what the autopilot does when the
setpoints stop (PX4 OFFBOARD with COM_OF_LOSS_T, ArduPilot GUIDED with GUID_TIMEOUT)."""

from __future__ import annotations

import time

import pytest

from dmrac.companion.profiles import Mode
from dmrac.protocols.mavlink import mavlink2
from tests.conformance import scenarios as sc

pytestmark = pytest.mark.timeout(400)

CLIMB_M = 3.0
#: PX4's offboard loss: COM_OF_LOSS_T (1 s) after the last setpoint, measured 1.04 s
LOSS_MARGIN_S = (0.5, 2.5)
#: a level hover holds its height within this [m] (GUID_TIMEOUT's zero climb rate)
HOLD_TOLERANCE_M = 0.5
#: type_mask 4088: position used, FORCE set, everything else ignored (a client seen in the
#: field; PX4 takes it as a valid offboard stream)
FORCE_POSITION_MASK = 4088


@pytest.mark.family("px4")
def test_px4_offboard_is_entered_after_one_fresh_setpoint(target, client):
    sc.ensure_disarmed(client, "px4")
    sc.request_mode(client, "px4", Mode.HOLD)
    ground = sc.position(client)
    ack = sc.arm(client)
    assert ack is not None and ack.result == sc.ACCEPTED, ack
    try:
        # no setpoint yet: refused
        acks = sc.request_mode(client, "px4", Mode.OFFBOARD, timeout=1.5)
        assert acks and acks[-1].result != sc.ACCEPTED, [a.result for a in acks]
        # one fresh setpoint is enough (no minimum stream duration)
        client.send(sc.position_setpoint(client, ground.x, ground.y, ground.z))
        acks = sc.request_mode(client, "px4", Mode.OFFBOARD, timeout=1.5)
        assert acks and acks[-1].result == sc.ACCEPTED, [a.result for a in acks]
    finally:
        sc.request_mode(client, "px4", Mode.HOLD)
        # forced: the one setpoint may have lifted the vehicle off its skids (the plant's
        # PX4 has no take-off ramp), and "not landed" refuses a plain disarm
        sc.arm(client, False, force=True)
    assert sc.wait_heartbeat_where(client, lambda hb: not sc.armed(hb)) is not None


@pytest.mark.family("px4")
def test_px4_offboard_while_disarmed_is_accepted_then_arming_is_refused(target, client):
    sc.ensure_disarmed(client, "px4")
    try:
        acks = sc.request_mode(client, "px4", Mode.OFFBOARD)
        assert acks and acks[-1].result == sc.ACCEPTED, [a.result for a in acks]
        assert sc.wait_heartbeat_where(client, sc.in_mode("px4", Mode.OFFBOARD)) is not None
        ack = sc.arm(client)
        assert ack is not None and ack.result != sc.ACCEPTED
        assert sc.wait_heartbeat_where(client, sc.armed, timeout=1.5) is None
    finally:
        sc.request_mode(client, "px4", Mode.HOLD)


@pytest.mark.family("ardupilot")
def test_ardupilot_guided_is_entered_disarmed_and_arms(target, client):
    sc.ensure_disarmed(client, "ardupilot")
    acks = sc.request_mode(client, "ardupilot", Mode.OFFBOARD)
    assert acks and acks[-1].result == sc.ACCEPTED
    assert sc.wait_heartbeat_where(client, sc.in_mode("ardupilot", Mode.OFFBOARD)) is not None
    ack = sc.arm(client)
    assert ack is not None and ack.result == sc.ACCEPTED, ack
    assert sc.arm(client, False).result == sc.ACCEPTED
    assert sc.wait_heartbeat_where(client, lambda hb: not sc.armed(hb)) is not None


def _px4_climb(client, mask: int | None = None):
    """Armed in OFFBOARD on a position stream, CLIMB_M above the ground point."""
    sc.request_mode(client, "px4", Mode.HOLD)
    g = sc.position(client)
    streamer = sc.Streamer(
        client, lambda: sc.position_setpoint(client, g.x, g.y, g.z - CLIMB_M, mask)
    )
    streamer.__enter__()
    time.sleep(0.3)
    assert sc.arm(client).result == sc.ACCEPTED
    acks = sc.request_mode(client, "px4", Mode.OFFBOARD)
    assert acks and acks[-1].result == sc.ACCEPTED, [a.result for a in acks]
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and sc.height_above(client, g.z) < 0.8 * CLIMB_M:
        pass
    return streamer, g


@pytest.mark.family("px4")
@pytest.mark.parametrize("mask", [None, FORCE_POSITION_MASK], ids=["position", "mask4088"])
def test_px4_offboard_loss_goes_to_return_and_lands(target, client, mask):
    """With no RC, COM_OBL_RC_ACT's Position needs manual control: NAV_RCL_ACT applies."""
    sc.ensure_disarmed(client, "px4")
    streamer, g = _px4_climb(client, mask)
    try:
        assert sc.height_above(client, g.z) >= 0.8 * CLIMB_M, "did not climb on the stream"
        loss_t = sc.read_param(client, "COM_OF_LOSS_T").param_value
    finally:
        streamer.stop()
    stopped = time.monotonic()
    left = sc.wait_heartbeat_where(
        client, lambda hb: not sc.in_mode("px4", Mode.OFFBOARD)(hb), timeout=loss_t + 3.0
    )
    assert left is not None, "still OFFBOARD after the stream stopped"
    after_s = time.monotonic() - stopped
    assert LOSS_MARGIN_S[0] * loss_t <= after_s <= loss_t + LOSS_MARGIN_S[1], after_s
    assert sc.role("px4", left.custom_mode) == Mode.RETURN, left.custom_mode
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline:  # Return flies home, lands, disarms
        hb = sc.wait_heartbeat_where(client, lambda hb: True, 2.0)
        if hb is not None and not sc.armed(hb):
            break
    else:
        pytest.fail("Return did not land and disarm the vehicle")


@pytest.mark.family("ardupilot")
def test_ardupilot_guided_timeout_levels_and_holds(target, client):
    """An attitude setpoint is held GUID_TIMEOUT after the stream stops, then level with a
    zero climb rate, still GUIDED."""
    sc.ensure_disarmed(client, "ardupilot")
    sc.request_mode(client, "ardupilot", Mode.OFFBOARD)
    g = sc.position(client)
    assert sc.arm(client).result == sc.ACCEPTED
    ack = client.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, CLIMB_M)
    assert ack is not None and ack.result == sc.ACCEPTED, ack
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and sc.height_above(client, g.z) < 0.9 * CLIMB_M:
        pass
    assert sc.height_above(client, g.z) >= 0.9 * CLIMB_M, "no take-off"
    timeout_s = sc.read_param(client, "GUID_TIMEOUT").param_value
    level_hold = (1.0, 0.0, 0.0, 0.0)
    ignore_rates = (
        mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    )
    with sc.Streamer(
        client,
        lambda: client.mav.set_attitude_target_encode(
            0, 1, 1, ignore_rates, level_hold, 0, 0, 0, 0.5
        ),
    ):
        time.sleep(2.0)
    held = sc.height_above(client, g.z)
    time.sleep(timeout_s + 2.0)
    hb = sc.wait_heartbeat_where(client, lambda hb: True)
    assert sc.role("ardupilot", hb.custom_mode) == Mode.OFFBOARD  # still GUIDED
    assert abs(sc.height_above(client, g.z) - held) < HOLD_TOLERANCE_M
    assert sc.land_and_disarm(client, "ardupilot")
