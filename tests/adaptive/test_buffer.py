"""Buffer B: kernel independence test and SVD-maximising replacement (property tests)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dmrac.adaptive.buffer import FeatureBuffer, kernel_gamma, sigma_min, significant_spectrum


def _filled(rng: np.random.Generator, p_max: int, k: int) -> FeatureBuffer:
    buffer = FeatureBuffer(2, 1, k, p_max, zeta_tol=0.0)
    while not buffer.full:
        phi = rng.normal(size=k)
        buffer.offer(rng.normal(size=2), rng.normal(size=1), phi)
    return buffer


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.sampled_from([3, 8, 20]),
    p_max=st.sampled_from([5, 12, 30]),
)
def test_smallest_singular_value_never_decreases_on_replacement(
    seed: int, k: int, p_max: int
) -> None:
    rng = np.random.default_rng(seed)
    buffer = _filled(rng, p_max, k)
    for _ in range(15):
        # the r-th singular value, r = the significant rank before the offer
        r = len(significant_spectrum(buffer.Phi)[0])
        before = np.linalg.svd(buffer.Phi, compute_uv=False)[r - 1]
        scale = rng.choice([0.1, 1.0, 10.0])
        outcome = buffer.offer(rng.normal(size=2), rng.normal(size=1), scale * rng.normal(size=k))
        after = np.linalg.svd(buffer.Phi, compute_uv=False)[r - 1]
        assert outcome in ("replaced", "dropped")
        assert after >= before * (1 - 1e-9)


def test_rank_deficient_dnn_features_still_get_replaced() -> None:
    """101 features of a 2-D state: the literal sigma_min is rounding noise, the
    significant-subspace criterion still swaps points in."""
    from dmrac.adaptive.config import NetworkConfig
    from dmrac.adaptive.network import DeepNet

    rng = np.random.default_rng(2)
    snapshot = DeepNet(2, 1, NetworkConfig()).snapshot(0)
    buffer = FeatureBuffer(2, 1, snapshot.k, 250, zeta_tol=0.0)
    for x in rng.uniform(-0.3, 0.3, (250, 2)):
        buffer.offer(x, np.zeros(1), snapshot.phi(x))
    assert np.linalg.svd(buffer.Phi, compute_uv=False)[-1] < 1e-6 * np.linalg.norm(buffer.Phi, 2)
    r = len(significant_spectrum(buffer.Phi)[0])
    assert 2 < r < snapshot.k
    before = np.linalg.svd(buffer.Phi, compute_uv=False)[r - 1]
    outcomes = [buffer.offer(x, np.zeros(1), snapshot.phi(x)) for x in rng.uniform(-2, 2, (20, 2))]
    assert "replaced" in outcomes
    assert np.linalg.svd(buffer.Phi, compute_uv=False)[r - 1] > before


def test_non_finite_points_never_enter() -> None:
    buffer = FeatureBuffer(2, 1, 3, 10, zeta_tol=0.0)
    assert buffer.offer(np.zeros(2), np.array([np.nan]), np.ones(3)) == "invalid"
    assert buffer.count == 0


def test_screened_search_matches_the_exhaustive_search_closely() -> None:
    """The Ritz-screened search (p >= k) picks a swap about as good as trying all of them."""
    rng = np.random.default_rng(0)
    buffer = _filled(rng, 60, 12)
    gains_screened, gains_best = [], []
    for _ in range(20):
        phi = rng.normal(size=12) * 2
        F = buffer.Phi
        base = sigma_min(F)
        best = max(sigma_min(np.vstack([F[:j], phi, F[j + 1 :]])) for j in range(len(F)))
        buffer.offer(np.zeros(2), np.zeros(1), phi)
        gains_screened.append(buffer.sigma_min() - base)
        gains_best.append(max(best - base, 0.0))
    assert sum(gains_screened) >= 0.9 * sum(gains_best)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(1, 40))
def test_kernel_test_rejects_a_duplicate_of_a_stored_point(seed: int, count: int) -> None:
    rng = np.random.default_rng(seed)
    buffer = FeatureBuffer(2, 1, 6, 50, zeta_tol=0.2)
    for _ in range(count):
        buffer.offer(rng.normal(size=2), rng.normal(size=1), np.append(rng.normal(size=5), 1.0))
    i = int(rng.integers(buffer.count))
    stored = buffer.Phi[: buffer.count]
    assert kernel_gamma(stored[i], stored, np.einsum("ij,ij->i", stored, stored)) < 1e-9
    before = buffer.count
    assert buffer.offer(buffer.X[i], buffer.Y[i], buffer.Phi[i].copy()) == "not_novel"
    assert buffer.count == before


def test_fifo_and_random_replacement_rules() -> None:
    rng = np.random.default_rng(3)
    fifo = FeatureBuffer(2, 1, 4, 3, zeta_tol=0.0, replacement="fifo")
    for i in range(5):  # 3 fill it, then 2 replace the two oldest, in order
        fifo.offer(np.full(2, float(i)), np.zeros(1), rng.normal(size=4))
    assert fifo.X[:, 0].tolist() == [3.0, 4.0, 2.0]
    assert fifo.replacements == 2
    a, b = (FeatureBuffer(2, 1, 4, 3, zeta_tol=0.0, replacement="random", seed=7) for _ in "ab")
    for i in range(20):
        phi = rng.normal(size=4)
        for buffer in (a, b):  # seeded: the same draws
            assert buffer.offer(np.full(2, float(i)), np.zeros(1), phi) in ("added", "replaced")
    np.testing.assert_array_equal(a.X, b.X)
    assert a.replacements == 17 and a.dropped == 0  # random replacement never drops
