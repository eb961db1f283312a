"""benchmarks/dem_throughput.py runs and prints sane JSON (a tiny bed; speed is never asserted)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "dem_throughput.py"


def run_script(*args, timeout=600):
    out = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def check_common(result, n, threads):
    assert result["particles"] == n and result["threads"] == threads
    assert np.isfinite(result["particle_steps_per_s"]) and result["particle_steps_per_s"] > 0
    assert 50 < result["field_bytes_per_particle"] < 5000


def test_benchmark_json_on_a_tiny_fill(tmp_path):
    result = run_script("--particles", "500", "--threads", "1", "--steps", "20", "--warmup", "5",
                        "--json", "--unsettled", "--cache-dir", str(tmp_path))
    check_common(result, 500, 1)
    # The RSS difference of two processes is reported; on 500 particles it is dominated by allocator and load noise
    # (seen: -2.6e5 B on a busy machine), so only its presence is checked here; the engine's own count is bounded.
    assert np.isfinite(result["memory_bytes_per_particle"])
    assert result["settled"] is False and result["steps"] == 20
    assert result["fixed_point_sums"] is False
    fixed = run_script("--particles", "500", "--threads", "1", "--steps", "20", "--warmup", "5", "--json",
                       "--unsettled", "--no-memory", "--fixed-point", "--cache-dir", str(tmp_path))
    check_common(fixed, 500, 1)
    # no per-pair results and no entry map, two i64 vec3 sums per particle instead
    assert fixed["fixed_point_sums"] is True
    assert fixed["field_bytes_per_particle"] < result["field_bytes_per_particle"]


def test_benchmark_rejects_bad_arguments(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), "--particles", "3", "--json"],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "--particles" in out.stderr
    blocker = tmp_path / "f"
    blocker.write_text("x")
    out = subprocess.run([sys.executable, str(SCRIPT), "--particles", "100", "--cache-dir",
                          str(blocker / "c")], capture_output=True, text=True)
    assert out.returncode != 0 and "cache-dir" in out.stderr


def test_lammps_data_file_round_trips_the_bed(tmp_path):
    sys.path.insert(0, str(SCRIPT.parent))
    import dem_throughput as bt
    from dem.bed import fill_particles

    model, spec = bt.benchmark_bed(200)
    particles, _ = fill_particles(model, spec)
    bt.write_lammps_data(tmp_path / "bed.data", particles, model)
    lines = (tmp_path / "bed.data").read_text().splitlines()
    start = lines.index("Atoms # sphere") + 2
    atoms = np.array([[float(v) for v in line.split()] for line in lines[start:start + 200]])
    np.testing.assert_array_equal(atoms[:, 4:7], particles["position"])
    np.testing.assert_array_equal(atoms[:, 2], 2 * particles["radius"])
    np.testing.assert_allclose(atoms[:, 3], 1060.0, rtol=1e-12)
    cmd = bt.lammps_command(tmp_path / "bed.data", model, 1e-3, 10, 20, 2)
    assert cmd[0] == "mpirun" and "-np" in cmd and "lmp" in cmd
    assert cmd[cmd.index("Ewall") + 1] == repr(2 * 5e7 / 1.3)


@pytest.mark.skipif(shutil.which("lmp") is None, reason="LAMMPS (lmp) not installed")
def test_benchmark_vs_lammps_on_a_tiny_fill(tmp_path):
    result = run_script("--particles", "300", "--threads", "1", "--steps", "20", "--warmup", "5",
                        "--json", "--unsettled", "--no-memory", "--vs-lammps", "--cache-dir", str(tmp_path))
    check_common(result, 300, 1)
    assert result["lammps"]["particle_steps_per_s"] > 0 and result["lammps"]["steps"] == 20
    assert result["ratio_vs_lammps"] == pytest.approx(
        result["particle_steps_per_s"] / result["lammps"]["particle_steps_per_s"])


@pytest.mark.slow
def test_benchmark_on_a_settled_bed(tmp_path):
    result = run_script("--particles", "500", "--threads", "2", "--steps", "200", "--json",
                        "--cache-dir", str(tmp_path))
    check_common(result, 500, 2)
    assert result["settled"] and not result["from_cache"]
    again = run_script("--particles", "500", "--threads", "1", "--steps", "50", "--json", "--no-memory",
                       "--cache-dir", str(tmp_path))
    assert again["from_cache"] and again["bed_key"] == result["bed_key"]


def test_tiled_bed_fills_the_larger_benchmark_box():
    """k x k copies of the N/k^2 bed lie inside benchmark_bed(N)'s box, touch across the seams, keep every sphere."""
    sys.path.insert(0, str(SCRIPT.parent))
    import dem_throughput as bt
    from dem.bed import fill_particles

    small_model, spec = bt.benchmark_bed(1000)   # large enough that the footprint is not the tiny-bed minimum
    big_model, _ = bt.benchmark_bed(4000)
    particles, _ = fill_particles(small_model, spec)
    tiled = bt.tile_bed(particles, small_model, 2)
    assert len(tiled["position"]) == 4000
    np.testing.assert_array_equal(tiled["particle_id"], np.arange(4000))
    c = big_model.container
    lower, upper = np.asarray(c.lower), np.asarray(c.upper)
    lo, hi = tiled["position"] - tiled["radius"][:, None], tiled["position"] + tiled["radius"][:, None]
    assert np.all(lo[:, :2] >= lower[:2] - 1e-12) and np.all(hi[:, :2] <= upper[:2] + 1e-12)
    # the footprint side grows as sqrt(N), so the four tiles cover the box exactly, one per quadrant
    mid = 0.5 * (lower[:2] + upper[:2])
    quadrant = (tiled["position"][:, 0] > mid[0]).astype(int) * 2 + (tiled["position"][:, 1] > mid[1])
    np.testing.assert_array_equal(np.bincount(quadrant), [1000] * 4)
    side = np.asarray(small_model.container.upper) - np.asarray(small_model.container.lower)
    np.testing.assert_allclose(upper[:2] - lower[:2], 2 * side[:2], rtol=1e-12)
    np.testing.assert_allclose(tiled["position"][3000:] - tiled["position"][:1000],
                               np.tile([side[0], side[1], 0.0], (1000, 1)), rtol=0, atol=1e-15)
    for key in ("radius", "mass", "velocity"):
        np.testing.assert_array_equal(tiled[key][2000:3000], particles[key])
    out = subprocess.run([sys.executable, str(SCRIPT), "--particles", "1000", "--tile", "3"],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "--tile" in out.stderr


PARTS = SCRIPT.parent / "force_pass_parts.py"


def test_force_pass_parts_on_a_swim_checkpoint(tmp_path):
    """benchmarks/force_pass_parts.py on a ci_small swim stopped after a few steps: the pair list holds each
    list entry's pair once (the Verlet list is symmetric: entries = 2 x pairs) and the parts are timed."""
    run = tmp_path / "swim"
    code = ("import sys; from validation.config import load_config, parse_overrides; "
            "from validation.runs.swim import run_swim; "
            f"cfg = load_config('{ROOT / 'configs' / 'ci_small.toml'}', parse_overrides(['run.threads=1'])); "
            f"r = run_swim(cfg, '{run}', progress=None, stop_after=20); sys.exit(r['finished'])")
    made = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert made.returncode == 0, made.stderr[-3000:]
    out = subprocess.run([sys.executable, str(PARTS), str(run), "--threads", "1", "--reps", "2"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout[out.stdout.index("{"):])
    assert result["step"] == 20 and result["particles"] > 1000
    assert result["entries"] == 2 * result["pairs"] > 0
    for part in ("compute_forces", "compute_forces_fixed_point", "pairs", "gather", "triad"):
        assert result["parts"][part]["ms"] > 0
    assert result["triad_gb_s"] > 0 and result["parts"]["pairs"]["bytes"] > 80 * result["pairs"]
    missing = subprocess.run([sys.executable, str(PARTS), str(tmp_path / "nothing")], capture_output=True, text=True)
    assert missing.returncode != 0 and "run_dir" in missing.stderr
