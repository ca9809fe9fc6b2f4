"""One flight from a config: link + EKF + controller + session + record, wired together.

Used by ``dmrac fly``, ``dmrac demo``, the benchmark and the tests. ``truth`` is a callable
returning the plant's TRUE-state record (columns, rows) when the caller has a plant; the
summary's errors come from it, else from the estimate. ``faults`` are injected into the
controller's learned element (tests and demos, :mod:`dmrac.adaptive.faults`); what its
supervisor did is the summary's ``supervisor`` and, as it happens, in the events.

A DMRAC controller that trains leaves its network as a checkpoint (``checkpoint_out``, by
default ``dmrac.ckpt`` in the run directory when ``record.checkpoint`` is on), taken when
the fly phase ends (so that it holds what the trajectory taught, not the landing), or at
the end of a session that never got there; ``dmrac fly --frozen`` flies it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from threadpoolctl import threadpool_limits

from dmrac.companion.config import CompanionConfig
from dmrac.companion.inner_loop import FlightController
from dmrac.companion.link import Link, open_link
from dmrac.companion.phases import Phase
from dmrac.companion.record import (
    SUPERVISOR_EVENT,
    Recorder,
    new_run_dir,
    oscillation_block,
    rotate,
    supervisor_block,
    table_figures,
)
from dmrac.companion.session import Session, SessionResult
from dmrac.companion.trajectories import from_config
from dmrac.errors import UserError

if TYPE_CHECKING:
    from dmrac.adaptive.controllers import BaselineController
    from dmrac.adaptive.faults import Fault

#: the checkpoint a training DMRAC flight leaves in its run directory
CHECKPOINT_NAME = "dmrac.ckpt"


@dataclass
class FlightRecord:
    run_dir: Path
    result: SessionResult | None
    summary: dict[str, Any]


def fly(
    cfg: CompanionConfig,
    run_dir: Path | None = None,
    *,
    scenario: str = "unknown",
    truth: Callable[[], tuple[list[str], np.ndarray]] | None = None,
    on_step: Callable[[Phase, float, float], None] | None = None,
    controller: FlightController | None = None,
    link: Link | None = None,
    metrics_skip_s: float = 0.0,
    checkpoint_out: Path | None = None,
    faults: Sequence[Fault] = (),
) -> FlightRecord:
    """Fly ``cfg``; the run directory is written even when a step fails (then re-raised)."""
    trajectory = from_config(cfg.trajectory)
    controller = controller or FlightController(cfg, cfg.vehicle.hover_thrust)
    core = controller.core
    if faults:  # a fault the controller cannot act out is refused before the run starts
        if core is None:
            raise UserError(
                f"--fault: controller {cfg.controller.name!r} has no learned element to fault"
            )
        core.inject_faults(tuple(faults))
    rotated: list[Path] = []
    if run_dir is None:
        out_dir = Path(cfg.record.out_dir)
        run_dir = new_run_dir(out_dir, f"{cfg.controller.name}-{cfg.trajectory.name}")
        if cfg.record.keep_runs or cfg.record.keep_mb:
            rotated = rotate(out_dir, cfg.record.keep_runs, cfg.record.keep_mb, run_dir)
    recorder = Recorder(run_dir, cfg.to_dict(), tlog=cfg.record.tlog)
    link = link or open_link(cfg.link, recorder.tlog, cfg.session.watchdog_periods)
    saver = _CheckpointSaver(cfg, controller, checkpoint_out, run_dir, on_step)
    core_events = _CoreEvents(core)

    def record(row: dict[str, float]) -> None:
        core_events.take(session.result.events)
        recorder.step(row)

    session = Session(cfg, link, controller, trajectory, record, saver.on_step)
    if cfg.record.log_events:
        session.result.events = _EchoedEvents()
    for old in rotated:
        session.result.events.append((0.0, f"record rotation: deleted {old.name}"))
    recorder.watch_events(session.result.events)
    error: BaseException | None = None
    result = None
    try:
        # One BLAS thread for the flight: the companion's matrices are tiny, and OpenBLAS's
        # pool (spinning while it waits for work) took the CPU from the control step:
        # p50 6 ms instead of 0.6 ms at 250 Hz telemetry, where dt changes from frame to
        # frame and the controllers re-discretise (BLAS calls) at each change.
        with threadpool_limits(limits=1, user_api="blas"):
            result = session.run()
    except BaseException as exc:  # record what happened, then let the caller see it
        error = exc
        if session.result.outcome == "completed":  # a refusal keeps its own outcome
            session.result.outcome = "error"
        session.result.events.append((session.last_t_s, f"error: {exc}"))
        result = session.result
    finally:
        link.close()
    saver.save()
    core_events.take(session.result.events)
    table = recorder.table()
    truth_data = truth() if truth is not None else None
    summary: dict[str, Any] = {
        "controller": cfg.controller.name,
        "configuration": cfg.controller.configuration,
        "scenario": scenario,
        "trajectory": cfg.trajectory.name,
        "backend": cfg.link.backend,
        "autopilot": session.profile.name if session.profile is not None else None,
        "hover_thrust": session.hover_thrust,
        "hover_thrust_flown": controller.hover_thrust,  # the estimate's last value, if any
        "thrust_field": session.thrust.meaning,
        "outcome": result.outcome,
        "fly_start_s": result.fly_start_s,
        "fly_end_s": result.fly_end_s,
        "steps": result.steps,
        "overruns": result.overruns,
        "ekf": {
            "fused": dict(session.ekf.counters.fused),
            "gated": dict(session.ekf.counters.gated),
            "non_finite": session.ekf.counters.non_finite,
            "late": session.ekf.counters.late,
            "resets": session.ekf.counters.resets,
            "gaps": session.ekf.counters.gaps,
            "gap_resets": session.ekf.counters.gap_resets,
            "longest_gap_s": session.ekf.counters.longest_gap_s,
        },
        "link": {
            "stale_frames": result.stale_frames,
            "longest_frame_gap_s": result.longest_frame_gap_s,
            "gaps_over_setpoint_timeout": result.link_gaps,
            "no_estimate_frames": result.no_estimate_frames,
            "loop_delay_ms": result.loop_delay_s * 1e3,
            **link.counters(),
        },
        "supervisor": supervisor_block(result.events),
        "oscillation": oscillation_block(result.events),
        "signing": link.signing_report(),
    }
    summary.update(
        table_figures(table, truth_data, result.fly_start_s, result.fly_end_s, metrics_skip_s)
    )
    if saver.path is not None:
        summary["checkpoint"] = str(saver.path)
    recorder.finish(summary, result.events, cfg.record.plots, truth_data)
    if error is not None:
        raise error
    return FlightRecord(Path(run_dir), result, summary)


class _EchoedEvents(list):
    """The session's event list, each event also printed on stderr as it is appended (a
    service's journal then holds the flight as it happens)."""

    def append(self, event: tuple[float, str]) -> None:
        super().append(event)
        t_s, text = event
        print(f"dmrac fly: [{t_s:8.2f} s] {text}", file=sys.stderr, flush=True)


class _CheckpointSaver:
    """Saves a training DMRAC network once: when the fly phase ends, else at :meth:`save`."""

    def __init__(self, cfg, controller, path, run_dir, on_step):
        self.dmrac = None
        if cfg.controller.name == "dmrac" and not cfg.controller.frozen_checkpoint:
            self.dmrac = controller.dmrac
        if path is None and self.dmrac is not None and cfg.record.checkpoint:
            path = Path(run_dir) / CHECKPOINT_NAME
        self.path = path if self.dmrac is not None else None
        self.inputs = cfg.controller.adaptive_inputs
        self._then = on_step
        self._saved = False

    def on_step(self, phase: Phase, t_s: float, error_m: float) -> None:
        if phase == Phase.LAND and not self._saved:
            self.save()
        if self._then is not None:
            self._then(phase, t_s, error_m)

    def save(self) -> None:
        if self.path is None or self._saved:
            return
        from dmrac.adaptive.checkpoint import save_checkpoint

        save_checkpoint(self.path, self.dmrac, self.inputs)
        self._saved = True


class _CoreEvents:
    """Moves what the core's supervisor and injected faults did into the run's events, as
    it happens (each call takes what is new since the last)."""

    def __init__(self, core: BaselineController | None) -> None:
        self.core = core
        self._supervised = 0
        self._faults = 0

    def take(self, events: list[tuple[float, str]]) -> None:
        if self.core is None:  # the autopilot's own controller: nothing learned to watch
            return
        supervisor = self.core.supervisor
        if supervisor is not None:
            for ev in supervisor.events[self._supervised :]:
                events.append((ev.t_s, f"{SUPERVISOR_EVENT}{ev.kind}: {ev.reason}"))
            self._supervised = len(supervisor.events)
        fault_events = self.core.fault_events
        events.extend(fault_events[self._faults :])
        self._faults = len(fault_events)
