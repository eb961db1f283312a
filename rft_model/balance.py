"""Force and torque balance of the three-link swimmer under a resistive force law, batched.

For shapes alpha (M, 2), shape velocities alpha_dot (M, 2) and body velocities xi (M, 3) (middle-link frame,
REFERENCE.md section 2), each link i moves rigidly: its midpoint velocity is
    v_i = (xi_x - xi_theta y_i, xi_y + xi_theta x_i) + (d p_i / d alpha) alpha_dot
and its angular rate omega_i = xi_theta + d phi_i/dt, with phi = (-alpha1, 0, alpha2). Along the link the element
velocity is v_t = a (constant) and v_n = b + omega_i s, s in [-L/2, L/2], with (a, b) = v_i in the link's axes.
The medium's force on the link is the integral of the law over s: exactly where the law has a closed form
(viscous, Maladen) and otherwise by composite midpoint quadrature with ``elements_per_link`` elements. A
rate-independent law's force does not vanish as v -> 0, so a link at rest can resist a range of forces, like
static friction, and the balance is set-valued there; the law is regularised at element speeds below
eps = regularisation * |alpha_dot| * (1 BL), which keeps it smooth and rate-independent (eps scales with alpha_dot). The swimmer is free and inertia-less: the total
force and torque about the body origin vanish, F(xi; alpha, alpha_dot) = 0, three equations for xi.

``solve_body_velocity`` solves them for all points at once by damped Newton iterations (finite-difference
Jacobian, backtracking, a trust region of the order of the link speeds), starting from the viscous solution;
the rare points left over get a point-by-point Powell hybrid solve from several guesses; whatever still fails is
reported (mask and residuals), never hidden.

End faces (a :class:`rft_model.laws.LawWithEndFaces`). Each link is a box of width w and height h (BL); its end
faces sit at s = +-L/2 with outward normals +-t, spanning eta in [-w/2, w/2] along the link normal n. A face point
at eta moves with v_t = a - omega eta, v_n = b + omega (+-L/2), so v.n_out = +-v_t and v.e = v_n (e = n). The face
law's stress is integrated over the face with Gauss-Legendre points on each half face (``face_nodes`` per half)
and area elements h d eta; forces and torques about the link midpoint are added to the link's wrench.
- Outer faces: the back face of link 1 and the front face of link 3, always, whole.
- Inner faces (the four faces at the two joints; the pivot is on each face's centre line):
  - ``inner_faces = "shielded"`` (default): they carry nothing (the neighbouring link covers them);
  - ``"exposed"``: at a joint bent by alpha, the half of each face on the concave side lies inside the
    neighbouring box (no force); the convex half (eta < 0 along each link's n for alpha > 0, eta > 0 for
    alpha < 0) faces a wedge between the two faces that opens about (w/2)|alpha| at its outer edge. That half
    carries the face law times an exposure smoothstep(|alpha| / open_angle) (0 when straight, 1 from
    open_angle = 1 rad, i.e. once the wedge is as wide as the half face; C1-smooth so the connection's splines
    see no kink). A documented choice, not a measurement: the per-face DEM forces are its diagnostic.
A zero end-face law adds exact zeros (the side-only result, bitwise); rate independence holds as for the side law
(the same eps regularises both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from swimmer.geometry import link_angle_rates, link_angles, link_midpoint_jacobian, link_midpoints

from .laws import ForceLaw, LawWithEndFaces, Viscous

BODY_LINK_LENGTH = 1.0 / 3.0  # links in body lengths


@dataclass(frozen=True)
class Quadrature:
    """How the law is integrated along a link: 'exact' (closed form where available) or 'midpoint'."""

    method: str = "exact"
    elements_per_link: int = 400
    regularisation: float = 1e-5  # eps relative to |alpha_dot| times one body length

    def __post_init__(self):
        if self.method not in ("exact", "midpoint"):
            raise ValueError(f"quadrature method must be 'exact' or 'midpoint', got {self.method!r}")
        if self.elements_per_link < 1:
            raise ValueError("quadrature elements_per_link must be >= 1")
        if not self.regularisation >= 0:
            raise ValueError("quadrature regularisation must be >= 0")


def link_motion(alpha, alpha_dot, xi, link_length=BODY_LINK_LENGTH):
    """Per link: midpoint (M,3,2), tangent (M,3,2), (a, b) midpoint velocity in link axes, omega (M,3)."""
    mid = link_midpoints(alpha, link_length)
    phi = link_angles(alpha)
    t = np.stack([np.cos(phi), np.sin(phi)], -1)
    n = np.stack([-t[..., 1], t[..., 0]], -1)
    shape_vel = np.einsum("...ijk,...k->...ij", link_midpoint_jacobian(alpha, link_length), alpha_dot)
    xi = np.asarray(xi, float)
    vx = xi[..., None, 0] - xi[..., None, 2] * mid[..., 1] + shape_vel[..., 0]
    vy = xi[..., None, 1] + xi[..., None, 2] * mid[..., 0] + shape_vel[..., 1]
    a = vx * t[..., 0] + vy * t[..., 1]
    b = vx * n[..., 0] + vy * n[..., 1]
    omega = xi[..., None, 2] + link_angle_rates(alpha_dot)
    return mid, t, n, a, b, omega


def regularisation_speed(alpha_dot, quadrature, link_length=BODY_LINK_LENGTH):
    """eps per body, shape (M, 1): the regularisation times |alpha_dot| times one body length."""
    return quadrature.regularisation * np.linalg.norm(alpha_dot, axis=-1, keepdims=True) * 3 * link_length


def link_wrenches(law: ForceLaw, alpha, alpha_dot, xi, quadrature=Quadrature(), link_length=BODY_LINK_LENGTH,
                  element_scale=None, face_scale=None):
    """Force (x, y) and torque about each link's midpoint, body frame, shape (M, 3 links, 3).

    ``element_scale`` (M, 3, n): a factor on the side law's force at each of n midpoint elements per link (the
    midpoint quadrature with n elements is then used); ``face_scale`` (M, 6): a factor on each end face's force,
    faces in the order of ``END_FACES``. Both default to 1 (rft_model.mobilization uses them)."""
    mid, t, n, a, b, omega = link_motion(alpha, alpha_dot, xi, link_length)
    eps = regularisation_speed(np.asarray(alpha_dot, float), quadrature, link_length)
    exact = (law.link_resultant(a, b, omega, link_length, eps)
             if quadrature.method == "exact" and element_scale is None else None)
    if exact is None:
        n_el = quadrature.elements_per_link if element_scale is None else np.shape(element_scale)[-1]
        F_t, F_n, tau = _midpoint_resultant(law, a, b, omega, link_length, n_el, eps, element_scale)
    else:
        F_t, F_n, tau = exact
    if isinstance(law, LawWithEndFaces) and law.end_face is not None:
        e_t, e_n, e_tau = end_face_resultant(law, np.asarray(alpha, float), a, b, omega, eps, link_length,
                                             face_scale)
        F_t, F_n, tau = F_t + e_t, F_n + e_n, tau + e_tau
    fx = F_t * t[..., 0] + F_n * n[..., 0]
    fy = F_t * t[..., 1] + F_n * n[..., 1]
    return np.stack([fx, fy, tau], -1)


# THE six end faces: (link, outward sign along t, joint whose angle exposes it or -1 for an outer face).
END_FACES = ((0, -1.0, -1), (2, 1.0, -1), (0, 1.0, 0), (1, -1.0, 0), (1, 1.0, 1), (2, -1.0, 1))


def face_weights(law: LawWithEndFaces, alpha):
    """Weights of the (minus, plus) halves of each face, shape (..., 6 faces, 2): 1 for the outer faces; for the
    inner faces 0 when shielded, else the exposure on the convex half (minus half for alpha > 0) and 0 on the other."""
    alpha = np.asarray(alpha, float)
    out = np.zeros(alpha.shape[:-1] + (6, 2))
    out[..., :2, :] = 1.0
    if law.inner_faces == "exposed":
        for k, (_, _, joint) in enumerate(END_FACES[2:], start=2):
            aj = alpha[..., joint]
            e = law.exposure(aj)
            out[..., k, 0] = np.where(aj > 0, e, 0.0)
            out[..., k, 1] = np.where(aj < 0, e, 0.0)
    return out


def end_face_resultant(law: LawWithEndFaces, alpha, a, b, omega, eps, link_length=BODY_LINK_LENGTH, face_scale=None):
    """End-face (F_t, F_n, torque about the link midpoint) per link, in link axes, shape (M, 3) each.

    ``face_scale`` (M, 6): an optional factor on each face's force (faces in ``END_FACES`` order)."""
    weights = face_weights(law, alpha)  # (M, 6, 2)
    if face_scale is not None:
        weights = weights * np.asarray(face_scale, float)[..., None]
    active = [k for k in range(6) if np.any(weights[..., k, :] != 0)]
    zero = np.zeros(np.shape(a))
    if not active:
        return zero, zero.copy(), zero.copy()
    links = np.array([END_FACES[k][0] for k in active])
    sign = np.array([END_FACES[k][1] for k in active])  # (F,)
    x, gw = np.polynomial.legendre.leggauss(law.face_nodes)
    half = 0.5 * law.face_width
    eta = np.concatenate([0.5 * half * (x - 1.0), 0.5 * half * (x + 1.0)])  # minus half, then plus half (2n,)
    w_node = np.concatenate([gw, gw]) * 0.5 * half  # d eta weights
    half_of_node = np.repeat([0, 1], law.face_nodes)
    area = law.face_height * law.body_length  # h d eta, times one BL in the laws' length unit
    wk = weights[..., active, :][..., half_of_node] * (w_node * area)  # (M, F, 2n)
    af, bf, wf = (np.asarray(v, float)[..., links][..., None] for v in (a, b, omega))  # (M, F, 1)
    sgn = sign[:, None]
    v_out = sgn * (af - wf * eta)
    v_e = bf + wf * sgn * (0.5 * link_length)
    s_out, s_e = law.end_face.stress(v_out, v_e + 0 * eta, np.asarray(eps, float)[..., None])
    f_t, f_n = sgn * s_out * wk, s_e * wk
    F_t_face, F_n_face = f_t.sum(-1), f_n.sum(-1)  # (M, F)
    tau_face = (sgn * (0.5 * link_length) * f_n - eta * f_t).sum(-1)
    onehot = np.zeros((len(active), 3))
    onehot[np.arange(len(active)), links] = 1.0
    return tuple(np.einsum("...f,fl->...l", q, onehot) for q in (F_t_face, F_n_face, tau_face))


def element_positions(n_el, length=BODY_LINK_LENGTH):
    """Midpoint-quadrature element centres along a link, s in (-L/2, L/2), shape (n_el,)."""
    return (np.arange(n_el) + 0.5) / n_el * length - 0.5 * length


def _midpoint_resultant(law, a, b, omega, length, n_el, eps, element_scale=None):
    s = element_positions(n_el, length)
    out_t = np.empty_like(a)
    out_n = np.empty_like(a)
    out_tau = np.empty_like(a)
    flat = [x.reshape(-1, 3) for x in (a, b, omega, np.broadcast_to(eps, a.shape))]
    chunk = max(1, 2_000_000 // (3 * n_el))  # bound the temporary arrays
    for start in range(0, flat[0].shape[0], chunk):
        sl = slice(start, start + chunk)
        fa, fb, fw, fe = (x[sl][..., None] for x in flat)
        f_t, f_n = law.force_per_length(fa + 0 * s, fb + fw * s, fe)
        if element_scale is not None:
            scale = np.broadcast_to(element_scale, a.shape + (n_el,)).reshape(-1, 3, n_el)[sl]
            f_t, f_n = f_t * scale, f_n * scale
        w = length / n_el
        out_t.reshape(-1, 3)[sl] = f_t.sum(-1) * w
        out_n.reshape(-1, 3)[sl] = f_n.sum(-1) * w
        out_tau.reshape(-1, 3)[sl] = (f_n * s).sum(-1) * w
    return out_t, out_n, out_tau


def body_wrench(law, alpha, alpha_dot, xi, quadrature=Quadrature(), link_length=BODY_LINK_LENGTH,
                element_scale=None, face_scale=None):
    """Total force (x, y) and torque about the body origin, body frame, shape (M, 3) (scales: link_wrenches)."""
    w = link_wrenches(law, alpha, alpha_dot, xi, quadrature, link_length, element_scale, face_scale)
    mid = link_midpoints(alpha, link_length)
    torque = w[..., 2] + mid[..., 0] * w[..., 1] - mid[..., 1] * w[..., 0]
    return np.stack([w[..., 0].sum(-1), w[..., 1].sum(-1), torque.sum(-1)], -1)


def viscous_body_velocity(alpha, alpha_dot, drag_ratio=2.0, link_length=BODY_LINK_LENGTH):
    """Exact solution for the linear viscous law: xi = -Omega_xi^-1 Omega_alpha alpha_dot."""
    A = viscous_connection(alpha, drag_ratio, link_length)
    return np.einsum("...ij,...j->...i", A, alpha_dot)


def viscous_connection(alpha, drag_ratio=2.0, link_length=BODY_LINK_LENGTH):
    """A(alpha) = -Omega_xi^-1 Omega_alpha for the viscous law, shape (..., 3, 2); exact (linear law)."""
    law = Viscous(drag_ratio=drag_ratio)
    alpha = np.asarray(alpha, float)
    zeros2 = np.zeros(alpha.shape[:-1] + (2,))
    zeros3 = np.zeros(alpha.shape[:-1] + (3,))
    eye3, eye2 = np.eye(3), np.eye(2)
    omega_xi = np.stack([body_wrench(law, alpha, zeros2, zeros3 + eye3[k], link_length=link_length)
                         for k in range(3)], -1)
    omega_alpha = np.stack([body_wrench(law, alpha, zeros2 + eye2[k], zeros3, link_length=link_length)
                            for k in range(2)], -1)
    return -np.linalg.solve(omega_xi, omega_alpha)


@dataclass
class Solution:
    xi: np.ndarray  # (M, 3)
    residual: np.ndarray  # (M,) |F| relative to the law's force scale times a body length
    converged: np.ndarray  # (M,) bool
    iterations: int

    @property
    def n_failed(self) -> int:
        return int(np.count_nonzero(~self.converged))


def solve_body_velocity(law: ForceLaw, alpha, alpha_dot, quadrature=Quadrature(), tol=1e-10, max_iter=100,
                        link_length=BODY_LINK_LENGTH, xi0=None, element_scale=None, face_scale=None) -> Solution:
    """Solve force and torque balance for xi at every point (batched damped Newton); ``element_scale`` (M, 3, n)
    and ``face_scale`` (M, 6) scale the law per element and per end face (link_wrenches)."""
    alpha = np.asarray(alpha, float).reshape(-1, 2)
    alpha_dot = np.asarray(alpha_dot, float).reshape(-1, 2)
    alpha, alpha_dot = np.broadcast_arrays(alpha, alpha_dot)
    speed = np.linalg.norm(alpha_dot, axis=-1)
    xi_viscous = viscous_body_velocity(alpha, alpha_dot, getattr(law, "drag_ratio", 2.0), link_length)
    xi = xi_viscous.copy() if xi0 is None else np.array(xi0, float)
    # Residuals are made dimensionless by the law's force scale times one body length.
    scale = law.force_scale() * 3 * link_length

    def residual(x, idx):
        el = None if element_scale is None else element_scale[idx]
        fa = None if face_scale is None else face_scale[idx]
        return body_wrench(law, alpha[idx], alpha_dot[idx], x, quadrature, link_length, el, fa) / scale

    active = np.flatnonzero(speed > 0)
    r = np.zeros((len(alpha), 3))
    r[active] = residual(xi[active], active)
    todo = active[np.linalg.norm(r[active], axis=-1) > tol]
    iterations = _newton(residual, xi, r, todo, speed * link_length, tol, max_iter)
    norm = np.linalg.norm(r, axis=-1)
    failed = np.flatnonzero(norm > tol)
    if failed.size:  # restart the failures from rest (batched), keeping whichever is better
        xi_f, r_f = xi.copy(), r.copy()
        xi_f[failed] = 0.0
        r_f[failed] = residual(xi_f[failed], failed)
        _newton(residual, xi_f, r_f, failed, speed * link_length, tol, max_iter)
        better = failed[np.linalg.norm(r_f[failed], axis=-1) < norm[failed]]
        xi[better], r[better] = xi_f[better], r_f[better]
        norm = np.linalg.norm(r, axis=-1)
    for i in np.flatnonzero(norm > tol):  # rare: point-by-point Powell hybrid from several guesses
        xi[i], norm[i] = _powell_fallback(lambda x: residual(x[None], [i])[0], xi[i], xi_viscous[i], tol)
    return Solution(xi=xi, residual=norm, converged=norm <= tol, iterations=iterations)


def _newton(residual, xi, r, idx, step_scale, tol, max_iter):
    """Damped Newton on the points ``idx``, updating xi and r in place; returns the iterations used.

    Finite-difference Jacobian; the step is capped at half the point's link-speed scale (a rate-independent law
    saturates at large |xi|, so far steps are artefacts of a near-singular Jacobian); backtracking halves it
    until the residual falls; points whose residual cannot fall are dropped (the caller retries them).
    """
    iterations = 0
    for iterations in range(1, max_iter + 1):
        if idx.size == 0:
            break
        x, r_i = xi[idx], r[idx]
        h = 1e-7 * np.maximum(step_scale[idx], 1e-12)
        jac = np.empty((idx.size, 3, 3))
        for k in range(3):
            dx = np.zeros(3)
            dx[k] = 1.0
            jac[:, :, k] = (residual(x + h[:, None] * dx, idx) - r_i) / h[:, None]
        step = _safe_solve(jac, -r_i)
        cap = 0.5 * step_scale[idx]
        step *= np.minimum(1.0, cap / np.maximum(np.linalg.norm(step, axis=-1), 1e-300))[:, None]
        t = np.ones(idx.size)
        best_norm = np.linalg.norm(r_i, axis=-1)
        pending = np.ones(idx.size, bool)
        for _ in range(12):
            sub = np.flatnonzero(pending)
            trial = x[sub] + t[sub, None] * step[sub]
            rt = residual(trial, idx[sub])
            nt = np.linalg.norm(rt, axis=-1)
            ok = nt < best_norm[sub]
            sel = sub[ok]
            xi[idx[sel]], r[idx[sel]], best_norm[sel] = trial[ok], rt[ok], nt[ok]
            pending[sel] = False
            if not pending.any():
                break
            t[pending] *= 0.5
        idx = idx[~pending & (best_norm > tol)]
    return iterations


def _powell_fallback(fun, *starts_and_tol):
    *starts, tol = starts_and_tol
    best_x, best_n = starts[0], np.linalg.norm(fun(starts[0]))
    for x0 in (*starts, np.zeros(3)):
        sol = root(fun, x0, method="hybr", options={"xtol": 1e-13})
        n = np.linalg.norm(fun(sol.x))
        if n < best_n:
            best_x, best_n = sol.x, n
        if best_n <= tol:
            break
    return best_x, best_n


def _safe_solve(jac, rhs):
    det = np.linalg.det(jac)
    good = np.abs(det) > 1e-300
    out = np.zeros_like(rhs)
    if good.any():
        out[good] = np.linalg.solve(jac[good], rhs[good][..., None])[..., 0]
    return out
