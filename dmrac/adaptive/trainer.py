"""Training rounds of the whole DNN in a worker thread (the slow time scale of Algorithm 1).

Symbols: B buffer of (x_p, y_p); eta the SGD learning rate (paper eq:SGD2); a round =
``epochs`` passes of minibatch SGD (or Adam) over B's training split, then one publish.

Protocol with the control thread (no lock is held while training):
- the control step hands over a :class:`RoundRequest` (the candidates it accepted since its
  last request) with :meth:`Trainer.submit`, only when the trainer is idle;
- the trainer inserts the candidates into B (kernel test + SVD-max replacement, see
  :mod:`dmrac.adaptive.buffer`), trains, and publishes a :class:`RoundResult` by assigning one
  attribute; the result carries a new immutable :class:`FeatureSnapshot` and
  :class:`BufferView`, so a reader holds either the old round's weights or the new one's;
- a non-finite loss or any exception restores the weights the round started from, and the
  result carries the error and no snapshot: control keeps the last good weights; so does a
  round the supervisor's gate refuses (``RoundResult.rejected``,
  :class:`dmrac.adaptive.supervisor.RoundGate`);
- an exception outside a round ends the thread: :attr:`Trainer.failure` says why, and a
  lockstep wait for a round returns at once;
- :meth:`Trainer.stop` is seen between minibatches, so the thread joins within 1 s.

torch's intra-op thread count is process-wide; the trainer sets it to 1 so that training
takes one core and the control thread keeps the other. For the same reason the trainer
thread caps the BLAS pools (OpenBLAS under numpy/scipy, process-wide too) to one thread
while it runs, with threadpoolctl: a multi-threaded OpenBLAS on a busy 2-core machine
slows the buffer's small SVD search at random. The cap is lifted when the thread ends.
"""

from __future__ import annotations

import copy
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from dmrac.adaptive.buffer import BufferView, FeatureBuffer
from dmrac.adaptive.config import TrainerConfig
from dmrac.adaptive.network import DeepNet, FeatureSnapshot
from dmrac.adaptive.supervisor import RoundGate


@dataclass(frozen=True, eq=False)
class RoundRequest:
    index: int
    X: np.ndarray  # candidates' states (N x n)
    Y: np.ndarray  # candidates' labels (N x m)
    last_seq: int  # sequence number of the last candidate included
    seed: int


@dataclass(frozen=True, eq=False)
class RoundResult:
    index: int
    snapshot: FeatureSnapshot | None  # None: this round published no new weights
    view: BufferView
    losses: dict[str, tuple[float, ...]] = field(default_factory=dict)  # per epoch
    error: str | None = None
    rejected: str | None = None  # why the gate refused to publish the trained weights
    wall_s: float = 0.0
    buffer_count: int = 0
    buffer_sigma_min: float = 0.0
    #: with ``refit``: ridge least squares of B's labels on the new features (k x m)
    W_refit: np.ndarray | None = None


class _Stopped(Exception):
    pass


class InjectedCrash(RuntimeError):
    """The ``trainer-crash`` fault (:mod:`dmrac.adaptive.faults`)."""


#: ridge of the least-squares refit of W at a publish (``law.publish = "refit"``), relative
#: to the trace of the features' Gram matrix over k
REFIT_RIDGE = 1e-6


def _make_optimizer(
    name: str, params, lr: float, weight_decay: float = 0.0
) -> torch.optim.Optimizer:
    if name == "sgd":
        return torch.optim.SGD(params, lr=lr, weight_decay=weight_decay)
    # torch's fused CPU Adam: one kernel for all parameters instead of a Python loop over
    # them (docs/benchmarks.md, "Adaptive")
    return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=True)


def refit_weights(phi: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ridge least squares ``W = argmin |Phi W - Y|^2 + r |W|^2`` (k x m) with r
    :data:`REFIT_RIDGE` times the mean diagonal of ``Phi^T Phi``."""
    gram = phi.T @ phi
    ridge = REFIT_RIDGE * max(float(np.trace(gram)) / len(gram), 1e-12)
    return np.linalg.solve(gram + ridge * np.eye(len(gram)), phi.T @ y)


def _warm_up(optimizer: str) -> None:
    """One throwaway optimiser step, here at construction: torch's first ``step()`` imports
    ``torch._dynamo`` lazily (a second or so), which would otherwise land inside the first round,
    where a stop request could not interrupt it. SGD never calls ``step()`` (its update is
    the trainer's own), so it needs none: torch._dynamo is about 70 MB resident."""
    if optimizer == "sgd":
        return
    layer = torch.nn.Linear(1, 1)
    opt = _make_optimizer(optimizer, layer.parameters(), 1e-3)
    layer(torch.zeros(1, 1)).sum().backward()
    opt.step()


class Trainer:
    """Owns the torch network and buffer B; runs rounds on request in its own thread."""

    def __init__(
        self,
        net: DeepNet,
        buffer: FeatureBuffer,
        config: TrainerConfig,
        min_points: int,
        gate: RoundGate | None = None,
        refit: bool = False,
    ) -> None:
        """``gate``: asked before each publish (None: every trained round publishes);
        ``refit``: each published round carries :func:`refit_weights` on its features."""
        self.net, self.buffer, self.config = net, buffer, config
        self.min_points = min_points
        self.gate = gate
        self.refit = refit
        self.snapshot = net.snapshot(round_index=0)  # what the control path evaluates
        self.latest: RoundResult | None = None  # replaced, never mutated
        self.errors = 0
        self.failure: str | None = None  # why the thread died (None: it did not)
        self._crash = threading.Event()
        self._request: RoundRequest | None = None
        self._wake = threading.Event()
        self._done = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        _warm_up(config.optimizer)

    # -- control-thread side ---------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="dmrac-trainer", daemon=True)
        self._thread.start()

    @property
    def idle(self) -> bool:
        return self._request is None

    def submit(self, request: RoundRequest) -> None:
        if self._request is not None:
            raise RuntimeError("trainer is busy; submit only when idle")
        self._request = request
        self._wake.set()

    def wait(self, index: int, timeout_s: float) -> RoundResult | None:
        """Block until round ``index`` has published (lockstep); None on timeout or when
        the thread has died."""
        with self._done:
            self._done.wait_for(
                lambda: (
                    (self.latest is not None and self.latest.index >= index)
                    or self.failure is not None
                ),
                timeout_s,
            )
        latest = self.latest
        return latest if latest is not None and latest.index >= index else None

    def stop(self, timeout_s: float = 1.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def inject_crash(self) -> None:
        """Fault injection: the thread raises :class:`InjectedCrash` at its next check (idle,
        or once the round it is in has trained, before that round publishes)."""
        self._crash.set()
        self._wake.set()

    # -- trainer-thread side ---------------------------------------------------------
    def _loop(self) -> None:
        torch.set_num_threads(1)
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                self._serve()
        except Exception as exc:  # the thread ends; control reads `failure` and falls back
            with self._done:
                self.failure = f"{type(exc).__name__}: {exc}"
                self._done.notify_all()

    def _check_crash(self) -> None:
        if self._crash.is_set():
            raise InjectedCrash("injected fault: trainer-crash")

    def _serve(self) -> None:
        while not self._stop.is_set():
            self._check_crash()
            if not self._wake.wait(0.05):
                continue
            self._wake.clear()
            self._check_crash()
            request = self._request
            if request is None:
                continue
            try:
                result = self.run_round(request)
            except _Stopped:
                return
            self._check_crash()
            self._publish(result)

    def _publish(self, result: RoundResult) -> None:
        if result.snapshot is not None:
            self.snapshot = result.snapshot
        with self._done:
            self.latest = result
            self._request = None
            self._done.notify_all()

    def run_round(self, request: RoundRequest) -> RoundResult:
        """Insert the candidates, train if B holds at least M points; never raises an
        exception out of training (it becomes ``RoundResult.error``)."""
        t0 = time.perf_counter()
        for x, y in zip(request.X, request.Y, strict=True):
            self.buffer.offer(x, y, self.snapshot.phi(x))
        snapshot, losses, error, rejected, W_refit = None, {}, None, None, None
        if self.buffer.count >= self.min_points:
            good = copy.deepcopy(self.net.state_dict())
            try:
                losses = self._train(request.seed)
                rejected = None if self.gate is None else self.gate.refuse(losses)
                if rejected is None:
                    snapshot = self.net.snapshot(round_index=request.index)
                    self.buffer.refeature(snapshot.phi_batch(self.buffer.states))
                    if self.refit:
                        count = self.buffer.count
                        W_refit = refit_weights(self.buffer.Phi[:count], self.buffer.Y[:count])
                else:  # the last good weights stay, as after a failed round
                    self.net.load_state_dict(good)
            except _Stopped:
                raise
            except Exception as exc:  # training must never reach the control loop
                self.net.load_state_dict(good)
                snapshot, error = None, f"{type(exc).__name__}: {exc}"
                self.errors += 1
        return RoundResult(
            index=request.index,
            snapshot=snapshot,
            view=self.buffer.view(request.last_seq),
            losses=losses,
            error=error,
            rejected=rejected,
            wall_s=time.perf_counter() - t0,
            buffer_count=self.buffer.count,
            buffer_sigma_min=self.buffer.sigma_min(),
            W_refit=W_refit,
        )

    def _train(self, seed: int) -> dict[str, tuple[float, ...]]:
        cfg = self.config
        count = self.buffer.count
        generator = torch.Generator().manual_seed(seed)
        order = torch.randperm(count, generator=generator)
        n_val = int(round(cfg.val_fraction * count))
        n_test = int(round(cfg.test_fraction * count))
        splits = {
            "val": order[:n_val],
            "test": order[n_val : n_val + n_test],
            "train": order[n_val + n_test :],
        }
        X = torch.from_numpy(self.buffer.X[:count].astype(np.float32))
        Y = torch.from_numpy(self.buffer.Y[:count].astype(np.float32))
        data = {name: (X[idx], Y[idx]) for name, idx in splits.items()}
        x_train, y_train = data["train"]
        params = list(self.net.parameters())
        # Plain SGD is applied below in one fused op; torch.optim.SGD does the same
        # arithmetic (p -= eta * g) but with Python bookkeeping per parameter, and Python
        # time here is GIL time taken from the control thread.
        optimizer = (
            None
            if cfg.optimizer == "sgd" and cfg.weight_decay == 0.0
            else _make_optimizer(cfg.optimizer, params, cfg.lr, cfg.weight_decay)
        )
        history: dict[str, list[float]] = {name: [] for name in data}
        best_val, best_state = float("inf"), None
        for epoch in range(cfg.epochs):
            perm = torch.randperm(len(x_train), generator=generator)
            # one gather per epoch, minibatches as views of it (fewer ops per minibatch);
            # split() of an empty split would still give one (empty) batch
            x_batches = x_train[perm].split(cfg.batch_size) if len(perm) else ()
            y_batches = y_train[perm].split(cfg.batch_size) if len(perm) else ()
            for x_batch, y_batch in zip(x_batches, y_batches, strict=True):
                if self._stop.is_set():
                    raise _Stopped
                loss = torch.nn.functional.mse_loss(self.net(x_batch), y_batch)
                grads = torch.autograd.grad(loss, params)
                if optimizer is None:
                    with torch.no_grad():
                        torch._foreach_add_(params, grads, alpha=-cfg.lr)
                else:
                    for param, grad in zip(params, grads, strict=True):
                        param.grad = grad
                    optimizer.step()
            with torch.no_grad():
                for name, (xs, ys) in data.items():
                    value = (
                        float(torch.nn.functional.mse_loss(self.net(xs), ys)) if len(xs) else 0.0
                    )
                    history[name].append(value)
            if not all(np.isfinite(v[-1]) for v in history.values()):
                raise FloatingPointError(f"non-finite loss at epoch {epoch}")
            if cfg.early_stopping and history["val"][-1] < best_val:
                best_val = history["val"][-1]
                best_state = {k: v.clone() for k, v in self.net.state_dict().items()}
        if best_state is not None:  # early stopping: the epoch of the lowest validation loss
            self.net.load_state_dict(best_state)
        return {name: tuple(v) for name, v in history.items()}
