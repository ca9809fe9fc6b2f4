"""Conformance of the Link interface (dmrac/companion/link/__init__.py), one test over both
backends (pymavlink, MAVSDK) against the plant over real UDP on loopback.

The plant runs in real time (MAVSDK stamps setpoints with its own clock: no lockstep) and
the link is driven by hand, in place of the session, through every method of the
interface: connect, the telemetry events, a parameter read, setpoints the plant receives,
arm, two mode requests, disarm, stop_stream (no setpoint reaches the plant from then on)
and close (no datagram at all from then on). Each check is on the plant's side where the
plant can tell (its mode, armed flag, counters), on the delivered events where not.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from dmrac.companion.config import LinkConfig
from dmrac.companion.link import open_link
from dmrac.companion.profiles import PX4, Mode
from dmrac.companion.telemetry import (
    AttitudeSample,
    CommandAck,
    Heartbeat,
    ImuSample,
    LandedState,
    ParamValue,
    PositionSample,
    SysStatus,
)
from dmrac.protocols.mavlink import AUTOPILOT_COMPID, AUTOPILOT_SYSID, mavlink2
from dmrac.protocols.px4 import FlightMode
from tests.support import (
    CONNECT_TIMEOUT_S,
    EVENT_TIMEOUT_S,
    PRESTREAM_S,
    READY_TIMEOUT_S,
    SETTLE_S,
    LinkDriver,
    plant_port,
)

BACKENDS = ("pymavlink", "mavsdk")
QUIET_S = 1.5  # how long the plant must then hear nothing more
POSITION_TOL_M = 0.2  # estimate vs truth at rest, calm scenario noise
PARAM = "MPC_THR_HOVER"
pytestmark = pytest.mark.timeout(120)


#: the plant's PX4 mode for each role the session requests
PLANT_MODES = {Mode.OFFBOARD: FlightMode.OFFBOARD, Mode.HOLD: FlightMode.HOLD}


def _role(event: Heartbeat) -> Mode:
    """The heartbeat's mode role: pymavlink reports custom_mode, MAVSDK a mode name."""
    if event.custom_mode is None:
        return PX4.mode_of_mavsdk(event.flight_mode or "")
    return PX4.mode_of_heartbeat(event.custom_mode)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_link_interface_against_the_plant(plant, backend):
    p = plant(clock="realtime")
    cfg = LinkConfig(backend=backend, url=f"udpout://127.0.0.1:{plant_port(p)}")
    link = open_link(cfg)
    drive = LinkDriver(link)
    try:
        # connect: the autopilot discovered, with its ids
        vehicle = link.connect(CONNECT_TIMEOUT_S)
        assert link.target == (AUTOPILOT_SYSID, AUTOPILOT_COMPID)
        assert vehicle.autopilot == mavlink2.MAV_AUTOPILOT_PX4
        assert PX4.accepts(vehicle)
        link.configure(PX4, PX4.stream_rates(0.0), CONNECT_TIMEOUT_S)

        # events: every kind of telemetry, in SI and the autopilot's time base
        kinds = (AttitudeSample, PositionSample, ImuSample, Heartbeat, LandedState)
        assert drive.wait_for(lambda: all(drive.of_type(k) for k in kinds), EVENT_TIMEOUT_S), {
            k.__name__: len(drive.of_type(k)) for k in kinds
        }
        frames = drive.of_type(AttitudeSample)
        times = [f.t_s for f in frames]
        assert times == sorted(times) and times[-1] <= p.sim.time_s + 1e-9
        assert all(f.time_boot_ms == round(f.t_s * 1000) for f in frames)
        assert np.linalg.norm(frames[-1].q_wxyz) == pytest.approx(1.0, abs=1e-3)
        truth = np.asarray(p.sim.state.position_ned_m) + p.local_offset_ned_m  # local frame
        position = drive.of_type(PositionSample)[-1].position_m
        assert np.linalg.norm(position - truth) < POSITION_TOL_M
        assert drive.of_type(LandedState)[-1].on_ground
        assert not drive.of_type(Heartbeat)[-1].armed

        # param read: the value the plant holds (MAVLink carries float32)
        link.request_param(PARAM)
        value = drive.wait_event(ParamValue, EVENT_TIMEOUT_S, lambda e: e.name == PARAM)
        assert value is not None, "no PARAM_VALUE"
        assert value.value == pytest.approx(p.params.get(PARAM), rel=1e-6)

        # setpoints: each one the link is given reaches the plant (MAVSDK adds resends)
        received0, sent0 = p.stats.get("setpoints", 0), drive.sent
        drive.streaming = True
        drive.pump(PRESTREAM_S)
        given = drive.sent - sent0
        assert given > 10
        assert drive.round_trip(PARAM, EVENT_TIMEOUT_S)  # what was given has arrived
        assert p.stats.get("setpoints", 0) - received0 >= 0.8 * given
        assert p.stats.get("rejected_setpoints", 0) == 0

        # arm once the arming checks pass (SYS_STATUS), then the session's mode requests:
        # OFFBOARD, then HOLD
        ready = drive.wait_event(SysStatus, READY_TIMEOUT_S, lambda e: e.prearm_ok)
        assert ready is not None, "the arming checks never passed"
        arm = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
        link.arm(True)
        ack = drive.wait_event(CommandAck, EVENT_TIMEOUT_S, lambda e: e.command == arm)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        assert drive.wait_event(Heartbeat, EVENT_TIMEOUT_S, lambda e: e.armed) is not None
        assert p.armed
        for mode, flight_mode in PLANT_MODES.items():
            link.request_mode(mode)
            beat = drive.wait_event(Heartbeat, EVENT_TIMEOUT_S, lambda e, m=mode: _role(e) == m)
            assert beat is not None, f"no HEARTBEAT in {flight_mode.name}"
            assert p.mode == flight_mode
        link.arm(False)
        assert drive.wait_event(Heartbeat, EVENT_TIMEOUT_S, lambda e: not e.armed) is not None
        assert not p.armed

        # stop_stream: nothing reaches the plant any more, though the driver keeps sending
        link.stop_stream()
        assert drive.round_trip(PARAM, EVENT_TIMEOUT_S)  # what was sent before has arrived
        received, sent = p.stats.get("setpoints", 0), drive.sent
        drive.pump(QUIET_S)
        assert drive.sent - sent > 10
        assert p.stats.get("setpoints", 0) == received
    finally:
        link.close()

    # close: no datagram from the companion any more (MAVSDK's own heartbeat included)
    time.sleep(SETTLE_S)
    datagrams = p.stats.get("rx_datagrams", 0)
    time.sleep(QUIET_S)
    assert p.stats.get("rx_datagrams", 0) == datagrams


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_position_setpoints_fly_the_autopilots_position_controller(plant, backend):
    # the autopilot_position controller's command: position + velocity + acceleration + yaw
    # in the local frame; the plant's PX4 flies there in OFFBOARD with its own controller
    p = plant(clock="realtime")
    link = open_link(LinkConfig(backend=backend, url=f"udpout://127.0.0.1:{plant_port(p)}"))
    drive = LinkDriver(link)
    target = np.array([0.5, -0.3, -1.5]) + p.local_offset_ned_m * [0.0, 0.0, 1.0]
    drive.setpoint = lambda link, ms: link.send_position(ms, target, np.zeros(3), np.zeros(3), 0.0)
    try:
        drive.start_px4()
        drive.pump(PRESTREAM_S)
        link.arm(True)
        assert drive.wait_event(Heartbeat, EVENT_TIMEOUT_S, lambda e: e.armed) is not None
        link.request_mode(Mode.OFFBOARD)
        beat = drive.wait_event(Heartbeat, EVENT_TIMEOUT_S, lambda e: _role(e) == Mode.OFFBOARD)
        assert beat is not None, "no OFFBOARD HEARTBEAT"

        def there() -> bool:
            local = np.asarray(p.sim.state.position_ned_m) + p.local_offset_ned_m
            return bool(np.linalg.norm(local - target) < 0.15)

        assert drive.wait_for(there, 15.0), (p.sim.state.position_ned_m, target)
        assert p.stats.get("rejected_setpoints", 0) == 0
    finally:
        link.close()
