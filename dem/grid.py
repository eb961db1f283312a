"""Neighbour search: a uniform cell grid, an order-deterministic counting sort, memory reordering and a
Verlet neighbour list with a skin, all with fixed capacities that grow automatically on overflow.

Deterministic counting sort (same result for any thread count and schedule):
  1. each particle computes its cell; per-cell counts by integer atomics (the counts do not depend on order);
  2. an exclusive prefix sum over the cells (one serial loop) gives each cell's start;
  3. particles are scattered to their cell's range (the slot within the cell is schedule-dependent ...);
  4. ... so each cell's range is then insertion-sorted by the particles' current index, which fixes the order.
The particles are then gathered into the sorted order (memory reordering for locality, done at every
neighbour-list build), so a cell's particles are contiguous and the list of each particle is built by scanning
the 27 surrounding cells in a fixed order: every list is sorted by memory index, the summation order of each
particle's contacts is fixed.  The list holds every pair closer than R_i + R_j + skin; it is rebuilt when a
particle has moved more than skin/2 since the last build (max displacement is an exact, order-free reduction).

Particles outside the grid box are clamped into its boundary cells (clamping is 1-Lipschitz, so neighbours
stay in neighbouring cells: correct, only slower).  No O(N^2) loop anywhere.
"""


import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from dem.contact import vec3

ivec3 = ti.types.vector(3, ti.i32)


@dataclass(frozen=True)
class GridSpec:
    """A uniform grid: origin (3,), cell size [m], dims (nx, ny, nz)."""

    origin: tuple
    cell_size: float
    dims: tuple

    @property
    def n_cells(self) -> int:
        return int(self.dims[0] * self.dims[1] * self.dims[2])

    @staticmethod
    def covering(lower, upper, cell_size: float, max_cells: int) -> "GridSpec":
        """The grid over [lower, upper] with cells at least ``cell_size``, coarsened to at most ``max_cells``."""
        lower = np.asarray(lower, dtype=float)
        extent = np.asarray(upper, dtype=float) - lower
        size = float(cell_size)
        while True:
            dims = np.maximum(np.ceil(extent / size).astype(np.int64), 1)
            if int(np.prod(dims)) <= max_cells:
                break
            size *= 1.25
        return GridSpec(tuple(float(v) for v in lower), size, tuple(int(v) for v in dims))


@ti.func
def cell_coords(x, origin, inv_cell, dims):
    c = ti.cast(ti.floor((x - origin) * inv_cell), ti.i32)
    return ti.max(ti.min(c, dims - 1), 0)


@ti.func
def cell_linear(c, dims):
    return (c[2] * dims[1] + c[1]) * dims[0] + c[0]


@ti.kernel
def sort_by_cell(position: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32, origin: vec3, inv_cell: ti.f64,
                 dims: ivec3, cell_count: ti.types.ndarray(dtype=ti.i32, ndim=1),
                 cell_start: ti.types.ndarray(dtype=ti.i32, ndim=1),
                 cell_of: ti.types.ndarray(dtype=ti.i32, ndim=1), slot: ti.types.ndarray(dtype=ti.i32, ndim=1),
                 order: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Steps 1-4 of the module docstring: ``order[k]`` = current index of the k-th particle in cell order."""
    n_cells = cell_count.shape[0]
    for c in range(n_cells):
        cell_count[c] = 0
    for i in range(n):
        c = cell_linear(cell_coords(position[i], origin, inv_cell, dims), dims)
        cell_of[i] = c
        slot[i] = ti.atomic_add(cell_count[c], 1)
    total = 0
    ti.loop_config(serialize=True)
    for c in range(n_cells):
        cell_start[c] = total
        total += cell_count[c]
    for i in range(n):
        order[cell_start[cell_of[i]] + slot[i]] = i
    for c in range(n_cells):
        begin = cell_start[c]
        end = begin + cell_count[c]
        for k in range(begin + 1, end):
            key = order[k]
            m = k - 1
            while m >= begin and order[m] > key:
                order[m + 1] = order[m]
                m -= 1
            order[m + 1] = key


@ti.kernel
def gather_vec(src: ti.types.ndarray(dtype=vec3, ndim=1), dst: ti.types.ndarray(dtype=vec3, ndim=1),
               order: ti.types.ndarray(dtype=ti.i32, ndim=1), n: ti.i32):
    for k in range(n):
        dst[k] = src[order[k]]


@ti.kernel
def gather_particles(order: ti.types.ndarray(dtype=ti.i32, ndim=1), n: ti.i32,
                     x: ti.types.ndarray(dtype=vec3, ndim=1), v: ti.types.ndarray(dtype=vec3, ndim=1),
                     w: ti.types.ndarray(dtype=vec3, ndim=1), f: ti.types.ndarray(dtype=vec3, ndim=1),
                     t: ti.types.ndarray(dtype=vec3, ndim=1), r: ti.types.ndarray(ndim=1),
                     m: ti.types.ndarray(ndim=1), pid: ti.types.ndarray(dtype=ti.i32, ndim=1),
                     x2: ti.types.ndarray(dtype=vec3, ndim=1), v2: ti.types.ndarray(dtype=vec3, ndim=1),
                     w2: ti.types.ndarray(dtype=vec3, ndim=1), f2: ti.types.ndarray(dtype=vec3, ndim=1),
                     t2: ti.types.ndarray(dtype=vec3, ndim=1), r2: ti.types.ndarray(ndim=1),
                     m2: ti.types.ndarray(ndim=1), pid2: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    """Reorder the particle arrays: (x2, ...)[k] = (x, ...)[order[k]]."""
    for k in range(n):
        s = order[k]
        x2[k] = x[s]
        v2[k] = v[s]
        w2[k] = w[s]
        f2[k] = f[s]
        t2[k] = t[s]
        r2[k] = r[s]
        m2[k] = m[s]
        pid2[k] = pid[s]


@ti.kernel
def count_cells(position: ti.types.ndarray(dtype=vec3, ndim=1), n: ti.i32, origin: vec3, inv_cell: ti.f64,
                dims: ivec3, cell_count: ti.types.ndarray(dtype=ti.i32, ndim=1),
                cell_start: ti.types.ndarray(dtype=ti.i32, ndim=1)) -> ti.i32:
    """Cell ranges of particles already in cell order (restart path: no reordering).  Returns 1 when the
    particles are not in cell order (then a full sort is needed)."""
    n_cells = cell_count.shape[0]
    for c in range(n_cells):
        cell_count[c] = 0
    unsorted = 0
    for i in range(n):
        c = cell_linear(cell_coords(position[i], origin, inv_cell, dims), dims)
        ti.atomic_add(cell_count[c], 1)
        if i > 0:
            if cell_linear(cell_coords(position[i - 1], origin, inv_cell, dims), dims) > c:
                ti.atomic_max(unsorted, 1)
    total = 0
    ti.loop_config(serialize=True)
    for c in range(n_cells):
        cell_start[c] = total
        total += cell_count[c]
    return unsorted


@ti.kernel
def build_neighbours(position: ti.types.ndarray(dtype=vec3, ndim=1), radius: ti.types.ndarray(ndim=1),
                     n: ti.i32, origin: vec3, inv_cell: ti.f64, dims: ivec3, skin: ti.f64,
                     cell_count: ti.types.ndarray(dtype=ti.i32, ndim=1),
                     cell_start: ti.types.ndarray(dtype=ti.i32, ndim=1),
                     neighbours: ti.types.ndarray(dtype=ti.i32, ndim=2),
                     neighbour_count: ti.types.ndarray(dtype=ti.i32, ndim=1),
                     position_at_build: ti.types.ndarray(dtype=vec3, ndim=1)) -> ti.i32:
    """Verlet list of every particle (both directions) over the 27 surrounding cells; returns the largest
    count so the caller can detect overflow (entries beyond the capacity are dropped, the count is kept)."""
    capacity = neighbours.shape[1]
    largest = 0
    for i in range(n):
        xi = position[i]
        ri = radius[i]
        ci = cell_coords(xi, origin, inv_cell, dims)
        count = 0
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    c = ci + ivec3(dx, dy, dz)
                    if (c >= 0).all() and (c < dims).all():
                        lin = cell_linear(c, dims)
                        begin = cell_start[lin]
                        for j in range(begin, begin + cell_count[lin]):
                            if j != i:
                                d = xi - position[j]
                                cut = ri + radius[j] + skin
                                if d.dot(d) < cut * cut:
                                    if count < capacity:
                                        neighbours[i, count] = j
                                    count += 1
        neighbour_count[i] = count
        position_at_build[i] = xi
        ti.atomic_max(largest, count)
    return largest


class NeighbourGrid:
    """Host-side owner of the grid arrays and the neighbour list (capacities grow on overflow)."""

    def __init__(self, spec: GridSpec, n_particles: int, skin: float, neighbours_per_particle: int = 16):
        self.spec = spec
        self.skin = float(skin)
        self.n = int(n_particles)
        self.capacity = int(neighbours_per_particle)
        self.grow_events = 0
        self.builds = 0
        n = max(self.n, 1)
        self.cell_count = ti.ndarray(ti.i32, shape=spec.n_cells)
        self.cell_start = ti.ndarray(ti.i32, shape=spec.n_cells)
        self.cell_of = ti.ndarray(ti.i32, shape=n)
        self.slot = ti.ndarray(ti.i32, shape=n)
        self.order = ti.ndarray(ti.i32, shape=n)
        self.neighbour_count = ti.ndarray(ti.i32, shape=n)
        self.neighbours = ti.ndarray(ti.i32, shape=(n, self.capacity))

    def _args(self):
        s = self.spec
        return (ti.Vector(list(s.origin), dt=ti.f64), 1.0 / s.cell_size, ti.Vector(list(s.dims), dt=ti.i32))

    def sort(self, position) -> None:
        """Fill ``self.order`` (new position k <- old index order[k]) and the cell ranges."""
        origin, inv_cell, dims = self._args()
        sort_by_cell(position, self.n, origin, inv_cell, dims, self.cell_count, self.cell_start, self.cell_of,
                     self.slot, self.order)

    def cells_in_order(self, position) -> bool:
        """Cell ranges for particles already in cell order; False when they are not."""
        origin, inv_cell, dims = self._args()
        return count_cells(position, self.n, origin, inv_cell, dims, self.cell_count, self.cell_start) == 0

    def build(self, position, radius, position_at_build) -> int:
        """Build the Verlet list from ``position`` (cell ranges must be current); grows capacity on overflow."""
        origin, inv_cell, dims = self._args()
        while True:
            largest = build_neighbours(position, radius, self.n, origin, inv_cell, dims, self.skin,
                                       self.cell_count, self.cell_start, self.neighbours, self.neighbour_count,
                                       position_at_build)
            if largest <= self.capacity:
                break
            self.capacity = int(math.ceil(largest * 1.25)) + 2
            self.neighbours = ti.ndarray(ti.i32, shape=(max(self.n, 1), self.capacity))
            self.grow_events += 1
        self.builds += 1
        return largest

    def nbytes_per_particle(self) -> float:
        return 4.0 * (4 + self.capacity) + 8.0 * self.spec.n_cells / max(self.n, 1)
