"""Grouped, named kernel arguments (Taichi argpacks): the engine's kernels take a few of these instead of
20-27 positional ndarrays, so that two swapped arrays of the same type cannot go unnoticed (every member is
given by name, a missing or misspelt member is refused when the kernel is called, a wrong type or shape too).

  Particles  x, v, w [vec3: m, m/s, rad/s], f, t [vec3: N, N m], r [m], m [kg], pid (i32), n (count)
  Bodies     body_x, body_rot (3x3 body->world), body_half (half extents), body_v, body_w, body_f, body_t
             (wrench about the centre), body_pf, body_pt (per-block partial sums, (B, blocks)), body_face
             (B, 6) force on each face (``dem.contact.BOX_FACES`` order), body_face_pf (B, blocks, 6) its
             per-block partial sums, n_bodies; the body-contact cull: block_lo, block_hi (per block of particles:
             the box of its build positions), block_r (its largest radius), body_margin (skin/2), body_near
             (B, blocks) i32 (block may touch body), body_touch (B, blocks) i32 (block may hold body history);
             body_out (B, 24): force, torque, the 6 face forces packed for one download per step
  Neighbours nbr (N, capacity) i32 partner indices, nbr_count (N,) i32
  History    pair_hist (N, capacity), wall_hist (N, 6), body_hist (N, B): tangential history per contact slot
             (HISTORY_DIM components: the Mindlin displacement xi (3) and the contact radius a of the last step)
  Pairs      the pair list (pairs of the Verlet list, first sphere i < second j, in i's list order): pr_i, pr_j,
             the pair's force on i and torques on i and j (pr_f, pr_ti, pr_tj), entry_pair (N, capacity): the
             pair of each list entry (k when the particle is the pair's i, -k-1 when it is its j), pr_start
             (N,) the first pair of each particle, pr_total (1,) the number of pairs; the fixed-point sums
             (``Engine.fixed_point_sums``): fx_f, fx_t (N,) i64 vec3 each particle's contact force and torque in
             units of 1/fx_fscale [N] and 1/fx_tscale [N m], fx_fault (1,) i32 the lowest particle id of a
             contribution out of range (INT32_MAX: none).  Arrays a mode does not use have one element.
  Reordered  the reorder buffers a neighbour rebuild gathers the Particles into (x_to, v_to, ..., pid_to)
  Previous   the neighbour list, history and ids before a rebuild (old_nbr, old_nbr_count, old_pair, old_wall,
             old_body, old_pid), for carrying the history over
  World      params (law rows, see dem.contact), wall_lo, wall_hi (the container's corners), n_planes,
             gravity [m/s^2], dt [s]
  Overlaps   per-particle sums/maxima/counts of positive overlaps (pair/wall and body), and inside-box counts

Member names are unique across all packs: Taichi 1.7.4 resolves argpack members by name over all of a
kernel's packs (two packs that both have a member ``x`` fail to compile), so no kernel takes two packs of
the same type either.

Packs are cheap to update (``pack.x = array``, ~2 us) but not to build (~0.1 ms), so the engine keeps them
and refreshes them when it swaps arrays (neighbour rebuilds, rebinding).
"""

import taichi as ti

from dem.contact import hvec, mat3, vec3

V1 = ti.types.ndarray(dtype=vec3, ndim=1)
V2 = ti.types.ndarray(dtype=vec3, ndim=2)
V3 = ti.types.ndarray(dtype=vec3, ndim=3)
H2 = ti.types.ndarray(dtype=hvec, ndim=2)
M1 = ti.types.ndarray(dtype=mat3, ndim=1)
S1 = ti.types.ndarray(dtype=ti.f64, ndim=1)
S2 = ti.types.ndarray(dtype=ti.f64, ndim=2)
I1 = ti.types.ndarray(dtype=ti.i32, ndim=1)
I2 = ti.types.ndarray(dtype=ti.i32, ndim=2)
Q1 = ti.types.ndarray(dtype=ti.types.vector(3, ti.i64), ndim=1)

Particles = ti.types.argpack(x=V1, v=V1, w=V1, f=V1, t=V1, r=S1, m=S1, pid=I1, n=ti.i32)
Bodies = ti.types.argpack(body_x=V1, body_rot=M1, body_half=V1, body_v=V1, body_w=V1, body_f=V1, body_t=V1,
                          body_pf=V2, body_pt=V2, body_face=V2, body_face_pf=V3, block_lo=V1, block_hi=V1,
                          block_r=S1, body_near=I2, body_touch=I2, body_out=S2, body_margin=ti.f64,
                          n_bodies=ti.i32)
Neighbours = ti.types.argpack(nbr=I2, nbr_count=I1)
History = ti.types.argpack(pair_hist=H2, wall_hist=H2, body_hist=H2)
Pairs = ti.types.argpack(pr_i=I1, pr_j=I1, pr_f=V1, pr_ti=V1, pr_tj=V1, entry_pair=I2, pr_start=I1, pr_total=I1,
                         fx_f=Q1, fx_t=Q1, fx_fault=I1, fx_fscale=ti.f64, fx_tscale=ti.f64)
Reordered = ti.types.argpack(x_to=V1, v_to=V1, w_to=V1, f_to=V1, t_to=V1, r_to=S1, m_to=S1, pid_to=I1)
Previous = ti.types.argpack(old_nbr=I2, old_nbr_count=I1, old_pair=H2, old_wall=H2, old_body=H2, old_pid=I1)
World = ti.types.argpack(params=S2, wall_lo=vec3, wall_hi=vec3, n_planes=ti.i32, gravity=vec3, dt=ti.f64)
Overlaps = ti.types.argpack(ov_sum=S1, ov_max=S1, ov_count=I1, body_ov_sum=S1, body_ov_max=S1, body_ov_count=I1,
                            inside_count=I1)


def particles_of(state):
    """The Particles pack of a State's (current) arrays."""
    return Particles(x=state.position, v=state.velocity, w=state.angular_velocity, f=state.force,
                     t=state.torque, r=state.radius, m=state.mass, pid=state.particle_id, n=int(state.n_particles))


def reordered_of(arrays: dict):
    """The Reordered pack of the engine's reorder buffers (a dict by State attribute name)."""
    return Reordered(x_to=arrays["position"], v_to=arrays["velocity"], w_to=arrays["angular_velocity"],
                     f_to=arrays["force"], t_to=arrays["torque"], r_to=arrays["radius"], m_to=arrays["mass"],
                     pid_to=arrays["particle_id"])


def refresh_reordered(pack, arrays: dict) -> None:
    """Point a Reordered pack at (swapped) reorder buffers."""
    pack.x_to, pack.v_to, pack.w_to = arrays["position"], arrays["velocity"], arrays["angular_velocity"]
    pack.f_to, pack.t_to, pack.r_to = arrays["force"], arrays["torque"], arrays["radius"]
    pack.m_to, pack.pid_to = arrays["mass"], arrays["particle_id"]
