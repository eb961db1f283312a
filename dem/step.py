"""The DEM step: velocity Verlet (kick-drift-kick) for spheres, translation and rotation.  THE step order.

One call of ``Engine.step(state)`` advances t -> t + dt:

  0. (first step of a bound state only) if ``state.forces_valid`` is False, evaluate F(t), T(t) as in 3.
  1. kick + drift:  v += dt/2 F/m,  w += dt/2 T/I  (I = 2/5 m R^2),  x += dt v;  track max |x - x_build|.
  2. neighbours:    if some particle moved more than skin/2 since the last build: deterministic cell sort,
                    reorder the particle arrays in memory, rebuild the Verlet list (``dem.grid``).
  3. forces at t + dt, from x(t + dt) and the half-step velocities (as LAMMPS does):
       3a. READ the bodies' pose and twist (``state.body_*`` as last set by ``Engine.set_bodies``; the caller
           sets them to the body's pose at t + dt and its velocity, before calling ``step``);
       3b. WRITE the bodies' wrenches: per body, each block of 64 particles (memory order) sums its
           particle-body forces, then the blocks are summed in order -> force on the body and torque about
           the body's own centre, world frame (``Engine.body_wrenches``; bitwise reproducible);
       3c. each particle sums its own contacts (gravity, Verlet-list partners in list order, walls in
           ``Container.planes`` order, bodies in index order): no atomics, so results do not depend on threads.
  4. kick:          v += dt/2 F/m,  w += dt/2 T/I.    step += 1, time += dt.
     (Inside one ``step(state, n)`` call, step 4 runs in the same pass as the next step's 1: the two half kicks
     are still applied one after the other, so the bits are those of separate passes and a run split into
     several calls equals the unsplit run.)

A caller integrating rigid bodies consistently with the particles does, per step:
  body kick(dt/2, its last wrench) + drift -> ``set_bodies(pose(t+dt), twist)`` -> ``step(state)`` ->
  ``body_wrenches()`` (the wrench at t + dt) -> body kick(dt/2).  With ``n_steps > 1`` the pose/twist stay
  as set for every sub-step (fine for fixed or slowly prescribed bodies).  Body velocities enter the contact
  damping and friction at the contact point: v_body + w_body x (q - c_body).

Nothing here does I/O.  ``Engine.health`` detects blow-ups (non-finite values, particles out of the box).
"""


from dataclasses import dataclass

import numpy as np
import taichi as ti

from dem import runtime
from dem.contact import (box_geometry, law_row, mat3, pair_force, pair_geometry, plane_geometry, rigid_force,
                         vec3)
from dem.grid import GridSpec, NeighbourGrid
from dem.model import Model
from dem.state import State

BODY_BLOCK = 64   # particles per partial sum of the body wrenches (fixed: the reduction order must not vary)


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
@ti.kernel
def kick_drift(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
               w: ti.types.ndarray(dtype=vec3, ndim=1), f: ti.types.ndarray(dtype=vec3, ndim=1),
               t: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1),
               m: ti.types.ndarray(ndim=1), x_build: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32,
               dt: ti.f64, kicks: ti.i32, serial: ti.template()) -> ti.f64:
    """Step 1 (``kicks`` = 1), or step 4 of the previous step fused with step 1 (``kicks`` = 2: the two half
    kicks are applied one after the other, so the bits equal those of separate passes).
    Returns max |x - x_build|^2 (an order-free reduction)."""
    largest = 0.0
    ti.loop_config(serialize=serial)
    for i in range(n):
        h = 0.5 * dt / m[i]
        hr = h / (0.4 * r[i] * r[i])
        fi = f[i]
        ti_ = t[i]
        vi = v[i] + h * fi
        wi = w[i] + hr * ti_
        if kicks == 2:
            vi = vi + h * fi
            wi = wi + hr * ti_
        v[i] = vi
        w[i] = wi
        xi = x[i] + dt * vi
        x[i] = xi
        d = xi - x_build[i]
        ti.atomic_max(largest, d.dot(d))
    return largest


@ti.kernel
def half_kick(v: ti.types.ndarray(dtype=vec3, ndim=1), w: ti.types.ndarray(dtype=vec3, ndim=1),
              f: ti.types.ndarray(dtype=vec3, ndim=1), t: ti.types.ndarray(dtype=vec3, ndim=1),
              r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1), n: ti.i32, dt: ti.f64,
              serial: ti.template()):
    """Step 4 alone (at the end of an ``Engine.step`` call)."""
    ti.loop_config(serialize=serial)
    for i in range(n):
        h = 0.5 * dt / m[i]
        hr = h / (0.4 * r[i] * r[i])
        v[i] = v[i] + h * f[i]
        w[i] = w[i] + hr * t[i]


@ti.func
def body_surface(i, b, x, r, body_x: ti.template(), body_rot: ti.template(), body_half: ti.template(),
                 body_v: ti.template(), body_w: ti.template()):
    """Contact of particle position x (radius r) with body b: (delta, n, q, surface velocity at q)."""
    delta = -1.0
    n = vec3(0.0, 0.0, 1.0)
    q = vec3(0.0, 0.0, 0.0)
    vs = vec3(0.0, 0.0, 0.0)
    c = body_x[b]
    half = body_half[b]
    d = x - c
    reach = r + half.norm()
    if d.dot(d) < reach * reach:
        delta, n, q = box_geometry(x, r, c, body_rot[b], half)
        vs = body_v[b] + body_w[b].cross(q - c)
    return delta, n, q, vs


@ti.kernel
def body_wrench_kernel(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
                       w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1),
                       m: ti.types.ndarray(ndim=1), n: ti.i32, params: ti.types.ndarray(ndim=2),
                       body_x: ti.types.ndarray(dtype=vec3, ndim=1), body_rot: ti.types.ndarray(dtype=mat3, ndim=1),
                       body_half: ti.types.ndarray(dtype=vec3, ndim=1), body_v: ti.types.ndarray(dtype=vec3, ndim=1),
                       body_w: ti.types.ndarray(dtype=vec3, ndim=1), n_bodies: ti.i32,
                       body_pf: ti.types.ndarray(dtype=vec3, ndim=2), body_pt: ti.types.ndarray(dtype=vec3, ndim=2),
                       body_f: ti.types.ndarray(dtype=vec3, ndim=1), body_t: ti.types.ndarray(dtype=vec3, ndim=1),
                       body_hist: ti.types.ndarray(dtype=vec3, ndim=2), dt: ti.f64, history: ti.template(),
                       serial: ti.template()):
    """Step 3b: body wrenches, fixed-order reduction (blocks of BODY_BLOCK particles, then blocks in order).
    Runs before 3c, so that it sees the same tangential history as the particle side."""
    n_blocks = (n + BODY_BLOCK - 1) // BODY_BLOCK
    ti.loop_config(serialize=serial)
    for blk, b in ti.ndrange(n_blocks, n_bodies):
        fs = vec3(0.0, 0.0, 0.0)
        ts = vec3(0.0, 0.0, 0.0)
        for i in range(blk * BODY_BLOCK, ti.min((blk + 1) * BODY_BLOCK, n)):
            xi = x[i]
            delta, nrm, q, vs = body_surface(i, b, xi, r[i], body_x, body_rot, body_half, body_v, body_w)
            if delta > 0.0:
                xi_old = vec3(0.0, 0.0, 0.0)
                if ti.static(history):
                    xi_old = body_hist[i, b]
                fp, tp, xn = rigid_force(xi, v[i], w[i], r[i], m[i], q, nrm, delta, vs, params, 2 + b, xi_old, dt)
                fs -= fp
                ts += (q - body_x[b]).cross(-fp)
        body_pf[b, blk] = fs
        body_pt[b, blk] = ts
    ti.loop_config(serialize=True)
    for b in range(n_bodies):
        fs = vec3(0.0, 0.0, 0.0)
        ts = vec3(0.0, 0.0, 0.0)
        for blk in range(n_blocks):
            fs += body_pf[b, blk]
            ts += body_pt[b, blk]
        body_f[b] = fs
        body_t[b] = ts


@ti.kernel
def compute_forces(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
                    w: ti.types.ndarray(dtype=vec3, ndim=1), f: ti.types.ndarray(dtype=vec3, ndim=1),
                    t: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1),
                    m: ti.types.ndarray(ndim=1), n: ti.i32,
                    nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), nbr_count: ti.types.ndarray(dtype=ti.i32, ndim=1),
                    params: ti.types.ndarray(ndim=2), wall_lo: vec3, wall_hi: vec3, n_planes: ti.i32,
                    body_x: ti.types.ndarray(dtype=vec3, ndim=1), body_rot: ti.types.ndarray(dtype=mat3, ndim=1),
                    body_half: ti.types.ndarray(dtype=vec3, ndim=1), body_v: ti.types.ndarray(dtype=vec3, ndim=1),
                    body_w: ti.types.ndarray(dtype=vec3, ndim=1), n_bodies: ti.i32,
                    pair_hist: ti.types.ndarray(dtype=vec3, ndim=2), wall_hist: ti.types.ndarray(dtype=vec3, ndim=2),
                    body_hist: ti.types.ndarray(dtype=vec3, ndim=2),
                    gravity: vec3, dt: ti.f64, history: ti.template(), serial: ti.template()):
    """Step 3c: particle forces and torques."""
    # 3c: each particle sums its own contacts.
    ti.loop_config(serialize=serial)
    for i in range(n):
        xi = x[i]
        vi = v[i]
        wi = w[i]
        ri = r[i]
        mi = m[i]
        fi = mi * gravity
        ti_ = vec3(0.0, 0.0, 0.0)
        for s in range(nbr_count[i]):
            j = nbr[i, s]
            xi_old = vec3(0.0, 0.0, 0.0)
            if ti.static(history):
                xi_old = pair_hist[i, s]
            fp, tp, delta, xn = pair_force(xi, vi, wi, ri, mi, x[j], v[j], w[j], r[j], m[j], params, 0, xi_old, dt)
            if ti.static(history):
                pair_hist[i, s] = xn
            fi += fp
            ti_ += tp
        for p in ti.static(range(6)):
            # Axis-aligned walls in Container.planes() order: x-low, x-high, y-low, y-high, floor, lid.
            if p < n_planes:
                nrm = vec3(0.0, 0.0, 0.0)
                nrm[p // 2] = 1.0 if p % 2 == 0 else -1.0
                gap = 0.0
                if ti.static(p % 2 == 0):
                    gap = xi[p // 2] - wall_lo[p // 2]
                else:
                    gap = wall_hi[p // 2] - xi[p // 2]
                delta = ri - gap
                if delta > 0.0:
                    q = xi - gap * nrm
                    xi_old = vec3(0.0, 0.0, 0.0)
                    if ti.static(history):
                        xi_old = wall_hist[i, p]
                    fp, tp, xn = rigid_force(xi, vi, wi, ri, mi, q, nrm, delta, vec3(0.0, 0.0, 0.0), params, 1,
                                             xi_old, dt)
                    if ti.static(history):
                        wall_hist[i, p] = xn
                    fi += fp
                    ti_ += tp
                elif ti.static(history):
                    wall_hist[i, p] = vec3(0.0, 0.0, 0.0)
        for b in range(n_bodies):
            delta, nrm, q, vs = body_surface(i, b, xi, ri, body_x, body_rot, body_half, body_v, body_w)
            if delta > 0.0:
                xi_old = vec3(0.0, 0.0, 0.0)
                if ti.static(history):
                    xi_old = body_hist[i, b]
                fp, tp, xn = rigid_force(xi, vi, wi, ri, mi, q, nrm, delta, vs, params, 2 + b, xi_old, dt)
                if ti.static(history):
                    body_hist[i, b] = xn
                fi += fp
                ti_ += tp
            elif ti.static(history):
                body_hist[i, b] = vec3(0.0, 0.0, 0.0)
        f[i] = fi
        t[i] = ti_


@ti.kernel
def overlap_per_particle(x: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), n: ti.i32,
                         nbr: ti.types.ndarray(dtype=ti.i32, ndim=2),
                         nbr_count: ti.types.ndarray(dtype=ti.i32, ndim=1), planes: ti.types.ndarray(ndim=2),
                         n_planes: ti.i32, out_sum: ti.types.ndarray(ndim=1), out_max: ti.types.ndarray(ndim=1),
                         out_count: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Per particle: sum, max and number of positive overlaps (pairs j > i counted once, plus walls)."""
    for i in range(n):
        s, mx, c = 0.0, 0.0, 0
        for k in range(nbr_count[i]):
            j = nbr[i, k]
            if j > i:
                delta, nn, a = pair_geometry(x[i], x[j], r[i], r[j])
                if delta > 0.0:
                    s += delta
                    mx = ti.max(mx, delta)
                    c += 1
        for p in range(n_planes):
            delta, nn, q = plane_geometry(x[i], r[i], vec3(planes[p, 0], planes[p, 1], planes[p, 2]),
                                          vec3(planes[p, 3], planes[p, 4], planes[p, 5]))
            if delta > 0.0:
                s += delta
                mx = ti.max(mx, delta)
                c += 1
        out_sum[i] = s
        out_max[i] = mx
        out_count[i] = c


@ti.kernel
def remap_history(order: ti.types.ndarray(dtype=ti.i32, ndim=1), n: ti.i32,
                  pid: ti.types.ndarray(dtype=ti.i32, ndim=1),
                  old_nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), old_count: ti.types.ndarray(dtype=ti.i32, ndim=1),
                  old_pair: ti.types.ndarray(dtype=vec3, ndim=2), old_wall: ti.types.ndarray(dtype=vec3, ndim=2),
                  old_body: ti.types.ndarray(dtype=vec3, ndim=2), old_pid: ti.types.ndarray(dtype=ti.i32, ndim=1),
                  nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), count: ti.types.ndarray(dtype=ti.i32, ndim=1),
                  pair: ti.types.ndarray(dtype=vec3, ndim=2), wall: ti.types.ndarray(dtype=vec3, ndim=2),
                  body: ti.types.ndarray(dtype=vec3, ndim=2)):
    """Carry Mindlin history across a rebuild: particle k (new order) came from old index order[k]; each new
    list entry takes the history of the old entry with the same partner identity (particle_id)."""
    for k in range(n):
        s_old = order[k]
        for p in range(wall.shape[1]):
            wall[k, p] = old_wall[s_old, p]
        for b in range(body.shape[1]):
            body[k, b] = old_body[s_old, b]
        for e in range(count[k]):
            partner = pid[nbr[k, e]]
            value = vec3(0.0, 0.0, 0.0)
            for e_old in range(old_count[s_old]):
                if old_pid[old_nbr[s_old, e_old]] == partner:
                    value = old_pair[s_old, e_old]
            pair[k, e] = value


# ------------------------------------------------------------------------------------------------- engine
class Engine:
    """The DEM engine for one Model.  ``step(state)`` follows the order in this module's docstring."""

    def __init__(self, model: Model, capacities: Capacities | None = None):
        runtime.require()
        if not isinstance(model, Model):
            raise ValueError("model must be a dem.model.Model")
        self.model = model
        self.capacities = capacities or Capacities()
        self.uses_history = any(law.tangential == "mindlin" for law in
                                [model.particle_particle, model.particle_wall] +
                                (list(model.particle_body) if isinstance(model.particle_body, tuple)
                                 else [model.particle_body]))
        self._planes_np = model.container.planes()
        self._planes = ti.ndarray(ti.f64, shape=self._planes_np.shape)
        self._planes.from_numpy(self._planes_np)
        self._wall_lo = ti.Vector(list(model.container.lower), dt=ti.f64)
        self._wall_hi = ti.Vector(list(model.container.upper), dt=ti.f64)
        self._gravity = ti.Vector(list(model.gravity), dt=ti.f64)
        self._bound = None
        self.dt = None
        self.rebuilds = 0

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

    def _bind(self, state: State) -> None:
        self.dt = self.check_state(state)
        self._serial = state.n_particles < self.capacities.serial_below
        n, b = state.n_particles, state.n_bodies
        rows = [law_row(law, self.model.material, against) for law, against in self.model.laws(b)]
        table = np.array(rows)
        self._params = ti.ndarray(ti.f64, shape=table.shape)
        self._params.from_numpy(table)
        d = state.to_numpy()
        r_max = float(d["radius"].max())
        cap = self.capacities
        self.skin = float(cap.skin) if cap.skin is not None else cap.skin_fraction * 2.0 * r_max
        c = self.model.container
        upper = np.array(c.upper, dtype=float)
        if c.open_top:
            upper[2] += cap.grid_headroom * c.height
        spec = GridSpec.covering(c.lower, upper, 2.0 * r_max + self.skin, max(cap.max_cells, 8 * n))
        self.grid = NeighbourGrid(spec, n, self.skin, cap.neighbours_per_particle)
        self._scratch = {name: ti.Vector.ndarray(3, ti.f64, shape=max(n, 1))
                         for name in ("position", "velocity", "angular_velocity", "force", "torque")}
        self._scratch["radius"] = ti.ndarray(ti.f64, shape=max(n, 1))
        self._scratch["mass"] = ti.ndarray(ti.f64, shape=max(n, 1))
        self._scratch["particle_id"] = ti.ndarray(ti.i32, shape=max(n, 1))
        n_blocks = max((n + 63) // 64, 1)
        self._body_pf = ti.Vector.ndarray(3, ti.f64, shape=(max(b, 1), n_blocks))
        self._body_pt = ti.Vector.ndarray(3, ti.f64, shape=(max(b, 1), n_blocks))
        self._ensure_history(state)
        self._bound = (state.uid, state.version)
        if state.build_valid and self.grid.cells_in_order(state.position_at_build):
            # Restart path: the memory order is that of the last build; rebuild the very same list.
            self.grid.build(state.position_at_build, state.radius, state.position_at_build)
            self._restore_history(state)
        else:
            self.grid.neighbour_count.fill(0)     # no previous list: no history to carry over
            self._rebuild(state)
        if not state.forces_valid:
            self._forces(state)
            state.forces_valid = True

    def _ensure_history(self, state: State) -> None:
        """Mindlin only: fresh (zero) history arrays; keep what the state carried to restore after the build."""
        if not self.uses_history:
            if not hasattr(self, "_dummy_hist"):
                self._dummy_hist = ti.Vector.ndarray(3, ti.f64, shape=(1, 1))
            return
        n, b = max(state.n_particles, 1), max(state.n_bodies, 1)
        saved = getattr(state, "_history_numpy", None)
        if state.history is not None:
            saved = {key: nd.to_numpy() for key, nd in state.history.items()}
        state.history = {"pair_history": ti.Vector.ndarray(3, ti.f64, shape=(n, self.grid.capacity)),
                         "wall_history": ti.Vector.ndarray(3, ti.f64, shape=(n, 6)),
                         "body_history": ti.Vector.ndarray(3, ti.f64, shape=(n, b))}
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
        h["pair_history"] = ti.Vector.ndarray(3, ti.f64, shape=(n, self.grid.capacity))
        saved = self._saved_history
        pair = np.zeros((n, self.grid.capacity, 3))
        if saved is not None:
            k = min(self.grid.capacity, saved["pair_history"].shape[1])
            pair[:state.n_particles, :k] = saved["pair_history"][:state.n_particles, :k]
            for key in ("wall_history", "body_history"):
                arr = np.zeros(h[key].shape + (3,))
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
        s = self._scratch
        old = {name: getattr(state, name) for name in s}
        from dem.grid import gather_particles
        gather_particles(g.order, n, old["position"], old["velocity"], old["angular_velocity"], old["force"],
                         old["torque"], old["radius"], old["mass"], old["particle_id"], s["position"],
                         s["velocity"], s["angular_velocity"], s["force"], s["torque"], s["radius"], s["mass"],
                         s["particle_id"])
        for name in s:
            setattr(state, name, s[name])
        self._scratch = old
        if self.uses_history:
            old_nbr, old_count = g.neighbours, g.neighbour_count
            old_hist = state.history
            g.neighbours = ti.ndarray(ti.i32, shape=old_nbr.shape)
            g.neighbour_count = ti.ndarray(ti.i32, shape=old_count.shape)
            g.build(state.position, state.radius, state.position_at_build)
            new_hist = {"pair_history": ti.Vector.ndarray(3, ti.f64, shape=(max(n, 1), g.capacity)),
                        "wall_history": ti.Vector.ndarray(3, ti.f64, shape=old_hist["wall_history"].shape),
                        "body_history": ti.Vector.ndarray(3, ti.f64, shape=old_hist["body_history"].shape)}
            remap_history(g.order, n, state.particle_id, old_nbr, old_count, old_hist["pair_history"],
                          old_hist["wall_history"], old_hist["body_history"], old["particle_id"], g.neighbours,
                          g.neighbour_count, new_hist["pair_history"], new_hist["wall_history"],
                          new_hist["body_history"])
            state.history = new_hist
        else:
            g.build(state.position, state.radius, state.position_at_build)
        state.build_valid = True
        self.rebuilds += 1

    # ------------------------------------------------------------------------------------------ forces
    def _forces(self, state: State) -> None:
        g = self.grid
        if self.uses_history:
            h = state.history
            pair, wall, body = h["pair_history"], h["wall_history"], h["body_history"]
        else:
            pair = wall = body = self._dummy_hist
        if state.n_bodies > 0:
            body_wrench_kernel(state.position, state.velocity, state.angular_velocity, state.radius, state.mass,
                               state.n_particles, self._params, state.body_position, state.body_rotation,
                               self._body_half(state), state.body_velocity, state.body_angular_velocity,
                               state.n_bodies, self._body_pf, self._body_pt, state.body_force, state.body_torque,
                               body, self.dt, self.uses_history, self._serial)
        compute_forces(state.position, state.velocity, state.angular_velocity, state.force, state.torque,
                        state.radius, state.mass, state.n_particles, g.neighbours, g.neighbour_count, self._params,
                        self._wall_lo, self._wall_hi, self._planes_np.shape[0], state.body_position, state.body_rotation,
                        self._body_half(state), state.body_velocity, state.body_angular_velocity, state.n_bodies,
                        pair, wall, body,
                        self._gravity, self.dt, self.uses_history, self._serial)

    def _body_half(self, state: State):
        key = (state.uid, state.version)
        if getattr(self, "_half_key", None) != key:
            b = max(state.n_bodies, 1)
            half = np.ones((b, 3))
            half[:state.n_bodies] = state.body_half_extents
            self._half = ti.Vector.ndarray(3, ti.f64, shape=b)
            self._half.from_numpy(half)
            self._half_key = key
        return self._half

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
        for k in range(n_steps):
            # Step 4 of the previous step is fused into this pass (kicks=2) except at the start of the call.
            moved = kick_drift(state.position, state.velocity, state.angular_velocity, state.force, state.torque,
                               state.radius, state.mass, state.position_at_build, state.n_particles, dt,
                               1 if k == 0 else 2, self._serial)
            if not (moved <= limit):   # also rebuilds (and so surfaces) non-finite positions
                self._rebuild(state)
            self._forces(state)
            state.step += 1
            state.time += dt
        if n_steps > 0:
            half_kick(state.velocity, state.angular_velocity, state.force, state.torque, state.radius, state.mass,
                      state.n_particles, dt, self._serial)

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
        state.body_position.from_numpy(pos)
        state.body_rotation.from_numpy(np.ascontiguousarray(rot))
        state.body_velocity.from_numpy(vel)
        state.body_angular_velocity.from_numpy(ang)

    def body_wrenches(self, state: State) -> tuple[np.ndarray, np.ndarray]:
        """(force (B,3) [N], torque about each body's centre (B,3) [N m]) of the last force evaluation."""
        b = state.n_bodies
        return state.body_force.to_numpy()[:b].copy(), state.body_torque.to_numpy()[:b].copy()

    def kinetic_energy(self, state: State) -> float:
        """Translational + rotational kinetic energy [J] (host-side, fixed order)."""
        d = state.to_numpy()
        m, r = d["mass"], d["radius"]
        v2 = np.sum(d["velocity"] ** 2, axis=1)
        w2 = np.sum(d["angular_velocity"] ** 2, axis=1)
        return float(0.5 * np.sum(m * v2) + 0.5 * np.sum(0.4 * m * r * r * w2))

    def momentum(self, state: State) -> tuple[np.ndarray, np.ndarray]:
        """(linear momentum (3,), angular momentum about the origin (3,)), spin included."""
        d = state.to_numpy()
        m, r = d["mass"], d["radius"]
        p = m[:, None] * d["velocity"]
        l_orb = np.cross(d["position"], p)
        l_spin = (0.4 * m * r * r)[:, None] * d["angular_velocity"]
        return p.sum(axis=0), (l_orb + l_spin).sum(axis=0)

    def health(self, state: State):
        """None when healthy, else (particle_id, reason) for the lowest-id bad particle: non-finite position,
        velocity or angular velocity, or a centre outside the container (beyond a wall or the floor, or more
        than one container height above an open top)."""
        d = state.to_numpy()
        pid = d["particle_id"]
        bad_reason = {}
        for name in ("position", "velocity", "angular_velocity", "force"):
            nonfinite = ~np.all(np.isfinite(d[name]), axis=1)
            for i in np.flatnonzero(nonfinite):
                bad_reason.setdefault(int(pid[i]), f"non-finite {name}")
        c = self.model.container
        pos = d["position"]
        lo, hi = np.array(c.lower), np.array(c.upper)
        top = hi[2] + (c.height if c.open_top else 0.0)
        with np.errstate(invalid="ignore"):
            out = np.any(pos[:, :2] < lo[:2], axis=1) | np.any(pos[:, :2] > hi[:2], axis=1) | \
                (pos[:, 2] < lo[2]) | (pos[:, 2] > top)
        for i in np.flatnonzero(out):
            bad_reason.setdefault(int(pid[i]), f"left the container at {pos[i].tolist()} m")
        if not bad_reason:
            return None
        first = min(bad_reason)
        return first, bad_reason[first]

    def overlap_stats(self, state: State) -> dict:
        """Mean and max overlap [m] over current contacts (pairs once, walls), and their number."""
        self._ensure_bound(state)
        n = max(state.n_particles, 1)
        s = ti.ndarray(ti.f64, shape=n)
        mx = ti.ndarray(ti.f64, shape=n)
        c = ti.ndarray(ti.i32, shape=n)
        overlap_per_particle(state.position, state.radius, state.n_particles, self.grid.neighbours,
                             self.grid.neighbour_count, self._planes, self._planes_np.shape[0], s, mx, c)
        total, count = float(np.sum(s.to_numpy())), int(np.sum(c.to_numpy()))
        mean_d = 2.0 * float(np.mean(state.radius.to_numpy()[:state.n_particles]))
        return {"contacts": count, "mean_overlap": total / count if count else 0.0,
                "max_overlap": float(np.max(mx.to_numpy())), "mean_diameter": mean_d,
                "mean_overlap_over_diameter": (total / count / mean_d) if count else 0.0}

    def memory_bytes_per_particle(self, state: State) -> float:
        """Device bytes per particle held by the state and this engine (marginal cost, no runtime baseline)."""
        self._ensure_bound(state)
        state_bytes = 8 * 3 * 6 + 8 * 2 + 4        # 6 vec3 f64, radius, mass, id
        scratch = 8 * 3 * 5 + 8 * 2 + 4
        grid = self.grid.nbytes_per_particle() + 4 * 3   # + cell_of, slot, order
        hist = 0.0
        if self.uses_history:
            hist = 2 * (24 + 4) * self.grid.capacity + 24 * (6 + max(state.n_bodies, 1))
        return float(state_bytes + scratch + grid + hist)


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
