"""SE(2) utilities against matrix algebra and closed forms."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from swimmer import se2

rng = np.random.default_rng(0)
POSES = rng.normal(size=(20, 3)) * [1.0, 1.0, 1.2]
TWISTS = rng.normal(size=(20, 3))


def test_exp_matches_matrix_exponential():
    for xi in list(TWISTS) + [np.array([0.3, -0.2, 1e-9]), np.array([0.1, 0.2, 0.0])]:
        assert np.allclose(se2.matrix(se2.exp(xi)), expm(se2.hat(xi)), atol=1e-12)


def test_log_inverts_exp():
    xi = TWISTS.copy()
    xi[:, 2] = np.clip(xi[:, 2], -3, 3)
    assert np.allclose(se2.log(se2.exp(xi)), xi, atol=1e-12)


def test_compose_inverse_and_matrix_product():
    g, h = POSES[:10], POSES[10:]
    assert np.allclose(se2.matrix(se2.compose(g, h)), se2.matrix(g) @ se2.matrix(h), atol=1e-12)
    ident = se2.compose(se2.inverse(g), g)
    assert np.allclose(ident[:, :2], 0, atol=1e-12)
    assert np.allclose(ident[:, 2], 0, atol=1e-12)


def test_adjoint_is_conjugation():
    for g, xi in zip(POSES, TWISTS):
        G = se2.matrix(g)
        assert np.allclose(se2.hat(se2.adjoint(g, xi)), G @ se2.hat(xi) @ np.linalg.inv(G), atol=1e-12)
        assert np.allclose(se2.adjoint_inverse(g, se2.adjoint(g, xi)), xi, atol=1e-12)


def test_bracket_is_matrix_commutator():
    for u, v in zip(TWISTS[:10], TWISTS[10:]):
        U, V = se2.hat(u), se2.hat(v)
        assert np.allclose(se2.hat(se2.bracket(u, v)), U @ V - V @ U, atol=1e-12)


def test_magnus_integrator_exact_for_constant_twist_and_fourth_order():
    xi = np.array([0.4, -0.1, 0.9])
    n = 10
    nodes = np.broadcast_to(xi, (n, 2, 3))
    assert np.allclose(se2.integrate_body_velocity(nodes, 1.0 / n)[-1], se2.exp(xi), atol=1e-13)

    def xi_of(t):
        return np.array([np.cos(3 * t), 0.5 * np.sin(2 * t), 1.5 * np.cos(t)])

    def rhs(t, y):  # g_dot = g xi_hat in coordinates
        v = xi_of(t)
        c, s = np.cos(y[2]), np.sin(y[2])
        return [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]

    ref = solve_ivp(rhs, (0, 2.0), [0, 0, 0], rtol=1e-12, atol=1e-13).y[:, -1]
    errors = []
    for n in (20, 40):
        dt = 2.0 / n
        t = (np.arange(n)[:, None] + np.array([0.5 - np.sqrt(3) / 6, 0.5 + np.sqrt(3) / 6])) * dt
        nodes = np.stack([[xi_of(tt) for tt in row] for row in t])
        errors.append(np.abs(se2.integrate_body_velocity(nodes, dt)[-1] - ref).max())
    assert errors[1] < 1e-6
    assert errors[0] / errors[1] == pytest.approx(16, rel=0.35)  # fourth order
