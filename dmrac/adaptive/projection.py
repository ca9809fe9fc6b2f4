"""Smooth projection operator (Lavretsky & Wise 2013, Sec. 11.4; Larchev, Campbell & Kaneshige,
"Projection operator: a step towards certification of adaptive controllers", AIAA 2010).

Symbols:
  W       adaptive weights, k x m; each column w_j is projected independently
  Y       unprojected update direction (for D-MRGeN ``Phi e^T P B``), k x m
  Gamma   learning rate ``diag(gamma)``, gamma > 0 (k); the paper's ``Gamma = 0.5 I``
  W_max   radius of the ball each column is kept in
  eps     boundary-layer width: the operator starts bending at |w| = W_max / sqrt(1 + eps)

Convex function per column: ``f(w) = ((1 + eps) |w|^2 - W_max^2) / (eps W_max^2)``, so f = 0 on
the inner sphere and f = 1 on |w| = W_max. With ``grad f`` parallel to w,

  Proj_Gamma(w, y) = Gamma y - f Gamma w w^T Gamma y / (w^T Gamma w)   if f > 0 and w^T Gamma y > 0
                   = Gamma y                                           otherwise,

which never increases f beyond 1 in continuous time and keeps ``tr(W~^T Gamma^-1 W~_dot)`` of
the Lyapunov proof non-positive (the paper's eq:18 relies on it).

Both functions are numba-compiled loops over the k x m entries: they run in every control
step, where a dozen small numpy calls cost more than the arithmetic.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def gamma_projection(
    W: np.ndarray, Y: np.ndarray, gamma: np.ndarray, w_max: float, eps: float
) -> np.ndarray:
    """``W_dot = Proj_Gamma(W, Y)`` column by column (k x m), ``Gamma = diag(gamma)``."""
    k, m = W.shape
    out = np.empty((k, m))
    for j in range(m):
        norm2 = 0.0
        wGy = 0.0
        wGw = 0.0
        for i in range(k):
            w = W[i, j]
            gy = gamma[i] * Y[i, j]
            out[i, j] = gy
            norm2 += w * w
            wGy += w * gy
            wGw += gamma[i] * w * w
        f = ((1.0 + eps) * norm2 - w_max**2) / (eps * w_max**2)
        if f > 0.0 and wGy > 0.0:
            scale = f * wGy / wGw
            for i in range(k):
                out[i, j] -= scale * gamma[i] * W[i, j]
    return out


@njit(cache=True, error_model="numpy")
def clip_columns(W: np.ndarray, w_max: float) -> np.ndarray:
    """Radially pull any column with |w_j| > W_max back onto the sphere (a new array).

    The operator above bounds W in continuous time; an explicit Euler step of size dt can
    still overshoot the sphere by O(dt^2), and this removes that overshoot.
    """
    k, m = W.shape
    out = W.copy()
    for j in range(m):
        norm2 = 0.0
        for i in range(k):
            norm2 += W[i, j] * W[i, j]
        norm = np.sqrt(norm2)
        if norm > w_max:
            for i in range(k):
                out[i, j] = W[i, j] * (w_max / norm)
    return out


@njit(cache=True, error_model="numpy")
def max_column_norm(W: np.ndarray) -> float:
    """The largest |w_j| of W's columns (the supervisor checks it against W_max each step)."""
    k, m = W.shape
    best = 0.0
    for j in range(m):
        norm2 = 0.0
        for i in range(k):
            norm2 += W[i, j] * W[i, j]
        best = max(best, norm2)
    return np.sqrt(best)
