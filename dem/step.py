"""The DEM step: velocity Verlet (kick-drift-kick) for spheres, translation and rotation.  THE step order.

One call of ``Engine.step(state)`` advances t -> t + dt:

  0. (first step of a bound state only) if ``state.forces_valid`` is False, evaluate F(t), T(t) as in 3.
  1. kick + drift:  v += dt/2 F/m,  w += dt/2 T/I  (I = 2/5 m R^2),  x += dt v;  track max |x - x_build|.
  2. neighbours:    if some particle moved more than skin/2 since the last build: deterministic cell sort,
                    reorder the particle arrays in memory, rebuild the Verlet list (``dem.grid``).
  3. forces at t + dt, from x(t + dt) and the half-step velocities (as LAMMPS does):
       3a. READ the bodies' pose and twist (``state.body_*`` as last set by ``Engine.set_bodies``; the caller
           sets them to the body's pose at t + dt and its velocity, before calling ``step``);
       3b. each particle sums its own contacts (gravity, Verlet-list partners in list order, walls in
           ``Container.planes`` order): no atomics, so results do not depend on threads (``compute_forces``).
           Each pair is evaluated once first (the pair list, rebuilt with the Verlet list: force on i,
           torques on i and j; Mindlin laws: from i's tangential history slot, writing i's and j's), and the
           particle adds the pair's results in its list order (-F for the pair's second sphere): bit for bit
           the sums of evaluating every pair from both sides (``Engine.two_sided``, the reference).
           (``Engine.fixed_point_sums``, a candidate design, off by default: each particle's half of its
           pairs in one pass, every pair's force and torques rounded to 64-bit fixed point and added by
           integer atomics, whose sums do not depend on order; then gravity + the sum, and the walls);
       3c. bodies (``body_forces``), each particle-body contact evaluated once: per block of 64 particles
           (memory order) that may touch a body (cull: the block's build-position box widened by skin/2 and
           its largest radius against the body's world-axis box), each particle adds its body contacts in
           body index order to its sums of 3b, and the block sums the reactions per body in particle
           order; then per body the blocks are summed in order -> force on the body and torque about its
           own centre, world frame (``Engine.body_wrenches``; bitwise reproducible), and in the same order
           the force on each of the body's six faces (``Engine.body_face_forces``).
  4. kick:          v += dt/2 F/m,  w += dt/2 T/I.    step += 1, time += dt.
     (Inside one ``step(state, n)`` call, step 4 runs in the same pass as the next step's 1: the two half kicks
     are still applied one after the other, so the bits are those of separate passes and a run split into
     several calls equals the unsplit run.)

A caller integrating rigid bodies consistently with the particles does, per step:
  body kick(dt/2, its last wrench) + drift -> ``set_bodies(pose(t+dt), twist)`` -> ``step(state)`` ->
  ``body_wrenches()`` (the wrench at t + dt) -> body kick(dt/2).  With ``n_steps > 1`` the pose/twist stay
  as set for every sub-step (fine for fixed or slowly prescribed bodies).  Body velocities enter the contact
  damping and friction at the contact point: v_body + w_body x (q - c_body).

Nothing here does I/O.  ``dem.diagnostics.health(engine, state)`` detects blow-ups (non-finite values,
particles out of the box); ``dem.diagnostics`` also has the energies, momenta, overlap statistics and memory.
Kernels take grouped, named arguments (``dem.packs``).
"""


from dataclasses import dataclass

import numpy as np
import taichi as ti

from dem import runtime
from dem.contact import (HISTORY_DIM, box_geometry, hvec, law_row, mat3, pair_force, pair_force_both,
                         pair_geometry, partner_history, rigid_force, vec3)
from dem.grid import GridSpec, NeighbourGrid, gather_particles
from dem.model import HISTORY_LAWS, Model
from dem.packs import (I1, I2, M1, S2, V1, Bodies, Pairs, History, Neighbours, Overlaps, Particles, Previous, World,
                       particles_of, reordered_of, refresh_reordered)
from dem.state import HISTORY_KEYS, State

BODY_BLOCK = 64   # particles per partial sum of the body wrenches (fixed: the reduction order must not vary)

# How a particle's pair contacts are summed (a static kernel argument; ``Engine._sums``).
SUMS_GATHER, SUMS_TWO_SIDED, SUMS_FIXED_POINT = 0, 1, 2
STANDARD_GRAVITY = 9.80665     # [m/s^2]: the fixed-point unit is set by weight, whatever Model.gravity is
FIXED_UNITS_PER_WEIGHT = 2.0 ** 36
FIXED_LIMIT = 2.0 ** 56        # largest |contribution| in units (about 2^20 lightest weights): 128 of them
                               # still sum below 2^63, so an i64 sum cannot wrap
FIXED_NO_FAULT = 2 ** 31 - 1


def fixed_point_scales(lightest_mass: float, largest_radius: float) -> tuple[float, float]:
    """(force scale [1/N], torque scale [1/(N m)]) of the fixed-point contact sums: a force F is held as the
    integer round(F * s_F), a torque T as round(T * s_T).

    s_F = 2^round(log2(2^36 / W)), W = m_min g0 the lightest sphere's weight in standard gravity: one unit is
    about W / 2^36 (1.5 x 10^-11 of a weight; rounding errs by half of that per contact), and the largest
    contribution FIXED_LIMIT is about 2^20 W (10^6 weights: beyond it a run has blown up).
    s_T = 2^round(log2(s_F / R_max)): a contact's torque arm is at most the largest radius, so torques get the
    same range in weights x R_max.  Both are powers of two, so F * s_F and q / s_F are exact scalings: the f64
    value of a particle's sum is exactly its integer sum of rounded contributions times the unit (while that
    is below 2^53 units, about 2^17 W), and Newton's third law holds exactly (each pair adds +q and -q).
    """
    if not (lightest_mass > 0.0 and largest_radius > 0.0):
        raise ValueError("fixed-point scales need a lightest mass > 0 kg and a largest radius > 0 m")
    s_f = 2.0 ** round(np.log2(FIXED_UNITS_PER_WEIGHT / (lightest_mass * STANDARD_GRAVITY)))
    s_t = 2.0 ** round(np.log2(s_f / largest_radius))
    return float(s_f), float(s_t)


@dataclass(frozen=True)
class Capacities:
    """Initial capacities; all grow automatically when exceeded.

    neighbours_per_particle: initial Verlet-list slots per particle.
    skin: Verlet skin [m]; None = ``skin_fraction`` x the largest diameter.
    max_cells: the grid is coarsened until it has at most max(max_cells, 8 N) cells.
    grid_headroom: how far above an open top the grid extends, in container heights.
    serial_below: systems with fewer particles run the step's loops serially (a parallel loop costs ~0.1 ms
        to launch on the CPU backend; the results are bitwise the same either way).
    """

    neighbours_per_particle: int = 16
    skin: float | None = None
    skin_fraction: float = 0.15
    max_cells: int = 2_000_000
    grid_headroom: float = 0.5
    serial_below: int = 256

    def __post_init__(self):
        if int(self.neighbours_per_particle) < 1:
            raise ValueError("Capacities.neighbours_per_particle must be >= 1")
        if self.skin is not None and not (self.skin > 0):
            raise ValueError(f"Capacities.skin must be > 0 m, got {self.skin!r}")
        if not (self.skin_fraction > 0):
            raise ValueError(f"Capacities.skin_fraction must be > 0, got {self.skin_fraction!r}")


# ------------------------------------------------------------------------------------------------- kernels
# Every engine kernel takes grouped, named arguments (``dem.packs``): p (Particles), bodies (Bodies),
# nb (Neighbours), hist (History), world (World); compile-time switches stay plain template arguments.
@ti.func
def kick_drift_one(p: ti.template(), x_build: ti.template(), i, dt, kicks):
    """Step 1 for particle i (``kicks`` = 2: step 4 of the previous step first); returns |x - x_build|^2."""
    h = 0.5 * dt / p.m[i]
    hr = h / (0.4 * p.r[i] * p.r[i])
    fi = p.f[i]
    ti_ = p.t[i]
    vi = p.v[i] + h * fi
    wi = p.w[i] + hr * ti_
    if kicks == 2:
        vi = vi + h * fi
        wi = wi + hr * ti_
    p.v[i] = vi
    p.w[i] = wi
    xi = p.x[i] + dt * vi
    p.x[i] = xi
    d = xi - x_build[i]
    return d.dot(d)


@ti.func
def half_kick_one(p: ti.template(), i, dt):
    """Step 4 for particle i."""
    h = 0.5 * dt / p.m[i]
    hr = h / (0.4 * p.r[i] * p.r[i])
    p.v[i] = p.v[i] + h * p.f[i]
    p.w[i] = p.w[i] + hr * p.t[i]


@ti.kernel
def kick_drift(p: Particles, x_build: V1, dt: ti.f64, kicks: ti.i32, serial: ti.template()) -> ti.f64:
    """Step 1 (``kicks`` = 1), or step 4 of the previous step fused with step 1 (``kicks`` = 2: the two half
    kicks are applied one after the other, so the bits equal those of separate passes).
    Returns max |x - x_build|^2 (an order-free reduction)."""
    largest = 0.0
    ti.loop_config(serialize=serial)
    for i in range(p.n):
        ti.atomic_max(largest, kick_drift_one(p, x_build, i, dt, kicks))
    return largest


@ti.kernel
def half_kick(p: Particles, dt: ti.f64, serial: ti.template()):
    """Step 4 alone (at the end of an ``Engine.step`` call)."""
    ti.loop_config(serialize=serial)
    for i in range(p.n):
        half_kick_one(p, i, dt)


@ti.func
def body_surface(b, x, r, bodies: ti.template()):
    """Contact of particle position x (radius r) with body b: (delta, n, q, surface velocity at q, inside, face),
    inside = 1 when the centre is inside the box, face = the face touched (see ``dem.contact.box_geometry``)."""
    delta = -1.0
    nrm = vec3(0.0, 0.0, 1.0)
    q = vec3(0.0, 0.0, 0.0)
    vs = vec3(0.0, 0.0, 0.0)
    inside = 0
    face = 0
    c = bodies.body_x[b]
    half = bodies.body_half[b]
    d = x - c
    reach = r + half.norm()
    if d.dot(d) < reach * reach:
        delta, nrm, q, inside, face = box_geometry(x, r, c, bodies.body_rot[b], half)
        vs = bodies.body_v[b] + bodies.body_w[b].cross(q - c)
    return delta, nrm, q, vs, inside, face


@ti.kernel
def block_bounds(p: Particles, x_build: V1, bodies: Bodies):
    """After every neighbour-list build: per block of BODY_BLOCK particles (memory order) the bounding box of
    its build positions and its largest radius, for culling the body contacts (``body_forces``)."""
    n_part = p.n
    for blk in range((n_part + BODY_BLOCK - 1) // BODY_BLOCK):
        lo = vec3(1e300, 1e300, 1e300)
        hi = vec3(-1e300, -1e300, -1e300)
        r_max = 0.0
        for i in range(blk * BODY_BLOCK, ti.min((blk + 1) * BODY_BLOCK, n_part)):
            lo = ti.min(lo, x_build[i])
            hi = ti.max(hi, x_build[i])
            r_max = ti.max(r_max, p.r[i])
        bodies.block_lo[blk] = lo
        bodies.block_hi[blk] = hi
        bodies.block_r[blk] = r_max


@ti.func
def body_block(p: ti.template(), bodies: ti.template(), world: ti.template(), hist: ti.template(),
               inside_events: ti.template(), blk, history: ti.template()):
    """``body_forces`` for one block of BODY_BLOCK particles: cull, contacts, the block's partial sums."""
    lo = bodies.block_lo[blk]
    hi = bodies.block_hi[blk]
    reach = (bodies.body_margin + bodies.block_r[blk]) * (1.0 + 1e-9)
    begin = blk * BODY_BLOCK
    end = ti.min((blk + 1) * BODY_BLOCK, p.n)
    any_near = 0
    for b in range(bodies.n_bodies):
        c = bodies.body_x[b]
        ext = ti.abs(bodies.body_rot[b]) @ bodies.body_half[b]      # half extents of the world-axis box
        near = 1
        for k in ti.static(range(3)):
            if lo[k] - reach > c[k] + ext[k] or hi[k] + reach < c[k] - ext[k]:
                near = 0
        bodies.body_near[b, blk] = near
        bodies.body_pf[b, blk] = vec3(0.0, 0.0, 0.0)
        bodies.body_pt[b, blk] = vec3(0.0, 0.0, 0.0)
        for k in ti.static(range(6)):
            bodies.body_face_pf[b, blk, k] = vec3(0.0, 0.0, 0.0)
        if near != 0:
            any_near = 1
            if ti.static(history):
                bodies.body_touch[b, blk] = 1
        elif ti.static(history):
            if bodies.body_touch[b, blk] != 0:
                for i in range(begin, end):
                    hist.body_hist[i, b] = hvec(0.0, 0.0, 0.0, 0.0)
                bodies.body_touch[b, blk] = 0
    if any_near != 0:
        for i in range(begin, end):
            xi = p.x[i]
            vi = p.v[i]
            wi = p.w[i]
            ri = p.r[i]
            mi = p.m[i]
            fi = p.f[i]
            ti_ = p.t[i]
            for b in range(bodies.n_bodies):
                if bodies.body_near[b, blk] != 0:
                    delta, nrm, q, vs, inside, face = body_surface(b, xi, ri, bodies)
                    if delta > 0.0:
                        if inside != 0:
                            ti.atomic_add(inside_events[0], ti.cast(1, ti.i64))
                        h_old = hvec(0.0, 0.0, 0.0, 0.0)
                        if ti.static(history):
                            h_old = hist.body_hist[i, b]
                        fp, tp, hn = rigid_force(xi, vi, wi, ri, mi, q, nrm, delta, vs, world.params, 2 + b,
                                                 h_old, world.dt)
                        if ti.static(history):
                            hist.body_hist[i, b] = hn
                        fi += fp
                        ti_ += tp
                        bodies.body_pf[b, blk] = bodies.body_pf[b, blk] - fp
                        bodies.body_pt[b, blk] = bodies.body_pt[b, blk] + (q - bodies.body_x[b]).cross(-fp)
                        bodies.body_face_pf[b, blk, face] = bodies.body_face_pf[b, blk, face] - fp
                    elif ti.static(history):
                        hist.body_hist[i, b] = hvec(0.0, 0.0, 0.0, 0.0)
            p.f[i] = fi
            p.t[i] = ti_


@ti.func
def body_reduce(bodies: ti.template(), b, n_blocks):
    """``body_forces``' fixed-order sum of body b's block partial sums (wrench and faces)."""
    fs = vec3(0.0, 0.0, 0.0)
    ts = vec3(0.0, 0.0, 0.0)
    faces = ti.Matrix.zero(ti.f64, 6, 3)
    for blk in range(n_blocks):
        fs += bodies.body_pf[b, blk]
        ts += bodies.body_pt[b, blk]
        for k in ti.static(range(6)):
            part = bodies.body_face_pf[b, blk, k]
            for c in ti.static(range(3)):
                faces[k, c] += part[c]
    bodies.body_f[b] = fs
    bodies.body_t[b] = ts
    for c in ti.static(range(3)):
        bodies.body_out[b, c] = fs[c]
        bodies.body_out[b, 3 + c] = ts[c]
    for k in ti.static(range(6)):
        bodies.body_face[b, k] = vec3(faces[k, 0], faces[k, 1], faces[k, 2])
        for c in ti.static(range(3)):
            bodies.body_out[b, 6 + 3 * k + c] = faces[k, c]


@ti.kernel
def unpack_bodies(packed: S2, body_x: V1, body_rot: M1, body_v: V1, body_w: V1, n_bodies: ti.i32):
    """``Engine.set_bodies``: the caller's rows (position 3, rotation 9 row-major, velocity 3, angular velocity 3),
    a NumPy array read in place (one launch per step, no upload of its own), unpacked into the state's body
    arrays (plain arguments: a cheaper launch)."""
    ti.loop_config(serialize=True)
    for b in range(n_bodies):
        body_x[b] = vec3(packed[b, 0], packed[b, 1], packed[b, 2])
        body_rot[b] = mat3(packed[b, 3], packed[b, 4], packed[b, 5], packed[b, 6], packed[b, 7], packed[b, 8],
                           packed[b, 9], packed[b, 10], packed[b, 11])
        body_v[b] = vec3(packed[b, 12], packed[b, 13], packed[b, 14])
        body_w[b] = vec3(packed[b, 15], packed[b, 16], packed[b, 17])


@ti.kernel
def body_forces(p: Particles, bodies: Bodies, world: World, hist: History,
                inside_events: ti.types.ndarray(dtype=ti.i64, ndim=1), history: ti.template(),
                serial: ti.template()):
    """Step 3b and the body part of 3c, each particle-body contact evaluated once.  Runs after
    ``compute_forces``: it adds the body contacts (bodies in index order) to the particle's force and torque,
    so the particle sums are those of one pass over gravity, partners, walls and bodies.

    Cull: a block of BODY_BLOCK particles (memory order) is skipped for body b when the box of its build
    positions, widened by skin/2 (no particle has moved further since the build) plus its largest radius,
    misses the world-axis box around b; such a block cannot touch b.  Tangential histories of a skipped block
    that may hold a contact (``body_touch``) are zeroed, as for any particle not in contact.

    Wrench: per body, each block sums its particles' reactions in particle order, then the blocks are summed
    in order -> force and torque about the body's centre, world frame; bitwise reproducible.  Also the force
    on each of the body's six faces (``dem.contact.BOX_FACES`` order: -x, +x, -y, +y, -z, +z in the body
    frame), world frame: every contact is given to one face by ``dem.contact.box_face`` (the face whose outward
    normal is closest to the contact normal; ties to the lowest index) and summed in the same fixed order.
    The faces add up to the body force to rounding (bit for bit when each block's contacts touch one face).
    Adds to ``inside_events[0]`` the number of (particle, body) contacts whose sphere centre is inside the
    box (an integer atomic: the same total for any schedule)."""
    n_blocks = (p.n + BODY_BLOCK - 1) // BODY_BLOCK
    ti.loop_config(serialize=serial)
    for blk in range(n_blocks):
        body_block(p, bodies, world, hist, inside_events, blk, history)
    ti.loop_config(serialize=True)
    for b in range(bodies.n_bodies):
        body_reduce(bodies, b, n_blocks)


@ti.func
def pair_one(p: ti.template(), pairs: ti.template(), world: ti.template(), hist: ti.template(), slots: ti.template(),
             k, history: ti.template()):
    """Pair k of the pair list, evaluated once for both spheres: force on i, torques on i and j.  With a Mindlin
    law the pair reads i's history slot (``slots[k, 0]``: i's list entry of j) and writes it back, and writes
    j's slot (``slots[k, 1]``) as ``dem.contact.partner_history`` of it."""
    i = pairs.pr_i[k]
    j = pairs.pr_j[k]
    h_old = hvec(0.0, 0.0, 0.0, 0.0)
    if ti.static(history):
        h_old = hist.pair_hist[i, slots[k, 0]]
    fp, tp, tq, delta, hn = pair_force_both(p.x[i], p.v[i], p.w[i], p.r[i], p.m[i], p.x[j], p.v[j], p.w[j], p.r[j],
                                            p.m[j], world.params, 0, h_old, world.dt)
    pairs.pr_f[k] = fp
    pairs.pr_ti[k] = tp
    pairs.pr_tj[k] = tq
    if ti.static(history):
        hist.pair_hist[i, slots[k, 0]] = hn
        hist.pair_hist[j, slots[k, 1]] = partner_history(hn)


@ti.func
def to_fixed(a, scale, fault: ti.template(), pid):
    """round(a * scale) per component as i64, saturating at +-FIXED_LIMIT; a component beyond it, or not
    finite, records ``pid`` in ``fault[0]`` (atomic min: the lowest such id), which ``dem.diagnostics.health``
    reports."""
    out = ti.Vector([0, 0, 0], ti.i64)
    for c in ti.static(range(3)):
        b = a[c] * scale
        if ti.abs(b) <= FIXED_LIMIT:                  # False for NaN
            out[c] = ti.cast(ti.round(b), ti.i64)
        else:
            out[c] = ti.cast(ti.select(b > 0.0, FIXED_LIMIT, -FIXED_LIMIT), ti.i64)
            ti.atomic_min(fault[0], pid)
    return out


@ti.func
def pairs_fixed_point(p: ti.template(), pairs: ti.template(), world: ti.template(), hist: ti.template(),
                      slots: ti.template(), i, history: ti.template()):
    """``Engine.fixed_point_sums``: particle i's pairs (k in [pr_start[i], pr_start[i + 1]), j > i), each
    evaluated once as in ``pair_one``; i's share summed locally in fixed point and added once, j's (-q(F),
    q(T_j)) by i64 atomics.  Integer sums: the same bits in any order, on any number of threads."""
    k_end = pairs.pr_total[0]
    if i + 1 < p.n:
        k_end = pairs.pr_start[i + 1]
    xi = p.x[i]
    vi = p.v[i]
    wi = p.w[i]
    ri = p.r[i]
    mi = p.m[i]
    fq = ti.Vector([0, 0, 0], ti.i64)
    tq = ti.Vector([0, 0, 0], ti.i64)
    for k in range(pairs.pr_start[i], k_end):
        j = pairs.pr_j[k]
        h_old = hvec(0.0, 0.0, 0.0, 0.0)
        if ti.static(history):
            h_old = hist.pair_hist[i, slots[k, 0]]
        fp, tp, tpj, delta, hn = pair_force_both(xi, vi, wi, ri, mi, p.x[j], p.v[j], p.w[j], p.r[j], p.m[j],
                                                 world.params, 0, h_old, world.dt)
        if ti.static(history):
            hist.pair_hist[i, slots[k, 0]] = hn
            hist.pair_hist[j, slots[k, 1]] = partner_history(hn)
        if delta > 0.0:
            low = ti.min(p.pid[i], p.pid[j])
            qf = to_fixed(fp, pairs.fx_fscale, pairs.fx_fault, low)
            fq += qf
            tq += to_fixed(tp, pairs.fx_tscale, pairs.fx_fault, low)
            ti.atomic_sub(pairs.fx_f[j], qf)
            ti.atomic_add(pairs.fx_t[j], to_fixed(tpj, pairs.fx_tscale, pairs.fx_fault, low))
    ti.atomic_add(pairs.fx_f[i], fq)
    ti.atomic_add(pairs.fx_t[i], tq)


@ti.func
def particle_forces(p: ti.template(), nb: ti.template(), world: ti.template(), hist: ti.template(),
                    pairs: ti.template(), i, history: ti.template(), sums: ti.template()):
    """``compute_forces`` for particle i: gravity, its Verlet-list partners in list order, the walls.
    The partner forces come from the pair pass (``pair_one``): -F for the pair's second sphere, the same bits
    its own evaluation would give, added in the same list order.  ``sums`` SUMS_TWO_SIDED: the reference
    evaluation instead (``Engine.two_sided``): i evaluates each partner itself, with its own history slot;
    SUMS_FIXED_POINT: gravity + the fixed-point sum of ``pairs_fixed_point`` (which is then zeroed for the
    next evaluation)."""
    xi = p.x[i]
    vi = p.v[i]
    wi = p.w[i]
    ri = p.r[i]
    mi = p.m[i]
    fi = mi * world.gravity
    ti_ = vec3(0.0, 0.0, 0.0)
    if ti.static(sums == SUMS_FIXED_POINT):
        fi += ti.cast(pairs.fx_f[i], ti.f64) * (1.0 / pairs.fx_fscale)
        ti_ += ti.cast(pairs.fx_t[i], ti.f64) * (1.0 / pairs.fx_tscale)
        pairs.fx_f[i] = ti.Vector([0, 0, 0], ti.i64)
        pairs.fx_t[i] = ti.Vector([0, 0, 0], ti.i64)
    else:
        for s in range(nb.nbr_count[i]):
            if ti.static(sums == SUMS_TWO_SIDED):
                j = nb.nbr[i, s]
                h_old = hvec(0.0, 0.0, 0.0, 0.0)
                if ti.static(history):
                    h_old = hist.pair_hist[i, s]
                fp, tp, delta, hn = pair_force(xi, vi, wi, ri, mi, p.x[j], p.v[j], p.w[j], p.r[j], p.m[j],
                                               world.params, 0, h_old, world.dt)
                if ti.static(history):
                    hist.pair_hist[i, s] = hn
                fi += fp
                ti_ += tp
            else:
                e = pairs.entry_pair[i, s]
                if e >= 0:
                    fi += pairs.pr_f[e]
                    ti_ += pairs.pr_ti[e]
                else:
                    fi += -pairs.pr_f[-e - 1]
                    ti_ += pairs.pr_tj[-e - 1]
    for k in ti.static(range(6)):
        # Axis-aligned walls in Container.planes() order: x-low, x-high, y-low, y-high, floor, lid.
        if k < world.n_planes:
            nrm = vec3(0.0, 0.0, 0.0)
            nrm[k // 2] = 1.0 if k % 2 == 0 else -1.0
            gap = 0.0
            if ti.static(k % 2 == 0):
                gap = xi[k // 2] - world.wall_lo[k // 2]
            else:
                gap = world.wall_hi[k // 2] - xi[k // 2]
            delta = ri - gap
            if delta > 0.0:
                q = xi - gap * nrm
                h_old = hvec(0.0, 0.0, 0.0, 0.0)
                if ti.static(history):
                    h_old = hist.wall_hist[i, k]
                fp, tp, hn = rigid_force(xi, vi, wi, ri, mi, q, nrm, delta, vec3(0.0, 0.0, 0.0),
                                         world.params, 1, h_old, world.dt)
                if ti.static(history):
                    hist.wall_hist[i, k] = hn
                fi += fp
                ti_ += tp
            elif ti.static(history):
                hist.wall_hist[i, k] = hvec(0.0, 0.0, 0.0, 0.0)
    p.f[i] = fi
    p.t[i] = ti_


@ti.kernel
def build_pairs(n: ti.i32, nb: Neighbours, pairs: Pairs, slots: I2, history: ti.template(),
                entries: ti.template()) -> ti.i32:
    """After every list build: the pair list, each pair (i, j > i) once, numbered in i's list order, and with
    ``entries`` each list entry's pair (``dem.packs.Pairs``: the gather's map; the fixed-point sums do not use
    it); with ``history`` also each pair's two list entries (``slots`` (pairs, 2): i's entry of j, j's entry
    of i), where the two history slots of the pair live.  Returns the number of pairs (entries beyond the pair
    arrays' size are not written: the caller grows them and calls again)."""
    for i in range(n):
        c = 0
        for s in range(nb.nbr_count[i]):
            if nb.nbr[i, s] > i:
                c += 1
        pairs.pr_start[i] = c
    total = 0
    ti.loop_config(serialize=True)
    for i in range(n):
        c = pairs.pr_start[i]
        pairs.pr_start[i] = total
        total += c
    pairs.pr_total[0] = total
    size = pairs.pr_i.shape[0]
    for i in range(n):
        k = pairs.pr_start[i]
        for s in range(nb.nbr_count[i]):
            j = nb.nbr[i, s]
            if j > i:
                if k < size:
                    pairs.pr_i[k] = i
                    pairs.pr_j[k] = j
                    if ti.static(history):
                        slots[k, 0] = s
                if ti.static(entries):
                    pairs.entry_pair[i, s] = k
                k += 1
            elif ti.static(entries or history):
                e = pairs.pr_start[j]
                found = -1
                for s2 in range(nb.nbr_count[j]):
                    jj = nb.nbr[j, s2]
                    if found < 0:
                        if jj == i:
                            found = e
                        elif jj > j:
                            e += 1
                if ti.static(entries):
                    pairs.entry_pair[i, s] = -found - 1
                if ti.static(history):
                    if found >= 0 and found < size:
                        slots[found, 1] = s
    return total


@ti.kernel
def compute_forces(p: Particles, nb: Neighbours, world: World, hist: History, pairs: Pairs, slots: I2,
                   history: ti.template(), sums: ti.template(), serial: ti.template()):
    """Step 3b (``body_forces`` adds the bodies next): the pair pass first (each pair once), then each particle
    sums its own contacts in list order (``sums``: see ``particle_forces``; SUMS_TWO_SIDED has no pair pass)."""
    if ti.static(sums == SUMS_GATHER):
        ti.loop_config(serialize=serial)
        for k in range(pairs.pr_total[0]):
            pair_one(p, pairs, world, hist, slots, k, history)
    if ti.static(sums == SUMS_FIXED_POINT):
        ti.loop_config(serialize=serial)
        for i in range(p.n):
            pairs_fixed_point(p, pairs, world, hist, slots, i, history)
    ti.loop_config(serialize=serial)
    for i in range(p.n):
        particle_forces(p, nb, world, hist, pairs, i, history, sums)


@ti.kernel
def advance(p: Particles, x_build: V1, nb: Neighbours, bodies: Bodies, world: World, hist: History, pairs: Pairs,
            slots: I2, inside_events: ti.types.ndarray(dtype=ti.i64, ndim=1), dt: ti.f64, kicks: ti.i32,
            limit: ti.f64, history: ti.template(), sums: ti.template(), with_bodies: ti.template(),
            final_kick: ti.template(), serial: ti.template()) -> ti.i32:
    """One whole step in one launch (the per-launch cost is ~0.05-0.1 ms on the CPU backend): step 1
    (``kick_drift``); then, if no particle moved more than sqrt(limit) = skin/2 since the build, steps 3b
    (``compute_forces``), 3c (``body_forces``, ``with_bodies``) and, with ``final_kick``, step 4
    (``half_kick``).  The same functions in the same order as the separate kernels: the same bits.
    Returns 1 when the forces were evaluated, 0 when the list must be rebuilt first (the caller then rebuilds
    and runs ``compute_forces``, ``body_forces`` and ``half_kick`` itself; the drift is done)."""
    largest = 0.0
    ti.loop_config(serialize=serial)
    for i in range(p.n):
        ti.atomic_max(largest, kick_drift_one(p, x_build, i, dt, kicks))
    count = 0
    if largest <= limit:                  # also False for a non-finite displacement: the caller rebuilds
        count = p.n
    if ti.static(sums == SUMS_GATHER):
        n_pairs = 0
        if count > 0:
            n_pairs = pairs.pr_total[0]
        ti.loop_config(serialize=serial)
        for k in range(n_pairs):
            pair_one(p, pairs, world, hist, slots, k, history)
    if ti.static(sums == SUMS_FIXED_POINT):
        ti.loop_config(serialize=serial)
        for i in range(count):
            pairs_fixed_point(p, pairs, world, hist, slots, i, history)
    ti.loop_config(serialize=serial)
    for i in range(count):
        particle_forces(p, nb, world, hist, pairs, i, history, sums)
    if ti.static(with_bodies):
        n_blocks = (count + BODY_BLOCK - 1) // BODY_BLOCK
        ti.loop_config(serialize=serial)
        for blk in range(n_blocks):
            body_block(p, bodies, world, hist, inside_events, blk, history)
        n_reduce = 0
        if count > 0:
            n_reduce = bodies.n_bodies
        ti.loop_config(serialize=True)
        for b in range(n_reduce):
            body_reduce(bodies, b, n_blocks)
    if ti.static(final_kick):
        ti.loop_config(serialize=serial)
        for i in range(count):
            half_kick_one(p, i, dt)
    done = 0
    if count > 0:
        done = 1
    return done


@ti.kernel
def overlap_per_particle(p: Particles, nb: Neighbours, bodies: Bodies, world: World, out: Overlaps):
    """Per particle: sum, max and number of positive overlaps with other particles (pairs j > i counted once)
    and walls; the same for its body contacts; and the number of bodies its centre is inside."""
    for i in range(p.n):
        xi = p.x[i]
        ri = p.r[i]
        s, mx, c = 0.0, 0.0, 0
        for k in range(nb.nbr_count[i]):
            j = nb.nbr[i, k]
            if j > i:
                delta, nn, a = pair_geometry(xi, p.x[j], ri, p.r[j])
                if delta > 0.0:
                    s += delta
                    mx = ti.max(mx, delta)
                    c += 1
        for k in ti.static(range(6)):
            if k < world.n_planes:
                gap = 0.0
                if ti.static(k % 2 == 0):
                    gap = xi[k // 2] - world.wall_lo[k // 2]
                else:
                    gap = world.wall_hi[k // 2] - xi[k // 2]
                delta = ri - gap
                if delta > 0.0:
                    s += delta
                    mx = ti.max(mx, delta)
                    c += 1
        bs, bmx, bc, ins = 0.0, 0.0, 0, 0
        for b in range(bodies.n_bodies):
            delta, nrm, q, vs, inside, face = body_surface(b, xi, ri, bodies)
            if delta > 0.0:
                bs += delta
                bmx = ti.max(bmx, delta)
                bc += 1
                ins += inside
        out.ov_sum[i] = s
        out.ov_max[i] = mx
        out.ov_count[i] = c
        out.body_ov_sum[i] = bs
        out.body_ov_max[i] = bmx
        out.body_ov_count[i] = bc
        out.inside_count[i] = ins


@ti.kernel
def remap_history(order: I1, n: ti.i32, pid: I1, prev: Previous, nb: Neighbours, hist: History):
    """Carry Mindlin history across a rebuild: particle k (new order) came from old index order[k]; each new
    list entry takes the history of the old entry with the same partner identity (particle_id)."""
    for k in range(n):
        s_old = order[k]
        for p in range(hist.wall_hist.shape[1]):
            hist.wall_hist[k, p] = prev.old_wall[s_old, p]
        for b in range(hist.body_hist.shape[1]):
            hist.body_hist[k, b] = prev.old_body[s_old, b]
        count = nb.nbr_count[k]
        for e in range(hist.pair_hist.shape[1]):       # slots past the count zeroed: the arrays are reused
            value = hvec(0.0, 0.0, 0.0, 0.0)
            if e < count:
                partner = pid[nb.nbr[k, e]]
                for e_old in range(prev.old_nbr_count[s_old]):
                    if prev.old_pid[prev.old_nbr[s_old, e_old]] == partner:
                        value = prev.old_pair[s_old, e_old]
            hist.pair_hist[k, e] = value


def _history_ndarray(shape):
    return ti.Vector.ndarray(HISTORY_DIM, ti.f64, shape=shape)


def _scratch_arrays(n) -> dict:
    """The reorder buffers, by State attribute name."""
    out = {name: ti.Vector.ndarray(3, ti.f64, shape=max(n, 1))
           for name in ("position", "velocity", "angular_velocity", "force", "torque")}
    out["radius"] = ti.ndarray(ti.f64, shape=max(n, 1))
    out["mass"] = ti.ndarray(ti.f64, shape=max(n, 1))
    out["particle_id"] = ti.ndarray(ti.i32, shape=max(n, 1))
    return out


# ------------------------------------------------------------------------------------------------- engine
class Engine:
    """The DEM engine for one Model.  ``step(state)`` follows the order in this module's docstring.

    Diagnostics (kinetic energy, momentum, health, overlap statistics, memory) are functions of an engine and
    a state in ``dem.diagnostics``; this class only steps.

    ``two_sided`` (set before the first step; tests and benchmarks only): the reference evaluation of the
    particle-particle contacts, every contact evaluated by each of its two spheres with its own history slot
    (the engine before pair-once).  The pair pass gives the very same bits for every particle and body
    result; a Mindlin history slot of a pair's second sphere may differ in the sign of a zero component
    (``dem.contact.partner_history``).

    ``fixed_point_sums`` (set before the first step; a candidate design, off by default, not in any run digest
    yet): the particle-particle contacts summed as 64-bit fixed-point integers (``pairs_fixed_point``, scales
    :func:`fixed_point_scales`), deterministic by construction on any thread count or device, without the
    gather's per-pair force arrays and entry map.  Other bits than the gather: each contact's force and torque
    is rounded to about 10^-11 of the lightest weight (and weight x largest radius).  A contribution out of
    range or not finite is reported by ``dem.diagnostics.health``."""

    two_sided = False
    fixed_point_sums = False

    def __init__(self, model: Model, capacities: Capacities | None = None):
        runtime.require()
        if not isinstance(model, Model):
            raise ValueError("model must be a dem.model.Model")
        self.model = model
        self.capacities = capacities or Capacities()
        self.uses_history = any(law.tangential in HISTORY_LAWS for law in
                                [model.particle_particle, model.particle_wall] +
                                (list(model.particle_body) if isinstance(model.particle_body, tuple)
                                 else [model.particle_body]))
        self._planes_np = model.container.planes()
        self._bound = None
        self.dt = None
        self.rebuilds = 0
        self._spares = {}  # a Mindlin rebuild's old list and history arrays, reused by the next one (_spare)
        # Contacts of a sphere whose centre is inside a body's box, summed over every force evaluation since
        # this engine was made (``dem.diagnostics.overlap_stats``: inside_box_events).
        self._inside_events = ti.ndarray(ti.i64, shape=1)
        self._inside_events.fill(0)

    # ------------------------------------------------------------------------------------------ binding
    def check_state(self, state: State) -> float:
        """Validate a state against the model (before any long work); returns the time step to use."""
        if not isinstance(state, State):
            raise ValueError("state must be a dem.state.State")
        d = state.to_numpy()
        radius, mass, pos = d["radius"], d["mass"], d["position"]
        if np.any(~(radius > 0)):
            raise ValueError("particle radius must be > 0 m")
        if np.any(~(mass > 0)):
            raise ValueError("particle mass must be > 0 kg")
        c = self.model.container
        lo, hi = np.array(c.lower), np.array(c.upper)
        top = hi[2] + (c.height if c.open_top else 0.0)
        outside = np.any(pos[:, :2] < lo[:2], axis=1) | np.any(pos[:, :2] > hi[:2], axis=1) | \
            (pos[:, 2] < lo[2]) | (pos[:, 2] > top)
        if np.any(outside):
            i = int(np.argmax(outside))
            raise ValueError(f"particle {int(d['particle_id'][i])} at {pos[i].tolist()} m is outside the container "
                             f"(x, y in [{lo[:2].tolist()}, {hi[:2].tolist()}], z in [{lo[2]}, {top}])")
        if state.n_bodies:
            self.model.body_law(state.n_bodies - 1)   # raises when a per-body law is missing
        return self.model.resolve_dt(float(radius.min()), float(mass.min()), max(state.n_bodies, 1))

    @property
    def _sums(self) -> int:
        """The static kernel argument for how pair contacts are summed (SUMS_*)."""
        if self.two_sided and self.fixed_point_sums:
            raise ValueError("Engine.two_sided and Engine.fixed_point_sums exclude each other")
        return SUMS_TWO_SIDED if self.two_sided else SUMS_FIXED_POINT if self.fixed_point_sums else SUMS_GATHER

    def fixed_point_fault(self) -> int | None:
        """With ``fixed_point_sums``: the lowest particle id of a contact contribution that was out of the
        fixed-point range or not finite since the engine was made (None: none; always None otherwise)."""
        if self._bound is None or not self.fixed_point_sums:
            return None
        low = int(self._pair_arrays["fx_fault"].to_numpy()[0])
        return None if low == FIXED_NO_FAULT else low

    def _bind(self, state: State) -> None:
        self.dt = self.check_state(state)
        self._sums                                 # refuses two exclusive modes before any work
        self._serial = state.n_particles < self.capacities.serial_below
        n, b = state.n_particles, state.n_bodies
        d = state.to_numpy()
        self._fixed_scales = fixed_point_scales(float(d["mass"].min()), float(d["radius"].max()))
        rows = [law_row(law, self.model.material, against) for law, against in self.model.laws(b)]
        table = np.array(rows)
        self._params = ti.ndarray(ti.f64, shape=table.shape)
        self._params.from_numpy(table)
        self._world = World(params=self._params, wall_lo=ti.Vector(list(self.model.container.lower), dt=ti.f64),
                            wall_hi=ti.Vector(list(self.model.container.upper), dt=ti.f64),
                            n_planes=int(self._planes_np.shape[0]),
                            gravity=ti.Vector(list(self.model.gravity), dt=ti.f64), dt=float(self.dt))
        r_max = float(d["radius"].max())
        cap = self.capacities
        self.skin = float(cap.skin) if cap.skin is not None else cap.skin_fraction * 2.0 * r_max
        c = self.model.container
        upper = np.array(c.upper, dtype=float)
        if c.open_top:
            upper[2] += cap.grid_headroom * c.height
        spec = GridSpec.covering(c.lower, upper, 2.0 * r_max + self.skin, max(cap.max_cells, 8 * n))
        self.grid = NeighbourGrid(spec, n, self.skin, cap.neighbours_per_particle)
        self._scratch = _scratch_arrays(n)
        n_blocks = max((n + BODY_BLOCK - 1) // BODY_BLOCK, 1)
        self._body_pf = ti.Vector.ndarray(3, ti.f64, shape=(max(b, 1), n_blocks))
        self._body_pt = ti.Vector.ndarray(3, ti.f64, shape=(max(b, 1), n_blocks))
        self._body_face = ti.Vector.ndarray(3, ti.f64, shape=(max(b, 1), 6))
        self._body_face.fill(0)
        self._body_face_pf = ti.Vector.ndarray(3, ti.f64, shape=(max(b, 1), n_blocks, 6))
        self._block_lo = ti.Vector.ndarray(3, ti.f64, shape=n_blocks)
        self._block_hi = ti.Vector.ndarray(3, ti.f64, shape=n_blocks)
        self._block_r = ti.ndarray(ti.f64, shape=n_blocks)
        self._body_near = ti.ndarray(ti.i32, shape=(max(b, 1), n_blocks))
        self._body_touch = ti.ndarray(ti.i32, shape=(max(b, 1), n_blocks))
        # A device array downloaded once per evaluation. (A NumPy array as the pack's member, which the kernels
        # would write in place, saves that download's launch, 0.3-0.5 ms, but made every step's launch of the
        # pack about 0.9 ms dearer on the CPU: ci_small swim, 2026-12-20.)
        self._body_out = ti.ndarray(ti.f64, shape=(max(b, 1), 24))
        self._body_out.fill(0)
        self._body_out_host = None
        half = np.ones((max(b, 1), 3))
        half[:b] = state.body_half_extents
        self._half = ti.Vector.ndarray(3, ti.f64, shape=max(b, 1))
        self._half.from_numpy(half)
        self._bodies = Bodies(body_x=state.body_position, body_rot=state.body_rotation, body_half=self._half,
                              body_v=state.body_velocity, body_w=state.body_angular_velocity,
                              body_f=state.body_force, body_t=state.body_torque, body_pf=self._body_pf,
                              body_pt=self._body_pt, body_face=self._body_face, body_face_pf=self._body_face_pf,
                              block_lo=self._block_lo, block_hi=self._block_hi, block_r=self._block_r,
                              body_near=self._body_near, body_touch=self._body_touch, body_out=self._body_out,
                              body_margin=0.5 * self.skin,
                              n_bodies=b)
        self._pk = particles_of(state)
        self._pk_to = reordered_of(self._scratch)
        self._ensure_history(state)
        self._bound = (state.uid, state.version)
        if state.build_valid and self.grid.cells_in_order(state.position_at_build):
            # Restart path: the memory order is that of the last build; rebuild the very same list.
            self.grid.build(state.position_at_build, state.radius, state.position_at_build)
            self._restore_history(state)
            self._refresh_packs(state)
            self._after_build(state)
        else:
            self.grid.neighbour_count.fill(0)     # no previous list: no history to carry over
            self._rebuild(state)
        self._refresh_packs(state)
        if not state.forces_valid:
            self._forces(state)
            state.forces_valid = True
        elif b > 0:   # a restart: the wrench restored with the state (its face forces are not kept: zero)
            self._body_out_host = np.concatenate([state.body_force.to_numpy()[:b], state.body_torque.to_numpy()[:b],
                                                  np.zeros((b, 18))], axis=1)

    def _refresh_packs(self, state: State) -> None:
        """Point the neighbour and history packs at the current arrays (they are replaced on rebuilds)."""
        g = self.grid
        pk = self._pk
        pk.x, pk.v, pk.w, pk.f, pk.t = state.position, state.velocity, state.angular_velocity, state.force, \
            state.torque
        pk.r, pk.m, pk.pid = state.radius, state.mass, state.particle_id
        if not hasattr(self, "_nb"):
            self._nb = Neighbours(nbr=g.neighbours, nbr_count=g.neighbour_count)
        self._nb.nbr, self._nb.nbr_count = g.neighbours, g.neighbour_count
        if self.uses_history:
            h = state.history
            if not hasattr(self, "_hist"):
                self._hist = History(pair_hist=h["pair_history"], wall_hist=h["wall_history"],
                                     body_hist=h["body_history"])
            self._hist.pair_hist, self._hist.wall_hist, self._hist.body_hist = \
                h["pair_history"], h["wall_history"], h["body_history"]
        elif not hasattr(self, "_hist"):
            dummy = _history_ndarray((1, 1))
            self._hist = History(pair_hist=dummy, wall_hist=dummy, body_hist=dummy)

    def _build_pairs(self, state: State) -> None:
        """The pair list of the current Verlet list (and, with a Mindlin law, each pair's two history slots);
        its arrays grow (1.25 x) when the pairs do not fit."""
        n = max(state.n_particles, 1)
        g = self.grid
        if getattr(self, "_pair_arrays", None) is None or self._pair_shape != (n, g.capacity):
            size = self._pair_arrays["pr_i"].shape[0] if getattr(self, "_pair_arrays", None) else max(n * 3, 16)
            self._pair_arrays = self._pair_storage(n, g.capacity, size)
            self._pair_slots = self._slot_storage(size)
        entries = self._sums == SUMS_GATHER
        self._pair_arrays["fx_fscale"], self._pair_arrays["fx_tscale"] = self._fixed_scales   # this state's
        while True:
            a = self._pair_arrays
            if not hasattr(self, "_pairs"):
                self._pairs = Pairs(**a)
            for key, nd in a.items():
                setattr(self._pairs, key, nd)
            total = build_pairs(state.n_particles, self._nb, self._pairs, self._pair_slots, self.uses_history,
                                entries)
            if total <= a["pr_i"].shape[0]:
                break
            self._pair_arrays = self._pair_storage(n, g.capacity, int(total * 1.25) + 16)
            self._pair_slots = self._slot_storage(int(total * 1.25) + 16)

    def _pair_storage(self, n: int, capacity: int, size: int) -> dict:
        """The pair arrays (``dem.packs.Pairs``) of ``size`` pairs; those the summing mode does not use hold one
        element (the gather's per-pair results and entry map with fixed-point sums, and the reverse)."""
        self._pair_shape = (n, capacity)
        fixed = self._sums == SUMS_FIXED_POINT
        gathered = 1 if fixed else size
        vec = lambda: ti.Vector.ndarray(3, ti.f64, shape=gathered)  # noqa: E731
        sums = lambda: ti.Vector.ndarray(3, ti.i64, shape=n if fixed else 1)  # noqa: E731
        total = ti.ndarray(ti.i32, shape=1)
        total.fill(0)
        fault = ti.ndarray(ti.i32, shape=1)
        fault.fill(FIXED_NO_FAULT)
        out = {"pr_i": ti.ndarray(ti.i32, shape=size), "pr_j": ti.ndarray(ti.i32, shape=size), "pr_f": vec(),
               "pr_ti": vec(), "pr_tj": vec(),
               "entry_pair": ti.ndarray(ti.i32, shape=(1, 1) if fixed else (n, capacity)),
               "pr_start": ti.ndarray(ti.i32, shape=n), "pr_total": total, "fx_f": sums(), "fx_t": sums(),
               "fx_fault": fault, "fx_fscale": self._fixed_scales[0], "fx_tscale": self._fixed_scales[1]}
        out["fx_f"].fill(0)
        out["fx_t"].fill(0)
        if getattr(self, "_pair_arrays", None) is not None:      # a fault survives the arrays' growth
            out["fx_fault"].copy_from(self._pair_arrays["fx_fault"])
        return out

    def _slot_storage(self, size: int):
        """Each pair's two list entries (i's of j, j's of i), for the Mindlin laws' history slots (else a stub)."""
        return ti.ndarray(ti.i32, shape=(size if self.uses_history else 1, 2))

    def _ensure_history(self, state: State) -> None:
        """Mindlin laws only: fresh (zero) history arrays; keep what the state carried to restore after the build."""
        if not self.uses_history:
            return
        n, b = max(state.n_particles, 1), max(state.n_bodies, 1)
        saved = getattr(state, "_history_numpy", None)
        if state.history is not None:
            saved = {key: nd.to_numpy() for key, nd in state.history.items()}
        state.history = {"pair_history": _history_ndarray((n, self.grid.capacity)),
                         "wall_history": _history_ndarray((n, 6)),
                         "body_history": _history_ndarray((n, b))}
        for nd in state.history.values():
            nd.fill(0)
        self._saved_history = saved

    def _restore_history(self, state: State) -> None:
        """Restart path: the list was rebuilt from ``position_at_build`` in the same memory order, so the saved
        history rows and slots line up with it again."""
        if not self.uses_history:
            return
        n = max(state.n_particles, 1)
        h = state.history
        h["pair_history"] = _history_ndarray((n, self.grid.capacity))
        saved = self._saved_history
        pair = np.zeros((n, self.grid.capacity, HISTORY_DIM))
        if saved is not None:
            for key in HISTORY_KEYS:
                if saved[key].shape[-1] != HISTORY_DIM:
                    raise ValueError(f"state {key} has {saved[key].shape[-1]} components per contact, this engine "
                                     f"keeps {HISTORY_DIM} (a checkpoint of an older engine version)")
            k = min(self.grid.capacity, saved["pair_history"].shape[1])
            pair[:state.n_particles, :k] = saved["pair_history"][:state.n_particles, :k]
            for key in ("wall_history", "body_history"):
                arr = np.zeros(h[key].shape + (HISTORY_DIM,))
                arr[:state.n_particles] = saved[key][:state.n_particles]
                h[key].from_numpy(arr)
        h["pair_history"].from_numpy(pair)

    def _ensure_bound(self, state: State) -> None:
        if self._bound != (state.uid, state.version):
            self._bind(state)

    # ---------------------------------------------------------------------------------------- rebuild
    def _rebuild(self, state: State) -> None:
        """Step 2: deterministic cell sort, memory reordering, Verlet-list build."""
        g = self.grid
        n = state.n_particles
        g.sort(state.position)
        old_pid = state.particle_id
        scratch = self._scratch
        gather_particles(g.order, self._pk, self._pk_to)
        self._scratch = {name: getattr(state, name) for name in scratch}
        refresh_reordered(self._pk_to, self._scratch)
        for name, arr in scratch.items():
            setattr(state, name, arr)
        if self.uses_history:
            old_nbr, old_count = g.neighbours, g.neighbour_count
            old_hist = state.history
            g.neighbours = self._spare("neighbours", old_nbr.shape, lambda s: ti.ndarray(ti.i32, shape=s))
            g.neighbour_count = self._spare("neighbour_count", old_count.shape, lambda s: ti.ndarray(ti.i32, shape=s))
            g.build(state.position, state.radius, state.position_at_build)
            new_hist = {"pair_history": self._spare("pair_history", (max(n, 1), g.capacity), _history_ndarray),
                        "wall_history": self._spare("wall_history", old_hist["wall_history"].shape, _history_ndarray),
                        "body_history": self._spare("body_history", old_hist["body_history"].shape, _history_ndarray)}
            prev = Previous(old_nbr=old_nbr, old_nbr_count=old_count, old_pair=old_hist["pair_history"],
                            old_wall=old_hist["wall_history"], old_body=old_hist["body_history"], old_pid=old_pid)
            remap_history(g.order, n, state.particle_id, prev,
                          Neighbours(nbr=g.neighbours, nbr_count=g.neighbour_count),
                          History(pair_hist=new_hist["pair_history"], wall_hist=new_hist["wall_history"],
                                  body_hist=new_hist["body_history"]))
            state.history = new_hist
            self._spares = {"neighbours": old_nbr, "neighbour_count": old_count, **old_hist}
        else:
            g.build(state.position, state.radius, state.position_at_build)
        state.build_valid = True
        self.rebuilds += 1
        self._refresh_packs(state)
        self._after_build(state)

    def _spare(self, name: str, shape, make):
        """Double buffering of what a Mindlin rebuild needs twice (the old list and history are read while the new
        ones are written): the previous rebuild's old array ``name`` when its shape is ``shape``, else
        ``make(shape)``.  Why not new arrays at every rebuild: Taichi 1.7 never frees a vector ndarray
        (taichi-dev/taichi#8763: only ScalarNdarray has ``__del__``), so the process grew by its whole history at
        every rebuild (0.5 MB a rebuild at 735 spheres; a 300k-sphere bed settling with a Mindlin law reached
        24 GiB in 3000 steps and was killed)."""
        old = self._spares.get(name)
        return old if old is not None and tuple(old.shape) == tuple(shape) else make(shape)

    def _after_build(self, state: State) -> None:
        """The pair list (no-history laws); the body-contact cull's block boxes (from the new build positions);
        every block may hold history."""
        self._build_pairs(state)
        if state.n_bodies > 0:
            block_bounds(self._pk, state.position_at_build, self._bodies)
            self._body_touch.fill(1)

    # ------------------------------------------------------------------------------------------ forces
    def _forces(self, state: State) -> None:
        self._body_out_host = None
        compute_forces(self._pk, self._nb, self._world, self._hist, self._pairs, self._pair_slots, self.uses_history,
                       self._sums, self._serial)
        if state.n_bodies > 0:
            body_forces(self._pk, self._bodies, self._world, self._hist, self._inside_events, self.uses_history,
                        self._serial)

    # -------------------------------------------------------------------------------------- public API
    def prepare(self, state: State) -> float:
        """Validate and bind ``state`` now (neighbour list, initial forces); returns dt.  ``step`` does this
        on first use; call it to get errors before long work."""
        self._ensure_bound(state)
        return self.dt

    def step(self, state: State, n_steps: int = 1) -> None:
        """Advance ``n_steps`` velocity-Verlet steps in the order of the module docstring."""
        self._ensure_bound(state)
        limit = (0.5 * self.skin) ** 2
        dt = self.dt
        n_steps = int(n_steps)
        with_bodies = state.n_bodies > 0
        sums = self._sums
        self._body_out_host = None
        for k in range(n_steps):
            # Step 4 of the previous step is fused into this pass (kicks=2) except at the start of the call;
            # the last step of the call ends with its own step 4.  One launch unless the list is rebuilt.
            final = k == n_steps - 1
            done = advance(self._pk, state.position_at_build, self._nb, self._bodies, self._world, self._hist,
                           self._pairs, self._pair_slots, self._inside_events, dt, 1 if k == 0 else 2, limit,
                           self.uses_history, sums, with_bodies, final, self._serial)
            if not done:               # moved more than skin/2 (or non-finite: rebuilding surfaces it)
                self._rebuild(state)
                self._forces(state)
                if final:
                    half_kick(self._pk, dt, self._serial)
            state.step += 1
            state.time += dt

    def set_bodies(self, state: State, positions, rotations, velocities=None, angular_velocities=None) -> None:
        """Set every body's pose and twist (world frame) for the next force evaluations (step 3a).

        positions (B,3) [m]; rotations (B,3,3) body->world matrices or (B,4) unit quaternions (w, x, y, z);
        velocities, angular_velocities (B,3) [m/s], [rad/s] (default zero)."""
        b = state.n_bodies
        pos = np.asarray(positions, dtype=np.float64).reshape(b, 3)
        rot = np.asarray(rotations, dtype=np.float64)
        if rot.shape == (b, 4):
            rot = quaternion_to_matrix(rot)
        rot = rot.reshape(b, 3, 3)
        if not np.allclose(np.einsum("bij,bkj->bik", rot, rot), np.eye(3), atol=1e-9):
            raise ValueError("body rotations must be orthonormal (or unit quaternions)")
        vel = np.zeros((b, 3)) if velocities is None else np.asarray(velocities, dtype=np.float64).reshape(b, 3)
        ang = np.zeros((b, 3)) if angular_velocities is None else \
            np.asarray(angular_velocities, dtype=np.float64).reshape(b, 3)
        for name, arr in (("positions", pos), ("velocities", vel), ("angular_velocities", ang)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"body {name} must be finite")
        if b == 0:
            return
        packed = np.concatenate([pos, rot.reshape(b, 9), vel, ang], axis=1)   # the kernel reads it in place
        unpack_bodies(packed, state.body_position, state.body_rotation, state.body_velocity,
                      state.body_angular_velocity, b)

    def body_wrenches(self, state: State) -> tuple[np.ndarray, np.ndarray]:
        """(force (B,3) [N], torque about each body's centre (B,3) [N m]) of the last force evaluation."""
        out = self._body_outputs(state)
        return out[:, 0:3].copy(), out[:, 3:6].copy()

    def _body_outputs(self, state: State) -> np.ndarray:
        """(B, 24) force, torque and face forces of the last evaluation: one download per force evaluation."""
        b = state.n_bodies
        if b == 0:
            return np.zeros((0, 24))
        if self._bound != (state.uid, state.version):
            return np.concatenate([state.body_force.to_numpy()[:b], state.body_torque.to_numpy()[:b],
                                   np.zeros((b, 18))], axis=1)
        if self._body_out_host is None:
            self._body_out_host = self._body_out.to_numpy()[:b]
        return self._body_out_host

    def body_face_forces(self, state: State) -> np.ndarray:
        """Force on each face of each body (B, 6, 3) [N], world frame, of the last force evaluation.  Faces in
        ``dem.contact.BOX_FACES`` order, in the body frame: -x, +x (the end faces along the link axis), -y, +y
        (sides), -z, +z (bottom, top).  Each particle-body contact counts on exactly one face: the face whose
        outward normal has the largest dot product with the contact normal (from the box towards the sphere),
        exact ties (edges, corners) going to the first in that order (``dem.contact.box_face``).  Summed in the
        wrench's fixed order, so bitwise reproducible; the six faces add up to ``body_wrenches``' force to
        rounding."""
        self._ensure_bound(state)
        return self._body_outputs(state)[:, 6:24].reshape(-1, 6, 3).copy()

    @property
    def inside_box_events(self) -> int:
        """Contacts (particle, body, step) so far in which the sphere's centre was inside the box: each signals
        a time step or stiffness too coarse for the body's speed (``dem.contact.box_geometry``)."""
        return int(self._inside_events.to_numpy()[0])


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (B,4) as (w, x, y, z) -> rotation matrices (B,3,3) (body -> world)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norm - 1.0) > 1e-9):
        raise ValueError("body quaternions must have unit norm")
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1)], axis=1)
