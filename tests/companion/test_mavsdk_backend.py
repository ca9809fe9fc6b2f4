"""The MAVSDK backend: a 20 s hover-and-step against the plant in real time, and its
watchdog over real UDP."""

from __future__ import annotations

import numpy as np
import pytest

from dmrac.companion.config import LinkConfig
from dmrac.companion.link.mavsdk_link import MIN_WATCHDOG_S, MavsdkLink
from dmrac.companion.profiles import PX4, Mode
from dmrac.companion.runner import fly
from dmrac.companion.telemetry import AttitudeSample, PositionSample, StatusText
from dmrac.protocols.px4 import FlightMode
from tests.support import (
    CONNECT_TIMEOUT_S,
    EVENT_TIMEOUT_S,
    SETTLE_S,
    LinkDriver,
    plant_port,
    truth_of,
)

STEP_TIME_S = 6.0
RISE_S = 1.0
STEP_SETTLE_S = 4.0


@pytest.mark.slow  # a 20 s flight in real time
def test_mavsdk_hover_and_step_in_real_time(plant_link):
    plant, cfg = plant_link(
        clock="realtime",
        link__backend="mavsdk",
        trajectory__name="step",
        trajectory__duration_s=20.0,
        trajectory__step_time_s=STEP_TIME_S,
        trajectory__rise_s=RISE_S,
        trajectory__step_ne_d_m=[1.0, 0.0, 0.0],
        controller__name="baseline",
    )
    record = fly(
        cfg,
        scenario="calm",
        truth=truth_of(plant),
        metrics_skip_s=STEP_TIME_S + RISE_S + STEP_SETTLE_S,
    )
    s = record.summary
    assert s["outcome"] == "completed", record.result.events[-5:]
    print(
        f"MAVSDK step: RMS {s['rms_position_error_m']:.3f} m, "
        f"max {s['max_position_error_m']:.3f} m "
        f"over {s['metrics_window_s']}, overruns {s['overruns']}"
    )
    assert s["error_source"] == "truth"
    assert s["max_position_error_m"] < 0.3
    assert s["oscillation"]["detections"] == 0  # a step is no limit cycle
    assert not plant.armed


def test_watchdog_ends_mavsdk_resend_and_the_plant_failsafe_acts(plant):
    """The session stops handing setpoints to the link (a hung control loop) while the
    vehicle is in OFFBOARD: MAVSDK alone would keep re-sending the last one at 20 Hz; the
    link's watchdog ends that, so the autopilot's offboard-loss failsafe takes over."""
    p = plant(clock="realtime")
    loss_t = p.params.get("COM_OF_LOSS_T")
    cfg = LinkConfig(backend="mavsdk", url=f"udpout://127.0.0.1:{plant_port(p)}")
    link = MavsdkLink(cfg, watchdog_periods=3)
    drive = LinkDriver(link)
    try:
        drive.start_px4()
        link.arm(True)
        link.request_mode(Mode.OFFBOARD)
        assert drive.wait_for(lambda: p.mode == FlightMode.OFFBOARD, EVENT_TIMEOUT_S)
        assert not link.watchdog_fired  # a live session keeps it quiet

        drive.streaming = False  # the session hangs: no setpoint from here on
        last_sent = p.stats.get("setpoints", 0)
        fired = drive.wait_event(
            StatusText, MIN_WATCHDOG_S + EVENT_TIMEOUT_S, lambda e: e.text.startswith("watchdog")
        )
        assert fired is not None and link.watchdog_fired
        assert drive.round_trip("COM_OF_LOSS_T", EVENT_TIMEOUT_S)  # the resends have arrived
        resent = p.stats.get("setpoints", 0) - last_sent
        assert resent > 0  # MAVSDK did re-send what the session no longer sent

        # the resend has ended: the plant hears no setpoint, and after COM_OF_LOSS_T its
        # failsafe leaves OFFBOARD without a request from us: to Return, as PX4 does with no
        # RC (COM_OBL_RC_ACT 0's Position needs manual control, so NAV_RCL_ACT 2 applies)
        assert drive.wait_for(lambda: p.mode != FlightMode.OFFBOARD, loss_t + EVENT_TIMEOUT_S)
        assert p.mode == FlightMode.RTL
        assert p.stats.get("offboard_loss_failsafes", 0) == 1
        assert p.stats.get("setpoints", 0) - last_sent == resent
        commands = p.stats.get("commands", 0)
        drive.pump(SETTLE_S)
        assert p.stats.get("commands", 0) == commands  # the link requested no mode
    finally:
        link.close()


def test_mavsdk_samples_carry_the_autopilots_stamps_not_their_arrival(plant):
    """Over a jittered link (real time: the jitter is wall time too) the frames MAVSDK
    delivers keep the autopilot's stamps, whole 20 ms periods apart, and the positions
    (MAVSDK gives them no stamp) take the newest autopilot time seen, never the companion's
    clock."""
    p = plant(clock="realtime", overrides={"impairment": {"delay_ms": 30.0, "jitter_ms": 15.0}})
    cfg = LinkConfig(backend="mavsdk", url=f"udpout://127.0.0.1:{plant_port(p)}")
    link = MavsdkLink(cfg)
    drive = LinkDriver(link)
    try:
        link.connect(CONNECT_TIMEOUT_S)
        link.configure(PX4, PX4.stream_rates(0.0), CONNECT_TIMEOUT_S)
        assert drive.wait_for(lambda: len(drive.of_type(AttitudeSample)) >= 50, EVENT_TIMEOUT_S)
    finally:
        link.close()
    frames = drive.of_type(AttitudeSample)
    stamps_ms = np.array([f.t_s * 1e3 for f in frames])
    steps_ms = np.diff(stamps_ms)  # whole frame periods apart, whatever the arrival's jitter
    periods = steps_ms / 20.0
    assert np.all(periods >= 1.0 - 1e-9) and np.allclose(periods, np.round(periods), atol=1e-6)
    assert [f.time_boot_ms for f in frames] == [round(s) for s in stamps_ms]
    newest_s = max(f.t_s for f in frames)
    positions = drive.of_type(PositionSample)
    assert positions and all(0.0 < s.t_s <= newest_s + 0.1 for s in positions)
    assert p.stats["impairment.downlink.datagrams"] > 0
