"""Real clients against each target: MAVSDK's canonical offboard flow, the companion
(``dmrac fly``'s runner) flying a short hover over each backend, and the companion's link
over TCP to an ArduPilot's serial port."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from dmrac.companion.config import CompanionConfig, LinkConfig
from dmrac.companion.link import open_link
from dmrac.companion.profiles import ARDUPILOT
from dmrac.companion.runner import fly
from dmrac.companion.telemetry import AttitudeSample, ParamValue
from tests.conformance import scenarios as sc
from tests.support import CONNECT_TIMEOUT_S, EVENT_TIMEOUT_S, LinkDriver

pytestmark = pytest.mark.timeout(400)

TAKEOFF_M = 2.5
AIRBORNE_M = 2.0
HOLD_S = 3.0
#: RMS position error [m] within which the companion's hover counts as held
HOVER_BOUND_M = 1.0
#: the same hover against PX4 SIH's logged truth [m]: PX4's estimate itself is 0.3-0.7 m from
#: SIH's truth in a flight (docs/results.md), so this says held, not how well
TRUTH_BOUND_M = 2.0
#: PX4's logger records vehicle_local_position_groundtruth at this rate [Hz]
SIH_TRUTH_RATE_HZ = 50.0
#: the companion's state rate [Hz], asked for over the TCP link
STATE_RATE_HZ = 50.0


async def _first(gen, condition=lambda v: True, timeout=30.0):
    async def scan():
        async for value in gen:
            if condition(value):
                return value

    return await asyncio.wait_for(scan(), timeout)


async def _mavsdk_flow(url: str) -> list[str]:
    """Connect, arm, take off, set a position setpoint then start offboard at once, hold,
    stop, land; returns the steps done (an exception names the one that failed)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    done = []
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok)
        done.append("healthy")
        await act.set_takeoff_altitude(TAKEOFF_M)
        await act.arm()
        done.append("armed")
        await act.takeoff()
        await _first(
            tel.subscribe_position_velocity_ned(), lambda pv: -pv.position.down_m > AIRBORNE_M
        )
        done.append("airborne")
        pv = await _first(tel.subscribe_position_velocity_ned())
        p = pv.position
        await off.set_position_ned(PositionNedYaw(p.north_m, p.east_m, p.down_m, 0.0))
        await off.start()  # at once: one fresh setpoint is what PX4 needs
        done.append("offboard")
        await asyncio.sleep(HOLD_S)
        assert await off.is_active()
        await off.stop()
        await act.land()
        await _first(tel.subscribe_armed(), lambda armed: not armed, timeout=90.0)
        done.append("landed")
    return done


@pytest.mark.family("px4")  # MAVSDK 4.1 takes off on ArduPilot only in GUIDED, see below
def test_mavsdk_set_then_start(target, client):
    sc.ensure_disarmed(client, target.family)
    client.close()  # MAVSDK takes the port
    steps = asyncio.run(asyncio.wait_for(_mavsdk_flow(target.url), 240.0))
    assert steps == ["healthy", "armed", "airborne", "offboard", "landed"]


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_the_companion_flies_a_hover(target, client, backend, tmp_path):
    sc.ensure_disarmed(client, target.family)
    client.close()  # the companion takes the port
    cfg = CompanionConfig().with_values(
        link__url=target.url,
        link__backend=backend,
        trajectory__name="hover",
        trajectory__duration_s=5.0,
        controller__name="baseline",
        record__out_dir=str(tmp_path),
        record__plots=False,
    )
    record = fly(cfg, scenario=target.name)
    s = record.summary
    assert s["outcome"] == "completed", record.result.events[-8:]
    assert s["autopilot"] == target.family
    print(f"hover on {target.name} over {backend}: RMS {s['rms_position_error_m']:.3f} m")
    # a hover held, not a figure of merit: real time on a shared 2-core machine (0.2-0.3 m
    # quiet, 0.7 m seen at a load of 9); the tracking figures are docs/results.md's
    assert s["rms_position_error_m"] < HOVER_BOUND_M
    if target.name == "px4":  # SIH logs its truth: the same hover against it
        _hover_against_sih_truth(target, record.run_dir)


def _hover_against_sih_truth(target, run_dir) -> None:
    """``dmrac report RUN_DIR --truth LOG.ulg`` with the instance's log of this flight."""
    from dmrac.companion.report import rebuild
    from dmrac.realsitl.sih_truth import newest_ulog, read_truth

    log = newest_ulog(target.handle.run_dir)
    assert log is not None, f"PX4 wrote no ULog under {target.handle.run_dir}"
    size = -1
    for _ in range(50):  # the logger closes the file after the disarm
        if log.stat().st_size == size:
            break
        size = log.stat().st_size
        time.sleep(0.1)
    summary = rebuild(run_dir, truth_path=log, plots=False)
    assert summary["error_source"] == "truth"
    t0, t1 = summary["metrics_window_s"]
    names, data = read_truth(log)
    in_window = np.count_nonzero((data[:, 0] >= t0) & (data[:, 0] <= t1))
    print(f"{log.name}: {in_window} truth samples, RMS {summary['rms_position_error_m']:.3f} m")
    assert in_window >= 0.8 * SIH_TRUTH_RATE_HZ * (t1 - t0)  # the flight is in that log
    assert summary["rms_position_error_m"] < TRUTH_BOUND_M


@pytest.mark.family("ardupilot")
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_the_companion_link_over_tcp_gets_its_streams_and_parameters(target, backend):
    """``dmrac fly --connect tcpout://...`` as to ArduPilot SITL's SERIAL0 (tcp:5760): the
    link connects, asks this link's streams and reads the hover thrust over the stream."""
    link = open_link(LinkConfig(backend=backend, url=target.tcp_url))
    drive = LinkDriver(link)
    try:
        identity = link.connect(CONNECT_TIMEOUT_S)
        assert identity.autopilot == sc.AUTOPILOT_ID["ardupilot"]
        rates = ARDUPILOT.stream_rates(STATE_RATE_HZ)
        link.configure(ARDUPILOT, rates, CONNECT_TIMEOUT_S)
        got = drive.wait_for(lambda: len(drive.of_type(AttitudeSample)) >= 50, EVENT_TIMEOUT_S)
        assert got, f"{len(drive.of_type(AttitudeSample))} ATTITUDE_QUATERNION over TCP"
        link.request_param(sc.HOVER_PARAM["ardupilot"])
        hover = drive.wait_event(
            ParamValue, EVENT_TIMEOUT_S, lambda e: e.name == sc.HOVER_PARAM["ardupilot"]
        )
        assert hover is not None and 0.05 < hover.value < 0.95
    finally:
        link.close()
