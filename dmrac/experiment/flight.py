"""One experiment run: its own plant and companion, closed loop over UDP on loopback, lockstep.

A :class:`FlightSpec` is plain data (it crosses a process boundary); :func:`fly_one` starts
the plant in a thread of the calling process on a free port, flies the companion with
:func:`dmrac.companion.runner.fly`, and returns the run's metrics computed from the plant's
TRUE states. A learning run can leave what it learned (``checkpoint_out``), taken at the
end of the fly phase so that a frozen run flies what the figure-8 taught (not the landing):
DMRAC's network checkpoint, or (:func:`save_learned`) MRAC's W, GP-MRAC's basis vectors
and weights, ``pid``'s integral; DMRAC also leaves its per-round losses (``rounds.json``).
A frozen run starts from ``checkpoint_in``.

Determinism: the plant waits :data:`STUDY_ACK_TIMEOUT_S` of wall time for a frame's ack,
longer than a DMRAC step waits for a late training round
(:data:`dmrac.adaptive.rounds.LOCKSTEP_WAIT_S`); with the plant's default 1 s, a round that
took longer than that on a loaded machine let the plant step on without the companion, and
the run's metrics changed in the 4th decimal from one run to the next. A run in which the
plant still timed out or a round came later than the wait says so
(``FlightResult.deterministic`` false, with the counts).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dmrac.adaptive.controllers import DMRACController

from dmrac.net import free_udp_port

#: attempts to find a free port when another process took the one we were given
PORT_ATTEMPTS = 5
#: the plant's wall-clock wait for a frame's ack in an experiment run [s] (the plant's most)
STUDY_ACK_TIMEOUT_S = 60.0
LEARNED_NAME = "learned.pkl"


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
    #: merged over the scenario (plant config sections, e.g. ``{"wind": {...}}``)
    plant_overrides: dict[str, Any] = field(default_factory=dict)
    #: free-form labels the study groups results by (e.g. a sweep's parameter and value)
    tags: dict[str, Any] = field(default_factory=dict)
    #: False: the run directory is deleted once the metrics are taken (tuning trials)
    keep_record: bool = True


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
    lockstep_ack_timeouts: int = 0
    late_rounds: int = 0
    tags: dict[str, Any] = field(default_factory=dict)

    @property
    def deterministic(self) -> bool:
        """The plant never stepped on without the companion's ack, and every training
        round was applied at its due time."""
        return self.lockstep_ack_timeouts == 0 and self.late_rounds == 0


def _start_plant(spec: FlightSpec):
    from dmrac.configtools import merge
    from dmrac.errors import UserError
    from dmrac.plant_sitl import Plant, load_scenario

    overrides = merge({"lockstep": {"ack_timeout_s": STUDY_ACK_TIMEOUT_S}}, spec.plant_overrides)
    for attempt in range(PORT_ATTEMPTS):
        port = free_udp_port()
        plant = Plant(
            load_scenario(spec.scenario, overrides=overrides),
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


def _learning(dmrac: DMRACController | None) -> dict[str, Any]:
    """What the DMRAC buffer and trainer did (empty for the other controllers)."""
    if dmrac is None:
        return {}
    rounds = dmrac.rounds
    return {
        "buffer_size": rounds.buffer_size,
        "buffer_pending": rounds.pending,
        "rounds_published": rounds.published,
        "max_publish_jump": float(rounds.max_jump),
        "trainer_errors": rounds.trainer.errors,
        "candidates_overflow": rounds.overflow,
        "last_error": rounds.last_error,
    }


def save_learned(controller, path: Path) -> None:
    """What a non-DMRAC learner has learned, for a frozen run: MRAC's W, GP-MRAC's GP
    (basis vectors, weights), ``pid``'s integral (pickled; read by :func:`load_learned`)."""
    import pickle

    core = controller.core
    if controller.integral is not None:
        state = {"integral": controller.integral.copy()}
    elif hasattr(core, "gp"):
        state = {"gp": core.gp}
    elif hasattr(core, "W"):
        state = {"W": core.W.copy()}
    else:
        raise ValueError(f"controller {controller.name!r} learns nothing to save")
    path.write_bytes(pickle.dumps(state))


def load_learned(controller, path: Path) -> None:
    """Put :func:`save_learned`'s state into ``controller`` (built frozen)."""
    import pickle

    state = pickle.loads(path.read_bytes())
    if "integral" in state:
        controller.integral[:] = state["integral"]
    elif "gp" in state:
        controller.core.gp = state["gp"]
    else:
        controller.core.W = state["W"].copy()


class _SaveAtLanding:
    """on_step hook: :func:`save_learned` once, when the fly phase ends."""

    def __init__(self, controller, path: Path | None) -> None:
        self.controller, self.path, self.saved = controller, path, False

    def __call__(self, phase, t_s: float, error_m: float) -> None:
        from dmrac.companion.phases import Phase

        if phase == Phase.LAND and not self.saved and self.path is not None:
            save_learned(self.controller, self.path)
            self.saved = True


def fly_one(spec: FlightSpec) -> FlightResult:
    """Fly ``spec`` and return its metrics; the run directory holds the full record."""

    from dmrac.adaptive.checkpoint import load_checkpoint
    from dmrac.companion.config import LOCKSTEP_PLANT, CompanionConfig
    from dmrac.companion.inner_loop import FlightController
    from dmrac.companion.record import read_npz
    from dmrac.companion.runner import fly
    from dmrac.configtools import merge
    from dmrac.errors import ConfigError
    from dmrac.metrics import study_metrics
    from dmrac.plant_sitl.model import TRUTH_COLUMNS

    wall0 = time.perf_counter()
    spec.run_dir.mkdir(parents=True, exist_ok=True)
    plant, port = _start_plant(spec)
    try:
        cfg = CompanionConfig.from_dict(merge(spec.companion, LOCKSTEP_PLANT)).with_values(
            link__url=f"udpout://127.0.0.1:{port}"
        )
        controller = FlightController(cfg, cfg.vehicle.hover_thrust)
        dmrac = controller.dmrac
        learns = (
            dmrac is not None
            or controller.integral is not None
            or (controller.core is not None and controller.core.learned)
        )
        if (spec.checkpoint_in or spec.checkpoint_out) and not learns:
            raise ConfigError(
                f"experiment run {spec.controller}: checkpoints need a controller that learns, "
                f"got {controller.name!r}"
            )
        if spec.checkpoint_in is not None:
            if dmrac is not None:
                load_checkpoint(spec.checkpoint_in, dmrac, cfg.controller.adaptive_inputs)
            else:
                load_learned(controller, spec.checkpoint_in)
        saver = _SaveAtLanding(controller, spec.checkpoint_out if dmrac is None else None)
        # the plant's ack timeouts while the companion flew: counted when the flight takes
        # the truth (after the session), not while the record is written afterwards
        timeouts_in_flight: list[int] = []

        def truth():
            if not timeouts_in_flight:
                timeouts_in_flight.append(int(plant.stats.get("lockstep_ack_timeouts", 0)))
            return list(TRUTH_COLUMNS), plant.truth(local_frame=True)

        error = None
        try:
            fly(
                cfg,
                spec.run_dir,
                scenario=spec.scenario,
                truth=truth,
                controller=controller,
                metrics_skip_s=spec.metrics_skip_s,
                checkpoint_out=spec.checkpoint_out if dmrac is not None else None,
                on_step=saver,
            )
        except Exception as exc:  # e.g. no touchdown: the record is written, the fly phase counts
            error = f"{type(exc).__name__}: {exc}"
    finally:
        plant.stop()
    ack_timeouts = (timeouts_in_flight or [int(plant.stats.get("lockstep_ack_timeouts", 0))])[0]
    summary = json.loads((spec.run_dir / "summary.json").read_text())
    learning = _learning(dmrac)
    late = (
        0
        if dmrac is None
        else sum(1 for r in dmrac.rounds.log if r.error and "later than" in r.error)
    )
    if dmrac is not None and dmrac.rounds.last_error and "later than" in dmrac.rounds.last_error:
        late = max(late, 1)
    if dmrac is not None:
        log = [record.to_dict() for record in dmrac.rounds.log]
        (spec.run_dir / "rounds.json").write_text(json.dumps(log, default=float))
    metrics = study_metrics(
        read_npz(spec.run_dir / "steps.npz"),
        read_npz(spec.run_dir / "truth.npz"),
        tuple(summary["metrics_window_s"]) if "metrics_window_s" in summary else None,
        configuration=cfg.controller.configuration,
    )
    if not spec.keep_record:
        import shutil

        shutil.rmtree(spec.run_dir, ignore_errors=True)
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
        lockstep_ack_timeouts=ack_timeouts,
        late_rounds=late,
        tags=dict(spec.tags),
    )
