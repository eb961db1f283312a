"""SE(2) utilities on (x, y, theta) vectors, batched over leading axes.

Conventions (REFERENCE.md section 2): a pose g = (x, y, theta) places a frame in the plane; a twist
xi = (v_x, v_y, omega) is a body velocity g^-1 g_dot in the frame's own components. The se(2) bracket is
[u, v] = (u_y v_theta - u_theta v_y, u_theta v_x - u_x v_theta, 0), the matrix commutator of the hats.
"""

from __future__ import annotations

import numpy as np

_SMALL_ANGLE = 1e-6


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return c, s


def compose(g, h):
    """g h: the pose h, given in frame g, expressed in g's parent frame."""
    g, h = np.asarray(g, float), np.asarray(h, float)
    c, s = _rot(g[..., 2])
    x = g[..., 0] + c * h[..., 0] - s * h[..., 1]
    y = g[..., 1] + s * h[..., 0] + c * h[..., 1]
    return np.stack([x, y, g[..., 2] + h[..., 2]], axis=-1)


def inverse(g):
    """g^-1, so that compose(inverse(g), g) is the identity."""
    g = np.asarray(g, float)
    c, s = _rot(g[..., 2])
    x = -(c * g[..., 0] + s * g[..., 1])
    y = -(-s * g[..., 0] + c * g[..., 1])
    return np.stack([x, y, -g[..., 2]], axis=-1)


def relative(g_from, g_to):
    """g_from^-1 g_to: the pose g_to seen from the frame g_from."""
    return compose(inverse(g_from), g_to)


def _exp_coefficients(w):
    """(sin w / w, (1 - cos w) / w) with their Taylor series near w = 0."""
    small = np.abs(w) < _SMALL_ANGLE
    w_safe = np.where(small, 1.0, w)
    a = np.where(small, 1.0 - w**2 / 6.0, np.sin(w_safe) / w_safe)
    b = np.where(small, w / 2.0 - w**3 / 24.0, (1.0 - np.cos(w_safe)) / w_safe)
    return a, b


def exp(xi):
    """Group exponential: the pose reached by moving with constant body velocity xi for unit time."""
    xi = np.asarray(xi, float)
    a, b = _exp_coefficients(xi[..., 2])
    x = a * xi[..., 0] - b * xi[..., 1]
    y = b * xi[..., 0] + a * xi[..., 1]
    return np.stack([x, y, xi[..., 2]], axis=-1)


def log(g):
    """Inverse of :func:`exp` for |theta| < pi: the constant body velocity that reaches g in unit time."""
    g = np.asarray(g, float)
    a, b = _exp_coefficients(g[..., 2])
    det = a * a + b * b
    vx = (a * g[..., 0] + b * g[..., 1]) / det
    vy = (-b * g[..., 0] + a * g[..., 1]) / det
    return np.stack([vx, vy, g[..., 2]], axis=-1)


def adjoint(g, xi):
    """Ad_g xi = g xi_hat g^-1: a twist in frame g's components re-expressed in its parent's components."""
    g, xi = np.asarray(g, float), np.asarray(xi, float)
    c, s = _rot(g[..., 2])
    w = xi[..., 2]
    vx = c * xi[..., 0] - s * xi[..., 1] + w * g[..., 1]
    vy = s * xi[..., 0] + c * xi[..., 1] - w * g[..., 0]
    return np.stack([vx, vy, w], axis=-1)


def adjoint_inverse(g, xi):
    """Ad_{g^-1} xi."""
    return adjoint(inverse(g), xi)


def bracket(u, v):
    """The se(2) Lie bracket [u, v] (REFERENCE.md section 2)."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    bx = u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1]
    by = u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2]
    return np.stack([bx, by, np.zeros_like(bx)], axis=-1)


def hat(xi):
    """3x3 matrix of a twist, for checks against matrix algebra."""
    xi = np.asarray(xi, float)
    out = np.zeros(xi.shape[:-1] + (3, 3))
    out[..., 0, 1] = -xi[..., 2]
    out[..., 1, 0] = xi[..., 2]
    out[..., 0, 2] = xi[..., 0]
    out[..., 1, 2] = xi[..., 1]
    return out


def matrix(g):
    """3x3 homogeneous matrix of a pose."""
    g = np.asarray(g, float)
    c, s = _rot(g[..., 2])
    out = np.zeros(g.shape[:-1] + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = c, -s, g[..., 0]
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = s, c, g[..., 1]
    out[..., 2, 2] = 1.0
    return out


def integrate_body_velocity(xi_nodes, dt, g0=None):
    """Integrate g_dot = g xi_hat with a fourth-order commutator-free Magnus step.

    ``xi_nodes`` has shape (n_steps, 2, 3): body velocities at the two Gauss-Legendre nodes
    t_k + (1/2 -+ sqrt(3)/6) dt of each step. Per step (Magnus, 4th order):
    Omega = dt/2 (xi_1 + xi_2) + sqrt(3)/12 dt^2 [xi_1, xi_2], g_{k+1} = g_k exp(Omega)
    (the bracket order is that of right multiplication, g xi_hat; left multiplication flips it).
    Returns the poses (n_steps + 1, 3), starting at g0 (identity by default).
    """
    xi_nodes = np.asarray(xi_nodes, float)
    x1, x2 = xi_nodes[:, 0], xi_nodes[:, 1]
    omega = 0.5 * dt * (x1 + x2) + (np.sqrt(3.0) / 12.0) * dt**2 * bracket(x1, x2)
    steps = exp(omega)
    poses = np.empty((len(steps) + 1, 3))
    poses[0] = np.zeros(3) if g0 is None else g0
    for k, step in enumerate(steps):  # sequential by nature: each pose builds on the last
        poses[k + 1] = compose(poses[k], step)
    return poses
