"""The companion over a serial line: a real pseudo-terminal pair (tests.support.PtyLine)
between the companion's serial:// link and the plant's, whose serial endpoint emulates the
baud rate's byte budget. 57600 baud in lockstep (the streams fitted to the line, the
flight repeatable), 921600 baud in real time, preflight's rows, and MAVSDK's serial URL."""

from __future__ import annotations

import numpy as np
import pytest

from dmrac.companion.config import LOCKSTEP_PLANT, CompanionConfig, LinkConfig
from dmrac.companion.link.mavsdk_link import MavsdkLink
from dmrac.companion.phases import Phase
from dmrac.companion.preflight.checks import Verdict
from dmrac.companion.preflight.cli import preflight
from dmrac.companion.profiles import PX4
from dmrac.companion.runner import fly
from dmrac.companion.telemetry import AttitudeSample
from dmrac.configtools import merge
from dmrac.protocols.mavlink import mavlink2
from tests.support import (
    CONNECT_TIMEOUT_S,
    EVENT_TIMEOUT_S,
    PATIENT_LOCKSTEP,
    LinkDriver,
    PtyLine,
    truth_of,
)

PERIOD_S = 10.0


@pytest.fixture
def serial_plant(plant, tmp_path):
    """``start(baud, clock="lockstep", **values)`` -> (plant, companion config), the two
    on the ends of one PtyLine at ``baud``."""
    lines = []

    def start(baud: int, clock: str = "lockstep", **values):
        line = PtyLine()
        lines.append(line)
        p = plant(
            clock=clock,
            links=[f"serial://{line.a}:{baud}"],
            run_dir=tmp_path / "plant",
            overrides=PATIENT_LOCKSTEP,
        )
        cfg = CompanionConfig().with_values(
            link__url=f"serial://{line.b}:{baud}",
            record__out_dir=str(tmp_path / "runs"),
            record__plots=False,
            **values,
        )
        if clock == "lockstep":
            cfg = CompanionConfig.from_dict(merge(cfg.to_dict(), LOCKSTEP_PLANT))
        return p, cfg

    yield start
    for line in lines:
        line.close()


def _circle(laps: float) -> dict:
    return {
        "trajectory__name": "circle",
        "trajectory__radius_m": 2.0,
        "trajectory__period_s": PERIOD_S,
        "trajectory__laps": laps,
        "controller__name": "baseline",
    }


@pytest.mark.timeout(240)
def test_a_57600_baud_flight_flies_the_rates_that_fit_and_the_line_drops_nothing(serial_plant):
    plant, cfg = serial_plant(57600, **_circle(2.0))
    record = fly(cfg, scenario="calm", truth=truth_of(plant), metrics_skip_s=PERIOD_S)
    s, events = record.summary, [e for _, e in record.result.events]
    budget = next(e for e in events if e.startswith("link budget: "))
    stats = plant.stats
    line_bytes_per_s = stats["serial_tx_bytes"] / stats["sim_time_s"]
    print(
        f"{budget}\n57600 baud circle: {s['outcome']}, RMS {s['rms_position_error_m']:.3f} m, "
        f"compute p99 {s['compute_ms_p99']:.2f} ms; the plant sent {line_bytes_per_s:.0f} B/s, "
        f"dropped {stats.get('serial_tx_dropped', 0)}, line delay up to "
        f"{stats['serial_tx_delay_max_ms']:.0f} ms"
    )
    assert s["outcome"] == "completed"
    assert "control rate is 25 Hz" in budget and "ATTITUDE_QUATERNION 50 -> 25 Hz" in budget
    steps = np.load(record.run_dir / "steps.npz")
    col = {str(n): steps["data"][:, i] for i, n in enumerate(steps["names"])}
    flying = col["phase"] == float(Phase.FLY)
    assert np.allclose(np.diff(col["t_s"][flying]), 0.04)  # the session stepped at 25 Hz
    # the flight worked because the budget held: nothing dropped, under 5760 B/s
    assert stats.get("serial_tx_dropped", 0) == 0
    assert line_bytes_per_s < 0.8 * 5760
    assert stats.get("lockstep_ack_timeouts", 0) == 0
    assert s["rms_position_error_m"] < 0.15
    assert not plant.armed


@pytest.mark.slow  # a 2-lap circle in real time (about 45 s)
@pytest.mark.timeout(180)
def test_a_921600_baud_flight_completes_in_real_time(serial_plant):
    plant, cfg = serial_plant(921600, clock="realtime", **_circle(2.0))
    record = fly(cfg, scenario="calm", truth=truth_of(plant), metrics_skip_s=PERIOD_S)
    s, stats = record.summary, plant.stats
    print(
        f"921600 baud circle in real time: {s['outcome']}, RMS {s['rms_position_error_m']:.3f} m "
        f"(second lap), compute p50 {s['compute_ms_p50']:.2f} ms, p99 "
        f"{s['compute_ms_p99']:.2f} ms, overruns {s['overruns']}, line delay up to "
        f"{stats['serial_tx_delay_max_ms']:.1f} ms"
    )
    events = [e for _, e in record.result.events]
    assert any("the streams fit at the rates asked for (50 Hz)" in e for e in events)
    assert s["outcome"] == "completed"
    assert s["error_source"] == "truth"
    assert s["rms_position_error_m"] < 0.15
    assert stats.get("serial_tx_dropped", 0) == 0
    assert not plant.armed


def test_preflight_over_57600_baud_shows_the_budget_and_the_rates_it_chose(serial_plant):
    plant, cfg = serial_plant(57600)
    obs, rows = preflight(cfg, 2.0)
    by = {r.check: r for r in rows}
    for r in rows:
        print(f"{r.check:<26} {r.verdict!s:<5} {r.value}  {r.fix}")
    assert by["link budget"].verdict == Verdict.WARN
    assert "control rate 25 Hz (50 Hz needs 9303 B/s)" in by["link budget"].value
    frames = by["rate ATTITUDE_QUATERNION"]
    assert frames.verdict == Verdict.OK
    assert "(needs 25; lowered from 50 to 25 Hz to fit the link)" in frames.value
    assert "(needs 10; lowered from 50 to 10 Hz" in by["rate LOCAL_POSITION_NED"].value
    assert by["signing"].verdict == Verdict.OK
    assert plant.stats.get("serial_tx_dropped", 0) == 0


@pytest.mark.timeout(90)
def test_mavsdk_takes_the_serial_url_in_its_own_spelling(serial_plant):
    plant, cfg = serial_plant(921600, clock="realtime")
    assert cfg.link.url.startswith("serial:///dev/pts/")  # MAVSDK's serial:///path:baud
    link = MavsdkLink(LinkConfig(backend="mavsdk", url=cfg.link.url))
    drive = LinkDriver(link)
    try:
        identity = link.connect(CONNECT_TIMEOUT_S)
        assert identity.autopilot == mavlink2.MAV_AUTOPILOT_PX4
        link.configure(PX4, PX4.stream_rates(50.0, explicit=True), CONNECT_TIMEOUT_S)
        assert drive.wait_for(lambda: len(drive.of_type(AttitudeSample)) >= 50, EVENT_TIMEOUT_S)
        assert "no MAVLink 2 signing" in link.signing_status()
    finally:
        link.close()
    assert plant.stats["serial_rx_bytes"] > 0  # MAVSDK's own messages came over the line
