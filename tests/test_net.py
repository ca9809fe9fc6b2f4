"""Loopback ports: handed out outside the kernel's ephemeral range, leased exclusively, and
the test client hears only its plant (a stream sent to a port the kernel reuses is not
mistaken for it)."""

from __future__ import annotations

import socket

from dmrac.net import (
    HANDOUT_PORT_MIN,
    LOOPBACK,
    ephemeral_port_min,
    free_udp_port,
    lease_udp_port,
)
from dmrac.protocols.mavlink import mavlink2
from tests.support import Client

PICKS = 200


def test_free_ports_lie_below_the_ephemeral_range_and_are_bindable():
    top = ephemeral_port_min()
    for _ in range(PICKS):
        port = free_udp_port()
        assert HANDOUT_PORT_MIN <= port < top
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LOOPBACK, port))


def test_a_port_handed_out_is_not_handed_out_again_nor_a_leased_one():
    # 200 random picks among ~13 k ports would repeat one 4 times in 5 without the quarantine
    with lease_udp_port() as lease:
        picks = [free_udp_port() for _ in range(PICKS)]
        assert len(set(picks)) == PICKS and lease.port not in picks


def test_an_autobound_socket_never_gets_a_handed_out_port():
    top = ephemeral_port_min()
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(PICKS)]
    try:
        for sock in socks:
            sock.sendto(b"x", (LOOPBACK, 9))  # the kernel binds it now
            assert sock.getsockname()[1] >= top
    finally:
        for sock in socks:
            sock.close()


def test_leases_held_at_once_are_distinct_and_released_ones_leave_no_lock():
    leases = [lease_udp_port() for _ in range(50)]
    assert len({lease.port for lease in leases}) == len(leases)
    paths = [lease._path for lease in leases]
    for lease in leases:
        lease.release()
    assert not any(path.exists() for path in paths)


def test_the_client_hears_only_the_port_it_talks_to():
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as plant,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        plant.bind((LOOPBACK, free_udp_port()))
        client = Client(plant.getsockname()[1])
        try:
            _, client_addr = plant.recvfrom(1024)  # its first HEARTBEAT
            hb = client.mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, 12, 0, 0, 0)
            hb = hb.pack(client.mav)
            stranger.sendto(hb, client_addr)
            assert client.recv(0.3) is None
            plant.sendto(hb, client_addr)
            assert client.recv(1.0).get_type() == "HEARTBEAT"
        finally:
            client.close()
