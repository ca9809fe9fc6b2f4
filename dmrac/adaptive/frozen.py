"""The frozen DMRAC runtime: a trained network flown as a feed-forward term, numpy only.

Symbols (as :mod:`dmrac.adaptive.network`):
  x_bar      normalised input ``(z - offset) * inv_scale``
  h_i        hidden layer i: ``act(W_i h_{i-1} + b_i)``, h_0 = x_bar
  Phi(z)     ``[h_last, 1]`` (k)
  theta_n    the trained last layer (k x m); frozen, ``nu_ad = theta_n^T Phi(z)``

This is what :class:`dmrac.adaptive.controllers.DMRACController` computes in ``frozen``
mode, without torch (no trainer) and without numba (three small matrix-vector products a
step are cheap in numpy; the compiled kernels exist because the training controller's
step has some fifty). The weights come from a format-2 checkpoint
(:mod:`dmrac.adaptive.checkpoint`), checked against the configuration when loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from dmrac.adaptive.baseline import BaselineController
from dmrac.adaptive.checkpoint import Checkpoint, check_matches, read_checkpoint
from dmrac.adaptive.config import AdaptiveConfig


@dataclass(frozen=True, eq=False)
class FrozenNetwork:
    """The inner layers and theta_n of one trained network (read-only arrays)."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    activation: str
    offset: np.ndarray
    inv_scale: np.ndarray
    theta_n: np.ndarray
    round_index: int

    @classmethod
    def from_checkpoint(cls, ckpt: Checkpoint) -> FrozenNetwork:
        return cls(
            ckpt.layers,
            ckpt.architecture["activation"],
            ckpt.offset,
            ckpt.inv_scale,
            ckpt.theta_n,
            ckpt.round_index,
        )

    @property
    def k(self) -> int:
        return self.theta_n.shape[0]

    def phi(self, z: np.ndarray) -> np.ndarray:
        """Phi(z), shape (k,): the last hidden layer followed by the bias feature 1."""
        h = (z - self.offset) * self.inv_scale
        for weight, bias in self.layers:
            h = weight @ h + bias
            if self.activation == "tanh":
                h = np.tanh(h)
            elif self.activation == "relu":
                h = np.maximum(h, 0.0)
            else:  # sigmoid, written as the compiled kernel writes it
                h = 0.5 * (1.0 + np.tanh(0.5 * h))
        return np.append(h, 1.0)


class FrozenDMRACController(BaselineController):
    """DMRAC with a trained network, frozen: ``nu_ad = theta_n^T Phi(z)``, nothing adapts."""

    name: ClassVar[str] = "dmrac"

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        config: AdaptiveConfig,
        network: FrozenNetwork,
        n_z: int | None = None,
    ) -> None:
        super().__init__(A, B, config, n_z)
        self.network = network
        self.frozen = True
        self.W = network.theta_n
        self._phi = network.phi(np.zeros(self.n_z))

    def _adapt(self, z: np.ndarray, dt: float) -> np.ndarray | None:
        phi = self.network.phi(z)
        if not np.isfinite(phi.sum()):
            return None
        self._phi = phi
        return self.W.T @ phi

    def internals(self) -> dict[str, float]:
        out = super().internals()
        out["w_norm"] = float(np.linalg.norm(self.W))
        out["phi_norm"] = float(np.linalg.norm(self._phi))
        out["frozen_round"] = float(self.network.round_index)
        return out


def load_frozen(
    path: str | Path,
    A: np.ndarray,
    B: np.ndarray,
    config: AdaptiveConfig,
    n_z: int | None = None,
    inputs: dict[str, Any] | None = None,
) -> FrozenDMRACController:
    """The frozen controller flying the checkpoint at ``path``; refused (CheckpointError,
    naming the key) when the checkpoint is not the network ``config`` describes."""
    ckpt = read_checkpoint(path)
    n = n_z or np.atleast_2d(A).shape[0]
    check_matches(ckpt, config, n, np.atleast_2d(B).shape[1], inputs)
    return FrozenDMRACController(A, B, config, FrozenNetwork.from_checkpoint(ckpt), n_z)
