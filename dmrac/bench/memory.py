"""Companion memory benchmark: the resident set of a ``dmrac fly`` process in flight.

Two lockstep circles against the plant (``dmrac sitl --lockstep``, its own process): first
DMRAC training (torch, the trainer thread, numba kernels), which leaves its network as a
checkpoint, then that network flown frozen (``dmrac fly --frozen``: numpy alone). The
companion is the real command-line process; its VmRSS (/proc/PID/status, Linux) is
sampled every SAMPLE_S from start to exit and the largest sample is the figure [MB].
Plots are off (a board has no use for them; matplotlib would add its own share at the
end). Targets: frozen <= 200 MB, training < 450 MB.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dmrac.net import free_udp_port

FIGURES = ("companion_rss_mb_frozen", "companion_rss_mb_training")
SAMPLE_S = 0.05
#: MB per kB of /proc's VmRSS
_MB_PER_KB = 1.0 / 1024.0


def rss_kb(pid: int) -> int | None:
    """The process's resident set [kB] now, or None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def _flight(args: list[str], out: Path, name: str) -> tuple[float, Path]:
    """(largest VmRSS [MB], run directory) of one ``dmrac fly`` against its own plant."""
    port = free_udp_port()
    plant = subprocess.Popen(
        [sys.executable, "-m", "dmrac", "sitl", "--lockstep", "--scenario", "calm"]
        + ["--link", f"udpin://127.0.0.1:{port}", "--out", str(out / f"plant-{name}")],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        if not plant.stdout.readline().startswith("dmrac sitl:"):
            raise RuntimeError("dmrac sitl did not start")
        runs = out / f"runs-{name}"
        companion = subprocess.Popen(
            [sys.executable, "-m", "dmrac", "fly", "--connect", f"udpout://127.0.0.1:{port}"]
            + args
            + ["--out", str(runs)],
            stderr=subprocess.PIPE,
            text=True,
        )
        peak = 0
        while companion.poll() is None:
            peak = max(peak, rss_kb(companion.pid) or 0)
            time.sleep(SAMPLE_S)
        err = companion.stderr.read()
        if companion.returncode != 0 or "completed:" not in err:
            raise RuntimeError(f"the {name} flight did not complete: {err.strip()}")
    finally:
        plant.terminate()
        plant.wait(10.0)
    (run_dir,) = runs.iterdir()
    return peak * _MB_PER_KB, run_dir


def run(quick: bool = False) -> dict[str, float]:
    laps = 0.5 if quick else 2.0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        config = out / "fly.toml"
        config.write_text(f"[record]\nplots = false\n[trajectory]\nlaps = {laps}\n")
        common = ["--trajectory", "circle", "--config", str(config)]
        training_mb, run_dir = _flight(["--controller", "dmrac", *common], out, "training")
        frozen_mb, _ = _flight(["--frozen", str(run_dir / "dmrac.ckpt"), *common], out, "frozen")
    return {"companion_rss_mb_frozen": frozen_mb, "companion_rss_mb_training": training_mb}
