"""The PX4 personality over pymavlink: heartbeat, readiness, modes and their double ack, arming,
the offboard rules and failsafe (Return without manual control), TAKEOFF / HOLD / LAND / RTL,
STATUSTEXT routing, the local frame's offset, commands, parameters and streams.

Every test runs the plant in lockstep on 127.0.0.1 (a free port): time only advances when
the client acks a frame, so the timings below are exact simulated times. The facts are PX4
main's (Commander.cpp, failsafe/, mavlink_receiver.cpp, navigator/rtl_direct.cpp).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from dmrac.plant_sitl.model import TRUTH_COLUMNS
from dmrac.protocols import setpoints
from dmrac.protocols.mavlink import mavlink2
from dmrac.protocols.px4 import FlightMode, decode_custom_mode, encode_custom_mode, is_armed
from tests.support import Client

NAN = math.nan
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink2.MAV_CMD_NAV_TAKEOFF
LAND = mavlink2.MAV_CMD_NAV_LAND
RTL = mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH
PREARM = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
X, Y, Z = (TRUTH_COLUMNS.index(c) for c in ("x_m", "y_m", "z_m"))
NO_OFFSET = {"autopilot": {"local_z_offset_max_m": 0.0}}

pytestmark = pytest.mark.timeout(180)


def position_sp(client, frame, pos=(NAN,) * 3, vel=(NAN,) * 3, yaw=NAN, frame_id=1):
    sp = setpoints.PositionSetpoint(
        frame.time_boot_ms, frame_id, tuple(pos), tuple(vel), yaw_rad=yaw
    )
    return setpoints.encode_position(client.mav, sp, 1, 1)


def attitude_sp(client, frame, thrust, q=None, rates=(NAN,) * 3):
    sp = setpoints.AttitudeSetpoint(frame.time_boot_ms, thrust, q, tuple(rates))
    return setpoints.encode_attitude(client.mav, sp, 1, 1)


def prearm_ok(client) -> bool:
    status = client.by_type["SYS_STATUS"]
    return bool(status) and bool(status[-1].onboard_control_sensors_health & PREARM)


def wait_ready(client, timeout_s: float = 10.0) -> None:
    """Ack frames until SYS_STATUS reports the arming checks passing."""
    start = client.next_frame().time_boot_ms
    while not prearm_ok(client):
        frame = client.run_frames(1)
        assert frame.time_boot_ms - start < timeout_s * 1000, "arming checks never passed"


def take_off(client, plant, settle_s: float = 6.0) -> None:
    wait_ready(client)
    assert client.command(ARM, 1).result == ACCEPTED
    assert client.command(TAKEOFF, *[NAN] * 7).result == ACCEPTED
    client.run_for(settle_s)
    assert plant.mode is FlightMode.HOLD


def enter_offboard(client, on_frame) -> None:
    """One setpoint, then OFFBOARD at once (PX4 needs no minimum stream)."""
    client.run_frames(1, on_frame)
    assert client.set_mode(FlightMode.OFFBOARD).result == ACCEPTED


def heartbeats_in(client, seconds: float, on_frame=None):
    """Plant heartbeats received while acking ``seconds`` of frames."""
    n0 = len(client.by_type["HEARTBEAT"])
    client.run_for(seconds, on_frame)
    return [m for m in client.by_type["HEARTBEAT"][n0:] if m.get_srcComponent() == 1]


def true_z(plant, local_z: float) -> float:
    """Where a local-frame z lies in the true frame (the estimator's origin offset)."""
    return local_z - plant.local_z_offset_m


# -- heartbeat, readiness --------------------------------------------------------------------


def test_heartbeat_at_1hz_from_a_px4_quadrotor_standby_once_checks_pass(plant, client):
    c = client(plant())
    beats = heartbeats_in(c, 10.0)
    assert len(beats) in (10, 11)  # 1 Hz of simulated time
    for hb in beats:
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.type == mavlink2.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
        assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & mavlink2.MAV_MODE_FLAG_AUTO_ENABLED  # Hold is an auto mode
        assert not is_armed(hb.base_mode)
        assert decode_custom_mode(hb.custom_mode) is FlightMode.HOLD
    assert beats[0].system_status == mavlink2.MAV_STATE_UNINIT  # t = 0: checks not passed
    assert beats[-1].system_status == mavlink2.MAV_STATE_STANDBY


def test_readiness_home_then_arming_checks_then_arming(plant, client):
    """PX4 SIH: home 2.5-3 s after start, ready to arm 4.5-7 s; arming before is refused."""
    p = plant()
    c = client(p)
    assert c.command(ARM, 1).result == REJECTED
    c.run_for(0.1)
    assert "Arming denied: Resolve system health failures first\t" in c.texts()
    c.run_for(2.0)
    assert not c.by_type["HOME_POSITION"] and not prearm_ok(c)
    c.run_for(2.0)  # t = 4.1 s: home set at 2.5 s, streamed at 0.5 Hz
    assert c.by_type["HOME_POSITION"] and c.by_type["GPS_GLOBAL_ORIGIN"] and not prearm_ok(c)
    c.run_for(1.2)  # t > 5 s: the arming checks pass
    assert prearm_ok(c)
    assert c.command(ARM, 1).result == ACCEPTED and p.armed
    c.run_for(0.1)
    assert "Armed by external command\t" in c.texts()
    (hb, *_) = heartbeats_in(c, 1.0)
    assert is_armed(hb.base_mode) and hb.system_status == mavlink2.MAV_STATE_ACTIVE


# -- modes and their acks ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "mode",
    [
        FlightMode.POSCTL,
        FlightMode.HOLD,
        FlightMode.TAKEOFF,
        FlightMode.LAND,
        FlightMode.RTL,
        FlightMode.OFFBOARD,
        FlightMode.MISSION,
    ],
)
def test_every_mode_is_accepted_while_disarmed_and_acked_twice(plant, client, mode):
    """UserModeIntention::change always allows a mode while disarmed (arming then checks)."""
    c = client(plant())
    flag = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    c.send(c.mav.command_long_encode(1, 1, SET_MODE, 0, flag, mode.main, mode.sub, 0, 0, 0, 0))
    c.run_for(0.2)
    acks = c.acks(SET_MODE)
    assert [(a.result, a.progress) for a in acks] == [(ACCEPTED, 0), (ACCEPTED, 0)]
    (hb, *_) = heartbeats_in(c, 1.0)
    assert hb.custom_mode == encode_custom_mode(mode)
    assert decode_custom_mode(hb.custom_mode) is mode


def test_an_unsupported_mode_is_accepted_by_the_receiver_and_rejected_by_the_commander(
    plant, client
):
    c = client(plant())
    flag = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    c.send(c.mav.command_long_encode(1, 1, SET_MODE, 0, flag, 42, 0, 0, 0, 0, 0))
    c.run_for(0.2)
    assert [a.result for a in c.acks(SET_MODE)] == [ACCEPTED, REJECTED]
    assert "Unsupported main mode\t" in c.texts()
    c.send(c.mav.set_mode_encode(1, flag, encode_custom_mode(FlightMode.LAND)))  # SET_MODE
    c.run_for(0.2)
    assert [a.result for a in c.acks(SET_MODE)] == [ACCEPTED, REJECTED, ACCEPTED]  # one ack
    assert c.heartbeat is not None and decode_custom_mode(c.heartbeat.custom_mode) in (
        FlightMode.HOLD,
        FlightMode.LAND,
    )


@pytest.mark.slow
def test_modes_that_need_manual_control_are_refused_while_armed_and_prevent_arming(plant, client):
    p = plant()
    c = client(p)
    wait_ready(c)
    assert c.set_mode(FlightMode.POSCTL).result == ACCEPTED  # disarmed: accepted
    assert c.command(ARM, 1).result == REJECTED  # no manual control: cannot arm in Position
    assert c.set_mode(FlightMode.HOLD).result == ACCEPTED
    assert c.command(ARM, 1).result == ACCEPTED
    assert c.set_mode(FlightMode.POSCTL).result == REJECTED  # armed: it cannot run
    c.run_for(0.1)
    assert "Switching to Position is currently not available\t" in c.texts()
    assert p.mode is FlightMode.HOLD
    # a joystick over MAVLink (COM_RC_IN_MODE 1) is manual control
    c.run_for(0.5, lambda f: c.mav.manual_control_encode(1, 0, 0, 500, 0, 0))
    assert c.set_mode(FlightMode.POSCTL).result == ACCEPTED
    assert p.mode is FlightMode.POSCTL


def test_land_and_rtl_prevent_arming_and_force_does_not_skip_the_checks(plant, client):
    p = plant()
    c = client(p)
    wait_ready(c)
    for mode in (FlightMode.LAND, FlightMode.RTL):
        assert c.set_mode(mode).result == ACCEPTED
        assert c.command(ARM, 1).result == REJECTED and not p.armed
        assert c.command(ARM, 1, 21196).result == REJECTED and not p.armed  # PX4 main
    assert c.set_mode(FlightMode.HOLD).result == ACCEPTED
    assert c.command(ARM, 1).result == ACCEPTED and p.armed
    assert c.command(ARM, 0).result == ACCEPTED and not p.armed


def test_disarm_in_air_is_refused_unless_forced(plant, client):
    p = plant()
    c = client(p)
    take_off(c, p)
    assert c.command(ARM, 0).result == REJECTED and p.armed
    c.run_for(0.1)
    assert "Disarming denied: not landed\t" in c.texts()
    assert c.command(ARM, 0, 21196).result == ACCEPTED and not p.armed


def test_an_unsupported_arm_action_gets_no_ack(plant, client):
    c = client(plant())
    assert c.command(ARM, 2, timeout=0.5) is None
    c.run_for(0.1)
    assert "Unsupported ARM_DISARM param: 2.000\t" in c.texts()


def test_auto_disarm_without_takeoff_after_com_disarm_prflt(plant, client):
    p = plant(overrides={"px4": {"com_disarm_prflt": 3.0}})
    c = client(p)
    wait_ready(c)
    assert c.command(ARM, 1).result == ACCEPTED
    c.run_for(2.9)
    assert p.armed
    c.run_for(0.2)
    assert not p.armed
    assert "Disarmed by auto preflight disarming\t" in c.texts()


# -- offboard ----------------------------------------------------------------------------------


def test_one_fresh_setpoint_is_enough_for_offboard_a_stale_one_is_not(plant, client):
    p = plant()
    c = client(p)
    take_off(c, p)

    def hover(frame):
        return position_sp(c, frame, pos=(0.0, 0.0, -2.5))

    assert c.set_mode(FlightMode.OFFBOARD).result == REJECTED  # no setpoint at all
    c.run_frames(1, hover)  # one setpoint ...
    c.run_for(1.1)  # ... older than COM_OF_LOSS_T (1 s)
    assert c.set_mode(FlightMode.OFFBOARD).result == REJECTED
    c.run_for(0.1)
    assert "Switching to Offboard is currently not available\t" in c.texts()
    c.run_frames(1, hover)  # fresh again: accepted at once
    assert c.set_mode(FlightMode.OFFBOARD).result == ACCEPTED
    c.run_for(0.5, hover)
    assert p.mode is FlightMode.OFFBOARD
    (hb, *_) = heartbeats_in(c, 1.0, hover)
    assert decode_custom_mode(hb.custom_mode) is FlightMode.OFFBOARD


def test_offboard_is_accepted_disarmed_without_a_stream_and_arming_is_then_refused(plant, client):
    p = plant()
    c = client(p)
    wait_ready(c)
    assert c.set_mode(FlightMode.OFFBOARD).result == ACCEPTED
    assert c.command(ARM, 1).result == REJECTED and not p.armed
    c.run_for(0.3)
    assert "Arming denied: Resolve system health failures first\t" in c.texts()
    assert not prearm_ok(c)  # the pre-arm bit follows the mode's requirements

    def ground(frame):
        return position_sp(c, frame, pos=(0.0, 0.0, 0.0))

    c.run_for(0.3, ground)
    assert c.command(ARM, 1).result == ACCEPTED and p.armed
    assert p.mode is FlightMode.OFFBOARD


@pytest.mark.parametrize(
    ("action", "rcl_action", "failsafe"),
    [
        (0, 2, FlightMode.RTL),  # Position wants manual control: none, so NAV_RCL_ACT Return
        (0, 1, FlightMode.HOLD),  # ... NAV_RCL_ACT Hold
        (0, 3, FlightMode.LAND),  # ... NAV_RCL_ACT Land
        (3, 2, FlightMode.RTL),
        (4, 2, FlightMode.LAND),
        (5, 2, FlightMode.HOLD),
    ],
)
def test_offboard_loss_failsafe_after_com_of_loss_t_and_not_before(
    plant, client, action, rcl_action, failsafe
):
    px4 = {"com_obl_rc_act": action, "nav_rcl_act": rcl_action, "com_of_loss_t": 1.0}
    p = plant(overrides={"px4": px4})
    c = client(p)
    take_off(c, p)

    def hold_here(frame):
        return position_sp(c, frame, pos=(0.0, 0.0, -2.5))

    enter_offboard(c, hold_here)
    last = c.run_for(1.0, hold_here)
    c.ack(last, hold_here(last))  # the last setpoint, at t_last
    t_last_ms = last.time_boot_ms
    n_beats = len(c.by_type["HEARTBEAT"])
    while True:  # ticks only: no setpoint from now on
        frame = c.next_frame()
        if frame.time_boot_ms - t_last_ms > 960:
            break
        assert p.mode is FlightMode.OFFBOARD, f"failsafe early, {frame.time_boot_ms - t_last_ms} ms"
        c.ack(frame)
    early = c.by_type["HEARTBEAT"][n_beats:]
    assert all(decode_custom_mode(hb.custom_mode) is FlightMode.OFFBOARD for hb in early)
    c.run_for(0.1)  # COM_OF_LOSS_T + one 20 ms commander cycle
    assert p.mode is failsafe
    (hb, *_) = heartbeats_in(c, 1.0)
    assert decode_custom_mode(hb.custom_mode) is failsafe
    assert hb.system_status == mavlink2.MAV_STATE_CRITICAL  # in failsafe
    assert p.stats["offboard_loss_failsafes"] == 1
    assert "Failsafe activated\t" in c.texts()


def test_offboard_loss_with_manual_control_falls_back_to_position(plant, client):
    p = plant(overrides={"px4": {"com_obl_rc_act": 0}})
    c = client(p)
    take_off(c, p)
    sticks = c.mav.manual_control_encode(1, 0, 0, 500, 0, 0)
    enter_offboard(c, lambda f: position_sp(c, f, pos=(0.0, 0.0, -2.5)))
    c.run_for(0.5, lambda f: (c.send(sticks), position_sp(c, f, pos=(0.0, 0.0, -2.5)))[1])
    c.run_for(1.2, lambda f: (c.send(sticks), None)[1])
    assert p.mode is FlightMode.POSCTL


def test_fresh_setpoints_take_the_fallback_back_to_offboard(plant, client):
    """PX4's mode fallback clears with its cause: the user's mode is still OFFBOARD."""
    p = plant(overrides={"px4": {"com_obl_rc_act": 5}})
    c = client(p)
    take_off(c, p)

    def hover(frame):
        return position_sp(c, frame, pos=(0.0, 0.0, -2.5))

    enter_offboard(c, hover)
    c.run_for(1.5)
    assert p.mode is FlightMode.HOLD
    c.run_for(0.2, hover)
    assert p.mode is FlightMode.OFFBOARD


def test_offboard_loss_without_rc_returns_home_lands_and_disarms(plant, client):
    """The measured PX4 SIH behaviour with the defaults: Return after COM_OF_LOSS_T."""
    p = plant(overrides={"px4": {"rtl_return_alt": 8.0}, **NO_OFFSET})
    c = client(p)
    take_off(c, p)
    away = (12.0, 5.0, -4.0)
    enter_offboard(c, lambda f: position_sp(c, f, pos=away))
    c.run_for(8.0, lambda f: position_sp(c, f, pos=away))
    assert np.linalg.norm(p.sim.state.position_ned_m - away) < 0.3
    c.run_for(1.1)
    assert p.mode is FlightMode.RTL
    top = 0.0
    for _ in range(80):  # up to 40 s: climb, return, land, disarm
        c.run_for(0.5)
        top = max(top, -p.sim.state.position_ned_m[2])
        if not p.armed:
            break
    assert not p.armed
    assert top == pytest.approx(8.0, abs=0.5)  # RTL_RETURN_ALT (13 m from home: no cone)
    assert np.linalg.norm(p.sim.state.position_ned_m[:2]) < 1.0  # home
    texts = c.texts()
    assert any(t.startswith("RTL: start return at") for t in texts)
    assert "RTL: land at destination\t" in texts and "Disarmed by landing\t" in texts


def test_rtl_near_home_climbs_only_as_the_cone_asks(plant, client):
    p = plant(overrides=NO_OFFSET)
    c = client(p)
    take_off(c, p)
    target = (4.0, 0.0, -2.5)  # within RTL_MIN_DIST (10 m): the 45 deg cone, so 4 m up
    enter_offboard(c, lambda f: position_sp(c, f, pos=target))
    c.run_for(6.0, lambda f: position_sp(c, f, pos=target))
    assert c.command(RTL).result == ACCEPTED
    top = 0.0
    for _ in range(60):
        c.run_for(0.5)
        top = max(top, -p.sim.state.position_ned_m[2])
        if not p.armed:
            break
    assert not p.armed
    # distance / tan(45 deg), at least 2 x NAV_ACC_RAD: 4 m, not RTL_RETURN_ALT's 30 m (PX4
    # SIH from 4.27 m: "RTL: start return at ... (5 m above destination)", ceil of 4.27)
    assert top == pytest.approx(4.0, abs=0.5)
    assert "Returning to launch\t" in c.texts()


# -- STATUSTEXT, local frame -------------------------------------------------------------------


def test_statustext_reaches_only_peers_that_heard_a_gcs_heartbeat(plant, free_port):
    gcs_port, companion_port = free_port(), free_port()
    plant(links=[f"udpin://127.0.0.1:{gcs_port}", f"udpin://127.0.0.1:{companion_port}"])
    gcs = Client(gcs_port)
    companion = Client(companion_port, sysid=1, compid=191, gcs=False)
    try:
        gcs.wait_heartbeat()
        companion.wait_heartbeat()
        assert gcs.command(ARM, 1).result == REJECTED  # not ready: a reason comes as text
        gcs.run_for(0.2)
        while companion.recv(0.05) is not None:
            pass
        assert "Arming denied: Resolve system health failures first\t" in gcs.texts()
        assert companion.texts() == []
        # the GCS falls silent: 2.5 s later (simulated) it gets no more texts either
        gcs.gcs = False
        gcs.run_for(3.0)
        n = len(gcs.texts())
        assert gcs.command(ARM, 1).result == REJECTED  # still not ready, but no text now
        gcs.run_for(0.2)
        assert len(gcs.texts()) == n
    finally:
        gcs.close()
        companion.close()


def test_local_z_at_rest_is_offset_by_seed_and_setpoints_fly_in_that_frame(plant, client):
    offsets = []
    for seed in (0, 1, 2):
        p = plant(seed=seed)
        c = client(p)
        c.run_for(4.5)
        z = np.mean([m.z for m in c.by_type["LOCAL_POSITION_NED"][-30:]])
        assert z == pytest.approx(p.local_z_offset_m, abs=0.02)
        assert abs(p.local_z_offset_m) <= 0.55
        offsets.append(p.local_z_offset_m)
        home = c.by_type["HOME_POSITION"][-1]
        assert home.z == pytest.approx(p.local_z_offset_m, abs=0.05)
        origin = c.by_type["GPS_GLOBAL_ORIGIN"][-1]
        assert origin.altitude == pytest.approx(488_000 + 1000 * p.local_z_offset_m, abs=2)
        p.stop()
    assert len(set(offsets)) == 3
    assert plant(seed=1).local_z_offset_m == offsets[1]  # deterministic from the seed
    assert plant(seed=1, overrides=NO_OFFSET).local_z_offset_m == 0.0
    # a local setpoint is flown where the estimate says it is
    p = plant(seed=2)
    c = client(p)
    take_off(c, p)
    enter_offboard(c, lambda f: position_sp(c, f, pos=(0.0, 0.0, -3.0)))
    c.run_for(6.0, lambda f: position_sp(c, f, pos=(0.0, 0.0, -3.0)))
    assert p.sim.state.position_ned_m[2] == pytest.approx(true_z(p, -3.0), abs=0.1)
    assert c.by_type["LOCAL_POSITION_NED"][-1].z == pytest.approx(-3.0, abs=0.15)


# -- setpoints -------------------------------------------------------------------------------


def test_type_mask_4088_force_with_position_only_is_a_valid_offboard_stream(plant, client):
    p = plant()
    c = client(p)
    take_off(c, p)

    def forced(frame):  # position used, FORCE set, accelerations ignored: what MAVROS sends
        return c.mav.set_position_target_local_ned_encode(
            frame.time_boot_ms, 1, 1, 1, 4088, 1.0, 1.0, -3.0, *[0.0] * 8
        )

    enter_offboard(c, forced)
    c.run_for(6.0, forced)
    assert p.mode is FlightMode.OFFBOARD and p.stats.get("rejected_setpoints", 0) == 0
    assert np.linalg.norm(p.sim.state.position_ned_m - (1.0, 1.0, true_z(p, -3.0))) < 0.3

    def force_accel(frame):  # FORCE with an acceleration in use: refused
        return c.mav.set_position_target_local_ned_encode(
            frame.time_boot_ms, 1, 1, 1, 0x200 | 0x3F, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 1.0, 0, 0
        )

    c.run_for(0.5, force_accel)
    assert p.stats["rejected_setpoints"] >= 20
    assert "SET_POSITION_TARGET_LOCAL_NED force not supported\t" in c.texts()


def test_set_attitude_target_attitude_and_rates(plant, client):
    p = plant()
    c = client(p)
    take_off(c, p)
    hover = p.params.get("MPC_THR_HOVER")
    roll = math.radians(10.0)
    q_roll = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    enter_offboard(c, lambda f: attitude_sp(c, f, hover, q=q_roll))
    c.run_for(1.0, lambda f: attitude_sp(c, f, hover, q=q_roll))
    assert math.degrees(p.sim.state.euler_rad[0]) == pytest.approx(10.0, abs=1.5)

    # body rates + thrust, attitude ignored with an all-zero q (as MAVSDK sends it)
    def yaw_rate(frame):
        msg = attitude_sp(c, frame, hover, rates=(0.0, 0.0, 0.5))
        assert msg.type_mask & setpoints.ATT_IGNORE_ATTITUDE and list(msg.q) == [0.0] * 4
        return msg

    c.run_for(1.5, yaw_rate)
    assert p.sim.state.omega_body_rad_s[2] == pytest.approx(0.5, abs=0.1)
    assert p.stats.get("rejected_setpoints", 0) == 0
    assert p.mode is FlightMode.OFFBOARD


def test_set_position_target_position_velocity_and_body_frame(plant, client):
    p = plant()
    c = client(p)
    take_off(c, p)
    target = (3.0, -2.0, -4.0)
    enter_offboard(c, lambda f: position_sp(c, f, pos=target, yaw=0.0))
    c.run_for(8.0, lambda f: position_sp(c, f, pos=target, yaw=0.0))
    expected = (3.0, -2.0, true_z(p, -4.0))
    assert np.linalg.norm(p.sim.state.position_ned_m - expected) < 0.3

    c.run_for(3.0, lambda f: position_sp(c, f, vel=(1.0, 0.0, 0.0), yaw=0.0))
    assert p.sim.state.velocity_ned_m_s == pytest.approx([1.0, 0.0, 0.0], abs=0.2)

    # face east, then fly "forward" in BODY_NED (yaw left alone: PX4 keeps yaw absolute)
    here = tuple(getattr(c.by_type["LOCAL_POSITION_NED"][-1], k) for k in "xyz")
    c.run_for(4.0, lambda f: position_sp(c, f, pos=here, yaw=math.pi / 2))
    assert p.sim.state.euler_rad[2] == pytest.approx(math.pi / 2, abs=0.05)
    body = setpoints.FRAME_BODY_NED
    c.run_for(3.0, lambda f: position_sp(c, f, vel=(1.0, 0.0, 0.0), frame_id=body))
    assert p.sim.state.velocity_ned_m_s == pytest.approx([0.0, 1.0, 0.0], abs=0.2)
    # a BODY_NED position is no setpoint for PX4
    n0 = p.stats.get("rejected_setpoints", 0)
    c.run_for(0.5, lambda f: position_sp(c, f, pos=(1.0, 0.0, 0.0), frame_id=body))
    assert p.stats["rejected_setpoints"] - n0 >= 20


def test_invalid_setpoints_are_rejected_counted_and_the_last_valid_stays(plant, client):
    p = plant(overrides={"px4": {"nav_rcl_act": 1}})  # loss without RC: Hold (not Return)
    c = client(p)
    take_off(c, p)
    target = (1.0, 1.0, -3.0)
    enter_offboard(c, lambda f: position_sp(c, f, pos=target, yaw=0.0))
    c.run_for(6.0, lambda f: position_sp(c, f, pos=target, yaw=0.0))
    hover = p.params.get("MPC_THR_HOVER")
    bad = [
        lambda f: c.mav.set_position_target_local_ned_encode(  # x used, but NaN
            f.time_boot_ms, 1, 1, 1, 0xDF8, NAN, 0.0, -3.0, *[0.0] * 8
        ),
        lambda f: position_sp(c, f, pos=(math.inf, 0.0, -3.0)),
        lambda f: position_sp(c, f, pos=(5.0, 5.0, -3.0), frame_id=3),  # GLOBAL_RELATIVE_ALT
        lambda f: attitude_sp(c, f, hover, q=(0.0, 0.0, 0.0, 0.0)),  # zero q, attitude used
        lambda f: attitude_sp(c, f, 1.5, q=(1.0, 0.0, 0.0, 0.0)),  # thrust above 1
        lambda f: attitude_sp(c, f, NAN, rates=(0.0, 0.0, 0.0)),
    ]
    for i in range(150):  # 3 s of invalid setpoints only
        c.run_frames(1, bad[i % len(bad)])
    c.next_frame()  # the plant has handled the last one
    stats = p.stats
    assert stats["rejected_setpoints"] == 150
    for reason in (
        "SET_POSITION_TARGET_LOCAL_NED.x",
        "SET_POSITION_TARGET_LOCAL_NED.coordinate_frame",
        "SET_ATTITUDE_TARGET.q",
        "SET_ATTITUDE_TARGET.thrust",
    ):
        assert stats[f"rejected_setpoints.{reason}"] >= 25
    assert np.linalg.norm(p.sim.state.position_ned_m - (1.0, 1.0, true_z(p, -3.0))) < 0.3
    # no valid setpoint for 3 s: the stream counts as lost (COM_OF_LOSS_T), as in PX4
    assert p.mode is FlightMode.HOLD
    assert "SET_POSITION_TARGET_LOCAL_NED coordinate frame 3 unsupported\t" in c.texts()


# -- takeoff, hold, land -----------------------------------------------------------------------


def test_hold_keeps_position_within_0_2_m_for_10_s(plant, client):
    p = plant("calm")
    c = client(p)
    take_off(c, p, settle_s=8.0)
    n0 = len(p.truth())
    c.run_for(10.0)
    xyz = p.truth()[n0:, [X, Y, Z]]
    deviation = np.linalg.norm(xyz - xyz[0], axis=1)
    assert len(xyz) >= 10.0 / p.sim.physics_dt_s
    assert deviation.max() < 0.2


def test_takeoff_climbs_to_mis_takeoff_alt_and_holds(plant, client):
    p = plant()
    c = client(p)
    wait_ready(c)
    c.send(c.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 4.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert c.wait_for("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == 4.0
    assert c.command(ARM, 1).result == ACCEPTED
    assert c.command(TAKEOFF, *[NAN] * 7).result == ACCEPTED
    c.run_for(0.5)
    assert p.mode is FlightMode.TAKEOFF
    assert -p.sim.state.position_ned_m[2] > 0.2
    assert c.by_type["EXTENDED_SYS_STATE"][-1].landed_state == mavlink2.MAV_LANDED_STATE_TAKEOFF
    assert "Using default takeoff altitude: 4.0 m\t" in c.texts()
    c.run_for(8.0)
    assert p.mode is FlightMode.HOLD
    n0 = len(p.truth())
    c.run_for(3.0)
    altitude = -p.truth()[n0:, Z]
    assert np.all(np.abs(altitude - 4.0) < 0.15)
    assert c.by_type["EXTENDED_SYS_STATE"][-1].landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR


@pytest.mark.parametrize("scenario", ["calm", "paper"])  # paper: 1.3x mass, 6 m/s wind
def test_land_descends_detects_touchdown_and_disarms(plant, client, scenario):
    p = plant(scenario)
    c = client(p)
    take_off(c, p)
    assert c.command(LAND, *[NAN] * 7).result == ACCEPTED
    c.run_for(1.5)
    assert p.mode is FlightMode.LAND
    vz = p.sim.state.velocity_ned_m_s[2]
    land_speed = p.params.get("MPC_LAND_SPEED")  # below MPC_LAND_ALT2 (5 m)
    assert abs(vz - land_speed) < 0.2
    assert c.by_type["EXTENDED_SYS_STATE"][-1].landed_state == mavlink2.MAV_LANDED_STATE_LANDING
    for _ in range(20):
        c.run_for(0.5)
        if c.by_type["EXTENDED_SYS_STATE"][-1].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            break
    else:
        pytest.fail("no touchdown within 10 s")
    assert p.sim.state.position_ned_m[2] > -0.05
    assert p.armed  # COM_DISARM_LAND = 2 s after touchdown, not at once
    c.run_for(2.5)
    assert not p.armed
    (hb, *_) = heartbeats_in(c, 1.0)
    assert not is_armed(hb.base_mode)
    assert decode_custom_mode(hb.custom_mode) is FlightMode.HOLD  # the mode before LAND
    assert {"Landing at current position\t", "Landing detected\t"} <= set(c.texts())


def test_disarm_after_touchdown_is_refused_until_the_landing_is_detected(plant, client):
    """What PX4 SIH did to the companion: a disarm right at touchdown is refused."""
    p = plant(overrides={"px4": {"com_disarm_land": -1.0}})  # no auto-disarm: we disarm
    c = client(p)
    take_off(c, p)
    assert c.command(LAND, *[NAN] * 7).result == ACCEPTED
    while p.sim.state.position_ned_m[2] < -0.03:  # until the feet touch
        c.run_frames(1)
    assert not p.sim.state.landed
    assert c.command(ARM, 0).result == REJECTED and p.armed
    for _ in range(100):
        c.run_frames(1)
        if p.sim.state.landed:
            break
    assert c.command(ARM, 0).result == ACCEPTED and not p.armed


# -- streams -----------------------------------------------------------------------------------


def measured_rate_hz(c, kind: str, seconds: float) -> float:
    """Messages of ``kind`` per second of simulated time while acking ``seconds`` of frames."""
    n0 = len(c.by_type[kind])
    c.run_for(seconds)
    return (len(c.by_type[kind]) - n0) / seconds


def test_onboard_link_stream_rates_are_px4s(plant, client):
    c = client(plant())
    c.run_for(0.5)
    for kind, rate in (
        ("ATTITUDE", 100.0),
        ("ATTITUDE_QUATERNION", 50.0),
        ("HIGHRES_IMU", 50.0),
        ("GLOBAL_POSITION_INT", 50.0),
        ("LOCAL_POSITION_NED", 30.0),
        ("SYS_STATUS", 5.0),
        ("EXTENDED_SYS_STATE", 5.0),
    ):
        assert measured_rate_hz(c, kind, 2.0) == pytest.approx(rate, rel=0.1), kind


def test_set_message_interval_changes_the_measured_rate(plant, client):
    p = plant()
    c = client(p)
    msg_id = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    interval = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert c.command(interval, msg_id, 1e6 / 20.0).result == ACCEPTED
    assert measured_rate_hz(c, "LOCAL_POSITION_NED", 4.0) == pytest.approx(20.0, abs=2.0)
    get = c.command(mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
    assert get.result == ACCEPTED
    assert c.by_type["MESSAGE_INTERVAL"][-1].interval_us == 50000
    assert c.command(interval, msg_id, -1).result == ACCEPTED
    assert measured_rate_hz(c, "LOCAL_POSITION_NED", 2.0) == 0.0
    assert c.command(interval, msg_id, 0).result == ACCEPTED  # 0: back to the default
    assert measured_rate_hz(c, "LOCAL_POSITION_NED", 4.0) == pytest.approx(30.0, abs=3.0)
    # what PX4's receiver refuses: the heartbeat, param3 set, a message it has no stream for
    failed = mavlink2.MAV_RESULT_FAILED
    heartbeat = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
    assert c.command(interval, heartbeat, 1e5).result == failed
    assert c.command(interval, msg_id, 1e5, 1).result == failed
    assert c.command(interval, 9999, 1e5).result == failed
    # ground truth is off by default and can be switched on like any stream
    assert not c.by_type["SIM_STATE"]
    assert c.command(interval, mavlink2.MAVLINK_MSG_ID_SIM_STATE, 1e5).result == ACCEPTED
    c.run_for(1.0)
    assert 9 <= len(c.by_type["SIM_STATE"]) <= 11


def test_message_rates_are_per_link_as_in_px4(plant, client, free_port):
    """A companion stopping a stream on its link leaves the ground station's link alone."""
    offboard, gcs = free_port(), free_port()
    p = plant(links=[f"udpin://127.0.0.1:{offboard}", f"udpin://127.0.0.1:{gcs}"])
    companion = client(p)  # the first udpin link
    ground = Client(gcs)
    try:
        ground.wait_heartbeat()
        msg_id = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        assert (
            companion.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1).result == ACCEPTED
        )
        n_companion, n_ground = (len(c.by_type["LOCAL_POSITION_NED"]) for c in (companion, ground))
        companion.run_for(2.0)
        while ground.recv(0.05) is not None:  # what the plant sent the other link meanwhile
            pass
        assert len(companion.by_type["LOCAL_POSITION_NED"]) == n_companion
        stamps = [m.time_boot_ms for m in ground.by_type["LOCAL_POSITION_NED"][n_ground:]]
        assert len(stamps) >= 2
        assert abs((len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e3) - 30.0) < 3.0
    finally:
        ground.close()


# -- parameters --------------------------------------------------------------------------------


def int32_value(msg) -> int:
    """An INT32 parameter's value, which PX4 sends bytewise in the float field."""
    return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]


def test_param_set_of_the_wind_changes_the_drift(plant, client):
    p = plant("calm")
    c = client(p)
    take_off(c, p)
    hover = p.params.get("MPC_THR_HOVER")

    def level(frame):  # level attitude, hover thrust: the vehicle drifts with the air
        return attitude_sp(c, frame, hover, q=(1.0, 0.0, 0.0, 0.0))

    enter_offboard(c, level)

    def east_drift(seconds: float) -> float:
        e0 = p.sim.state.position_ned_m[1]
        c.run_for(seconds, level)
        return p.sim.state.position_ned_m[1] - e0

    calm = east_drift(3.0)
    c.send(c.mav.param_set_encode(1, 1, b"SIM_WIND_SPD", 6.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    reply = c.wait_for("PARAM_VALUE", lambda m: m.param_id == "SIM_WIND_SPD")
    assert reply.param_value == pytest.approx(6.0)
    windy = east_drift(3.0)  # from the west (SIM_WIND_DIR 270): pushed east
    assert abs(calm) < 0.3
    assert windy > 1.0


def test_param_list_read_by_name_and_index_and_set(plant, client):
    p = plant()
    c = client(p)
    c.send(c.mav.param_request_list_encode(1, 1))
    first = c.wait_for("PARAM_VALUE")
    count = first.param_count
    values = {first.param_index: first}
    while len(values) < count:
        msg = c.wait_for("PARAM_VALUE", timeout=2.0)
        assert msg is not None, f"got {len(values)} of {count} parameters"
        values[msg.param_index] = msg
    assert sorted(values) == list(range(count))
    names = {m.param_id: m for m in values.values()}
    for name in (
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "NAV_RCL_ACT",
        "COM_RC_IN_MODE",
        "RTL_RETURN_ALT",
        "MIS_TAKEOFF_ALT",
        "MPC_THR_HOVER",
    ):
        assert name in names
    assert {"SIM_WIND_SPD", "SIM_MASS_SCL", "MC_ROLLRATE_P"} <= set(names)
    int32 = mavlink2.MAV_PARAM_TYPE_INT32
    real32 = mavlink2.MAV_PARAM_TYPE_REAL32
    for name in ("COM_OBL_RC_ACT", "NAV_RCL_ACT", "COM_RC_IN_MODE", "RTL_CONE_ANG"):
        assert names[name].param_type == int32
    assert int32_value(names["NAV_RCL_ACT"]) == 2 and int32_value(names["COM_RC_IN_MODE"]) == 1
    assert names["COM_OF_LOSS_T"].param_type == real32
    assert names["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)

    c.send(c.mav.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1))
    by_name = c.wait_for("PARAM_VALUE")
    assert by_name.param_id == "MIS_TAKEOFF_ALT" and by_name.param_value == pytest.approx(2.5)
    index = names["SIM_WIND_SPD"].param_index
    c.send(c.mav.param_request_read_encode(1, 1, b"", index))
    by_index = c.wait_for("PARAM_VALUE")
    assert by_index.param_id == "SIM_WIND_SPD" and by_index.param_index == index

    c.send(c.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.5, real32))
    assert c.wait_for("PARAM_VALUE").param_value == pytest.approx(2.5)
    assert p.params.get("COM_OF_LOSS_T") == pytest.approx(2.5)
    five = struct.unpack("<f", struct.pack("<i", 5))[0]  # INT32 goes bytewise
    c.send(c.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", five, int32))
    assert int32_value(c.wait_for("PARAM_VALUE")) == 5 and p.params.get("COM_OBL_RC_ACT") == 5
    two = struct.unpack("<f", struct.pack("<i", 2))[0]
    c.send(c.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", two, int32))  # Stabilized: no
    assert int32_value(c.wait_for("PARAM_VALUE")) == 5  # answered with the value in force
    c.send(c.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", 4.0, real32))  # wrong type
    error = c.wait_for("PARAM_ERROR")
    assert error.param_id == "COM_OBL_RC_ACT" and error.error == 7  # TYPE_MISMATCH
    c.send(c.mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, real32))
    error = c.wait_for("PARAM_ERROR")
    assert error.param_id == "NO_SUCH_PARAM" and error.error == 1  # DOES_NOT_EXIST
    assert p.stats["rejected_params"] == 2 and p.stats["unknown_params"] == 1


# -- commands and services ---------------------------------------------------------------------


def test_unknown_commands_are_unsupported(plant, client):
    c = client(plant())
    for command in (mavlink2.MAV_CMD_DO_SET_SERVO, mavlink2.MAV_CMD_DO_FENCE_ENABLE, 31999):
        assert c.command(command, 1).result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_command_int_only_in_the_global_int_frame(plant, client):
    c = client(plant())
    unsupported_frame = 9  # MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME
    for frame, result in (
        (mavlink2.MAV_FRAME_LOCAL_NED, unsupported_frame),
        (mavlink2.MAV_FRAME_GLOBAL_INT, ACCEPTED),
    ):
        c.send(c.mav.command_int_encode(1, 1, frame, LAND, 0, 0, *[0.0] * 4, 0, 0, 0.0))
        assert c.wait_for("COMMAND_ACK", lambda m: m.command == LAND).result == result


def test_commands_to_component_0_or_1_are_answered_others_ignored(plant, client):
    p = plant()
    c = client(p)
    request = mavlink2.MAV_CMD_REQUEST_MESSAGE
    version = mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    for component in (0, 1):
        assert c.command(request, version, target_component=component).result == ACCEPTED
    assert c.command(request, version, target_component=100, timeout=0.5) is None
    assert p.stats["commands_not_for_us"] == 1


def test_request_message_autopilot_version_and_home(plant, client):
    c = client(plant())
    request = mavlink2.MAV_CMD_REQUEST_MESSAGE
    assert c.command(request, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == ACCEPTED
    caps = c.by_type["AUTOPILOT_VERSION"][-1].capabilities
    for bit in (
        mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    ):
        assert caps & bit
    home = mavlink2.MAVLINK_MSG_ID_HOME_POSITION
    assert c.command(request, home).result == mavlink2.MAV_RESULT_FAILED  # no home yet
    c.run_for(3.0)
    assert c.command(request, home).result == ACCEPTED
    home = c.by_type["HOME_POSITION"][-1]
    assert (home.latitude, home.longitude) == (473977420, 85455940)
    assert home.altitude == pytest.approx(488000, abs=50)
    capabilities = mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    assert c.command(capabilities, 1).result == ACCEPTED


def test_timesync_is_answered_in_simulated_time(plant, client):
    c = client(plant())
    c.run_for(2.0)
    frame = c.next_frame()
    c.send(c.mav.timesync_encode(0, 123456789))
    reply = c.wait_for("TIMESYNC", lambda m: m.ts1 == 123456789 and m.tc1 != 0)
    assert reply.tc1 == frame.time_boot_ms * 1_000_000


def test_every_stream_carries_simulated_time(plant, client):
    c = client(plant())
    c.run_for(3.0)
    t_ms = c.next_frame().time_boot_ms
    assert t_ms == 3000
    for kind in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        assert 2900 <= c.by_type[kind][-1].time_boot_ms <= 3000
    for kind in ("HIGHRES_IMU", "ALTITUDE", "GPS_RAW_INT"):
        assert 2_900_000 <= c.by_type[kind][-1].time_usec <= 3_000_000


def test_a_crash_is_reported_and_the_plant_keeps_running(plant, client):
    p = plant()
    c = client(p)
    take_off(c, p)
    c.next_frame()  # the plant waits for this frame's ack: the state is ours to change
    p.sim.set_state(velocity_ned_m_s=[150.0, 0.0, 0.0])
    c.run_for(1.0)
    assert p.stats["vehicle_crashes"] == 1
    assert any("crashed" in text for text in c.texts())
    assert not p.armed and p.sim.state.landed
    c.run_for(1.0)  # heartbeat and telemetry go on
    assert len(heartbeats_in(c, 1.0)) >= 1
