"""The session's state machine, phase by phase, against a scripted autopilot (fake_link.py):
each phase's exit, its timeout (a SessionError naming the step and what was missing) and
its refusal paths, and the outcomes of flights that did not happen. The closed-loop tests
against the plant over real UDP are in test_closed_loop.py and the conformance suite."""

from __future__ import annotations

import pytest

from dmrac.companion.config import CompanionConfig
from dmrac.companion.inner_loop import FlightController
from dmrac.companion.phases import Phase
from dmrac.companion.profiles import (
    ARDUPILOT,
    Mode,
    ProfileError,
    VehicleIdentity,
    sqrt_correction,
)
from dmrac.companion.session import Session, SessionError
from dmrac.companion.trajectories import from_config
from dmrac.protocols.mavlink import mavlink2
from tests.companion.fake_link import HOVER_THRUST, FakeLink, Script

#: short limits, so that a timeout is reached within a few simulated seconds
LIMITS = {
    "session__health_timeout_s": 2.0,
    "session__arm_timeout_s": 1.0,
    "session__offboard_timeout_s": 1.0,
    "session__land_timeout_s": 10.0,
    "session__disarm_timeout_s": 1.0,
    "session__takeoff_timeout_s": 2.0,
    "session__after_takeover_s": 0.5,
    "session__telemetry_timeout_s": 0.2,
}


def _session(script: Script | None = None, profile=None, **values) -> tuple[Session, FakeLink]:
    flight = {
        "trajectory__name": "hover",
        "trajectory__duration_s": 2.0,
        "trajectory__altitude_m": 1.0,
        "controller__name": "baseline",
    }
    cfg = CompanionConfig().with_values(**{**flight, **LIMITS, **values})
    link = FakeLink(script, **({} if profile is None else {"profile": profile}))
    controller = FlightController(cfg, HOVER_THRUST)
    return Session(cfg, link, controller, from_config(cfg.trajectory)), link


def _phases(session: Session) -> list[str]:
    return [e.split(" -> ")[1] for _, e in session.result.events if e.startswith("phase ")]


def test_a_flight_goes_through_every_phase_and_completes():
    session, link = _session()
    result = session.run()
    assert result.outcome == "completed"
    assert _phases(session) == [
        "STREAM",
        "ARM",
        "OFFBOARD",
        "CLIMB",
        "FLY",
        "LAND",
        "DISARM",
        "DONE",
    ]
    assert session.hover_thrust == HOVER_THRUST  # the autopilot's, not the config's
    assert not link.armed


def test_an_unknown_autopilot_is_refused_before_anything_is_armed():
    script = Script(vehicle=VehicleIdentity(mavlink2.MAV_AUTOPILOT_GENERIC, 2))
    session, link = _session(script)
    with pytest.raises(ProfileError, match="no profile for autopilot MAV_AUTOPILOT_GENERIC"):
        session.run()
    assert session.result.outcome == "refused"
    assert not any(what in ("arm", "mode") for what, _ in link.sent)


def test_a_fixed_wing_under_a_known_autopilot_is_refused_too():
    script = Script(
        vehicle=VehicleIdentity(mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_TYPE_FIXED_WING)
    )
    session, link = _session(script)
    with pytest.raises(ProfileError, match="MAV_TYPE_FIXED_WING"):
        session.run()
    assert link.sent == []


@pytest.mark.parametrize(
    ("script", "message"),
    [
        (Script(position=False), "no valid local position"),
        (Script(prearm_ok=False), "the autopilot's arming checks did not pass"),
        (Script(home=False), "no home position"),
    ],
    ids=["no position", "arming checks", "no home"],
)
def test_health_times_out_naming_what_is_missing(script, message):
    session, link = _session(script)
    with pytest.raises(SessionError, match=f"session step 'health': {message}.* within 2 s"):
        session.run()
    assert ("arm", True) not in link.sent


def test_arm_refused_times_out_with_the_ack_result():
    session, _ = _session(Script(arms=False))
    with pytest.raises(SessionError, match=r"'arm': no armed HEARTBEAT \(COMMAND_ACK result 1\)"):
        session.run()


def test_offboard_refused_times_out_with_the_ack_result():
    session, link = _session(Script(enters_offboard=False))
    with pytest.raises(SessionError, match=r"'offboard': no OFFBOARD HEARTBEAT \(COMMAND_ACK"):
        session.run()
    assert ("arm", True) in link.sent


def test_a_vehicle_that_does_not_lift_is_not_airborne_and_is_landed():
    session, link = _session(Script(lifts=False))
    result = session.run()
    assert result.outcome == "not_airborne"
    assert result.fly_start_s is None  # the fly phase never began
    assert ("stop_stream", None) in link.sent and ("mode", Mode.LAND) in link.sent


def test_a_disarm_in_the_air_ends_the_flight_as_disarmed():
    session, link = _session(Script(at_s={5.0: "disarm"}))
    result = session.run()
    assert result.outcome == "disarmed"
    assert any("disarmed in the air" in e for _, e in result.events)


def test_the_mode_taken_away_ends_the_flight_as_taken_over_and_is_never_asked_again():
    session, link = _session(Script(at_s={5.0: "takeover"}))
    result = session.run()
    assert result.outcome == "taken_over"
    offboard_requests = [
        t for t, (what, mode) in enumerate(link.sent) if (what, mode) == ("mode", Mode.OFFBOARD)
    ]
    takeover_index = next(i for i, (what, _) in enumerate(link.sent) if what == "stop_stream")
    assert all(i < takeover_index for i in offboard_requests)


def test_a_vehicle_on_the_ground_during_the_fly_phase_has_landed():
    session, _ = _session(Script(at_s={6.2: "land"}), trajectory__duration_s=10.0)
    result = session.run()
    assert result.outcome == "landed"
    assert result.fly_start_s is not None


def test_a_vehicle_blown_away_from_its_reference_has_diverged_and_is_landed_by_the_autopilot():
    session, link = _session(Script(at_s={6.2: "blown_away"}), trajectory__duration_s=10.0)
    result = session.run()
    assert result.outcome == "diverged"
    assert result.fly_start_s is not None and result.fly_end_s is None
    assert ("mode", Mode.LAND) in link.sent
    diverged = [e for _, e in result.events if e.startswith("diverged: ")]
    assert diverged and "over 5 m for 1 s" in diverged[0]


def test_an_error_under_the_bound_is_flown_on():
    session, _ = _session(
        Script(at_s={6.2: "blown_away"}),
        trajectory__duration_s=10.0,
        session__max_position_error_m=20.0,
    )
    assert session.run().outcome == "completed"


def test_land_times_out_when_no_touchdown_comes():
    session, _ = _session(Script(ground_contact=False))
    with pytest.raises(SessionError, match="'land': no touchdown.* within 10 s"):
        session.run()


def test_touchdown_waits_for_the_autopilots_land_detector_before_disarming():
    # PX4's detector takes seconds after the estimate looks at rest, and refuses DISARM
    # until then: disarming on rest alone ran out of the 1 s disarm timeout
    session, link = _session(Script(land_detect_s=3.0))
    assert session.run().outcome == "completed"
    assert ("arm", False) in link.sent and not link.armed
    assert link.refused_disarms == 0


def test_without_a_land_detector_rest_on_the_ground_is_touchdown():
    session, link = _session(Script(land_detect_s=None))
    assert session.run().outcome == "completed"
    assert not link.armed


def test_disarm_refused_times_out_with_the_ack_result():
    session, _ = _session(Script(disarms=False))
    with pytest.raises(
        SessionError, match=r"'disarm': no disarmed HEARTBEAT \(COMMAND_ACK result 1\)"
    ):
        session.run()


def test_telemetry_silence_is_an_error_naming_the_phase():
    session, _ = _session(Script(at_s={5.0: "silence"}))
    with pytest.raises(SessionError, match="no ATTITUDE_QUATERNION telemetry frame for 0.2 s"):
        session.run()
    assert session.phase in (Phase.CLIMB, Phase.FLY)


def test_ardupilot_enters_guided_before_arming_and_takes_off_by_itself():
    script = Script(vehicle=VehicleIdentity(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 2))
    session, link = _session(script, profile=ARDUPILOT)
    result = session.run()
    assert result.outcome == "completed"
    assert _phases(session) == [
        "STREAM", "OFFBOARD", "ARM", "TAKEOFF", "CLIMB", "FLY", "LAND", "DISARM", "DONE"
    ]  # fmt: skip
    assert any(what == "takeoff" for what, _ in link.sent)
    assert ("mode", Mode.LAND) in link.sent  # ArduCopter's LAND mode lands it
    assert session.thrust.meaning == "climb_rate"  # GUID_OPTIONS 0: the default meaning
    assert session.thrust.accel_z_m_s2 == 1.0  # WPNAV_ACCEL_Z 100 cm/s^2


@pytest.mark.parametrize("gain_1_s, accel_m_s2", [(1.0, 1.0), (2.0, 1.0), (1.0, 2.5)])
def test_sqrt_correction_is_linear_near_the_target_and_stoppable_beyond(gain_1_s, accel_m_s2):
    joint_m = accel_m_s2 / gain_1_s**2
    assert sqrt_correction(0.5 * joint_m, gain_1_s, accel_m_s2) == pytest.approx(
        0.5 * joint_m * gain_1_s
    )
    for error_m in (joint_m * 1.000001, 2.0 * joint_m, 10.0):
        rate = sqrt_correction(error_m, gain_1_s, accel_m_s2)
        assert rate == -sqrt_correction(-error_m, gain_1_s, accel_m_s2)
        assert 0.0 < rate <= gain_1_s * error_m  # never more than the linear law asks
        # braking from this rate at accel_m_s2 stops within the error (with the joint's half)
        assert rate**2 / (2.0 * accel_m_s2) == pytest.approx(error_m - 0.5 * joint_m)
    assert sqrt_correction(joint_m * 1.000001, gain_1_s, accel_m_s2) == pytest.approx(
        gain_1_s * joint_m, rel=1e-5
    )  # continuous at the joint


def test_ardupilot_take_off_that_never_climbs_is_not_airborne():
    script = Script(
        vehicle=VehicleIdentity(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 2), takes_off=False
    )
    session, _ = _session(script, profile=ARDUPILOT)
    result = session.run()
    assert result.outcome == "not_airborne"
    assert any("no take-off" in e for _, e in result.events)


def test_consent_sets_guid_options_for_the_flight_and_restores_it():
    script = Script(vehicle=VehicleIdentity(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 2))
    session, link = _session(script, profile=ARDUPILOT, autopilot__guided_thrust="thrust")
    result = session.run()
    assert result.outcome == "completed"
    params = [value for what, value in link.sent if what == "param"]
    assert params[0] == ("GUID_OPTIONS", 8.0)  # bit 3 set for the flight
    assert params[-1] == ("GUID_OPTIONS", 0.0)  # and the old value back
    assert session.thrust.meaning == "boosted"
