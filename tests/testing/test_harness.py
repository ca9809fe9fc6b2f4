"""The SITL harness with real plants: time, truth, parameters, wind, link cuts, clocks.

The pymavlink flights here are written as a user would (mavutil, no project helpers),
with ``Sitl.ack_frames`` as the only lockstep-specific line.
"""

import math

import numpy as np
import pytest
from pymavlink import mavutil

from dmrac.errors import ConfigError
from dmrac.testing import (
    SitlOptions,
    SitlStalled,
    SitlTimeout,
    assert_landed_disarmed,
    start_sitl,
)
from dmrac.testing import harness as harness_module

mav = mavutil.mavlink
TAKEOFF_ALT_M = 1.0


def connect(sitl):
    conn = mavutil.mavlink_connection(sitl.mavlink_url, source_system=255, source_component=190)
    acker = sitl.ack_frames(conn)
    assert conn.wait_heartbeat(timeout=10) is not None
    return conn, acker


def command(conn, cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    while True:
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
        assert ack is not None, f"no COMMAND_ACK for {cmd}"
        if ack.command == cmd:
            return ack.result


def read_until(conn, condition, kind=None, limit=100_000):
    """Read messages (the plant's time passes as we read) until ``condition(msg)``."""
    for _ in range(limit):
        msg = conn.recv_match(type=kind, blocking=True, timeout=10)
        assert msg is not None, "the plant went silent"
        if condition(msg):
            return msg
    raise AssertionError("condition never met")


def short_flight(sitl, conn) -> None:
    """Wait until it can arm, arm, take off to 1 m, land, wait for the disarm: a user's
    pymavlink script."""
    sitl.set_param("MIS_TAKEOFF_ALT", TAKEOFF_ALT_M)
    prearm = mav.MAV_SYS_STATUS_PREARM_CHECK
    read_until(conn, lambda m: m.onboard_control_sensors_health & prearm, "SYS_STATUS")
    ground = read_until(conn, lambda m: True, "LOCAL_POSITION_NED").z
    assert command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    nan = math.nan
    assert command(conn, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan) == 0
    read_until(conn, lambda m: m.z < ground - (TAKEOFF_ALT_M - 0.2), "LOCAL_POSITION_NED")
    assert command(conn, mav.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan) == 0
    read_until(
        conn,
        lambda m: m.get_srcComponent() == 1 and not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED,
        "HEARTBEAT",
    )


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "options",
    [{"clock": "realtime"}, {"clock": "speed", "speed": 4.0}, {"clock": "lockstep"}],
    ids=["realtime", "speed4", "lockstep"],
)
def test_pymavlink_client_flies_in_every_clock(options):
    with start_sitl(SitlOptions(scenario="calm", **options)) as sitl:
        conn, acker = connect(sitl)
        short_flight(sitl, conn)
        truth = sitl.truth()
        assert_landed_disarmed(truth, near_ned_m=(0.0, 0.0), within_m=0.2)
        log = sitl.mode_log()
        modes = [m.mode for m in log]
        # PX4 boots in HOLD and, once LAND has disarmed the vehicle, shows HOLD again
        assert modes[0] == "HOLD" and "TAKEOFF" in modes and "LAND" in modes
        assert modes.index("TAKEOFF") < modes.index("LAND") and not log[-1].armed
        peak = -sitl.truth_log().position_ned_m[:, 2].min()
        assert peak > TAKEOFF_ALT_M - 0.2
        if options["clock"] == "lockstep":
            assert acker.acks_sent > 0 and sitl.stats.get("lockstep_ack_timeouts", 0) == 0
        else:
            assert acker.acks_sent == 0
        conn.close()


def test_seeded_lockstep_runs_repeat_and_seeds_differ():
    def run(seed):
        with start_sitl(SitlOptions(scenario="paper", clock="lockstep", seed=seed)) as sitl:
            conn, _ = connect(sitl)
            short_flight(sitl, conn)
            conn.close()
            return sitl.truth_log().rows

    first, again, other = run(5), run(5), run(6)
    assert first.shape == again.shape and np.array_equal(first, again)
    assert not (first.shape == other.shape and np.array_equal(first, other))


def test_push_and_wait_until_in_lockstep_count_simulated_time():
    with start_sitl(SitlOptions(clock="lockstep", scenario="calm")) as sitl:
        assert sitl.time_s == 0.0
        truth = sitl.push(1.5)
        assert truth.time_s == pytest.approx(1.5, abs=1e-9)  # a 50 Hz frame
        assert truth.mode == "HOLD" and not truth.armed and truth.landed
        seen = sitl.wait_until(lambda t: t.time_s > 2.001, timeout_s=5.0)
        assert seen.time_s == pytest.approx(2.02, abs=1e-9)  # the first frame after 2.001 s
        timeout = r"wait_until\(airborne\): not within 1 s .*on the ground"
        with pytest.raises(SitlTimeout, match=timeout):
            sitl.wait_until(lambda t: t.altitude_m > 1.0, timeout_s=1.0, what="airborne")
        assert sitl.time_s == pytest.approx(seen.time_s + 1.0, abs=0.021)


def test_a_lockstep_wait_without_acks_reports_a_stall(monkeypatch):
    monkeypatch.setattr(harness_module, "STALL_S", 0.5)
    with start_sitl(SitlOptions(clock="lockstep")) as sitl:
        with pytest.raises(SitlStalled, match="is a client acking the frames"):
            sitl.wait_until(lambda t: False, timeout_s=1.0, ack_frames=False)


def test_parameters_and_wind_change_between_steps():
    with start_sitl(SitlOptions(scenario="calm", clock="speed", speed=math.inf)) as sitl:
        assert sitl.param("COM_OF_LOSS_T") == 1.0
        assert sitl.set_param("COM_OF_LOSS_T", 2.5) == 2.5 and sitl.param("COM_OF_LOSS_T") == 2.5
        assert "SIM_WIND_SPD" in sitl.param_names()
        with pytest.raises(ConfigError, match=r"parameter 'NO_SUCH': unknown"):
            sitl.set_param("NO_SUCH", 1.0)
        with pytest.raises(ConfigError, match=r"px4\.com_of_loss_t: expected a number in \[0, "):
            sitl.set_param("COM_OF_LOSS_T", 99.0)
        with pytest.raises(ConfigError, match=r"parameter COM_OF_LOSS_T: expected a finite number"):
            sitl.set_param("COM_OF_LOSS_T", math.nan)
        assert np.all(sitl.push(0.2).wind_ned_m_s == 0.0)
        assert sitl.set_wind(5.0, 0.0) == {"SIM_WIND_SPD": 5.0, "SIM_WIND_DIR": 0.0}
        wind = sitl.push(0.2).wind_ned_m_s
        assert wind[0] < -1.0 and abs(wind[1]) < 1e-9  # from the north: blows south
        with pytest.raises(ConfigError, match="SIM_WIND_SPD"):
            sitl.set_wind(-1.0)


def test_link_cut_drops_both_ways_for_its_simulated_duration():
    with start_sitl(SitlOptions(scenario="calm", clock="speed", speed=4.0)) as sitl:
        conn, _ = connect(sitl)
        start, end = sitl.fail_link(1.0)
        assert end == pytest.approx(start + 1.0)
        # sent during the cut: dropped, never applied
        conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 7.0, mav.MAV_PARAM_TYPE_REAL32)
        first_after = read_until(
            conn,  # what was on its way before the cut still arrives
            lambda m: m.get_type() == "ATTITUDE_QUATERNION" and m.time_boot_ms > round(start * 1e3),
        )
        assert first_after.time_boot_ms >= end * 1000 - 1
        assert sitl.param("MIS_TAKEOFF_ALT") == 2.5
        stats = sitl.stats
        assert stats["link_cut_tx_dropped"] > 0 and stats["link_cut_rx_dropped"] >= 1
        conn.close()


def test_lockstep_steps_through_a_link_cut_without_ack_timeouts():
    with start_sitl(SitlOptions(scenario="calm", clock="lockstep")) as sitl:
        conn, acker = connect(sitl)
        read_until(conn, lambda m: m.get_type() == "ATTITUDE_QUATERNION" and m.time_boot_ms >= 500)
        start, end = sitl.fail_link(2.0)  # the plant waits for an ack: it needs none now
        after = read_until(
            conn,  # the frame of the instant the cut began went out before it
            lambda m: m.get_type() == "ATTITUDE_QUATERNION" and m.time_boot_ms > round(start * 1e3),
        )
        assert after.time_boot_ms >= end * 1000 - 1
        assert sitl.stats.get("lockstep_ack_timeouts", 0) == 0
        conn.close()


def test_two_harnesses_run_side_by_side_on_their_own_ports():
    lockstep = SitlOptions(clock="lockstep")
    with start_sitl(lockstep) as a, start_sitl(lockstep) as b:
        ports = {a.client_port, a.plant_port, b.client_port, b.plant_port}
        assert len(ports) == 4
        assert a.client_url == f"udpin://127.0.0.1:{a.client_port}"
        assert a.mavlink_url == f"udpin:127.0.0.1:{a.client_port}"
        a.push(1.0)
        assert a.time_s == pytest.approx(1.0) and b.time_s == 0.0  # b waits for its acks
        b.push(0.5)
        assert b.time_s == pytest.approx(0.5) and a.time_s == pytest.approx(1.0)


def test_run_directory_is_removed_unless_kept(tmp_path):
    with start_sitl(SitlOptions(clock="lockstep"), run_dir=tmp_path / "ok") as sitl:
        sitl.push(0.1)
    assert not (tmp_path / "ok").exists()
    with pytest.raises(RuntimeError, match="boom") as failure:
        with start_sitl(SitlOptions(clock="lockstep"), run_dir=tmp_path / "bad") as sitl:
            sitl.push(0.1)
            raise RuntimeError("boom")
    assert (tmp_path / "bad" / "truth.npy").exists()
    assert f"dmrac_sitl run directory: {tmp_path / 'bad'}" in failure.value.__notes__
    with start_sitl(SitlOptions(clock="lockstep", keep_run_dir=True), run_dir=tmp_path / "kept"):
        pass
    assert (tmp_path / "kept" / "config.toml").exists()
    # no plant, nothing to keep: a bad config fails the start and leaves no directory
    (tmp_path / "none").mkdir()
    with pytest.raises(ConfigError, match=r"wind\.turbulence"):
        start_sitl(SitlOptions(overrides={"wind": {"turbulence": -2}}), run_dir=tmp_path / "none")
    assert not (tmp_path / "none").exists()
