"""The wing-rock test scenario of issue 4: dt = 0.05 s, reference omega_n = 2 rad/s and
zeta = 0.5, 60 s of step commands of 0.25-1 rad held 5 s each, fixed seed."""

from __future__ import annotations

import numpy as np

from dmrac.adaptive.config import (
    AdaptiveConfig,
    BufferConfig,
    LawConfig,
    NetworkConfig,
    ReferenceConfig,
    TrainerConfig,
)
from dmrac.adaptive.controllers import make_controller
from dmrac.adaptive.plants import WingRock, fly, rms_tracking_error, step_commands

DT = 0.05
DURATION_S = 60.0
SEED = 0
PLANT = WingRock()
STEPS = step_commands(DURATION_S, DT, seed=SEED)


def config(
    label: str = "model_error",
    optimizer: str = "adam",
    lr: float = 1e-3,
    projection: bool = True,
    **changes,
) -> AdaptiveConfig:
    """The paper's config adapted to wing rock: the issue's reference model; Gamma = 5 I
    (the paper's 0.5 adapts too slowly for this plant's |Delta|); inputs scaled to the
    visited range (|theta| <~ 1 rad, |p| <~ 2 rad/s); zeta_tol = 0.005, since the kernel
    test's gamma scales with |Phi| and the paper's 0.2 admits a dozen points here."""
    return AdaptiveConfig(
        dt=DT,
        label=label,
        reference=ReferenceConfig(omega_n=2.0, zeta=0.5),
        law=LawConfig(gamma=5.0, projection=projection),
        network=NetworkConfig(input_scale=(1.0, 2.0), seed=SEED),
        buffer=BufferConfig(zeta_tol=0.005),
        trainer=TrainerConfig(optimizer=optimizer, lr=lr),
        **changes,
    )


def run(name: str, cfg: AdaptiveConfig, commands: np.ndarray = STEPS, flip: bool = False):
    """Fly ``name`` on wing rock; returns (controller, trajectory). The caller closes it."""
    controller = make_controller(name, PLANT.A, PLANT.B, cfg)
    if flip:  # the sign test: W_dot = -Gamma Phi e^T P B
        controller.law.Gamma = -controller.law.Gamma
    return controller, fly(controller, PLANT, commands, DT)


def final_rms(trajectory: dict[str, np.ndarray], last_s: float = 10.0) -> float:
    """RMS tracking error over the last ``last_s`` seconds; +inf if the run diverged."""
    n = int(round(last_s / DT))
    value = rms_tracking_error({k: v[-n:] for k, v in trajectory.items()})
    return value if np.isfinite(value) else float("inf")


def held_out_states(trajectory: dict[str, np.ndarray], seed: int = 1) -> np.ndarray:
    """States near the visited trajectory: visited states plus U(-0.15, 0.15) in each."""
    rng = np.random.default_rng(seed)
    X = trajectory["x"][::2]
    return X + rng.uniform(-0.15, 0.15, X.shape)


def normalized_rms(predicted: np.ndarray, true: np.ndarray) -> float:
    return float(np.sqrt(np.mean((predicted - true) ** 2)) / np.sqrt(np.mean(true**2)))


__all__ = [
    "DT",
    "PLANT",
    "STEPS",
    "config",
    "final_rms",
    "held_out_states",
    "normalized_rms",
    "rms_tracking_error",
    "run",
]
