"""Model-error training labels (concurrent learning's): the DNN learns Delta itself.

The paper's D-MRGeN label ``W^T Phi`` tracks well but, without persistent excitation,
does not converge to ``W*^T Phi``, so a network trained on it can miss Delta badly; a
label measured from the state derivative does not depend on W.

Symbols:
  x_k, u_k   state at step k and the command held (zero-order hold) over [t_k, t_k+1)
  x_dot_hat  state-derivative estimate
  y          measured matched uncertainty ``y = B^+ (x_dot_hat - A x - B u)`` ~ Delta(z)
  z_k        the adaptive element's input at step k (default x_k): the label's input point

Without an external derivative, the label for the interval [t_{k-1}, t_k] uses the
difference quotient ``(x_k - x_{k-1}) / dt``, which is the interval's *mean* derivative; it
is attributed to the midpoint ``(x_{k-1} + x_k) / 2`` (and the input point to ``(z_{k-1} +
z_k) / 2``) with the command ``u_{k-1}`` that acted over the whole interval, which makes the
label second-order accurate in dt. An optional
first-order filter (time constant ``tau`` [s]) smooths the label on noisy states; it filters
the whole residual ``x_dot_hat - A x - B u``, not the quotient alone: a filtered derivative
minus an unfiltered command would read every change of u as uncertainty.
With an external ``x_dot`` (e.g. the EKF's acceleration) the label is taken at ``x_k, z_k``
with the command that was acting when it was measured, ``u_{k-1}``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


class ModelErrorLabeler:
    def __init__(self, A: np.ndarray, B: np.ndarray, tau_s: float = 0.0) -> None:
        self.A = np.asarray(A, dtype=float)
        self.B = np.asarray(B, dtype=float)
        self.B_pinv = np.linalg.pinv(self.B)
        self.tau_s = tau_s
        self.reset()
        n, m = self.B.shape
        # compile the kernel now (numba), not in the first control step: both variants,
        # difference quotient and external x_dot
        for x_dot in (None, np.zeros(n)):
            _residual_label(
                self.B_pinv, self.A, self.B, np.zeros(n), np.zeros(n), np.zeros(m), 1.0, x_dot
            )

    def reset(self) -> None:
        self._x_prev: np.ndarray | None = None
        self._z_prev: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        self._y_filtered: np.ndarray | None = None

    def label(
        self,
        x: np.ndarray,
        dt: float,
        x_dot: np.ndarray | None = None,
        z: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """``(z_label, y)`` for the interval that ended at ``x`` (input ``z``, default x);
        None on the first step."""
        if self._x_prev is None or self._u_prev is None:
            return None
        x_dot = None if x_dot is None else np.array(x_dot, dtype=float)  # see controllers.step
        x_at, y = _residual_label(
            self.B_pinv, self.A, self.B, self._x_prev, x, self._u_prev, dt, x_dot
        )
        if z is None:
            z_at = x_at
        elif x_dot is not None or self._z_prev is None:
            z_at = np.array(z, dtype=float)
        else:
            z_at = 0.5 * (self._z_prev + z)
        if x_dot is None and self.tau_s > 0.0:
            if self._y_filtered is None:
                self._y_filtered = y
            self._y_filtered = self._y_filtered + dt / (self.tau_s + dt) * (y - self._y_filtered)
            y = self._y_filtered
        return z_at, y

    def record(self, x: np.ndarray, u: np.ndarray, z: np.ndarray | None = None) -> None:
        """Remember the state (and input z), and the command sent at it, for the next label."""
        self._x_prev = np.array(x, dtype=float)
        self._z_prev = None if z is None else np.array(z, dtype=float)
        self._u_prev = np.array(u, dtype=float)

    @property
    def command(self) -> np.ndarray | None:
        """The command the next label compares the state with (None before the first)."""
        return self._u_prev

    def realized(self, u: np.ndarray) -> None:
        """The command that the last recorded one becomes on the way to the plant (through
        a saturation or an actuator model): the next label compares the state with it."""
        if self._u_prev is not None:
            self._u_prev = np.array(u, dtype=float)


@njit(cache=True, error_model="numpy")
def _residual_label(B_pinv, A, B, x_prev, x, u_prev, dt, x_dot):  # type: ignore[no-untyped-def]
    """``(x_at, B^+ (x_dot_hat - A x_at - B u_prev))``: the difference quotient at the
    midpoint, or the given ``x_dot`` at x (compiled: it runs every control step)."""
    if x_dot is None:
        x_at = 0.5 * (x_prev + x)
        xdot = (x - x_prev) / dt
    else:
        x_at = x.copy()
        xdot = x_dot
    return x_at, B_pinv @ (xdot - A @ x_at - B @ u_prev)
