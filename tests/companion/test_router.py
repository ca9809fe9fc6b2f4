"""The companion behind a router, as deployed: the autopilot's one link shared through
MAVProxy between the companion and a ground station (plant -> MAVProxy -> companion and
GCS outputs), a whole flight in lockstep, with the ground station watching it."""

from __future__ import annotations

import threading
import time

import pytest

from dmrac.companion.runner import fly
from dmrac.protocols.mavlink import AUTOPILOT_COMPID, AUTOPILOT_SYSID
from dmrac.protocols.px4 import FlightMode, decode_custom_mode, is_armed
from tests.support import PATIENT_LOCKSTEP, Client, MavProxy, free_udp_port, truth_of

pytestmark = pytest.mark.slow  # MAVProxy's start-up, then a 2-lap circle in lockstep
PERIOD_S = 10.0


class GroundStation(threading.Thread):
    """A pymavlink ground station on MAVProxy's second output: it announces itself once a
    (wall) second and keeps the vehicle's heartbeats (armed, PX4 mode) as they come."""

    def __init__(self, port: int):
        super().__init__(name="gcs", daemon=True)
        self.client = Client(port, listen=True)
        self.states: list[tuple[bool, FlightMode | None]] = []
        self.positions = 0  # GLOBAL_POSITION_INT: what a ground station's map shows
        self._halt = threading.Event()

    def run(self) -> None:
        next_beat = 0.0
        while not self._halt.is_set():
            if time.monotonic() >= next_beat:
                self.client.announce()  # reaches the vehicle through MAVProxy
                next_beat = time.monotonic() + 1.0
            msg = self.client.recv(0.1)
            if msg is not None and msg.get_type() == "GLOBAL_POSITION_INT":
                self.positions += 1
            if msg is None or msg.get_type() != "HEARTBEAT":
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) == (AUTOPILOT_SYSID, AUTOPILOT_COMPID):
                self.states.append((is_armed(msg.base_mode), decode_custom_mode(msg.custom_mode)))

    def stop(self) -> None:
        self._halt.set()
        self.join(5.0)
        self.client.close()


@pytest.mark.timeout(240)
def test_a_flight_through_mavproxy_with_a_ground_station_on_the_same_link(plant_link, tmp_path):
    plant, cfg = plant_link(
        overrides=PATIENT_LOCKSTEP,
        trajectory__name="circle",
        trajectory__radius_m=2.0,
        trajectory__period_s=PERIOD_S,
        trajectory__laps=2.0,
        controller__name="baseline",
    )
    plant_port = int(cfg.link.url.rsplit(":", 1)[1])
    companion_port, gcs_port = free_udp_port(), free_udp_port()
    gcs = GroundStation(gcs_port)
    gcs.start()
    mavproxy = MavProxy(
        tmp_path, plant_port, companion_port, interactive=False, more_outs=(gcs_port,)
    )
    try:
        # the companion listens on MAVProxy's output, as behind mavlink-router, and leaves
        # the link's streams to the ground station it shares them with
        routed = cfg.with_values(
            link__url=f"udpin://127.0.0.1:{companion_port}", link__stop_unused_streams=False
        )
        record = fly(routed, scenario="calm", truth=truth_of(plant), metrics_skip_s=PERIOD_S)
    finally:
        mavproxy.stop()
        gcs.stop()
    s = record.summary
    stats = plant.stats
    print(
        f"through MAVProxy: {s['outcome']}, RMS {s['rms_position_error_m']:.3f} m (second lap), "
        f"compute p99 {s['compute_ms_p99']:.2f} ms; the GCS saw {len(gcs.states)} vehicle "
        f"heartbeats and {gcs.positions} GLOBAL_POSITION_INT; ack timeouts "
        f"{stats.get('lockstep_ack_timeouts', 0)}"
    )
    assert s["outcome"] == "completed", record.result.events[-5:]
    assert s["rms_position_error_m"] < 0.15
    assert not plant.armed
    # the ground station watched the flight through the router: armed in OFFBOARD, then
    # disarmed after the landing, with the vehicle's position on its map all along
    assert (True, FlightMode.OFFBOARD) in gcs.states
    assert gcs.positions > 50 * 20
    armed_at = [i for i, (armed, _) in enumerate(gcs.states) if armed]
    assert armed_at and not gcs.states[-1][0] and armed_at[-1] < len(gcs.states) - 1
    assert stats.get("lockstep_ack_timeouts", 0) == 0
