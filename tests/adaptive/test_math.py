"""Reference model, projection, law and GP: unit and property tests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dmrac.adaptive.gp import SparseOnlineGP
from dmrac.adaptive.law import AdaptiveLaw
from dmrac.adaptive.projection import gamma_projection
from dmrac.adaptive.reference_model import design, design_second_order
from dmrac.errors import ConfigError

A2 = np.array([[0.0, 1.0], [0.0, 0.0]])
B2 = np.array([[0.0], [3.0]])


def test_gains_meet_matching_conditions_and_lyapunov() -> None:
    rm = design_second_order(A2, B2, omega_n=2.0, zeta=0.5)
    np.testing.assert_allclose(rm.A - rm.B @ rm.K, rm.A_rm, atol=1e-12)
    np.testing.assert_allclose(rm.B @ rm.K_r, rm.B_rm, atol=1e-12)
    np.testing.assert_allclose(rm.A_rm.T @ rm.P + rm.P @ rm.A_rm, -rm.Q, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(rm.P) > 0)
    # unit DC gain: x_rm settles at the command
    Ad, Bd = rm.discretize(0.05)
    x = np.zeros(2)
    for _ in range(400):
        x = Ad @ x + Bd @ np.array([0.7])
    np.testing.assert_allclose(x, [0.7, 0.0], atol=1e-6)


def test_per_channel_design_for_the_attitude_loop() -> None:
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    B = np.vstack([np.zeros((3, 3)), np.diag([10.0, 10.0, 5.0])])
    rm = design_second_order(A, B, omega_n=(4.0, 4.0, 2.0), zeta=0.5)
    assert rm.K.shape == (3, 6) and rm.K_r.shape == (3, 3)
    np.testing.assert_allclose(A - B @ rm.K, rm.A_rm, atol=1e-12)


def test_unmatched_reference_model_is_a_clear_error() -> None:
    A_rm = np.array([[-1.0, 1.0], [-4.0, -2.0]])  # changes the unactuated row
    with pytest.raises(ConfigError, match="matching condition A_rm = A - B K cannot hold"):
        design(A2, B2, A_rm, np.array([[0.0], [4.0]]))


def test_non_hurwitz_reference_model_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="not Hurwitz"):
        design(A2, B2, np.array([[0.0, 1.0], [4.0, -2.0]]), np.array([[0.0], [4.0]]))
    with pytest.raises(ConfigError, match="omega_n: expected 1 or 3 values"):
        design_second_order(np.zeros((6, 6)), np.zeros((6, 3)), omega_n=(1.0, 2.0), zeta=0.5)


finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    W=arrays(float, (6, 2), elements=finite),
    phi=arrays(float, 6, elements=finite),
    e=arrays(float, 2, elements=finite),
    w_max=st.floats(0.1, 100.0),
    gamma=st.floats(0.01, 100.0),
    dt=st.floats(1e-4, 0.1),
    normalize=st.booleans(),
)
def test_projection_keeps_every_column_within_w_max(W, phi, e, w_max, gamma, dt, normalize):
    """From any W (even outside the ball), after a step every column is within W_max."""
    law = AdaptiveLaw(
        gamma,
        np.array([[0.3, 0.1], [0.2, 0.9]]),
        w_max=w_max,
        eps=0.1,
        normalize=normalize,
    )
    for _ in range(3):
        W = law.step(W, phi, e, dt)
        assert np.all(np.linalg.norm(W, axis=0) <= w_max * (1 + 1e-9))


@settings(max_examples=100, deadline=None)
@given(
    W=arrays(float, (5, 1), elements=st.floats(-1, 1)),
    Y=arrays(float, (5, 1), elements=finite),
)
def test_projection_is_identity_inside_and_never_pushes_outward(W, Y) -> None:
    gamma = np.array([0.5, 1.0, 2.0, 1.0, 0.3])  # Gamma = diag(gamma)
    w_max = 10.0
    # well inside the ball (|w| <= sqrt(5) < W_max / sqrt(1.1)): plain Gamma Y
    np.testing.assert_allclose(gamma_projection(W, Y, gamma, w_max, 0.1), gamma[:, None] * Y)
    # on the boundary sphere the projected rate has no outward component
    on = W / max(np.linalg.norm(W), 1e-9) * w_max
    if np.linalg.norm(W) > 1e-6:
        rate = gamma_projection(on, Y, gamma, w_max, 0.1)
        assert float(on[:, 0] @ rate[:, 0]) <= 1e-9 * max(1.0, np.abs(Y).max()) * w_max


def test_law_direction_matches_the_lyapunov_derivation() -> None:
    """x ahead of x_rm in rate (e_p > 0, so e^T P B > 0): Delta was under-estimated and
    W^T Phi must grow."""
    rm = design_second_order(A2, B2, omega_n=2.0, zeta=0.5)
    law = AdaptiveLaw(1.0, rm.PB, w_max=None, normalize=False)
    phi = np.array([1.0, 0.5, 1.0])
    W = np.zeros((3, 1))
    W1 = law.step(W, phi, np.array([0.0, 0.1]), 0.05)
    assert (W1.T @ phi)[0] > 0


def test_sparse_gp_regresses_and_respects_budget() -> None:
    rng = np.random.default_rng(0)
    gp = SparseOnlineGP(2, 1, np.array([0.5, 0.5]), noise=0.01, budget=30, tol=1e-3)
    f = lambda x: np.array([np.sin(2 * x[0]) * np.cos(x[1])])  # noqa: E731
    for _ in range(600):
        x = rng.uniform(-1, 1, 2)
        gp.update(x, f(x) + rng.normal(0, 0.01))
        assert gp.size <= 30
    X = rng.uniform(-0.9, 0.9, (200, 2))
    err = np.array([gp.mean(x) - f(x) for x in X])
    assert np.sqrt(np.mean(err**2)) < 0.05


def test_composite_term_fits_the_labels_and_keeps_the_guards() -> None:
    """k_c > 0: W descends the labels' prediction error (W^T Phi_y -> y), one gradient
    step per label, projected onto the ball; a non-finite label changes nothing."""
    rng = np.random.default_rng(0)
    rm = design_second_order(A2, B2, omega_n=2.0, zeta=0.9)
    law = AdaptiveLaw(2.0, rm.PB, w_max=10.0)
    W_star = np.array([[0.8], [-0.5], [0.3]])  # Delta(z) = W*^T Phi(z)
    W = np.zeros((3, 1))
    errors = []
    for _ in range(2000):
        phi = np.array([1.0, *rng.uniform(-1.0, 1.0, 2)])
        y = W_star.T @ phi
        errors.append(abs(float((W.T @ phi - y)[0])))
        W = law.composite_step(W, phi, y, 1.0, 0.05)
    assert np.mean(errors[-200:]) < 0.02 * np.mean(errors[:20])
    np.testing.assert_allclose(W, W_star, atol=0.02)
    # the ball: a label that wants W far out leaves every column within w_max
    big = law.composite_step(np.zeros((3, 1)), np.ones(3), np.array([1e6]), 1.0, 0.05)
    assert np.linalg.norm(big[:, 0]) <= 10.0 + 1e-9
    same = law.composite_step(W, np.ones(3), np.array([np.nan]), 1.0, 0.05)
    np.testing.assert_array_equal(same, W)
    # gain 0 is the paper's law: nothing moves
    np.testing.assert_array_equal(law.composite_step(W, np.ones(3), np.array([5.0]), 0.0, 0.05), W)
