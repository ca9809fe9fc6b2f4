"""MAVLink 2 codec objects (common dialect) without any I/O.

pymavlink picks the wire version from the ``MAVLINK20`` environment variable at import
time; setting it here, before any pymavlink import in this package, makes every codec
the project creates speak MAVLink 2 (needed for the extension fields PX4 and MAVSDK use).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

#: PX4 SITL's identity: system 1, autopilot component 1.
AUTOPILOT_SYSID = 1
AUTOPILOT_COMPID = mavlink2.MAV_COMP_ID_AUTOPILOT1
#: The companion's default identity: same vehicle, onboard-computer component.
COMPANION_SYSID = 1
COMPANION_COMPID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
#: A ground station (QGroundControl's and MAVProxy's habit).
GCS_SYSID = 255
GCS_COMPID = mavlink2.MAV_COMP_ID_MISSIONPLANNER


class _NullFile:
    """Sink for a codec that only encodes; the caller sends the bytes itself."""

    def write(self, data: bytes) -> None:
        return None


def codec(sysid: int, compid: int) -> mavlink2.MAVLink:
    """A MAVLink 2 encoder/parser with the given source identity and no transport."""
    mav = mavlink2.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True  # bad bytes become MAVLink_bad_data, never an exception
    return mav


def end_datagram(parser: mavlink2.MAVLink) -> bool:
    """Forget a frame the datagram just parsed cut short (a datagram is a whole number of
    MAVLink frames, so its tail cannot start the next one); True if there was one."""
    truncated = parser.buf_len() > 0
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
    return truncated
