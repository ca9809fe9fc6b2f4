"""MAVLink 2 signing (dmrac.protocols.signing): signatures pymavlink verifies, the spec's
timestamp rules, and key files refused with the file and the reason named."""

from __future__ import annotations

import os

import pytest

from dmrac.protocols.mavlink import codec, mavlink2
from dmrac.protocols.signing import (
    EPOCH_2015_UNIX_S,
    KEY_BYTES,
    NEW_STREAM_LIMIT_TICKS,
    TICKS_PER_S,
    Signing,
    SigningKeyError,
    Verdict,
    frame_link_id,
    frame_timestamp,
    is_signed,
    load_key,
    unix_to_ticks,
)

KEY = bytes(range(1, KEY_BYTES + 1))
NOW_S = EPOCH_2015_UNIX_S + 300_000_000.0  # a fixed wall clock (2024)


class Clock:
    def __init__(self, t_s: float = NOW_S):
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def heartbeat_frame(sysid: int = 1, compid: int = 191) -> bytes:
    mav = codec(sysid, compid)
    return mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav)


def test_a_signed_frame_verifies_with_pymavlink_and_carries_link_id_and_timestamp():
    clock = Clock()
    frame = Signing(KEY, clock).sign(heartbeat_frame(), link_id=3)
    assert is_signed(frame) and not is_signed(heartbeat_frame())
    assert frame_link_id(frame) == 3
    assert frame_timestamp(frame) == unix_to_ticks(NOW_S)
    # pymavlink's own check (a different implementation) accepts it
    checker = mavlink2.MAVLink(None, 1, 1)
    checker.signing.secret_key = KEY
    (msg,) = checker.parse_buffer(frame)
    assert msg.get_type() == "HEARTBEAT" and msg._signed and msg._link_id == 3


def test_timestamps_increase_per_message_and_follow_the_newest_heard():
    clock = Clock()
    sender = Signing(KEY, clock)
    stamps = [frame_timestamp(sender.sign(heartbeat_frame(), 0)) for _ in range(3)]
    assert stamps == [stamps[0], stamps[0] + 1, stamps[0] + 2]  # the clock stood still
    clock.t_s += 1.0
    assert frame_timestamp(sender.sign(heartbeat_frame(), 0)) == unix_to_ticks(clock.t_s)
    # a peer 10 s ahead: once one of its frames is accepted, ours follow it
    ahead = Signing(KEY, Clock(clock.t_s + 10.0)).sign(heartbeat_frame(1, 1), 0)
    assert sender.check(ahead) is Verdict.ACCEPTED
    assert frame_timestamp(sender.sign(heartbeat_frame(), 0)) == frame_timestamp(ahead) + 1


def test_receiving_refuses_unsigned_forged_replayed_and_stale_frames():
    clock = Clock()
    sender, receiver = Signing(KEY, clock), Signing(KEY, clock)
    first = sender.sign(heartbeat_frame(), 0)
    assert receiver.check(first) is Verdict.ACCEPTED
    assert receiver.check(first) is Verdict.REPLAY
    assert receiver.check(heartbeat_frame()) is Verdict.UNSIGNED
    other_key = Signing(bytes(reversed(KEY)), clock).sign(heartbeat_frame(), 0)
    assert receiver.check(other_key) is Verdict.BAD_SIGNATURE
    tampered = bytearray(sender.sign(heartbeat_frame(), 0))
    tampered[12] ^= 0x01  # a payload byte
    assert receiver.check(bytes(tampered)) is Verdict.BAD_SIGNATURE
    # the same frame replayed on another link id is a new stream, but still signed for
    # link 0: the link id is under the signature
    relinked = bytearray(first)
    relinked[-13] = 1
    assert receiver.check(bytes(relinked)) is Verdict.BAD_SIGNATURE
    # a new stream (another component) more than a minute behind the local time
    stale = Signing(KEY, Clock(NOW_S - 61.0)).sign(heartbeat_frame(1, 190), 0)
    assert receiver.check(stale) is Verdict.OLD_TIMESTAMP
    recent = Signing(KEY, Clock(NOW_S - 59.0)).sign(heartbeat_frame(1, 190), 0)
    assert receiver.check(recent) is Verdict.ACCEPTED
    assert NEW_STREAM_LIMIT_TICKS == 60 * TICKS_PER_S


def test_a_forged_frame_moves_neither_the_stream_nor_the_clock():
    clock = Clock()
    sender, receiver = Signing(KEY, clock), Signing(KEY, clock)
    assert receiver.check(sender.sign(heartbeat_frame(), 0)) is Verdict.ACCEPTED
    far_future = Signing(bytes(KEY_BYTES - 1) + b"\x01", Clock(NOW_S + 1e6))
    assert receiver.check(far_future.sign(heartbeat_frame(), 0)) is Verdict.BAD_SIGNATURE
    assert receiver.check(sender.sign(heartbeat_frame(), 0)) is Verdict.ACCEPTED
    assert receiver.timestamp < unix_to_ticks(NOW_S + 1.0)


def test_radio_status_is_the_one_message_taken_unsigned():
    mav = codec(51, 68)
    radio = mav.radio_status_encode(200, 180, 90, 40, 35, 0, 0).pack(mav)
    assert Signing(KEY, Clock()).check(radio) is Verdict.UNSIGNED_ALLOWED
    assert Verdict.UNSIGNED_ALLOWED.accepted and not Verdict.UNSIGNED.accepted


def test_mavlink1_frames_cannot_be_signed():
    mav = mavlink2.MAVLink(None, 1, 191)
    frame = bytearray(mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav, force_mavlink1=True))
    with pytest.raises(ValueError, match="MAVLink 2"):
        Signing(KEY).sign(bytes(frame), 0)


def _key_file(tmp_path, data: bytes, mode: int):
    path = tmp_path / "mavlink.key"
    path.write_bytes(data)
    os.chmod(path, mode)
    return path


def test_key_files_are_refused_naming_the_file_and_the_reason(tmp_path):
    good = _key_file(tmp_path, KEY, 0o600)
    assert load_key(good) == KEY
    assert load_key(_key_file(tmp_path, KEY, 0o400)) == KEY
    for mode in (0o640, 0o604, 0o644, 0o660):
        path = _key_file(tmp_path, KEY, mode)
        with pytest.raises(SigningKeyError, match=f"{path}: mode {mode:04o} .*chmod 600"):
            load_key(path)
    with pytest.raises(SigningKeyError, match="31 bytes, expected the 32 raw bytes"):
        load_key(_key_file(tmp_path, KEY[:31], 0o600))
    with pytest.raises(SigningKeyError, match="all zero"):
        load_key(_key_file(tmp_path, bytes(KEY_BYTES), 0o600))
    with pytest.raises(SigningKeyError, match="no such file"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(SigningKeyError, match="not a regular file"):
        load_key(tmp_path)
