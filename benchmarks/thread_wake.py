"""What a parallel loop costs on Taichi's CPU backend beyond its work: the per-loop price of waking the thread pool.

    python benchmarks/thread_wake.py [--particles 20000] [--launches 300] [--keep-awake]

Why: on the 2-core development machines the engine's force pass keeps only about 1.3-1.6 of 2 cores busy
(``dem_step_speed.py --threads 2``: CPU time / wall time), although its loops are dynamically scheduled in
chunks of 32 and have no serial part. Taichi's workers sleep on a condition variable between parallel loops; on
a virtual machine an idle vCPU halts, and waking it costs the hypervisor's rescheduling latency. This script
measures that price with loops of known, uniform work (``sin`` chains over a 20k array), no memory traffic to
speak of:

- ``one``: one parallel loop per launch; ``four``: four back-to-back parallel loops in one launch (the engine's
  step has four: kick + drift, pairs, particles, body blocks);
- each with 1 and 2 threads, in two fresh processes (one Taichi runtime per process), at ``--work`` sin
  evaluations per element;
- per case: wall and CPU microseconds per launch, and the 2-thread wall time above half the 1-thread wall time,
  per loop: ``overhead_us_per_loop`` (0 for perfect scaling; it includes the launch's own serial part).

``--keep-awake`` starts one SCHED_IDLE busy loop per core (``dem.runtime.keep_cores_awake``) for the measurement
(they take only cycles no other thread wants, so a halted vCPU is never the one that must wake). LAMMPS's MPI
ranks busy-wait in their communication, which has the same effect on its scaling. Prints one JSON object.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

def child(threads, n, work, launches):
    """One measurement in this (fresh) process: wall and CPU microseconds per launch of each kernel."""
    import taichi as ti

    ti.init(arch=ti.cpu, cpu_max_num_threads=threads, default_fp=ti.f64, log_level=ti.WARN)
    x = ti.field(ti.f64, n)
    y = ti.field(ti.f64, n)

    @ti.func
    def chain(a, reps):
        for _ in range(reps):
            a = ti.sin(a) * 0.999 + 0.001
        return a

    @ti.kernel
    def one(reps: ti.i32):
        for i in range(n):
            y[i] = chain(x[i], reps)

    @ti.kernel
    def four(reps: ti.i32):
        for i in range(n):
            y[i] = chain(x[i], reps)
        for i in range(n):
            x[i] = chain(y[i], reps)
        for i in range(n):
            y[i] = chain(x[i], reps)
        for i in range(n):
            x[i] = chain(y[i], reps)

    out = {}
    for name, kernel in (("one", one), ("four", four)):
        kernel(work)
        ti.sync()
        t, c = time.perf_counter(), time.process_time()
        for _ in range(launches):
            kernel(work)
        ti.sync()
        out[name] = {"wall_us": (time.perf_counter() - t) / launches * 1e6,
                     "cpu_us": (time.process_time() - c) / launches * 1e6}
    print(json.dumps(out))


def measure(threads, n, work, launches):
    res = subprocess.run([sys.executable, __file__, "--child", str(threads), str(n), str(work), str(launches)],
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--particles", type=int, default=20000, help="elements per loop")
    p.add_argument("--work", type=int, nargs="+", default=[1, 5], help="sin evaluations per element")
    p.add_argument("--launches", type=int, default=300)
    p.add_argument("--keep-awake", action="store_true", help="one SCHED_IDLE busy loop per core meanwhile")
    args = p.parse_args()
    from dem import runtime
    try:
        if args.keep_awake:
            runtime.keep_cores_awake()
            time.sleep(0.5)
        load = os.getloadavg()[0]
        cases = []
        for work in args.work:
            t1 = measure(1, args.particles, work, args.launches)
            t2 = measure(2, args.particles, work, args.launches)
            for name, loops in (("one", 1), ("four", 4)):
                cases.append({"kernel": name, "loops_per_launch": loops, "work": work,
                              "wall_us": [t1[name]["wall_us"], t2[name]["wall_us"]],
                              "cpu_us": [t1[name]["cpu_us"], t2[name]["cpu_us"]],
                              "speedup_2_threads": t1[name]["wall_us"] / t2[name]["wall_us"],
                              "overhead_us_per_loop": (t2[name]["wall_us"] - t1[name]["wall_us"] / 2) / loops})
    finally:
        runtime.stop_keeping_awake()
    print(json.dumps({"particles": args.particles, "launches": args.launches, "keep_awake": args.keep_awake,
                      "cores": os.cpu_count(), "load_average_1min_before": load, "cases": cases}, indent=1))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        child(*(int(a) for a in sys.argv[2:6]))
    else:
        main()
