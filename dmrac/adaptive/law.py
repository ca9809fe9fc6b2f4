"""D-MRGeN / MRAC weight update (paper eq:18, with the error sign below), discretised per step.

Symbols:
  x, x_rm   plant and reference-model state (n)
  e         tracking error ``e = x - x_rm``: the paper writes x_rm - x, but its error
            dynamics eq:14 hold for this sign, and the Lyapunov derivation below gives
            the law's sign from it (a flipped sign must make tracking worse than
            nu_ad = 0; tests/adaptive checks both)
  Phi       feature vector Phi(x) (k): DNN last hidden layer + bias, or RBFs
  W         D-MRGeN weights (k x m), ``nu_ad = W^T Phi``
  Gamma     learning rate ``diag(gamma)`` (k); the paper's ``Gamma = 0.5 I``
  P, B      Lyapunov solution and input matrix; the law uses ``P B`` (n x m)

  y, Phi_y  a model-error label y ~ Delta(z_y) (:mod:`dmrac.adaptive.labels`) and the
            features at its input point, Phi_y = Phi(z_y)
  k_c       ``law.composite_gain``: the weight of the label's prediction error

Law: with ``e_dot = A_rm e + B (W*^T Phi - W^T Phi + eps)`` and
``V = e^T P e + tr((W - W*)^T Gamma^-1 (W - W*))``,

    W_dot = Gamma proj(W, Phi e^T P B)  [/ (1 + Phi^T Phi)  when normalised]

gives ``V_dot = -e^T Q e + 2 e^T P B eps``. Normalising by ``1 + Phi^T Phi`` bounds the
effective gain ``Gamma |Phi|^2 / (1 + |Phi|^2) < Gamma`` however large trained features grow,
which keeps the explicit Euler step at a fixed dt (0.05 s) stable after a publish has
enlarged the features.

Composite term (k_c > 0; Slotine & Li's composite adaptation, the current-data half of
Chowdhary & Johnson's concurrent learning): where a label measures Delta itself, W also
descends the label's prediction error,

    W_dot += -k_c Gamma Phi_y (W^T Phi_y - y)^T / (1 + Phi_y^T Phi_y)

which adds ``-k_c |W~^T Phi_y|^2 / (1 + |Phi_y|^2)`` (plus the label's noise) to V_dot: W
converges from what the labels measure, not only from the tracking error, which the
baseline law keeps small and so leaves the e-driven update slow. k_c = 0 is the paper's law.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dmrac.adaptive.projection import clip_columns, gamma_projection


class AdaptiveLaw:
    """Explicit-Euler discretisation of ``W_dot = Gamma proj(W, Phi e^T P B)`` (and of the
    composite term, :meth:`composite_step`)."""

    def __init__(
        self,
        gamma: float | np.ndarray,
        PB: np.ndarray,
        *,
        w_max: float | None,
        eps: float = 0.1,
        normalize: bool = True,
    ) -> None:
        """``gamma``: the diagonal of Gamma (k) or one value for ``gamma I``; ``PB`` = P B
        (n x m); ``w_max=None`` switches projection off."""
        self.Gamma = np.array(gamma, dtype=float)
        self.PB = np.ascontiguousarray(PB, dtype=float)
        self.w_max = w_max
        self.eps = eps
        self.normalize = normalize

    def _gamma(self, shape: tuple[int, ...]) -> np.ndarray:
        """Gamma's diagonal, one entry per feature."""
        return self.Gamma if self.Gamma.ndim else np.full(shape, float(self.Gamma))

    def step(self, W: np.ndarray, phi: np.ndarray, e: np.ndarray, dt: float) -> np.ndarray:
        """W after one control step of ``dt`` [s] (a new array; W is not modified).

        A non-finite update (a NaN error or features, an overflow) is refused: W itself is
        returned, so the weights stay finite whatever the inputs."""
        gamma = self._gamma(phi.shape)
        w_max = np.inf if self.w_max is None else self.w_max
        return _euler_step(W, phi, e, self.PB, gamma, w_max, self.eps, self.normalize, dt)

    def composite_step(
        self, W: np.ndarray, phi_y: np.ndarray, y: np.ndarray, k_c: float, dt: float
    ) -> np.ndarray:
        """W after ``dt`` [s] of the composite term for label ``y`` (m) at features
        ``phi_y`` (k), gain ``k_c`` [-] (a new array); projected onto the ball like the
        law, and refused (W itself) when not finite."""
        gamma = self._gamma(phi_y.shape)
        step = np.outer(gamma * phi_y, W.T @ phi_y - y) * (k_c * dt / (1.0 + phi_y @ phi_y))
        W_next = W - step
        if self.w_max is not None:
            W_next = clip_columns(W_next, self.w_max)
        return W_next if np.isfinite(W_next).all() else W.copy()


@njit(cache=True, error_model="numpy")
def _euler_step(
    W: np.ndarray,
    phi: np.ndarray,
    e: np.ndarray,
    PB: np.ndarray,
    gamma: np.ndarray,
    w_max: float,
    eps: float,
    normalize: bool,
    dt: float,
) -> np.ndarray:
    """``W + dt Gamma proj(W, Phi e^T P B) [/ (1 + Phi^T Phi)]``, projected and clipped when
    ``w_max`` is finite, W itself when that is not finite: one compiled call per step."""
    Y = np.outer(phi, e @ PB)
    if normalize:
        Y /= 1.0 + phi @ phi
    if np.isinf(w_max):
        W_next = W + dt * (gamma.reshape(-1, 1) * Y)
    else:
        W_next = clip_columns(W + dt * gamma_projection(W, Y, gamma, w_max, eps), w_max)
    return W_next if np.isfinite(W_next.sum()) else W.copy()
