"""``dmrac report RUN_DIR``: a run directory's summary and plots, rebuilt from its record.

    dmrac report runs/20250101-120000-dmrac-circle
    dmrac report runs/20250101-120000-dmrac-circle --truth plant-run/
    dmrac report runs/20250101-120000-dmrac-circle --truth px4/log/2026-01-01/12_00_00.ulg

A flight that did not finish (the companion was killed) leaves its step and event
streams (:mod:`dmrac.companion.record`): the report reads them, writes steps.csv/.npz,
events.json, the plots and a summary with ``outcome: interrupted``, and keeps the
streams. A finished run keeps its outcome and what only the session knew (autopilot,
hover thrust, EKF counters); its figures and plots are computed again from steps.npz.

Rebuilt from the table: the fly phase (from the ``phase`` column: its first frame, and the
first LAND frame after it, if any), steps, overruns, the EKF's counters (their last row),
the tracking figures (:func:`dmrac.companion.record.table_figures`; with ``--truth`` from
the plant's truth, a plant run directory or its truth.npy, or from PX4 SIH's, the ULog of
the flight (:mod:`dmrac.realsitl.sih_truth`); else from the estimate) and the supervisor's
block from the events.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dmrac.companion.phases import Phase
from dmrac.companion.record import (
    EVENT_STREAM,
    INTERRUPTED,
    STEP_STREAM,
    SUMMARY,
    oscillation_block,
    read_event_stream,
    read_npz,
    read_step_stream,
    supervisor_block,
    table_figures,
    write_run_files,
)
from dmrac.errors import UserError

#: what a plant run directory says its truth columns are (dmrac.plant_sitl.recorder)
_PLANT_META = "run.json"
_PLANT_TRUTH = "truth.npy"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a dmrac fly run directory")
    parser.add_argument(
        "--truth",
        metavar="PATH",
        type=Path,
        help=(
            "the plant's run directory (or its truth.npy), or PX4 SIH's ULog of the flight "
            "(.ulg): errors from its TRUE states"
        ),
    )
    parser.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")


def run(args: argparse.Namespace) -> int:
    summary = rebuild(args.run_dir, truth_path=args.truth, plots=not args.no_plots)
    rms = summary.get("rms_position_error_m", math.nan)
    print(
        f"{summary['outcome']}: {summary.get('controller')} on {summary.get('trajectory')}, "
        f"{summary['steps']} steps over {summary['duration_s']:.2f} s, RMS position error "
        f"{rms:.3f} m ({summary.get('error_source')}), summary in {args.run_dir / SUMMARY}",
        file=sys.stderr,
    )
    return 0


def rebuild(run_dir: Path, truth_path: Path | None = None, plots: bool = True) -> dict[str, Any]:
    """Write the run directory's summary (and step files, events.json, plots) from its
    record; returns the summary."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.toml").is_file():
        raise UserError(f"report {str(run_dir)!r}: not a run directory (no config.toml)")
    previous = _read_json(run_dir / SUMMARY) or {}
    unfinished = (run_dir / STEP_STREAM).exists()
    if unfinished:
        names, data = read_step_stream(run_dir / STEP_STREAM)
        events_path = run_dir / EVENT_STREAM
        events = read_event_stream(events_path) if events_path.exists() else []
    elif (run_dir / "steps.npz").exists():
        names, data = read_npz(run_dir / "steps.npz")
        events = [(float(e["t_s"]), str(e["event"])) for e in _read_json(run_dir / "events.json")]
    else:
        raise UserError(f"report {str(run_dir)!r}: no step record ({STEP_STREAM} or steps.npz)")
    truth = _truth(run_dir, truth_path, finished=not unfinished)
    fly_start, fly_end = _fly_phase(names, data)
    skip = 0.0
    if "metrics_window_s" in previous and previous.get("fly_start_s") is not None:
        skip = max(0.0, previous["metrics_window_s"][0] - previous["fly_start_s"])
    summary = dict(previous)
    for stale in ("rms_position_error_m", "max_position_error_m", "metrics_window_s"):
        summary.pop(stale, None)
    summary.update(
        {
            "outcome": INTERRUPTED if unfinished else previous.get("outcome", INTERRUPTED),
            "fly_start_s": fly_start,
            "fly_end_s": fly_end,
            "steps": len(data),
            "overruns": _last(names, data, "overruns", int),
            "supervisor": supervisor_block(events),
            "oscillation": oscillation_block(events),
        }
    )
    if unfinished:
        summary["record"] = f"rebuilt by dmrac report from {STEP_STREAM}"
        summary["ekf"] = {
            key: _last(names, data, f"ekf_{key}", int)
            for key in ("gated", "non_finite", "late", "resets")
        }
    summary.update(table_figures((names, data), truth, fly_start, fly_end, skip))
    write_run_files(run_dir, names, data, events, summary, plots, truth)
    return summary


def _fly_phase(names: list[str], data: np.ndarray) -> tuple[float | None, float | None]:
    """(first FLY frame's time, first LAND frame's after it) [s]; None where there is none."""
    if not len(data):
        return None, None
    t, phase = data[:, names.index("t_s")], data[:, names.index("phase")]
    flying = np.flatnonzero(phase == float(Phase.FLY))
    if not len(flying):
        return None, None
    after = np.flatnonzero(phase[flying[0] :] == float(Phase.LAND))
    end = float(t[flying[0] + after[0]]) if len(after) else None
    return float(t[flying[0]]), end


def _truth(
    run_dir: Path, truth_path: Path | None, finished: bool
) -> tuple[list[str], np.ndarray] | None:
    """The truth record: ``--truth`` (a plant run directory or its truth.npy, or a PX4 SIH
    ULog), else a finished run's own truth.npz, else None."""
    if truth_path is None:
        own = run_dir / "truth.npz"
        return read_npz(own) if finished and own.exists() else None
    if truth_path.suffix == ".ulg":
        from dmrac.realsitl.sih_truth import read_truth

        return read_truth(truth_path)
    plant_dir = truth_path if truth_path.is_dir() else truth_path.parent
    npy = truth_path / _PLANT_TRUTH if truth_path.is_dir() else truth_path
    meta = _read_json(plant_dir / _PLANT_META)
    if not npy.is_file() or meta is None or "truth_columns" not in meta:
        raise UserError(
            f"report --truth {str(truth_path)!r}: expected a plant run directory with "
            f"{_PLANT_TRUTH} and {_PLANT_META}"
        )
    names, data = list(meta["truth_columns"]), np.load(npy)
    # in the autopilot's local frame, as the companion flew it (PX4's z at rest is not 0)
    offset = float(meta.get("local_z_offset_m", 0.0))
    if offset and "z_m" in names and len(data):
        data = data.copy()
        data[:, names.index("z_m")] += offset
    return names, data


def _last(names: list[str], data: np.ndarray, column: str, kind: type) -> Any:
    """The last finite value of ``column`` (0 when there is none)."""
    if column not in names or not len(data):
        return kind(0)
    values = data[:, names.index(column)]
    values = values[np.isfinite(values)]
    return kind(values[-1]) if len(values) else kind(0)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except json.JSONDecodeError as exc:
        raise UserError(f"report: {str(path)!r} is not valid JSON ({exc})") from None
