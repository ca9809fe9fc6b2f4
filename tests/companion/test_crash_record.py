"""Crash-safe records: a ``dmrac fly`` killed with SIGKILL mid-flight (against the lockstep
plant over real UDP) leaves a run directory whose tlog reads to the end and whose step
record reaches to within 1 s of the kill; ``dmrac report`` rebuilds its summary (outcome
``interrupted``) and plots. Readers tolerate a record cut short anywhere."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink import mavutil

from dmrac.companion.phases import Phase
from dmrac.companion.record import (
    EVENT_STREAM,
    STEP_STREAM,
    Recorder,
    read_event_stream,
    read_step_stream,
    rows_table,
)
from dmrac.companion.report import rebuild
from dmrac.companion.runner import fly
from tests.support import truth_of

KILL_AT_S = 18.0  # plant time, in the fly phase (the PX4 personality arms at 5 s; flying by ~13 s)
#: the record must reach this close [s] to the kill (the issue's bound)
RECORD_LAG_S = 1.0


def _tlog_messages(path):
    """Every message of a tlog, read to its end with pymavlink's own reader."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (msg := log.recv_match()) is not None:
        out.append(msg)
    return out


@pytest.mark.timeout(180)
def test_sigkill_mid_flight_leaves_a_record_to_within_1_s_and_report_rebuilds_it(
    plant_link, tmp_path
):
    plant, cfg = plant_link()
    config = tmp_path / "fly.toml"
    config.write_text("[trajectory]\nname = 'circle'\nlaps = 2.0\n")
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "dmrac", "fly", "--connect", cfg.link.url]
        + ["--controller", "baseline", "--config", str(config), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120.0
        while plant.sim.time_s < KILL_AT_S:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the flight never got that far"
            time.sleep(0.01)
        t_kill = plant.sim.time_s
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    plant.stop()
    (run_dir,) = out.iterdir()
    assert json.loads((run_dir / "summary.json").read_text())["outcome"] == "interrupted"
    assert not (run_dir / "steps.npz").exists()  # the flight's end never came

    names, data = read_step_stream(run_dir / STEP_STREAM)
    t = data[:, names.index("t_s")]
    print(f"killed at {t_kill:.2f} s, last step row {t[-1]:.2f} s, {len(t)} rows")
    assert t[-1] >= t_kill - RECORD_LAG_S
    assert np.all(np.diff(t) > 0)
    assert (data[:, names.index("phase")] == float(Phase.FLY)).sum() > 100
    events = [text for _, text in read_event_stream(run_dir / EVENT_STREAM)]
    assert "phase CLIMB -> FLY" in events

    messages = _tlog_messages(run_dir / "companion.tlog")
    frames = [m.time_boot_ms / 1000 for m in messages if m.get_type() == "ATTITUDE_QUATERNION"]
    assert frames[-1] >= t_kill - RECORD_LAG_S
    assert {"HEARTBEAT", "SET_ATTITUDE_TARGET", "COMMAND_LONG"} <= {m.get_type() for m in messages}
    tlog = (run_dir / "companion.tlog").read_bytes()
    for cut in (3, 17, 40):  # a last message cut short, as a kill mid-write leaves it
        (tmp_path / "cut.tlog").write_bytes(tlog[:-cut])
        assert len(messages) - 2 <= len(_tlog_messages(tmp_path / "cut.tlog")) <= len(messages)

    report = subprocess.run(
        [sys.executable, "-m", "dmrac", "report", str(run_dir), "--truth", str(tmp_path / "plant")],
        capture_output=True,
        text=True,
        timeout=120.0,
    )
    assert report.returncode == 0, report.stderr
    assert report.stderr.startswith("interrupted: baseline on circle")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "interrupted"
    assert summary["steps"] == len(t) and summary["fly_end_s"] is None
    flying = data[:, names.index("phase")] == float(Phase.FLY)
    assert summary["fly_start_s"] == t[flying][0]
    assert summary["error_source"] == "truth"
    assert summary["rms_position_error_m"] < 0.3  # it was flying the circle when killed
    assert summary["supervisor"] == {"fallbacks": 0, "events": []}
    assert len(np.load(run_dir / "steps.npz")["data"]) == len(t)
    assert (run_dir / "trajectory.png").stat().st_size > 1000
    assert (run_dir / STEP_STREAM).exists()  # the raw record stays


@pytest.mark.timeout(120)
def test_a_finished_flight_keeps_no_stream_and_report_reproduces_its_summary(plant_link):
    plant, cfg = plant_link(
        trajectory__name="hover", trajectory__duration_s=3.0, controller__name="baseline"
    )
    record = fly(cfg, truth=truth_of(plant))
    run_dir = record.run_dir
    assert not (run_dir / STEP_STREAM).exists() and not (run_dir / EVENT_STREAM).exists()
    assert record.summary["outcome"] == "completed"
    rebuilt = rebuild(run_dir, plots=False)
    assert rebuilt == record.summary


def _recorded_stream(tmp_path, rows):
    recorder = Recorder(tmp_path / "run", {"controller": {"name": "baseline"}}, tlog=False)
    events = []
    recorder.watch_events(events)
    for i, row in enumerate(rows):
        if i % 7 == 0:
            events.append((row["t_s"], f"event {i}"))
        recorder.step(row)
    recorder._close_streams()  # what a kill after the last flush leaves
    return recorder.dir


def test_readers_take_every_whole_row_of_a_stream_cut_short_anywhere(tmp_path):
    rows = []
    for i in range(40):  # three shapes, as the phases give
        row = {"t_s": i * 0.02, "phase": float(1 + i // 15)}
        if i >= 15:
            row["ctl_e_norm"] = float(i)
        if i >= 30:
            row["cmd_thrust"] = 0.5
        rows.append(row)
    run_dir = _recorded_stream(tmp_path, rows)
    whole_names, whole = read_step_stream(run_dir / STEP_STREAM)
    expected_names, expected = rows_table(rows)
    assert whole_names == expected_names
    np.testing.assert_array_equal(whole, expected)
    stream = (run_dir / STEP_STREAM).read_bytes()
    events = (run_dir / EVENT_STREAM).read_bytes()
    assert read_event_stream(run_dir / EVENT_STREAM) == [
        (rows[i]["t_s"], f"event {i}") for i in range(0, 40, 7)
    ]
    cut = tmp_path / "cut"
    counts = []
    for size in range(len(stream) - 1, 13, -37):
        (cut / STEP_STREAM).parent.mkdir(exist_ok=True)
        (cut / STEP_STREAM).write_bytes(stream[:size])
        names, data = read_step_stream(cut / STEP_STREAM)
        counts.append(len(data))
        np.testing.assert_array_equal(data, expected[: len(data), : len(names)])
    assert counts == sorted(counts, reverse=True) and counts[0] == len(rows) - 1
    for size in range(1, len(events)):
        (cut / EVENT_STREAM).write_bytes(events[:size])
        got = read_event_stream(cut / EVENT_STREAM)
        assert got == read_event_stream(run_dir / EVENT_STREAM)[: len(got)]
