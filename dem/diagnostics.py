"""Diagnostics of a DEM run: functions of an engine (``dem.step.Engine``) and its state (``dem.state.State``),
kept out of the stepping class.  All are host-side reads except :func:`overlap_stats` (one small kernel); none
changes the state.

  kinetic_energy(engine, state)            translational + rotational [J]
  momentum(engine, state)                  (linear (3,), angular about the origin (3,)), spin included
  health(engine, state)                    None, or (particle_id, reason) of the lowest-id bad particle
  overlap_stats(engine, state)             overlaps of particle-particle/wall contacts and of body contacts,
                                           and the inside-box events counted by the engine
  memory_bytes_per_particle(engine, state) device bytes per particle (``dem.memory`` accounting)
"""

from __future__ import annotations

import numpy as np

from dem import memory


def kinetic_energy(engine, state) -> float:
    """Translational + rotational kinetic energy [J] (host-side, fixed order)."""
    d = state.to_numpy()
    m, r = d["mass"], d["radius"]
    v2 = np.sum(d["velocity"] ** 2, axis=1)
    w2 = np.sum(d["angular_velocity"] ** 2, axis=1)
    return float(0.5 * np.sum(m * v2) + 0.5 * np.sum(0.4 * m * r * r * w2))


def momentum(engine, state) -> tuple[np.ndarray, np.ndarray]:
    """(linear momentum (3,) [kg m/s], angular momentum about the origin (3,) [kg m^2/s]), spin included."""
    d = state.to_numpy()
    m, r = d["mass"], d["radius"]
    p = m[:, None] * d["velocity"]
    l_orb = np.cross(d["position"], p)
    l_spin = (0.4 * m * r * r)[:, None] * d["angular_velocity"]
    return p.sum(axis=0), (l_orb + l_spin).sum(axis=0)


def health(engine, state):
    """None when healthy, else (particle_id, reason) for the lowest-id bad particle: non-finite position,
    velocity, angular velocity or force, or a centre outside ``engine.model.container`` (beyond a wall or the
    floor, or more than one container height above an open top), or (``Engine.fixed_point_sums``) a contact
    contribution out of the fixed-point range.  Arrays a state does not have are skipped."""
    d = state.to_numpy()
    pid = d["particle_id"]
    bad_reason = {}
    for name in ("position", "velocity", "angular_velocity", "force"):
        if name not in d:
            continue
        nonfinite = ~np.all(np.isfinite(d[name]), axis=1)
        for i in np.flatnonzero(nonfinite):
            bad_reason.setdefault(int(pid[i]), f"non-finite {name}")
    c = engine.model.container
    pos = d["position"]
    lo, hi = np.array(c.lower), np.array(c.upper)
    top = hi[2] + (c.height if c.open_top else 0.0)
    with np.errstate(invalid="ignore"):
        out = np.any(pos[:, :2] < lo[:2], axis=1) | np.any(pos[:, :2] > hi[:2], axis=1) | \
            (pos[:, 2] < lo[2]) | (pos[:, 2] > top)
    for i in np.flatnonzero(out):
        bad_reason.setdefault(int(pid[i]), f"left the container at {pos[i].tolist()} m")
    fault = engine.fixed_point_fault()
    if fault is not None:
        bad_reason.setdefault(fault, "a contact force or torque beyond the fixed-point range (about 10^6 "
                                     "lightest weights) or not finite")
    if not bad_reason:
        return None
    first = min(bad_reason)
    return first, bad_reason[first]


def overlap_stats(engine, state) -> dict:
    """Overlaps [m] of the current contacts.

    contacts, mean_overlap, max_overlap, mean_overlap_over_diameter: particle-particle (each pair once) and
        particle-wall contacts; mean_diameter [m] of the particles.
    body_contacts, body_mean_overlap, body_max_overlap: particle-body contacts (a sphere whose centre is
        inside a box overlaps it by more than its radius, see ``dem.contact.box_geometry``).
    inside_now: body contacts with the sphere's centre inside the box at this step;
    inside_box_events: such contacts summed over every force evaluation since the engine was made (a bad time
        step or stiffness for the body's speed shows here first)."""
    import taichi as ti
    from dem.packs import Overlaps
    from dem.step import overlap_per_particle
    engine._ensure_bound(state)
    n = max(state.n_particles, 1)
    arrays = {"ov_sum": ti.ndarray(ti.f64, shape=n), "ov_max": ti.ndarray(ti.f64, shape=n),
              "ov_count": ti.ndarray(ti.i32, shape=n), "body_ov_sum": ti.ndarray(ti.f64, shape=n),
              "body_ov_max": ti.ndarray(ti.f64, shape=n), "body_ov_count": ti.ndarray(ti.i32, shape=n),
              "inside_count": ti.ndarray(ti.i32, shape=n)}
    overlap_per_particle(engine._pk, engine._nb, engine._bodies, engine._world, Overlaps(**arrays))
    k = state.n_particles
    host = {name: nd.to_numpy()[:k] for name, nd in arrays.items()}
    total, count = float(np.sum(host["ov_sum"])), int(np.sum(host["ov_count"]))
    b_total, b_count = float(np.sum(host["body_ov_sum"])), int(np.sum(host["body_ov_count"]))
    mean_d = 2.0 * float(np.mean(state.radius.to_numpy()[:k]))
    return {"contacts": count, "mean_overlap": total / count if count else 0.0,
            "max_overlap": float(np.max(host["ov_max"])), "mean_diameter": mean_d,
            "mean_overlap_over_diameter": (total / count / mean_d) if count else 0.0,
            "body_contacts": b_count, "body_mean_overlap": b_total / b_count if b_count else 0.0,
            "body_max_overlap": float(np.max(host["body_ov_max"])), "inside_now": int(np.sum(host["inside_count"])),
            "inside_box_events": engine.inside_box_events}


def memory_bytes_per_particle(engine, state) -> float:
    """Device bytes per particle held by the state and this engine (marginal cost, no runtime baseline), from
    the one accounting in :func:`dem.memory.per_particle_bytes` with the engine's actual list capacity and grid."""
    engine._ensure_bound(state)
    n = max(state.n_particles, 1)
    pair_arrays = getattr(engine, "_pair_arrays", None)
    pairs = pair_arrays["pr_i"].shape[0] / n if pair_arrays is not None else None
    parts = memory.per_particle_bytes(capacity=engine.grid.capacity, cells_per_particle=engine.grid.spec.n_cells / n,
                                      pairs_per_particle=pairs,
                                      n_bodies=state.n_bodies, history=engine.uses_history,
                                      fixed_point=engine.fixed_point_sums)
    return float(sum(parts.values()))
