"""DEM throughput: particle-steps per second of our engine on a settled bed, optionally beside LAMMPS.

    python benchmarks/dem_throughput.py --particles 100000 --threads 2 --steps 2000 --json [--vs-lammps]

The bed (REFERENCE.md section 6 medium): N spheres of d = 6 mm +- 2 % (uniform), rho = 1060 kg/m^3,
E = 5e7 Pa, nu = 0.3, e = 0.5 (Tsuji damping), mu = 0.1 particle-particle and particle-wall, Coulomb
friction without history (x_gamma_t = 1), gravity 9.81 m/s^2, dt = 1e-5 s, in an open box whose square
footprint is chosen so that the settled bed is about 0.105 m deep (the box is taller, to hold the loose
fill). It is settled once (``dem.bed.build_bed``) and then taken from the bed cache
(``--cache-dir``, default ``$SANDSWIM_CACHE/beds`` or ``~/.cache/sandswim/beds``).

Timing: ``--warmup`` steps (kernel compilation, first neighbour build), then ``--steps`` steps timed
with a wall clock around ``engine.step`` (synchronised). particle_steps_per_s = N * steps / seconds.
Also reported: the process CPU time of the timed steps and particle_steps_per_cpu_s (for LAMMPS from
its "% CPU use" line), and the 1-minute load average: on a shared machine the wall-clock figures
drop with the load, the per-CPU-second ones much less.

Memory: ``memory_bytes_per_particle`` is the marginal resident memory per particle, measured as the
difference of the resident set size (VmRSS) of two fresh, spawned processes that each load the bed
(all N particles, and the N/2 lowest ones), build the engine and take 20 steps, divided by N/2; the
runtime's fixed baseline cancels. ``field_bytes_per_particle`` is the engine's own count of its
arrays (``dem.diagnostics.memory_bytes_per_particle``).

LAMMPS (``--vs-lammps``, needs ``lmp`` on PATH, e.g. Debian's ``lammps`` package; never needed by
the tests): the same bed is written to a LAMMPS data file and run with ``benchmarks/lammps/
bed_throughput.in``: ``pair_style granular`` with ``hertz/material E e nu tangential linear_nohistory
x_gamma_t mu damping tsuji``, ``fix wall/gran`` with the same model for the floor and side walls,
``fix nve/sphere``, the same dt and the same neighbour skin, ``--threads`` MPI ranks (``mpirun``;
the Debian build has no OPENMP package). LAMMPS 20220106's ``fix wall/gran hertz/material`` takes
E* = E / (2 (1 - nu)) against a wall (its source; confirmed by the resting overlap of one sphere)
where we (and REFERENCE.md) use E / (1 - nu^2); the wall is therefore given E_wall = 2 E / (1 + nu) so
that both codes have the same wall stiffness. The timed figure is LAMMPS's own "Loop time" of the
timed run.

Measured 2026-12-15 09:15-09:21 UTC on the 2-core development machine kept quiet (1-min load 0.9-1.6, i.e.
only this benchmark), ENGINE_VERSION 4, settled beds from the cache (packing 0.625, 46 500 settle steps for
20k), both codes in one run on the same bed, the same skin (0.92 mm) and the same list (ours 8.78 / 8.95 entries
per particle, LAMMPS 4.39 / 4.47 half-list neighbours per atom at 20k / 100k), the same neighbour builds (4 in
2000 steps at 20k, 1 in 1000 at 100k); two runs each (M particle-steps/s, wall; ratio wall, CPU):

    20k,  1 thread / rank:   ours 3.09, 3.02   LAMMPS 6.08, 5.90   ratio 0.51, 0.51  (CPU 0.52, 0.52)
    20k,  2 threads / ranks: ours 4.40, 4.59   LAMMPS 8.78, 12.0   ratio 0.50, 0.38  (CPU 0.70, 0.54)
    100k, 1 thread / rank:   ours 3.93, 3.53   LAMMPS 5.08, 4.98   ratio 0.77, 0.71  (CPU 0.78, 0.71)
    100k, 2 threads / ranks: ours 5.31, 6.11   LAMMPS 8.50, 11.1   ratio 0.63, 0.55  (CPU 0.73, 0.63)

The 2026-12-12 record (about level per CPU second at 100k) was taken at load 2.4-3.8 and an older engine; on a
quiet machine the issue-9 table (ratio 0.58 / 0.57) is the one that holds.  These figures are of the engine
before pair-once (0677ae5; 20k, 1 thread, same-machine A/B: 1.3-1.6x more particle-steps per CPU second after
it); after it, at load 3.4-3.7: ratio 0.91 (20k, 1), 1.03 (100k, 1), 1.39 (20k, 2) - not quiet figures. Marginal memory 408 B/particle
(RSS, 20k vs 10k), 408 B/particle by field count (915 by field count with the pair list of 0677ae5). Where the time goes: ``benchmarks/dem_step_speed.py``
(passes) and ``benchmarks/pair_designs.py`` (pair-once designs, floors); the README's benchmark section.

Large beds (``--tile K``): settling 4e5 spheres would take about 2 hours here, so the N-sphere bed is built from
K x K copies of the settled N / K^2 bed side by side (``tile_bed``; the footprint grows as sqrt(N), so they fill
the box exactly) and timed without further settling; contacts per particle are printed to compare. Measured
2026-12-15 10:41-10:44 UTC, quiet (1-min load 0.7 / 1.1), engine e915e18, 400k = 2 x 2 tiles of the cached 100k
bed, 500 steps, one run each: 1 thread ours 3.92 M particle-steps/s vs LAMMPS 4.00, ratio 0.98 (CPU 0.98);
2 threads / ranks 7.07 vs 7.83, ratio 0.90 (CPU 0.99); 5.39 contacts and 8.97 list entries per particle
(100k: 8.95). Per particle-step our cost is flat: 3.80 (20k), 4.60 (100k), 3.92 (400k) M per second at
1 thread (the 20k and 100k figures are from the README's quiet run of the same engine, 10:10 UTC).

``--unsettled`` times the raw random fill instead of a settled bed (smoke tests only: a falling
fill has fewer contacts than a bed, so its numbers are not comparable).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from dem import bed as bedmod  # noqa: E402  (numpy-only imports; Taichi starts in main)
from dem import diagnostics  # noqa: E402

LAMMPS_INPUT = Path(__file__).resolve().parent / "lammps" / "bed_throughput.in"
BED_DEPTH = 0.105
RADIUS = 0.003
DT = 1e-5
FRICTION = 0.1
X_GAMMA_T = 1.0


def benchmark_bed(n_particles: int, seed: int = 0):
    """(model, spec) of the benchmark bed of ``n_particles`` spheres."""
    spec = bedmod.BedSpec(n_particles=n_particles, radius=RADIUS, polydispersity=0.02, seed=seed)
    side = bedmod.footprint_for(n_particles, BED_DEPTH, RADIUS)
    side = max(side, 6 * 2 * RADIUS * 1.02)  # at least a few diameters across, for tiny test beds
    height = bedmod.container_height_for(spec, side * side, BED_DEPTH)
    # tsuji_alpha="polynomial" in every ContactLaw: this benchmark is compared with LAMMPS (``damping tsuji``,
    # bed_throughput.in), which uses the Tsuji polynomial; the engine's default ("exact") damps differently.
    model = bedmod.plastic_sphere_model((side, side), height, dt=DT, friction=FRICTION, tsuji_alpha="polynomial")
    return model, spec


def cached_bed(n_particles: int, seed: int = 0, hint: str = "") -> tuple:
    """(model, host particle arrays) of the settled benchmark bed from the bed cache, for the benchmarks that time
    parts of a step (dem_step_speed, pair_designs, precision_probe); exits with a message if it is not cached."""
    model, spec = benchmark_bed(n_particles, seed)
    cache = bedmod.BedCache(bedmod.default_cache_dir())
    model_json = bedmod.settling_model_json(model)
    key = bedmod.bed_key(spec, model_json)
    if not cache.path(key).exists():
        raise SystemExit(f"no cached settled bed for {n_particles} particles (key {key}): run "
                         f"benchmarks/dem_throughput.py --particles {n_particles} once{hint}")
    return model, bedmod.load_bed(cache.path(key), model_json=model_json, spec=spec).particles


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--particles", type=int, required=True, help="number of spheres N (>= 10)")
    p.add_argument("--threads", type=int, default=1, help="CPU threads (and LAMMPS MPI ranks)")
    p.add_argument("--steps", type=int, default=1000, help="timed steps")
    p.add_argument("--warmup", type=int, default=50, help="untimed steps before timing")
    p.add_argument("--arch", default="cpu", help="Taichi arch (cpu, cuda, vulkan, ...)")
    p.add_argument("--seed", type=int, default=0, help="bed fill seed")
    p.add_argument("--cache-dir", default=None, help="bed cache directory")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--vs-lammps", action="store_true", help="also run the bed in LAMMPS (needs lmp)")
    p.add_argument("--lammps-ranks", type=int, default=None, help="LAMMPS MPI ranks (default --threads)")
    p.add_argument("--no-memory", action="store_true", help="skip the two-process memory measurement")
    p.add_argument("--unsettled", action="store_true", help="time the raw fill (smoke tests only)")
    p.add_argument("--tile", type=int, default=1,
                   help="build the bed from K x K copies of the settled N/K^2 bed (large beds; default 1)")
    p.add_argument("--keep-lammps-dir", default=None, help="write the LAMMPS files here and keep them")
    p.add_argument("--keep-awake", action="store_true", help="one idle-priority busy loop per core meanwhile "
                   "(dem.runtime.keep_cores_awake; the load average then counts them)")
    p.add_argument("--fixed-point", action="store_true", help="sum the contacts in 64-bit fixed point "
                   "(Engine.fixed_point_sums, issue 9's candidate; not the default)")
    p.add_argument("--memory-probe", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.particles < 10:
        p.error(f"--particles = {args.particles}: allowed >= 10")
    if args.threads < 1:
        p.error(f"--threads = {args.threads}: allowed >= 1")
    if args.steps < 1 or args.warmup < 0:
        p.error("--steps must be >= 1 and --warmup >= 0")
    if args.tile < 1 or args.particles % (args.tile * args.tile):
        p.error(f"--tile = {args.tile}: allowed >= 1 with --particles divisible by tile^2")
    if args.tile > 1 and args.unsettled:
        p.error("--tile needs a settled bed: drop --unsettled")
    if args.vs_lammps and shutil.which("lmp") is None:
        p.error("--vs-lammps needs the LAMMPS binary 'lmp' on PATH (Debian: apt-get install lammps)")
    if args.cache_dir is not None:
        bedmod.ensure_writable_dir(args.cache_dir, what="--cache-dir")
    return args


def get_bed(args, model, spec):
    """Host particle arrays (by particle_id) of the settled bed (or the raw fill)."""
    if args.unsettled:
        particles, _ = bedmod.fill_particles(model, spec)
        return particles, {"settled": False}
    t0 = time.perf_counter()

    def report(step: int, ke_ratio: float) -> None:  # settling can take minutes: say so on a terminal
        if sys.stderr.isatty():
            print(f"\rsettling the bed: step {step}, kinetic energy / threshold {ke_ratio:.3g}   ",
                  end="", file=sys.stderr, flush=True)

    bed, from_cache = bedmod.build_bed(model, spec, cache=args.cache_dir or True, progress=report)
    return bed.particles, {"settled": True, "from_cache": from_cache, "bed_key": bed.key,
                           "bed_seconds": time.perf_counter() - t0,
                           "packing_fraction": bed.info.get("packing_fraction"),
                           "settle_steps": bed.info.get("settle_steps")}


def tile_bed(tile_particles: dict, tile_model, k: int) -> dict:
    """k x k copies of a settled bed side by side: the bed of ``benchmark_bed(k*k*n)`` without settling it.

    The footprint side of the benchmark bed grows as sqrt(N) (``dem.bed.footprint_for``), so k^2 tiles of a
    settled N/k^2 bed fill the N bed's box exactly. A copy touches its neighbour where the tile had a side wall
    (a wall-packed seam: overlaps there are the wall's, a little larger than the bulk's); contacts per particle
    and the overlap are printed with the timing, to compare with the untiled beds.
    """
    side = tile_model.container.upper[0] - tile_model.container.lower[0]
    copies = []
    for ix in range(k):
        for iy in range(k):
            shifted = {key: np.array(v, copy=True) for key, v in tile_particles.items()}
            shifted["position"][:, 0] += ix * side
            shifted["position"][:, 1] += iy * side
            copies.append(shifted)
    out = {key: np.ascontiguousarray(np.concatenate([c[key] for c in copies])) for key in tile_particles}
    out["particle_id"] = np.arange(len(out["position"]), dtype=np.int32)
    return out


def subset_lowest(particles: dict, n: int) -> dict:
    """The n particles with the lowest centres (a valid smaller bed), ids renumbered 0..n-1."""
    keep = np.sort(np.argsort(particles["position"][:, 2], kind="stable")[:n])
    out = {k: np.ascontiguousarray(v[keep]) for k, v in particles.items()}
    out["particle_id"] = np.arange(n, dtype=np.int32)
    return out


def time_engine(model, particles, warmup: int, steps: int, fixed_point_sums: bool = False) -> dict:
    import taichi as ti

    engine, state = bedmod.make_engine_and_state(model, particles, fixed_point_sums)
    engine.step(state, warmup)
    ti.sync()
    rebuilds0 = engine.rebuilds
    t0, c0 = time.perf_counter(), time.process_time()
    engine.step(state, steps)
    ti.sync()
    seconds = time.perf_counter() - t0
    cpu_seconds = time.process_time() - c0
    problem = diagnostics.health(engine, state)
    if problem is not None:
        raise RuntimeError(f"benchmark bed blew up: particle {problem[0]}: {problem[1]}")
    n = state.n_particles
    overlap = diagnostics.overlap_stats(engine, state)
    return {"seconds": seconds, "particle_steps_per_s": n * steps / seconds,
            "cpu_seconds": cpu_seconds, "particle_steps_per_cpu_s": n * steps / cpu_seconds,
            "field_bytes_per_particle": diagnostics.memory_bytes_per_particle(engine, state),
            "neighbour_rebuilds": engine.rebuilds - rebuilds0,
            "mean_list_entries": float(engine.grid.neighbour_count.to_numpy()[:n].mean()),
            "contacts_per_particle": 2.0 * overlap["contacts"] / n,  # pairs and walls, each pair once
            "mean_overlap_over_diameter": overlap["mean_overlap_over_diameter"]}


def rss_bytes() -> int:
    from dem.memory import resident_bytes
    rss = resident_bytes()
    if rss is None:
        raise RuntimeError("no VmRSS in /proc/self/status")
    return rss


def memory_probe(args) -> None:
    """Child process: load the bed, keep ``args.memory_probe`` particles, step, print RSS."""
    import gc

    from dem import runtime
    runtime.init(args.arch, threads=args.threads)
    model, spec = benchmark_bed(args.particles, args.seed)
    particles, _ = get_bed(args, model, spec)
    particles = subset_lowest(particles, args.memory_probe)
    engine, state = bedmod.make_engine_and_state(model, particles, args.fixed_point)
    del particles
    engine.step(state, 20)
    gc.collect()
    print(json.dumps({"n": state.n_particles, "rss_bytes": rss_bytes()}))


def measure_memory(args) -> dict:
    """Marginal RSS per particle from two spawned probe processes (N and N/2)."""
    results = {}
    for n in (args.particles, args.particles // 2):
        cmd = [sys.executable, str(Path(__file__).resolve()), "--particles", str(args.particles),
               "--threads", str(args.threads), "--arch", args.arch, "--seed", str(args.seed),
               "--memory-probe", str(n), "--steps", "1"] + (["--fixed-point"] if args.fixed_point else [])
        if args.cache_dir:
            cmd += ["--cache-dir", args.cache_dir]
        if args.unsettled:
            cmd.append("--unsettled")
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            raise RuntimeError(f"memory probe failed: {out.stderr[-2000:]}")
        results[n] = json.loads(out.stdout.strip().splitlines()[-1])["rss_bytes"]
    n_full, n_half = args.particles, args.particles // 2
    return {"memory_bytes_per_particle": (results[n_full] - results[n_half]) / (n_full - n_half),
            "rss_bytes": {str(k): v for k, v in results.items()}}


# ------------------------------------------------------------------------------------------ LAMMPS
def write_lammps_data(path: Path, particles: dict, model) -> None:
    """LAMMPS data file, atom_style sphere: id type diameter density x y z; Velocities: v, omega."""
    pos, rad, mass = particles["position"], particles["radius"], particles["mass"]
    density = mass / (4.0 / 3.0 * np.pi * rad**3)
    c = model.container
    top = max(float(np.max(pos[:, 2] + rad)) + 4 * float(rad.max()), c.lower[2] + 1e-3)
    ids = np.arange(1, len(pos) + 1)
    lines = ["LAMMPS data file: sandswim benchmark bed", "", f"{len(pos)} atoms", "1 atom types", "",
             f"{float(c.lower[0])!r} {float(c.upper[0])!r} xlo xhi",
             f"{float(c.lower[1])!r} {float(c.upper[1])!r} ylo yhi",
             f"{float(c.lower[2])!r} {float(top)!r} zlo zhi", "", "Atoms # sphere", ""]
    # repr of Python floats round-trips exactly, so LAMMPS reads the very same bed.
    atoms = np.column_stack([2 * rad, density, pos]).tolist()
    body = "\n".join(f"{i} 1 " + " ".join(map(repr, row)) for i, row in zip(ids.tolist(), atoms))
    vel = np.column_stack([particles["velocity"], particles["angular_velocity"]]).tolist()
    vbody = "\n".join(f"{i} " + " ".join(map(repr, row)) for i, row in zip(ids.tolist(), vel))
    path.write_text("\n".join(lines) + "\n" + body + "\n\nVelocities\n\n" + vbody + "\n")


def lammps_command(data: Path, model, skin: float, warmup: int, steps: int, ranks: int) -> list[str]:
    m = model.material
    e_wall = 2.0 * m.youngs_modulus / (1.0 + m.poisson_ratio)  # see the module docstring
    c = model.container
    variables = {"data": str(data), "E": m.youngs_modulus, "Ewall": e_wall, "e": m.restitution,
                 "nu": m.poisson_ratio, "xgt": model.particle_particle.x_gamma_t,
                 "mu": model.particle_particle.friction, "muwall": model.particle_wall.friction,
                 "dt": model.dt, "skin": skin, "xlo": c.lower[0], "xhi": c.upper[0], "ylo": c.lower[1],
                 "yhi": c.upper[1], "zlo": c.lower[2], "warmup": warmup, "steps": steps}
    cmd = ["lmp", "-in", str(LAMMPS_INPUT), "-log", "none"]
    for k, v in variables.items():
        cmd += ["-var", k, repr(v) if isinstance(v, float) else str(v)]
    if ranks > 1:
        mpirun = ["mpirun", "-np", str(ranks), "--bind-to", "core"]
        if os.geteuid() == 0:
            mpirun.insert(1, "--allow-run-as-root")
        cmd = mpirun + cmd
    return cmd


LOOP_TIME = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
CPU_USE = re.compile(r"([0-9.]+)% CPU use with (\d+) MPI tasks")
NEIGH_BUILDS = re.compile(r"Neighbor list builds = (\d+)")
AVE_NEIGHS = re.compile(r"Ave neighs/atom = ([0-9.eE+-]+)")


def run_lammps(particles: dict, model, skin: float, warmup: int, steps: int, ranks: int,
               keep_dir: str | None) -> dict:
    workdir = Path(keep_dir) if keep_dir else Path(tempfile.mkdtemp(prefix="sandswim-lammps-"))
    workdir.mkdir(parents=True, exist_ok=True)
    data = workdir / "bed.data"
    write_lammps_data(data, particles, model)
    cmd = lammps_command(data, model, skin, warmup, steps, ranks)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=workdir, env=env, check=False)
    (workdir / "lammps.out").write_text(out.stdout + out.stderr)
    if out.returncode != 0:
        raise RuntimeError(f"LAMMPS failed ({out.returncode}): {(out.stdout + out.stderr)[-3000:]}")
    loops = LOOP_TIME.findall(out.stdout)
    if len(loops) < 2:
        raise RuntimeError(f"no timed LAMMPS run found in its output: {out.stdout[-2000:]}")
    seconds, procs, nsteps, atoms = loops[-1]
    seconds, atoms, nsteps = float(seconds), int(atoms), int(nsteps)
    if atoms != len(particles["position"]):
        raise RuntimeError(f"LAMMPS lost atoms: {atoms} of {len(particles['position'])} remain")
    if not keep_dir:
        shutil.rmtree(workdir, ignore_errors=True)
    result = {"particle_steps_per_s": atoms * nsteps / seconds, "seconds": seconds, "ranks": int(procs),
              "steps": nsteps, "command": " ".join(cmd)}
    builds = NEIGH_BUILDS.findall(out.stdout)
    if builds:  # of the timed run (the last "run")
        result["neighbour_rebuilds"] = int(builds[-1])
    neighs = AVE_NEIGHS.findall(out.stdout)
    if neighs:  # half list (each pair once): twice this is our full list's mean length
        result["ave_neighs_per_atom_half_list"] = float(neighs[-1])
    cpu = CPU_USE.findall(out.stdout)
    if cpu:  # LAMMPS's own "% CPU use" (per task) of the timed run
        percent, tasks = float(cpu[-1][0]), int(cpu[-1][1])
        result["cpu_seconds"] = seconds * percent / 100.0 * tasks
        result["particle_steps_per_cpu_s"] = atoms * nsteps / max(result["cpu_seconds"], 1e-12)
    return result


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.memory_probe is not None:
        memory_probe(args)
        return 0
    from dem import runtime
    runtime.init(args.arch, threads=args.threads)
    if args.keep_awake:
        runtime.keep_cores_awake()
    model, spec = benchmark_bed(args.particles, args.seed)
    if args.tile > 1:
        tile_model, tile_spec = benchmark_bed(args.particles // args.tile**2, args.seed)
        tile_side = tile_model.container.upper[0] - tile_model.container.lower[0]
        if abs(args.tile * tile_side - (model.container.upper[0] - model.container.lower[0])) > 1e-9:
            raise SystemExit(f"--tile {args.tile}: the {args.particles // args.tile**2}-sphere bed is at the "
                             "tiny-bed minimum footprint; tiles would not fill the box (use more particles)")
        tile_particles, bed_info = get_bed(args, tile_model, tile_spec)
        particles = tile_bed(tile_particles, tile_model, args.tile)
        bed_info = {**bed_info, "tiled_from": args.particles // args.tile**2, "tile": args.tile}
    else:
        particles, bed_info = get_bed(args, model, spec)
    timing = time_engine(model, particles, args.warmup, args.steps, args.fixed_point)
    result = {"particles": args.particles, "threads": args.threads, "keep_awake": args.keep_awake,
              "fixed_point_sums": args.fixed_point,
              "particle_steps_per_s": timing["particle_steps_per_s"],
              "memory_bytes_per_particle": None,
              "field_bytes_per_particle": timing["field_bytes_per_particle"],
              "steps": args.steps, "warmup": args.warmup, "seconds": timing["seconds"],
              "cpu_seconds": timing["cpu_seconds"],
              "particle_steps_per_cpu_s": timing["particle_steps_per_cpu_s"],
              "load_average_1min": os.getloadavg()[0],
              "arch": args.arch, "dt": DT, "footprint_m": model.container.upper[0],
              "neighbour_rebuilds": timing["neighbour_rebuilds"],
              "mean_list_entries": timing["mean_list_entries"],
              "mean_overlap_over_diameter": timing["mean_overlap_over_diameter"],
              "contacts_per_particle": timing["contacts_per_particle"], **bed_info}
    if not args.no_memory:
        result.update(measure_memory(args))
    if args.vs_lammps:
        skin = 0.15 * 2.0 * float(particles["radius"].max())  # dem.step.Capacities default
        lmp = run_lammps(particles, model, skin, args.warmup, args.steps,
                         args.lammps_ranks or args.threads, args.keep_lammps_dir)
        result["lammps"] = lmp
        result["ratio_vs_lammps"] = result["particle_steps_per_s"] / lmp["particle_steps_per_s"]
        if "particle_steps_per_cpu_s" in lmp:
            result["cpu_ratio_vs_lammps"] = (result["particle_steps_per_cpu_s"]
                                             / lmp["particle_steps_per_cpu_s"])
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.particles} particles, {args.threads} threads: "
              f"{result['particle_steps_per_s']:.4g} particle-steps/s")
        if result["memory_bytes_per_particle"] is not None:
            print(f"marginal memory {result['memory_bytes_per_particle']:.0f} B/particle "
                  f"(field count {result['field_bytes_per_particle']:.0f} B/particle)")
        if args.vs_lammps:
            print(f"LAMMPS ({result['lammps']['ranks']} ranks): "
                  f"{result['lammps']['particle_steps_per_s']:.4g} particle-steps/s; ratio "
                  f"{result['ratio_vs_lammps']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
