"""The ArduPilot Copter personality over pymavlink: ArduCopter's heartbeat and mode numbers,
streams only on request (per link, MAVn_* groups, SET_MESSAGE_INTERVAL), readiness, arming
refusals, GUIDED (takeoff, both meanings of SET_ATTITUDE_TARGET's thrust, GUID_TIMEOUT,
position targets), LAND, RTL, DISARM_DELAY, the GCS failsafe and ArduPilot's parameters.

Lockstep as in test_autopilot.py; ArduPilot streams nothing until asked, so each client
first asks for the lockstep frame (ATTITUDE_QUATERNION) on its link. Facts from ArduPilot
master (ArduCopter/mode_guided.cpp, GCS_MAVLink_Copter.cpp, libraries/GCS_MAVLink).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmrac.protocols.ardupilot import CopterMode, set_mode_params
from dmrac.protocols.mavlink import mavlink2
from tests.support import Client

NAN = math.nan
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
FAILED = mavlink2.MAV_RESULT_FAILED
DENIED = mavlink2.MAV_RESULT_DENIED
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink2.MAV_CMD_NAV_TAKEOFF
INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
PREARM = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
QUICK = {"ardupilot": {"origin_s": 0.5, "ready_s": 1.0}}
FRAME_US = 20_000  # ask for the lockstep frame at 50 Hz

pytestmark = pytest.mark.timeout(180)


def start(plant, client, overrides=None, **kwargs):
    """An ArduPilot plant and a client that asked for the lockstep frame on its link."""
    p = plant(autopilot="ardupilot", overrides=QUICK if overrides is None else overrides, **kwargs)
    c = client(p)
    msg_id = mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    assert c.command(INTERVAL, msg_id, FRAME_US).result == ACCEPTED
    return p, c


def set_mode(c: Client, mode: CopterMode):
    return c.command(SET_MODE, *set_mode_params(mode))


def mode_of(c: Client) -> CopterMode:
    return CopterMode(c.heartbeat.custom_mode)


def attitude(c, frame, thrust, q=(1.0, 0.0, 0.0, 0.0)):
    mask = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | (
        mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    )
    return c.mav.set_attitude_target_encode(
        frame.time_boot_ms, 1, 1, mask, list(q), 0, 0, 0, thrust
    )


def position(c, frame, x, y, z):
    return c.mav.set_position_target_local_ned_encode(
        frame.time_boot_ms, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0xDF8, x, y, z, *[0.0] * 8
    )


def altitude(p) -> float:
    return -float(p.sim.state.position_ned_m[2])


def climb_rate(p) -> float:
    return -float(p.sim.state.velocity_ned_m_s[2])


def take_off(c, p, height_m: float = 3.0) -> None:
    c.run_for(1.2)  # ready
    assert set_mode(c, CopterMode.GUIDED).result == ACCEPTED
    assert c.command(ARM, 1).result == ACCEPTED
    assert c.command(TAKEOFF, *[0.0] * 6, height_m).result == ACCEPTED
    c.run_for(height_m / 2.5 + 3.0)
    assert altitude(p) == pytest.approx(height_m, abs=0.15)


def test_heartbeat_mode_numbers_and_nothing_streamed_until_asked(plant, client):
    p, c = start(plant, client)
    c.run_for(3.0)
    hb = c.heartbeat
    assert (hb.autopilot, hb.type) == (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 2)
    assert hb.custom_mode == CopterMode.STABILIZE and p.mode is CopterMode.STABILIZE
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == mavlink2.MAV_STATE_STANDBY
    # what came: heartbeats, the frame the client asked for, TIMESYNC requests, texts
    assert {"HEARTBEAT", "ATTITUDE_QUATERNION", "TIMESYNC", "COMMAND_ACK"} <= set(c.by_type)
    for kind in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS"):
        assert not c.by_type[kind], kind
    for mode in (
        CopterMode.GUIDED,
        CopterMode.LOITER,
        CopterMode.ALT_HOLD,
        CopterMode.LAND,
        CopterMode.RTL,
        CopterMode.GUIDED_NOGPS,
        CopterMode.STABILIZE,
    ):
        assert set_mode(c, mode).result == ACCEPTED, mode
        c.run_for(1.0)
        assert c.heartbeat.custom_mode == int(mode)
    assert set_mode(c, CopterMode.FLIP).result == FAILED  # not simulated
    assert c.command(SET_MODE, 1, 99).result == FAILED
    assert c.command(SET_MODE, 0, 4).result == DENIED  # custom modes only
    c.run_for(0.1)
    assert "No such mode 99" in c.texts()
    c.send(c.mav.set_mode_encode(1, 1, int(CopterMode.LOITER)))  # SET_MODE: no answer
    c.run_for(1.1)
    assert mode_of(c) is CopterMode.LOITER
    assert len(c.acks(SET_MODE)) == 10
    # ArduPilot asks for a TIMESYNC every 10 s (t = 10 s has passed by now)
    requests = [m for m in c.by_type["TIMESYNC"] if m.tc1 == 0]
    assert requests and all(m.ts1 % 1_000_000 != 0 for m in requests)  # never a lockstep tick


def test_streams_per_link_by_request_data_stream_and_message_interval(plant, client, free_port):
    first, second = free_port(), free_port()
    p, c = start(plant, client, links=[f"udpin://127.0.0.1:{first}", f"udpin://127.0.0.1:{second}"])
    other = Client(second)
    try:
        other.wait_heartbeat()
        # MAV1_POSITION (GLOBAL_POSITION_INT, LOCAL_POSITION_NED) at 10 Hz on link 1 only;
        # LOCAL_POSITION_NED exists once the EKF origin is set (origin_s)
        c.send(c.mav.request_data_stream_encode(1, 1, mavlink2.MAV_DATA_STREAM_POSITION, 10, 1))
        c.run_for(0.3)
        assert c.by_type["GLOBAL_POSITION_INT"] and not c.by_type["LOCAL_POSITION_NED"]
        c.run_for(0.5)
        n = len(c.by_type["LOCAL_POSITION_NED"])
        c.run_for(2.0)
        assert len(c.by_type["LOCAL_POSITION_NED"]) - n == pytest.approx(20, abs=1)
        assert c.by_type["GLOBAL_POSITION_INT"]
        while other.recv(0.05) is not None:
            pass
        assert not other.by_type["LOCAL_POSITION_NED"]
        c.send(c.mav.param_request_read_encode(1, 1, b"MAV1_POSITION", -1))
        reply = c.wait_for("PARAM_VALUE", lambda m: m.param_id == "MAV1_POSITION")
        assert reply.param_value == 10.0 and reply.param_type == mavlink2.MAV_PARAM_TYPE_INT16
        # SET_MESSAGE_INTERVAL: 20 Hz asked, 20 Hz got; ALTITUDE has no ap_message
        attitude_id = mavlink2.MAVLINK_MSG_ID_ATTITUDE
        assert c.command(INTERVAL, attitude_id, 50_000).result == ACCEPTED
        n = len(c.by_type["ATTITUDE"])
        c.run_for(2.0)
        assert len(c.by_type["ATTITUDE"]) - n == pytest.approx(40, abs=1)
        assert c.command(INTERVAL, mavlink2.MAVLINK_MSG_ID_ALTITUDE, 50_000).result == DENIED
        assert c.command(INTERVAL, attitude_id, 50_000, 1).result == DENIED  # param3 set
        c.run_for(0.1)
        assert "No ap_message for mavlink id (141)" in c.texts()
        assert c.command(INTERVAL, attitude_id, -1).result == ACCEPTED
        n = len(c.by_type["ATTITUDE"])
        c.run_for(1.0)
        assert len(c.by_type["ATTITUDE"]) == n
        # stop all groups
        c.send(c.mav.request_data_stream_encode(1, 1, 0, 0, 0))
        c.run_for(0.1)
        n = len(c.by_type["LOCAL_POSITION_NED"])
        c.run_for(1.0)
        assert len(c.by_type["LOCAL_POSITION_NED"]) == n
    finally:
        other.close()


def test_readiness_origin_home_then_gps_then_arming(plant, client):
    """ArduCopter SITL: EKF origin and home at 20 s (sent once), EKF3 using GPS at 30-40 s."""
    p, c = start(plant, client, overrides={})
    assert p.local_z_offset_m == 0.0  # ArduPilot's local origin is where the vehicle stood
    sys_status = mavlink2.MAVLINK_MSG_ID_SYS_STATUS
    assert c.command(INTERVAL, sys_status, 200_000).result == ACCEPTED
    assert c.command(INTERVAL, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5).result == ACCEPTED
    assert set_mode(c, CopterMode.GUIDED).result == ACCEPTED
    assert c.command(ARM, 1).result == FAILED
    c.run_for(19.5)
    assert "Arm: Need Position Estimate" in c.texts()
    assert not c.by_type["GPS_GLOBAL_ORIGIN"] and not c.by_type["HOME_POSITION"]
    assert not c.by_type["LOCAL_POSITION_NED"]
    c.run_for(1.0)
    assert "EKF3 IMU0 origin set" in c.texts() and "Field Elevation Set: 488m" in c.texts()
    origin = c.by_type["GPS_GLOBAL_ORIGIN"][-1]
    assert (origin.latitude, origin.longitude, origin.altitude) == (473977420, 85455940, 488000)
    assert len(c.by_type["HOME_POSITION"]) == 1  # once, unasked
    assert c.by_type["LOCAL_POSITION_NED"][-1].z == pytest.approx(0.0, abs=0.1)
    assert not c.by_type["SYS_STATUS"][-1].onboard_control_sensors_health & PREARM
    assert c.command(ARM, 1).result == FAILED
    c.run_for(15.0)
    assert "EKF3 IMU0 is using GPS" in c.texts()
    assert c.by_type["SYS_STATUS"][-1].onboard_control_sensors_health & PREARM
    assert c.command(ARM, 1).result == ACCEPTED and p.armed
    c.run_for(0.1)
    assert "Arming motors" in c.texts()


def test_arming_refused_in_modes_that_cannot_arm_force_and_disarm_rules(plant, client):
    p, c = start(plant, client)
    c.run_for(1.2)
    for mode in (CopterMode.LAND, CopterMode.RTL):
        assert set_mode(c, mode).result == ACCEPTED
        assert c.command(ARM, 1).result == FAILED and not p.armed
        c.run_for(0.1)
        assert f"Arm: {mode.name} mode not armable" in c.texts()
    assert set_mode(c, CopterMode.GUIDED).result == ACCEPTED
    take_off_height = 2.0
    assert c.command(ARM, 1).result == ACCEPTED
    assert c.command(TAKEOFF, *[0.0] * 6, take_off_height).result == ACCEPTED
    assert c.command(TAKEOFF, *[0.0] * 6, take_off_height).result == FAILED  # not landed
    c.run_for(3.0)
    assert c.command(ARM, 0).result == FAILED and p.armed  # not while flying
    assert c.command(ARM, 0, 21196).result == ACCEPTED and not p.armed
    # 2989 arms without the checks
    c.run_for(3.0)
    assert set_mode(c, CopterMode.LAND).result == ACCEPTED
    assert c.command(ARM, 1, 2989).result == ACCEPTED and p.armed


def test_disarm_delay_armed_on_the_ground_without_takeoff(plant, client):
    p, c = start(plant, client)
    c.run_for(1.2)
    assert set_mode(c, CopterMode.GUIDED).result == ACCEPTED
    assert c.command(ARM, 1).result == ACCEPTED
    c.run_for(9.5)
    assert p.armed
    c.run_for(1.0)
    assert not p.armed and "Disarming motors" in c.texts()


def test_guided_takeoff_climb_rate_thrust_timeout_and_land(plant, client):
    """The companion's ArduPilot flight: GUIDED, takeoff, attitude setpoints whose thrust
    is a climb-rate request (GUID_OPTIONS 0), GUID_TIMEOUT, LAND, disarm."""
    p, c = start(plant, client)
    take_off(c, p, 3.0)
    assert mode_of(c) is CopterMode.GUIDED
    up, down = p.params.get("WPNAV_SPEED_UP") / 100, p.params.get("WPNAV_SPEED_DN") / 100

    z0 = altitude(p)
    c.run_for(3.0, lambda f: attitude(c, f, 0.5))  # 0.5: hold the altitude
    assert altitude(p) == pytest.approx(z0, abs=0.15)
    # followed at WPNAV_ACCEL_Z (1 m/s^2), as ArduCopter shapes it (SITL: +1.06 m/s 1.5 s
    # after asking for +2.5)
    c.run_for(1.5, lambda f: attitude(c, f, 1.0))  # 1.0: climb at WPNAV_SPEED_UP ...
    assert climb_rate(p) == pytest.approx(1.5, abs=0.3)
    c.run_for(2.0, lambda f: attitude(c, f, 1.0))
    assert climb_rate(p) == pytest.approx(up, abs=0.3)  # ... once there
    c.run_for(5.0, lambda f: attitude(c, f, 0.0))  # 0.0: descend at WPNAV_SPEED_DN
    assert climb_rate(p) == pytest.approx(-down, abs=0.3)
    c.run_for(3.0, lambda f: attitude(c, f, 0.75))  # 0.75: half WPNAV_SPEED_UP
    assert climb_rate(p) == pytest.approx(up / 2, abs=0.3)

    # GUID_TIMEOUT: a rolled attitude is held 3 s after the stream stops, then level
    roll = math.radians(10.0)
    q_roll = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    c.run_for(1.0, lambda f: attitude(c, f, 0.5, q_roll))
    c.run_for(2.5)  # no setpoints
    assert math.degrees(p.sim.state.euler_rad[0]) == pytest.approx(10.0, abs=2.0)
    c.run_for(2.0)
    assert abs(math.degrees(p.sim.state.euler_rad[0])) < 2.0
    assert abs(climb_rate(p)) < 0.3 and mode_of(c) is CopterMode.GUIDED and p.armed

    assert set_mode(c, CopterMode.LAND).result == ACCEPTED
    c.run_for(3.0)
    assert climb_rate(p) == pytest.approx(-p.params.get("LAND_SPEED") / 100, abs=0.1)
    for _ in range(60):
        c.run_for(0.5)
        if not p.armed:
            break
    assert not p.armed and altitude(p) < 0.1 and "Disarming motors" in c.texts()


def test_guided_thrust_as_thrust_with_guid_options_bit_3(plant, client):
    p, c = start(plant, client, overrides={"ardupilot": {**QUICK["ardupilot"], "guid_options": 8}})
    take_off(c, p, 3.0)
    hover = p.params.get("MOT_THST_HOVER")
    assert hover == pytest.approx(p.sim.hover_thrust_nominal, rel=1e-6)
    c.run_for(2.0, lambda f: attitude(c, f, hover))
    assert abs(climb_rate(p)) < 0.3  # hover thrust: no climb
    c.run_for(1.0, lambda f: attitude(c, f, min(1.0, hover + 0.15)))
    assert climb_rate(p) > 0.5  # more than hover: it climbs (no climb-rate controller)
    c.run_for(1.0, lambda f: attitude(c, f, hover - 0.15))
    z = altitude(p)
    c.run_for(0.5, lambda f: attitude(c, f, hover - 0.15))
    assert altitude(p) < z  # less than hover: it sinks
    # the stream stops: GUID_TIMEOUT later, level with zero climb rate
    c.run_for(5.0)
    assert abs(climb_rate(p)) < 0.3 and p.armed and mode_of(c) is CopterMode.GUIDED


def test_guided_position_targets_do_not_time_out(plant, client):
    p, c = start(plant, client)
    take_off(c, p, 3.0)
    c.run_for(0.2, lambda f: position(c, f, 3.0, -2.0, -4.0))
    c.run_for(12.0)  # far past GUID_TIMEOUT without a new setpoint
    assert np.linalg.norm(p.sim.state.position_ned_m - (3.0, -2.0, -4.0)) < 0.3

    # a velocity target does time out: it stops
    def north_1m_s(f):
        return c.mav.set_position_target_local_ned_encode(
            f.time_boot_ms, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0xDC7, 0, 0, 0, 1.0, 0, 0,
            *[0.0] * 5,
        )  # fmt: skip

    c.run_for(2.0, north_1m_s)
    assert p.sim.state.velocity_ned_m_s[0] == pytest.approx(1.0, abs=0.25)
    c.run_for(6.0)
    assert np.linalg.norm(p.sim.state.velocity_ned_m_s) < 0.2


def test_setpoints_outside_guided_are_ignored(plant, client):
    p, c = start(plant, client)
    c.run_for(1.2)
    assert set_mode(c, CopterMode.LOITER).result == ACCEPTED
    c.run_for(1.0, lambda f: attitude(c, f, 0.9))
    assert p.stats["setpoints_ignored_not_guided"] == 50 and p.stats.get("setpoints", 0) == 0


def test_rtl_climbs_returns_loiters_lands_and_disarms(plant, client):
    overrides = {"ardupilot": {**QUICK["ardupilot"], "rtl_alt": 600, "rtl_loit_time": 2000}}
    p, c = start(plant, client, overrides=overrides)
    take_off(c, p, 3.0)
    c.run_for(0.2, lambda f: position(c, f, 10.0, 5.0, -3.0))
    c.run_for(8.0)
    assert set_mode(c, CopterMode.RTL).result == ACCEPTED
    top = 0.0
    for _ in range(80):
        c.run_for(0.5)
        top = max(top, altitude(p))
        if not p.armed:
            break
    assert not p.armed
    assert top == pytest.approx(6.0, abs=0.4)  # RTL_ALT 600 cm (11 m away: cone allows 33 m)
    assert np.linalg.norm(p.sim.state.position_ned_m[:2]) < 1.0


def test_gcs_failsafe_lands_when_the_gcs_heartbeat_stops(plant, client):
    overrides = {"ardupilot": {**QUICK["ardupilot"], "fs_gcs_enable": 5}}
    p, c = start(plant, client, overrides=overrides)
    take_off(c, p, 3.0)
    c.announce()
    c.gcs = False  # the ground station (system 255) falls silent
    c.run_for(4.5)
    assert mode_of(c) is CopterMode.GUIDED
    c.run_for(2.0)
    assert p.mode is CopterMode.LAND and "GCS Failsafe" in c.texts()


def test_parameters_have_ardupilots_names_types_and_encoding(plant, client):
    p, c = start(plant, client)
    c.send(c.mav.param_request_list_encode(1, 1))
    first = c.wait_for("PARAM_VALUE")
    values = {first.param_id: first}
    while len(values) < first.param_count:
        msg = c.wait_for("PARAM_VALUE", timeout=2.0)
        assert msg is not None
        values[msg.param_id] = msg
    types = mavlink2
    expected = {
        "GUID_OPTIONS": (types.MAV_PARAM_TYPE_INT32, 0.0),
        "GUID_TIMEOUT": (types.MAV_PARAM_TYPE_REAL32, 3.0),
        "DISARM_DELAY": (types.MAV_PARAM_TYPE_INT8, 10.0),
        "LAND_SPEED": (types.MAV_PARAM_TYPE_INT16, 50.0),
        "WPNAV_SPEED_UP": (types.MAV_PARAM_TYPE_REAL32, 250.0),
        "WPNAV_SPEED_DN": (types.MAV_PARAM_TYPE_REAL32, 150.0),
        "WPNAV_ACCEL_Z": (types.MAV_PARAM_TYPE_REAL32, 100.0),
        "MAV_GCS_SYSID": (types.MAV_PARAM_TYPE_INT16, 255.0),
        "FS_GCS_ENABLE": (types.MAV_PARAM_TYPE_INT8, 0.0),
        "RTL_ALT": (types.MAV_PARAM_TYPE_INT32, 1500.0),
        "MAV1_POSITION": (types.MAV_PARAM_TYPE_INT16, 0.0),
    }
    for name, (kind, value) in expected.items():
        assert (values[name].param_type, values[name].param_value) == (kind, value), name
    hover = values["MOT_THST_HOVER"]
    assert hover.param_type == types.MAV_PARAM_TYPE_REAL32 and 0.1 < hover.param_value < 0.7
    assert not any(
        name.startswith(("SR0_", "SR1_", "SYSID_MYGCS", "MPC_", "COM_")) for name in values
    )
    # PARAM_SET: cast encoding, echoed; an unknown name or a NaN: no answer at all
    c.send(c.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, types.MAV_PARAM_TYPE_INT32))
    reply = c.wait_for("PARAM_VALUE", lambda m: m.param_id == "GUID_OPTIONS")
    assert reply.param_value == 8.0 and p.params.get("GUID_OPTIONS") == 8
    for bad in (b"SYSID_MYGCS", b"SR0_POSITION"):
        c.send(c.mav.param_set_encode(1, 1, bad, 1.0, types.MAV_PARAM_TYPE_REAL32))
    c.send(c.mav.param_set_encode(1, 1, b"DISARM_DELAY", NAN, types.MAV_PARAM_TYPE_INT8))
    c.run_for(0.3)
    assert not c.by_type["PARAM_ERROR"]
    assert p.params.get("DISARM_DELAY") == 10


def test_statustext_reaches_every_peer_without_a_gcs_heartbeat(plant, client):
    p, c = start(plant, client)
    c.gcs = False
    c.run_for(3.0)
    assert c.command(SET_MODE, 1, 77).result == FAILED
    c.run_for(0.1)
    assert "No such mode 77" in c.texts()


def test_lockstep_flights_repeat_bit_for_bit(plant, client):
    def flight(seed):
        p, c = start(plant, client, seed=seed)
        take_off(c, p, 2.0)
        c.run_for(2.0, lambda f: attitude(c, f, 0.6))
        p.stop()
        return p.truth()

    a, b = flight(3), flight(3)
    assert a.shape == b.shape and np.array_equal(a, b)
