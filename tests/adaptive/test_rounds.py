"""The round protocol on its own: when rounds are requested, collected and applied."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from dmrac.adaptive.buffer import FeatureBuffer
from dmrac.adaptive.config import AdaptiveConfig, BufferConfig, NetworkConfig, TrainerConfig
from dmrac.adaptive.network import DeepNet
from dmrac.adaptive.rounds import RoundRecord, TrainingRounds
from dmrac.adaptive.trainer import Trainer

PERIOD_S = 1.0
MIN_POINTS = 2


def _make(zeta_tol: float = 0.0, p_max: int = 20, lockstep: bool = True) -> TrainingRounds:
    cfg = AdaptiveConfig(
        network=NetworkConfig(hidden=(8,)),
        buffer=BufferConfig(p_max=p_max, zeta_tol=zeta_tol, min_points=MIN_POINTS),
        trainer=TrainerConfig(
            epochs=1, optimizer="adam", lr=1e-3, round_period_s=PERIOD_S, lockstep=lockstep
        ),
    )
    net = DeepNet(2, 1, cfg.network)
    trainer = Trainer(net, FeatureBuffer(2, 1, net.k, p_max, zeta_tol), cfg.trainer, MIN_POINTS)
    return TrainingRounds(trainer, cfg, 2, 1)


@pytest.fixture
def rounds() -> Iterator[TrainingRounds]:
    made = _make()
    made.trainer.start()
    yield made
    made.trainer.stop()


def _offer(rounds: TrainingRounds, *points: tuple[float, float]) -> None:
    for p in points:
        z = np.array(p, dtype=float)
        rounds.offer(z, np.array([0.5]), rounds.snapshot.phi(z))


@pytest.mark.timeout(30)
def test_lockstep_round_is_requested_at_m_points_and_applied_one_period_later(rounds) -> None:
    _offer(rounds, (0.1, 0.0))
    rounds.request(0.0)
    assert not rounds.in_flight  # B and the queue hold fewer than M points
    _offer(rounds, (-0.5, 0.3))
    rounds.request(0.0)
    assert rounds.in_flight and rounds.pending == 2
    assert rounds.collect(PERIOD_S - 0.05) is None  # not due yet
    result = rounds.collect(PERIOD_S)  # due: waits for the trainer
    assert result is not None and result.index == 1 and not rounds.in_flight
    assert result.snapshot is not None and result.error is None
    rounds.apply(result, PERIOD_S, nu_jump=0.25)
    assert rounds.snapshot is result.snapshot and rounds.published == 1
    assert (rounds.buffer_size, rounds.pending) == (2, 0)
    assert rounds.max_jump == rounds.last_jump == 0.25
    (record,) = rounds.log
    assert isinstance(record, RoundRecord)
    assert (record.index, record.t_s, record.published, record.buffer_count) == (1, 1.0, True, 2)
    assert list(record.to_dict()) == [
        "round",
        "t_s",
        "wall_s",
        "published",
        "nu_jump",
        "error",
        "buffer_count",
        "buffer_sigma_min",
        "losses",
        "rejected",
    ]
    assert rounds.internals()["training_rounds"] == 1.0


@pytest.mark.timeout(30)
def test_requests_are_a_period_apart_and_none_while_paused(rounds) -> None:
    _offer(rounds, (0.1, 0.0), (-0.5, 0.3))
    rounds.paused = True
    rounds.request(0.0)
    assert not rounds.in_flight
    rounds.paused = False
    rounds.request(0.0)
    result = rounds.collect(PERIOD_S)
    assert result is not None
    rounds.apply(result, PERIOD_S, None)
    rounds.request(PERIOD_S - 0.5)  # less than a period after the last request
    assert not rounds.in_flight
    rounds.request(PERIOD_S)
    assert rounds.in_flight


@pytest.mark.timeout(30)
def test_restart_makes_a_round_in_flight_due_one_period_after_the_next_step(rounds) -> None:
    _offer(rounds, (0.1, 0.0), (-0.5, 0.3))
    rounds.request(10.0)  # due at 11 s
    rounds.restart()  # a new run: its control time starts again at 0
    assert rounds.collect(0.0) is None  # now due at 1 s
    assert rounds.collect(PERIOD_S - 0.05) is None
    assert rounds.collect(PERIOD_S) is not None


@pytest.mark.timeout(30)
def test_without_lockstep_a_round_is_taken_when_the_trainer_has_published() -> None:
    rounds = _make(lockstep=False)
    try:
        _offer(rounds, (0.1, 0.0), (-0.5, 0.3))
        rounds.request(0.0)
        assert rounds.collect(0.0) is None  # the trainer has not started
        rounds.trainer.start()
        deadline = time.monotonic() + 10.0
        while rounds.trainer.latest is None and time.monotonic() < deadline:
            time.sleep(0.01)
        result = rounds.collect(0.05)  # any time once it has published
        assert result is not None and result.index == 1
    finally:
        rounds.trainer.stop()


def test_only_novel_candidates_are_queued_and_a_full_queue_counts_overflow() -> None:
    rounds = _make(zeta_tol=0.2, p_max=2)
    _offer(rounds, (0.1, 0.0), (0.1, 0.0))
    assert rounds.pending == 1  # the duplicate is not novel
    _offer(rounds, (-0.9, 1.5), (0.9, -1.5))
    assert rounds.pending == 2 and rounds.overflow == 1


@pytest.mark.timeout(30)
def test_network_state_is_the_published_one_while_a_round_is_in_flight(rounds) -> None:
    net = rounds.trainer.net
    state, index = rounds.network_state()
    rounds.load_network_state(state, 7)  # before any round: the module and snapshots
    assert rounds.snapshot.round_index == 7 and rounds.trainer.snapshot is rounds.snapshot
    _offer(rounds, (0.1, 0.0), (-0.5, 0.3))
    rounds.request(0.0)
    state, index = rounds.network_state()
    assert index == 7
    expected = net.state_from_snapshot(rounds.snapshot)
    assert all(np.array_equal(state[k].numpy(), expected[k].numpy()) for k in expected)
    with pytest.raises(RuntimeError, match="before the first training round"):
        rounds.load_network_state(state, 0)
