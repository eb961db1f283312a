"""Swimming speed of the DEM robot: wall time per gait cycle and particle-steps per second (prints JSON).

Two beds:
- ``small``: configs/ci_small.toml's settled bed (from the bed cache), timed over ``--steps`` steps of the gait;
- ``paper``: the paper's robot and medium (the default config: 14.7 cm links, 6 mm spheres, E = 5e7 Pa,
  0.5 Hz) in a bed of ``--paper-particles`` spheres (default 5e5, the paper's size). Settling a bed that size
  takes hours here, so this bed is a simple-cubic lattice of equal spheres at the settled height, spaced 0.1 %
  closer than a diameter (no settling): each sphere touches its 6 lattice neighbours, about as many contacts as
  a settled bed has (5.8 per sphere measured), so it is a stand-in for timing, not for physics.
CPU seconds (all threads) are printed beside wall-clock seconds: on a shared machine they are the steadier
figure. Each is timed after a warm-up (kernel compilation, first neighbour build) over a fraction of a cycle and
extrapolated to a whole cycle: seconds_per_cycle = seconds_per_step * steps_per_cycle.

    python benchmarks/swim_speed.py [--threads 2] [--steps 300] [--paper-particles 500000] [--skip-paper] [--breakdown]
        [--fixed-point]
"""

import argparse
import json
import math
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def lattice_bed(cfg, n_target):
    """Simple-cubic lattice of touching spheres filling a bed of the config's aspect to about n_target spheres."""
    d = cfg.particles.diameter
    spacing = 0.999 * d  # every lattice neighbour in contact
    area_ratio = cfg.bed.length / cfg.bed.width
    depth = cfg.bed.depth
    layers = int(depth / spacing)
    per_layer = n_target / layers
    ny = int(math.sqrt(per_layer / area_ratio))
    nx = int(per_layer / ny)
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(layers), indexing="ij")
    pos = (np.stack([ix, iy, iz], -1).reshape(-1, 3) + 0.5) * spacing
    n = len(pos)
    r = np.full(n, 0.5 * d)
    mass = cfg.particles.density * 4 / 3 * np.pi * r**3
    particles = {"position": pos, "velocity": np.zeros((n, 3)), "angular_velocity": np.zeros((n, 3)),
                 "radius": r, "mass": mass}
    bed_overrides = {"length": nx * spacing, "width": ny * spacing, "depth": layers * spacing}
    return particles, bed_overrides, layers * spacing


def _timed(parts: dict, key: str, obj, name: str):
    """Wrap obj.name so that its wall time adds up in parts[key]."""
    inner = getattr(obj, name)

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            parts[key] += time.perf_counter() - t
    setattr(obj, name, wrapper)


def time_swim(cfg, bed, steps, warmup, breakdown=False):
    from dem.simulation import Simulation
    from validation.runs.swim import prepare_fresh, swim_model_and_schedule

    model, schedule = swim_model_and_schedule(cfg)
    engine, state, coupling, info = prepare_fresh(cfg, bed, model, schedule)
    parts = dict.fromkeys(("coupling", "wrench_download", "pose_upload", "advance_and_set"), 0.0)
    if breakdown:  # the coupling observer's parts (validation.runs.swim.RobotCoupling), timed in place
        _timed(parts, "coupling", coupling, "observe")
        _timed(parts, "advance_and_set", coupling, "_advance_and_set")
        _timed(parts, "wrench_download", engine, "body_wrenches")
        _timed(parts, "pose_upload", engine, "set_bodies")
    sim = Simulation(engine, state, observers=[coupling], progress=None, health_every=1000)
    sim.run(warmup)
    for k in parts:
        parts[k] = 0.0
    t, c = time.perf_counter(), time.process_time()
    sim.run(steps)
    seconds, cpu = time.perf_counter() - t, time.process_time() - c
    per_step = seconds / steps
    extra = {}
    if breakdown:
        extra = {"ms_per_step": {"all": 1e3 * per_step, "engine": 1e3 * (seconds - parts["coupling"]) / steps,
                                 **{k: 1e3 * v / steps for k, v in parts.items()},
                                 "robot_dynamics": 1e3 * (parts["advance_and_set"] - parts["pose_upload"]) / steps}}
    return {"particles": state.n_particles, "steps_timed": steps, "seconds_per_step": per_step,
            "cpu_seconds_per_step": cpu / steps, "particle_steps_per_cpu_s": state.n_particles * steps / cpu,
            "load_average_1min": os.getloadavg()[0],
            "particle_steps_per_s": state.n_particles / per_step, "steps_per_cycle": schedule.steps_per_cycle,
            "dt": schedule.dt, "seconds_per_cycle": per_step * schedule.steps_per_cycle,
            "hours_per_cycle": per_step * schedule.steps_per_cycle / 3600, **extra}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--paper-particles", type=int, default=500_000)
    p.add_argument("--skip-paper", action="store_true")
    p.add_argument("--keep-awake", action="store_true", help="one idle-priority busy loop per core meanwhile")
    p.add_argument("--fixed-point", action="store_true", help="the timed swims sum contacts in 64-bit fixed point "
                   "(run.contact_sums = 'fixed_point'; the cached bed is settled without)")
    p.add_argument("--breakdown", action="store_true",
                   help="also time the coupling's parts (ms per step: engine, coupling, wrench download, pose "
                        "upload, robot dynamics)")
    args = p.parse_args()

    from dem import runtime
    from validation.config import load_config, parse_overrides
    from validation.runs.medium import settled_bed

    runtime.init("cpu", threads=args.threads)
    if args.keep_awake:
        runtime.keep_cores_awake()
    out = {"threads": args.threads, "keep_awake": args.keep_awake, "fixed_point_sums": args.fixed_point}
    sums = "fixed_point" if args.fixed_point else "gather"    # run.contact_sums of the timed swims
    small = load_config(ROOT / "configs" / "ci_small.toml",
                        parse_overrides([f"run.threads={args.threads}", f"run.contact_sums='{sums}'"]))
    bed, _ = settled_bed(small)                         # settled with the gather either way (the same bed key)
    out["small"] = time_swim(small, bed, args.steps, args.warmup, args.breakdown)
    if not args.skip_paper:
        paper = load_config(None, parse_overrides(["run.resettle_time=0.0"]))
        particles, bed_dims, surface = lattice_bed(paper, args.paper_particles)
        paper = load_config(None, {"bed": dict(bed_dims, polydispersity=0.0),
                                   "run": {"resettle_time": 0.0, "contact_sums": sums}})
        lattice = SimpleNamespace(particles=particles, info={"surface_height": surface})
        out["paper_lattice"] = time_swim(paper, lattice, max(20, args.steps // 10), args.warmup)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
