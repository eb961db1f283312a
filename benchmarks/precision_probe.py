"""Does f32 contact arithmetic pay on this machine? (issue 9 item 4: measure before building a precision mode)

    python benchmarks/precision_probe.py --particles 20000 --threads 1 --reps 200 --rounds 5

Takes the settled benchmark bed of ``benchmarks/dem_throughput.py`` from the bed cache (run that script once),
binds the real engine to it and copies out its pair list (each pair i < j once, as the engine's pair pass sees
them). Then times the same pair pass twice, interleaved ``--rounds`` times (A B A B ...): positions f64 in both,
the relative vector d = x_i - x_j taken in f64 in both, and everything after it - distance, normal, lever arms,
relative velocity, the Hertz stiffness, Tsuji damping, the Coulomb cap, the torques - in

  f64   the engine's precision;
  f32   single precision (d, v, w, r, m cast to f32 once per pair; results cast back to f64 for storage);
  f32_stored  the same with v, w, r, m read from f32 copies (what a precision mode would keep: half the loads).

The law is written here once for both (``pair_kernel(dtype)``): Hertz normal force k_n delta with
k_n = 4/3 E* sqrt(R* delta), damping -2 sqrt(5/6) beta sqrt(S_n m*) v_n with S_n = 2 E* sqrt(R* delta)
(REFERENCE.md section 2's Hertz-Tsuji form with a constant beta), Coulomb without history
f_t = -min(k_t |v_t|, mu |f_n|) v_t / |v_t| with k_t = x_gamma_t eta_n (the engine's coulomb_nohistory
shape). It has the engine's operation count, not its exact branches: it is a probe of the arithmetic's cost in
the two precisions, not a second implementation of the engine (``dem.contact`` stays the only one).

Prints one JSON object: per precision the CPU milliseconds per pass of every round, their median, the f32/f64
ratio of the medians, and the largest force difference between the two relative to the largest force. Compare
CPU times; on a shared machine say the load (printed).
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
ap.add_argument("--reps", type=int, default=200, help="passes per timed round")
ap.add_argument("--rounds", type=int, default=5, help="interleaved A/B rounds")
args = ap.parse_args()

from dem import runtime  # noqa: E402
runtime.init("cpu", threads=args.threads)
import taichi as ti  # noqa: E402

import dem.bed as bedmod  # noqa: E402
from dem_throughput import cached_bed  # noqa: E402

model, parts = cached_bed(args.particles)
engine, state = bedmod.make_engine_and_state(model, parts)
host = state.to_numpy()
n = state.n_particles
rng = np.random.default_rng(1)
vel = host["velocity"] + rng.normal(0, 0.01, (n, 3))   # a little motion: damping and friction exercised
omg = host["angular_velocity"] + rng.normal(0, 1.0, (n, 3))
cnt = engine.grid.neighbour_count.to_numpy()[:n]
full = engine.grid.neighbours.to_numpy()[:n]
rows = np.repeat(np.arange(n), cnt)
cols = np.concatenate([full[i, :cnt[i]] for i in range(n)])
keep = cols > rows
pairs = np.stack([rows[keep], cols[keep]], 1).astype(np.int32)
n_pairs = len(pairs)

m = model.material
E_STAR = m.youngs_modulus / (2.0 * (1.0 - m.poisson_ratio ** 2))
BETA = -np.log(m.restitution) / np.sqrt(np.log(m.restitution) ** 2 + np.pi ** 2)
MU = model.particle_particle.friction
X_GT = model.particle_particle.x_gamma_t

vec3 = ti.types.vector(3, ti.f64)


def nd(a, dtype=ti.f64, vec=False):
    x = ti.ndarray(vec3 if vec else dtype, shape=a.shape[0] if vec else a.shape)
    x.from_numpy(a)
    return x


X, V, W = nd(host["position"], vec=True), nd(vel, vec=True), nd(omg, vec=True)
R, M = nd(host["radius"]), nd(host["mass"])
PI, PJ = nd(pairs[:, 0].copy(), ti.i32), nd(pairs[:, 1].copy(), ti.i32)


def pair_kernel(dtype, stored=ti.f64):
    """The pair pass with the contact arithmetic in ``dtype``, velocities, radii, masses read as ``stored``."""
    v3 = ti.types.vector(3, dtype)
    s3 = ti.types.vector(3, stored)
    e_star_, beta_, mu_, x_gt_, damp_ = (float(c) for c in (E_STAR, BETA, MU, X_GT, -2.0 * np.sqrt(5.0 / 6.0)))

    @ti.kernel
    def run(x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=s3, ndim=1),
            w: ti.types.ndarray(dtype=s3, ndim=1), r: ti.types.ndarray(dtype=stored, ndim=1),
            mass: ti.types.ndarray(dtype=stored, ndim=1),
            pi: ti.types.ndarray(dtype=ti.i32, ndim=1), pj: ti.types.ndarray(dtype=ti.i32, ndim=1),
            f: ti.types.ndarray(dtype=vec3, ndim=1), ti_: ti.types.ndarray(dtype=vec3, ndim=1),
            tj: ti.types.ndarray(dtype=vec3, ndim=1), n_pairs: ti.i32):
        e_star, beta, mu = ti.cast(e_star_, dtype), ti.cast(beta_, dtype), ti.cast(mu_, dtype)
        x_gt, damp = ti.cast(x_gt_, dtype), ti.cast(damp_, dtype)
        for k in range(n_pairs):
            i, j = pi[k], pj[k]
            d = ti.cast(x[i] - x[j], dtype)           # f64 difference, then the working precision
            ri, rj = ti.cast(r[i], dtype), ti.cast(r[j], dtype)
            reach = ri + rj
            d2 = d.dot(d)
            force, torque_i, torque_j = v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 0.0), v3(0.0, 0.0, 0.0)
            if d2 < reach * reach:
                dist = ti.sqrt(d2)
                delta = reach - dist
                nrm = d * (ti.cast(1.0, dtype) / dist)
                arm_i = -(ri - ti.cast(0.5, dtype) * delta) * nrm
                arm_j = (rj - ti.cast(0.5, dtype) * delta) * nrm
                v_rel = (ti.cast(v[i], dtype) + ti.cast(w[i], dtype).cross(arm_i)) - (
                    ti.cast(v[j], dtype) + ti.cast(w[j], dtype).cross(arm_j))
                mi, mj = ti.cast(mass[i], dtype), ti.cast(mass[j], dtype)
                inv = ti.cast(1.0, dtype) / (reach * (mi + mj))
                r_star = ri * rj * (mi + mj) * inv
                m_star = mi * mj * reach * inv
                root = ti.sqrt(r_star * delta)
                k_n = ti.cast(4.0 / 3.0, dtype) * e_star * root
                eta = damp * beta * ti.sqrt(ti.cast(2.0, dtype) * e_star * root * m_star)
                v_n = v_rel.dot(nrm)
                f_n = ti.max(k_n * delta + eta * v_n, ti.cast(0.0, dtype))
                v_t = v_rel - v_n * nrm
                speed_t = ti.sqrt(v_t.dot(v_t))
                f_t = v3(0.0, 0.0, 0.0)
                if speed_t > 0.0:
                    f_t = -ti.min(x_gt * ti.abs(eta) * speed_t, mu * f_n) * (v_t / speed_t)
                force = f_n * nrm + f_t
                torque_i = arm_i.cross(force)
                torque_j = arm_j.cross(-force)
            f[k] = ti.cast(force, ti.f64)
            ti_[k] = ti.cast(torque_i, ti.f64)
            tj[k] = ti.cast(torque_j, ti.f64)

    return run


kernels = {"f64": pair_kernel(ti.f64), "f32": pair_kernel(ti.f32), "f32_stored": pair_kernel(ti.f32, ti.f32)}
v32 = ti.types.vector(3, ti.f32)


def nd32(a, vec=False):
    x = ti.ndarray(v32 if vec else ti.f32, shape=a.shape[0] if vec else a.shape)
    x.from_numpy(a.astype(np.float32))
    return x


inputs = {"f64": (X, V, W, R, M), "f32": (X, V, W, R, M),
          "f32_stored": (X, nd32(vel, True), nd32(omg, True), nd32(host["radius"]), nd32(host["mass"]))}
outputs = {name: [ti.ndarray(vec3, shape=n_pairs) for _ in range(3)] for name in kernels}


def one_round(name):
    kern, out = kernels[name], outputs[name]
    kern(*inputs[name], PI, PJ, *out, n_pairs)       # untimed: compilation on the first round
    ti.sync()
    c0 = time.process_time()
    for _ in range(args.reps):
        kern(*inputs[name], PI, PJ, *out, n_pairs)
    ti.sync()
    return (time.process_time() - c0) / args.reps * 1e3


times = {name: [] for name in kernels}
for _ in range(args.rounds):
    for name in kernels:
        times[name].append(one_round(name))
f64_force, f32_force = (outputs[name][0].to_numpy() for name in ("f64", "f32"))
scale = float(np.max(np.abs(f64_force)))
medians = {name: float(np.median(t)) for name, t in times.items()}
print(json.dumps({"particles": n, "pairs": n_pairs, "threads": args.threads, "reps": args.reps,
                  "cpu_ms_per_pass": times, "median_cpu_ms": medians,
                  "f32_over_f64": medians["f32"] / medians["f64"],
                  "f32_stored_over_f64": medians["f32_stored"] / medians["f64"],
                  "max_force_difference_over_max_force": float(np.max(np.abs(f32_force - f64_force))) / scale,
                  "load_average_1min": os.getloadavg()[0]}))
