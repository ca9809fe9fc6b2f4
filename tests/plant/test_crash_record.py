"""The plant's record survives a SIGKILL of ``dmrac sitl``: truth.npy loads with its rows to
within 1 s of simulated time before the kill, and telemetry.tlog reads to its end."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest
from pymavlink import mavutil

from dmrac.plant_sitl.model import TRUTH_COLUMNS
from tests.support import Client, free_udp_port

RUN_FOR_S = 3.0  # simulated time the client sees before the kill
#: the record must reach this close [s] to the kill (the issue's bound)
RECORD_LAG_S = 1.0


@pytest.mark.timeout(120)
def test_sigkill_leaves_truth_and_tlog_readable_to_within_1_s(tmp_path):
    port = free_udp_port()
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "dmrac", "sitl", "--lockstep", "--scenario", "calm"]
        + ["--link", f"udpin://127.0.0.1:{port}", "--out", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert "listening on" in proc.stdout.readline()
        client = Client(port)
        client.wait_heartbeat(timeout=60.0)
        client.command(400, 1)  # arm: the record has something to show
        last = client.run_for(RUN_FOR_S)  # acks drive the lockstep plant this far
        t_seen = last.time_boot_ms / 1000
        proc.send_signal(signal.SIGKILL)  # nothing acks the frame after it: time stands
        proc.wait(timeout=30.0)
        client.close()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    truth = np.load(run_dir / "truth.npy")
    assert truth.shape[1] == len(TRUTH_COLUMNS)
    print(f"killed at {t_seen:.2f} s, truth to {truth[-1, 0]:.3f} s ({len(truth)} rows)")
    assert truth[-1, 0] >= t_seen - RECORD_LAG_S
    assert np.all(np.diff(truth[:, 0]) > 0)
    log = mavutil.mavlink_connection(str(run_dir / "telemetry.tlog"), dialect="common")
    frames = []
    while (msg := log.recv_match()) is not None:
        if msg.get_type() == "ATTITUDE_QUATERNION":
            frames.append(msg.time_boot_ms / 1000)
    assert frames and frames[-1] >= t_seen - RECORD_LAG_S
