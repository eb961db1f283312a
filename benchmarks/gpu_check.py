"""Issue 9 item 5: the GPU checks as one prepared script (verification suite, bitwise repeat, throughput).

    python benchmarks/gpu_check.py --arch cuda --out "$OUT" [--particles 100000] [--steps 2000]

Three steps, each in its own spawned process (one Taichi runtime per process), each writing its result under
``--out`` as it finishes, so a run stopped at its time limit still returns what it did:

1. ``verify.jsonl``: ``sandswim verify --json --arch ARCH`` (every DEM verification check on that arch).
2. ``repeat.json``: ``dem.verify.reproducibility_case`` (a busy falling cloud on a moving body, many neighbour
   rebuilds) for coulomb_nohistory and mindlin, each run in two separate processes on ARCH; every array of the
   two final states and body force series must be bitwise equal (determinism is per architecture: the bed key
   and run digest name the arch, so a GPU run is compared with a GPU run, never with the CPU).
3. ``throughput.json``: ``benchmarks/dem_throughput.py --particles N --arch ARCH --json --no-memory`` on the
   settled benchmark bed (a fresh machine settles it first: the bed key names the arch, so CPU-settled beds are
   not reused).

``summary.json`` holds the three steps' verdicts and wall times. Taichi's CUDA compilation comes first in each
process: the first step pays most of it. On this project's device machine (no internet) Taichi and pydantic
travel as wheels (README, "Benchmarks"). ``--arch cpu`` runs the same script here, as a rehearsal.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
LAWS = ("coulomb_nohistory", "mindlin")


def repeat_once(arch: str, law: str, out: Path) -> None:
    """Child: one reproducibility case on ``arch``, its arrays saved to ``out`` (npz)."""
    sys.path.insert(0, str(REPO))
    from dem import runtime
    from dem.verify import reproducibility_case
    runtime.init(arch)
    result = reproducibility_case(tangential=law)
    np.savez(out, **{k: np.asarray(v) for k, v in result.items() if isinstance(v, np.ndarray)})


def _run(cmd, log: Path, timeout: float) -> tuple[int, float]:
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        try:
            rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, timeout=timeout, cwd=REPO).returncode
        except subprocess.TimeoutExpired:
            rc = 124
    return rc, time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--arch", default="cuda", choices=("cpu", "cuda", "vulkan"))
    p.add_argument("--out", required=True, help="folder for the results (created)")
    p.add_argument("--particles", type=int, default=100000)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--cache-dir", default=None, help="bed cache (default /tmp/sandswim-gpu-beds)")
    p.add_argument("--step-timeout", type=float, default=400.0, help="seconds allowed per step")
    p.add_argument("--repeat-child", nargs=2, metavar=("LAW", "NPZ"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.repeat_child:
        repeat_once(args.arch, args.repeat_child[0], Path(args.repeat_child[1]))
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"arch": args.arch, "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

    def save():
        (out / "summary.json").write_text(json.dumps(summary, indent=1))

    # 1. verification suite
    rc, secs = _run([sys.executable, "-m", "validation.cli", "verify", "--json", "--arch", args.arch],
                    out / "verify.jsonl", args.step_timeout)
    lines = [json.loads(x) for x in (out / "verify.jsonl").read_text().splitlines() if x.startswith("{")]
    summary["verify"] = {"exit": rc, "seconds": secs, "checks": len(lines),
                         "passed": sum(bool(r.get("passed")) for r in lines),
                         "failed": [r["name"] for r in lines if not r.get("passed")]}
    save()

    # 2. bitwise repeat, two processes per law
    repeat = {}
    for law in LAWS:
        files = [out / f"repeat_{law}_{k}.npz" for k in (0, 1)]
        times = []
        for f in files:
            rc, secs = _run([sys.executable, str(Path(__file__).resolve()), "--arch", args.arch, "--out", str(out),
                             "--repeat-child", law, str(f)], out / f"{f.stem}.log", args.step_timeout)
            times.append(secs)
            if rc != 0:
                break
        if not all(f.exists() for f in files):
            repeat[law] = {"bitwise_equal": None, "error": "a repeat process failed (see its .log)"}
            continue
        a, b = (np.load(f) for f in files)
        differing = [k for k in a.files if a[k].tobytes() != b[k].tobytes()]
        repeat[law] = {"bitwise_equal": not differing, "differing_arrays": differing, "arrays": len(a.files),
                       "seconds": times}
        for f in files:
            f.unlink()
    (out / "repeat.json").write_text(json.dumps(repeat, indent=1))
    summary["repeat"] = {law: r.get("bitwise_equal") for law, r in repeat.items()}
    save()

    # 3. throughput on the settled benchmark bed
    env_cache = Path(args.cache_dir or "/tmp/sandswim-gpu-beds")  # not under --out: only results come back
    rc, secs = _run([sys.executable, str(REPO / "benchmarks" / "dem_throughput.py"), "--particles",
                     str(args.particles), "--arch", args.arch, "--steps", str(args.steps), "--json",
                     "--no-memory", "--cache-dir", str(env_cache)], out / "throughput.log", args.step_timeout)
    log = (out / "throughput.log").read_text().splitlines()
    result = next((json.loads(x) for x in reversed(log) if x.startswith("{")), None)
    if result is not None:
        (out / "throughput.json").write_text(json.dumps(result, indent=1))
    summary["throughput"] = {"exit": rc, "seconds": secs,
                             "particle_steps_per_s": None if result is None else result["particle_steps_per_s"]}
    summary["finished"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    save()
    ok = (summary["verify"]["exit"] == 0 and all(summary["repeat"].values()) and rc == 0)
    print(json.dumps(summary))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
