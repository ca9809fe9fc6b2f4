"""A plant run's record: truth at every physics step, a telemetry log, config and counters.

Run directory layout:

- ``config.toml``: the resolved config (every value in force at the start).
- ``run.json``: seed, clock, links and the truth record's column names.
- ``truth.npy``: float64 rows, one per physics step, columns TRUTH_COLUMNS. Written in
  chunks of at most CHUNK_ROWS rows or TRUTH_FLUSH_S of simulated time, whichever comes
  first; the header's row count is rewritten after each chunk, so the file is a valid
  ``.npy`` of the rows so far, to within TRUTH_FLUSH_S, even if the process is killed.
- ``telemetry.tlog``: every MAVLink packet sent and received, in pymavlink's tlog format
  (8-byte big-endian wall-clock microseconds, then the raw packet), readable by
  ``mavutil.mavlink_connection(path)``, mavlogdump.py and ground stations; flushed with
  each truth chunk and at least every TLOG_FLUSH_S of wall time while packets come (a
  killed process leaves it whole to within that, a last packet perhaps cut short).
- ``stats.json``: the counters (rejected setpoints, bad packets, ack timeouts ...) at stop.

Without a run directory the truth rows are kept in memory and nothing is written.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

CHUNK_ROWS = 4096
#: the truth record is on disk to within this much simulated time [s]
TRUTH_FLUSH_S = 0.25
#: the tlog is on disk to within this much wall time [s] (its stamps are wall time)
TLOG_FLUSH_S = 0.25
_NPY_HEADER_BYTES = 128  # fixed, so that the row count can be rewritten in place
_TLOG_STAMP = struct.Struct(">Q")


def _npy_header(rows: int, cols: int) -> bytes:
    text = f"{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}"
    pad = _NPY_HEADER_BYTES - 10 - len(text) - 1
    return (
        b"\x93NUMPY\x01\x00"
        + struct.pack("<H", _NPY_HEADER_BYTES - 10)
        + (text + " " * pad + "\n").encode("latin1")
    )


class Recorder:
    def __init__(
        self,
        run_dir: Path | None,
        columns: list[str],
        config: dict[str, Any],
        meta: dict[str, Any],
        truth: bool = True,
        tlog: bool = True,
    ):
        self.run_dir = run_dir
        self._cols = len(columns)
        self._buf = np.empty((CHUNK_ROWS, self._cols))
        self._n = 0
        self._rows_flushed = 0
        self._chunks: list[np.ndarray] = []
        self._lock = threading.Lock()
        self._truth_file = None
        self._truth_path: Path | None = None
        self._tlog = None
        self._tlog_flushed_us = 0
        self._keep_truth = truth
        self._flushed_t_s = -float("inf")  # simulated time of the last row flushed
        if run_dir is None:
            return
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.toml").write_text(tomli_w.dumps(config))
        (run_dir / "run.json").write_text(
            json.dumps({**meta, "truth_columns": list(columns)}, indent=2) + "\n"
        )
        if truth:
            self._truth_path = run_dir / "truth.npy"
            self._truth_file = self._truth_path.open("w+b")
            self._truth_file.write(_npy_header(0, self._cols))
        if tlog:
            self._tlog = (run_dir / "telemetry.tlog").open("wb", buffering=1 << 16)

    def append_truth(self, row: np.ndarray) -> None:
        if not self._keep_truth:
            return
        self._buf[self._n] = row
        self._n += 1
        if self._n == CHUNK_ROWS or (
            self._truth_file is not None and row[0] - self._flushed_t_s >= TRUTH_FLUSH_S
        ):
            with self._lock:
                self._flush_truth()

    def _flush_truth(self) -> None:
        rows = self._buf[: self._n]
        if self._n:
            self._flushed_t_s = float(rows[-1, 0])
        if self._truth_file is not None:
            self._truth_file.write(rows.tobytes())
            self._rows_flushed += self._n
            self._truth_file.seek(0)
            self._truth_file.write(_npy_header(self._rows_flushed, self._cols))
            self._truth_file.seek(0, 2)
            if self._tlog is not None:  # the telemetry as far as the truth
                self._tlog.flush()
        else:
            self._chunks.append(rows.copy())
            self._rows_flushed += self._n
        self._n = 0

    def tlog(self, packet: bytes) -> None:
        if self._tlog is not None:
            stamp_us = int(time.time() * 1e6)
            self._tlog.write(_TLOG_STAMP.pack(stamp_us) + packet)
            if stamp_us - self._tlog_flushed_us >= TLOG_FLUSH_S * 1e6:
                self._tlog.flush()
                self._tlog_flushed_us = stamp_us

    def truth(self) -> np.ndarray:
        """Every truth row so far (a copy)."""
        with self._lock:
            pending = self._buf[: self._n].copy()
            if self._truth_path is not None:
                if self._truth_file is not None:
                    self._truth_file.flush()
                flushed = np.load(self._truth_path)
            elif self._chunks:
                flushed = np.concatenate(self._chunks)
            else:
                flushed = np.empty((0, self._cols))
        return np.concatenate([flushed, pending])

    def close(self, stats: dict[str, Any]) -> None:
        with self._lock:
            self._flush_truth()
            if self._truth_file is not None:
                self._truth_file.close()
                self._truth_file = None
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None
        if self.run_dir is not None:
            (self.run_dir / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
