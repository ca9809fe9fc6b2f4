"""The serial link's byte budget (dmrac.companion.link_budget): frame sizes from the wire,
the rates it chooses at 57600 and 921600 baud, and a line too slow to fly on refused."""

from __future__ import annotations

import pytest

from dmrac.companion.config import CompanionConfig
from dmrac.companion.link_budget import (
    MIN_CONTROL_HZ,
    LinkBudgetError,
    frame_bytes,
    load_bytes_per_s,
    plan,
    plan_streams,
)
from dmrac.companion.profiles import ARDUPILOT, PX4
from dmrac.protocols.mavlink import codec, mavlink2
from dmrac.protocols.signing import Signing
from dmrac.protocols.urls import LinkUrl

ATTITUDE = mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
IMU = mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU
POSITION = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _link(url: str, **values):
    return CompanionConfig().with_values(link__url=url, **values).link


def test_frame_sizes_are_the_longest_frames_on_the_wire():
    mav = codec(1, 1)
    full = mav.attitude_quaternion_encode(1, 0.5, 0.5, 0.5, 0.5, 1, 1, 1, [1, 1, 1, 1]).pack(mav)
    assert len(full) == frame_bytes(ATTITUDE) == 60
    signed = Signing(bytes(range(32))).sign(full, 0)
    assert len(signed) == frame_bytes(ATTITUDE, signed=True) == 73
    imu = mav.highres_imu_encode(*([1] * 15), id=1).pack(mav)
    assert len(imu) == frame_bytes(IMU) == 75
    assert load_bytes_per_s({ATTITUDE: 50.0, IMU: -1.0}) == 3000.0


@pytest.mark.parametrize("profile", [PX4, ARDUPILOT])
def test_57600_baud_flies_at_25_hz_with_the_state_streams_first(profile):
    p = plan_streams(profile, _link("serial:///dev/ttyAMA0:57600"), signed=False)
    print(p.describe())
    assert p.baud == 57600 and p.lowered
    assert p.control_hz == 25.0
    assert p.rates_hz[ATTITUDE] == p.rates_hz[IMU] == 25.0
    assert p.rates_hz[POSITION] == 10.0
    assert p.asked_hz[ATTITUDE] == 50.0  # asked explicitly even of PX4, which streams itself
    assert p.down_bytes_per_s <= p.capacity_bytes_per_s == 0.8 * 5760
    assert p.asked_down_bytes_per_s > 5760  # 50 Hz did not fit the line at all
    text = p.describe()
    assert "control rate is 25 Hz" in text and "ATTITUDE_QUATERNION 50 -> 25 Hz" in text


def test_921600_baud_keeps_what_was_asked_and_a_network_link_has_no_budget():
    fast = plan_streams(PX4, _link("serial:///dev/ttyACM0:921600"), signed=True)
    assert not fast.lowered and fast.control_hz == 50.0
    assert "fit at the rates asked for" in fast.describe()
    net = plan_streams(PX4, _link("udpin://0.0.0.0:14540"), signed=False)
    assert net.baud is None and net.rates_hz == PX4.stream_rates(0.0) == {}


def test_signing_costs_13_bytes_a_message_and_lowers_the_rate_at_57600():
    p = plan_streams(PX4, _link("serial:///dev/ttyAMA0:57600"), signed=True)
    assert p.control_hz == MIN_CONTROL_HZ == 20.0


def test_a_line_too_slow_is_refused_with_the_baud_and_the_need():
    need = r"38400 baud carries 3072 B/s .*needs .* is 3506 B/s.*\(921600\)"
    with pytest.raises(LinkBudgetError, match=need):
        plan_streams(PX4, _link("serial:///dev/ttyS0:38400"), signed=False)


def test_the_budget_share_is_a_checked_config_key():
    from dmrac.errors import ConfigError

    with pytest.raises(ConfigError, match=r"link.budget_share: expected a number in \[0.1, 1"):
        _link("serial:///dev/ttyS0:57600", link__budget_share=1.5)
    roomy = plan(
        PX4.stream_rates(50.0, explicit=True),
        PX4.own_streams,
        LinkUrl.parse("serial:///dev/ttyS0:115200"),
        share=1.0,
    )
    assert roomy.control_hz == 50.0  # 9303 B/s in 11520
