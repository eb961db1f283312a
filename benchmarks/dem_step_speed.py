"""Speed of the DEM core step, with a breakdown of where the time goes.

    python benchmarks/dem_step_speed.py --particles 100000 --threads 2 --steps 200 [--bed cache|fcc]
                                        [--tangential mindlin] [--two-sided]

--bed cache (default when available): the settled benchmark bed of ``benchmarks/dem_throughput.py`` from the bed
    cache (d = 6 mm +- 2 %, rho = 1060, E = 5e7, nu = 0.3, e = 0.5, mu = 0.1, dt = 1e-5, ~0.105 m deep);
    it is NOT settled here (use dem_throughput.py once to fill the cache).
--bed fcc: a dense packing made on the spot: spheres (+- 2 % radii) on a face-centred cubic lattice with
    nearest-neighbour spacing 2.04 R_mean, in a box of the same footprint rule, let fall for ``--warmup`` steps
    under gravity.  About 12 neighbours per sphere in the Verlet list (a settled bed has fewer contacts): a
    pessimistic stand-in.
--tangential: the tangential law of the particle-particle and particle-wall contacts (default the bed's,
    coulomb_nohistory); with mindlin / mindlin_rescale the --warmup steps also build the contact histories.
--two-sided: time the engine's reference evaluation (``Engine.two_sided``: every contact evaluated by both
    its spheres) instead of the pair pass, for an A/B in one tree.

Prints one JSON object: particle_steps_per_s of ``Engine.step`` (wall clock) and particle_steps_per_cpu_s (process
CPU time, all threads: on a machine shared with other jobs this is the steadier figure; with T threads and no
contention the wall-clock rate is about T times it when the step scales), the 1-minute load average, the
seconds per step of its parts
(kick+drift pass, force pass (also in process CPU seconds), neighbour rebuild + reorder), the mean Verlet-list length, rebuilds, and the
engine's own count of device bytes per particle.
"""

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))


def fcc_particles(n, radius=0.003, depth=0.105, seed=0):
    spacing = 2.04 * radius
    a = spacing * math.sqrt(2.0)                       # cubic cell edge, 4 spheres per cell
    layers = max(int(depth / (a / 2)), 1)
    per_layer = n / layers
    side = math.sqrt(per_layer / 2.0) * a               # 2 spheres per (a x a) per half-cell layer
    cells = max(int(math.ceil(side / a)), 1)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    idx = np.stack(np.meshgrid(np.arange(cells), np.arange(cells), np.arange(layers // 2 + 2), indexing="ij"),
                   -1).reshape(-1, 3)
    pos = ((idx[:, None, :] + base[None]) * a).reshape(-1, 3)
    pos = pos[np.lexsort((pos[:, 0], pos[:, 1], pos[:, 2]))][:n] + 1.02 * radius
    rng = np.random.default_rng(seed)
    rad = radius * rng.uniform(0.98, 1.02, pos.shape[0])
    upper = (cells * a + 0.5 * radius, cells * a + 0.5 * radius, pos[:, 2].max() + 0.05)
    return pos, rad, upper


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--particles", type=int, default=100_000)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--arch", default="cpu")
    p.add_argument("--bed", choices=("cache", "fcc"), default="cache")
    p.add_argument("--tangential", choices=("coulomb_nohistory", "mindlin", "mindlin_rescale"), default=None)
    p.add_argument("--two-sided", action="store_true")
    p.add_argument("--keep-awake", action="store_true", help="one idle-priority busy loop per core meanwhile")
    args = p.parse_args()

    from dem import runtime
    runtime.init(args.arch, threads=args.threads)
    if args.keep_awake:
        runtime.keep_cores_awake()
    import taichi as ti

    from dem.model import Container, ContactLaw, Material, Model
    from dem.state import ParticleArrays, State
    from dem import diagnostics
    from dem.step import Engine, kick_drift

    if args.bed == "cache":
        from dem_throughput import cached_bed
        model, parts = cached_bed(args.particles, hint=", or use --bed fcc")
        pa = ParticleArrays(position=parts["position"], radius=parts["radius"], mass=parts["mass"],
                            velocity=parts.get("velocity"), angular_velocity=parts.get("angular_velocity"),
                            particle_id=parts.get("particle_id"))
    else:
        pos, rad, upper = fcc_particles(args.particles)
        model = Model(material=Material(5e7, 0.3, 1060.0, 0.5), particle_particle=ContactLaw(friction=0.1),
                      particle_wall=ContactLaw(friction=0.1), particle_body=ContactLaw(friction=0.4),
                      container=Container((0, 0, 0), upper), dt=1e-5)
        pa = ParticleArrays.from_density(pos, rad, 1060.0)
    if args.tangential is not None:
        from dataclasses import replace
        model = model.replace(particle_particle=replace(model.particle_particle, tangential=args.tangential),
                              particle_wall=replace(model.particle_wall, tangential=args.tangential))
    state = State.from_particles(pa)
    engine = Engine(model)
    engine.two_sided = args.two_sided
    t0 = time.perf_counter()
    engine.prepare(state)
    engine.step(state, args.warmup)
    ti.sync()
    setup = time.perf_counter() - t0
    r0 = engine.rebuilds
    c0 = time.process_time()
    t0 = time.perf_counter()
    engine.step(state, args.steps)
    ti.sync()
    total = time.perf_counter() - t0
    cpu_total = time.process_time() - c0
    rebuilds = engine.rebuilds - r0
    n = state.n_particles

    def timed(fn, reps):
        """(wall, process CPU) seconds per call."""
        fn()
        ti.sync()
        t, c = time.perf_counter(), time.process_time()
        for _ in range(reps):
            fn()
        ti.sync()
        return (time.perf_counter() - t) / reps, (time.process_time() - c) / reps

    reps = max(args.steps // 4, 5)
    force_s, force_cpu_s = timed(lambda: engine._forces(state), reps)
    drift_s, _ = timed(lambda: kick_drift(engine._pk, state.position_at_build, 0.0, 2, False), reps)
    rebuild_s, _ = timed(lambda: engine._rebuild(state), max(reps // 5, 3))
    counts = engine.grid.neighbour_count.to_numpy()[:n]
    stats = diagnostics.overlap_stats(engine, state)
    print(json.dumps({
        "particles": n, "threads": args.threads, "keep_awake": args.keep_awake, "arch": runtime.settings()["actual_arch"], "bed": args.bed,
        "tangential": model.particle_particle.tangential, "two_sided": args.two_sided,
        "steps": args.steps, "seconds": total, "particle_steps_per_s": n * args.steps / total,
        "seconds_per_step": total / args.steps, "cpu_seconds": cpu_total,
        "particle_steps_per_cpu_s": n * args.steps / cpu_total,
        "load_average_1min": os.getloadavg()[0], "force_pass_s": force_s, "force_pass_cpu_s": force_cpu_s,
        "kick_drift_pass_s": drift_s,
        "rebuild_s": rebuild_s, "rebuilds_in_timed_steps": rebuilds,
        "mean_verlet_neighbours": float(counts.mean()), "contacts_per_particle": 2 * stats["contacts"] / n,
        "mean_overlap_over_diameter": stats["mean_overlap_over_diameter"],
        "engine_bytes_per_particle": diagnostics.memory_bytes_per_particle(engine, state), "setup_s": setup}))


if __name__ == "__main__":
    main()
