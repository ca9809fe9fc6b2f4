"""Foreign and hostile traffic at the companion (pymavlink backend), over real sockets: other
systems, a second autopilot, malformed and truncated datagrams, a stranger that writes to
the companion's port. The companion flies the autopilot it chose and talks to it alone."""

from __future__ import annotations

import random
import socket
import threading
import time

import numpy as np
import pytest

from dmrac.companion.config import LOCKSTEP_PLANT, CompanionConfig, LinkConfig
from dmrac.companion.link.pymavlink_link import PymavlinkLink
from dmrac.companion.runner import fly
from dmrac.companion.telemetry import AttitudeSample
from dmrac.configtools import merge
from dmrac.protocols import px4
from dmrac.protocols.mavlink import codec, mavlink2
from tests.support import free_udp_port, make_plant, truth_of

QUAD, PX4 = mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4


def _heartbeat(mav, kind=QUAD, autopilot=PX4, custom_mode=0) -> bytes:
    flags = px4.base_mode(armed=True)
    return mav.heartbeat_encode(kind, autopilot, flags, custom_mode, 0).pack(mav)


def _frame(mav, time_boot_ms: int) -> bytes:
    return mav.attitude_quaternion_encode(time_boot_ms, 1, 0, 0, 0, 0, 0, 0).pack(mav)


class Stranger:
    """A socket on the same host writing to the companion's port what an attacker or a
    misconfigured neighbour would; it counts every datagram that comes back."""

    def __init__(self, port: int, rate_hz: float = 2000.0):
        self.target = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.rate_hz = rate_hz
        self.sent = 0
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        rng = random.Random(0)
        gcs, other, spoof = codec(42, 190), codec(7, 1), codec(1, 1)
        truncated = _heartbeat(other)
        self.payloads = [
            bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280))),  # noise
            truncated[: len(truncated) // 2],  # a frame cut short
            b"\xfd" + bytes(40),  # a MAVLink 2 start byte and garbage
            _heartbeat(gcs, mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID),
            _heartbeat(other),  # a second autopilot appears
            _frame(other, 123_456),
            # the chosen autopilot's own ids, saying it left OFFBOARD: believed, it would end
            # the flight (taken over); it comes from the wrong address
            _heartbeat(spoof, custom_mode=px4.encode_custom_mode(px4.FlightMode.RTL)),
        ]

    def start(self) -> Stranger:
        self._thread.start()
        return self

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            for data in self.payloads:
                try:
                    self.sock.sendto(data, self.target)
                    self.sent += 1
                except OSError:
                    pass
            self._drain()
            next_t += period * len(self.payloads)
            time.sleep(max(0.0, next_t - time.monotonic()))

    def _drain(self) -> None:
        while True:
            try:
                self.sock.recvfrom(65535)
            except OSError:
                return
            self.received += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._drain()
        self.sock.close()


@pytest.mark.timeout(240)
def test_a_stranger_on_the_companions_port_gets_nothing_and_the_flight_completes(tmp_path):
    port = free_udp_port()
    plant = make_plant("calm", links=[f"udpout://127.0.0.1:{port}"], run_dir=tmp_path / "plant")
    plant.start()
    cfg = CompanionConfig().with_values(
        link__url=f"udpin://127.0.0.1:{port}",  # the autopilot sends to the companion's port
        record__out_dir=str(tmp_path / "runs"),
        record__plots=False,
        trajectory__name="circle",
        trajectory__laps=1.0,
    )
    cfg = CompanionConfig.from_dict(merge(cfg.to_dict(), LOCKSTEP_PLANT))
    stranger = Stranger(port)

    def start_when_flying() -> None:  # the autopilot is chosen once the clock runs
        while plant.sim.time_s < 1.0 and plant.running:
            time.sleep(0.01)
        stranger.start()

    starter = threading.Thread(target=start_when_flying, daemon=True)
    starter.start()
    try:
        record = fly(cfg, scenario="calm", truth=truth_of(plant))
    finally:
        starter.join(5.0)
        stranger.stop()
        plant.stop()
    s = record.summary
    print(f"stranger sent {stranger.sent}, received {stranger.received}; link {s['link']}")
    assert s["outcome"] == "completed"
    assert stranger.sent > 1000
    assert stranger.received == 0
    assert s["link"]["foreign_datagrams"] > 1000  # every one dropped unread
    assert s["rms_position_error_m"] < 0.15


class FakeAutopilot:
    """A UDP socket the link connects to (udpout), sending what a test gives it."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.mav = codec(1, 1)
        self.companion = None

    def wait_for_companion(self):
        data, self.companion = self.sock.recvfrom(65535)
        return data

    def send(self, *datagrams: bytes) -> None:
        for data in datagrams:
            self.sock.sendto(data, self.companion)


def test_malformed_truncated_and_foreign_datagrams_are_counted_and_ignored():
    ap = FakeAutopilot()
    link = PymavlinkLink(LinkConfig(url=f"udpout://127.0.0.1:{ap.port}"))
    found: list = []
    connecting = threading.Thread(target=lambda: found.append(link.connect(5.0)), daemon=True)
    connecting.start()
    try:
        ap.wait_for_companion()  # its first heartbeat
        beat = _heartbeat(ap.mav)
        # a frame cut short must not eat into the next datagram (a whole heartbeat)
        ap.send(beat[:7], bytes(range(200)), beat)
        connecting.join(5.0)
        assert found and found[0].autopilot == PX4
        assert link.target == (1, 1)
        assert link.counters()["malformed"] >= 2
        # a second autopilot on the same address; a stranger with our autopilot's ids
        second = codec(2, 1)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        stranger.settimeout(0.2)
        companion_address = ap.companion
        stranger.sendto(_frame(ap.mav, 500), companion_address)
        ap.send(_heartbeat(second), _frame(second, 600), _frame(ap.mav, 700))
        events: list = []
        deadline = time.monotonic() + 5.0
        while not any(isinstance(e, AttitudeSample) for e in events):
            assert time.monotonic() < deadline
            events += link.poll(0.2)
        frames = [e.time_boot_ms for e in events if isinstance(e, AttitudeSample)]
        assert frames == [700]
        counts = link.counters()
        assert counts["foreign_datagrams"] == 1 and counts["ignored_messages"] == 2
        # what the link sends goes to the autopilot's address alone
        link.send_rates(700, np.zeros(3), 0.1)
        data, _ = ap.sock.recvfrom(65535)
        assert data  # the setpoint (or the heartbeat before it) reached the autopilot
        with pytest.raises(TimeoutError):
            stranger.recvfrom(65535)
        stranger.close()
    finally:
        link.close()
        ap.sock.close()
