"""``dmrac bench --only adaptive``: the DMRAC control step and training round, paper network.

Setup: the companion's attitude loop (n = 6, m = 3), the paper's config (200-100 tanh,
p_max = 250, SGD eta = 0.01, minibatch 32, 100 epochs), buffer B full (250 points).

- ``dmrac_step_p50_us`` / ``_p99_us``: one ``step()`` (features from the numpy snapshot, law,
  kernel test against B) with the trainer idle;
- ``dmrac_step_p50_training_us`` / ``_p99_training_us``: the same while the trainer runs
  rounds back to back on the other core; steps are paced 1 ms apart (a real loop waits for
  telemetry between steps; back-to-back calls would only measure GIL hand-offs);
- ``dmrac_step_p50_paced_us`` / ``_p99_paced_us``: paced as the previous, trainer idle: what
  the pause alone costs a step (caches and CPU cold after the sleep), so that the training
  figures' difference from it is the trainer's;
- ``training_round_s``: median wall time of one 100-epoch round over the 250 points;
- ``buffer_insert_full_ms``: median time of one insertion into a full B (p_max = 250,
  k = 101 features: the singular-value-maximising swap search; a naive search of 250 SVDs
  takes ~0.7 s), done in the trainer thread;
- ``companion_rss_mb``: peak resident memory of the measuring process (Python, numpy,
  torch, one DMRAC controller with its trainer).

The measurement runs in a child process with one BLAS thread (``OPENBLAS_NUM_THREADS=1``),
as the companion should run: OpenBLAS's thread pool on a busy 2-core machine makes small
linear-algebra calls slower at random.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

#: the figures run() reports (the docstring above defines each)
FIGURES = (
    "dmrac_step_p50_us",
    "dmrac_step_p99_us",
    "dmrac_step_p50_paced_us",
    "dmrac_step_p99_paced_us",
    "dmrac_step_p50_training_us",
    "dmrac_step_p99_training_us",
    "dmrac_rounds_during_training_steps",
    "training_round_s",
    "buffer_insert_full_ms",
    "companion_rss_mb",
)
_CHILD = (
    "import json, sys; from dmrac.bench.adaptive import _measure; "
    "print(json.dumps(_measure(sys.argv[1] == '1')))"
)


def run(quick: bool = False) -> dict[str, float]:
    env = {
        **os.environ,
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, "1" if quick else "0"],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _measure(quick: bool) -> dict[str, float]:
    import resource

    import numpy as np
    import torch

    from dmrac.adaptive.config import AdaptiveConfig, TrainerConfig
    from dmrac.adaptive.controllers import DMRACController, make_controller
    from dmrac.adaptive.trainer import RoundRequest

    torch.set_num_threads(1)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    B = np.vstack([np.zeros((3, 3)), np.diag([8.0, 8.0, 4.0])])
    cfg = AdaptiveConfig.paper().replace(trainer=TrainerConfig(lockstep=False, round_period_s=0.05))
    controller = make_controller("dmrac", A, B, cfg)
    assert isinstance(controller, DMRACController)
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.5, 0.5, (250, 6))
    Y = rng.normal(0.0, 0.1, (250, 3))
    trainer = controller.trainer
    rounds = [trainer.run_round(RoundRequest(1, X, Y, last_seq=0, seed=1))]
    for i in range(2 if quick else 4):
        rounds.append(trainer.run_round(RoundRequest(i + 2, X[:0], Y[:0], last_seq=0, seed=i + 2)))
    controller.apply_round(rounds[-1], X[0], 0.0)  # B full, last round's weights in place
    n_steps = 1000 if quick else 5000
    r = np.array([0.1, -0.1, 0.0])

    def timed_steps(t0: float, pace_s: float, training: bool) -> list[float]:
        times = []
        for i in range(n_steps):
            x = X[i % 250] + rng.normal(0.0, 0.05, 6)
            start = time.perf_counter()
            controller.step(x, r, 0.05, t_s=t0 + 0.05 * i)
            times.append(time.perf_counter() - start)
            if training:
                assert controller.trainer.alive
            if pace_s:
                time.sleep(pace_s)
        return times

    controller.rounds.paused = True  # trainer idle for the first measurements
    idle = timed_steps(0.0, 0.0, False)
    paced = timed_steps(500.0, 1e-3, False)
    controller.rounds.paused = False  # rounds back to back
    busy = timed_steps(1000.0, 1e-3, True)
    published = controller.rounds.published
    controller.close()
    us = 1e6
    return {
        "dmrac_step_p50_us": float(np.percentile(idle, 50) * us),
        "dmrac_step_p99_us": float(np.percentile(idle, 99) * us),
        "dmrac_step_p50_paced_us": float(np.percentile(paced, 50) * us),
        "dmrac_step_p99_paced_us": float(np.percentile(paced, 99) * us),
        "dmrac_step_p50_training_us": float(np.percentile(busy, 50) * us),
        "dmrac_step_p99_training_us": float(np.percentile(busy, 99) * us),
        "dmrac_rounds_during_training_steps": float(published),
        "training_round_s": float(np.median([res.wall_s for res in rounds[1:]])),
        "buffer_insert_full_ms": _full_buffer_insert_ms(rng, 20 if quick else 50),
        "companion_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _full_buffer_insert_ms(rng, n_offers: int) -> float:
    import numpy as np

    from dmrac.adaptive.buffer import FeatureBuffer

    buffer = FeatureBuffer(6, 3, 101, 250, zeta_tol=0.0)
    while not buffer.full:
        buffer.offer(rng.normal(size=6), rng.normal(size=3), rng.normal(size=101))
    times = []
    for _ in range(n_offers):
        start = time.perf_counter()
        buffer.offer(rng.normal(size=6), rng.normal(size=3), rng.normal(size=101))
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)
