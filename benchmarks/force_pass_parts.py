"""The force pass of a swim's own bed in its two parts, beside the memory traffic they need (issue 9's profile:
what bounds the engine on a large bed).

    python benchmarks/force_pass_parts.py RUN_DIR [--threads 2] [--keep-awake] [--reps 20]

RUN_DIR is a swim's folder with its config.json and a checkpoint.h5 (a run going on, or stopped: e.g.
results/validation/study/runs/<digest>/ on the machine that runs it; copy the two files first if the run is
still writing them). The engine is rebuilt from the checkpoint (the same bed, memory order, Verlet list and
pair list) and, on it:

- ``compute_forces``: the engine's whole force pass (pairs + gather, walls; no bodies), as a step runs it;
- ``compute_forces_fixed_point``: the same with ``Engine.fixed_point_sums`` (a second engine on the same
  checkpoint: each particle's half of its pairs, the sums as 64-bit fixed-point integers by atomics);
- ``pairs``: the pair pass alone (``dem.step.pair_one`` over the pair list: each pair's force and two torques
  into the pair arrays);
- ``gather``: the per-particle pass alone (``dem.step.particle_forces``: gravity, each list entry's pair result
  in list order, the walls);
- ``triad``: a streaming loop a = b + s c over three f64 arrays of 3 x 3 x pairs elements each, the machine's
  attainable memory bandwidth at this thread count (arrays far larger than any cache).

Each part's bytes are a lower bound on its DRAM traffic (every array element read or written once, each
partner's particle data taken as cached, since neighbours are near in memory after the cell sort):
pairs 8 B (pr_i, pr_j) + 72 B (F, T_i, T_j written) per pair + 88 B (x, v, w, r, m) per particle; gather
4 B (entry_pair) + 48 B (the pair's F and one T) per list entry + 4 + 88 + 48 B (count, own data, f and t
written) per particle. ``bound_ms`` = bytes / the triad's bandwidth: how long the part would take if memory
were all it paid for. Prints one JSON object (ms wall and CPU per launch, the mean of ``--reps`` launches after
one warm-up).
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PAIR_BYTES = 8 + 72            # per pair in the pair pass
PAIR_PARTICLE_BYTES = 88       # per particle in the pair pass: x, v, w (3 x 24), r, m (2 x 8)
ENTRY_BYTES = 4 + 48           # per list entry in the gather
GATHER_PARTICLE_BYTES = 4 + 88 + 48


def traffic(n: int, pairs: int, entries: int) -> dict:
    """Lower bounds of each part's memory traffic [bytes] (module docstring)."""
    return {"pairs": pairs * PAIR_BYTES + n * PAIR_PARTICLE_BYTES,
            "gather": entries * ENTRY_BYTES + n * GATHER_PARTICLE_BYTES}


def swim_engine(run_dir: Path, fixed_point_sums: bool = False):
    """(engine, state, step) of a swim folder's checkpoint: its model from config.json as ``sandswim swim``
    builds it, the state as saved, the Verlet and pair lists built (the Taichi runtime must be up);
    ``fixed_point_sums``: ``Engine.fixed_point_sums`` for it."""
    from dem.checkpoint import read_checkpoint
    from dem.state import State
    from dem.step import Engine
    from validation.config import SwimConfig
    from validation.runs.swim import swim_model_and_schedule

    cfg = SwimConfig.model_validate(json.loads((run_dir / "config.json").read_text()))
    model, _ = swim_model_and_schedule(cfg)
    ck = read_checkpoint(run_dir / "checkpoint.h5")
    state = State.from_numpy(ck.state)
    engine = Engine(model)
    engine.fixed_point_sums = fixed_point_sums
    engine.prepare(state)
    return engine, state, ck.step


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path, help="a swim folder with config.json and checkpoint.h5")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--keep-awake", action="store_true",
                    help="one idle-priority busy loop per core meanwhile (dem.runtime.keep_cores_awake)")
    args = ap.parse_args(argv)
    for name in ("config.json", "checkpoint.h5"):
        if not (args.run_dir / name).is_file():
            ap.error(f"run_dir: {args.run_dir / name} does not exist")
    if args.reps < 1 or args.threads < 1:
        ap.error("--reps and --threads: allowed >= 1")

    from dem import runtime
    if args.keep_awake:
        runtime.keep_cores_awake()
    runtime.init("cpu", threads=args.threads)
    import taichi as ti

    from dem.packs import I2, History, Neighbours, Pairs, Particles, World
    from dem.step import SUMS_FIXED_POINT, SUMS_GATHER, compute_forces, pair_one, particle_forces

    engine, state, step = swim_engine(args.run_dir)
    fixed, _, _ = swim_engine(args.run_dir, fixed_point_sums=True)
    if engine.uses_history or engine.two_sided:
        ap.error("run_dir: a Coulomb (no-history) pair-once run is what this measures")
    n = state.n_particles
    n_pairs = int(engine._pairs.pr_total.to_numpy()[0])
    entries = int(engine.grid.neighbour_count.to_numpy()[:n].sum())

    @ti.kernel
    def pairs_only(p: Particles, pairs: Pairs, world: World, hist: History, slots: I2):
        for k in range(pairs.pr_total[0]):
            pair_one(p, pairs, world, hist, slots, k, False)

    @ti.kernel
    def gather_only(p: Particles, nb: Neighbours, world: World, hist: History, pairs: Pairs):
        for i in range(p.n):
            particle_forces(p, nb, world, hist, pairs, i, False, SUMS_GATHER)

    length = 9 * n_pairs
    a, b, c = (ti.ndarray(ti.f64, shape=length) for _ in range(3))
    b.fill(1.0)
    c.fill(2.0)

    @ti.kernel
    def triad(a: ti.types.ndarray(dtype=ti.f64, ndim=1), b: ti.types.ndarray(dtype=ti.f64, ndim=1),
              c: ti.types.ndarray(dtype=ti.f64, ndim=1), s: ti.f64):
        for k in range(a.shape[0]):
            a[k] = b[k] + s * c[k]

    e, fx = engine, fixed
    parts = {
        "compute_forces": lambda: compute_forces(e._pk, e._nb, e._world, e._hist, e._pairs, e._pair_slots, False,
                                                 SUMS_GATHER, e._serial),
        "compute_forces_fixed_point": lambda: compute_forces(fx._pk, fx._nb, fx._world, fx._hist, fx._pairs,
                                                             fx._pair_slots, False, SUMS_FIXED_POINT, fx._serial),
        "pairs": lambda: pairs_only(e._pk, e._pairs, e._world, e._hist, e._pair_slots),
        "gather": lambda: gather_only(e._pk, e._nb, e._world, e._hist, e._pairs),
        "triad": lambda: triad(a, b, c, 0.5),
    }
    timings = {}
    for name, launch in parts.items():
        launch()
        ti.sync()
        t, cpu = time.perf_counter(), time.process_time()
        for _ in range(args.reps):
            launch()
        ti.sync()
        timings[name] = {"ms": 1e3 * (time.perf_counter() - t) / args.reps,
                         "cpu_ms": 1e3 * (time.process_time() - cpu) / args.reps}
    bandwidth = 3 * 8 * length / (timings["triad"]["ms"] * 1e-3)
    bytes_ = traffic(n, n_pairs, entries)
    for name, nbytes in bytes_.items():
        timings[name].update(bytes=nbytes, achieved_gb_s=nbytes / (timings[name]["ms"] * 1e-3) / 1e9,
                             bound_ms=1e3 * nbytes / bandwidth)
    out = {"run_dir": str(args.run_dir), "step": step, "particles": n, "pairs": n_pairs, "entries": entries,
           "threads": args.threads, "keep_awake": args.keep_awake, "reps": args.reps,
           "triad_gb_s": bandwidth / 1e9, "ns_per_pair": {k: 1e6 * timings[k]["ms"] / n_pairs
                                                          for k in ("compute_forces", "compute_forces_fixed_point",
                                                                    "pairs", "gather")},
           "parts": timings,
           "load_average_1min": round(os.getloadavg()[0], 2)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
