"""Where an experiment's runs execute: one interface, a local process pool or a Ray cluster.

The interface, all a caller needs (the study, the tuner and any other experiment):

    executor = make_executor("local", jobs=2)            # or ("ray", jobs, address="auto")
    results = executor.run(specs, on_done)               # [(spec, FlightResult | RunFailure)]
    executor.close()

- ``specs``: picklable run descriptions; each is flown by ``fn(spec)`` in a worker process
  (default :func:`dmrac.experiment.flight.fly_one`; ``fn`` must be a module-level function).
  A spec whose ``checkpoint_in`` is another spec's ``checkpoint_out`` starts only when that
  one has finished (and fails, without being flown, when it failed).
- A run that raises is run once more; if that fails too it comes back as a
  :class:`RunFailure` (never dropped). A dying worker process takes the local pool's other
  runs in flight with it, and nothing tells which one killed it, so a worker death counts
  apart: a run is reported failed after :data:`ATTEMPTS` raises or :data:`DEATHS` deaths.
  ``on_done(spec, result)`` is called as each run finishes, with the result or the failure.
- ``executor.run(specs, on_done, follow_up=next_runs)``: ``next_runs(spec, result)`` is
  called after ``on_done`` and returns the runs to start next (often none), e.g. a
  robustness ramp's next level once its level has passed; they start at once (a follow-up
  waits for no checkpoint) and come back in the list like the others.
- Order of the list: completion order. The workers run one run at a time each with one
  torch / BLAS thread (the runs are the parallelism).

``local`` is a ``ProcessPoolExecutor`` of ``jobs`` spawned processes on this machine.
``ray`` submits each run as a Ray task of one CPU: ``address`` ``auto`` (the cluster this
machine's ``ray start`` joined), ``HOST:PORT`` (a head's GCS address), or None (a private
local Ray instance of ``jobs`` CPUs, bound to 127.0.0.1, no dashboard). On a cluster of
several machines the run directories must be on a filesystem every node sees (the results
come back through Ray, but the records, checkpoints and figures are files). Ray is the
optional ``cluster`` extra (``pip install 'dmrac[cluster]'``).

A lockstep run is deterministic, so either engine gives the same metrics to the last digit
(tests/experiment/test_engine.py).
"""

from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from dmrac.errors import UserError

ENGINES = ("local", "ray")
#: how often a run is tried before it is reported as failed
ATTEMPTS = 2
#: how many worker deaths a run may see before it is reported as failed
DEATHS = 3
#: environment of every worker: one BLAS / OpenMP thread per run
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: "0": Ray resolves this node's address to 127.0.0.1 (``_node_ip_address`` alone is
#: replaced by the machine's own address on Linux)
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@dataclass(frozen=True)
class RunFailure:
    """A run that failed on every attempt: ``error`` is the last attempt's."""

    error: str
    attempts: int

    def __str__(self) -> str:
        return f"{self.error} (after {self.attempts} attempts)"


Outcome = Any  # the run function's result, or a RunFailure
OnDone = Callable[[Any, Outcome], None]
FollowUp = Callable[[Any, Outcome], Sequence[Any]]


def _default_fn():
    from dmrac.experiment.flight import fly_one

    return fly_one


def _init_worker() -> None:
    os.environ.update(WORKER_ENV)
    import torch

    torch.set_num_threads(1)


def _call(fn, spec):
    _init_worker()
    return fn(spec)


class Executor(ABC):
    """Runs specs on workers; see the module docstring for the contract."""

    name: str = ""
    workers: int = 1

    def run(
        self,
        specs: Sequence[Any],
        on_done: OnDone | None = None,
        fn=None,
        follow_up: FollowUp | None = None,
    ) -> list:
        fn = fn or _default_fn()
        on_done = on_done or (lambda spec, result: None)
        writers = {
            s.checkpoint_out for s in specs if getattr(s, "checkpoint_out", None) is not None
        }
        waiting = [s for s in specs if getattr(s, "checkpoint_in", None) in writers]
        attempts: dict[int, int] = {}
        deaths: dict[int, int] = {}
        results: list = []

        def finish(spec, outcome) -> None:
            results.append((spec, outcome))
            on_done(spec, outcome)
            for nxt in follow_up(spec, outcome) if follow_up is not None else ():
                launch(nxt)
            out = getattr(spec, "checkpoint_out", None)
            if out is None:
                return
            for dep in [w for w in waiting if w.checkpoint_in == out]:
                waiting.remove(dep)
                if isinstance(outcome, RunFailure):
                    finish(dep, RunFailure(f"the run it depends on failed: {outcome}", 0))
                else:
                    launch(dep)

        def launch(spec) -> None:
            self._submit(fn, spec)

        for spec in specs:
            if spec not in waiting:
                launch(spec)
        while self._pending():
            for spec, value, error, died in self._collect():
                if error is None:
                    finish(spec, value)
                    continue
                counts = deaths if died else attempts
                counts[id(spec)] = counts.get(id(spec), 0) + 1
                tries = attempts.get(id(spec), 0) + deaths.get(id(spec), 0)
                if attempts.get(id(spec), 0) < ATTEMPTS and deaths.get(id(spec), 0) < DEATHS:
                    launch(spec)
                else:
                    finish(spec, RunFailure(error, tries))
        for spec in waiting:  # unreachable unless a writer was missing from ``specs``
            finish(spec, RunFailure("the run writing its checkpoint never ran", 0))
        return results

    @abstractmethod
    def _submit(self, fn, spec) -> None: ...

    @abstractmethod
    def _pending(self) -> bool: ...

    @abstractmethod
    def _collect(self) -> list[tuple[Any, Any, str | None, bool]]:
        """Block until at least one run is done; ``(spec, result, error or None, the
        worker died)`` each."""

    def close(self) -> None:  # noqa: B027 (the local pool and Ray override it)
        """Release the workers."""

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "workers": self.workers}


class LocalExecutor(Executor):
    """``jobs`` spawned worker processes on this machine (no forked copies of threads or
    sockets); a pool broken by a dying worker is replaced and its runs retried."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        self.workers = jobs
        self._pool: ProcessPoolExecutor | None = None
        self._running: dict[Future, Any] = {}

    def _ensure_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx)
        return self._pool

    def _submit(self, fn, spec) -> None:
        try:
            future = self._ensure_pool().submit(_call, fn, spec)
        except BrokenProcessPool:
            self._pool = None
            future = self._ensure_pool().submit(_call, fn, spec)
        self._running[future] = spec

    def _pending(self) -> bool:
        return bool(self._running)

    def _collect(self):
        done, _ = wait(self._running, return_when=FIRST_COMPLETED)
        out = []
        broken = False
        for future in done:
            spec = self._running.pop(future)
            try:
                out.append((spec, future.result(), None, False))
            except BrokenProcessPool as exc:
                broken = True
                out.append((spec, None, f"worker process died: {exc}", True))
            except Exception as exc:  # a failed run is reported, the others go on
                out.append((spec, None, f"{type(exc).__name__}: {exc}", False))
        if broken and self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


class RayExecutor(Executor):
    """Each run a Ray task of one CPU on the cluster at ``address`` (see the module)."""

    name = "ray"

    def __init__(self, jobs: int, address: str | None) -> None:
        if address is None:
            # a local head on 127.0.0.1 alone: Ray's single-machine mode (its default on
            # macOS and Windows); read when ray is first imported, before ray.init
            os.environ.setdefault(RAY_LOOPBACK_ENV, "0")
        try:
            import ray
        except ImportError:
            raise UserError(
                "--engine ray needs Ray: pip install 'dmrac[cluster]' (or pip install ray)"
            ) from None
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        self._ray = ray
        self.address = address
        env = {"env_vars": dict(WORKER_ENV)}
        if not ray.is_initialized():
            if address is None:
                ray.init(
                    num_cpus=jobs,
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    log_to_driver=False,
                    runtime_env=env,
                )
            else:
                ray.init(address=address, log_to_driver=False, runtime_env=env)
        self.workers = int(ray.cluster_resources().get("CPU", jobs))
        self._task = ray.remote(num_cpus=1, max_retries=0)(_call)
        self._running: dict[Any, Any] = {}

    def _submit(self, fn, spec) -> None:
        self._running[self._task.remote(fn, spec)] = spec

    def _pending(self) -> bool:
        return bool(self._running)

    def _collect(self):
        ray = self._ray
        done, _ = ray.wait(list(self._running), num_returns=1)
        out = []
        for ref in done:
            spec = self._running.pop(ref)
            try:
                out.append((spec, ray.get(ref), None, False))
            except ray.exceptions.RayTaskError as exc:
                cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                out.append((spec, None, f"{type(cause).__name__}: {cause}", False))
            except ray.exceptions.RayError as exc:  # the worker died, the node was lost
                out.append((spec, None, f"{type(exc).__name__}: {exc}", True))
        return out

    def close(self) -> None:
        if self.address is None and self._ray.is_initialized():
            self._ray.shutdown()

    def describe(self) -> dict[str, Any]:
        nodes = [n for n in self._ray.nodes() if n.get("Alive")]
        return {
            "name": self.name,
            "workers": self.workers,
            "address": self.address or "local",
            "nodes": len(nodes),
        }


def make_executor(engine: str, jobs: int, address: str | None = None) -> Executor:
    """The executor ``engine`` (:data:`ENGINES`) with ``jobs`` workers (the local pool's
    processes; a private Ray instance's CPUs); ``address`` only for Ray."""
    if jobs < 1:
        raise UserError(f"--jobs must be at least 1, got {jobs}")
    if engine == "local":
        if address is not None:
            raise UserError("--address is for --engine ray")
        return LocalExecutor(jobs)
    if engine == "ray":
        return RayExecutor(jobs, address)
    raise UserError(f"unknown engine {engine!r}; known: {', '.join(ENGINES)}")


class ProgressLine:
    """The live line: runs done / total, failures, elapsed and ETA (from the mean wall time
    of the runs so far and the workers)."""

    def __init__(self, console, total: int, label: str = "runs") -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            "ETA",
            TimeRemainingColumn(),
            console=console,
        )
        self.task = self.progress.add_task(label, total=total)
        self.failed = 0
        self.t0 = time.perf_counter()

    def __enter__(self) -> ProgressLine:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.progress.__exit__(*exc)

    def done(self, tag: str, outcome: Outcome) -> None:
        if isinstance(outcome, RunFailure):
            self.failed += 1
            self.progress.console.print(f"[red]{tag}: failed: {outcome}")
        note = f" ({self.failed} failed)" if self.failed else ""
        self.progress.update(self.task, advance=1, description=f"{tag}{note}")

    def drop(self, count: int) -> None:
        """``count`` runs of the total will not be flown (a ramp that stopped early)."""
        total = self.progress.tasks[self.task].total or 0
        self.progress.update(self.task, total=max(0, total - count))
