"""The example systemd unit and the config it reads: the unit verifies, its commands run
as written (preflight, then the flight) against the plant, and its stop (the unit's
KillSignal to the process its KillMode names) ends the flight safely within its
TimeoutStopSec; run records rotate by count and size."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from dmrac.companion.config import load
from dmrac.companion.record import rotate
from dmrac.protocols.px4 import FlightMode
from tests.support import run_events, wait_until_climbing

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
UNIT = EXAMPLES / "dmrac-fly.service"
SERVICE_CONFIG = EXAMPLES / "service.toml"
INSTALLED_DMRAC = "/opt/dmrac/venv/bin/dmrac"
INSTALLED_CONFIG = "/etc/dmrac/service.toml"
CLIMB_M = 0.5


def unit_entries(path: Path = UNIT) -> dict[str, dict[str, list[str]]]:
    """section -> key -> values (a key may repeat, as Environment= does)."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = out.setdefault(line.strip("[]"), {})
        else:
            key, _, value = line.partition("=")
            section.setdefault(key, []).append(value)
    return out


def command(line: str, config: Path) -> list[str]:
    """A unit's Exec line as it runs here: this interpreter, the test's config."""
    argv = shlex.split(line)
    assert argv[0] == INSTALLED_DMRAC
    return [sys.executable, "-m", "dmrac", *(str(config) if a == INSTALLED_CONFIG else a
                                             for a in argv[1:])]  # fmt: skip


def test_the_unit_verifies_and_reads_the_example_config(tmp_path):
    service = unit_entries()["Service"]
    assert service["ExecStart"] == [f"{INSTALLED_DMRAC} fly --config {INSTALLED_CONFIG}"]
    assert service["Restart"] == ["no"] and "Install" in unit_entries()
    assert "WantedBy" not in unit_entries()["Install"]  # a start is a take-off: never at boot
    cfg = load(SERVICE_CONFIG)
    state = Path("/var/lib") / service["StateDirectory"][0]
    assert Path(cfg.record.out_dir).parent == state == Path(service["WorkingDirectory"][0])
    assert cfg.record.log_events and cfg.record.keep_runs > 0 and cfg.record.keep_mb > 0
    assert cfg.controller.frozen_checkpoint.startswith(str(state))
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed here")
    dmrac = Path(sys.executable).with_name("dmrac")
    local = tmp_path / UNIT.name
    local.write_text(UNIT.read_text().replace(INSTALLED_DMRAC, str(dmrac)))
    done = subprocess.run(["systemd-analyze", "verify", str(local)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip() == "", done.stderr


def _frozen_checkpoint(path: Path) -> Path:
    from dmrac.adaptive.checkpoint import save_checkpoint
    from dmrac.companion.inner_loop import FlightController

    cfg = load(SERVICE_CONFIG).with_values(controller__frozen_checkpoint="", adaptive__frozen=True)
    controller = FlightController(cfg, cfg.vehicle.hover_thrust)
    try:
        return save_checkpoint(path, controller.dmrac, cfg.controller.adaptive_inputs)
    finally:
        controller.close()


@pytest.mark.slow
def test_the_units_stop_ends_the_flight_safely(plant_link, tmp_path):
    # preflight and the flight: two clients; the plant booted a while ago (arming checks pass)
    plant, cfg = plant_link(clock="realtime", overrides={"px4": {"home_s": 0.1, "ready_s": 0.2}})
    runs = tmp_path / "runs"
    for i in range(3):  # earlier runs, beyond the rotation's count
        (runs / f"20260101-00000{i}-dmrac-hover").mkdir(parents=True)
        (runs / f"20260101-00000{i}-dmrac-hover" / "config.toml").write_text("")
    (runs / "notes").mkdir()  # not a run: never deleted
    config = tmp_path / "service.toml"
    text = SERVICE_CONFIG.read_text()
    text = text.replace('"serial:///dev/ttyAMA0:921600"', f'"{cfg.link.url}"')
    text = text.replace('"/var/lib/dmrac/runs"', f'"{runs}"')
    text = text.replace(
        '"/var/lib/dmrac/dmrac.ckpt"', f'"{_frozen_checkpoint(tmp_path / "n.ckpt")}"'
    )
    text = text.replace("keep_runs = 50", "keep_runs = 2")
    config.write_text(text)
    service = unit_entries()["Service"]

    pre = subprocess.run(command(service["ExecStartPre"][0], config), capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert pre.returncode == 0, pre.stdout + pre.stderr
    assert "nothing blocks a flight" in pre.stdout

    env = dict(os.environ)
    env.update(v.split("=", 1) for v in service["Environment"])
    proc = subprocess.Popen(command(service["ExecStart"][0], config), env=env,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    try:
        wait_until_climbing(plant, proc, CLIMB_M)
        assert service["KillMode"] == ["mixed"]  # the signal goes to the main process alone
        proc.send_signal(getattr(signal, service["KillSignal"][0]))
        _, err = proc.communicate(timeout=float(service["TimeoutStopSec"][0]))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert plant.mode == FlightMode.HOLD and plant.armed  # holding in the air, not dropped
    journal = err.splitlines()
    assert any("phase ARM -> OFFBOARD" in line for line in journal)  # log_events: live lines
    assert any(line.endswith("signal: requested HOLD, stream stopped") for line in journal)
    assert journal[-1].startswith("dmrac fly: signal: dmrac on hover")
    kept = sorted(p.name for p in runs.iterdir())
    assert len(kept) == 3 and kept[0] == "20260101-000002-dmrac-hover" and "notes" in kept
    (run_dir,) = [runs / n for n in kept if n != "notes" and not n.startswith("20260101-")]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["outcome"] == "signal"
    events = run_events(run_dir)
    assert "record rotation: deleted 20260101-000000-dmrac-hover" in events


def _run(parent: Path, name: str, size: int) -> Path:
    path = parent / name
    path.mkdir(parents=True)
    (path / "config.toml").write_text("")
    (path / "steps.npz").write_bytes(b"\0" * size)
    return path


def test_rotation_by_count_and_by_size_keeps_the_current_run_and_other_files(tmp_path):
    old = [_run(tmp_path, f"20260101-00000{i}-baseline-circle", 400_000) for i in range(5)]
    current = _run(tmp_path, "20260102-000000-baseline-circle", 0)
    (tmp_path / "20250101-000000-no-config").mkdir()  # no config.toml: not a run
    (tmp_path / "README").write_text("keep")
    assert rotate(tmp_path, keep_runs=4, keep_mb=0.0, current=current) == old[:2]
    assert rotate(tmp_path, keep_runs=0, keep_mb=0.5, current=current) == old[2:4]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [old[4].name, current.name, "20250101-000000-no-config", "README"]
    )
    assert rotate(tmp_path, keep_runs=1, keep_mb=0.0, current=current) == [old[4]]
    assert current.exists()
