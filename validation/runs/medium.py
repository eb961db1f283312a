"""From a run config to the DEM medium: the model, the settled bed, and burying rigid boxes in it.

Coordinates: the bed's open box spans [0, length] x [0, width] x [0, container height] (z up); the settled free
surface is measured (``SettledBed.info['surface_height']``). Bodies (the robot's links, or one link being
dragged) are placed with their top ``burial_depth`` below that surface; particles overlapping a body (with a
small clearance) are removed, then the bed resettles around the held bodies before anything moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dem import diagnostics
from dem.bed import BedSpec, build_bed, container_height_for, particles_for_height
from dem.model import Container, ContactLaw, Material, Model

#: particles closer than this fraction of their radius to a body surface are removed at burial
BURIAL_CLEARANCE = 0.05


def ensure_runtime(cfg) -> dict:
    """Initialise the process's Taichi runtime for the config, or accept the one already running.

    A runtime already started with another thread count is fine: the engine's results do not depend on the
    number of threads (bitwise). Another arch is not, and is an error. ``run.keep_awake`` (CPU only) starts the
    process's idle-priority busy loops (``dem.runtime.keep_cores_awake``).
    """
    from dem import runtime

    if cfg.run.keep_awake and cfg.run.arch == "cpu":
        runtime.keep_cores_awake()
    if not runtime.is_initialised():
        return runtime.init(arch=cfg.run.arch, threads=cfg.run.threads)
    current = runtime.settings()
    if current["arch"] != cfg.run.arch:
        raise RuntimeError(f"this process runs Taichi on {current['arch']!r}; run.arch = {cfg.run.arch!r} needs a "
                           "new process")
    return current


def dem_model(cfg, n_bodies: int = 0, settling: bool = False) -> Model:
    """The DEM model of a config: materials, laws, the open box and the time step (0 = derived). ``settling``:
    the model the bed settles with (particles.settling_restitution, where it is set, for the restitution)."""
    p, b, r = cfg.particles, cfg.bed, cfg.robot
    spec = bed_spec(cfg)
    height = container_height_for(spec, b.length * b.width, b.depth) + b.depth
    restitution = p.settling_restitution if settling and p.settling_restitution is not None else p.restitution
    return Model(material=Material(youngs_modulus=p.youngs_modulus, poisson_ratio=p.poisson_ratio,
                                   density=p.density, restitution=restitution),
                 particle_particle=contact_law(cfg.contact.particle_particle, p.friction),
                 particle_wall=contact_law(cfg.contact.particle_wall, p.wall_friction),
                 particle_body=contact_law(cfg.contact.particle_body, r.friction),
                 container=Container(lower=(0.0, 0.0, 0.0), upper=(b.length, b.width, height), open_top=True),
                 dt=None if cfg.run.dt == 0 else cfg.run.dt)


def contact_law(kind, friction: float) -> ContactLaw:
    """The engine's law of one [contact] sub-table (``validation.config.ContactKindConfig``) and its friction."""
    return ContactLaw(normal=kind.normal, tangential=kind.tangential, friction=friction, x_gamma_t=kind.x_gamma_t,
                      goldman_k=kind.goldman_k, goldman_gn=kind.goldman_gn, tsuji_alpha=kind.tsuji_alpha)


def bed_spec(cfg) -> BedSpec:
    p, b = cfg.particles, cfg.bed
    radius = 0.5 * p.diameter
    n = particles_for_height(b.depth, b.length * b.width, radius)
    return BedSpec(n_particles=n, radius=radius, polydispersity=b.polydispersity, seed=b.seed)


def settled_bed(cfg, cache=True, progress=None):
    """The settled bed of a config (from the bed cache when it is there); returns (bed, from_cache).

    progress: None: a line every ~30 s while a bed settles (``dem.progress.SettleProgress``); False: none; or a
    ``progress(steps, ke_ratio)`` callable."""
    from dem.progress import SettleProgress

    shown = SettleProgress() if progress is None else (progress or None)
    result = build_bed(dem_model(cfg, settling=True), bed_spec(cfg), cache=cache, progress=shown)
    if isinstance(shown, SettleProgress):
        shown.close()
    return result


def box_signed_distance(points, centres, rotations, half_extents):
    """Signed distance (B, N) from points (N, 3) to oriented boxes (B,): negative inside."""
    local = np.einsum("bji,bnj->bni", rotations, points[None, :, :] - centres[:, None, :])
    q = np.abs(local) - half_extents[:, None, :]
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(np.max(q, axis=-1), 0.0)
    return outside + inside


def remove_overlapping(particles: dict, centres, rotations, half_extents, clearance=BURIAL_CLEARANCE):
    """Particles (dict of arrays) without those that overlap any box; and how many were removed."""
    pos, rad = particles["position"], particles["radius"]
    dist = box_signed_distance(pos, np.asarray(centres), np.asarray(rotations), np.asarray(half_extents))
    keep = np.all(dist > rad * (1.0 + clearance), axis=0)
    kept = {k: np.asarray(v)[keep] for k, v in particles.items()}
    kept["particle_id"] = np.arange(int(keep.sum()), dtype=np.int32)  # ids stay 0..N-1
    return kept, int((~keep).sum())


@dataclass
class BuriedSetup:
    engine: object
    state: object
    surface_height: float
    removed: int
    bed_info: dict


def make_engine(cfg, model):
    """The engine a run of ``cfg`` steps with (burial, resettling, swim or drag; not the bed's settling):
    ``dem.step.Engine(model)`` summing contacts as run.contact_sums says."""
    from dem.step import Engine

    engine = Engine(model)
    engine.fixed_point_sums = cfg.run.contact_sums == "fixed_point"
    return engine


def bury(cfg, bed, centres, rotations, half_extents, model=None) -> BuriedSetup:
    """The settled ``bed`` with the boxes placed, overlapping particles removed, resettled for run.resettle_time.

    The bodies are held still while the bed resettles; the returned state has its bodies set at rest.
    ``model`` defaults to :func:`dem_model` of the config (pass one to fix the time step). Needs
    ``dem.runtime.init`` first.
    """
    from dem.state import ParticleArrays, State

    particles = {k: bed.particles[k] for k in ("position", "velocity", "angular_velocity", "radius", "mass")}
    kept, removed = remove_overlapping(particles, centres, rotations, half_extents)
    arrays = ParticleArrays(position=kept["position"], radius=kept["radius"], mass=kept["mass"],
                            velocity=np.zeros_like(kept["velocity"]),
                            angular_velocity=np.zeros_like(kept["angular_velocity"]),
                            particle_id=kept["particle_id"])
    n_bodies = len(half_extents)
    model = dem_model(cfg, n_bodies) if model is None else model
    state = State.from_particles(arrays, body_half_extents=np.asarray(half_extents))
    engine = make_engine(cfg, model)
    engine.set_bodies(state, np.asarray(centres), np.asarray(rotations))
    dt = engine.prepare(state)
    n_resettle = int(round(cfg.run.resettle_time / dt))
    if n_resettle:
        engine.step(state, n_resettle)
        problem = diagnostics.health(engine, state)
        if problem is not None:
            raise RuntimeError(f"resettling after burial blew up: particle {problem[0]}: {problem[1]}")
    return BuriedSetup(engine=engine, state=state, surface_height=float(bed.info["surface_height"]),
                       removed=removed, bed_info=dict(bed.info))
