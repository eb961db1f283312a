"""Memory of a DEM run, written once: the per-particle accounting of the engine's device arrays
(:func:`per_particle_bytes`, used by ``dem.diagnostics.memory_bytes_per_particle`` for a live engine), an estimate
for a run before anything is allocated (:func:`estimate_bytes`), the memory the machine has free
(:func:`available_bytes`) and the process's resident memory (:func:`resident_bytes`, in the progress lines).
Nothing here raises on a too-large run: callers compare and report.

Per particle (f64 = 8 B, i32 = 4 B, vec3 = 24 B):
  state     position, velocity, angular_velocity, force, torque, position_at_build (6 vec3), radius, mass,
            particle_id                                                          6*24 + 2*8 + 4   = 164 B
  scratch   the reorder buffers (5 vec3, radius, mass, id)                      5*24 + 2*8 + 4   = 140 B
  grid      cell_of, slot, order, neighbour_count (4 i32) + the Verlet list (capacity i32) + the cell ranges
            (2 i32 per cell, spread over the particles)          4*(4 + capacity) + 8 * cells/particle
  history   (Mindlin laws) per list slot an hvec (HISTORY_DIM f64) + the list copy kept during a rebuild,
            twice (old and new while remapping), plus the wall (6) and body (B) slots
                                              2*(8*HISTORY_DIM + 4)*capacity + 8*HISTORY_DIM*(6 + max(B, 1))
  pairs     the pair list (every law: each pair is evaluated once): per pair 2 i32 + 3 vec3 (force, torque on
            i and on j) = 80 B, and with a Mindlin law the pair's two history slots (2 i32) = 88 B, sized
            1.25 x the pairs when it grows (about half the list entries per particle), plus the entry -> pair
            map (capacity i32) and the first pair of each particle (i32)
                                   (80 or 88) * pairs/particle + 4 * capacity + 4
            With fixed-point sums (``Engine.fixed_point_sums``) no per-pair results and no entry map, but each
            particle's two i64 vec3 sums:          (8 or 16) * pairs/particle + 4 + 48
  bodies    per body per 64 particles: the partial wrench sums (2 vec3), the partial face forces (6 vec3)
            and the cull flags (2 i32); per 64 particles the block box (2 vec3) and radius
                                                           (200 * max(B, 1) + 56) / 64

An estimate before the run does not know the list capacity (it grows to 1.25 x the largest neighbour count
+ 2: about 20-30 in a settled bed, measured 25 on the benchmark bed) nor the grid (at most
max(2e6, 8 N) cells, ``dem.step.Capacities``), so it takes ESTIMATE_CAPACITY slots and that bound on the
cells, and adds the process baseline (Python, NumPy, SciPy, h5py, Taichi with the engine's kernels compiled,
RUNTIME_BASELINE_BYTES) and a margin for allocator overhead (the RSS per particle measured by
benchmarks/dem_throughput.py is about 1.2 x the field count).
"""

from __future__ import annotations

import os

HISTORY_DIM = 4                    # = dem.contact.HISTORY_DIM (kept Taichi-free here; a test checks they agree)
BODY_BLOCK = 64                    # = dem.step.BODY_BLOCK
ESTIMATE_CAPACITY = 32             # Verlet-list slots per particle assumed by estimate_bytes
ESTIMATE_PAIRS = 8                 # pair-list size per particle assumed by estimate_bytes (settled bed: 4.4 pairs,
                                   # 5.5 allocated; a dense lattice 6 and 7.5)
MAX_CELLS = 2_000_000              # = dem.step.Capacities.max_cells (default)
RUNTIME_BASELINE_BYTES = 400 * 2**20
ALLOCATOR_MARGIN = 1.25


def per_particle_bytes(capacity: int, cells_per_particle: float, n_bodies: int = 0,
                       history: bool = False, pairs_per_particle: float | None = None,
                       fixed_point: bool = False) -> dict[str, float]:
    """Device bytes per particle by part (see the module docstring): state, scratch, grid, history, pairs, bodies.
    ``pairs_per_particle``: the pair arrays' size over N (default 1.25 x capacity / 2, the most a full list
    of that capacity holds); ``fixed_point``: the engine sums contacts in fixed point."""
    b = max(int(n_bodies), 1)
    hist = 0.0
    if history:
        hist = 2.0 * (8 * HISTORY_DIM + 4) * capacity + 8.0 * HISTORY_DIM * (6 + b)
    per = 1.25 * capacity / 2.0 if pairs_per_particle is None else float(pairs_per_particle)
    if fixed_point:
        pairs = (16.0 if history else 8.0) * per + 4.0 + 48.0
    else:
        pairs = (88.0 if history else 80.0) * per + 4.0 * capacity + 4.0
    return {"state": 6 * 24 + 2 * 8 + 4.0, "scratch": 5 * 24 + 2 * 8 + 4.0,
            "grid": 4.0 * (4 + capacity) + 8.0 * cells_per_particle, "history": hist, "pairs": pairs,
            "bodies": (200.0 * b + 56.0) / BODY_BLOCK}


def estimate_bytes(n_particles: int, n_bodies: int = 0, history: bool = False) -> int:
    """Bytes a run of ``n_particles`` spheres and ``n_bodies`` bodies needs (engine + state + grid + history,
    allocator margin and the process baseline included): an upper estimate to compare with
    :func:`available_bytes` before allocating."""
    n = int(n_particles)
    if n < 1:
        raise ValueError(f"n_particles must be >= 1, got {n_particles!r}")
    cells = max(MAX_CELLS, 8 * n)
    parts = per_particle_bytes(ESTIMATE_CAPACITY, cells / n, n_bodies, history, pairs_per_particle=ESTIMATE_PAIRS)
    return int(ALLOCATOR_MARGIN * n * sum(parts.values()) + RUNTIME_BASELINE_BYTES)


def _proc_kib_field(path: str, key: str) -> int | None:
    """Bytes of the ``key:`` line (in kB) of a /proc file such as /proc/meminfo; None where there is none."""
    try:
        with open(path) as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def resident_bytes() -> int | None:
    """This process's resident memory now (VmRSS of /proc/self/status), None where there is no /proc."""
    return _proc_kib_field("/proc/self/status", "VmRSS")


def available_bytes() -> int:
    """Memory available to a new allocation now: MemAvailable of /proc/meminfo, else free pages x page size."""
    available = _proc_kib_field("/proc/meminfo", "MemAvailable")
    if available is not None:
        return available
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 0
