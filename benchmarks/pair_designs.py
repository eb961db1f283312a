"""Pair-once designs for the particle force pass, measured against the engine's full-list per-particle sum
(issue 9 item 1: measure before building).

    python benchmarks/pair_designs.py --particles 20000 --threads 1 --reps 300
    python benchmarks/pair_designs.py --run-dir RUN_DIR --threads 1 --reps 10   # a swim checkpoint's bed

Takes the settled benchmark bed of ``benchmarks/dem_throughput.py`` from the bed cache (settle it once with that
script), binds the real engine to it and copies out its memory order, its Verlet list (both directions) and its
law table; every design then evaluates the same pairs with ``dem.contact.pair_force`` (Hertz + Tsuji, Coulomb
without history: the benchmark's law), forces and torques only, no walls, no integration:

  engine_force_pass        the engine's own compute_forces (for reference)
  full_list                each particle sums its full list (the engine's design, standalone)
  floor_loads_only         every list entry loads its partner's x, v, w, r, m, no contact math (memory floor)
  floor_math_only          as many pair_force calls, all in contact, partner data in registers (arithmetic floor)
  half_f64_atomic          half list (j > i), the j side by f64 atomics (NOT deterministic)
  half_i64_fixed           half list, both sides as 64-bit fixed point by integer atomics (deterministic)
  pairs_then_gather        one pass over the pairs into a per-pair buffer (F, T_i, T_j), then each particle
                           gathers its full list from it (deterministic, the engine's summation order possible)
  half_own_plus_gather     half list, particle i keeps its own side in registers and writes the j side to a
                           compact per-entry buffer, which particle j gathers through a transpose list
  chunked_half_direct      a fixed number of chunks of particles; inside a chunk a serial loop updates the j side
                           directly (no atomics, like LAMMPS on one rank); pairs that leave the chunk by atomics
                           here (a real version would defer them in a fixed order)

Prints one JSON object: per design CPU and wall milliseconds per pass and the largest force difference from
full_list relative to the largest force.  On a shared machine compare CPU times, and run it twice.
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("--particles", type=int, default=20000)
ap.add_argument("--threads", type=int, default=1)
ap.add_argument("--reps", type=int, default=300)
ap.add_argument("--run-dir", type=Path, default=None,
                help="a swim folder (config.json, checkpoint.h5): its bed instead of the benchmark bed "
                     "(benchmarks/force_pass_parts.py's swim_engine; --particles is then ignored)")
ap.add_argument("--keep-awake", action="store_true",
                help="one idle-priority busy loop per core meanwhile (dem.runtime.keep_cores_awake)")
args = ap.parse_args()
THREADS, STEPS = args.threads, args.reps

from dem import runtime  # noqa: E402
if args.keep_awake:
    runtime.keep_cores_awake()
runtime.init("cpu", threads=THREADS)
import taichi as ti  # noqa: E402

import dem.bed as bedmod  # noqa: E402
from dem.contact import hvec, pair_force, vec3  # noqa: E402
from dem_throughput import cached_bed  # noqa: E402

if args.run_dir is None:
    model, parts = cached_bed(args.particles)
    engine, state = bedmod.make_engine_and_state(model, parts)
else:
    from force_pass_parts import swim_engine  # noqa: E402
    engine, state, _ = swim_engine(args.run_dir)
d = state.to_numpy()
n = state.n_particles
pos, rad, mass, vel, omg = d["position"], d["radius"], d["mass"], d["velocity"], d["angular_velocity"]
rng = np.random.default_rng(1)
vel = vel + rng.normal(0, 0.01, (n, 3))     # a little motion, so damping and friction are exercised
omg = omg + rng.normal(0, 1.0, (n, 3))
cnt = engine.grid.neighbour_count.to_numpy()[:n]
full = engine.grid.neighbours.to_numpy()[:n]
cap = full.shape[1]
params = engine._params
pairs = np.array([(i, j) for i in range(n) for j in full[i, :cnt[i]] if j > i], dtype=np.int64)
n_pairs = len(pairs)
full_pair = -np.ones((n, cap), np.int32)
full_sign = np.zeros((n, cap), np.int32)
lookup = {(int(i), int(j)): k for k, (i, j) in enumerate(pairs)}
for i in range(n):
    for s_ in range(cnt[i]):
        j = int(full[i, s_])
        if j > i:
            full_pair[i, s_], full_sign[i, s_] = lookup[(i, j)], 1
        else:
            full_pair[i, s_], full_sign[i, s_] = lookup[(j, i)], -1
half = -np.ones((n, cap), np.int32)
hcnt = np.zeros(n, np.int32)
for i, j in pairs:
    half[i, hcnt[i]] = j
    hcnt[i] += 1
d2 = np.sum((pos[pairs[:, 0]] - pos[pairs[:, 1]]) ** 2, 1)
contacts = int(np.sum(d2 < (rad[pairs[:, 0]] + rad[pairs[:, 1]]) ** 2))


def nd(a, dtype=ti.f64, vec=False):
    if vec:
        x = ti.ndarray(vec3, shape=a.shape[0]); x.from_numpy(a); return x
    x = ti.ndarray(dtype, shape=a.shape); x.from_numpy(a); return x


X, V, W = nd(pos, vec=True), nd(vel, vec=True), nd(omg, vec=True)
R, M = nd(rad), nd(mass)
FULL, CNT = nd(full, ti.i32), nd(cnt, ti.i32)
HALF, HCNT = nd(half, ti.i32), nd(hcnt, ti.i32)
FPAIR, FSIGN = nd(full_pair, ti.i32), nd(full_sign, ti.i32)
F = ti.ndarray(vec3, shape=n); T = ti.ndarray(vec3, shape=n)
FI = ti.ndarray(ti.types.vector(3, ti.i64), shape=n); TI = ti.ndarray(ti.types.vector(3, ti.i64), shape=n)
PF = ti.ndarray(vec3, shape=n_pairs); PTI = ti.ndarray(vec3, shape=n_pairs); PTJ = ti.ndarray(vec3, shape=n_pairs)
PI = ti.ndarray(ti.i32, shape=n_pairs); PJ = ti.ndarray(ti.i32, shape=n_pairs)
PI.from_numpy(pairs[:, 0].astype(np.int32)); PJ.from_numpy(pairs[:, 1].astype(np.int32))

# transpose of the half list: for particle i, the (j, s) with half[j, s] == i (j < i), as flat j*cap + s
tr = -np.ones((n, cap), np.int32); tcnt = np.zeros(n, np.int32)
hoff = np.concatenate([[0], np.cumsum(hcnt)[:-1]]).astype(np.int32)
for j in range(n):
    for s_ in range(hcnt[j]):
        i_ = half[j, s_]; tr[i_, tcnt[i_]] = hoff[j] + s_; tcnt[i_] += 1
HOFF = nd(hoff, ti.i32)
TR, TCNT = nd(tr, ti.i32), nd(tcnt, ti.i32)
BF = ti.ndarray(vec3, shape=n * cap); BT = ti.ndarray(vec3, shape=n * cap)
weight = float(mass.min() * 9.81)
F_SCALE = 2.0 ** 40 / weight          # 1 ulp = weight / 2^40; saturates at 2^23 weights (overflow flag)
T_SCALE = F_SCALE / float(rad.max())
LIM = 2.0 ** 62


@ti.kernel
def full_list(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
              w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
              nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), cnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
              params: ti.types.ndarray(ndim=2), f: ti.types.ndarray(dtype=vec3, ndim=1),
              t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32, dt: ti.f64):
    for i in range(n):
        fi = vec3(0.0); ti_ = vec3(0.0)
        for s in range(cnt[i]):
            j = nbr[i, s]
            fp, tp, delta, xn = pair_force(x[i], v[i], w[i], r[i], m[i], x[j], v[j], w[j], r[j], m[j], params, 0,
                                           hvec(0.0, 0.0, 0.0, 0.0), dt)
            fi += fp; ti_ += tp
        f[i] = fi; t[i] = ti_


@ti.func
def to_fixed(a, scale):
    b = a * scale
    b = ti.max(ti.min(b, LIM), -LIM)
    return ti.cast(ti.round(b), ti.i64)


@ti.kernel
def half_i64(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
             w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
             nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), cnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
             params: ti.types.ndarray(ndim=2), fi64: ti.types.ndarray(dtype=ti.types.vector(3, ti.i64), ndim=1),
             ti64: ti.types.ndarray(dtype=ti.types.vector(3, ti.i64), ndim=1), n: ti.i32, dt: ti.f64,
             fs: ti.f64, ts: ti.f64):
    for i in range(n):
        fi = ti.Vector([0, 0, 0], ti.i64); tq = ti.Vector([0, 0, 0], ti.i64)
        for s in range(cnt[i]):
            j = nbr[i, s]
            fp, tp, delta, xn = pair_force(x[i], v[i], w[i], r[i], m[i], x[j], v[j], w[j], r[j], m[j], params, 0,
                                           hvec(0.0, 0.0, 0.0, 0.0), dt)
            if delta > 0.0:
                dvec = x[i] - x[j]
                nrm = dvec / dvec.norm()
                tj = ((r[j] - 0.5 * delta) * nrm).cross(-fp)
                qf = to_fixed(fp, fs)
                fi += qf; tq += to_fixed(tp, ts)
                ti.atomic_sub(fi64[j], qf)
                ti.atomic_add(ti64[j], to_fixed(tj, ts))
        ti.atomic_add(fi64[i], fi); ti.atomic_add(ti64[i], tq)


@ti.kernel
def half_f64_atomic(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
                    w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
                    nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), cnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
                    params: ti.types.ndarray(ndim=2), f: ti.types.ndarray(dtype=vec3, ndim=1),
                    t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32, dt: ti.f64):
    for i in range(n):
        fi = vec3(0.0); tq = vec3(0.0)
        for s in range(cnt[i]):
            j = nbr[i, s]
            fp, tp, delta, xn = pair_force(x[i], v[i], w[i], r[i], m[i], x[j], v[j], w[j], r[j], m[j], params, 0,
                                           hvec(0.0, 0.0, 0.0, 0.0), dt)
            if delta > 0.0:
                dvec = x[i] - x[j]
                nrm = dvec / dvec.norm()
                tj = ((r[j] - 0.5 * delta) * nrm).cross(-fp)
                fi += fp; tq += tp
                ti.atomic_sub(f[j], fp)
                ti.atomic_add(t[j], tj)
        ti.atomic_add(f[i], fi); ti.atomic_add(t[i], tq)


@ti.kernel
def pair_pass(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
              w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
              pi: ti.types.ndarray(dtype=ti.i32, ndim=1), pj: ti.types.ndarray(dtype=ti.i32, ndim=1),
              params: ti.types.ndarray(ndim=2), pf: ti.types.ndarray(dtype=vec3, ndim=1),
              pti: ti.types.ndarray(dtype=vec3, ndim=1), ptj: ti.types.ndarray(dtype=vec3, ndim=1),
              npairs: ti.i32, dt: ti.f64):
    for p in range(npairs):
        i = pi[p]; j = pj[p]
        fp, tp, delta, xn = pair_force(x[i], v[i], w[i], r[i], m[i], x[j], v[j], w[j], r[j], m[j], params, 0,
                                       hvec(0.0, 0.0, 0.0, 0.0), dt)
        tj = vec3(0.0)
        if delta > 0.0:
            dvec = x[i] - x[j]
            nrm = dvec / dvec.norm()
            tj = ((r[j] - 0.5 * delta) * nrm).cross(-fp)
        pf[p] = fp; pti[p] = tp; ptj[p] = tj


@ti.kernel
def gather(fpair: ti.types.ndarray(dtype=ti.i32, ndim=2), fsign: ti.types.ndarray(dtype=ti.i32, ndim=2),
           cnt: ti.types.ndarray(dtype=ti.i32, ndim=1), pf: ti.types.ndarray(dtype=vec3, ndim=1),
           pti: ti.types.ndarray(dtype=vec3, ndim=1), ptj: ti.types.ndarray(dtype=vec3, ndim=1),
           f: ti.types.ndarray(dtype=vec3, ndim=1), t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32):
    for i in range(n):
        fi = vec3(0.0); tq = vec3(0.0)
        for s in range(cnt[i]):
            p = fpair[i, s]
            if fsign[i, s] > 0:
                fi += pf[p]; tq += pti[p]
            else:
                fi -= pf[p]; tq += ptj[p]
        f[i] = fi; t[i] = tq


@ti.kernel
def from_fixed(fi64: ti.types.ndarray(dtype=ti.types.vector(3, ti.i64), ndim=1),
               ti64: ti.types.ndarray(dtype=ti.types.vector(3, ti.i64), ndim=1),
               f: ti.types.ndarray(dtype=vec3, ndim=1), t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32,
               fs: ti.f64, ts: ti.f64):
    for i in range(n):
        f[i] = ti.cast(fi64[i], ti.f64) / fs; t[i] = ti.cast(ti64[i], ti.f64) / ts
        fi64[i] = ti.Vector([0, 0, 0], ti.i64); ti64[i] = ti.Vector([0, 0, 0], ti.i64)


@ti.kernel
def zero(f: ti.types.ndarray(dtype=vec3, ndim=1), t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32):
    for i in range(n):
        f[i] = vec3(0.0); t[i] = vec3(0.0)


@ti.kernel
def half_own(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
             w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
             nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), cnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
             params: ti.types.ndarray(ndim=2), f: ti.types.ndarray(dtype=vec3, ndim=1),
             t: ti.types.ndarray(dtype=vec3, ndim=1), bf: ti.types.ndarray(dtype=vec3, ndim=1),
             bt: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32, dt: ti.f64, hoff: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    for i in range(n):
        fi = vec3(0.0); tq = vec3(0.0)
        xi = x[i]; vi = v[i]; wi = w[i]; ri = r[i]; mi = m[i]
        for s in range(cnt[i]):
            j = nbr[i, s]
            fp, tp, delta, xn = pair_force(xi, vi, wi, ri, mi, x[j], v[j], w[j], r[j], m[j], params, 0,
                                           hvec(0.0, 0.0, 0.0, 0.0), dt)
            tj = vec3(0.0)
            if delta > 0.0:
                dvec = xi - x[j]
                nrm = dvec / dvec.norm()
                tj = ((r[j] - 0.5 * delta) * nrm).cross(-fp)
            fi += fp; tq += tp
            bf[hoff[i] + s] = -fp; bt[hoff[i] + s] = tj
        f[i] = fi; t[i] = tq


@ti.kernel
def gather_tr(tr: ti.types.ndarray(dtype=ti.i32, ndim=2), tcnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
              bf: ti.types.ndarray(dtype=vec3, ndim=1), bt: ti.types.ndarray(dtype=vec3, ndim=1),
              f: ti.types.ndarray(dtype=vec3, ndim=1), t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32):
    for i in range(n):
        fi = f[i]; tq = t[i]
        for k in range(tcnt[i]):
            e = tr[i, k]
            fi += bf[e]; tq += bt[e]
        f[i] = fi; t[i] = tq


CHUNKS = 32


@ti.kernel
def loads_only(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
               w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
               nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), cnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
               f: ti.types.ndarray(dtype=vec3, ndim=1), t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32):
    """The memory floor: every list entry loads its partner's x, v, w, r, m; no contact math."""
    for i in range(n):
        fi = vec3(0.0); tq = vec3(0.0)
        for s in range(cnt[i]):
            j = nbr[i, s]
            fi += x[j] + v[j] * r[j]; tq += w[j] * m[j]
        f[i] = fi; t[i] = tq


@ti.kernel
def math_only(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
              w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
              cnt: ti.types.ndarray(dtype=ti.i32, ndim=1), params: ti.types.ndarray(ndim=2),
              f: ti.types.ndarray(dtype=vec3, ndim=1), t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32, dt: ti.f64):
    """The arithmetic floor: the same number of pair_force calls, every one a contact, partner data from
    registers (particle i itself, shifted by 0.995 d)."""
    for i in range(n):
        fi = vec3(0.0); tq = vec3(0.0)
        xi = x[i]; vi = v[i]; wi = w[i]; ri = r[i]; mi = m[i]
        for s in range(cnt[i]):
            off = vec3(0.0, 0.0, 0.00597 + 1e-6 * s)
            fp, tp, delta, xn = pair_force(xi, vi, wi, ri, mi, xi + off, -vi, wi, ri, mi, params, 0, hvec(0.0, 0.0, 0.0, 0.0), dt)
            fi += fp; tq += tp
        f[i] = fi; t[i] = tq


@ti.kernel
def chunked_half(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
                 w: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1), m: ti.types.ndarray(ndim=1),
                 nbr: ti.types.ndarray(dtype=ti.i32, ndim=2), cnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
                 params: ti.types.ndarray(ndim=2), f: ti.types.ndarray(dtype=vec3, ndim=1),
                 t: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32, dt: ti.f64):
    """Fixed chunks of particles; within a chunk a serial loop updates j directly (no atomics), like LAMMPS;
    pairs leaving the chunk use atomics here (rare; a real version would defer them deterministically)."""
    for i in range(n):
        f[i] = vec3(0.0); t[i] = vec3(0.0)
    size = (n + CHUNKS - 1) // CHUNKS
    for c in range(CHUNKS):
        end = ti.min((c + 1) * size, n)
        for i in range(c * size, end):
            fi = vec3(0.0); tq = vec3(0.0)
            xi = x[i]; vi = v[i]; wi = w[i]; ri = r[i]; mi = m[i]
            for s in range(cnt[i]):
                j = nbr[i, s]
                fp, tp, delta, xn = pair_force(xi, vi, wi, ri, mi, x[j], v[j], w[j], r[j], m[j], params, 0,
                                               hvec(0.0, 0.0, 0.0, 0.0), dt)
                if delta > 0.0:
                    dvec = xi - x[j]
                    nrm = dvec / dvec.norm()
                    tj = ((r[j] - 0.5 * delta) * nrm).cross(-fp)
                    fi += fp; tq += tp
                    if j < end:
                        f[j] = f[j] - fp; t[j] = t[j] + tj
                    else:
                        ti.atomic_sub(f[j], fp); ti.atomic_add(t[j], tj)
            f[i] = f[i] + fi; t[i] = t[i] + tq


dt = 1e-5
designs = {
    "full_list": lambda: full_list(X, V, W, R, M, FULL, CNT, params, F, T, n, dt),
    "floor_loads_only": lambda: loads_only(X, V, W, R, M, FULL, CNT, F, T, n),
    "engine_force_pass": lambda: engine._forces(state),
    "floor_math_only": lambda: math_only(X, V, W, R, M, CNT, params, F, T, n, dt),
    "chunked_half_direct": lambda: chunked_half(X, V, W, R, M, HALF, HCNT, params, F, T, n, dt),
    "half_own_plus_gather": lambda: (half_own(X, V, W, R, M, HALF, HCNT, params, F, T, BF, BT, n, dt, HOFF),
                                                    gather_tr(TR, TCNT, BF, BT, F, T, n)),
    "half_i64_fixed": lambda: (half_i64(X, V, W, R, M, HALF, HCNT, params, FI, TI, n, dt, F_SCALE, T_SCALE),
                               from_fixed(FI, TI, F, T, n, F_SCALE, T_SCALE)),
    "half_f64_atomic": lambda: (zero(F, T, n), half_f64_atomic(X, V, W, R, M, HALF, HCNT, params, F, T, n, dt)),
    "pairs_then_gather": lambda: (pair_pass(X, V, W, R, M, PI, PJ, params, PF, PTI, PTJ, n_pairs, dt),
                                  gather(FPAIR, FSIGN, CNT, PF, PTI, PTJ, F, T, n)),
}
out = {"n": n, "threads": THREADS, "load_average_1min": os.getloadavg()[0], "pairs": n_pairs, "list_entries_full": float(cnt.mean()), "contacts_per_particle": 2 * contacts / n,
       "keep_awake": args.keep_awake,
       # chunked_half_direct's pairs whose j lies beyond i's chunk (atomics here; a real version defers them)
       "cross_chunk_pairs": float(np.mean(pairs[:, 1] >= (pairs[:, 0] // -(-n // CHUNKS) + 1) * -(-n // CHUNKS))),
       "designs": {}}
ref = None
for name, fn in designs.items():
    for _ in range(3):
        fn()
    ti.sync()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(STEPS):
        fn()
    ti.sync()
    wall, cpu = (time.perf_counter() - t0) / STEPS, (time.process_time() - c0) / STEPS
    entry = {"wall_ms": wall * 1e3, "cpu_ms": cpu * 1e3}
    if name == "full_list":
        ref = F.to_numpy()
    elif name not in ("engine_force_pass", "floor_loads_only", "floor_math_only"):
        entry["max_rel_diff_vs_full"] = float(np.max(np.abs(F.to_numpy() - ref)) / np.max(np.abs(ref)))
    out["designs"][name] = entry
print(json.dumps(out))
