"""Identity, streams, commands and parameters: what any client sees first."""

from __future__ import annotations

import math

import pytest

from dmrac.companion.profiles import Mode, VehicleIdentity
from dmrac.protocols.mavlink import mavlink2
from tests.conformance import scenarios as sc

pytestmark = pytest.mark.timeout(300)

#: telemetry streams ArduPilot sends a link only once asked (on ArduCopter SITL a link that
#: asked for nothing got HEARTBEAT, STATUSTEXT, TIMESYNC and the PARAM_VALUEs of its boot)
TELEMETRY = {
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "HIGHRES_IMU",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "SYS_STATUS",
    "EXTENDED_SYS_STATE",
}
#: what the companion needs and PX4 streams on its offboard-API link without being asked
PX4_OWN_STREAMS = {"ATTITUDE_QUATERNION", "HIGHRES_IMU", "LOCAL_POSITION_NED", "HEARTBEAT"}
RATE_TOLERANCE = 0.25  # achieved rate within 25 % of the one asked for


def test_heartbeat_names_the_autopilot_and_a_multirotor(target, client):
    hb = client.heartbeat
    assert hb.autopilot == sc.AUTOPILOT_ID[target.family]
    assert hb.type == mavlink2.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert sc.PROFILES[target.family].accepts(VehicleIdentity(hb.autopilot, hb.type))


def test_what_is_streamed_before_anybody_asks(target):
    if target.family == "ardupilot":
        assert not target.unasked & TELEMETRY, target.unasked
    else:
        assert PX4_OWN_STREAMS <= target.unasked, target.unasked


@pytest.mark.parametrize("hz", [10.0, 25.0])
def test_set_message_interval_sets_this_links_rate(target, client, hz):
    msg_id = mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    ack = client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
    assert ack is not None and ack.result == sc.ACCEPTED
    client.wait_for("ATTITUDE_QUATERNION", timeout=2.0)
    got = sc.rate_hz(client, "ATTITUDE_QUATERNION", 3.0)
    assert got == pytest.approx(hz, rel=RATE_TOLERANCE)


def test_unknown_command_is_unsupported(client):
    ack = client.command(31999, 1.0)  # no such MAV_CMD
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_set_mode_acks(target, client):
    """PX4 main answers DO_SET_MODE twice (the MAVLink receiver's ACCEPTED at once, then the
    commander's result); ArduPilot once."""
    sc.ensure_disarmed(client, target.family)
    acks = sc.request_mode(client, target.family, Mode.HOLD, timeout=2.0)
    assert acks, "no COMMAND_ACK for DO_SET_MODE"
    assert acks[-1].result == sc.ACCEPTED
    assert len(acks) == (2 if target.family == "px4" else 1), [a.result for a in acks]
    assert sc.wait_heartbeat_where(client, sc.in_mode(target.family, Mode.HOLD)) is not None


def test_parameters_read_and_set(target, client):
    hover = sc.read_param(client, sc.HOVER_PARAM[target.family])
    assert hover is not None, "no PARAM_VALUE for the hover thrust"
    assert 0.05 < hover.param_value < 0.95
    assert hover.param_type == mavlink2.MAV_PARAM_TYPE_REAL32
    name = sc.TIMEOUT_PARAM[target.family]
    old = sc.read_param(client, name)
    assert old is not None and math.isfinite(old.param_value)
    try:
        echo = sc.set_param(client, name, old.param_value + 0.5)
        assert echo is not None and echo.param_value == pytest.approx(old.param_value + 0.5)
        again = sc.read_param(client, name)
        assert again.param_value == pytest.approx(old.param_value + 0.5)
    finally:
        sc.set_param(client, name, old.param_value)
