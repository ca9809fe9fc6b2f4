"""Model-error labels: the filter acts on the whole residual, so a change of the command is
not read as uncertainty."""

from __future__ import annotations

import numpy as np

from dmrac.adaptive.labels import ModelErrorLabeler


def test_filtered_label_follows_delta_through_a_command_step():
    # x_dot = u + delta on a single integrator, exact Euler steps: the label is delta
    dt, delta = 0.05, 0.7
    labeler = ModelErrorLabeler(np.zeros((1, 1)), np.eye(1), tau_s=0.3)
    x = np.zeros(1)
    labels = []
    for k in range(200):
        u = np.array([2.0 if k >= 100 else -1.0])  # a command step half-way
        if k:
            labels.append(labeler.label(x, dt)[1][0])
        labeler.record(x, u)
        x = x + dt * (u + delta)
    labels = np.array(labels)
    np.testing.assert_allclose(labels, delta, atol=1e-9)


def test_filter_smooths_noise_on_the_label():
    rng = np.random.default_rng(0)
    dt, delta = 0.05, 0.7
    raw = ModelErrorLabeler(np.zeros((1, 1)), np.eye(1), tau_s=0.0)
    filtered = ModelErrorLabeler(np.zeros((1, 1)), np.eye(1), tau_s=0.3)
    x = np.zeros(1)
    out = {"raw": [], "filtered": []}
    for k in range(400):
        u = np.array([np.sin(0.3 * k)])
        x_meas = x + 0.01 * rng.standard_normal(1)
        if k:
            out["raw"].append(raw.label(x_meas, dt)[1][0])
            out["filtered"].append(filtered.label(x_meas, dt)[1][0])
        raw.record(x_meas, u)
        filtered.record(x_meas, u)
        x = x + dt * (u + delta)
    err = {k: np.sqrt(np.mean((np.array(v[50:]) - delta) ** 2)) for k, v in out.items()}
    assert err["filtered"] < 0.5 * err["raw"], err


def test_labels_with_an_external_derivative_and_an_input_z():
    """With x_dot given (e.g. the EKF's acceleration) the label is taken at x with the
    command that acted when it was measured; with z given, the input point is z's (its
    midpoint when the label is a difference quotient)."""
    A = np.array([[0.0, 1.0], [0.0, -0.5]])
    B = np.array([[0.0], [2.0]])
    labeler = ModelErrorLabeler(A, B)
    x0, x1, u0 = np.array([0.1, 0.2]), np.array([0.12, 0.3]), np.array([0.4])
    labeler.record(x0, u0, z=np.array([1.0]))
    x_dot = np.array([0.3, 1.5])
    z_at, y = labeler.label(x1, 0.05, x_dot=x_dot, z=np.array([3.0]))
    np.testing.assert_allclose(y, np.linalg.pinv(B) @ (x_dot - A @ x1 - B @ u0))
    np.testing.assert_array_equal(z_at, [3.0])
    z_at, y = labeler.label(x1, 0.05, z=np.array([3.0]))
    x_mid = 0.5 * (x0 + x1)
    np.testing.assert_allclose(y, np.linalg.pinv(B) @ ((x1 - x0) / 0.05 - A @ x_mid - B @ u0))
    np.testing.assert_array_equal(z_at, [2.0])


def test_a_lagging_actuator_is_not_learned_once_the_label_has_the_realized_command():
    # x_dot = lag(u) + delta: read against u itself, the label carries the lag's
    # u - lag(u) as uncertainty; against the realized command, it is delta
    dt, delta, tau = 0.02, 0.7, 0.2
    plain = ModelErrorLabeler(np.zeros((1, 1)), np.eye(1))
    aware = ModelErrorLabeler(np.zeros((1, 1)), np.eye(1))
    x, lagged = np.zeros(1), np.zeros(1)
    out = {"plain": [], "aware": []}
    for k in range(500):
        u = np.array([np.sin(2 * np.pi * 1.0 * k * dt)])  # 1 Hz, as the swing seen on PX4
        if k:
            out["plain"].append(plain.label(x, dt)[1][0])
            out["aware"].append(aware.label(x, dt)[1][0])
        lagged = lagged + dt / (tau + dt) * (u - lagged)
        plain.record(x, u)
        aware.record(x, u)
        aware.realized(lagged)
        np.testing.assert_array_equal(aware.command, lagged)
        x = x + dt * (lagged + delta)
    np.testing.assert_allclose(out["aware"], delta, atol=1e-9)
    assert np.std(out["plain"]) > 0.5  # |u - lag(u)| ~ 0.8 of the command's amplitude
