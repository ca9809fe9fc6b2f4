"""The control thread's side of DMRAC's training rounds (the slow time scale of Algorithm 1).

Symbols:
  B          buffer of training pairs (z_p, y_p); it belongs to the trainer thread
             (:class:`dmrac.adaptive.buffer.FeatureBuffer`); control reads a published
             :class:`~dmrac.adaptive.buffer.BufferView` of its features
  candidate  a pair (z, y) from one control step that passed the kernel test
  seq        running number of the accepted candidates; a view carries the last seq the
             trainer has inserted
  M          ``buffer.min_points``: no round is requested before B and the queue hold M
  period     ``trainer.round_period_s`` [s, control time]: from a request to the step that
             applies its result, and the least time between two requests

The protocol (the trainer's side is :class:`dmrac.adaptive.trainer.Trainer`):

1. :meth:`TrainingRounds.offer`: a candidate novel against both the published view of B
   and the candidates queued since (``gamma >= zeta_tol``) is queued with the next seq;
2. :meth:`TrainingRounds.request`: when the trainer is idle, no round is in flight, a
   period has passed since the last request and B plus the queue hold at least M points,
   the candidates queued since the last request go to the trainer, seeded by the network
   seed and the round number;
3. :meth:`TrainingRounds.collect`: the result is taken up exactly one period after the
   request in lockstep (the step waits for a late round, at most :data:`LOCKSTEP_WAIT_S`
   of wall time, then stops waiting and takes it whenever it comes, recording the lateness
   as an error), otherwise at the first step after the trainer published it; a round in
   flight when the trainer thread died is dropped, and no round is requested after that;
4. :meth:`TrainingRounds.apply`: the new snapshot (if the round published one) and view
   replace the old ones by reference, the queued candidates the trainer has inserted are
   dropped, and a :class:`RoundRecord` is logged.

The control law decides what to do with a result before it is applied (DMRAC sets W to
the new last layer); see :class:`dmrac.adaptive.controllers.DMRACController`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dmrac.adaptive.buffer import kernel_gamma
from dmrac.adaptive.config import AdaptiveConfig
from dmrac.adaptive.network import FeatureSnapshot
from dmrac.adaptive.trainer import RoundRequest, RoundResult, Trainer

#: wall-clock seconds a lockstep step waits for a late round before it stops waiting
LOCKSTEP_WAIT_S = 30.0
#: tolerance [s] on "one period has passed": control times are sums of float steps
_DUE_TOL_S = 1e-9
#: multiplier of the network seed in a round's seed (a prime: rounds of different network
#: seeds do not share training seeds)
_SEED_STRIDE = 1_000_003


@dataclass(frozen=True)
class RoundRecord:
    """One applied round, as logged: ``t_s`` the control time it was applied at,
    ``wall_s`` the trainer's wall time on it, ``nu_jump`` the largest change of a component
    of nu_ad at the current input when its weights were swapped in (None: nothing
    published), ``losses`` the per-epoch MSE of each split, ``rejected`` why the
    supervisor's gate kept a trained round from publishing."""

    index: int
    t_s: float
    wall_s: float
    published: bool
    nu_jump: float | None
    error: str | None
    buffer_count: int
    buffer_sigma_min: float
    losses: dict[str, tuple[float, ...]]
    rejected: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The record as plain data (the experiment's ``rounds.json``)."""
        return {
            "round": self.index,
            "t_s": self.t_s,
            "wall_s": self.wall_s,
            "published": self.published,
            "nu_jump": self.nu_jump,
            "error": self.error,
            "buffer_count": self.buffer_count,
            "buffer_sigma_min": self.buffer_sigma_min,
            "losses": self.losses,
            "rejected": self.rejected,
        }


@dataclass
class _InFlight:
    index: int
    due_s: float | None  # None after a restart: due one period after the next step
    blocking: bool = True  # lockstep waits for it; False once it was later than the wait


class _Queue:
    """Candidates accepted by the control step but not yet in a published view of B."""

    def __init__(self, capacity: int, n: int, m: int, k: int) -> None:
        self.X = np.zeros((capacity, n))
        self.Y = np.zeros((capacity, m))
        self.phi = np.zeros((capacity, k))
        self.norm2 = np.zeros(capacity)
        self.seq = np.zeros(capacity, dtype=np.int64)
        self.count = 0

    @property
    def full(self) -> bool:
        return self.count == len(self.seq)

    def add(self, x: np.ndarray, y: np.ndarray, phi: np.ndarray, seq: int) -> None:
        i = self.count
        self.X[i], self.Y[i], self.phi[i], self.norm2[i], self.seq[i] = x, y, phi, phi @ phi, seq
        self.count += 1

    def gamma(self, phi: np.ndarray) -> float:
        return kernel_gamma(phi, self.phi[: self.count], self.norm2[: self.count])

    def after(self, seq: int) -> tuple[np.ndarray, np.ndarray]:
        rows = self.seq[: self.count] > seq
        return self.X[: self.count][rows].copy(), self.Y[: self.count][rows].copy()

    def confirm(self, seq: int) -> None:
        """Drop the rows the trainer has processed (seq <= ``seq``)."""
        keep = np.flatnonzero(self.seq[: self.count] > seq)
        for arr in (self.X, self.Y, self.phi, self.norm2, self.seq):
            arr[: len(keep)] = arr[keep]
        self.count = len(keep)


class TrainingRounds:
    """Requests, collects and applies the trainer's rounds for one DMRAC controller.

    Owns what the control step reads of the trainer's work: the published
    :class:`FeatureSnapshot` (``snapshot``) and view of B (``view``), plus the queue of
    candidates on their way to B, the round in flight and the log. Single-threaded: only
    the control thread calls it.
    """

    def __init__(self, trainer: Trainer, config: AdaptiveConfig, n: int, m: int) -> None:
        """``n``: size of the network's input z; ``m``: of its output (nu_ad)."""
        self.trainer = trainer
        self._config = config
        self.snapshot: FeatureSnapshot = trainer.snapshot
        self.view = trainer.buffer.view(seq=0)
        self._queue = _Queue(config.buffer.p_max, n, m, self.snapshot.k)
        #: when True the control step requests no rounds (a test or a benchmark drives the
        #: trainer itself); rounds already in flight are still collected
        self.paused = False
        self.log: list[RoundRecord] = []
        self.published = 0
        self.last_jump = 0.0
        self.max_jump = 0.0
        self.overflow = 0  # novel candidates dropped because the queue was full
        self.last_error: str | None = None
        self._seq = 0
        self._submitted_seq = 0
        self._round = 0
        self._inflight: _InFlight | None = None
        self._next_request_s = -math.inf
        # Compile the feature and kernel-test kernels now (read-only view and writable
        # queue are two specialisations): numba holds the GIL while it compiles or loads
        # its cache, which must not happen mid-flight in either thread.
        self.novelty(self.snapshot.phi(np.zeros(n)))
        self.snapshot.phi_batch(np.zeros((1, n)))

    # -- what the control step reads ----------------------------------------------------
    @property
    def in_flight(self) -> bool:
        """A round was requested and its result not yet applied."""
        return self._inflight is not None

    @property
    def buffer_size(self) -> int:
        """Points in B as of the last applied round."""
        return self.view.count

    @property
    def pending(self) -> int:
        """Candidates queued for B that the trainer has not yet inserted."""
        return self._queue.count

    def novelty(self, phi: np.ndarray) -> float:
        """Kernel-test gamma of features ``phi`` against the view of B and the queue."""
        return min(self.view.gamma(phi), self._queue.gamma(phi))

    def internals(self) -> dict[str, float]:
        return {
            "buffer_size": float(self.buffer_size),
            "buffer_pending": float(self.pending),
            "training_rounds": float(self.published),
            "last_publish_jump": float(self.last_jump),
            "max_publish_jump": float(self.max_jump),
            "trainer_errors": float(self.trainer.errors),
            "trainer_alive": float(self.trainer.alive),
            "candidates_overflow": float(self.overflow),
        }

    # -- the protocol, in the order of one step ------------------------------------------
    def collect(self, t_s: float) -> RoundResult | None:
        """The result of the round in flight if it is to be applied at control time
        ``t_s`` [s], else None (see the module docstring, step 3). The caller hands it to
        :meth:`apply`."""
        flight = self._inflight
        if flight is None:
            return None
        if self.trainer.failure is not None and not self._published(flight.index):
            return self._lose(flight)
        period = self._config.trainer.round_period_s
        if flight.due_s is None:
            flight.due_s = t_s + period
            self._next_request_s = t_s + period
        if self._config.trainer.lockstep and flight.blocking:
            if t_s < flight.due_s - _DUE_TOL_S:
                return None
            result = self.trainer.wait(flight.index, LOCKSTEP_WAIT_S)
            if result is None and self.trainer.failure is not None:
                return self._lose(flight)
            if result is None:
                flight.blocking = False
                self.last_error = f"round {flight.index} later than {LOCKSTEP_WAIT_S} s"
                return None
        else:
            result = self.trainer.latest
            if result is None or result.index < flight.index:
                return None
        self._inflight = None
        return result

    def _published(self, index: int) -> bool:
        latest = self.trainer.latest
        return latest is not None and latest.index >= index

    def _lose(self, flight: _InFlight) -> None:
        """Drop the round in flight: the trainer thread died before it published."""
        self._inflight = None
        self.last_error = f"round {flight.index} lost: trainer thread died ({self.trainer.failure})"

    def apply(self, result: RoundResult, t_s: float, nu_jump: float | None) -> None:
        """Take up ``result`` at control time ``t_s`` [s]; ``nu_jump``: the change of nu_ad
        its weights caused (None when it published none)."""
        self.view = result.view
        self._queue.confirm(result.view.seq)
        if result.error is not None:
            self.last_error = result.error
        if result.snapshot is not None:
            self.snapshot = result.snapshot
            self.published += 1
        if nu_jump is not None:
            self.last_jump = nu_jump
            self.max_jump = max(self.max_jump, nu_jump)
        self.log.append(
            RoundRecord(
                index=result.index,
                t_s=t_s,
                wall_s=result.wall_s,
                published=result.snapshot is not None,
                nu_jump=nu_jump,
                error=result.error,
                buffer_count=result.buffer_count,
                buffer_sigma_min=result.buffer_sigma_min,
                losses=result.losses,
                rejected=result.rejected,
            )
        )

    def offer(self, z: np.ndarray, y: np.ndarray, phi: np.ndarray) -> None:
        """Queue the candidate (z, y) if it is novel; ``phi``: the features the control
        step computed this step (a pre-screen: the trainer re-tests with Phi(z) of the
        snapshot it inserts under)."""
        if self.novelty(phi) < self._config.buffer.zeta_tol:
            return
        if self._queue.full:
            self.overflow += 1
            return
        self._seq += 1
        self._queue.add(z, y, phi, self._seq)

    def request(self, t_s: float) -> None:
        """Hand the trainer a round at control time ``t_s`` [s] if one is due."""
        if self.paused or self._inflight is not None or not self.trainer.idle:
            return
        if self.trainer.failure is not None:
            return
        if t_s < self._next_request_s:
            return
        if self.view.count + self._queue.count < self._config.buffer.min_points:
            return
        X, Y = self._queue.after(self._submitted_seq)
        self._round += 1
        seed = self._config.network.seed * _SEED_STRIDE + self._round
        self.trainer.submit(RoundRequest(self._round, X, Y, self._seq, seed))
        period = self._config.trainer.round_period_s
        self._inflight = _InFlight(self._round, t_s + period)
        self._submitted_seq = self._seq
        self._next_request_s = t_s + period

    def restart(self) -> None:
        """A new run of the controller: its control time may start anew, so a round in
        flight becomes due one period after the next step and the next request may come
        at once."""
        if self._inflight is not None:
            self._inflight.due_s = None
        self._next_request_s = -math.inf

    # -- checkpoint state -----------------------------------------------------------------
    def network_state(self) -> tuple[dict[str, torch.Tensor], int]:
        """The network's ``state_dict`` as control uses it, and the round it is from.

        While a round is in flight the trainer may be mid-round on the torch module, so the
        state is rebuilt from the published snapshot instead."""
        net = self.trainer.net
        if self._inflight is not None:
            state = net.state_from_snapshot(self.snapshot)
        else:
            state = {k: v.clone() for k, v in net.state_dict().items()}
        return state, self.snapshot.round_index

    def load_network_state(self, state: dict[str, torch.Tensor], round_index: int) -> None:
        """Load network weights (before the first round): the module, the trainer's and
        the control path's snapshot all take them."""
        if self._inflight is not None:
            raise RuntimeError("load a checkpoint before the first training round")
        net = self.trainer.net
        net.load_state_dict(state)
        self.snapshot = net.snapshot(round_index=round_index)
        self.trainer.snapshot = self.snapshot
