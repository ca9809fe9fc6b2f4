"""The companion over an impaired link: the plant's seeded loss, delay, jitter, duplicates and
reordering (in lockstep: every run the same), a 2 s outage mid-flight, over real UDP.

Errors are the plant's TRUE states against the reference the companion flew.
"""

from __future__ import annotations

import numpy as np
import pytest

from dmrac.companion.runner import fly
from dmrac.protocols.mavlink import mavlink2
from tests.support import PATIENT_LOCKSTEP, companion_messages, truth_of

PERIOD_S = 10.0
FRAME_MS = 20  # the calm scenario's frame period
#: the issue's link: 20 % loss each way, 50 ms delay each way, +-20 ms jitter
LOSSY = {"loss": 0.2, "delay_ms": 50.0, "jitter_ms": 20.0}


def circle(plant_link, impairment: dict, **values):
    plant, cfg = plant_link(
        overrides={"impairment": impairment, **PATIENT_LOCKSTEP},
        trajectory__name="circle",
        trajectory__radius_m=2.0,
        trajectory__period_s=PERIOD_S,
        trajectory__laps=2.0,
        controller__name="baseline",
        **values,
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant), metrics_skip_s=PERIOD_S)
    return plant, record


def steps_of(record) -> dict[str, np.ndarray]:
    steps = np.load(record.run_dir / "steps.npz")
    return {str(n): steps["data"][:, i] for i, n in enumerate(steps["names"])}


@pytest.mark.timeout(240)
def test_the_circle_flies_through_loss_delay_and_jitter(plant_link):
    plant, record = circle(plant_link, LOSSY)
    s = record.summary
    print(
        f"impaired circle: RMS {s['rms_position_error_m']:.3f} m, max "
        f"{s['max_position_error_m']:.3f} m, loop delay {s['link']['loop_delay_ms']:.0f} ms"
    )
    assert s["outcome"] == "completed"
    assert s["rms_position_error_m"] < 0.3
    stats = plant.stats
    for direction in ("downlink", "uplink"):
        share = stats[f"impairment.{direction}.lost"] / stats[f"impairment.{direction}.datagrams"]
        assert 0.15 < share < 0.25
    assert stats.get("lockstep_ack_timeouts", 0) == 0
    # the loop's delay, measured: 50 ms down + 50 ms up, +-20 ms each way (the median)
    assert 80.0 < s["link"]["loop_delay_ms"] < 120.0
    # stamps, not arrival: every step is a whole number of frames after the one before
    t_ms = steps_of(record)["t_s"] * 1e3
    gaps = np.diff(np.round(t_ms))
    assert np.all(gaps > 0) and np.all(gaps % FRAME_MS == 0)
    assert np.allclose(t_ms, np.round(t_ms), atol=1e-6)
    assert gaps.max() / 1e3 == pytest.approx(s["link"]["longest_frame_gap_s"])
    assert s["ekf"]["gap_resets"] == 0 and s["ekf"]["longest_gap_s"] > 0.05


@pytest.mark.timeout(240)
def test_without_its_delay_compensated_the_same_link_flies_worse(plant_link):
    _, compensated = circle(plant_link, LOSSY)
    _, plain = circle(plant_link, LOSSY, controller__compensate_delay=False)
    rms = compensated.summary["rms_position_error_m"], plain.summary["rms_position_error_m"]
    print(f"RMS compensated {rms[0]:.3f} m, not {rms[1]:.3f} m")
    assert rms[0] < 0.5 * rms[1]


@pytest.mark.timeout(240)
def test_duplicated_and_overtaken_frames_are_dropped_and_counted(plant_link):
    plant, record = circle(plant_link, {"duplicate": 0.05, "reorder": 0.05, "delay_ms": 10.0})
    s = record.summary
    assert s["outcome"] == "completed"
    assert s["rms_position_error_m"] < 0.3
    # each duplicated or overtaken frame that reached the companion is one stale frame
    assert s["link"]["stale_frames"] > 0
    assert s["ekf"]["late"] > 0  # the other streams' overtaken samples
    t_s = steps_of(record)["t_s"]
    assert np.all(np.diff(t_s) > 0)  # none of them was stepped
    assert plant.stats.get("lockstep_ack_timeouts", 0) == 0


OUTAGE_AT_S = 20.0  # in the fly phase (the climb ends at about 11 s)
OUTAGE_S = 2.0


@pytest.mark.timeout(240)
def test_a_two_second_outage_hands_the_vehicle_to_the_failsafe_for_good(plant_link):
    plant, cfg = plant_link(
        overrides={
            "impairment": {"outage_start_s": OUTAGE_AT_S, "outage_s": OUTAGE_S},
            **PATIENT_LOCKSTEP,
        },
        trajectory__name="circle",
        trajectory__radius_m=2.0,
        trajectory__period_s=PERIOD_S,
        trajectory__laps=2.0,
    )
    modes: list[tuple[float, str]] = []

    def watch() -> None:
        if not modes or modes[-1][1] != plant.mode_name:
            modes.append((plant.sim.time_s, plant.mode_name))

    plant.control.step_hooks.append(watch)
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    s = record.summary
    assert s["outcome"] == "taken_over"
    # PX4: offboard lost for COM_OF_LOSS_T without RC -> NAV_RCL_ACT Return; never OFFBOARD
    # again (the companion sent no setpoint that would have given it back)
    names = [m for _, m in modes]
    assert names[-1] == "RTL" and names.count("OFFBOARD") == 1
    t_rtl = next(t for t, m in modes if m == "RTL")
    assert OUTAGE_AT_S + 0.95 <= t_rtl < OUTAGE_AT_S + 1.2  # the last setpoint + 1 s
    events = [e for _, e in record.result.events]
    assert any(e.startswith("autopilot left OFFBOARD (now RTL)") for e in events)
    setpoints = companion_messages(record.run_dir / "companion.tlog", "SET_ATTITUDE_TARGET")
    assert setpoints and max(m.time_boot_ms for m in setpoints) < OUTAGE_AT_S * 1000
    modes_asked = [
        m
        for m in companion_messages(record.run_dir / "companion.tlog", "COMMAND_LONG")
        if m.command == mavlink2.MAV_CMD_DO_SET_MODE
    ]
    assert all(m.param2 != 6 for m in modes_asked[1:])  # OFFBOARD (main mode 6) asked once
    # the estimate over the gap: started again, the gap reported
    assert s["ekf"]["gap_resets"] == 1
    assert s["ekf"]["longest_gap_s"] == pytest.approx(OUTAGE_S, abs=0.05)
    assert s["link"]["gaps_over_setpoint_timeout"] == 1
    assert plant.armed and plant.mode_name == "RTL"  # the failsafe flies it home


@pytest.mark.timeout(300)
def test_ardupilot_keeps_guided_through_an_outage_and_the_flight_goes_on(plant_link):
    # GUID_TIMEOUT (3 s) levels the vehicle but stays in GUIDED; a gap longer than it is
    # held (no setpoint) until a HEARTBEAT says GUIDED, then the companion flies on
    plant, cfg = plant_link(
        overrides={
            "autopilot": {"type": "ardupilot"},
            "ardupilot": {"origin_s": 0.5, "ready_s": 1.0, "guid_timeout": 1.0},
            "impairment": {"outage_start_s": 16.0, "outage_s": 1.5},
            **PATIENT_LOCKSTEP,
        },
        trajectory__name="hover",
        trajectory__duration_s=12.0,
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    s = record.summary
    events = [e for _, e in record.result.events]
    assert s["autopilot"] == "ardupilot"
    assert s["link"]["gaps_over_setpoint_timeout"] == 1, events[-10:]
    assert any("after the gap the autopilot is in GUIDED: flying on" in e for e in events)
    assert "controller restarted from the estimate" in events
    assert s["outcome"] == "completed", events[-10:]
