"""The run directory every flight leaves: what it flew, what it saw, how it went.

  config.toml      the configuration as resolved
  companion.tlog   every MAVLink message in and out of the companion's link (pymavlink's
                   tlog: 8-byte big-endian wall-clock microseconds, then the raw message)
  steps.csv/.npz   one row per telemetry frame: phase, estimate, reference, command,
                   compute time, EKF counters, controller internals (x, x_rm, nu_ad, W
                   norm, buffer size, training rounds as the controller reports them)
  events.json      phase changes, mode changes, faults, with telemetry time
  summary.json     controller, scenario, duration_s and the tracking metrics of
                   :func:`dmrac.metrics.tracking_metrics`; computed from the plant's TRUE
                   states when a truth record is given (``error_source: truth``), else
                   from the estimate
  *.png            trajectory, tracking errors, commands

Checkpoint-style writes (summary, npz) go to a temp file and are renamed into place.

Crash safety: while the flight runs, a writer thread appends every step row to
``steps.stream`` and every event to ``events.jsonl`` and flushes them (and the tlog) every
:data:`FLUSH_PERIOD_S` of wall time and every :data:`FLUSH_TELEMETRY_S` of telemetry time
(a lockstep flight runs faster than real time), so that a killed process leaves its
record up to its last moments; ``summary.json`` says ``outcome: interrupted`` from the
start until the flight's own summary replaces it. A clean finish writes the files above
and removes the two streams; ``dmrac report RUN_DIR`` rebuilds the rest from the streams
of a run that did not finish (:mod:`dmrac.companion.report`). The control thread does
not wait for any of it: the writer reads the rows the recorder keeps in memory anyway,
and encodes and writes them in its own thread.

``steps.stream`` (little-endian): the line ``DMRAC-STEPS 1\n``, then records of one kind
byte, a uint32 payload length and the payload: ``C`` a JSON list of column names (the
next row shape, numbered from 0), ``R`` a uint32 shape number and one float64 per column.
A reader stops at a record cut short.
"""

from __future__ import annotations

import array
import csv
import functools
import json
import os
import re
import shutil
import struct
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dmrac.companion.phases import Phase
from dmrac.metrics import columns, tracking_metrics

#: the streams are on disk to within this much wall time [s] ...
FLUSH_PERIOD_S = 0.2
#: ... and this much telemetry time [s]
FLUSH_TELEMETRY_S = 0.2
STEP_STREAM = "steps.stream"
EVENT_STREAM = "events.jsonl"
SUMMARY = "summary.json"
#: the outcome a run's summary carries until the flight's own summary replaces it
INTERRUPTED = "interrupted"
#: the prefix of the supervisor's entries in a run's events, then ``KIND: REASON``
SUPERVISOR_EVENT = "supervisor: "
#: the limit-cycle guard's events (:mod:`dmrac.companion.oscillation`) start with this
OSCILLATION_EVENT = "oscillation: "
_STREAM_MAGIC = b"DMRAC-STEPS 1\n"
_RECORD_HEAD = struct.Struct("<cI")
_SHAPE_ID = struct.Struct("<I")


class Tlog:
    """Append-only pymavlink telemetry log (buffered; :meth:`flush` may be called from
    another thread)."""

    def __init__(self, path: Path):
        self.fh = path.open("wb")

    def write(self, buf: bytes) -> None:
        self.fh.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def flush(self) -> None:
        if not self.fh.closed:
            self.fh.flush()

    def close(self) -> None:
        self.fh.close()


def step_row(
    t_s: float,
    phase: Phase,
    compute_ms: float,
    *,
    cmd,
    commanding: bool,
    armed: bool,
    offboard: bool,
    nav,
    ref,
    attitude_target,
    internals: dict[str, float] | None,
    ekf,
    overruns: int,
) -> dict[str, float]:
    """One row of steps.csv: the frame's phase, estimate, reference, command, the
    controller's internals and the EKF's counters (absent parts leave their columns out).

    ``cmd`` is a RateCommand / AttitudeCommand or None, ``nav`` a NavState, ``ref`` a
    Reference, ``attitude_target`` the outer loop's AttitudeTarget, ``ekf`` EkfCounters."""
    row: dict[str, float] = {"t_s": t_s, "phase": float(phase), "compute_ms": compute_ms}
    row["commanding"] = float(cmd is not None and commanding)
    row["armed"] = float(armed)
    row["offboard"] = float(offboard)
    if nav is not None:
        _put(row, "est_p", nav.position_m)
        _put(row, "est_v", nav.velocity_m_s)
        _put(row, "est_euler", nav.euler_rad)
        _put(row, "est_rates", nav.rates_rad_s)
    if ref is not None:
        _put(row, "ref_p", ref.position_m)
        _put(row, "ref_v", ref.velocity_m_s)
        _put(row, "ref_a", ref.accel_m_s2)
    if cmd is not None:
        rates = getattr(cmd, "rates_rad_s", None)
        if rates is not None:
            _put(row, "cmd_rates", rates)
        elif hasattr(cmd, "q_wxyz"):
            _put(row, "cmd_q", cmd.q_wxyz)
        else:  # a position setpoint: the autopilot's own position controller tracks it
            _put(row, "cmd_sp_p", cmd.position_m)
        row["cmd_thrust"] = cmd.thrust
    if attitude_target is not None:
        _put(row, "att_ref_q", attitude_target.q_wxyz)
    if internals is not None:
        row.update(internals)
    row["ekf_gated"] = float(sum(ekf.gated.values()))
    row["ekf_non_finite"] = float(ekf.non_finite)
    row["ekf_late"] = float(ekf.late)
    row["ekf_resets"] = float(ekf.resets)
    row["overruns"] = float(overruns)
    return row


@functools.cache
def _column_names(name: str, size: int) -> tuple[str, ...]:
    return tuple(f"{name}{i}" for i in range(size))


def _put(row: dict[str, float], name: str, vec: np.ndarray) -> None:
    """``name0``, ``name1``, ... = the elements of ``vec`` (names built once per shape)."""
    values = np.asarray(vec, dtype=float).tolist()
    row.update(zip(_column_names(name, len(values)), values, strict=True))


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


#: a run directory's name: its start time, then its label
RUN_DIR_NAME = re.compile(r"^\d{8}-\d{6}-")


def _save_npz(path: Path, names: list[str], data: np.ndarray) -> None:
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, names=np.array(names), data=data)
    os.replace(tmp, path)


def read_npz(path: Path) -> tuple[list[str], np.ndarray]:
    """A table that :func:`write_run_files` saved (steps.npz, truth.npz): (names, data)."""
    with np.load(path) as table:
        return [str(n) for n in table["names"]], table["data"]


def write_summary(run_dir: Path, summary: dict[str, Any]) -> None:
    """``summary.json``, atomically (a reader sees the old or the new one, whole)."""
    _atomic_write(
        Path(run_dir) / SUMMARY, (json.dumps(summary, indent=2, sort_keys=True) + "\n").encode()
    )


def rows_table(rows: list[dict[str, float]]) -> tuple[list[str], np.ndarray]:
    """Step rows (dicts, a few shapes: the columns differ by phase) as one table, NaN where
    a row lacks a column; filled one shape at a time, not one cell at a time."""
    by_shape: dict[tuple[str, ...], list[int]] = {}
    for r, row in enumerate(rows):
        by_shape.setdefault(tuple(row), []).append(r)
    return _shapes_table(
        [(shape, [list(rows[r].values()) for r in idx], idx) for shape, idx in by_shape.items()],
        len(rows),
    )


def _shapes_table(
    shapes: list[tuple[tuple[str, ...], list[list[float]], list[int]]], n_rows: int
) -> tuple[list[str], np.ndarray]:
    """(column names, values, row numbers) per shape -> one table of ``n_rows`` rows."""
    names = list(dict.fromkeys(k for shape, _, _ in shapes for k in shape))
    index = {k: i for i, k in enumerate(names)}
    data = np.full((n_rows, len(names)), np.nan)
    for shape, values, rows in shapes:
        if rows:
            data[np.ix_(rows, [index[k] for k in shape])] = values
    return names, data


def _stream_records(buf: bytes) -> Iterator[tuple[bytes, bytes]]:
    """(kind, payload) of each whole record of a step stream; a cut-short tail ends it."""
    if not buf.startswith(_STREAM_MAGIC):
        raise ValueError(f"not a step stream (starts with {buf[:16]!r})")
    pos = len(_STREAM_MAGIC)
    while pos + _RECORD_HEAD.size <= len(buf):
        kind, size = _RECORD_HEAD.unpack_from(buf, pos)
        start = pos + _RECORD_HEAD.size
        if start + size > len(buf):
            return
        yield kind, buf[start : start + size]
        pos = start + size


def read_step_stream(path: Path) -> tuple[list[str], np.ndarray]:
    """The table of a ``steps.stream`` (every whole row in it, in order)."""
    shapes: list[tuple[tuple[str, ...], list[list[float]], list[int]]] = []
    n_rows = 0
    for kind, payload in _stream_records(Path(path).read_bytes()):
        if kind == b"C":
            shapes.append((tuple(json.loads(payload)), [], []))
        elif kind == b"R":
            (shape_id,) = _SHAPE_ID.unpack_from(payload)
            names, values, rows = shapes[shape_id]
            count = (len(payload) - _SHAPE_ID.size) // 8
            if count != len(names):
                break  # a row that does not match its shape: the stream is damaged here
            values.append(list(struct.unpack_from(f"<{count}d", payload, _SHAPE_ID.size)))
            rows.append(n_rows)
            n_rows += 1
    return _shapes_table(shapes, n_rows)


def read_event_stream(path: Path) -> list[tuple[float, str]]:
    """The events of an ``events.jsonl``; a last line cut short is left out."""
    events = []
    for line in Path(path).read_text().splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            break
        events.append((float(item["t_s"]), str(item["event"])))
    return events


class _StreamWriter:
    """The writer thread: the rows queued in ``rows`` to ``steps.stream``, the new events of
    ``events`` to ``events.jsonl``, then a flush of both and of the tlog, whenever it is
    woken (:meth:`wake`) or FLUSH_PERIOD_S has passed. The control thread only appends to
    the queue and the list; a recorded row is never changed."""

    def __init__(
        self,
        run_dir: Path,
        rows: deque[dict[str, float]],
        events: list[tuple[float, str]],
        tlog: Tlog | None,
    ) -> None:
        self._steps = (run_dir / STEP_STREAM).open("wb")
        self._steps.write(_STREAM_MAGIC)
        self._events_file = (run_dir / EVENT_STREAM).open("w")
        self.rows, self.events = rows, events
        self._events_done = 0
        self._tlog = tlog
        self._shapes: dict[tuple[str, ...], bytes] = {}
        self._wake = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="dmrac-record", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        self._wake.set()

    def close(self) -> None:
        """Write what is left, flush, close the streams (the tlog stays open)."""
        self._stop = True
        self._wake.set()
        self._thread.join()
        self._steps.close()
        self._events_file.close()

    def _run(self) -> None:
        while True:
            self._wake.wait(FLUSH_PERIOD_S)
            self._wake.clear()
            stop = self._stop  # read before the last drain: nothing comes after it
            self._drain()
            if stop:
                return

    def _drain(self) -> None:
        rows = self.rows
        while rows:  # the control thread appends at the right, this thread pops the left
            self._write_row(rows.popleft())
        events = self.events
        end = len(events)
        for t_s, text in events[self._events_done : end]:
            self._events_file.write(json.dumps({"t_s": t_s, "event": text}) + "\n")
        self._events_done = end
        self._steps.flush()
        self._events_file.flush()
        if self._tlog is not None:
            self._tlog.flush()

    def _write_row(self, row: dict[str, float]) -> None:
        shape = tuple(row)
        prefix = self._shapes.get(shape)
        if prefix is None:
            names = json.dumps(list(shape)).encode()
            self._steps.write(_RECORD_HEAD.pack(b"C", len(names)) + names)
            prefix = _SHAPE_ID.pack(len(self._shapes))
            self._shapes[shape] = prefix
        values = struct.pack(f"<{len(shape)}d", *row.values())
        self._steps.write(_RECORD_HEAD.pack(b"R", len(prefix) + len(values)) + prefix + values)


def new_run_dir(parent: Path, label: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(parent) / f"{stamp}-{label}"
    n = 1
    while path.exists():
        n += 1
        path = Path(parent) / f"{stamp}-{label}-{n}"
    path.mkdir(parents=True)
    return path


def rotate(parent: Path, keep_runs: int, keep_mb: float, current: Path) -> list[Path]:
    """Delete the oldest run directories under ``parent`` (never ``current``) until at most
    ``keep_runs`` remain, ``current`` included, and the others hold at most ``keep_mb``
    megabytes (0: no limit). Returns what was deleted."""
    runs = sorted(
        (p for p in Path(parent).iterdir() if _is_run_dir(p) and p != Path(current)),
        key=lambda p: p.name,
    )
    sizes = {p: _size_bytes(p) for p in runs}
    deleted = []
    while runs and (
        (keep_runs and len(runs) + 1 > keep_runs)
        or (keep_mb and sum(sizes[p] for p in runs) > keep_mb * 1e6)
    ):
        oldest = runs.pop(0)
        shutil.rmtree(oldest, ignore_errors=True)
        deleted.append(oldest)
    return deleted


def _is_run_dir(path: Path) -> bool:
    return path.is_dir() and bool(RUN_DIR_NAME.match(path.name)) and (path / "config.toml").exists()


def _size_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def table_figures(
    table: tuple[list[str], np.ndarray],
    truth: tuple[list[str], np.ndarray] | None,
    fly_start_s: float | None,
    fly_end_s: float | None,
    metrics_skip_s: float = 0.0,
) -> dict[str, Any]:
    """The summary's figures of a step table: duration, the control step's compute time and
    the tracking metrics over the fly phase (after ``metrics_skip_s`` [s]; to the last row
    when it has no end)."""
    names, data = table
    out: dict[str, Any] = {
        "duration_s": float(data[-1, 0] - data[0, 0]) if len(data) > 1 else 0.0,
    }
    if len(data):
        compute = data[:, names.index("compute_ms")]
        out["compute_ms_p50"] = float(np.percentile(compute, 50))
        out["compute_ms_p99"] = float(np.percentile(compute, 99))
        out["compute_ms_max"] = float(np.max(compute))
        window = None  # the fly phase, after its settling skip
        if fly_start_s is not None:
            window = (fly_start_s + metrics_skip_s, fly_end_s or float(data[-1, 0]))
        out.update(tracking_metrics(table, truth, window))
    return out


def _prefixed(events: list[tuple[float, str]], prefix: str, key: str) -> list[dict[str, Any]]:
    """``[{t_s, key: text after prefix}]`` of the events that start with ``prefix``."""
    return [
        {"t_s": t_s, key: text[len(prefix) :]} for t_s, text in events if text.startswith(prefix)
    ]


def supervisor_block(events: list[tuple[float, str]]) -> dict[str, Any]:
    """The summary's ``supervisor``, ``{fallbacks, events: [{t_s, reason}]}``, from a run's
    events (the supervisor's start with :data:`SUPERVISOR_EVENT`)."""
    entries = _prefixed(events, SUPERVISOR_EVENT, "reason")
    fallbacks = sum(entry["reason"].startswith("fallback:") for entry in entries)
    return {"fallbacks": fallbacks, "events": entries}


def oscillation_block(events: list[tuple[float, str]]) -> dict[str, Any]:
    """The summary's ``oscillation``, ``{detections, events: [{t_s, what}]}``: the limit
    cycles the guard saw (events that start with :data:`OSCILLATION_EVENT`)."""
    entries = _prefixed(events, OSCILLATION_EVENT, "what")
    return {"detections": len(entries), "events": entries}


def provisional_summary(config_dict: dict[str, Any]) -> dict[str, Any]:
    """What a run's summary says until the flight's own replaces it: ``interrupted``."""
    controller = config_dict.get("controller", {})
    return {
        "outcome": INTERRUPTED,
        "controller": controller.get("name"),
        "configuration": controller.get("configuration"),
        "trajectory": config_dict.get("trajectory", {}).get("name"),
        "backend": config_dict.get("link", {}).get("backend"),
        "record": "the flight did not finish: `dmrac report RUN_DIR` rebuilds this summary",
    }


class Recorder:
    """Keeps step rows in memory for the files written at the end, and streams them, with
    the events, to disk as they come (crash safety).

    Rows come in a few shapes (the columns differ by phase), so each row is kept as its
    shape's number and its values appended to that shape's flat float64 array: about
    0.9 kB a row of 110 columns (a dict per row took 5.8 kB, 17 MB a minute at 50 Hz,
    which a long flight's resident memory kept growing by). The writer thread takes the
    rows not yet on disk from a queue (a fraction of a second's worth)."""

    def __init__(self, run_dir: Path, config_dict: dict[str, Any], tlog: bool = True):
        import tomli_w

        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "config.toml").write_text(tomli_w.dumps(config_dict))
        write_summary(self.dir, provisional_summary(config_dict))
        self.tlog = Tlog(self.dir / "companion.tlog") if tlog else None
        self._shapes: dict[tuple[str, ...], int] = {}
        self._values: list[array.array] = []  # per shape: its rows' values, flat
        self._order = array.array("I")  # per row: its shape's number
        self._unwritten: deque[dict[str, float]] = deque()  # for the writer thread
        self._stream: _StreamWriter | None = _StreamWriter(self.dir, self._unwritten, [], self.tlog)
        self._woken_t_s = -float("inf")

    def __len__(self) -> int:
        return len(self._order)

    def watch_events(self, events: list[tuple[float, str]]) -> None:
        """Stream ``events`` (a list the session appends to) with the rows; call it before
        the first event."""
        if self._stream is not None:
            self._stream.events = events

    def step(self, row: dict[str, float]) -> None:
        shape = tuple(row)
        number = self._shapes.get(shape)
        if number is None:
            number = self._shapes[shape] = len(self._values)
            self._values.append(array.array("d"))
        self._values[number].extend(row.values())
        self._order.append(number)
        if self._stream is not None:
            self._unwritten.append(row)
            t_s = row["t_s"]
            if t_s - self._woken_t_s >= FLUSH_TELEMETRY_S:
                self._woken_t_s = t_s
                self._stream.wake()

    def table(self) -> tuple[list[str], np.ndarray]:
        """(column names, one row per step), NaN where a row's shape lacks a column."""
        names = list(dict.fromkeys(k for shape in self._shapes for k in shape))
        index = {k: i for i, k in enumerate(names)}
        order = np.frombuffer(self._order, dtype=np.uint32) if len(self._order) else np.zeros(0)
        data = np.full((len(order), len(names)), np.nan)
        for shape, number in self._shapes.items():
            rows = np.flatnonzero(order == number)
            values = np.frombuffer(self._values[number], dtype=float).reshape(len(rows), -1)
            data[np.ix_(rows, [index[k] for k in shape])] = values
        return names, data

    def _close_streams(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def finish(
        self,
        summary: dict[str, Any],
        events: list[tuple[float, str]],
        plots: bool = True,
        truth: tuple[list[str], np.ndarray] | None = None,
    ) -> dict[str, Any]:
        self._close_streams()
        if self.tlog is not None:
            self.tlog.close()
        names, data = self.table()
        write_run_files(self.dir, names, data, events, summary, plots, truth)
        for stream in (STEP_STREAM, EVENT_STREAM):  # the files above hold it all now
            (self.dir / stream).unlink(missing_ok=True)
        return summary


def write_run_files(
    run_dir: Path,
    names: list[str],
    data: np.ndarray,
    events: list[tuple[float, str]],
    summary: dict[str, Any],
    plots: bool,
    truth: tuple[list[str], np.ndarray] | None,
) -> None:
    """steps.csv/.npz, truth.npz (with a truth record), events.json, summary.json and the
    plots: a finished flight's, or what ``dmrac report`` rebuilt."""
    with (run_dir / "steps.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        writer.writerows(data.tolist())
    _save_npz(run_dir / "steps.npz", names, data)
    if truth is not None:
        _save_npz(run_dir / "truth.npz", *truth)
    (run_dir / "events.json").write_text(
        json.dumps([{"t_s": t, "event": e} for t, e in events], indent=1)
    )
    write_summary(run_dir, summary)
    if plots and len(data) > 1:
        write_plots(run_dir, names, data, truth)


def write_plots(run_dir: Path, names: list[str], data: np.ndarray, truth) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = (names, data)
    t = data[:, names.index("t_s")]
    ref = columns(steps, "ref_p0", "ref_p1", "ref_p2")
    est = columns(steps, "est_p0", "est_p1", "est_p2")
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(ref[:, 1], ref[:, 0], "k--", label="reference")
    ax.plot(est[:, 1], est[:, 0], label="estimate")
    if truth is not None:
        tn, td = truth
        ax.plot(td[:, tn.index("y_m")], td[:, tn.index("x_m")], alpha=0.7, label="truth")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.axis("equal")
    ax.legend()
    ax.set_title("trajectory (top view)")
    fig.savefig(run_dir / "trajectory.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    err = est - ref
    for i, axis in enumerate("NED"):
        axes[0].plot(t, err[:, i], label=f"{axis} (estimate - reference)")
    axes[0].set_ylabel("position error [m]")
    axes[0].legend(fontsize=8)
    eul = columns(steps, "est_euler0", "est_euler1", "est_euler2")
    att_ref = columns(steps, "att_ref0", "att_ref1", "att_ref2")
    for i, axis in enumerate(("roll", "pitch")):
        axes[1].plot(t, eul[:, i] - att_ref[:, i], label=f"{axis} error")
    axes[1].set_ylabel("attitude error [rad]")
    axes[1].set_xlabel("t [s]")
    axes[1].legend(fontsize=8)
    fig.savefig(run_dir / "tracking_errors.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    rates = columns(steps, "cmd_rates0", "cmd_rates1", "cmd_rates2")
    for i, axis in enumerate("pqr"):
        axes[0].plot(t, rates[:, i], label=f"{axis} command")
    nu = columns(steps, "ctl_nu_ad0", "ctl_nu_ad1", "ctl_nu_ad2")
    for i in range(3):
        axes[0].plot(t, nu[:, i], ":", label=f"nu_ad{i}")
    axes[0].set_ylabel("rate cmd [rad/s] / nu_ad")
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].plot(t, columns(steps, "cmd_thrust")[:, 0])
    axes[1].set_ylabel("thrust [0..1]")
    axes[1].set_xlabel("t [s]")
    fig.savefig(run_dir / "commands.png", dpi=100)
    plt.close(fig)
