"""Contact laws and contact geometry: small ``ti.func``s, each with a NumPy twin used by the tests.

Forces follow REFERENCE.md section 6 exactly.  Sign conventions: ``n`` is the unit normal pointing from the
partner (other sphere, wall, body surface) towards the sphere whose force is computed; the overlap
``delta > 0`` in contact; ``delta_dot = -(v_rel . n) > 0`` while the overlap grows; the force returned acts on
the sphere.  The total normal force is clamped at zero (never attractive).

Pair symmetry: every function is written so that evaluating the pair (i, j) from j's side gives exactly the
negated force bit for bit (a - b = -(b - a), products of negated factors are exact), so each particle can sum
its own contacts without atomics and Newton's third law still holds exactly.

Contact point: for two spheres the middle of the overlap, at distance a_i = R_i - delta/2 from centre i; for a
wall or a box the point on the rigid surface (distance R - delta from the centre); for a sphere whose centre
is inside a box, the point at distance delta - R on the box's side of the centre (see :func:`box_geometry`).  The same point is used for
the sliding velocity (spin included) and for the torques, so friction never does positive work.

Law parameter rows (kernel table, one row per contact kind; built by ``law_row``): see the P_* indices.
"""


import math

import numpy as np
import taichi as ti

from dem.model import ContactLaw, Material, alpha_for, effective_modulus, effective_shear_modulus

vec3 = ti.types.vector(3, ti.f64)
mat3 = ti.types.matrix(3, 3, ti.f64)
# Tangential history per contact slot: the Mindlin displacement xi (components 0-2) and the contact radius a of
# the last step (component 3, read by mindlin_rescale to detect unloading).
HISTORY_DIM = 4
hvec = ti.types.vector(HISTORY_DIM, ti.f64)

# Columns of a contact-law row.
P_NORMAL, P_ESTAR, P_GSTAR, P_ALPHA, P_GK, P_GN, P_TANGENTIAL, P_MU, P_XGT = range(9)
N_PARAMS = 9
NORMAL_HERTZ_TSUJI, NORMAL_GOLDMAN = 0, 1
TANGENTIAL_NOHISTORY, TANGENTIAL_MINDLIN, TANGENTIAL_MINDLIN_RESCALE = 0, 1, 2
TANGENTIAL_CODES = {"coulomb_nohistory": TANGENTIAL_NOHISTORY, "mindlin": TANGENTIAL_MINDLIN,
                    "mindlin_rescale": TANGENTIAL_MINDLIN_RESCALE}


def law_row(law: ContactLaw, material: Material, against: str) -> np.ndarray:
    """The kernel parameter row of ``law`` for contacts of ``material`` spheres ``against`` 'particle' | 'rigid'."""
    row = np.zeros(N_PARAMS)
    row[P_NORMAL] = NORMAL_GOLDMAN if law.normal == "goldman" else NORMAL_HERTZ_TSUJI
    row[P_ESTAR] = effective_modulus(material, against)
    row[P_GSTAR] = effective_shear_modulus(material, against)
    e = material.restitution if law.restitution is None else law.restitution
    row[P_ALPHA] = alpha_for(e, law.tsuji_alpha)
    row[P_GK] = law.goldman_k or 0.0
    row[P_GN] = law.goldman_gn or 0.0
    row[P_TANGENTIAL] = TANGENTIAL_CODES[law.tangential]
    row[P_MU] = law.friction
    row[P_XGT] = law.x_gamma_t
    return row


# ------------------------------------------------------------------------------------------------- normal laws
@ti.func
def hertz_tsuji_normal(delta, delta_dot, e_star, r_star, m_star, alpha):
    """Hertz elastic force with Tsuji damping (REFERENCE.md section 6; Tsuji et al. 1992; LAMMPS
    ``hertz/material`` + ``damping tsuji``):

        k_n   = 4/3 E* sqrt(R* delta)            (secant stiffness: elastic force / delta)
        eta_n = alpha(e) sqrt(m* k_n)
        F_n   = max(0, k_n delta + eta_n delta_dot)

    Returns (F_n, eta_n, contact radius a = sqrt(R* delta))."""
    a = ti.sqrt(r_star * delta)
    k_n = (4.0 / 3.0) * e_star * a
    eta_n = alpha * ti.sqrt(m_star * k_n)
    return ti.max(k_n * delta + eta_n * delta_dot, 0.0), eta_n, a


@ti.func
def goldman_normal(delta, delta_dot, k, g_n, r_star):
    """Goldman-lab Hertz form (REFERENCE.md section 6): F_n = max(0, k delta^1.5 + G_n delta_dot delta^0.5).

    Returns (F_n, eta_n = G_n sqrt(delta), contact radius a = sqrt(R* delta))."""
    s = ti.sqrt(delta)
    eta_n = g_n * s
    return ti.max(k * delta * s + eta_n * delta_dot, 0.0), eta_n, ti.sqrt(r_star * delta)


@ti.func
def normal_force(params: ti.template(), row, delta, delta_dot, r_star, m_star):
    """Dispatch on the row's normal law; returns (F_n >= 0, eta_n, contact radius a)."""
    f, eta, a = 0.0, 0.0, 0.0
    if params[row, P_NORMAL] == NORMAL_GOLDMAN:
        f, eta, a = goldman_normal(delta, delta_dot, params[row, P_GK], params[row, P_GN], r_star)
    else:
        f, eta, a = hertz_tsuji_normal(delta, delta_dot, params[row, P_ESTAR], r_star, m_star, params[row, P_ALPHA])
    return f, eta, a


# --------------------------------------------------------------------------------------------- tangential laws
@ti.func
def coulomb_nohistory(v_t, f_n, mu, gamma_t):
    """LAMMPS ``tangential linear_nohistory`` (REFERENCE.md section 6):

        F_t = -min(mu |F_n|, gamma_t |v_t|) v_t / |v_t|,   gamma_t = x_gamma_t eta_n;   F_t = 0 when v_t = 0.

    It cannot stick: a sphere held by friction creeps at |v_t| = |F_t| / gamma_t."""
    speed = v_t.norm()
    f_t = vec3(0.0, 0.0, 0.0)
    if speed > 0.0:
        f_t = -(ti.min(mu * f_n, gamma_t * speed) / speed) * v_t
    return f_t


@ti.func
def mindlin_tangential(xi_old, n, v_t, f_n, mu, k_t, gamma_t, dt):
    """Mindlin-type spring with history capped by Coulomb (LAMMPS ``tangential mindlin`` style):

        xi   = rotate xi_old onto the tangent plane (keeping |xi_old|), then xi += v_t dt
        F_t* = -k_t xi - gamma_t v_t,          k_t = 8 G* a,  a = sqrt(R* delta)
        if |F_t*| > mu F_n:  F_t = mu F_n F_t*/|F_t*|,  xi = -(F_t + gamma_t v_t) / k_t   (slip)

    Returns (F_t, xi_new)."""
    xi = xi_old - xi_old.dot(n) * n
    old_len = xi_old.norm()
    new_len = xi.norm()
    if new_len > 0.0:
        xi = xi * (old_len / new_len)
    xi = xi + v_t * dt
    f_t = -k_t * xi - gamma_t * v_t
    f_len = f_t.norm()
    cap = mu * f_n
    if f_len > cap:
        f_t = f_t * (cap / f_len)
        if k_t > 0.0:
            xi = -(f_t + gamma_t * v_t) / k_t
        else:
            xi = vec3(0.0, 0.0, 0.0)
    return f_t, xi


@ti.func
def rescale_on_unloading(xi, a, a_old):
    """LAMMPS ``tangential mindlin_rescale`` (pair_style granular docs; src/GRANULAR/gran_sub_mod_tangential.cpp,
    ``GranSubModTangentialMindlin::calculate_forces``): when the contact unloads, i.e. its radius shrinks,
    the stored tangential displacement is scaled by the contact-radius ratio before the Mindlin update:

        if a < a_old:  xi <- xi a / a_old          (a = sqrt(R* delta); a_old that of the previous step)

    so the elastic tangential force k_t xi = 8 G* a xi falls as a^2 instead of a (no tangential force ratio
    growing above what the loading history built while the normal force drops).  A new contact has a_old = 0:
    never rescaled."""
    out = xi
    if a < a_old:
        out = xi * (a / a_old)
    return out


@ti.func
def contact_force(params: ti.template(), row, n, delta, v_rel, r_star, m_star, h_old, dt):
    """Total contact force on the sphere from its normal ``n``, overlap ``delta`` and contact-point velocity
    ``v_rel`` (sphere minus partner).  ``h_old`` is the contact's history slot (hvec: xi, a of the last step).
    Returns (force, F_n, h_new); the history is only used by the Mindlin laws (zero otherwise)."""
    v_n = v_rel.dot(n)
    v_t = v_rel - v_n * n
    f_n, eta_n, a = normal_force(params, row, delta, -v_n, r_star, m_star)
    gamma_t = params[row, P_XGT] * eta_n
    mu = params[row, P_MU]
    f_t = vec3(0.0, 0.0, 0.0)
    h_new = hvec(0.0, 0.0, 0.0, 0.0)
    law = params[row, P_TANGENTIAL]
    if law == TANGENTIAL_NOHISTORY:
        f_t = coulomb_nohistory(v_t, f_n, mu, gamma_t)
    else:
        xi_old = vec3(h_old[0], h_old[1], h_old[2])
        if law == TANGENTIAL_MINDLIN_RESCALE:
            xi_old = rescale_on_unloading(xi_old, a, h_old[3])
        k_t = 8.0 * params[row, P_GSTAR] * a
        f_t, xi_new = mindlin_tangential(xi_old, n, v_t, f_n, mu, k_t, gamma_t, dt)
        h_new = hvec(xi_new[0], xi_new[1], xi_new[2], a)
    return f_n * n + f_t, f_n, h_new


# --------------------------------------------------------------------------------------------------- geometry
@ti.func
def pair_geometry(xi, xj, ri, rj):
    """Sphere-sphere: returns (delta = Ri + Rj - |xi - xj|, n = (xi - xj)/|xi - xj|, lever a_i = Ri - delta/2)."""
    d = xi - xj
    dist = ti.sqrt(d.dot(d))
    delta = (ri + rj) - dist
    n = vec3(0.0, 0.0, 1.0)
    if dist > 0.0:
        n = d / dist
    return delta, n, ri - 0.5 * delta


@ti.func
def pair_force(xi, vi, wi, ri, mi, xj, vj, wj, rj, mj, params: ti.template(), row, h_old, dt):
    """Force and torque on sphere i from sphere j (zero when apart).  Returns (F, T, delta, h_new).

    Geometry as :func:`pair_geometry`; the square root is only taken for overlapping pairs."""
    force, torque, torque_j, delta, h_new = pair_force_both(xi, vi, wi, ri, mi, xj, vj, wj, rj, mj, params, row,
                                                            h_old, dt)
    return force, torque, delta, h_new


@ti.func
def pair_force_both(xi, vi, wi, ri, mi, xj, vj, wj, rj, mj, params: ti.template(), row, h_old, dt):
    """:func:`pair_force` for both spheres at once: (F on i, T on i, T on j, delta, h_new of i's side).

    Sphere j gets -F, and T_j = arm_j x (-F) with arm_j = a_j n: bit for bit what j's own evaluation
    pair_force(j, i) gives (its d, n and arm are the exact negations, see the module docstring)."""
    d = xi - xj
    d2 = d.dot(d)
    reach = ri + rj
    force = vec3(0.0, 0.0, 0.0)
    torque = vec3(0.0, 0.0, 0.0)
    torque_j = vec3(0.0, 0.0, 0.0)
    h_new = hvec(0.0, 0.0, 0.0, 0.0)
    delta = 0.0
    if d2 < reach * reach:
        dist = ti.sqrt(d2)
        delta = reach - dist
        n = vec3(0.0, 0.0, 1.0)
        if dist > 0.0:
            n = d * (1.0 / dist)              # (-d) * s = -(d * s): still exactly antisymmetric
        a_i = ri - 0.5 * delta
        a_j = rj - 0.5 * delta
        arm_i = -(a_i * n)                    # centre i -> contact point
        arm_j = a_j * n                       # centre j -> contact point
        v_rel = (vi + wi.cross(arm_i)) - (vj + wj.cross(arm_j))
        m_sum = mi + mj
        inv = 1.0 / (reach * m_sum)           # one division for R* = Ri Rj / (Ri + Rj) and m* = mi mj / (mi + mj)
        r_star = (ri * rj) * m_sum * inv
        m_star = (mi * mj) * reach * inv
        force, f_n, h_new = contact_force(params, row, n, delta, v_rel, r_star, m_star, h_old, dt)
        torque = arm_i.cross(force)
        torque_j = arm_j.cross(-force)
    return force, torque, torque_j, delta, h_new


@ti.func
def partner_history(h):
    """The history slot of a pair's second sphere j from the first sphere's new slot ``h`` (``pair_force_both``):
    (-xi, a).  j's tangential displacement is -xi (its d, n, v_rel and v_t are the negations of i's) and its
    contact radius a the same.  A zero component keeps its sign (a pair out of contact leaves +0 in both slots,
    as the two-sided evaluation does).

    Bit for bit what j's own evaluation would store, except possibly the SIGN of a zero component: exact
    zeros (e.g. a coordinate the two spheres share, a planar system) come from the same cancellations on
    both sides, which usually give both sides the same sign, but not always (a zero times a negated factor
    flips).  No result can see that sign: every later use of xi is a sum, a product, a norm or a comparison
    (which give equal values, or zeros, for equal inputs up to the sign of zero), the only divisions are by
    norms > 0, k_t > 0 and a_old (component 3: the same bits on both sides), and the particle sums start from
    m g, whose components are +0 or non-zero, and so never hold -0, where x + (+0) and x + (-0) would differ.
    (A ``Model.gravity`` component given as -0.0 would let the sign of a zero force component differ from the
    two-sided evaluation, for the no-history laws as well.)"""
    out = hvec(0.0, 0.0, 0.0, h[3])
    for c in ti.static(range(3)):
        out[c] = ti.select(h[c] == 0.0, h[c], -h[c])
    return out


@ti.func
def plane_geometry(x, r, point, normal):
    """Sphere-plane: returns (delta = R - (x - point).normal, n = normal, contact point on the plane)."""
    s = (x - point).dot(normal)
    return r - s, normal, x - s * normal


@ti.func
def box_geometry(x, r, centre, rot, half):
    """Sphere - oriented box (centre, rotation matrix body->world, half extents), via the closest point.

    Outside: q = clamp(p, -h, h) in the box frame, n = (p - q)/|p - q|, delta = R - |p - q|; the contact
    point q is the closest point of the box surface, at |R - delta| from the centre on the box's side (-n).
    Centre inside (a time step or stiffness too coarse for the body's speed; counted by the engine): the
    nearest face k (least depth = h_k - |p_k|, lowest index on ties), n its outward normal (the sphere is
    pushed out through that face), delta = R + depth, and the contact point q = p - depth n: again at
    |R - delta| = depth from the centre on the box's side (-n).  (The face point p + depth n would sit on
    the far side, so friction would spin the sphere against rolling on the face, and the lever arm would
    flip sign as the centre crosses the surface; with q on the box's side the arm -|R - delta| n is
    continuous through the surface, zero on it.)
    Returns (delta, n world, contact point q world, inside: 1 when the centre is inside the box,
    face: the index of the face touched, :func:`box_face` of n in the box frame)."""
    p = rot.transpose() @ (x - centre)
    q = ti.max(ti.min(p, half), -half)
    d = p - q
    dist = ti.sqrt(d.dot(d))
    delta = r - dist
    n_local = vec3(0.0, 0.0, 1.0)
    inside = 0
    if dist > 0.0:
        n_local = d / dist
    else:
        inside = 1
        depth = half - ti.abs(p)
        k = 0
        if depth[1] < depth[k]:
            k = 1
        if depth[2] < depth[k]:
            k = 2
        sign = 1.0
        if p[k] < 0.0:
            sign = -1.0
        n_local = vec3(0.0, 0.0, 0.0)
        n_local[k] = sign
        q[k] = p[k] - sign * depth[k]
        delta = r + depth[k]
    return delta, rot @ n_local, centre + rot @ q, inside, box_face(n_local)


# Faces of a box in its own frame, in THE fixed order: -x, +x (the end faces along a link's axis), -y, +y (the
# sides), -z, +z (bottom, top).  Face k has the outward normal (-1)^(k+1) e_(k // 2).
BOX_FACES = ("-x", "+x", "-y", "+y", "-z", "+z")


@ti.func
def box_face(n_local):
    """The face a contact with normal ``n_local`` (box frame, from the box towards the sphere) belongs to:
    the face whose outward normal has the largest dot product with n_local, i.e. the largest of
    (-n_x, n_x, -n_y, n_y, -n_z, n_z); exact ties (a sphere exactly over an edge or a corner) go to the
    lowest index in BOX_FACES order.  A sphere touching a face's interior has n_local = that face's normal;
    one touching an edge or corner region is given to the face it presses on most."""
    face = 0
    best = -n_local[0]
    for k in ti.static(range(1, 6)):
        c = n_local[k // 2] if k % 2 == 1 else -n_local[k // 2]
        if c > best:
            best = c
            face = k
    return face


@ti.func
def rigid_force(x, v, w, r, m, q, n, delta, v_surface, params: ti.template(), row, h_old, dt):
    """Force and torque on a sphere touching a rigid surface at point q with normal n, surface velocity
    v_surface at q (R* = R, m* = m).  Returns (F, T about the sphere centre, h_new)."""
    force = vec3(0.0, 0.0, 0.0)
    torque = vec3(0.0, 0.0, 0.0)
    h_new = hvec(0.0, 0.0, 0.0, 0.0)
    if delta > 0.0:
        arm = q - x
        v_rel = v + w.cross(arm) - v_surface
        force, f_n, h_new = contact_force(params, row, n, delta, v_rel, r, m, h_old, dt)
        torque = arm.cross(force)
    return force, torque, h_new


# ------------------------------------------------------------------------------ kernels the tests call directly
@ti.kernel
def evaluate_pairs(xi: ti.types.ndarray(dtype=vec3, ndim=1), vi: ti.types.ndarray(dtype=vec3, ndim=1),
                   wi: ti.types.ndarray(dtype=vec3, ndim=1), ri: ti.types.ndarray(ndim=1),
                   mi: ti.types.ndarray(ndim=1), xj: ti.types.ndarray(dtype=vec3, ndim=1),
                   vj: ti.types.ndarray(dtype=vec3, ndim=1), wj: ti.types.ndarray(dtype=vec3, ndim=1),
                   rj: ti.types.ndarray(ndim=1), mj: ti.types.ndarray(ndim=1), params: ti.types.ndarray(ndim=2),
                   force: ti.types.ndarray(dtype=vec3, ndim=1), torque: ti.types.ndarray(dtype=vec3, ndim=1)):
    """Force/torque on i from j for arrays of pairs with law row 0 (no history)."""
    for k in range(xi.shape[0]):
        f, t, delta, xn = pair_force(xi[k], vi[k], wi[k], ri[k], mi[k], xj[k], vj[k], wj[k], rj[k], mj[k],
                                     params, 0, hvec(0.0, 0.0, 0.0, 0.0), 0.0)
        force[k] = f
        torque[k] = t


@ti.kernel
def evaluate_boxes(x: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1),
                   centre: ti.types.ndarray(dtype=vec3, ndim=1), rot: ti.types.ndarray(dtype=mat3, ndim=1),
                   half: ti.types.ndarray(dtype=vec3, ndim=1), delta: ti.types.ndarray(ndim=1),
                   normal: ti.types.ndarray(dtype=vec3, ndim=1), point: ti.types.ndarray(dtype=vec3, ndim=1)):
    """Sphere-box geometry for arrays of (sphere, box) pairs."""
    for k in range(x.shape[0]):
        d, nn, q, inside, face = box_geometry(x[k], r[k], centre[k], rot[k], half[k])
        delta[k] = d
        normal[k] = nn
        point[k] = q


@ti.kernel
def evaluate_mindlin(xi_old: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.types.ndarray(dtype=vec3, ndim=1),
                     v_t: ti.types.ndarray(dtype=vec3, ndim=1), f_n: ti.types.ndarray(ndim=1),
                     k_t: ti.types.ndarray(ndim=1), gamma_t: ti.types.ndarray(ndim=1), mu: ti.f64, dt: ti.f64,
                     f_t: ti.types.ndarray(dtype=vec3, ndim=1), xi_new: ti.types.ndarray(dtype=vec3, ndim=1)):
    """:func:`mindlin_tangential` for arrays of contacts."""
    for k in range(xi_old.shape[0]):
        f, x = mindlin_tangential(xi_old[k], n[k], v_t[k], f_n[k], mu, k_t[k], gamma_t[k], dt)
        f_t[k] = f
        xi_new[k] = x


@ti.kernel
def evaluate_rigid_contacts(params: ti.types.ndarray(ndim=2), n: ti.types.ndarray(dtype=vec3, ndim=1),
                            delta: ti.types.ndarray(ndim=1), v_rel: ti.types.ndarray(dtype=vec3, ndim=1),
                            h_old: ti.types.ndarray(dtype=hvec, ndim=1), r: ti.f64, m: ti.f64, dt: ti.f64,
                            force: ti.types.ndarray(dtype=vec3, ndim=1), h_new: ti.types.ndarray(dtype=hvec, ndim=1)):
    """:func:`contact_force` of law row 0 against a rigid surface (R* = r, m* = m) for arrays of contacts."""
    for k in range(delta.shape[0]):
        f, f_n, h = contact_force(params, 0, n[k], delta[k], v_rel[k], r, m, h_old[k], dt)
        force[k] = f
        h_new[k] = h


# ------------------------------------------------------------------------------------------------ NumPy twins
def mindlin_tangential_np(xi_old, n, v_t, f_n, mu, k_t, gamma_t, dt):
    """NumPy twin of :func:`mindlin_tangential` (arrays (..., 3)): returns (F_t, xi_new)."""
    xi = xi_old - np.sum(xi_old * n, axis=-1)[..., None] * n
    old_len = np.linalg.norm(xi_old, axis=-1)
    new_len = np.linalg.norm(xi, axis=-1)
    scale = np.where(new_len > 0, old_len / np.where(new_len > 0, new_len, 1.0), 1.0)
    xi = xi * scale[..., None] + v_t * dt
    f_t = -k_t[..., None] * xi - gamma_t[..., None] * v_t
    f_len = np.linalg.norm(f_t, axis=-1)
    cap = mu * f_n
    slip = f_len > cap
    f_t = np.where(slip[..., None], f_t * (cap / np.where(f_len > 0, f_len, 1.0))[..., None], f_t)
    xi_slip = np.where((k_t > 0)[..., None], -(f_t + gamma_t[..., None] * v_t) / np.where(k_t > 0, k_t, 1.0)[..., None],
                       0.0)
    xi = np.where(slip[..., None], xi_slip, xi)
    return f_t, xi



def hertz_tsuji_normal_np(delta, delta_dot, e_star, r_star, m_star, alpha):
    """NumPy twin of :func:`hertz_tsuji_normal`: returns (F_n, eta_n)."""
    k_n = 4.0 / 3.0 * e_star * np.sqrt(r_star * delta)
    eta_n = alpha * np.sqrt(m_star * k_n)
    return np.maximum(k_n * delta + eta_n * delta_dot, 0.0), eta_n


def goldman_normal_np(delta, delta_dot, k, g_n):
    """NumPy twin of :func:`goldman_normal`: returns (F_n, eta_n)."""
    eta_n = g_n * np.sqrt(delta)
    return np.maximum(k * delta**1.5 + eta_n * delta_dot, 0.0), eta_n


def coulomb_nohistory_np(v_t, f_n, mu, gamma_t):
    """NumPy twin of :func:`coulomb_nohistory` (v_t (..., 3))."""
    speed = np.linalg.norm(v_t, axis=-1)
    mag = np.minimum(mu * f_n, gamma_t * speed)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(speed > 0, mag / np.where(speed > 0, speed, 1.0), 0.0)
    return -scale[..., None] * v_t


def pair_force_np(xi, vi, wi, ri, mi, xj, vj, wj, rj, mj, row):
    """NumPy twin of :func:`pair_force` for arrays of pairs, no-history laws: returns (F, T) on i."""
    d = xi - xj
    dist = np.linalg.norm(d, axis=-1)
    delta = ri + rj - dist
    n = d / dist[:, None]
    a_i, a_j = ri - delta / 2, rj - delta / 2
    arm_i = -a_i[:, None] * n
    v_rel = vi + np.cross(wi, arm_i) - (vj + np.cross(wj, a_j[:, None] * n))
    v_n = np.sum(v_rel * n, axis=-1)
    v_t = v_rel - v_n[:, None] * n
    r_star, m_star = ri * rj / (ri + rj), mi * mj / (mi + mj)
    dpos = np.maximum(delta, 0.0)
    if row[P_NORMAL] == NORMAL_GOLDMAN:
        f_n, eta = goldman_normal_np(dpos, -v_n, row[P_GK], row[P_GN])
    else:
        f_n, eta = hertz_tsuji_normal_np(dpos, -v_n, row[P_ESTAR], r_star, m_star, row[P_ALPHA])
    f_t = coulomb_nohistory_np(v_t, f_n, row[P_MU], row[P_XGT] * eta)
    force = f_n[:, None] * n + f_t
    force[delta <= 0] = 0.0
    torque = np.cross(arm_i, force)
    return force, torque


def rigid_force_np(x, v, w, r, m, q, n, delta, v_surface, row):
    """NumPy twin of :func:`rigid_force` (no history) for arrays: returns (F, T) on the spheres."""
    arm = q - x
    v_rel = v + np.cross(w, arm) - v_surface
    v_n = np.sum(v_rel * n, axis=-1)
    v_t = v_rel - v_n[:, None] * n
    dpos = np.maximum(delta, 0.0)
    if row[P_NORMAL] == NORMAL_GOLDMAN:
        f_n, eta = goldman_normal_np(dpos, -v_n, row[P_GK], row[P_GN])
    else:
        f_n, eta = hertz_tsuji_normal_np(dpos, -v_n, row[P_ESTAR], r, m, row[P_ALPHA])
    force = f_n[:, None] * n + coulomb_nohistory_np(v_t, f_n, row[P_MU], row[P_XGT] * eta)
    force[delta <= 0] = 0.0
    return force, np.cross(arm, force)


def box_geometry_np(x, r, centre, rot, half):
    """NumPy twin of :func:`box_geometry` for arrays: returns (delta, n, point)."""
    p = np.einsum("kji,kj->ki", rot, x - centre)
    q = np.clip(p, -half, half)
    d = p - q
    dist = np.linalg.norm(d, axis=-1)
    delta = r - dist
    n_local = np.zeros_like(p)
    outside = dist > 0
    n_local[outside] = d[outside] / dist[outside, None]
    inside = ~outside
    if np.any(inside):
        depth = half[inside] - np.abs(p[inside])
        k = np.argmin(depth, axis=1)              # argmin takes the lowest index on ties, as the kernel
        rows = np.arange(k.size)
        sign = np.where(p[inside][rows, k] < 0, -1.0, 1.0)
        nl = np.zeros_like(depth)
        nl[rows, k] = sign
        n_local[inside] = nl
        qi = q[inside]
        qi[rows, k] = p[inside][rows, k] - sign * depth[rows, k]
        q[inside] = qi
        delta[inside] = r[inside] + depth[rows, k]
    return delta, np.einsum("kij,kj->ki", rot, n_local), centre + np.einsum("kij,kj->ki", rot, q)


# ------------------------------------------------------------------------------------------ closed forms (Hertz)
HERTZ_TIME_CONSTANT = 2.0 * 0.4 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9)  # t_c v / delta_max = 2.9432


def hertz_impact_np(m_star, r_star, e_star, v):
    """Elastic Hertz impact at relative normal speed v: (peak overlap, peak force, contact time).

    delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5), F_max = 4/3 E* sqrt(R*) delta_max^1.5,
    t_c = 2.9432 delta_max / v  (= 2.868 (m*^2 / (R* E*^2 v))^(1/5); REFERENCE.md rounds to 2.87)."""
    delta_max = (15.0 * m_star * v * v / (16.0 * e_star * math.sqrt(r_star))) ** 0.4
    f_max = 4.0 / 3.0 * e_star * math.sqrt(r_star) * delta_max**1.5
    return delta_max, f_max, HERTZ_TIME_CONSTANT * delta_max / v
