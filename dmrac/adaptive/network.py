"""The DMRAC deep network and its immutable numpy snapshot for the control path.

Symbols (paper Sec. III, V):
  theta_1..theta_{n-1}  inner-layer weights; they define the features
  Phi(x)                last hidden layer plus a constant 1 (the bias feature), k = h_last + 1
  theta_n               last (linear) layer written as a k x m matrix on Phi, so the DNN is
                        ``f_theta(x) = theta_n^T Phi(x)``; at a publish D-MRGeN's W := theta_n
  x_bar                 normalised input ``(x - offset) / scale``

The trainer owns the torch module; the control step only ever touches a
:class:`FeatureSnapshot`, a frozen set of numpy arrays evaluated without torch or autograd
(compiled, several times faster than a torch forward for one state). Publishing
a round is one reference assignment of a new snapshot, so a reader sees either the old
weights or the new ones, never a mix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numba import njit

from dmrac.adaptive.config import NetworkConfig, broadcast

_TORCH_ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
    "sigmoid": torch.nn.Sigmoid,
}


#: activation codes of the compiled feature kernel
_ACTIVATION_CODES = {"tanh": 0, "relu": 1, "sigmoid": 2}


@njit(cache=True, error_model="numpy")
def _features(x, offset, inv_scale, layers, activation):  # type: ignore[no-untyped-def]
    """Phi(x) = [h_last(x), 1] for one state: BLAS products, compiled activations."""
    h = (x - offset) * inv_scale
    for weight, bias in layers:
        h = weight @ h + bias
        for i in range(h.size):
            if activation == 0:
                h[i] = np.tanh(h[i])
            elif activation == 1:
                h[i] = max(h[i], 0.0)
            else:
                h[i] = 0.5 * (1.0 + np.tanh(0.5 * h[i]))
    phi = np.empty(h.size + 1)
    phi[:-1] = h
    phi[-1] = 1.0
    return phi


@njit(cache=True, error_model="numpy")
def _features_batch(X, offset, inv_scale, layers, activation):  # type: ignore[no-untyped-def]
    first = _features(X[0], offset, inv_scale, layers, activation)
    out = np.empty((X.shape[0], first.size))
    out[0] = first
    for row in range(1, X.shape[0]):
        out[row] = _features(X[row], offset, inv_scale, layers, activation)
    return out


class DeepNet(torch.nn.Module):
    """Normalise -> hidden layers (Linear + activation) -> linear output (m).

    float32 in torch (training speed); the snapshot holds float64 copies.
    """

    def __init__(self, n: int, m: int, config: NetworkConfig) -> None:
        super().__init__()
        self.n, self.m = n, m
        self.hidden = tuple(config.hidden)
        self.activation = config.activation
        offset = broadcast("adaptive.network.input_offset", config.input_offset, n)
        scale = broadcast("adaptive.network.input_scale", config.input_scale, n)
        self.register_buffer("offset", torch.tensor(offset, dtype=torch.float32))
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32))
        layers: list[torch.nn.Module] = []
        width = n
        for h in self.hidden:
            layers += [torch.nn.Linear(width, h), _TORCH_ACTIVATIONS[self.activation]()]
            width = h
        self.features = torch.nn.Sequential(*layers)
        self.head = torch.nn.Linear(width, m)
        # torch's default init (U(+-1/sqrt(fan_in))) from our own seeded generator, so the
        # weights do not depend on torch's global RNG state.
        generator = torch.Generator().manual_seed(config.seed)
        with torch.no_grad():
            for lin in [*linears_of(self.features), self.head]:
                bound = 1.0 / np.sqrt(lin.in_features)
                for p in (lin.weight, lin.bias):
                    p.copy_(torch.empty_like(p).uniform_(-bound, bound, generator=generator))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features((x - self.offset) / self.scale))

    @property
    def k(self) -> int:
        return self.hidden[-1] + 1

    def snapshot(self, round_index: int) -> FeatureSnapshot:
        """Immutable numpy copy of the current weights."""
        with torch.no_grad():
            layers = tuple(
                (_frozen(lin.weight.numpy()), _frozen(lin.bias.numpy()))
                for lin in linears_of(self.features)
            )
            theta_n = np.vstack([self.head.weight.numpy().T, self.head.bias.numpy()[None, :]])
            return FeatureSnapshot(
                layers=layers,
                activation=self.activation,
                offset=_frozen(self.offset.numpy()),
                inv_scale=_frozen(1.0 / self.scale.numpy()),
                theta_n=_frozen(theta_n),
                round_index=round_index,
            )

    def state_from_snapshot(self, snapshot: FeatureSnapshot) -> dict[str, torch.Tensor]:
        """A ``state_dict`` of this network's layout holding ``snapshot``'s weights (the
        input normalisation is this network's own)."""
        arrays: list[np.ndarray] = []
        for weight, bias in snapshot.layers:
            arrays += [weight, bias]
        arrays += [snapshot.theta_n[:-1].T, snapshot.theta_n[-1]]
        params = iter(arrays)
        state: dict[str, torch.Tensor] = {}
        for key, value in self.state_dict().items():
            if key in ("offset", "scale"):
                state[key] = value.clone()
            else:
                state[key] = torch.tensor(np.asarray(next(params)), dtype=value.dtype)
        return state


def linears_of(module: torch.nn.Module) -> list[torch.nn.Linear]:
    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)  # a copy: later training never reaches it
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class FeatureSnapshot:
    """The published inner layers (read-only arrays) plus theta_n, from one round."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    activation: str
    offset: np.ndarray
    inv_scale: np.ndarray
    theta_n: np.ndarray
    round_index: int

    @property
    def k(self) -> int:
        return self.theta_n.shape[0]

    def phi(self, x: np.ndarray) -> np.ndarray:
        """Phi(x), shape (k,): last hidden layer followed by the bias feature 1."""
        code = _ACTIVATION_CODES[self.activation]
        return _features(x, self.offset, self.inv_scale, self.layers, code)

    def phi_batch(self, X: np.ndarray) -> np.ndarray:
        """Phi for each row of X (N x n) -> (N x k)."""
        if len(X) == 0:
            return np.zeros((0, self.k))
        code = _ACTIVATION_CODES[self.activation]
        return _features_batch(
            np.ascontiguousarray(X, dtype=float), self.offset, self.inv_scale, self.layers, code
        )

    def predict(self, X: np.ndarray) -> np.ndarray:
        """The full DNN ``f_theta(x) = theta_n^T Phi(x)`` for each row of X -> (N x m)."""
        return self.phi_batch(X) @ self.theta_n
