"""The experiment's executors (dmrac/experiment/engine.py): dependencies, retries and
failures reported, and a lockstep run's metrics equal to the last digit on the local pool,
on a Ray head the test starts (127.0.0.1 only), and from one run to the next."""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from dmrac.errors import UserError
from dmrac.experiment import study
from dmrac.experiment.engine import ATTEMPTS, RAY_LOOPBACK_ENV, RunFailure, make_executor

pytestmark = pytest.mark.timeout(300)


@dataclass(frozen=True)
class Job:
    """A stand-in spec for the scheduling tests: ``marker`` is a file the job counts its
    attempts in (the workers are other processes)."""

    name: str
    marker: Path
    fail_times: int = 0  # attempts that raise before one succeeds
    die: bool = False  # the worker process exits instead of raising
    checkpoint_in: Path | None = None
    checkpoint_out: Path | None = None


#: a job that fails this many times never succeeds: a run lost with a dying worker is retried
#: without counting as an attempt, so a job that failed exactly ATTEMPTS times could succeed
#: on the retry the pool's death gave it (seen: "broken ok on attempt 3")
NEVER = 1_000_000


def job(spec: Job) -> str:
    attempt = len(spec.marker.read_text()) if spec.marker.exists() else 0
    spec.marker.write_text("x" * (attempt + 1))
    if spec.checkpoint_in is not None and not spec.checkpoint_in.exists():
        raise RuntimeError("ran before the job it depends on")
    if attempt < spec.fail_times:
        if spec.die:
            os._exit(3)
        raise ValueError(f"{spec.name} failed on attempt {attempt + 1}")
    if spec.checkpoint_out is not None:
        spec.checkpoint_out.write_text("done")
    return f"{spec.name} ok on attempt {attempt + 1}"


def test_local_pool_retries_once_reports_failures_and_orders_dependencies(tmp_path):
    ckpt = tmp_path / "ckpt"
    jobs = [
        Job("ok", tmp_path / "a"),
        Job("flaky", tmp_path / "b", fail_times=1),
        Job("broken", tmp_path / "c", fail_times=NEVER),
        Job("dies once", tmp_path / "d", fail_times=1, die=True),
        Job("writer", tmp_path / "e", checkpoint_out=ckpt),
        Job("reader", tmp_path / "f", checkpoint_in=ckpt),
        Job("broken writer", tmp_path / "h", fail_times=NEVER, checkpoint_out=tmp_path / "x"),
        Job("its reader", tmp_path / "i", checkpoint_in=tmp_path / "x"),
    ]
    seen = []
    executor = make_executor("local", 2)
    try:
        results = dict(
            (s.name, r) for s, r in executor.run(jobs, lambda s, r: seen.append(s.name), job)
        )
    finally:
        executor.close()
    assert sorted(seen) == sorted(j.name for j in jobs)  # every job reported, none dropped
    assert results["ok"] == "ok ok on attempt 1"
    # a dying worker may take runs in flight with it: they are retried, not failed
    assert results["flaky"].startswith("flaky ok on attempt")
    assert results["dies once"] == "dies once ok on attempt 2"  # the pool was replaced
    assert isinstance(results["broken"], RunFailure) and results["broken"].attempts >= ATTEMPTS
    assert "broken failed on attempt" in results["broken"].error
    assert results["reader"] == "reader ok on attempt 1"  # after its writer
    assert isinstance(results["its reader"], RunFailure)
    assert "depends on failed" in results["its reader"].error
    assert not (tmp_path / "i").exists()  # never flown


def test_bad_engine_arguments_are_refused():
    with pytest.raises(UserError, match="jobs"):
        make_executor("local", 0)
    with pytest.raises(UserError, match="address"):
        make_executor("local", 2, "auto")
    with pytest.raises(UserError, match="unknown engine"):
        make_executor("slurm", 2)


def _specs(out: Path):
    """Two short lockstep runs: a training DMRAC (its rounds in lockstep) and the
    autopilot's own position controller."""
    cfg = study.load()
    return [
        cfg.spec(out, name, 100, 8.0, part="engine", scenario="paper")
        for name in ("dmrac_position", "autopilot_position")
    ]


@pytest.mark.slow
def test_a_lockstep_run_gives_the_same_metrics_on_the_pool_and_on_ray(tmp_path):
    """The same runs in other processes, on another engine: the same floats (a rerun on the
    pool itself adds nothing that Ray's run does not already show)."""
    os.environ.setdefault(RAY_LOOPBACK_ENV, "0")  # before ray is imported (see engine)
    ray = pytest.importorskip("ray")
    runs = {}
    executor = make_executor("local", 2)
    try:
        runs["local"] = executor.run(_specs(tmp_path / "local"))
    finally:
        executor.close()
    # a Ray head of this test's own: 127.0.0.1, no dashboard, no usage stats
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    assert not ray.is_initialized()
    executor = make_executor("ray", 2)
    try:
        assert executor.describe()["name"] == "ray"
        assert all(n["NodeManagerAddress"] == "127.0.0.1" for n in ray.nodes())
        runs["ray"] = executor.run(_specs(tmp_path / "ray"))
    finally:
        executor.close()
    assert not ray.is_initialized()
    metrics = {}
    for label, results in runs.items():
        for spec, result in results:
            assert not isinstance(result, RunFailure), result
            assert result.flew_trajectory and result.deterministic, result
            metrics[(label, spec.controller)] = result.metrics
    for name in ("dmrac_position", "autopilot_position"):
        # the same floats, bit for bit
        # (NaN where a run has no such figure: the autopilot's own controller)
        same = pytest.approx(metrics[("local", name)], rel=0.0, abs=0.0, nan_ok=True)
        assert metrics[("ray", name)] == same, name
    trained = next(r for s, r in runs["ray"] if s.controller == "dmrac_position")
    assert trained.learning["rounds_published"] > 0


def test_spec_fields_cross_a_process_boundary(tmp_path):
    import pickle

    spec = _specs(tmp_path)[0]
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert replace(spec, seed=1) != spec
