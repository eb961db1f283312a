"""Granular beds: fill a box with random non-overlapping spheres, settle them, measure, save, cache.

Pipeline (each step a plain function; :func:`build_bed` chains them and uses the cache):

1. :func:`fill_box` - random sequential addition (RSA) of spheres with radii uniform in
   ``radius * (1 +- polydispersity)`` (numpy ``default_rng(seed)``), uniformly inside the
   container footprint, in a column whose height gives a loose solid fraction ``fill_fraction``
   (default 0.30, below the RSA jamming limit of about 0.38). Overlaps are rejected with a
   k-d tree (scipy), in batches, so the cost is O(N log N) per batch: 100k spheres in a few
   seconds. No sphere overlaps another or a wall.
2. :func:`settle` - run the engine under gravity from rest until the bed is at rest. Criterion
   (checked every ``check_every`` steps, after at least the free-fall time of the fill column
   sqrt(2 H_fill / g) has elapsed): the mean kinetic energy per particle (translational +
   rotational) is below ``ke_threshold_factor * m g d`` with m, d the mean particle mass and
   diameter (default factor 1e-4: for 6 mm plastic spheres an r.m.s. speed of about 3.4 mm/s,
   1 % of the speed of a fall through one diameter). Why not lower: with Coulomb friction
   without history (the default law) contacts cannot stick, so a bed never comes fully to rest:
   it creeps, with kinetic energy wandering between about 1e-5 and 1e-4 m g d per particle for
   a long time after the pile has formed (measured on the 1500-sphere check bed: 0.35 s to reach
   1e-4, then more than 0.8 s more to touch 1e-5). ``max_settle_time`` bounds the run; not
   settling by then is an error.
3. :func:`packing_fraction` - solid fraction in a box away from the walls (``wall_margin``,
   default 2 mean diameters from the side walls and the floor) and the free surface
   (``surface_margin``, default 3 diameters below it), by sampling a regular grid of points
   (spacing d/10) and counting those inside a sphere. The free surface is the median, over
   columns of 2 d x 2 d, of the highest sphere top in each column.
4. :func:`save_bed` / :func:`load_bed` - HDF5 bed files (format below); :class:`BedCache` - a
   directory of settled beds keyed by :func:`bed_key`, a hash of the bed spec and of the model
   parameters that affect settling.

Bed file format (HDF5, format ``sandswim-dem-bed``, version 1), SI units:

- root attributes: ``format``, ``format_version``, ``key`` (cache key), ``engine_version``
  (``dem.version.ENGINE_VERSION``), ``arch`` (backend it was settled on), ``content_sha256``
  (:func:`content_checksum` of the particle arrays, checked on load), ``spec`` (canonical JSON
  of :class:`BedSpec`), ``model`` (canonical JSON of the settling model), one flattened
  attribute per model parameter ``model.<path>`` (e.g. ``model.material.youngs_modulus``),
  ``n_particles``, ``settle_steps``, ``settle_time`` [s], ``kinetic_energy_per_particle`` [J],
  ``kinetic_energy_threshold`` [J], ``packing_fraction`` [1] (NaN when the bed is too small for
  the margins), ``surface_height`` [m], ``fill_top`` [m] (top of the loose fill), ``created_utc``,
  ``conventions``.
- group ``/particles``: one dataset per :class:`dem.state.ParticleArrays` field, rows ordered by
  ``particle_id`` (0..N-1), each with a ``units`` attribute: ``position`` (N,3) f64 [m],
  ``velocity`` (N,3) f64 [m/s], ``angular_velocity`` (N,3) f64 [rad/s], ``radius`` (N,) f64 [m],
  ``mass`` (N,) f64 [kg], ``particle_id`` (N,) int32.

Measured (issue 3 benchmark bed, 100 000 spheres of 6 mm +- 2 %, footprint 0.424 m square):
settled in 42 500 steps (0.425 s simulated), surface at 0.1046 m, packing fraction 0.625; the
1500-sphere check bed: 0.628.

A file that is not a bed file, has a different format version, missing or mis-shaped datasets,
non-finite values, particle arrays that do not match their checksum, particles outside the
container, or (when a model is given) was settled with other model parameters raises
:class:`BedFileError` naming the file and the problem.

Cache: directory ``$SANDSWIM_CACHE/beds`` if ``SANDSWIM_CACHE`` is set, else
``~/.cache/sandswim/beds``; entries ``<key>.h5``, the key covering the engine version and the arch
(:func:`bed_key`). Writes are atomic (temporary name + rename), and a per-key lock file
(``fcntl.flock``) makes a second process wait for the first one's bed instead of settling the same
bed twice. An entry that fails to load is moved aside (``<key>.h5.corrupt-<time>``) with a
:class:`BedCacheWarning` naming it, and rebuilt. A bed that is settling is checkpointed beside its entry
(``<key>.settling.h5``, a :mod:`dem.checkpoint` file with the fill's top and the spec as extra state) every
``SETTLE_CHECKPOINT_EVERY`` steps and when a SIGINT or SIGTERM stops it; the next build resumes from it and gives
the same bed bit for bit (the checks fall on the same steps), then removes it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import fcntl
import hashlib
import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import h5py
import numpy as np

from dem import diagnostics
from dem.io import atomic_path, canonical_json, ensure_writable_dir, stable_hash, to_plain
from dem.version import ENGINE_VERSION

BED_FORMAT = "sandswim-dem-bed"
BED_FORMAT_VERSION = 1
# Bump when the fill or settle algorithm changes, so cached beds from the old one are not reused.
BED_ALGORITHM_VERSION = 1
# Steps between checkpoints of a settling bed in the cache (``<key>.settling.h5``; a SIGINT or SIGTERM also writes
# one): for the study's largest bed (674k spheres) about 115 MB every 3.4e9 particle-steps, i.e. every 10-25 min
# on 2 cores at 2.2-6e6 particle-steps per second.
SETTLE_CHECKPOINT_EVERY = 5_000

PARTICLE_UNITS = {
    "position": "m",
    "velocity": "m/s",
    "angular_velocity": "rad/s",
    "radius": "m",
    "mass": "kg",
    "density": "kg/m^3",
    "particle_id": "1",
    "force": "N",
    "torque": "N m",
    "position_at_build": "m",
}
BED_CONVENTIONS = (
    "SI units; z is up (gravity along -z); rows ordered by particle_id; positions are sphere "
    "centres in the container frame; velocities and angular velocities in the world frame."
)


class BedFileError(ValueError):
    """A bed file is corrupt, of another format, or does not match the requested model/spec."""


class BedCacheWarning(UserWarning):
    """A cached bed file was unreadable or corrupt: it was moved aside and the bed is rebuilt."""


def content_checksum(particles: Mapping[str, np.ndarray]) -> str:
    """sha256 (hex) of the particle arrays: for each name in sorted order, the name, dtype, shape and the
    little-endian C-order bytes.  Stored as the ``content_sha256`` attribute and checked on load."""
    h = hashlib.sha256()
    for name in sorted(particles):
        arr = np.ascontiguousarray(np.asarray(particles[name]))
        arr = arr.astype(arr.dtype.newbyteorder("<"), copy=False)
        h.update(f"{name}|{arr.dtype.str}|{arr.shape}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


class BedSettleError(RuntimeError):
    """A bed did not come to rest within the allowed time, or the engine blew up."""


@dataclasses.dataclass(frozen=True)
class BedSpec:
    """What a bed is made of, apart from the model (material, laws, container, gravity, dt).

    n_particles: number of spheres (>= 1).
    radius: mean sphere radius [m] (> 0).
    polydispersity: radii uniform in radius * (1 +- polydispersity), in [0, 0.5).
    seed: numpy RNG seed of the fill.
    fill_fraction: solid fraction of the initial random fill, in (0, 0.35].
    ke_threshold_factor: settled when the mean kinetic energy per particle < factor * m g d (> 0).
    max_settle_time: simulated time limit of the settling run [s] (> 0).
    check_every: steps between kinetic-energy checks while settling (>= 1).
    """

    n_particles: int
    radius: float
    polydispersity: float = 0.02
    seed: int = 0
    fill_fraction: float = 0.30
    ke_threshold_factor: float = 1e-4
    max_settle_time: float = 3.0
    check_every: int = 500

    def __post_init__(self) -> None:
        _require(isinstance(self.n_particles, (int, np.integer)) and self.n_particles >= 1,
                 "n_particles", self.n_particles, "an integer >= 1")
        _require(_finite(self.radius) and self.radius > 0, "radius", self.radius, "> 0 m")
        _require(_finite(self.polydispersity) and 0 <= self.polydispersity < 0.5,
                 "polydispersity", self.polydispersity, "[0, 0.5)")
        _require(isinstance(self.seed, (int, np.integer)) and self.seed >= 0, "seed", self.seed,
                 "an integer >= 0")
        _require(_finite(self.fill_fraction) and 0 < self.fill_fraction <= 0.35,
                 "fill_fraction", self.fill_fraction, "(0, 0.35]")
        _require(_finite(self.ke_threshold_factor) and self.ke_threshold_factor > 0,
                 "ke_threshold_factor", self.ke_threshold_factor, "> 0")
        _require(_finite(self.max_settle_time) and self.max_settle_time > 0,
                 "max_settle_time", self.max_settle_time, "> 0 s")
        _require(isinstance(self.check_every, (int, np.integer)) and self.check_every >= 1,
                 "check_every", self.check_every, "an integer >= 1")


@dataclasses.dataclass
class SettledBed:
    """A settled bed on the host: particle arrays ordered by particle_id, plus provenance."""

    particles: dict[str, np.ndarray]
    spec: BedSpec
    key: str
    model_json: str
    info: dict[str, Any]

    @property
    def n_particles(self) -> int:
        return int(self.particles["position"].shape[0])

    def particle_arrays(self):
        """The bed as :class:`dem.state.ParticleArrays` (copies), e.g. for ``State.from_particles``."""
        from dem.state import ParticleArrays
        p = self.particles
        return ParticleArrays(position=p["position"].copy(), radius=p["radius"].copy(),
                              mass=p["mass"].copy(), velocity=p["velocity"].copy(),
                              angular_velocity=p["angular_velocity"].copy(),
                              particle_id=p["particle_id"].copy())


def _finite(x: Any) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def _require(ok: bool, name: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ValueError(f"BedSpec.{name} = {value!r} is invalid: allowed {allowed}")


# --------------------------------------------------------------------------------------------
# 1. Fill


def fill_box(lower, upper, spec: BedSpec, *, max_rounds: int = 10_000) -> tuple[np.ndarray, np.ndarray]:
    """Random non-overlapping spheres in the box [lower, upper], from the floor up.

    Returns ``(positions (N,3) f64, radii (N,) f64)``, rows in the order placed (sorted by
    nothing in particular: the RSA draws are uniform in the column). The column height is
    ``sum(4/3 pi r^3) / (fill_fraction * footprint area)``, grown by 5 % whenever 8 rounds of
    candidates were not enough (RSA's acceptance falls as it nears jamming). Raises ValueError
    when the box is too narrow for one sphere or too low for the column.
    """
    from scipy.spatial import cKDTree  # here, not at import: scipy.spatial is 0.9 s of every CLI start

    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    n = spec.n_particles
    rng = np.random.default_rng(spec.seed)
    radii = spec.radius * (1.0 + spec.polydispersity * rng.uniform(-1.0, 1.0, n))
    r_max = spec.radius * (1.0 + spec.polydispersity)
    extent = upper - lower
    if np.any(extent[:2] <= 2.0 * r_max) or extent[2] <= 2.0 * r_max:
        raise ValueError(f"container extent {extent.tolist()} m is too small for spheres of "
                         f"radius up to {r_max:g} m")
    area = float(extent[0] * extent[1])
    column = float(np.sum(4.0 / 3.0 * np.pi * radii**3) / (spec.fill_fraction * area))
    lo = lower + r_max
    hi = np.array([upper[0] - r_max, upper[1] - r_max, lower[2] + max(column, 2.0 * r_max) - r_max])
    placed = np.empty((0, 3))
    # Two spheres overlap when their centres are closer than the sum of their radii; using
    # 2 r_max is conservative (never accepts an overlap) and keeps one query radius.
    clearance = 2.0 * r_max
    for round_index in range(1, max_rounds + 1):
        missing = n - len(placed)
        if missing == 0:
            break
        candidates = rng.uniform(lo, hi, size=(max(4 * missing, 256), 3))
        if len(placed):
            dist, _ = cKDTree(placed).query(candidates, k=1, distance_upper_bound=clearance)
            candidates = candidates[dist >= clearance]
        if len(candidates) > 1:
            pairs = cKDTree(candidates).query_pairs(clearance, output_type="ndarray")
            keep = np.ones(len(candidates), dtype=bool)
            keep[pairs.max(axis=1)] = False  # of each clashing pair keep the earlier draw
            candidates = candidates[keep]
        placed = np.vstack([placed, candidates[:missing]])
        if round_index % 8 == 0:
            hi[2] += 0.05 * column
        if hi[2] + r_max > upper[2]:
            raise ValueError(
                f"container height {extent[2]:g} m is too low for a loose fill of {n} spheres "
                f"(needs more than {hi[2] + r_max - lower[2]:.4g} m at fill_fraction "
                f"{spec.fill_fraction}); raise the container's upper z")
    else:  # pragma: no cover - only with absurd max_rounds
        raise RuntimeError(f"fill_box placed {len(placed)} of {n} spheres in {max_rounds} rounds")
    return placed, radii


def fill_height(spec: BedSpec, footprint_area: float, packing: float = 0.60) -> float:
    """Expected settled bed height [m] of ``spec`` over ``footprint_area`` [m^2]."""
    volume = spec.n_particles * 4.0 / 3.0 * np.pi * spec.radius**3 * (1.0 + spec.polydispersity**2)
    return volume / (packing * footprint_area)


def particles_for_height(height: float, footprint_area: float, radius: float,
                         packing: float = 0.60) -> int:
    """Number of spheres of mean radius ``radius`` that settle to about ``height`` [m]."""
    return int(round(packing * footprint_area * height / (4.0 / 3.0 * np.pi * radius**3)))


def check_inside(positions: np.ndarray, radii: np.ndarray, lower, upper, *, open_top: bool = True,
                 tolerance: float = 0.5, what: str = "particles") -> None:
    """Raise ValueError naming the first particle whose sphere is outside the box.

    A sphere may poke into a wall by up to ``tolerance`` times its radius (settled beds press
    slightly into the walls); with ``open_top`` the upper z bound is not checked.
    """
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3 or radii.shape != (positions.shape[0],):
        raise ValueError(f"{what}: position must be (N,3) and radius (N,), got "
                         f"{positions.shape} and {radii.shape}")
    if not np.all(np.isfinite(positions)):
        bad = int(np.argwhere(~np.isfinite(positions))[0, 0])
        raise ValueError(f"{what}: particle {bad} has a non-finite position {positions[bad].tolist()}")
    if not np.all(np.isfinite(radii)) or np.any(radii <= 0):
        bad = int(np.argwhere(~(np.isfinite(radii) & (radii > 0)))[0, 0])
        raise ValueError(f"{what}: particle {bad} has radius {radii[bad]!r}; allowed > 0 m")
    slack = (1.0 - tolerance) * radii[:, None]
    lo_ok = positions >= np.asarray(lower)[None, :] + slack
    hi_ok = positions <= np.asarray(upper)[None, :] - slack
    if open_top:
        hi_ok[:, 2] = True
    ok = np.all(lo_ok & hi_ok, axis=1)
    if not np.all(ok):
        bad = int(np.argmin(ok))
        raise ValueError(
            f"{what}: particle {bad} at {positions[bad].tolist()} m (radius {radii[bad]:g} m) is "
            f"outside the container [{list(map(float, lower))}, {list(map(float, upper))}] m")


# --------------------------------------------------------------------------------------------
# 3. Packing fraction


def packing_fraction(positions, radii, lower, upper, *, wall_margin: float | None = None,
                     surface_margin: float | None = None, spacing: float | None = None) -> dict:
    """Solid fraction of a bed away from the side walls, the floor and the free surface.

    Margins and the sampling spacing default to 2 d, 3 d and d/10 (d the mean diameter).
    Returns ``{"packing_fraction", "surface_height", "region_lower", "region_upper",
    "n_samples"}``; raises ValueError when the bed is too small for the margins.
    """
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    d = 2.0 * float(np.mean(radii))
    wall_margin = 2.0 * d if wall_margin is None else wall_margin
    surface_margin = 3.0 * d if surface_margin is None else surface_margin
    spacing = d / 10.0 if spacing is None else spacing
    surface = surface_height(positions, radii, lower, upper)
    region_lo = np.array([lower[0] + wall_margin, lower[1] + wall_margin, lower[2] + wall_margin])
    region_hi = np.array([upper[0] - wall_margin, upper[1] - wall_margin, surface - surface_margin])
    if np.any(region_hi - region_lo < 2 * spacing):
        raise ValueError(
            f"bed too small to measure a packing fraction: measurement box {region_lo.tolist()} - "
            f"{region_hi.tolist()} m is empty (surface at {surface:.4g} m, margins "
            f"{wall_margin:.3g} m from walls, {surface_margin:.3g} m below the surface)")
    from scipy.spatial import cKDTree

    axes = [np.arange(a + spacing / 2, b, spacing) for a, b in zip(region_lo, region_hi)]
    tree = cKDTree(positions)
    r_max = float(radii.max())
    inside_count = 0
    n_samples = 0
    # Slab by slab along x to bound memory.
    gy, gz = np.meshgrid(axes[1], axes[2], indexing="ij")
    gy, gz = gy.ravel(), gz.ravel()
    for x in axes[0]:
        pts = np.column_stack([np.full_like(gy, x), gy, gz])
        dist, idx = tree.query(pts, k=4, distance_upper_bound=r_max)
        valid = np.isfinite(dist)
        idx_safe = np.where(valid, idx, 0)
        inside = np.any(valid & (dist < radii[idx_safe]), axis=1)
        inside_count += int(inside.sum())
        n_samples += len(pts)
    return {
        "packing_fraction": inside_count / n_samples,
        "surface_height": float(surface),
        "region_lower": region_lo.tolist(),
        "region_upper": region_hi.tolist(),
        "n_samples": n_samples,
    }


def surface_height(positions, radii, lower, upper, column: float | None = None) -> float:
    """Free-surface height [m]: median over 2d x 2d columns of the highest sphere top."""
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    column = 4.0 * float(np.mean(radii)) if column is None else column
    nx = max(1, int((upper[0] - lower[0]) // column))
    ny = max(1, int((upper[1] - lower[1]) // column))
    ix = np.clip(((positions[:, 0] - lower[0]) / (upper[0] - lower[0]) * nx).astype(int), 0, nx - 1)
    iy = np.clip(((positions[:, 1] - lower[1]) / (upper[1] - lower[1]) * ny).astype(int), 0, ny - 1)
    tops = np.full(nx * ny, -np.inf)
    np.maximum.at(tops, ix * ny + iy, positions[:, 2] + radii)
    tops = tops[np.isfinite(tops)]
    return float(np.median(tops))


# --------------------------------------------------------------------------------------------
# 4. Bed files and the cache


def flatten_attrs(plain: Any, prefix: str) -> dict[str, Any]:
    """Flatten nested plain data (from :func:`dem.io.to_plain`) to ``prefix.a.b`` -> scalar."""
    out: dict[str, Any] = {}
    if isinstance(plain, dict):
        for k, v in plain.items():
            if k == "__type__":
                continue
            out.update(flatten_attrs(v, f"{prefix}.{k}"))
    elif isinstance(plain, list):
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in plain) and plain:
            out[prefix] = np.asarray(plain, dtype=np.float64)
        else:
            out[prefix] = json.dumps(plain)
    elif plain is None:
        out[prefix] = "None"
    else:
        out[prefix] = plain
    return out


def save_bed(path: str | os.PathLike, bed: SettledBed) -> Path:
    """Write ``bed`` to ``path`` atomically (format in the module docstring)."""
    path = Path(path)
    ensure_writable_dir(path.parent, what="bed directory")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = BED_FORMAT
            f.attrs["format_version"] = BED_FORMAT_VERSION
            f.attrs["key"] = bed.key
            f.attrs["spec"] = canonical_json(bed.spec)
            f.attrs["model"] = bed.model_json
            f.attrs["n_particles"] = bed.n_particles
            f.attrs["engine_version"] = ENGINE_VERSION
            f.attrs["arch"] = current_arch()
            f.attrs["content_sha256"] = content_checksum(bed.particles)
            f.attrs["created_utc"] = datetime.datetime.now(datetime.timezone.utc).isoformat()
            f.attrs["conventions"] = BED_CONVENTIONS
            for name, value in flatten_attrs(json.loads(bed.model_json), "model").items():
                f.attrs[name] = value
            for name, value in bed.info.items():
                f.attrs[name] = value
            group = f.create_group("particles")
            for name, array in bed.particles.items():
                ds = group.create_dataset(name, data=np.asarray(array))
                ds.attrs["units"] = PARTICLE_UNITS.get(name, "")
    return path


REQUIRED_PARTICLE_FIELDS = ("position", "velocity", "angular_velocity", "radius", "mass", "particle_id")


def load_bed(path: str | os.PathLike, *, model_json: str | None = None,
             spec: BedSpec | None = None, container: tuple | None = None) -> SettledBed:
    """Read and check a bed file; raise :class:`BedFileError` on any problem.

    ``model_json`` / ``spec``: when given, the file must have been settled with exactly these
    (canonical JSON compared). ``container``: ``(lower, upper, open_top)``; when given every
    sphere must lie inside it.
    """
    path = Path(path)
    if not path.is_file():
        raise BedFileError(f"bed file {str(path)!r} does not exist")
    try:
        return _load_bed(path, model_json, spec, container)
    except BedFileError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:   # damaged metadata, odd h5py errors
        raise BedFileError(f"bed file {str(path)!r} is corrupt: {type(exc).__name__}: {exc}") from exc


def _load_bed(path: Path, model_json, spec, container) -> SettledBed:
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise BedFileError(f"bed file {str(path)!r} is not a readable HDF5 file ({exc})") from exc
    with f:
        fmt = _attr_str(f.attrs.get("format"))
        if fmt != BED_FORMAT:
            raise BedFileError(f"{str(path)!r} is not a sandswim bed file (format attribute "
                               f"{fmt!r}, expected {BED_FORMAT!r})")
        version = int(f.attrs.get("format_version", -1))
        if version != BED_FORMAT_VERSION:
            raise BedFileError(f"bed file {str(path)!r} has format_version {version}; this code "
                               f"reads version {BED_FORMAT_VERSION}")
        stored_model = _attr_str(f.attrs.get("model"))
        stored_spec = _attr_str(f.attrs.get("spec"))
        if model_json is not None and stored_model != model_json:
            raise BedFileError(f"bed file {str(path)!r} was settled with other model parameters: "
                               + _describe_difference(stored_model, model_json))
        if spec is not None and stored_spec != canonical_json(spec):
            raise BedFileError(f"bed file {str(path)!r} was made from another bed spec: "
                               + _describe_difference(stored_spec, canonical_json(spec)))
        if "particles" not in f or not isinstance(f["particles"], h5py.Group):
            raise BedFileError(f"bed file {str(path)!r} has no /particles group")
        try:
            particles = {name: ds[()] for name, ds in f["particles"].items()}
        except OSError as exc:
            raise BedFileError(f"bed file {str(path)!r} is corrupt: {exc}") from exc
        attrs = {k: _plain_attr(v) for k, v in f.attrs.items()}
    n = int(attrs.get("n_particles", -1))
    for name in REQUIRED_PARTICLE_FIELDS:
        if name not in particles:
            raise BedFileError(f"bed file {str(path)!r} lacks /particles/{name}")
    for name, array in particles.items():
        if array.shape[:1] != (n,):
            raise BedFileError(f"bed file {str(path)!r}: /particles/{name} has shape {array.shape}, "
                               f"expected ({n}, ...) for n_particles = {n}")
        if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
            raise BedFileError(f"bed file {str(path)!r}: /particles/{name} has non-finite values")
    for name in ("position", "velocity", "angular_velocity"):
        if particles[name].shape != (n, 3):
            raise BedFileError(f"bed file {str(path)!r}: /particles/{name} has shape "
                               f"{particles[name].shape}, expected ({n}, 3)")
    stored_sum = attrs.get("content_sha256")
    if stored_sum is None:
        raise BedFileError(f"bed file {str(path)!r} has no content checksum (content_sha256)")
    if content_checksum(particles) != stored_sum:
        raise BedFileError(f"bed file {str(path)!r} is corrupt: its particle arrays do not match their "
                           "content checksum (content_sha256)")
    if container is not None:
        lower, upper, open_top = container
        try:
            check_inside(particles["position"], particles["radius"], lower, upper,
                         open_top=open_top, what=f"bed file {str(path)!r}")
        except ValueError as exc:
            raise BedFileError(str(exc)) from exc
    try:
        spec_obj = BedSpec(**{k: v for k, v in json.loads(stored_spec).items() if k != "__type__"})
    except (TypeError, ValueError) as exc:
        raise BedFileError(f"bed file {str(path)!r} has an unreadable spec attribute: {exc}") from exc
    info_keys = ("settle_steps", "settle_time", "kinetic_energy_per_particle", "packing_fraction",
                 "surface_height", "fill_top")
    info = {k: attrs[k] for k in info_keys if k in attrs}
    return SettledBed(particles=particles, spec=spec_obj, key=str(attrs.get("key", "")),
                      model_json=stored_model, info=info)


def _attr_str(value: Any) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    return None if value is None else str(value)


def _plain_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    return value


def _describe_difference(stored: str | None, wanted: str) -> str:
    try:
        a = flatten_attrs(json.loads(stored or "{}"), "")
        b = flatten_attrs(json.loads(wanted), "")
    except json.JSONDecodeError:
        return "stored parameters are unreadable"
    diffs = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key, "<missing>"), b.get(key, "<missing>")
        if not np.array_equal(np.asarray(va, dtype=object), np.asarray(vb, dtype=object)):
            diffs.append(f"{key.lstrip('.')}: file {va!r}, wanted {vb!r}")
    return "; ".join(diffs[:6]) + (" ..." if len(diffs) > 6 else "") if diffs else "(no field differs?)"


def default_cache_dir() -> Path:
    """``$SANDSWIM_CACHE/beds`` if set, else ``~/.cache/sandswim/beds``."""
    root = os.environ.get("SANDSWIM_CACHE")
    return (Path(root).expanduser() if root else Path.home() / ".cache" / "sandswim") / "beds"


def current_arch() -> str:
    """The compute backend beds are settled on: "cpu" (any CPU), "cuda", "vulkan", ... (the arch Taichi
    really runs, ``dem.runtime``; "cpu" before the runtime is initialised)."""
    from dem import runtime
    if not runtime.is_initialised():
        return "cpu"
    actual = runtime.settings()["actual_arch"]
    return "cpu" if actual in ("x64", "arm64", "cpu") else actual


def bed_key(spec: BedSpec, model_json: str, arch: str | None = None) -> str:
    """Cache key: hash of the spec, the settling model, the bed algorithm version, the engine version
    (``dem.version.ENGINE_VERSION``: beds of an older engine are never reused) and the arch (None: the
    current one, :func:`current_arch`; another backend's floating point gives another bed)."""
    return stable_hash({"spec": spec, "model": json.loads(model_json), "algorithm": BED_ALGORITHM_VERSION,
                        "engine_version": ENGINE_VERSION, "arch": current_arch() if arch is None else arch},
                       length=20)


class BedCache:
    """A directory of settled beds, ``<key>.h5``; safe for several processes at once."""

    def __init__(self, directory: str | os.PathLike | None = None):
        self.directory = ensure_writable_dir(default_cache_dir() if directory is None else directory,
                                             what="bed cache directory")

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.h5"

    def settling_path(self, key: str) -> Path:
        """The checkpoint of a bed that is still settling (:func:`settle_bed`); removed once the bed is stored."""
        return self.directory / f"{key}.settling.h5"

    @staticmethod
    def move_aside(path: Path) -> Path:
        """Rename a bad cache file to ``<name>.corrupt-<UTC time>`` (kept for inspection); returns the new path."""
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        aside = path.with_name(f"{path.name}.corrupt-{stamp}")
        os.replace(path, aside)
        return aside

    @contextlib.contextmanager
    def lock(self, key: str) -> Iterator[None]:
        """Exclusive per-key lock: a second process builds nothing while the first settles."""
        lock_path = self.directory / f"{key}.lock"
        with open(lock_path, "a") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    def get_or_build(self, key: str, build: Callable[[], SettledBed], *,
                     model_json: str, spec: BedSpec) -> tuple[SettledBed, bool]:
        """Return ``(bed, from_cache)``: the cached bed for ``key`` or ``build()``'s, stored.

        A cached file that fails to load (corrupt, truncated, a bad checksum, other format) is moved aside
        as ``<key>.h5.corrupt-<UTC time>`` with a :class:`BedCacheWarning` naming both files, then rebuilt.
        """
        with self.lock(key):
            path = self.path(key)
            if path.exists():
                try:
                    return load_bed(path, model_json=model_json, spec=spec), True
                except BedFileError as exc:
                    aside = self.move_aside(path)
                    warnings.warn(f"bed cache file {str(path)!r} is unusable ({exc}); moved it to "
                                  f"{str(aside)!r} and rebuilding the bed", BedCacheWarning, stacklevel=2)
            bed = build()
            save_bed(path, bed)
            self.settling_path(key).unlink(missing_ok=True)
            return bed, False


# --------------------------------------------------------------------------------------------
# 2. Settle, and the whole pipeline


def settling_model_json(model) -> str:
    """Canonical JSON of the model fields that shape a settled bed (all but the body laws)."""
    plain = to_plain(model)
    plain.pop("particle_body", None)
    return json.dumps(plain, sort_keys=True, separators=(",", ":"))


def _container_of(model) -> tuple[np.ndarray, np.ndarray, bool]:
    c = model.container
    return np.asarray(c.lower, dtype=np.float64), np.asarray(c.upper, dtype=np.float64), bool(c.open_top)


def _gravity_magnitude(model) -> float:
    g = float(np.linalg.norm(model.gravity))
    if not g > 0:
        raise ValueError("settling a bed needs gravity: Model.gravity is zero")
    return g


def fill_particles(model, spec: BedSpec) -> tuple[dict[str, np.ndarray], float]:
    """The random fill of :func:`fill_box` as particle arrays at rest (ordered by particle_id).

    Returns ``(particles, fill_top)`` with ``fill_top`` the highest sphere top [m].
    """
    lower, upper, _ = _container_of(model)
    positions, radii = fill_box(lower, upper, spec)
    mass = model.material.density * 4.0 / 3.0 * np.pi * radii**3
    n = spec.n_particles
    particles = {
        "position": positions, "velocity": np.zeros((n, 3)), "angular_velocity": np.zeros((n, 3)),
        "radius": radii, "mass": mass, "particle_id": np.arange(n, dtype=np.int32),
    }
    return particles, float(np.max(positions[:, 2] + radii))


def make_engine_and_state(model, particles: Mapping[str, np.ndarray], fixed_point_sums: bool = False):
    """Engine and device state for host particle arrays (needs ``dem.runtime.init`` first).
    ``fixed_point_sums``: ``Engine.fixed_point_sums`` for this engine (benchmarks; beds are settled without:
    the bed key does not name it)."""
    from dem.state import ParticleArrays, State
    from dem.step import Engine

    arrays = ParticleArrays(position=particles["position"], radius=particles["radius"],
                            mass=particles["mass"], velocity=particles["velocity"],
                            angular_velocity=particles["angular_velocity"],
                            particle_id=particles["particle_id"])
    state = State.from_particles(arrays)
    engine = Engine(model)
    engine.fixed_point_sums = bool(fixed_point_sums)
    engine.prepare(state)  # validates the state and the time step before any long work
    return engine, state


def settle(engine, state, model, spec: BedSpec, fill_top: float,
           progress: Callable[[int, float], None] | None = None, *, start_step: int = 0,
           checkpoint: Callable[[int], None] | None = None,
           checkpoint_every: int | None = None) -> dict[str, Any]:
    """Step until the bed is at rest (criterion in the module docstring); returns statistics.

    The state is stepped in chunks that end on multiples of ``spec.check_every`` (counted from the fill), so a
    settling resumed at ``start_step`` (a step a checkpoint was taken at) checks the kinetic energy at the same
    steps as one that never stopped, and gives the same bed bit for bit. ``checkpoint(steps)``, when given, is
    called (after a chunk's checks) every time ``steps`` passes a multiple of ``checkpoint_every``, and at the
    chunk in which a SIGINT or SIGTERM arrives; the signal then acts (``dem.simulation``'s deferred signals). It is
    never called for the settled state: that is the bed.

    Raises :class:`BedSettleError` when the engine reports a blow-up or the bed is still moving
    after ``spec.max_settle_time``.
    """
    from dem.simulation import deferred_signals

    g = _gravity_magnitude(model)
    dt = float(engine.prepare(state))
    host = state.to_numpy()
    radii, mass = host["radius"], host["mass"]
    threshold = spec.ke_threshold_factor * float(np.mean(mass)) * g * 2.0 * float(np.mean(radii))
    lower = _container_of(model)[0]
    min_time = math.sqrt(2.0 * max(fill_top - lower[2], 0.0) / g)
    max_steps = int(math.ceil(spec.max_settle_time / dt))
    steps = int(start_step)
    ke = math.inf
    settled = False
    with deferred_signals() as pending:
        while steps < max_steps:
            chunk = min(spec.check_every - steps % spec.check_every, max_steps - steps)
            engine.step(state, chunk)
            steps += chunk
            problem = diagnostics.health(engine, state)
            if problem is not None:
                raise BedSettleError(f"bed blew up while settling at step {steps}: particle "
                                     f"{problem[0]}: {problem[1]}")
            ke = float(diagnostics.kinetic_energy(engine, state)) / spec.n_particles
            if progress is not None:
                progress(steps, ke / threshold)
            if steps * dt >= min_time and ke < threshold:
                settled = True
                break
            periodic = checkpoint_every is not None and steps // checkpoint_every > (steps - chunk) // checkpoint_every
            if checkpoint is not None and (pending or periodic):
                checkpoint(steps)
            if pending:
                break
    if not settled:   # a signal whose handler returned, or the time limit
        raise BedSettleError(
            f"bed not settled after max_settle_time = {spec.max_settle_time} s ({steps} steps): "
            f"kinetic energy per particle {ke:.3g} J, threshold {threshold:.3g} J "
            f"(ke_threshold_factor {spec.ke_threshold_factor} x m g d); raise max_settle_time"
            if steps >= max_steps else f"settling interrupted at step {steps}")
    return {"settle_steps": steps, "settle_time": steps * dt,
            "kinetic_energy_per_particle": ke, "kinetic_energy_threshold": threshold}


def _settling_checkpoint(path: Path | None, model, spec: BedSpec):
    """The settling checkpoint at ``path`` for this model and spec, or None when there is none; one that is
    unreadable or for another bed is moved aside with a :class:`BedCacheWarning` (settling starts from the fill)."""
    from dem.checkpoint import CheckpointError, read_checkpoint

    if path is None or not path.exists():
        return None
    try:
        ckpt = read_checkpoint(path, model_json=settling_model_json(model))
        if ckpt.extra_state.get("spec") != canonical_json(spec):
            raise CheckpointError("it was written for another bed spec")
        return ckpt
    except (CheckpointError, OSError, KeyError) as exc:
        aside = BedCache.move_aside(path)
        warnings.warn(f"settling checkpoint {str(path)!r} is unusable ({exc}); moved it to {str(aside)!r} and "
                      "settling from the fill", BedCacheWarning, stacklevel=3)
        return None


def settle_bed(model, spec: BedSpec, *, progress: Callable[[int, float], None] | None = None,
               checkpoint_path: str | os.PathLike | None = None,
               checkpoint_every: int | None = None) -> SettledBed:
    """Fill, settle and measure a bed (no cache). Needs ``dem.runtime.init`` first.

    checkpoint_path: where the settling is checkpointed (every ``checkpoint_every`` steps, and when a SIGINT or
    SIGTERM stops it) and resumed from if the file is there; the bed is the same bit for bit. The caller removes
    the file once the bed is stored (:meth:`BedCache.get_or_build` does). None: no checkpoints.
    checkpoint_every: steps between checkpoints (None: ``SETTLE_CHECKPOINT_EVERY``).
    """
    from dem.checkpoint import write_checkpoint

    path = None if checkpoint_path is None else Path(checkpoint_path)
    model_json = settling_model_json(model)
    lower, upper, open_top = _container_of(model)
    resumed = _settling_checkpoint(path, model, spec)
    if resumed is None:
        particles, fill_top = fill_particles(model, spec)
        check_inside(particles["position"], particles["radius"], lower, upper, open_top=open_top,
                     tolerance=0.0, what="bed fill")
        engine, state = make_engine_and_state(model, particles)
        start_step = 0
    else:
        from dem.state import State
        from dem.step import Engine
        state = State.from_numpy(resumed.state)
        engine = Engine(model)
        fill_top, start_step = float(resumed.extra_state["fill_top"]), resumed.step
        if hasattr(progress, "resumed_at"):
            progress.resumed_at(start_step)
    dt = float(engine.prepare(state))

    def save(steps: int) -> None:
        write_checkpoint(path, state.to_numpy(), step=steps, time=steps * dt, model_json=model_json,
                         extra_state={"fill_top": fill_top, "spec": canonical_json(spec)})

    info = settle(engine, state, model, spec, fill_top, progress=progress, start_step=start_step,
                  checkpoint=None if path is None else save,
                  checkpoint_every=SETTLE_CHECKPOINT_EVERY if checkpoint_every is None else checkpoint_every)
    host = state.to_numpy()
    order = np.argsort(host["particle_id"], kind="stable")
    settled = {name: np.ascontiguousarray(np.asarray(host[name])[order])
               for name in ("position", "velocity", "angular_velocity", "radius", "mass", "particle_id")}
    check_inside(settled["position"], settled["radius"], lower, upper, open_top=open_top,
                 what="settled bed")
    try:
        pf = packing_fraction(settled["position"], settled["radius"], lower, upper)
        info["packing_fraction"] = pf["packing_fraction"]
        info["surface_height"] = pf["surface_height"]
    except ValueError:  # too small a bed for the margins: store the surface only
        info["packing_fraction"] = float("nan")
        info["surface_height"] = surface_height(settled["position"], settled["radius"], lower, upper)
    info["fill_top"] = fill_top
    return SettledBed(particles=settled, spec=spec, key=bed_key(spec, model_json),
                      model_json=model_json, info=info)


def build_bed(model, spec: BedSpec, *, cache: "BedCache | str | os.PathLike | bool | None" = True,
              progress: Callable[[int, float], None] | None = None) -> tuple[SettledBed, bool]:
    """A settled bed for ``(model, spec)``: from the cache when there, else settled and stored.

    cache: True -> :func:`default_cache_dir`; a path or :class:`BedCache`; False/None -> no cache.
    Returns ``(bed, from_cache)``. Needs ``dem.runtime.init`` first when it must settle.
    """
    if cache is False or cache is None:
        return settle_bed(model, spec, progress=progress), False
    if not isinstance(cache, BedCache):
        cache = BedCache(None if cache is True else cache)
    model_json = settling_model_json(model)
    key = bed_key(spec, model_json)
    return cache.get_or_build(key, lambda: settle_bed(model, spec, progress=progress,
                                                      checkpoint_path=cache.settling_path(key)),
                              model_json=model_json, spec=spec)



# --------------------------------------------------------------------------------------------
# Standard beds and the packing-fraction check of the verification suite


def plastic_sphere_model(footprint: tuple[float, float], height: float, *, dt: float = 1e-5,
                         friction: float = 0.1, tsuji_alpha: str = "exact"):
    """The project's medium (REFERENCE.md section 6): 6 mm-class plastic spheres, E = 5e7 Pa,
    nu = 0.3, rho = 1060 kg/m^3, e = 0.5, mu_pp = mu_pw = ``friction``, x_gamma_t = 1, in an
    open box ``footprint`` (x, y) [m] by ``height`` [m] from the origin, gravity 9.81 m/s^2 -z.
    ``tsuji_alpha``: the ContactLaw's alpha(e) ("exact", the default, or "polynomial" for LAMMPS parity)."""
    from dem.model import Container, ContactLaw, Material, Model

    return Model(material=Material(youngs_modulus=5e7, poisson_ratio=0.3, density=1060.0,
                                   restitution=0.5),
                 particle_particle=ContactLaw(friction=friction, x_gamma_t=1.0, tsuji_alpha=tsuji_alpha),
                 particle_wall=ContactLaw(friction=friction, x_gamma_t=1.0, tsuji_alpha=tsuji_alpha),
                 particle_body=ContactLaw(friction=0.4, tsuji_alpha=tsuji_alpha),
                 container=Container(lower=(0.0, 0.0, 0.0),
                                     upper=(float(footprint[0]), float(footprint[1]), float(height)),
                                     open_top=True),
                 gravity=(0.0, 0.0, -9.81), dt=dt)


def footprint_for(n_particles: int, depth: float, radius: float = 0.003,
                  packing: float = 0.60) -> float:
    """Side [m] of a square footprint that n_particles fill to ``depth`` [m] at ``packing``."""
    volume = n_particles * 4.0 / 3.0 * np.pi * radius**3
    return float(math.sqrt(volume / (packing * depth)))


def container_height_for(spec: BedSpec, footprint_area: float, depth: float) -> float:
    """A container height that holds the loose fill column (with room for RSA's growth)."""
    column = spec.n_particles * 4.0 / 3.0 * np.pi * spec.radius**3 / (spec.fill_fraction * footprint_area)
    return float(max(depth, 1.5 * column + 4.0 * spec.radius))


PACKING_CHECK_EXPECTED = (0.57, 0.64)


def packing_check_bed(n_particles: int = 1500, seed: int = 0):
    """(model, spec) of the verification bed: 6 mm spheres +-2 %, 12 x 12 diameters footprint."""
    radius = 0.003
    side = 12 * 2 * radius
    spec = BedSpec(n_particles=n_particles, radius=radius, polydispersity=0.02, seed=seed)
    height = container_height_for(spec, side * side, 0.0)
    return plastic_sphere_model((side, side), height), spec


def check_packing_fraction(n_particles: int = 1500, seed: int = 0, cache: Any = False) -> dict:
    """Verification check: a settled bed's packing fraction lies in 0.57-0.64 (random loose to
    random close packing, REFERENCE.md section 6). Settles a fresh ~1500-sphere bed (no cache
    by default) with the project's medium; initialises the Taichi runtime (CPU) if needed."""
    from dem import runtime

    if not runtime.is_initialised():
        runtime.init("cpu")
    model, spec = packing_check_bed(n_particles, seed)
    bed, _ = build_bed(model, spec, cache=cache)
    measured = float(bed.info["packing_fraction"])
    lo, hi = PACKING_CHECK_EXPECTED
    return {"name": "packing_fraction", "measured": measured, "expected": f"{lo}-{hi}",
            "tolerance": 0.0, "unit": "-", "passed": bool(lo <= measured <= hi)}
