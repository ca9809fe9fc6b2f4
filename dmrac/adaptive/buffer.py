"""Buffer B: kernel independence test and singular-value-maximising replacement.

Symbols (paper Sec. V-B, eq:kernel_test; Chowdhary & Johnson, "A singular value maximizing
data recording algorithm for concurrent learning", ACC 2011):
  x_p, y_p   stored state and label, p = 1..|B| <= p_max
  Phi_p      stored features Phi(x_p) (rows of the design matrix X, |B| x k)
  gamma      novelty ``gamma = min_p |Phi(x) - Phi_p|^2 / |Phi(x)|``; a point enters only if
             ``gamma >= zeta_tol``
  sigma_min  smallest singular value of X; when B is full a new point replaces the stored
             point whose swap makes sigma_min largest, or is dropped if no swap raises it

Keeping the search off the control path: the control step runs only the kernel test, on an
immutable :class:`BufferView` (one k-vector dot per stored point: a few us), and queues the
accepted candidates. :class:`FeatureBuffer` itself belongs to the trainer thread, which
inserts the queued candidates in a batch at the start of each training round. There the
replacement search is also cheap: instead of |B| SVDs of the |B| x k matrix per insertion,
it

1. eigen-decomposes the Gram matrix ``G = X^T X = V diag(lambda) V^T`` once (k x k);
2. screens every swap j by the Rayleigh-Ritz value of ``G + Phi Phi^T - Phi_j Phi_j^T`` on the
   span of the ``screen`` lowest eigenvectors (an s x s problem per j, all j in one batched
   ``eigvalsh``); a Ritz value bounds that swap's lambda_min from above;
3. computes the exact lambda_min for the ``verify`` best-screened swaps and takes the best,
   only if it beats the current lambda_min.

Step 3 makes the guarantee exact: a replacement never lowers sigma_min. All of this runs in
the significant subspace of the stored features (see :func:`sigma_min`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

Outcome = Literal["added", "replaced", "dropped", "not_novel", "invalid"]

#: singular values below this fraction of the largest count as numerically zero
RANK_RTOL = 1e-5


@njit(cache=True, error_model="numpy")
def kernel_gamma(phi: np.ndarray, stored: np.ndarray, stored_norm2: np.ndarray) -> float:
    """Paper's eq:kernel_test, ``min_p |phi - Phi_p|^2 / |phi|`` (inf for an empty buffer).

    Compiled: the control step runs it against B and its own queue every step."""
    if stored.shape[0] == 0:
        return np.inf
    phi_norm2 = phi @ phi
    if phi_norm2 == 0.0:
        return 0.0
    dots = stored @ phi
    best = np.inf
    for p in range(stored.shape[0]):
        best = min(best, stored_norm2[p] - 2.0 * dots[p] + phi_norm2)
    return max(best, 0.0) / np.sqrt(phi_norm2)


def significant_spectrum(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenpairs ``(lambda, U)`` of ``X^T X`` with ``sqrt(lambda) > RANK_RTOL sigma_max``,
    ascending: the squared singular values and right singular vectors that are not noise."""
    lam, V = np.linalg.eigh(X.T @ X)
    keep = lam > (RANK_RTOL**2) * max(lam[-1], 0.0)
    if not np.any(keep):
        keep[-1] = True
    return lam[keep], V[:, keep]


def sigma_min(X: np.ndarray) -> float:
    """Smallest significant singular value of X (its sigma_min when X has full column rank).

    DNN features of a low-dimensional state are numerically rank-deficient (101 tanh
    features of the 2 wing-rock states span far fewer than 101 directions), so the literal
    sigma_min is rounding noise; the criterion is applied on the significant subspace.
    """
    if X.shape[0] == 0:
        return 0.0
    lam, _ = significant_spectrum(X)
    return float(np.sqrt(lam[0]))


@dataclass(frozen=True, eq=False)
class BufferView:
    """What the control step may read: the stored features, frozen at one instant."""

    phi: np.ndarray  # |B| x k, read-only
    norm2: np.ndarray  # |Phi_p|^2, read-only
    seq: int  # sequence number of the last candidate the trainer has processed

    @property
    def count(self) -> int:
        return self.phi.shape[0]

    def gamma(self, phi: np.ndarray) -> float:
        return kernel_gamma(phi, self.phi, self.norm2)


class FeatureBuffer:
    """Buffer B of (x, y, Phi) triples; single-owner (the trainer thread, or a test)."""

    def __init__(
        self,
        n: int,
        m: int,
        k: int,
        p_max: int,
        zeta_tol: float,
        *,
        screen: int = 8,
        verify: int = 4,
        replacement: str = "svd_max",
        seed: int = 0,
    ) -> None:
        """``replacement``: ``svd_max`` (above), ``fifo`` (the oldest stored point goes) or
        ``random`` (a uniformly drawn one, seeded by ``seed``): the ablations' buffer rules."""
        self.p_max, self.zeta_tol = p_max, zeta_tol
        self.screen, self.verify = screen, verify
        self.replacement = replacement
        self._oldest = 0  # fifo: the slot written longest ago
        self._rng = np.random.default_rng(seed)
        self.X = np.zeros((p_max, n))
        self.Y = np.zeros((p_max, m))
        self.Phi = np.zeros((p_max, k))
        self.count = 0
        self.replacements = 0
        self.dropped = 0

    @property
    def full(self) -> bool:
        return self.count == self.p_max

    @property
    def states(self) -> np.ndarray:
        """The stored inputs x_p (|B| x n), a view: read it only while no round runs."""
        return self.X[: self.count]

    def sigma_min(self) -> float:
        return sigma_min(self.Phi[: self.count])

    def offer(self, x: np.ndarray, y: np.ndarray, phi: np.ndarray) -> Outcome:
        """Kernel test, then append or SVD-maximising replacement; non-finite data never enter."""
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(np.isfinite(phi))):
            return "invalid"
        stored = self.Phi[: self.count]
        if kernel_gamma(phi, stored, np.einsum("ij,ij->i", stored, stored)) < self.zeta_tol:
            return "not_novel"
        if not self.full:
            j = self.count
            self.count += 1
            outcome: Outcome = "added"
        else:
            j = self._victim(phi)
            if j is None:
                self.dropped += 1
                return "dropped"
            self.replacements += 1
            outcome = "replaced"
        self.X[j], self.Y[j], self.Phi[j] = x, y, phi
        return outcome

    def refeature(self, phi_batch: np.ndarray) -> None:
        """Replace the stored features after a publish changed Phi (rows = stored points)."""
        self.Phi[: self.count] = phi_batch

    def view(self, seq: int) -> BufferView:
        phi = self.Phi[: self.count].copy()
        norm2 = np.einsum("ij,ij->i", phi, phi)
        phi.setflags(write=False)
        norm2.setflags(write=False)
        return BufferView(phi=phi, norm2=norm2, seq=seq)

    def _victim(self, phi: np.ndarray) -> int | None:
        """The stored point ``phi`` replaces under the buffer's rule (None: dropped)."""
        if self.replacement == "fifo":
            j, self._oldest = self._oldest, (self._oldest + 1) % self.p_max
            return j
        if self.replacement == "random":
            return int(self._rng.integers(self.p_max))
        return self._best_swap(phi)

    def _best_swap(self, phi: np.ndarray) -> int | None:
        """Index whose replacement by ``phi`` maximises sigma_min, if that raises it.

        Works in the coordinates of the significant right singular vectors U (k x r) of the
        stored features, where their Gram matrix is ``diag(lambda)``. A swap's exact value
        is the smallest eigenvalue of ``diag(lambda) + a a^T - b_j b_j^T`` (a = U^T phi,
        b_j = U^T Phi_j), a lower bound on the new matrix's r-th singular value squared
        (Courant-Fischer), so an accepted swap never lowers it.
        """
        lam, U = significant_spectrum(self.Phi)
        current = lam[0]
        a = U.T @ phi
        b = self.Phi @ U  # p x r
        s = min(self.screen, len(lam))
        # Rayleigh-Ritz on the s weakest directions: an upper bound per swap, batched
        M = np.diag(lam[:s])[None] + np.outer(a[:s], a[:s])[None] - b[:, :s, None] * b[:, None, :s]
        ritz = np.linalg.eigvalsh(M)[:, 0]
        G_new = np.diag(lam) + np.outer(a, a)
        best_j, best = None, current
        for j in np.argsort(-ritz)[: self.verify]:
            value = np.linalg.eigvalsh(G_new - np.outer(b[j], b[j]))[0]
            if value > best:
                best_j, best = int(j), value
        return best_j
