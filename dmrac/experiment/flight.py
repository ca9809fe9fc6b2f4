"""One experiment run: its own plant and companion, closed loop over UDP on loopback, lockstep.

A :class:`FlightSpec` is plain data (it crosses a process boundary); :func:`fly_one` starts
the plant in a thread of the calling process on a free port, flies the companion with
:func:`dmrac.companion.runner.fly`, and returns the run's metrics computed from the plant's
TRUE states. A DMRAC run can leave a checkpoint of its network (``checkpoint_out``), taken
at the end of the fly phase so that the frozen run flies what the figure-8 taught (not the
landing), and its per-round losses (``rounds.json``); a frozen run starts from
``checkpoint_in``.
"""

from __future__ import annotations

import json
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: attempts to find a free port when another process took the one we were given
PORT_ATTEMPTS = 5


@dataclass(frozen=True)
class FlightSpec:
    """What to fly: ``controller`` is the result's name (e.g. ``dmrac_frozen_circle``),
    ``companion`` the companion config as a dict (sections), ``scenario`` the plant's."""

    controller: str
    variant: str
    seed: int
    trajectory: str
    scenario: str
    companion: dict[str, Any]
    run_dir: Path
    metrics_skip_s: float
    checkpoint_in: Path | None = None
    checkpoint_out: Path | None = None


@dataclass
class FlightResult:
    """``flew_trajectory``: the fly phase ran its whole duration (the session sets its end
    only then); a run that did not is left out of the statistics. ``error``: what stopped
    the session, if anything did (a failed landing after a full fly phase still counts)."""

    controller: str
    variant: str
    seed: int
    run_dir: Path
    outcome: str
    flew_trajectory: bool
    wall_s: float
    metrics: dict[str, float]
    learning: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_plant(spec: FlightSpec):
    from dmrac.errors import UserError
    from dmrac.plant_sitl import Plant, load_scenario

    for attempt in range(PORT_ATTEMPTS):
        port = _free_port()
        plant = Plant(
            load_scenario(spec.scenario),
            links=[f"udpin://127.0.0.1:{port}"],
            clock="lockstep",
            seed=spec.seed,
        )
        try:
            plant.start()
        except UserError:  # the port was taken between probing and binding
            if attempt == PORT_ATTEMPTS - 1:
                raise
            continue
        return plant, port
    raise AssertionError("unreachable")


def _learning(core) -> dict[str, Any]:
    """What the DMRAC buffer and trainer did (empty for the other controllers)."""
    if not hasattr(core, "round_log"):
        return {}
    internals = core.internals()
    return {
        "buffer_size": int(internals["buffer_size"]),
        "buffer_pending": int(internals["buffer_pending"]),
        "rounds_published": int(core.rounds_published),
        "max_publish_jump": float(core.max_jump),
        "trainer_errors": int(internals["trainer_errors"]),
        "candidates_overflow": int(core.candidates_overflow),
        "last_error": core.last_error,
    }


def fly_one(spec: FlightSpec) -> FlightResult:
    """Fly ``spec`` and return its metrics; the run directory holds the full record."""
    import numpy as np

    from dmrac.adaptive.checkpoint import load_checkpoint, save_checkpoint
    from dmrac.companion.config import CompanionConfig
    from dmrac.companion.inner_loop import FlightController
    from dmrac.companion.runner import fly
    from dmrac.companion.session import Phase
    from dmrac.experiment.metrics import run_metrics
    from dmrac.plant_sitl.model import TRUTH_COLUMNS

    wall0 = time.perf_counter()
    spec.run_dir.mkdir(parents=True, exist_ok=True)
    plant, port = _start_plant(spec)
    try:
        cfg = CompanionConfig.from_dict(spec.companion).with_values(
            link__url=f"udpout://127.0.0.1:{port}"
        )
        controller = FlightController(cfg, cfg.vehicle.hover_thrust)
        core = controller.loop.core.core
        if spec.checkpoint_in is not None:
            load_checkpoint(spec.checkpoint_in, core)
        error = None
        checkpointed = False

        def on_step(phase: Phase, t_s: float, error_m: float) -> None:
            nonlocal checkpointed
            if spec.checkpoint_out is not None and not checkpointed and phase == Phase.LAND:
                save_checkpoint(spec.checkpoint_out, core)
                checkpointed = True

        try:
            fly(
                cfg,
                spec.run_dir,
                scenario=spec.scenario,
                truth=lambda: (list(TRUTH_COLUMNS), plant.truth()),
                on_step=on_step,
                controller=controller,
                metrics_skip_s=spec.metrics_skip_s,
            )
        except Exception as exc:  # e.g. no touchdown: the record is written, the fly phase counts
            error = f"{type(exc).__name__}: {exc}"
    finally:
        plant.stop()
    summary = json.loads((spec.run_dir / "summary.json").read_text())
    if spec.checkpoint_out is not None and not checkpointed:  # the fly phase did not end
        save_checkpoint(spec.checkpoint_out, core)
    learning = _learning(core)
    if hasattr(core, "round_log"):
        (spec.run_dir / "rounds.json").write_text(json.dumps(core.round_log, default=float))
    steps = np.load(spec.run_dir / "steps.npz")
    truth = np.load(spec.run_dir / "truth.npz")
    metrics = run_metrics(
        (list(steps["names"]), steps["data"]),
        (list(truth["names"]), truth["data"]),
        tuple(summary["metrics_window_s"]) if "metrics_window_s" in summary else None,
        configuration=cfg.controller.configuration,
    )
    return FlightResult(
        controller=spec.controller,
        variant=spec.variant,
        seed=spec.seed,
        run_dir=spec.run_dir,
        outcome=summary["outcome"],
        flew_trajectory=summary.get("fly_end_s") is not None,
        wall_s=time.perf_counter() - wall0,
        metrics=metrics,
        learning=learning,
        error=error,
    )
