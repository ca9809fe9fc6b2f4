"""MAVLink 2 signing between the companion (pymavlink backend) and the plant, in lockstep
over real UDP: a signed flight, and every mismatch refused before anything is armed with
the reason said (no silent failsafe); preflight's signing row; MAVSDK refused a key."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from dmrac.companion.link import SigningError
from dmrac.companion.preflight.checks import Verdict
from dmrac.companion.preflight.cli import preflight
from dmrac.companion.runner import fly
from dmrac.errors import ConfigError
from tests.support import truth_of

HOVER = {"trajectory__name": "hover", "trajectory__duration_s": 3.0, "controller__name": "baseline"}


@pytest.fixture
def keys(tmp_path):
    """``keys(name)`` -> the path of a fresh 32-byte key file (mode 600)."""

    def make(name: str, mode: int = 0o600) -> str:
        path = tmp_path / f"{name}.key"
        path.write_bytes(os.urandom(32))
        os.chmod(path, mode)
        return str(path)

    return make


def _signing_stats(plant) -> dict:
    return {k: v for k, v in plant.stats.items() if k.startswith("signing")}


def test_a_signed_flight_completes_and_every_message_both_ways_is_signed(plant_link, keys):
    key = keys("vehicle")
    signed = {"link": {"signing_key": key}}
    plant, cfg = plant_link(overrides=signed, link__signing_key=key, **HOVER)
    record = fly(cfg, scenario="calm", truth=truth_of(plant))
    stats = _signing_stats(plant)
    verdicts = record.summary["signing"]["verdicts"]
    print(f"plant: {stats}; companion: {verdicts}")
    assert record.summary["outcome"] == "completed"
    assert stats["signing_accepted"] > 500  # setpoints, ticks, commands, heartbeats
    assert stats.get("signing_rejected", 0) == 0
    assert verdicts["accepted"] > 1000 and set(verdicts) == {"accepted"}
    events = [e for _, e in record.result.events]
    assert f"MAVLink 2 signing: on (key {key}, link id 0)" in " ".join(events)
    assert not plant.armed


def test_an_unsigned_companion_is_refused_before_arming_not_left_to_a_failsafe(plant_link, keys):
    plant, cfg = plant_link(overrides={"link": {"signing_key": keys("vehicle")}}, **HOVER)
    with pytest.raises(SigningError, match="signs its messages .* ignores our unsigned ones"):
        fly(cfg, scenario="calm", truth=truth_of(plant))
    stats = _signing_stats(plant)
    print(stats)
    assert stats["signing_rejected.unsigned"] > 0
    assert stats["signing_rejected_commands"] > 0  # its stream requests, never acknowledged
    assert stats.get("signing_accepted", 0) == 0
    assert not plant.armed and plant.sim.time_s == 0.0  # lockstep never got its first ack


def test_a_companion_with_another_key_is_refused_at_the_first_heartbeats(plant_link, keys):
    plant, cfg = plant_link(
        overrides={"link": {"signing_key": keys("vehicle")}},
        link__signing_key=keys("other"),
        **HOVER,
    )
    with pytest.raises(SigningError, match="signs its messages with another key"):
        fly(cfg, scenario="calm")
    assert not plant.armed


def test_a_signing_companion_refuses_an_autopilot_that_does_not_sign(plant_link, keys):
    plant, cfg = plant_link(link__signing_key=keys("companion"), **HOVER)
    with pytest.raises(SigningError, match="does not sign its messages"):
        fly(cfg, scenario="calm")
    assert not plant.armed


def test_preflight_has_a_signing_row(plant_link, keys):
    key = keys("vehicle")
    plant, cfg = plant_link(overrides={"link": {"signing_key": key}}, link__signing_key=key)
    _, rows = preflight(cfg, 1.0)
    row = next(r for r in rows if r.check == "signing")
    assert row.verdict == Verdict.OK and "autopilot messages verified" in row.value
    plant2, unsigned = plant_link(overrides={"link": {"signing_key": key}})
    _, rows = preflight(unsigned, 1.0)
    assert [r.check for r in rows] == ["autopilot", "signing"]
    assert rows[1].verdict == Verdict.BLOCK and "give its key" in rows[1].fix


def test_the_command_line_refuses_an_open_key_file_and_mavsdk_with_a_key(keys, tmp_path):
    def fly_cli(*args):
        return subprocess.run(
            [sys.executable, "-m", "dmrac", "fly", "--connect", "udpout://127.0.0.1:9", *args],
            capture_output=True,
            text=True,
            timeout=120,
        )

    open_key = keys("open", mode=0o640)
    proc = fly_cli("--signing-key", open_key, "--out", str(tmp_path / "runs"))
    assert proc.returncode == 2
    assert f"signing key {open_key}: mode 0640 lets group or others read" in proc.stderr
    proc = fly_cli("--signing-key", keys("good"), "--backend", "mavsdk")
    assert proc.returncode == 2
    assert "the MAVSDK backend cannot sign (MAVSDK has no MAVLink 2 signing)" in proc.stderr
    assert not (tmp_path / "runs").exists()  # refused before any run directory


def test_the_config_refuses_a_key_with_the_mavsdk_backend():
    from dmrac.companion.config import LinkConfig

    with pytest.raises(ConfigError, match="link.signing_key: the MAVSDK backend cannot sign"):
        LinkConfig(backend="mavsdk", signing_key="/etc/dmrac/mavlink.key")
