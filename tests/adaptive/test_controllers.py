"""The controller interface, guards, config validation and checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from dmrac.adaptive import (
    CONTROLLERS,
    AdaptiveConfig,
    AdaptiveController,
    CheckpointError,
    load_checkpoint,
    make_controller,
    save_checkpoint,
)
from dmrac.adaptive.config import (
    BufferConfig,
    LawConfig,
    NetworkConfig,
    RBFConfig,
    ReferenceConfig,
    TrainerConfig,
)
from dmrac.adaptive.plants import fly, step_commands
from dmrac.errors import ConfigError
from tests.adaptive.wing_rock import DT, PLANT, config


def _attitude_model() -> tuple[np.ndarray, np.ndarray]:
    """n = 6 (roll, pitch, yaw, p, q, r), m = 3, as the companion's attitude loop."""
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    B = np.vstack([np.zeros((3, 3)), np.diag([8.0, 8.0, 4.0])])
    return A, B


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_controller_implements_the_interface(name: str) -> None:
    A, B = _attitude_model()
    cfg = AdaptiveConfig.paper().replace(
        trainer=TrainerConfig(lockstep=False), rbf=RBFConfig(n_per_dim=3)
    )
    controller = make_controller(name, A, B, cfg)
    try:
        assert isinstance(controller, AdaptiveController)
        assert (controller.n, controller.m) == (6, 3)
        controller.reset(np.full(6, 0.1))
        np.testing.assert_array_equal(controller.x_rm, np.full(6, 0.1))
        for i in range(5):
            u = controller.step(np.full(6, 0.1), np.array([0.2, -0.1, 0.0]), 0.05, t_s=i * 0.05)
            assert u.shape == (3,) and np.all(np.isfinite(u))
        internals = controller.internals()
        assert {"e_norm", "nu_norm", "fallbacks", "fallback", "saturations"} <= set(internals)
        assert all(isinstance(v, float) for v in internals.values())
    finally:
        controller.close()


def test_unknown_controller_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="unknown controller 'lqr'"):
        make_controller("lqr", PLANT.A, PLANT.B, config())


def test_non_finite_adaptive_output_falls_back_to_the_baseline() -> None:
    controller = make_controller("mrac", PLANT.A, PLANT.B, config())
    baseline = make_controller("baseline", PLANT.A, PLANT.B, config())
    controller.W[:] = np.nan
    x, r = np.array([0.2, 0.1]), np.array([0.5])
    u = controller.step(x, r, DT)
    np.testing.assert_array_equal(u, baseline.step(x, r, DT))
    assert controller.internals()["fallbacks"] == 1.0 and controller.internals()["fallback"] == 1.0


def test_nu_ad_is_saturated() -> None:
    controller = make_controller(
        "mrac", PLANT.A, PLANT.B, config().replace(law=LawConfig(nu_max=0.01))
    )
    controller.W[:] = 1.0
    controller.step(np.array([0.0, 0.0]), np.array([0.0]), DT)
    assert np.all(np.abs(controller.nu_ad) <= 0.01) and controller.saturations == 1


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"law": {"gamma": -1.0}}, "adaptive.law.gamma: expected a positive number, got -1.0"),
        ({"buffer": {"p_max": 0}}, "adaptive.buffer.p_max: expected an integer >= 2, got 0"),
        ({"label": "oracle"}, "adaptive.label: expected one of"),
        ({"network": {"activation": "gelu"}}, "adaptive.network.activation"),
        ({"network": {"hidden": [200, 0]}}, r"adaptive.network.hidden\[1\]"),
        ({"trainer": {"optimizer": "lbfgs"}}, "adaptive.trainer.optimizer"),
        ({"trainer": {"lr": float("nan")}}, "adaptive.trainer.lr: expected a finite number"),
        ({"law": {"typo": 1}}, "adaptive.law.typo: unknown key"),
        ({"dt": 0}, "adaptive.dt: expected a positive number, got 0"),
    ],
)
def test_bad_config_values_name_the_key_and_value(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        AdaptiveConfig.from_dict(data)


def test_config_round_trip_and_paper_numbers() -> None:
    paper = AdaptiveConfig.paper()
    assert paper.network.hidden == (200, 100) and paper.network.activation == "tanh"
    assert paper.law.gamma == 0.5 and paper.trainer.lr == 0.01 and paper.trainer.epochs == 100
    assert paper.buffer.p_max == 250 and paper.buffer.zeta_tol == 0.2
    assert paper.reference.omega_n == (4.0,) and paper.reference.zeta == (0.5,)
    assert paper.dt == 0.05 and paper.label == "model_error"
    assert AdaptiveConfig.from_dict(config().to_dict()) == config()
    with pytest.raises(ConfigError, match="omega_n: expected 1 or 3 values"):
        make_controller("baseline", *_attitude_model(), {"reference": {"omega_n": [1.0, 2.0]}})


@pytest.mark.timeout(60)
def test_checkpoint_round_trip_gives_the_same_nu_ad(tmp_path) -> None:
    cfg = config().replace(trainer=TrainerConfig(optimizer="adam", lr=1e-3, epochs=10))
    trained = make_controller("dmrac", PLANT.A, PLANT.B, cfg)
    fly(trained, PLANT, step_commands(20.0, DT), DT)
    trained.close()
    assert trained.rounds.published >= 1
    path = save_checkpoint(tmp_path / "ckpt" / "dmrac.pt", trained)
    assert [p.name for p in path.parent.iterdir()] == ["dmrac.pt"]  # no temp file left
    restored = make_controller("dmrac", PLANT.A, PLANT.B, cfg.replace(frozen=True))
    saved_config = load_checkpoint(path, restored)
    assert saved_config == cfg.to_dict()
    np.testing.assert_allclose(restored.snapshot.theta_n, trained.snapshot.theta_n)
    X = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    for x in X:
        restored_nu = restored.snapshot.phi(x) @ restored.W
        np.testing.assert_allclose(restored_nu, trained.snapshot.predict(x[None])[0], rtol=1e-12)
    # the adaptive (non-frozen) load restores W itself
    adaptive = make_controller(
        "dmrac", PLANT.A, PLANT.B, cfg.replace(trainer=TrainerConfig(lockstep=False))
    )
    load_checkpoint(path, adaptive)
    adaptive.close()
    for x in X:
        np.testing.assert_allclose(
            adaptive.snapshot.phi(x) @ adaptive.W, trained.snapshot.phi(x) @ trained.W, rtol=1e-12
        )


@pytest.mark.timeout(60)
def test_checkpoint_with_another_architecture_is_a_clear_error(tmp_path) -> None:
    small = config().replace(network=NetworkConfig(hidden=(20, 10), input_scale=(1.0, 2.0)))
    source = make_controller("dmrac", PLANT.A, PLANT.B, small.replace(frozen=True))
    path = save_checkpoint(tmp_path / "small.pt", source)
    target = make_controller("dmrac", PLANT.A, PLANT.B, config().replace(frozen=True))
    with pytest.raises(
        CheckpointError, match=r"architecture mismatch \(hidden: checkpoint \[20, 10\]"
    ):
        load_checkpoint(path, target)
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "missing.pt", target)


def _scheduled_run(name: str, cfg: AdaptiveConfig) -> tuple[float, object]:
    """A regulated error double integrator ``e_dot = [e_v, u + Delta(z)]`` whose uncertainty
    depends on a scheduled state z (here an altitude-like sweep) and not on e: the
    companion's position configuration in one axis. Returns (RMS |e| after 20 s, controller)."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    delta = lambda z: 1.0 + 0.8 * np.sin(2.0 * z)  # noqa: E731
    controller = make_controller(name, A, B, cfg, n_z=1)
    x, errors = np.zeros(2), []
    for i in range(int(60.0 / DT)):
        t = i * DT
        z = np.array([2.0 * np.sin(2 * np.pi * t / 20.0)])
        u = controller.step(x, np.zeros(1), DT, t_s=t, z=z)
        x = x + DT * np.array([x[1], 0.0]) + np.array([0.5 * DT**2, DT]) * (u[0] + delta(z[0]))
        errors.append(np.linalg.norm(x))
    return float(np.sqrt(np.mean(np.square(errors[int(20.0 / DT) :])))), controller


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", ["mrac", "gpmrac", pytest.param("dmrac", marks=pytest.mark.slow)])
def test_adaptive_input_z_other_than_the_state(name: str) -> None:
    """``step(..., z=...)`` feeds the adaptive element z, not x: each adaptive controller
    learns a Delta(z) that no function of the error state could represent."""
    cfg = config().replace(
        reference=ReferenceConfig(omega_n=1.5, zeta=0.9),
        network=NetworkConfig(input_scale=(2.0,), seed=0),
        rbf=RBFConfig(lower=(-2.5,), upper=(2.5,), n_per_dim=11),
        buffer=BufferConfig(zeta_tol=0.005, min_points=16),  # a 1-D z has few novel points
        trainer=TrainerConfig(optimizer="adam", lr=1e-3, lockstep=True),
    )
    baseline, _ = _scheduled_run("baseline", cfg)
    adaptive, controller = _scheduled_run(name, cfg)
    try:
        assert controller.n_z == 1 and controller.n == 2
        assert adaptive < 0.5 * baseline, (name, adaptive, baseline)
        if name == "dmrac":
            assert controller.net.n == 1 and controller.rounds.published > 0
            z = np.linspace(-1.8, 1.8, 50)[:, None]
            fit = controller.snapshot.predict(z)[:, 0]
            true = 1.0 + 0.8 * np.sin(2.0 * z[:, 0])
            assert np.sqrt(np.mean((fit - true) ** 2)) / np.sqrt(np.mean(true**2)) < 0.2
    finally:
        controller.close()


def test_inputs_of_any_layout_reuse_the_compiled_step() -> None:
    """A strided, read-only or float32 state takes the same compiled kernels as the ones
    built with the controller (a new specialisation would compile inside a flight)."""
    A, B = _attitude_model()
    controller = make_controller(
        "dmrac", A, B, AdaptiveConfig.paper().replace(trainer=TrainerConfig(lockstep=False))
    )
    try:
        from dmrac.adaptive.law import _euler_step
        from dmrac.adaptive.network import _features

        compiled = (len(_features.signatures), len(_euler_step.signatures))
        frozen = np.full(6, 0.1)
        frozen.setflags(write=False)
        states = [np.zeros((6, 2))[:, 0], frozen, np.full(6, 0.2, dtype=np.float32)]
        for i, x in enumerate(states):
            controller.step(x, np.zeros(3), 0.05, t_s=0.05 * i)
        assert (len(_features.signatures), len(_euler_step.signatures)) == compiled
    finally:
        controller.close()
