"""Bad input never crashes the plant: it is counted, never acted on, and the plant keeps its
heartbeat and telemetry going, also under a flood of 10,000 messages per second."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

from dmrac.protocols.mavlink import codec, mavlink2
from dmrac.protocols.px4 import FlightMode
from tests.support import plant_port

NAN = math.nan


def raw_socket():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    return sock


def replies(sock) -> list:
    """Every message the plant has sent to ``sock`` so far."""
    parser, out = codec(255, 190), []
    sock.setblocking(False)
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return out
        out += parser.parse_buffer(data) or []


def junk_datagrams(rng: np.random.Generator) -> dict[str, list[bytes]]:
    """Datagrams of each kind of bad input, built from valid packets where that matters."""
    mav = codec(255, 190)
    valid = [
        mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[0.0] * 6),
        mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0xDF8, 1.0, 2.0, -3.0, *[0.0] * 8),
        mav.param_set_encode(1, 1, b"SIM_WIND_SPD", 9.0, mavlink2.MAV_PARAM_TYPE_REAL32),
    ]
    packed = [m.pack(mav) for m in valid]
    random = [rng.bytes(int(rng.integers(1, 280))) for _ in range(300)]
    random += [b"\xfd" + rng.bytes(int(rng.integers(0, 60))) for _ in range(100)]
    truncated = [p[: int(rng.integers(1, len(p)))] for p in packed for _ in range(30)]
    bad_crc = []
    for p in packed:
        for i in range(30):
            buf = bytearray(p)
            buf[-1 - (i % 2)] ^= 0x5A  # either CRC byte
            bad_crc.append(bytes(buf))
    # a MAVLink 2 frame with a message id the dialect does not know (its CRC cannot be checked)
    unknown = [
        bytes([0xFD, 4, 0, 0, i % 256, 255, 190, 0x39, 0x30, 0x00]) + rng.bytes(4) + b"\x00\x00"
        for i in range(50)
    ]
    nan_fields = [
        mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, NAN, *[0.0] * 6),
        mav.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, NAN, NAN, NAN, 0, 0, 0, 0),
        mav.command_long_encode(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, NAN, *[0.0] * 6),
        mav.command_long_encode(
            1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, NAN, 0, 0, 0, 0, 0
        ),
        mav.param_set_encode(1, 1, b"SIM_WIND_SPD", NAN, mavlink2.MAV_PARAM_TYPE_REAL32),
        mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", math.inf, mavlink2.MAV_PARAM_TYPE_REAL32),
        mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0xDF8, NAN, 2.0, -3.0, *[0.0] * 8),
        mav.set_attitude_target_encode(0, 1, 1, 7, [NAN, 0, 0, 0], 0, 0, 0, 0.5),
        mav.set_attitude_target_encode(0, 1, 1, 128, [0, 0, 0, 0], NAN, 0, 0, 0.5),
    ]
    return {
        "random": random,
        "truncated": truncated,
        "bad_crc": bad_crc,
        "unknown": unknown,
        "nan_fields": [m.pack(mav) for m in nan_fields],
    }


@pytest.mark.timeout(120)
def test_bad_datagrams_are_counted_and_change_nothing(plant, client):
    p = plant()
    c = client(p)
    sock = raw_socket()
    junk = junk_datagrams(np.random.default_rng(0))
    address = ("127.0.0.1", plant_port(p))
    for datagrams in junk.values():
        for data in datagrams:
            sock.sendto(data, address)
        c.run_for(0.5)  # the plant reads them while waiting for these frames' acks
    c.run_for(0.5)
    stats = p.stats
    n_framing = len(junk["random"]) + len(junk["truncated"]) + len(junk["bad_crc"])
    assert stats["bad_packets"] >= 0.9 * n_framing
    assert stats["bad_packets.crc"] >= len(junk["bad_crc"])
    assert stats["bad_packets.truncated"] >= len(junk["truncated"])
    assert stats["unknown_messages"] >= len(junk["unknown"])
    assert stats["rejected_setpoints"] == 3
    assert stats["rejected_params"] == 2
    nan_commands = {400, 176, 512, 511}  # each answered DENIED (to the sender), none done
    acks = {a.command: a.result for a in replies(sock) if a.get_type() == "COMMAND_ACK"}
    assert acks == dict.fromkeys(nan_commands, mavlink2.MAV_RESULT_DENIED)
    assert stats.get("handler_errors", 0) == 0
    # nothing invalid was acted on: not armed, no mode change, no setpoint, wind unchanged
    assert not p.armed and p.mode is FlightMode.HOLD
    assert stats.get("setpoints", 0) == 0
    assert p.params.get("SIM_WIND_SPD") == 0.0
    assert p.params.get("COM_OF_LOSS_T") == 1.0
    assert p.params.get("MIS_TAKEOFF_ALT") == 2.5
    # and it still talks
    ack = c.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    sock.close()


def flood(address, datagrams: list[bytes], rate_hz: float, count: int, until) -> int:
    """Send ``datagrams`` round-robin at ``rate_hz`` (wall) until at least ``count`` are
    sent and ``until`` (a threading.Event) is set; returns the count sent."""
    sock = raw_socket()
    sent, t0 = 0, time.monotonic()
    batch = max(1, int(rate_hz / 1000))  # 1 ms worth per burst
    while sent < count or not until.is_set():
        elapsed = time.monotonic() - t0
        while sent < elapsed * rate_hz:
            for _ in range(batch):
                sock.sendto(datagrams[sent % len(datagrams)], address)
                sent += 1
        time.sleep(0.0005)
    sock.close()
    return sent


#: the flood: at least 2 s of 10k datagrams/s, and at least FLOOD_SIM_S of simulated time
FLOOD_RATE_HZ = 10_000
FLOOD_COUNT = 20_000
FLOOD_SIM_S = 2.0


@pytest.mark.timeout(120)
def test_a_flood_of_10k_messages_per_s_keeps_heartbeat_and_telemetry(plant, client):
    p = plant(clock="realtime")
    c = client(p)
    mav = codec(255, 190)
    junk = junk_datagrams(np.random.default_rng(1))
    mix = [
        mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav),
        mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0xDF8, NAN, 0, -3, *[0.0] * 8).pack(
            mav
        ),
        mav.command_long_encode(1, 1, 31999, 0, *[0.0] * 7).pack(mav),  # unsupported command
        *junk["bad_crc"][:3],
        *junk["unknown"][:2],
        *junk["random"][:2],
    ]
    address = ("127.0.0.1", plant_port(p))
    c.drain()  # what came before the flood
    beats0 = len(c.by_type["HEARTBEAT"])
    frames0 = len(c.by_type["ATTITUDE_QUATERNION"])
    sim0 = p.sim.time_s
    result: list[int] = []
    enough = threading.Event()
    flooder = threading.Thread(
        target=lambda: result.append(flood(address, mix, FLOOD_RATE_HZ, FLOOD_COUNT, enough))
    )
    flooder.start()
    # the flood lasts FLOOD_SIM_S of simulated time as well (longer in wall time on a slow
    # machine, whose real-time clock lags): the streams are judged per simulated second
    while p.sim.time_s - sim0 < FLOOD_SIM_S:
        c.recv(0.05)
    enough.set()
    while flooder.is_alive():
        c.recv(0.05)
    sim = p.sim.time_s - sim0
    flooder.join()
    print(f"flood: {result[0]} datagrams over {sim:.2f} s of simulated time")
    frames = c.by_type["ATTITUDE_QUATERNION"][frames0:]
    stamps = np.array([f.time_boot_ms for f in frames]) / 1e3
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert abs(rate - 50.0) < 5.0
    assert len(frames) >= 0.9 * 50.0 * sim
    beats = c.by_type["HEARTBEAT"][beats0:]
    assert len([b for b in beats if b.get_srcComponent() == 1]) >= math.floor(sim) - 0  # 1 Hz
    stats = p.stats
    assert stats["rejected_setpoints"] > 0 and stats["bad_packets"] > 0
    assert stats["unknown_messages"] > 0 and stats["commands_unsupported"] > 0
    assert stats.get("setpoints", 0) == 0 and not p.armed
    assert stats.get("handler_errors", 0) == 0


@pytest.mark.timeout(120)
def test_bad_input_to_the_ardupilot_personality_is_counted_and_changes_nothing(plant, client):
    from dmrac.protocols.ardupilot import CopterMode

    p = plant(autopilot="ardupilot", overrides={"ardupilot": {"origin_s": 0.5, "ready_s": 1.0}})
    c = client(p)
    frame_id = mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    assert c.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, frame_id, 20_000).result == 0
    # GUIDED, so that setpoints are not simply ignored as outside GUIDED
    assert c.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, int(CopterMode.GUIDED)).result == 0
    sock = raw_socket()
    junk = junk_datagrams(np.random.default_rng(2))
    address = ("127.0.0.1", plant_port(p))
    mav = codec(255, 190)
    nan_params = [
        mav.param_set_encode(1, 1, b"GUID_TIMEOUT", NAN, mavlink2.MAV_PARAM_TYPE_REAL32).pack(mav),
        mav.request_data_stream_encode(1, 1, 6, 10, 7).pack(mav),  # start_stop 7: not 0 or 1
    ]
    for datagrams in (*junk.values(), nan_params):
        for data in datagrams:
            sock.sendto(data, address)
        c.run_for(0.5)
    c.run_for(0.5)
    stats = p.stats
    assert stats["bad_packets"] > 0 and stats["unknown_messages"] > 0
    assert stats["rejected_setpoints"] == 3  # the NaN setpoints, in GUIDED
    assert stats.get("handler_errors", 0) == 0
    assert not p.armed and p.mode is CopterMode.GUIDED
    assert p.params.get("GUID_TIMEOUT") == 3.0  # ArduPilot ignores a NaN PARAM_SET
    assert not c.by_type["LOCAL_POSITION_NED"]  # the stray REQUEST_DATA_STREAM did nothing
    sock.close()
