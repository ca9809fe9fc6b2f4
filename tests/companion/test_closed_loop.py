"""The companion flies the plant in lockstep over real UDP (pymavlink backend).

Errors are the plant's TRUE states against the reference the companion flew.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from dmrac.companion.inner_loop import FlightController
from dmrac.companion.runner import fly
from dmrac.protocols import px4
from dmrac.protocols.mavlink import GCS_COMPID, GCS_SYSID, mavlink2
from tests.support import PATIENT_LOCKSTEP, companion_messages, run_events, truth_of

PERIOD_S = 10.0


@pytest.mark.parametrize("trajectory", ["circle", "figure8"])
def test_baseline_tracks_in_still_air_after_the_first_lap(plant_link, trajectory):
    plant, cfg = plant_link(
        trajectory__name=trajectory,
        trajectory__radius_m=2.0,
        trajectory__period_s=PERIOD_S,
        trajectory__laps=2.0,
        controller__name="baseline",
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant), metrics_skip_s=PERIOD_S)
    s = record.summary
    print(
        f"{trajectory}: RMS {s['rms_position_error_m']:.3f} m, "
        f"max {s['max_position_error_m']:.3f} m, attitude angle to target RMS "
        f"{s['rms_attitude_angle_to_target_rad']:.4f} rad, "
        f"compute p99 {s['compute_ms_p99']:.2f} ms"
    )
    assert s["outcome"] == "completed"
    assert s["error_source"] == "truth"
    assert s["rms_position_error_m"] < 0.15
    assert s["oscillation"]["detections"] == 0  # the limit-cycle guard is quiet
    assert not plant.armed  # landed and disarmed
    for name in ("config.toml", "companion.tlog", "steps.csv", "steps.npz", "summary.json"):
        assert (record.run_dir / name).stat().st_size > 0


@pytest.mark.timeout(240)
def test_position_configuration_trains_on_the_flight_state(plant_link):
    # the adaptive input z is the configured flight state (altitude, NED velocity), not
    # the tracking error x: it is what the record shows, what the network takes and what
    # the trainer's buffer holds
    plant, cfg = plant_link(
        scenario="paper",
        trajectory__name="figure8",
        trajectory__radius_m=1.5,
        trajectory__period_s=6.0,
        trajectory__altitude_m=1.5,
        trajectory__altitude_swing_m=1.5,
        trajectory__altitude_period_s=6.0,
        trajectory__laps=2.0,
        controller__configuration="position",
        controller__name="dmrac",
        controller__position_input=["altitude", "velocity"],
        adaptive__buffer={"min_points": 8},
        adaptive__trainer={"epochs": 5, "round_period_s": 1.0},
    )
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    core = controller.dmrac
    assert core is not None
    record = fly(cfg, scenario="paper", truth=truth_of(plant), controller=controller)
    assert record.summary["outcome"] == "completed"
    assert core.net.n == 4
    steps = np.load(record.run_dir / "steps.npz")
    col = {str(n): steps["data"][:, i] for i, n in enumerate(steps["names"])}
    fly_phase = (col["t_s"] >= record.summary["fly_start_s"]) & (
        col["t_s"] <= record.summary["fly_end_s"]
    )
    z = np.column_stack([col[f"ctl_z{i}"] for i in range(4)])[fly_phase]
    est = np.column_stack([-col["est_p2"], *(col[f"est_v{i}"] for i in range(3))])[fly_phase]
    assert np.array_equal(z, est)
    assert core.rounds.published > 0
    buffered = core.trainer.buffer.states
    assert len(buffered) >= 8
    # every buffered point is a flight state the controller stepped at (labels sit at the
    # midpoint of two steps' z), and they span the climb to 2.5 m and more, far outside
    # the tracking error's range
    stepped = np.column_stack([col[f"ctl_z{i}"] for i in range(4)])
    stepped = stepped[np.isfinite(stepped[:, 0])]
    assert np.all(buffered >= stepped.min(axis=0) - 1e-9)
    assert np.all(buffered <= stepped.max(axis=0) + 1e-9)
    assert buffered[:, 0].max() > 2.5


def test_ground_station_takes_the_mode_away_and_the_companion_lets_go(plant_link):
    plant, cfg = plant_link(
        trajectory__name="hover", trajectory__duration_s=20.0, session__after_takeover_s=4.0
    )
    port = int(cfg.link.url.rsplit(":", 1)[1])
    takeover_at_s = 11.0

    def ground_station():
        gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="common",
        )
        gcs.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        while plant.sim.time_s < takeover_at_s and plant.running:
            time.sleep(0.01)
        hold = px4.FlightMode.HOLD
        gcs.mav.command_long_send(
            1,
            1,
            mavlink2.MAV_CMD_DO_SET_MODE,
            0,
            px4.base_mode(True),
            hold.main,
            hold.sub,
            0,
            0,
            0,
            0,
        )
        gcs.close()

    thread = threading.Thread(target=ground_station, daemon=True)
    thread.start()
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    thread.join(5)
    assert record.summary["outcome"] == "taken_over"
    events = record.result.events
    t_taken = next(t for t, e in events if e.startswith("autopilot left OFFBOARD"))
    assert takeover_at_s <= t_taken < takeover_at_s + 1.5  # seen at the next HEARTBEAT
    assert plant.mode == px4.FlightMode.HOLD
    # no setpoint after the event, and OFFBOARD requested only before it was first reached
    tlog = record.run_dir / "companion.tlog"
    setpoints = companion_messages(tlog, "SET_ATTITUDE_TARGET")
    assert setpoints and max(m.time_boot_ms for m in setpoints) <= t_taken * 1000
    t_offboard = next(t for t, e in events if e.endswith("-> CLIMB"))
    commands = companion_messages(tlog, "COMMAND_LONG")
    mode_requests = [m for m in commands if m.command == mavlink2.MAV_CMD_DO_SET_MODE]
    assert mode_requests and len(mode_requests) <= int(t_offboard - 1.0) + 1
    # the plant holds where it was taken over
    truth = plant.truth()
    after = truth[truth[:, 0] >= t_taken]
    drift = np.linalg.norm(after[:, 1:4] - after[0, 1:4], axis=1)
    assert after[-1, 0] >= t_taken + 3.0 and drift.max() < 0.5


def _failsafe_time(tlog_path) -> float:
    """Plant time the failsafe STATUSTEXT was sent: the frame it followed on the wire (the
    plant sends every message at its current time, frames last within an instant)."""
    log = mavutil.mavlink_connection(str(tlog_path), dialect="common")
    frame_ms = 0
    while (msg := log.recv_match(type=["ATTITUDE_QUATERNION", "STATUSTEXT"])) is not None:
        if msg.get_type() == "ATTITUDE_QUATERNION":
            frame_ms = msg.time_boot_ms
        elif "Failsafe activated" in msg.text:
            return frame_ms / 1000
    raise AssertionError("no failsafe STATUSTEXT in the companion's tlog")


class _DiesMidFlight(FlightController):
    """Fault injection: the control law raises once the flight has run ``after_s``."""

    def __init__(self, cfg, after_s):
        super().__init__(cfg, cfg.vehicle.hover_thrust)
        self.after_s = after_s

    def step(self, nav, ref, dt_s):
        if nav.t_s >= self.after_s:
            raise RuntimeError("injected controller fault")
        return super().step(nav, ref, dt_s)


def test_watchdog_stops_the_stream_and_the_plant_failsafe_fires(plant_link):
    # a GCS-type heartbeat: PX4 sends its STATUSTEXT (here the failsafe's) only to such links
    plant, cfg = plant_link(
        trajectory__name="hover",
        trajectory__duration_s=20.0,
        session__after_takeover_s=3.0,
        link__gcs_heartbeat=True,
    )
    loss_t = plant.config.px4.com_of_loss_t
    record = fly(cfg, controller=_DiesMidFlight(cfg, after_s=10.0))
    assert record.summary["outcome"] == "fault"
    events = record.result.events
    t_fault = next(t for t, e in events if e.startswith("control step failed"))
    setpoints = companion_messages(record.run_dir / "companion.tlog", "SET_ATTITUDE_TARGET")
    t_last = max(m.time_boot_ms for m in setpoints) / 1000
    assert t_last < t_fault
    assert any("Failsafe activated" in e for _, e in events)
    t_failsafe = _failsafe_time(record.run_dir / "companion.tlog")
    period = 1.0 / plant.config.telemetry.attitude_quaternion
    print(f"last setpoint {t_last:.2f} s, failsafe {t_failsafe:.2f} s, COM_OF_LOSS_T {loss_t}")
    assert loss_t < t_failsafe - t_last <= loss_t + period + 1e-6
    assert plant.mode != px4.FlightMode.OFFBOARD


@pytest.mark.parametrize(
    ("configuration", "transport"), [("attitude", "udp"), ("position", "udp"), ("attitude", "tcp")]
)
def test_baseline_flies_the_ardupilot_personality(plant_link, configuration, transport):
    """The ArduPilot profile on the plant's ArduCopter: streams asked for, GUIDED before
    arming, the autopilot's take-off, the climb-rate thrust meaning, its LAND mode. Over
    TCP too, as to ArduPilot SITL's SERIAL0 (``tcpout://`` once reached pymavlink as
    ``tcpout:``, which it does not know: the flight never started)."""
    plant, cfg = plant_link(
        autopilot="ardupilot",
        transport=transport,
        trajectory__name="circle",
        trajectory__radius_m=2.0,
        trajectory__period_s=PERIOD_S,
        trajectory__laps=2.0,
        controller__name="baseline",
        controller__configuration=configuration,
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant), metrics_skip_s=PERIOD_S)
    s = record.summary
    print(f"ardupilot {configuration}: RMS {s['rms_position_error_m']:.3f} m")
    assert s["outcome"] == "completed", record.result.events[-6:]
    assert s["autopilot"] == "ardupilot" and s["thrust_field"] == "climb_rate"
    assert s["rms_position_error_m"] < 0.2
    events = [e for _, e in record.result.events]
    assert (
        "phase ARM -> TAKEOFF" in events and "the autopilot's LAND mode lands the vehicle" in events
    )
    assert plant.stats.get("tcp_connections", 0) == (1 if transport == "tcp" else 0)
    assert not plant.armed


@pytest.mark.slow
@pytest.mark.parametrize("transport", ["udp", "tcp"])  # tcp: as to ArduPilot SITL's SERIAL0
def test_mavsdk_flies_the_ardupilot_personality_in_real_time(plant_link, transport):
    plant, cfg = plant_link(
        autopilot="ardupilot",
        transport=transport,
        clock="realtime",
        overrides={"ardupilot": {"origin_s": 0.5, "ready_s": 1.0}},  # booted a while ago
        link__backend="mavsdk",
        trajectory__name="hover",
        trajectory__duration_s=5.0,
        controller__name="baseline",
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    s = record.summary
    assert s["outcome"] == "completed", record.result.events[-6:]
    assert s["autopilot"] == "ardupilot" and s["rms_position_error_m"] < 0.3
    assert plant.stats.get("tcp_connections", 0) == (1 if transport == "tcp" else 0)
    assert not plant.armed


def test_a_vehicle_the_wind_blows_off_its_circle_has_diverged_and_lands(plant_link):
    # 40 m/s of wind is more than the tilt limit can hold: the estimate (and the truth) run
    # away from the reference, and the flight must not end "completed" with a huge RMS
    plant, cfg = plant_link(
        overrides={"wind": {"mean_speed_m_s": 40.0}},
        trajectory__name="circle",
        trajectory__laps=2.0,
        controller__name="baseline",
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    s = record.summary
    assert s["outcome"] == "diverged", s["outcome"]
    events = [e for _, e in record.result.events]
    assert any(e.startswith("diverged: position error over 5 m") for e in events), events[-5:]
    assert "requested LAND" in events


def test_ardupilot_climb_rate_meaning_follows_a_climb_without_overshoot(plant_link):
    """Under the climb-rate meaning ArduCopter changes the climb rate it follows at no more
    than WPNAV_ACCEL_Z: a height correction proportional to the error alone overshot a 1 m
    climb and descent (0.76 m here; on real ArduCopter 0.9 m on the default waypoints); the
    square-root correction asks no faster a change than that."""
    plant, cfg = plant_link(
        autopilot="ardupilot",
        trajectory__name="waypoints",
        trajectory__waypoints_ned_m=((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 0.0, 0.0)),
        trajectory__speed_m_s=0.4,  # peak 0.94 m/s^2: within WPNAV_ACCEL_Z
        controller__name="baseline",
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    s = record.summary
    rms, worst = s["rms_position_error_m"], s["max_position_error_m"]
    print(f"climb and descent: RMS {rms:.3f} m, max {worst:.3f} m")
    assert s["outcome"] == "completed" and s["thrust_field"] == "climb_rate"
    assert worst < 0.25


def _true_hover_thrust(mass_scale: float) -> float:
    """The plant's hover thrust for its NOMINAL vehicle ``mass_scale`` times as heavy."""
    from dmrac.plant_sitl.model.params import VehicleConfig

    nominal = VehicleConfig()
    return nominal.hover_thrust(mass_kg=mass_scale * nominal.mass_kg)


def _hover_flight(plant_link, mass_scale: float, hover_thrust_source: str):
    """Baseline hovering 15 s on the plant (``calm``) with TRUE mass ``mass_scale`` x."""
    plant, cfg = plant_link(
        overrides={"true": {"mass_scale": mass_scale}},
        trajectory__name="hover",
        trajectory__duration_s=15.0,
        controller__name="baseline",
        vehicle__hover_thrust_source=hover_thrust_source,
    )
    try:
        return fly(cfg, scenario="calm", truth=truth_of(plant), metrics_skip_s=5.0)
    finally:
        plant.stop()


@pytest.mark.timeout(240)
def test_a_heavier_vehicle_than_its_hover_thrust_parameter_says_has_it_estimated(plant_link):
    """TRUE mass 1.3x while the plant's MPC_THR_HOVER is the nominal vehicle's: baseline
    with ``hover_thrust_source = "autopilot"`` flies the parameter and hangs low; with
    ``estimate`` it learns in flight the collective that holds the vehicle, and the height
    offset goes."""
    true_hover = _true_hover_thrust(1.3)
    flights = {s: _hover_flight(plant_link, 1.3, s) for s in ("autopilot", "estimate")}
    parameter, estimated = (flights[s].summary for s in ("autopilot", "estimate"))
    print(
        f"true hover thrust {true_hover:.4f}; RMS {parameter['rms_position_error_m']:.3f} m "
        f"flying {parameter['hover_thrust_flown']:.4f}, {estimated['rms_position_error_m']:.3f} "
        f"m flying {estimated['hover_thrust_flown']:.4f}"
    )
    assert parameter["outcome"] == estimated["outcome"] == "completed"
    assert parameter["hover_thrust"] == estimated["hover_thrust"] == pytest.approx(0.3502, 1e-3)
    assert parameter["hover_thrust_flown"] == pytest.approx(0.3502, 1e-3)
    assert estimated["hover_thrust_flown"] == pytest.approx(true_hover, rel=0.03)
    assert parameter["rms_position_error_m"] > 0.3  # the parameter's shortfall / k_p
    assert estimated["rms_position_error_m"] < 0.3 * parameter["rms_position_error_m"]


@pytest.mark.timeout(240)
def test_a_vehicle_too_heavy_to_lift_off_with_its_parameter_ramps_up_and_flies(plant_link):
    """TRUE mass 1.7x: the nominal MPC_THR_HOVER with the vertical command's limit gives less
    than the weight, so flying the parameter the vehicle never leaves the ground (the
    session ends ``not_airborne``, exit non-zero); with ``estimate`` the take-off ramp
    raises the hover thrust until it lifts, and the flown data take it from there. The
    nominal vehicle lifts with its parameter: no ramp."""
    true_hover = _true_hover_thrust(1.7)
    flights = {
        "nominal": _hover_flight(plant_link, 1.0, "estimate"),
        "parameter": _hover_flight(plant_link, 1.7, "autopilot"),
        "estimate": _hover_flight(plant_link, 1.7, "estimate"),
    }

    def events(name: str) -> list[str]:
        return run_events(flights[name].run_dir)

    estimated = flights["estimate"].summary
    print(f"true hover thrust {true_hover:.4f}; flown {estimated['hover_thrust_flown']:.4f}")
    print("\n".join(e for e in events("estimate") if "take-off" in e or "airborne" in e))
    assert flights["nominal"].summary["outcome"] == "completed"
    assert not any(e.startswith(("take-off: ", "airborne at")) for e in events("nominal"))
    assert flights["parameter"].summary["outcome"] == "not_airborne"
    assert estimated["outcome"] == "completed"
    assert any(
        e.startswith("take-off: ") and "hover thrust raised from 0.3502" in e
        for e in events("estimate")
    )
    assert any(e.startswith("airborne at hover thrust ") for e in events("estimate"))
    assert estimated["hover_thrust_flown"] == pytest.approx(true_hover, rel=0.03)
    assert estimated["rms_position_error_m"] < 0.1


@pytest.mark.timeout(400)
def test_slow_motors_rock_the_baseline_off_its_circle_unless_the_guard_cuts_its_limits(plant_link):
    """TRUE motors 0.12 s (spin-up; the NOMINAL's 0.0125 s): the attitude configuration's
    law, designed for the NOMINAL rate loop, rocks with nu_ad = 0. Without the limit-cycle
    guard the baseline flies off its circle (``diverged``); with it (the default) the rocking
    is seen in the climb, the tilt and acceleration limits are halved and the baseline
    completes. DMRAC's adaptive element on the same law (nu_ad RMS 0.10-0.13 rad/s against
    a 0.15-0.41 rad/s rate command) flies it far better. PX4 SIH with SIH_T_TAU=0.15 (3x its
    default) did the same: baseline diverged or 1.6 m, ``dmrac`` 0.19-0.23 m in four
    flights; with 2-3x SIH's inertia the guard took baseline from 0.26-0.88 to 0.22-0.38 m
    (docs/results.md)."""
    # patient: a first step that compiles (numba, a cold CI cache) must not let the plant
    # fly on without the companion; the flight is near its stability margin
    slow = {"true": {"motor_time_constant_s": 0.12}, **PATIENT_LOCKSTEP}
    flights, plants = {}, {}
    for name, controller, guard in (
        ("unguarded", "baseline", 0.0),
        ("baseline", "baseline", None),
        ("dmrac", "dmrac", None),
    ):
        guarded = {} if guard is None else {"outer_loop__oscillation_rate_rms_rad_s": guard}
        plant, cfg = plant_link(
            overrides=slow,
            trajectory__name="circle",
            trajectory__radius_m=2.0,
            trajectory__period_s=PERIOD_S,
            trajectory__laps=2.0,
            controller__name=controller,
            **guarded,
        )
        flights[name] = fly(cfg, scenario="calm", truth=truth_of(plant))
        plants[name] = plant
    for name, record in flights.items():
        s = record.summary
        print(f"{name}: {s['outcome']}, RMS {s['rms_position_error_m']}, {s['oscillation']}")
    assert plants["dmrac"].stats.get("lockstep_ack_timeouts", 0) == 0  # the flight repeats
    assert flights["unguarded"].summary["outcome"] == "diverged"
    assert flights["unguarded"].summary["oscillation"]["detections"] == 0
    rocked = flights["baseline"].summary
    assert rocked["outcome"] == "completed"
    assert rocked["oscillation"]["detections"] >= 1
    assert "tilt limit 35 -> 17.5 deg" in rocked["oscillation"]["events"][0]["what"]
    learned, events = flights["dmrac"].summary, run_events(flights["dmrac"].run_dir)
    assert learned["outcome"] == "completed", events[-5:]
    assert learned["rms_position_error_m"] < 0.15, [e for e in events if "later than" in e]
    assert learned["rms_position_error_m"] < 0.5 * rocked["rms_position_error_m"]
    assert learned["supervisor"]["fallbacks"] == 0


@pytest.mark.timeout(240)
def test_a_vehicle_that_lifts_and_falls_back_in_the_climb_has_diverged_not_stayed_down(
    plant_link,
):
    """TRUE motors 0.15 s slow (PX4 SIH with SIH_T_TAU=0.15 did the same): the companion's
    attitude loop oscillates, the vehicle climbs above 2 m and comes back down. That flight
    happened and failed: ``diverged``, not ``not_airborne``; and the take-off ramp, which is
    for a vehicle short of thrust on the ground, is not started again on the way down."""
    plant, cfg = plant_link(
        overrides={"true": {"motor_time_constant_s": 0.15}},
        trajectory__name="hover",
        trajectory__duration_s=5.0,
        controller__name="baseline",
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    events = run_events(record.run_dir)
    print("\n".join(events[-6:]))
    assert record.summary["outcome"] == "diverged"
    fell = next(e for e in events if e.startswith("diverged: "))
    assert "the vehicle climbed to " in fell and "then came down to" in fell
    lifted = next(i for i, e in enumerate(events) if e.startswith("airborne at hover thrust "))
    assert not any(e.startswith("take-off: ") for e in events[lifted:])
    assert "requested LAND" in events


@pytest.mark.timeout(240)
def test_the_autopilot_controller_flies_its_own_thrust_and_nothing_is_estimated(plant_link):
    """``--controller autopilot`` sends position setpoints: no collective, so no hover-thrust
    estimate, whatever ``hover_thrust_source`` says."""

    plant, cfg = plant_link(
        trajectory__name="hover",
        trajectory__duration_s=5.0,
        controller__name="autopilot",
        controller__configuration="position",
    )
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    s = record.summary
    assert s["outcome"] == "completed"
    assert s["hover_thrust_flown"] == s["hover_thrust"]
    events = run_events(record.run_dir)
    assert "hover thrust not estimated: the autopilot flies its own thrust" in events
