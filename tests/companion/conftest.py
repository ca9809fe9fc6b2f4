"""Plant fixtures for the companion's closed-loop tests (lockstep over real UDP, or TCP)."""

from __future__ import annotations

from pathlib import Path

import pytest

from dmrac.companion.config import LOCKSTEP_PLANT, CompanionConfig
from dmrac.configtools import merge
from dmrac.net import free_tcp_port
from tests.support import free_udp_port, make_plant


@pytest.fixture
def plant_link(tmp_path: Path):
    """Start a plant (``calm`` scenario unless overridden) listening on a free UDP port (a
    TCP one with ``transport="tcp"``); returns (plant, companion config pointed at it).
    Stopped after the test."""
    started = []

    def start(
        scenario="calm", clock="lockstep", overrides=None, autopilot=None, transport="udp", **values
    ):
        port = free_tcp_port() if transport == "tcp" else free_udp_port()
        plant = make_plant(
            scenario,
            overrides=overrides or {},
            clock=clock,
            links=[f"{transport}in://127.0.0.1:{port}"],
            run_dir=tmp_path / "plant",
            autopilot=autopilot,
        )
        plant.start()
        started.append(plant)
        cfg = CompanionConfig().with_values(
            link__url=f"{transport}out://127.0.0.1:{port}",
            record__out_dir=str(tmp_path / "runs"),
            record__plots=False,
            **values,
        )
        if clock == "lockstep":  # seeded flights repeat: training rounds land on time
            cfg = CompanionConfig.from_dict(merge(cfg.to_dict(), LOCKSTEP_PLANT))
        return plant, cfg

    yield start
    for plant in started:
        plant.stop()
