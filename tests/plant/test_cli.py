"""``dmrac sitl`` as a user runs it: a subprocess seen by a pymavlink client, stopped by
SIGINT with its record flushed; bad arguments give one clear line and exit code 2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from pymavlink import mavutil

from dmrac.plant_sitl.model import TRUTH_COLUMNS
from tests.support import Client, free_udp_port


def sitl(*args: str, **kwargs) -> subprocess.Popen:
    # faulthandler: a process that does not stop can be made to print where its threads are
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "dmrac", "sitl", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kwargs,
    )


def interrupt(proc: subprocess.Popen, timeout_s: float) -> int:
    """SIGINT, then its exit code; a process still running after ``timeout_s`` fails the
    test with its threads' tracebacks (SIGABRT under faulthandler)."""
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        _, stderr = proc.communicate(timeout=STOP_TIMEOUT_S)
        raise AssertionError(f"dmrac sitl ran on {timeout_s} s after SIGINT:\n{stderr}") from None


#: generous bounds on waiting for the process (a loaded machine is slow, not wrong)
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 60.0


@pytest.mark.timeout(240)
def test_sitl_is_seen_by_a_client_and_stops_cleanly_on_sigint(tmp_path):
    port = free_udp_port()
    run_dir = tmp_path / "run"
    proc = sitl("--link", f"udpin://127.0.0.1:{port}", "--scenario", "calm", "--out", str(run_dir))
    try:
        line = proc.stdout.readline()
        assert f"listening on udpin://127.0.0.1:{port}" in line and str(run_dir) in line
        client = Client(port)
        hb = client.wait_heartbeat(timeout=START_TIMEOUT_S)
        assert hb.autopilot == 12 and hb.type == 2
        ack = client.command(400, 1)  # arm (refused: not ready yet), so the record has a command
        assert ack is not None and ack.result == 1
        # 1 s of simulated time (the real-time clock lags on a slow machine)
        first = client.wait_for("ATTITUDE_QUATERNION", timeout=START_TIMEOUT_S)
        later = client.wait_for(
            "ATTITUDE_QUATERNION",
            lambda m: m.time_boot_ms > first.time_boot_ms + 1000,
            START_TIMEOUT_S,
        )
        assert later is not None, "the plant's clock stood still"
        client.close()
        rc = interrupt(proc, STOP_TIMEOUT_S)
    finally:
        proc.kill()
    stderr = proc.stderr.read()
    assert rc == 0, stderr
    assert "Traceback" not in stderr
    truth = np.load(run_dir / "truth.npy")
    assert truth.shape[1] == len(TRUTH_COLUMNS) and truth.shape[0] > 400  # > 1 s at >= 400 Hz
    assert np.all(np.diff(truth[:, 0]) > 0)
    stats = json.loads((run_dir / "stats.json").read_text())
    assert stats["commands"] >= 1 and stats["sim_time_s"] > 1.0
    config = tomllib.loads((run_dir / "config.toml").read_text())
    assert config["px4"]["com_of_loss_t"] == 1.0 and config["wind"]["mean_speed_m_s"] == 0.0
    log = mavutil.mavlink_connection(str(run_dir / "telemetry.tlog"))
    kinds = set()
    while (msg := log.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "ATTITUDE_QUATERNION", "COMMAND_LONG", "COMMAND_ACK"} <= kinds


@pytest.mark.timeout(180)
def test_sitl_autopilot_ardupilot_speaks_arducopter(tmp_path):
    port = free_udp_port()
    proc = sitl(
        "--link", f"udpin://127.0.0.1:{port}", "--autopilot", "ardupilot", "--out", str(tmp_path)
    )
    try:
        line = proc.stdout.readline()
        assert "(ardupilot, default, " in line, line
        client = Client(port)
        hb = client.wait_heartbeat(timeout=20.0)
        assert hb.autopilot == 3 and hb.type == 2 and hb.custom_mode == 0  # STABILIZE
        assert client.wait_for("ATTITUDE", timeout=1.0) is None  # nothing streamed until asked
        client.close()
        assert interrupt(proc, STOP_TIMEOUT_S) == 0
    finally:
        proc.kill()


@pytest.mark.timeout(60)
def test_duration_runs_flat_out_and_exits(tmp_path):
    run_dir = tmp_path / "run"
    link = f"udpout://127.0.0.1:{free_udp_port()}"
    proc = sitl("--link", link, "--speed", "inf", "--duration", "5", "--out", str(run_dir))
    out, err = proc.communicate(timeout=50)
    assert proc.returncode == 0, err
    assert f"sending to {link}" in out
    assert np.load(run_dir / "truth.npy")[-1, 0] >= 5.0


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--scenario", "nope"], "unknown scenario 'nope'; known scenarios: calm, default, paper"),
        (["--config", "/nonexistent/plant.toml"], "config file '/nonexistent/plant.toml'"),
        (["--config", "{bad}"], "wind.mean_speed_m_s: expected a number"),
        (["--config", "{unknown}"], "px4.com_of_los_t: unknown key"),
        (["--link", "udpin://127.0.0.1:99999"], "port 99999 out of range"),
        (["--lockstep", "--speed", "2"], "--speed and --lockstep exclude each other"),
        (["--config", "{badtype}"], "autopilot.type: expected one of 'px4', 'ardupilot'"),
    ],
)
def test_bad_arguments_give_one_clear_line_and_exit_code_2(tmp_path, args, expected):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wind]\nmean_speed_m_s = -3.0\n")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[px4]\ncom_of_los_t = 1.0\n")
    badtype = tmp_path / "badtype.toml"
    badtype.write_text('[autopilot]\ntype = "inav"\n')
    args = [a.format(bad=bad, unknown=unknown, badtype=badtype) for a in args]
    proc = sitl(*args, "--out", str(tmp_path / "run"))
    out, err = proc.communicate(timeout=50)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dmrac sitl: error: "), err
    assert expected in lines[0]
    assert not (tmp_path / "run").exists()  # no run directory for a run that never started


@pytest.mark.timeout(180)
def test_sitl_stops_on_sigint_even_when_started_with_it_ignored(tmp_path):
    """As a background job of a non-interactive shell (``dmrac sitl &`` in a script) starts:
    SIGINT ignored, which Python would keep."""
    port = free_udp_port()
    proc = sitl(
        "--link",
        f"udpin://127.0.0.1:{port}",
        "--out",
        str(tmp_path),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        proc.stdout.readline()
        client = Client(port)
        client.wait_heartbeat(timeout=START_TIMEOUT_S)
        client.close()
        assert interrupt(proc, STOP_TIMEOUT_S) == 0
    finally:
        proc.kill()
    assert (tmp_path / "stats.json").exists()  # stopped through the plant's own stop
