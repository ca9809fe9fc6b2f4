"""MAVLink 2 message signing, as the MAVLink spec ("Message signing") and its C library
(``mavlink_sign_packet``, ``mavlink_signature_check``) have it; both processes use it.

Legend:
  key        the 32-byte secret both ends hold
  frame      one MAVLink 2 packet: 10-byte header, payload, 2-byte CRC and, when the
             header's incompat flag SIGNED (0x01) is set, a 13-byte signature block
  link_id    the sender's link (channel) number: the block's first byte
  timestamp  48 bits in units of 10 us since 2015-01-01 00:00 UTC (the block's next six
             bytes); within one stream, (sysid, compid, link_id), it increases with every
             message
  signature  the first 6 bytes of SHA-256(key | frame up to the block | link_id | timestamp)

Sending (:meth:`Signing.sign`): an unsigned frame gets the SIGNED flag, its CRC (which
covers the flags) again, and a block stamped max(last timestamp + 1, now): never the same
twice, never behind the clock, and never behind the newest timestamp received (the spec's
rule for a sender whose own clock lags).

Receiving (:meth:`Signing.check`), in the C library's order: an unsigned frame is refused
(except RADIO_STATUS, which a radio inserts unsigned: the spec's and ArduPilot's one
exception); the signature must match; a stream seen before must bring a newer timestamp
(else a replay); a new stream's first timestamp may be at most one minute older than the
local time (max(clock, newest accepted)). Only an accepted frame updates the stream and
the local time, so a forged frame cannot push either. The streams are one table for
every link of the process (ArduPilot shares its table the same way), so a frame replayed
into another link is still a replay.

Key files hold the 32 raw bytes (``head -c 32 /dev/urandom > KEY; chmod 600 KEY``) and
are refused when group or others have any access to them.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import stat
import struct
import time
from collections.abc import Callable
from pathlib import Path

from dmrac.errors import UserError
from dmrac.protocols.mavlink import mavlink2

KEY_BYTES = 32
BLOCK_BYTES = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN  # link_id (1), timestamp (6), signature (6)
SIGNATURE_BYTES = 6
SIGNED_FLAG = mavlink2.MAVLINK_IFLAG_SIGNED
MAGIC_V2 = mavlink2.PROTOCOL_MARKER_V2
HEADER_BYTES = 10
CRC_BYTES = 2
#: the timestamp's epoch, 2015-01-01 00:00 UTC, in Unix seconds, and its unit
EPOCH_2015_UNIX_S = 1420070400
TICKS_PER_S = 100_000
#: how much older than the local time a new stream's first timestamp may be (the C
#: library's MAVLINK_SIGNING_TIMESTAMP_LIMIT, 60 s)
NEW_STREAM_LIMIT_TICKS = 60 * TICKS_PER_S
#: streams remembered (the C library keeps 16); a flood of new ids must not grow memory
MAX_STREAMS = 64
#: messages taken unsigned: a telemetry radio's own status, which it inserts into the link
UNSIGNED_ALLOWED = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
#: how a key is made, for error messages
KEY_RECIPE = "head -c 32 /dev/urandom > FILE && chmod 600 FILE"


class Verdict(enum.Enum):
    """What :meth:`Signing.check` made of a frame; the value names it in counters."""

    ACCEPTED = "accepted"
    UNSIGNED_ALLOWED = "unsigned_allowed"  # RADIO_STATUS
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"  # another key, or a frame altered on the way
    REPLAY = "replay"  # a timestamp not newer than the stream's last
    OLD_TIMESTAMP = "old_timestamp"  # a new stream's timestamp over a minute old
    TOO_MANY_STREAMS = "too_many_streams"

    @property
    def accepted(self) -> bool:
        return self in (Verdict.ACCEPTED, Verdict.UNSIGNED_ALLOWED)


class SigningKeyError(UserError):
    """A key file that cannot be used; the message names the file and why."""


def load_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path``; refused (SigningKeyError naming the file) when missing,
    not a regular file, open to group or others, not 32 bytes, or all zero (ArduPilot reads
    a zero key as signing switched off)."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise SigningKeyError(f"signing key {p}: no such file (make one: {KEY_RECIPE})") from None
    except OSError as exc:
        raise SigningKeyError(f"signing key {p}: cannot read it: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key {p}: not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise SigningKeyError(
            f"signing key {p}: mode {mode:04o} lets group or others read or change it; "
            f"refusing it: chmod 600 {p}"
        )
    try:
        key = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key {p}: cannot read it: {exc.strerror}") from None
    if len(key) != KEY_BYTES:
        raise SigningKeyError(
            f"signing key {p}: {len(key)} bytes, expected the {KEY_BYTES} raw bytes of a key "
            f"({KEY_RECIPE})"
        )
    if not any(key):
        raise SigningKeyError(f"signing key {p}: all zero, which autopilots read as no key")
    return key


def unix_to_ticks(unix_s: float) -> int:
    """Unix time [s] as a signing timestamp (10 us units since 2015)."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S))


def is_signed(frame: bytes | bytearray) -> bool:
    """Does ``frame`` carry a signature block (MAVLink 2 with the SIGNED flag)?"""
    return len(frame) > 2 and frame[0] == MAGIC_V2 and bool(frame[2] & SIGNED_FLAG)


def frame_timestamp(frame: bytes | bytearray) -> int:
    """The signing timestamp of a signed frame."""
    return int.from_bytes(frame[-BLOCK_BYTES + 1 : -SIGNATURE_BYTES], "little")


def frame_link_id(frame: bytes | bytearray) -> int:
    return frame[-BLOCK_BYTES]


class Signing:
    """One process's signing state: the key, its last timestamp and the streams it heard.

    ``clock`` gives Unix time [s] (``time.time``); the local time is max(clock, the newest
    timestamp sent or accepted)."""

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time):
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key has {KEY_BYTES} bytes, not {len(key)}")
        self._key = bytes(key)
        self._clock = clock
        self.timestamp = 0  # the newest timestamp sent or accepted
        self.streams: dict[tuple[int, int, int], int] = {}  # (sysid, compid, link_id) -> last

    def local_ticks(self) -> int:
        return max(unix_to_ticks(self._clock()), self.timestamp)

    def _digest(self, signed_part: bytes | bytearray) -> bytes:
        return hashlib.sha256(self._key + bytes(signed_part)).digest()[:SIGNATURE_BYTES]

    def sign(self, frame: bytes | bytearray, link_id: int) -> bytes:
        """``frame`` signed for link ``link_id``; a signed frame is signed anew (its old
        block replaced). MAVLink 1 frames cannot be signed (ValueError)."""
        if len(frame) < HEADER_BYTES + CRC_BYTES or frame[0] != MAGIC_V2:
            raise ValueError("only MAVLink 2 frames can be signed")
        if frame[2] & SIGNED_FLAG:
            body = bytes(frame[:-BLOCK_BYTES])
        else:  # the CRC covers the flags: set the flag, then checksum again
            head = bytearray(frame[:-CRC_BYTES])
            head[2] |= SIGNED_FLAG
            msg_id = head[7] | head[8] << 8 | head[9] << 16
            crc = mavlink2.x25crc(head[1:])
            crc.accumulate(bytes([mavlink2.mavlink_map[msg_id].crc_extra]))
            body = bytes(head) + struct.pack("<H", crc.crc)
        self.timestamp = max(self.timestamp + 1, unix_to_ticks(self._clock()))
        block = struct.pack("<BQ", link_id, self.timestamp)[:7]  # link id + 48-bit stamp
        return body + block + self._digest(body + block)

    def check(self, frame: bytes | bytearray) -> Verdict:
        """Accept or refuse one received frame (see the module docstring)."""
        if not is_signed(frame) or len(frame) < HEADER_BYTES + CRC_BYTES + BLOCK_BYTES:
            msg_id = frame[7] | frame[8] << 8 | frame[9] << 16 if len(frame) > 9 else -1
            if frame[:1] == bytes([MAGIC_V2]) and msg_id in UNSIGNED_ALLOWED:
                return Verdict.UNSIGNED_ALLOWED
            return Verdict.UNSIGNED
        signed_part = frame[:-SIGNATURE_BYTES]
        if not hmac.compare_digest(self._digest(signed_part), bytes(frame[-SIGNATURE_BYTES:])):
            return Verdict.BAD_SIGNATURE
        stamp = frame_timestamp(frame)
        stream = (frame[5], frame[6], frame_link_id(frame))
        last = self.streams.get(stream)
        if last is None:
            if len(self.streams) >= MAX_STREAMS:
                return Verdict.TOO_MANY_STREAMS
            if stamp + NEW_STREAM_LIMIT_TICKS < self.local_ticks():
                return Verdict.OLD_TIMESTAMP
        elif stamp <= last:
            return Verdict.REPLAY
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return Verdict.ACCEPTED
