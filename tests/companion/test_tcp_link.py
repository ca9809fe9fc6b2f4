"""The companion over TCP, as it connects to ArduPilot SITL's SERIAL0 (a TCP server on
5760): the plant's ``tcpin://`` link (one client at a time) and the companion's
``tcpout://`` URL (the flights over it, both backends: test_closed_loop.py), on real
loopback sockets; and the companion listening (``tcpin://``) for an autopilot that
connects to it."""

from __future__ import annotations

import socket
import time

import pytest

from dmrac.companion.config import LinkConfig
from dmrac.companion.link import open_link
from dmrac.companion.profiles import ARDUPILOT
from dmrac.companion.telemetry import AttitudeSample
from dmrac.net import free_tcp_port
from dmrac.protocols.mavlink import GCS_COMPID, GCS_SYSID, codec, mavlink2
from tests.support import (
    CONNECT_TIMEOUT_S,
    EVENT_TIMEOUT_S,
    LinkDriver,
    TcpWire,
)

#: wall seconds a TCP client waits for the plant's first HEARTBEAT (it streams at 1 Hz)
HEARTBEAT_WAIT_S = 5.0


def _connect(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=HEARTBEAT_WAIT_S)
    sock.settimeout(0.2)
    return sock


def _messages(sock: socket.socket, parser, seconds: float) -> list:
    """What ``sock`` carries in ``seconds`` (wall), parsed as one byte stream."""
    got, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        if not data:
            break
        got += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    return got


def test_the_plant_serves_one_tcp_client_at_a_time_and_a_frame_split_across_sends(plant):
    port = free_tcp_port()
    p = plant(clock="realtime", links=[f"tcpin://127.0.0.1:{port}"], autopilot="ardupilot")
    first = _connect(port)
    second = _connect(port)  # the kernel accepts it; the plant does not serve it yet
    try:
        assert any(m.get_type() == "HEARTBEAT" for m in _messages(first, codec(1, 1), 2.5))
        assert _messages(second, codec(1, 1), 1.5) == []
        # a PARAM_REQUEST_READ in two sends: a stream, not datagrams, so it still parses
        mav = codec(GCS_SYSID, GCS_COMPID)
        request = mav.param_request_read_encode(1, 1, b"GUID_TIMEOUT", -1).pack(mav)
        first.sendall(request[:7])
        time.sleep(0.3)
        first.sendall(request[7:])
        answers = _messages(first, codec(1, 1), 2.0)
        values = [m for m in answers if m.get_type() == "PARAM_VALUE"]
        assert [m.param_id for m in values] == ["GUID_TIMEOUT"]
        assert values[0].param_type == mavlink2.MAV_PARAM_TYPE_REAL32
    finally:
        first.close()
    try:  # the first client gone, the next one is served
        assert any(m.get_type() == "HEARTBEAT" for m in _messages(second, codec(1, 1), 3.0))
    finally:
        second.close()
    assert p.stats["tcp_connections"] == 2 and p.stats["tcp_disconnections"] >= 1
    assert p.stats.get("bad_packets", 0) == 0


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_the_companion_listens_for_an_autopilot_that_connects_over_tcp(plant, backend):
    """``tcpin://``: the companion is the server, the autopilot the client (ArduPilot's
    ``tcpclient:``); here a TcpWire is that client, joining the plant's TCP server to it."""
    plant_port, companion_port = free_tcp_port(), free_tcp_port()
    p = plant(clock="realtime", links=[f"tcpin://127.0.0.1:{plant_port}"], autopilot="ardupilot")
    link = open_link(LinkConfig(backend=backend, url=f"tcpin://127.0.0.1:{companion_port}"))
    drive = LinkDriver(link)
    with TcpWire(plant_port, companion_port):
        try:
            identity = link.connect(CONNECT_TIMEOUT_S)
            assert identity.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
            link.configure(ARDUPILOT, ARDUPILOT.stream_rates(50.0), CONNECT_TIMEOUT_S)
            got = drive.wait_for(lambda: len(drive.of_type(AttitudeSample)) >= 50, EVENT_TIMEOUT_S)
            assert got, f"{len(drive.of_type(AttitudeSample))} ATTITUDE_QUATERNION"
        finally:
            link.close()
    assert p.stats["tcp_connections"] == 1
