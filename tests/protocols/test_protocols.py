import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dmrac.errors import UserError
from dmrac.protocols import lockstep, setpoints
from dmrac.protocols.ardupilot import CopterMode, set_mode_params
from dmrac.protocols.ardupilot import base_mode as ardupilot_base_mode
from dmrac.protocols.ardupilot import decode_custom_mode as ardupilot_decode
from dmrac.protocols.geo import Home
from dmrac.protocols.mavlink import codec, mavlink2
from dmrac.protocols.px4 import (
    FlightMode,
    decode_custom_mode,
    encode_custom_mode,
    mode_from_numbers,
)
from dmrac.protocols.urls import LinkUrl


def roundtrip(msg):
    """Pack with one codec and parse with another, as over a wire."""
    data = msg.pack(codec(1, 191))
    parsed = codec(1, 1).parse_char(data)
    assert parsed is not None
    return parsed


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin://0.0.0.0:14540", ("udpin:0.0.0.0:14540", {})),
        ("udpout://127.0.0.1:14550", ("udpout:127.0.0.1:14550", {})),
        ("udp://:14540", ("udpin:0.0.0.0:14540", {})),
        ("serial:///dev/ttyACM0:921600", ("/dev/ttyACM0", {"baud": 921600})),
        ("tcpout://127.0.0.1:5760", ("tcp:127.0.0.1:5760", {})),
        ("tcp://127.0.0.1:5760", ("tcp:127.0.0.1:5760", {})),
    ],
)
def test_url_translation(url, expected):
    assert LinkUrl.parse(url).pymavlink() == expected


@pytest.mark.parametrize(
    "bad", ["14540", "udpin://host", "foo://1.2.3.4:1", "udpin://h:99999", "serial://ttyUSB0"]
)
def test_bad_url_names_itself(bad):
    with pytest.raises(UserError, match="connection URL"):
        LinkUrl.parse(bad)


def test_px4_mode_numbers():
    # px4_custom_mode.h: main in bits 16-23, sub in 24-31
    assert encode_custom_mode(FlightMode.OFFBOARD) == 6 << 16
    assert encode_custom_mode(FlightMode.POSCTL) == 3 << 16
    assert encode_custom_mode(FlightMode.HOLD) == (4 << 16) | (3 << 24)
    assert encode_custom_mode(FlightMode.TAKEOFF) == (4 << 16) | (2 << 24)
    assert encode_custom_mode(FlightMode.LAND) == (4 << 16) | (6 << 24)
    for mode in FlightMode:
        assert decode_custom_mode(encode_custom_mode(mode)) is mode
    assert mode_from_numbers(4, 0) is FlightMode.MISSION  # Commander.cpp: AUTO, no sub mode
    assert mode_from_numbers(99, 0) is None


def test_attitude_rates_only_ignores_zero_quaternion():
    mav = codec(1, 191)
    sp = setpoints.AttitudeSetpoint(1234, 0.6, None, (0.1, -0.2, 0.3))
    parsed = setpoints.parse_attitude(roundtrip(setpoints.encode_attitude(mav, sp, 1, 1)))
    assert parsed.q_wxyz is None
    assert parsed.time_boot_ms == 1234
    assert parsed.body_rates_rad_s == pytest.approx((0.1, -0.2, 0.3))
    assert parsed.thrust == pytest.approx(0.6)


def test_attitude_rejects_zero_quaternion_in_use():
    msg = codec(1, 191).set_attitude_target_encode(
        0, 1, 1, setpoints.ATT_IGNORE_RATES, [0, 0, 0, 0], 0, 0, 0, 0.5
    )
    with pytest.raises(setpoints.SetpointError, match="zero-norm"):
        setpoints.parse_attitude(roundtrip(msg))


@pytest.mark.parametrize("field", ["body_roll_rate", "thrust"])
def test_attitude_rejects_nan(field):
    values = {"body_roll_rate": 0.0, "thrust": 0.5}
    values[field] = math.nan
    msg = codec(1, 191).set_attitude_target_encode(
        0,
        1,
        1,
        setpoints.ATT_IGNORE_ATTITUDE,
        [1, 0, 0, 0],
        values["body_roll_rate"],
        0,
        0,
        values["thrust"],
    )
    with pytest.raises(setpoints.SetpointError, match=field):
        setpoints.parse_attitude(roundtrip(msg))


@given(
    pos=st.tuples(*[st.one_of(st.just(math.nan), st.floats(-1e3, 1e3))] * 3),
    vel=st.tuples(*[st.one_of(st.just(math.nan), st.floats(-50, 50))] * 3),
    yaw=st.one_of(st.just(math.nan), st.floats(-3.14, 3.14)),
)
def test_position_roundtrip_keeps_ignored_components(pos, vel, yaw):
    sp = setpoints.PositionSetpoint(10, setpoints.FRAME_LOCAL_NED, pos, vel, (math.nan,) * 3, yaw)
    if all(math.isnan(v) for v in pos + vel):
        return
    parsed = setpoints.parse_position(roundtrip(setpoints.encode_position(codec(1, 191), sp, 1, 1)))
    for a, b in zip(
        parsed.position_m + parsed.velocity_m_s + (parsed.yaw_rad,), pos + vel + (yaw,), strict=True
    ):
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-6, abs=1e-4)


def test_position_rejects_unsupported_frame():
    msg = codec(1, 191).set_position_target_local_ned_encode(
        0, 1, 1, mavlink2.MAV_FRAME_GLOBAL, 0, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0
    )
    with pytest.raises(setpoints.SetpointError, match="coordinate_frame"):
        setpoints.parse_position(roundtrip(msg))


def test_lockstep_ack_is_exact():
    mav = codec(1, 191)
    assert lockstep.ack_time_ms(roundtrip(lockstep.tick(mav, 420))) == 420
    reply = mav.timesync_encode(5, 420 * lockstep.NS_PER_MS)  # a reply (tc1 != 0) is no ack
    assert lockstep.ack_time_ms(roundtrip(reply)) is None
    odd = mav.timesync_encode(0, 1_700_000_000_123_456_789)  # someone else's clock
    assert lockstep.ack_time_ms(roundtrip(odd)) is None


@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(-100, 10))
def test_geo_roundtrip(n, e, d):
    home = Home(47.397742, 8.545594, 488.0)
    assert home.to_local(*home.to_global(n, e, d)) == pytest.approx((n, e, d), abs=1e-6)


def test_ardupilot_mode_numbers_and_base_mode():
    # ArduCopter/mode.h: flat numbers in custom_mode
    for name, number in (("STABILIZE", 0), ("ALT_HOLD", 2), ("AUTO", 3), ("GUIDED", 4),
                         ("LOITER", 5), ("RTL", 6), ("LAND", 9), ("GUIDED_NOGPS", 20)):  # fmt: skip
        assert CopterMode[name] == number
        assert ardupilot_decode(number) is CopterMode[name]
    assert ardupilot_decode(10) is None  # no mode 10
    assert set_mode_params(CopterMode.GUIDED)[:2] == (1.0, 4.0)
    # GCS_MAVLINK_Copter::base_mode: STABILIZE | MANUAL_INPUT | CUSTOM (+ GUIDED, + ARMED)
    assert ardupilot_base_mode(False, False) == 81  # what ArduCopter SITL sends disarmed
    assert ardupilot_base_mode(True, True) == 81 | 8 | 128


def test_position_force_bit_only_matters_with_an_acceleration():
    mav = codec(1, 191)
    force = setpoints.POS_FORCE_SET
    # 4088: position used, velocity / acceleration / yaw ignored, FORCE set (PX4 takes it)
    assert 0xFF8 == 4088 and 4088 & force
    parsed = setpoints.parse_position(
        roundtrip(mav.set_position_target_local_ned_encode(0, 1, 1, 1, 4088, 1, 2, -3, *[0.0] * 8))
    )
    assert parsed.position_m == pytest.approx((1.0, 2.0, -3.0))
    assert parsed.type_mask == 4088
    accel = mav.set_position_target_local_ned_encode(
        0, 1, 1, 1, force | 0x3F, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 1.0, 0, 0
    )
    with pytest.raises(setpoints.SetpointError, match="FORCE with an acceleration"):
        setpoints.parse_position(roundtrip(accel))


def test_position_frames_are_the_callers_choice():
    msg = codec(1, 191).set_position_target_local_ned_encode(
        0, 1, 1, setpoints.FRAME_BODY_OFFSET_NED, 0xDF8, 1, 0, 0, *[0.0] * 8
    )
    with pytest.raises(setpoints.SetpointError, match="coordinate_frame"):
        setpoints.parse_position(roundtrip(msg))
    frames = (setpoints.FRAME_LOCAL_NED, setpoints.FRAME_BODY_OFFSET_NED)
    assert setpoints.parse_position(roundtrip(msg), frames).frame == setpoints.FRAME_BODY_OFFSET_NED


def test_attitude_throttle_ignore_is_nan_thrust_not_an_error():
    mask = setpoints.ATT_IGNORE_RATES | setpoints.ATT_IGNORE_THRUST
    msg = codec(1, 191).set_attitude_target_encode(0, 1, 1, mask, [1, 0, 0, 0], 0, 0, 0, 0.9)
    parsed = setpoints.parse_attitude(roundtrip(msg))
    assert math.isnan(parsed.thrust) and parsed.q_norm == pytest.approx(1.0)


def test_px4_mode_names_for_statustext():
    assert FlightMode.POSCTL.ui_name == "Position" and FlightMode.RTL.ui_name == "Return"
    assert FlightMode.OFFBOARD.ui_name == "Offboard"
