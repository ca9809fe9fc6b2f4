"""``dmrac preflight``: the verdicts (pure checks) and the whole command against the plant
in lockstep over real UDP: good settings pass, each blocking setting blocks with its row,
and nothing on the vehicle changes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from pymavlink import mavutil

from dmrac.cli import main
from dmrac.companion.config import CompanionConfig
from dmrac.companion.preflight import checks
from dmrac.companion.preflight.checks import Observation, Verdict
from dmrac.companion.preflight.cli import preflight
from dmrac.companion.profiles import ARDUPILOT, PX4, VehicleIdentity
from dmrac.companion.record import Tlog
from dmrac.configtools import merge
from dmrac.protocols.mavlink import mavlink2
from tests.support import free_udp_port

PERIOD_S = 0.02
RC = mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
PX4_GOOD = {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 5, "NAV_RCL_ACT": 3, "COM_RC_IN_MODE": 4}


def verdicts(rows) -> dict[str, Verdict]:
    return {r.check: r.verdict for r in rows}


# -- the pure checks ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "check", "verdict"),
    [
        ({}, "COM_OF_LOSS_T", Verdict.OK),
        ({"COM_OF_LOSS_T": 0.0}, "COM_OF_LOSS_T", Verdict.BLOCK),
        ({"COM_OF_LOSS_T": 0.05}, "COM_OF_LOSS_T", Verdict.BLOCK),  # < 3 periods of 20 ms
        ({"COM_OF_LOSS_T": 5.0}, "COM_OF_LOSS_T", Verdict.WARN),
        ({"COM_OBL_RC_ACT": 6}, "COM_OBL_RC_ACT", Verdict.BLOCK),  # Terminate
        ({"COM_OBL_RC_ACT": 7}, "COM_OBL_RC_ACT", Verdict.BLOCK),  # Disarm
        ({"COM_OBL_RC_ACT": 0}, "COM_OBL_RC_ACT", Verdict.WARN),  # Position without sticks
        ({"COM_OBL_RC_ACT": 4}, "COM_OBL_RC_ACT", Verdict.OK),
        ({"NAV_RCL_ACT": 5}, "NAV_RCL_ACT", Verdict.BLOCK),
        ({"NAV_RCL_ACT": 6}, "NAV_RCL_ACT", Verdict.BLOCK),
        ({"NAV_RCL_ACT": 0}, "NAV_RCL_ACT", Verdict.WARN),
        ({"COM_RC_IN_MODE": 3}, "COM_RC_IN_MODE", Verdict.WARN),  # expects RC, none present
        ({"COM_OBL_RC_ACT": None}, "COM_OBL_RC_ACT", Verdict.WARN),  # not answered
    ],
)
def test_px4_failsafe_verdicts(changes, check, verdict):
    params = {k: v for k, v in {**PX4_GOOD, **changes}.items() if v is not None}
    rows = checks.check_px4_failsafes(Observation("x", params=params), PERIOD_S)
    assert verdicts(rows)[check] == verdict
    row = next(r for r in rows if r.check == check)
    assert (row.fix == "") == (verdict == Verdict.OK)


def test_px4_rc_mode_with_a_healthy_receiver_is_ok_and_position_fallback_is_named():
    obs = Observation("x", params={**PX4_GOOD, "COM_RC_IN_MODE": 3}, sensors_present=RC,
                      sensors_health=RC)  # fmt: skip
    assert verdicts(checks.check_px4_failsafes(obs, PERIOD_S))["COM_RC_IN_MODE"] == Verdict.OK
    obs = Observation("x", params={**PX4_GOOD, "COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2})
    row = next(r for r in checks.check_px4_failsafes(obs, PERIOD_S) if r.check == "COM_OBL_RC_ACT")
    assert "falls back to NAV_RCL_ACT (Return mode)" in row.fix


@pytest.mark.parametrize(
    ("params", "check", "verdict"),
    [
        ({"GUID_TIMEOUT": 0.5}, "GUID_TIMEOUT", Verdict.OK),
        ({"GUID_TIMEOUT": 0.02}, "GUID_TIMEOUT", Verdict.BLOCK),
        ({"GUID_TIMEOUT": 3.0}, "GUID_TIMEOUT", Verdict.WARN),  # ArduCopter's default
        ({"FS_GCS_ENABLE": 0}, "FS_GCS_ENABLE", Verdict.WARN),
        ({"FS_GCS_ENABLE": 5}, "FS_GCS_ENABLE", Verdict.OK),
        ({"GUID_OPTIONS": 8}, "GUID_OPTIONS", Verdict.OK),
        ({}, "GUID_OPTIONS", Verdict.WARN),
    ],
)
def test_ardupilot_failsafe_verdicts(params, check, verdict):
    rows = checks.check_ardupilot_failsafes(Observation("x", params=params), PERIOD_S, "vehicle")
    assert verdicts(rows)[check] == verdict


@pytest.mark.parametrize(
    ("value", "source", "verdict"),
    [(0.35, "autopilot", Verdict.OK), (None, "autopilot", Verdict.WARN),
     (0.95, "autopilot", Verdict.WARN), (0.35, "config", Verdict.OK),
     (0.6, "config", Verdict.WARN)],
)  # fmt: skip
def test_hover_thrust(value, source, verdict):
    assert checks.check_hover_thrust(PX4, value, source, 0.35).verdict == verdict
    assert checks.check_hover_thrust(ARDUPILOT, value, source, 0.35).check == "MOT_THST_HOVER"


def test_rates_round_trip_compute_and_disk_against_the_period():
    need = checks.needs(PX4, 0.0, 0.05, 20.0)  # PX4 streams itself: 1 / adaptive.dt = 20 Hz
    assert need.stream_hz["ATTITUDE_QUATERNION"] == 20.0
    counts = {"ATTITUDE_QUATERNION": 150, "HIGHRES_IMU": 20, "LOCAL_POSITION_NED": 0,
              "HEARTBEAT": 3, "SYS_STATUS": 15, "EXTENDED_SYS_STATE": 15}  # fmt: skip
    obs = Observation("x", window_s=3.0, counts=counts)
    by = verdicts(checks.check_rates(obs, need))
    assert by["rate ATTITUDE_QUATERNION"] == Verdict.OK  # 50 Hz
    assert by["rate HIGHRES_IMU"] == Verdict.BLOCK  # 6.7 Hz of 20
    assert by["rate LOCAL_POSITION_NED"] == Verdict.BLOCK  # off
    assert checks.control_period_s(obs, need) == pytest.approx(0.02)
    assert checks.needs(ARDUPILOT, 0.0, 0.05, 20.0).control_hz == 50.0  # asked for by default

    def rtt(ms, pings=None):
        o = Observation("x", rtt_s=[v * 1e-3 for v in ms])
        o.pings = len(ms) if pings is None else pings
        return checks.check_round_trip(o, PERIOD_S).verdict

    assert rtt([1.0] * 30) == Verdict.OK
    assert rtt([20.0] * 30) == Verdict.OK  # 10 ms one way of a 20 ms period
    assert rtt([30.0] * 30) == Verdict.WARN  # 15 ms one way
    assert rtt([10.0] * 29 + [60.0]) == Verdict.WARN  # the slowest over 2 periods
    assert rtt([50.0] * 30) == Verdict.BLOCK
    assert rtt([1.0] * 20, pings=30) == Verdict.WARN  # a third lost
    assert rtt([], pings=30) == Verdict.WARN  # no answer: unknown, not a block

    # a real-time autopilot whose answers wait 18 ms for its next send: the setpoint's way
    # comes from the answer's own stamp, against the clock offset the frames give
    offset_ns, down_ns, up_ns, wait_ns = 5_000_000_000, 3_000_000, 2_000_000, 18_000_000
    frames = [(20 * k, offset_ns + 20 * k * 1_000_000 + down_ns) for k in range(150)]
    pings = [offset_ns + 100_000_000 * k + 12_345 for k in range(30)]
    answers = [(ts1, ts1 - offset_ns + up_ns) for ts1 in pings]
    obs = Observation("x", rtt_s=[(up_ns + wait_ns + down_ns) * 1e-9] * 30, pings=30,
                      answers=answers, frames=frames)  # fmt: skip
    # the bound: the way up plus the fastest frame's way down (the offset cannot tell them)
    assert checks.link_s(obs) == pytest.approx([(up_ns + down_ns) * 1e-9] * 30)
    row = checks.check_round_trip(obs, PERIOD_S)  # RTT 23 ms, but at most 5 ms up: ok
    assert row.verdict == Verdict.OK and "frame down + setpoint up p50 5.0 ms" in row.value
    lockstep = [(20 * k, offset_ns + 2 * k * 1_000_000) for k in range(150)]  # 10x real time
    obs.frames = lockstep
    assert checks.link_s(obs) is None
    assert checks.check_round_trip(obs, PERIOD_S).verdict == Verdict.WARN  # 11.5 ms halved

    def compute(ms):
        return checks.check_compute(Observation("x", compute_ms=ms), PERIOD_S).verdict

    assert compute([1.0] * 100) == Verdict.OK
    assert compute([1.0] * 90 + [15.0] * 10) == Verdict.WARN
    assert compute([1.0] * 90 + [25.0] * 10) == Verdict.BLOCK
    assert compute([]) == Verdict.BLOCK

    def disk(free_mb, writable=True):
        o = Observation("x", link_bytes_per_s=20_000.0, free_bytes=int(free_mb * 1e6),
                        record_writable=writable, record_dir="runs")  # fmt: skip
        return checks.check_disk(o, need, PERIOD_S).verdict

    size_mb = checks.run_bytes(Observation("x", link_bytes_per_s=20_000.0), need, PERIOD_S) / 1e6
    assert disk(100 * size_mb) == Verdict.OK
    assert disk(5 * size_mb) == Verdict.WARN
    assert disk(1.5 * size_mb) == Verdict.BLOCK
    assert disk(1e6, writable=False) == Verdict.BLOCK


def test_readiness_and_identity():
    ready = Observation("x", prearm_ok=True, home=True, gps_fix_type=3, gps_satellites=10,
                        estimate=True)  # fmt: skip
    assert set(verdicts(checks.check_readiness(ready)).values()) == {Verdict.OK}
    waiting = Observation("x", prearm_ok=False, texts=["Preflight Fail: ekf2 missing data"])
    by = verdicts(checks.check_readiness(waiting))
    assert by["arming checks"] == by["home position"] == by["estimate"] == Verdict.BLOCK
    assert by["GPS"] == Verdict.WARN
    unknown = VehicleIdentity(mavlink2.MAV_AUTOPILOT_GENERIC, mavlink2.MAV_TYPE_QUADROTOR)
    rows = checks.check_autopilot(Observation("x", vehicle=unknown, profile_error="no profile"))
    assert verdicts(rows) == {"autopilot": Verdict.BLOCK, "version": Verdict.WARN}
    assert checks.describe_version((1 << 24) | (14 << 16) | (3 << 8) | 255) == "1.14.3 official"


# -- the whole command against the plant ---------------------------------------------------------


def _sent_by_companion(path):
    """The messages the companion sent, from a tlog of its link."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (msg := log.recv_match()) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191):
            out.append(msg)
    return out


#: the plant's PX4 passes its arming checks at once (as a PX4 that booted a while ago):
#: preflight is run before a flight, not seconds after the autopilot's boot
BOOTED = {"px4": {"home_s": 0.1, "ready_s": 0.2}}


def test_good_settings_pass_and_preflight_changes_nothing(plant_link, tmp_path):
    plant, cfg = plant_link(overrides=BOOTED)
    mode = plant.mode
    tlog = Tlog(tmp_path / "preflight.tlog")
    obs, rows = preflight(cfg, seconds=2.0, tlog=tlog)
    tlog.close()
    by = verdicts(rows)
    assert Verdict.BLOCK not in by.values(), [r for r in rows if r.verdict == Verdict.BLOCK]
    for check in ("autopilot", "version", "COM_OF_LOSS_T", "MPC_THR_HOVER", "round trip",
                  "arming checks", "home position", "GPS", "estimate", "control step",
                  "rate ATTITUDE_QUATERNION", "rate LOCAL_POSITION_NED"):  # fmt: skip
        assert by[check] == Verdict.OK, check
    assert obs.counts["ATTITUDE_QUATERNION"] == pytest.approx(100, abs=2)  # 50 Hz over 2 s
    assert obs.params["MPC_THR_HOVER"] == pytest.approx(0.3502, abs=1e-3)
    assert len(obs.rtt_s) == obs.pings > 10
    # read-only: nothing armed, no mode asked for, no parameter set, no setpoint
    assert not plant.armed and plant.mode == mode
    assert plant.stats.get("params_set", 0) == 0 and plant.stats.get("setpoints", 0) == 0
    sent = _sent_by_companion(tmp_path / "preflight.tlog")
    kinds = {m.get_type() for m in sent}
    assert kinds <= {"HEARTBEAT", "COMMAND_LONG", "PARAM_REQUEST_READ", "TIMESYNC"}, kinds
    commands = {m.command for m in sent if m.get_type() == "COMMAND_LONG"}
    assert commands == {mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_REQUEST_MESSAGE}


@pytest.mark.parametrize(
    ("overrides", "blocked"),
    [
        ({"px4": {"com_of_loss_t": 0.0}}, {"COM_OF_LOSS_T"}),
        ({"telemetry": {"local_position_ned": 0.0}}, {"rate LOCAL_POSITION_NED", "estimate"}),
        ({"telemetry": {"highres_imu": 0.0}}, {"rate HIGHRES_IMU"}),
        ({"telemetry": {"sys_status": 0.0}}, {"rate SYS_STATUS", "arming checks"}),
    ],
)
def test_each_blocking_setting_blocks_with_its_row(plant_link, capsys, overrides, blocked):
    plant, cfg = plant_link(overrides=merge(BOOTED, overrides))
    code = main(["preflight", "--connect", cfg.link.url, "--seconds", "1.5", "--json"])
    out, err = capsys.readouterr()
    report = json.loads(out)
    assert code == 1
    assert set(report["blocking"]) == blocked
    assert report["ok"] is False and report["profile"] == "px4"
    assert err.splitlines() == [
        line for line in err.splitlines() if line.startswith("dmrac preflight: blocks: ")
    ]
    assert {line.split(": ")[2] for line in err.splitlines()} == blocked


def test_the_command_exits_0_with_a_table_and_2_without_an_autopilot(plant_link, tmp_path):
    plant, cfg = plant_link(overrides=BOOTED)
    done = subprocess.run(
        [sys.executable, "-m", "dmrac", "preflight", "--connect", cfg.link.url,
         "--seconds", "1"], capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"dmrac preflight: {cfg.link.url}\n")
    assert "result: 0 blocking" in done.stdout and "nothing blocks a flight" in done.stdout
    assert done.stderr == ""
    config = tmp_path / "c.toml"
    config.write_text("[session]\nconnect_timeout_s = 1.0\n")
    done = subprocess.run(
        [sys.executable, "-m", "dmrac", "preflight", "--config", str(config),
         "--connect", f"udpout://127.0.0.1:{free_udp_port()}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.startswith("dmrac preflight: error: no HEARTBEAT from an autopilot")
    assert len(done.stderr.strip().splitlines()) == 1


def test_ardupilot_personality_reads_the_guided_failsafes(tmp_path):
    from dmrac.plant_sitl import Plant, load_scenario

    port = free_udp_port()
    plant = Plant(load_scenario("calm"), links=[f"udpin://127.0.0.1:{port}"],
                  clock="lockstep", autopilot="ardupilot")  # fmt: skip
    plant.start()
    try:
        cfg = CompanionConfig().with_values(
            link__url=f"udpout://127.0.0.1:{port}", record__out_dir=str(tmp_path / "runs")
        )
        obs, rows = preflight(cfg, seconds=2.0)
    finally:
        plant.stop()
    by = verdicts(rows)
    assert obs.profile is ARDUPILOT
    for check in ("GUID_TIMEOUT", "FS_GCS_ENABLE", "GUID_OPTIONS", "MOT_THST_HOVER"):
        assert check in by
    assert by["rate ATTITUDE_QUATERNION"] == Verdict.OK  # asked for with SET_MESSAGE_INTERVAL
    assert not plant.armed
