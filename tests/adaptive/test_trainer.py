"""Threading: the trainer never delays or corrupts the control step."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch

from dmrac.adaptive.config import TrainerConfig
from dmrac.adaptive.controllers import DMRACController, make_controller
from dmrac.adaptive.trainer import RoundRequest, RoundResult
from tests.adaptive.wing_rock import PLANT, config

#: how long a test waits for the trainer thread to end after stop() (on a loaded machine
#: the thread is slow to get the CPU, not wrong)
JOIN_WAIT_S = 30.0
RNG = np.random.default_rng(0)
X_DATA = RNG.uniform(-1, 1, (250, 2))
Y_DATA = PLANT.delta(X_DATA)


def _controller(own_rounds: bool = True, **trainer) -> DMRACController:
    """``own_rounds=False``: the controller never requests a round; the test drives the
    trainer itself."""
    cfg = config()
    cfg = cfg.replace(trainer=TrainerConfig(**{"optimizer": "adam", "lr": 1e-3, **trainer}))
    cfg = cfg.replace(buffer=type(cfg.buffer)(zeta_tol=0.0))
    controller = make_controller("dmrac", PLANT.A, PLANT.B, cfg)
    assert isinstance(controller, DMRACController)
    controller.rounds.paused = not own_rounds
    return controller


def _request(index: int, n: int = 250) -> RoundRequest:
    return RoundRequest(index, X_DATA[:n], Y_DATA[:n], last_seq=0, seed=index)


@pytest.mark.timeout(60)
def test_long_training_round_does_not_delay_step() -> None:
    """step() never waits for the trainer: with a round held open indefinitely, hundreds of
    control steps complete (a hang fails on the timeout). How fast they run while the
    trainer computes is a benchmark figure (``dmrac bench --only adaptive``), not a test."""
    controller = _controller(False, epochs=2, lockstep=False)
    trainer = controller.trainer
    entered, release = threading.Event(), threading.Event()
    real_round = trainer.run_round

    def held_round(request: RoundRequest) -> RoundResult:
        entered.set()
        release.wait()
        return real_round(request)

    trainer.run_round = held_round  # type: ignore[method-assign]
    try:
        trainer.submit(_request(1))
        assert entered.wait(10.0), "the round never started"
        x, r = np.array([0.1, 0.0]), np.array([0.5])
        for i in range(600):
            u = controller.step(x, r, 0.05, t_s=i * 0.05)
            assert np.all(np.isfinite(u))
        assert not trainer.idle, "the round should still be open"
        assert controller.rounds.published == 0
    finally:
        release.set()
        controller.close()
        trainer.stop(timeout_s=JOIN_WAIT_S)  # a bound on waiting, not a speed
        assert not trainer.alive, "the trainer thread must stop"


@pytest.mark.timeout(60)
def test_reader_never_sees_weights_of_two_rounds_mixed() -> None:
    controller = _controller(False, epochs=2, lockstep=False)
    trainer = controller.trainer
    probe = X_DATA[:16]
    expected: dict[int, np.ndarray] = {}
    publish = trainer._publish

    def publish_and_record(result):  # runs in the trainer thread, before the swap
        with torch.no_grad():
            expected[result.index] = trainer.net(torch.from_numpy(probe.astype(np.float32))).numpy()
        publish(result)

    trainer._publish = publish_and_record
    seen: list[tuple[int, np.ndarray]] = []
    stop = threading.Event()

    def reader() -> None:
        while not stop.is_set():
            snapshot = trainer.snapshot
            assert all(not w.flags.writeable for layer in snapshot.layers for w in layer)
            seen.append((snapshot.round_index, snapshot.predict(probe)))
            time.sleep(0.0002)  # let the trainer have the GIL too

    thread = threading.Thread(target=reader)
    thread.start()
    index = 0
    try:
        # rounds back to back until the reader has seen three of them (however long that
        # takes: the test's timeout bounds it)
        while len({i for i, _ in seen if i > 0}) < 3:
            if trainer.idle:
                index += 1
                trainer.submit(_request(index, 40))
            time.sleep(0.001)
    finally:
        stop.set()
        thread.join()
        controller.close()
    rounds = {i for i, _ in seen if i > 0}
    assert len(rounds) >= 3
    for i, values in seen:
        if i > 0:
            np.testing.assert_allclose(values, expected[i], rtol=1e-4, atol=1e-5)


@pytest.mark.timeout(60)
def test_trainer_that_raises_leaves_control_on_last_good_weights() -> None:
    controller = _controller(epochs=5, round_period_s=0.5)
    try:
        x = np.array([0.0, 0.0])
        commands = np.where(np.arange(400) % 80 < 40, 0.8, -0.8)
        i = 0
        while controller.rounds.published < 2:
            u = controller.step(x, commands[i : i + 1], 0.05, t_s=i * 0.05)
            x = PLANT.step(x, u, 0.05)
            i += 1
        good = controller.snapshot

        def broken(seed: int):
            raise RuntimeError("simulated trainer failure")

        controller.trainer._train = broken
        for _ in range(60):
            u = controller.step(x, commands[i % 400 : i % 400 + 1], 0.05, t_s=i * 0.05)
            assert np.all(np.isfinite(u))
            x = PLANT.step(x, u, 0.05)
            i += 1
        assert controller.snapshot is good
        assert controller.trainer.errors >= 2
        assert "simulated trainer failure" in (controller.rounds.last_error or "")
        assert controller.internals()["trainer_errors"] >= 2
        assert controller.fallbacks == 0
        # the torch network was rolled back to the published weights
        np.testing.assert_allclose(
            controller.trainer.net.snapshot(0).predict(X_DATA[:8]),
            good.predict(X_DATA[:8]),
            rtol=1e-6,
        )
    finally:
        controller.close()


@pytest.mark.timeout(30)
def test_non_finite_loss_is_an_error_not_a_publish() -> None:
    controller = _controller(False, epochs=20, optimizer="sgd", lr=1e12)  # diverges to inf/nan
    try:
        trainer = controller.trainer
        before = trainer.snapshot.predict(X_DATA[:8])
        result = trainer.run_round(_request(1))
        assert result.snapshot is None and "non-finite" in (result.error or "")
        np.testing.assert_allclose(trainer.net.snapshot(0).predict(X_DATA[:8]), before, rtol=1e-6)
        assert trainer.errors == 1
    finally:
        controller.close()


@pytest.mark.timeout(60)
def test_stop_ends_a_round_midway() -> None:
    # stop() is seen between minibatches: a round of 100k epochs (minutes) ends at once,
    # without publishing
    controller = _controller(False, epochs=100_000, lockstep=False)
    controller.trainer.submit(_request(1))
    time.sleep(0.3)
    assert not controller.trainer.idle
    controller.close()  # stop() joins with a 1 s timeout
    controller.trainer.stop(timeout_s=JOIN_WAIT_S)  # a bound on waiting, not a speed
    assert not controller.trainer.alive
    assert controller.trainer.latest is None  # stopped inside the round


@pytest.mark.timeout(60)
def test_early_stopping_publishes_the_epoch_of_the_lowest_validation_loss() -> None:
    controller = _controller(False, epochs=30, early_stopping=True, lr=3e-2)
    try:
        trainer = controller.trainer
        result = trainer.run_round(_request(1))
        val = result.losses["val"]
        # the published weights are those of the best epoch: recompute its validation loss
        count = trainer.buffer.count
        order = torch.randperm(count, generator=torch.Generator().manual_seed(1))
        idx = order[: int(round(0.15 * count))]
        X = torch.from_numpy(trainer.buffer.X[:count].astype(np.float32))[idx]
        Y = torch.from_numpy(trainer.buffer.Y[:count].astype(np.float32))[idx]
        with torch.no_grad():
            now = float(torch.nn.functional.mse_loss(trainer.net(X), Y))
        assert now == pytest.approx(min(val), rel=1e-5)
    finally:
        controller.close()


@pytest.mark.timeout(60)
def test_weight_decay_shrinks_the_weights_and_refit_solves_the_last_layer() -> None:
    from dmrac.adaptive.trainer import Trainer, refit_weights

    norms = {}
    for decay in (0.0, 0.05):
        controller = _controller(False, epochs=20, weight_decay=decay)
        try:
            controller.trainer.run_round(_request(1))
            norms[decay] = sum(
                float(p.detach().norm()) for p in controller.trainer.net.parameters()
            )
        finally:
            controller.close()
    assert norms[0.05] < norms[0.0]
    phi = RNG.normal(size=(50, 6))
    W = RNG.normal(size=(6, 2))
    np.testing.assert_allclose(refit_weights(phi, phi @ W), W, atol=1e-4)
    controller = _controller(False, epochs=5)
    try:
        trainer = Trainer(
            controller.net, controller.trainer.buffer, controller.trainer.config, 16, refit=True
        )
        result = trainer.run_round(_request(1))
        assert result.W_refit is not None and result.W_refit.shape == result.snapshot.theta_n.shape
    finally:
        controller.close()
