"""Beds: random fill, packing fraction, bed files and the cache (numpy parts; settling is in
test_dem_bed_settle below, which needs the engine)."""

import dataclasses
import multiprocessing
import os
import signal
import time

import h5py
import numpy as np
import pytest
from scipy.spatial import cKDTree

from dem import bed as bedmod
from dem.checkpoint import read_checkpoint
from dem.bed import (BedCache, BedFileError, BedSpec, SettledBed, bed_key, check_inside, fill_box,
                     load_bed, packing_fraction, save_bed)


def test_fill_is_random_non_overlapping_inside_and_seeded():
    spec = BedSpec(n_particles=3000, radius=0.003, polydispersity=0.02, seed=4)
    lower, upper = np.zeros(3), np.array([0.08, 0.06, 0.5])
    pos, rad = fill_box(lower, upper, spec)
    assert pos.shape == (3000, 3) and rad.shape == (3000,)
    assert rad.min() >= 0.003 * 0.98 and rad.max() <= 0.003 * 1.02 and np.ptp(rad) > 0.003 * 0.03
    pairs = cKDTree(pos).query_pairs(2 * rad.max(), output_type="ndarray")
    gaps = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1) - rad[pairs].sum(axis=1)
    assert len(pairs) == 0 or gaps.min() >= 0.0
    check_inside(pos, rad, lower, upper, open_top=False, tolerance=0.0)
    again, _ = fill_box(lower, upper, spec)
    assert np.array_equal(pos, again)
    other, _ = fill_box(lower, upper, BedSpec(n_particles=3000, radius=0.003, seed=5))
    assert not np.array_equal(pos, other)
    # uniform over the footprint: each quadrant holds about a quarter
    quadrant = (pos[:, 0] > 0.04).astype(int) * 2 + (pos[:, 1] > 0.03)
    assert np.all(np.abs(np.bincount(quadrant) / 3000 - 0.25) < 0.04)


def test_fill_refuses_a_too_low_container():
    spec = BedSpec(n_particles=2000, radius=0.003)
    with pytest.raises(ValueError, match="too low"):
        fill_box(np.zeros(3), np.array([0.05, 0.05, 0.05]), spec)


def test_bed_spec_validation_names_the_field():
    with pytest.raises(ValueError, match="radius"):
        BedSpec(n_particles=10, radius=-1.0)
    with pytest.raises(ValueError, match="polydispersity"):
        BedSpec(n_particles=10, radius=0.003, polydispersity=0.7)
    with pytest.raises(ValueError, match="n_particles"):
        BedSpec(n_particles=0, radius=0.003)


def test_check_inside_names_the_particle():
    pos = np.array([[0.5, 0.5, 0.5], [0.5, 1.2, 0.5]])
    with pytest.raises(ValueError, match="particle 1"):
        check_inside(pos, np.full(2, 0.01), np.zeros(3), np.ones(3))


def _lattice(kind, a, n):
    base = {"sc": [[0, 0, 0]], "fcc": [[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]}[kind]
    cells = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return (cells[:, None, :] + np.array(base)[None]).reshape(-1, 3) * a


@pytest.mark.parametrize("kind, radius_over_a, exact", [
    ("sc", 0.5, np.pi / 6), ("fcc", np.sqrt(2) / 4, np.pi / (3 * np.sqrt(2))), ("sc", 0.4, 4 / 3 * np.pi * 0.4**3)])
def test_packing_fraction_of_lattices(kind, radius_over_a, exact):
    a = 0.01
    pos = _lattice(kind, a, 8) + a * 0.25
    rad = np.full(len(pos), radius_over_a * a)
    # margins chosen so that the measurement box spans whole unit cells (4 x 4 x 4)
    surface = pos[:, 2].max() + rad[0]
    result = packing_fraction(pos, rad, np.zeros(3), np.full(3, 8 * a), wall_margin=2 * a,
                              surface_margin=surface - 6 * a, spacing=a / 17.3)
    assert result["surface_height"] == pytest.approx(surface)
    assert result["region_upper"][2] - result["region_lower"][2] == pytest.approx(4 * a)
    assert result["packing_fraction"] == pytest.approx(exact, abs=0.005)


def _tiny_bed(n=50, seed=0, model_json='{"m":1}'):
    rng = np.random.default_rng(seed)
    spec = BedSpec(n_particles=n, radius=0.003, seed=seed)
    particles = {"position": rng.uniform(0.01, 0.05, (n, 3)), "velocity": np.zeros((n, 3)),
                 "angular_velocity": np.zeros((n, 3)), "radius": np.full(n, 0.003),
                 "mass": np.full(n, 1e-4), "particle_id": np.arange(n, dtype=np.int32)}
    return SettledBed(particles=particles, spec=spec, key=bed_key(spec, model_json),
                      model_json=model_json, info={"packing_fraction": 0.6, "settle_steps": 10})


def test_bed_file_round_trip_and_attributes(tmp_path):
    bed = _tiny_bed()
    path = save_bed(tmp_path / "b.h5", bed)
    loaded = load_bed(path, model_json=bed.model_json, spec=bed.spec,
                      container=(np.zeros(3), np.full(3, 0.06), True))
    for name, value in bed.particles.items():
        assert np.array_equal(loaded.particles[name], value)
    assert loaded.spec == bed.spec and loaded.key == bed.key and loaded.info["packing_fraction"] == 0.6
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "sandswim-dem-bed" and f.attrs["model.m"] == 1
        assert f["particles/position"].attrs["units"] == "m"


def test_bad_bed_files_give_clear_errors(tmp_path):
    bed = _tiny_bed()
    path = save_bed(tmp_path / "b.h5", bed)
    with pytest.raises(BedFileError, match="other model parameters.*m: file 1, wanted 2"):
        load_bed(path, model_json='{"m":2}')
    with pytest.raises(BedFileError, match="another bed spec"):
        load_bed(path, spec=BedSpec(n_particles=50, radius=0.003, seed=1))
    with pytest.raises(BedFileError, match="outside the container"):
        load_bed(path, container=(np.zeros(3), np.full(3, 0.03), True))
    garbage = tmp_path / "g.h5"
    garbage.write_bytes(b"\x89HDF\r\n\x1a\n" + b"0" * 100)
    with pytest.raises(BedFileError, match="not a readable HDF5"):
        load_bed(garbage)
    truncated = tmp_path / "t.h5"
    truncated.write_bytes(path.read_bytes()[:1500])
    with pytest.raises(BedFileError):
        load_bed(truncated)
    with h5py.File(path, "a") as f:
        del f["particles/velocity"]
    with pytest.raises(BedFileError, match="lacks /particles/velocity"):
        load_bed(path)
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(BedFileError, match="not a sandswim bed"):
        load_bed(tmp_path / "other.h5")
    with pytest.raises(BedFileError, match="does not exist"):
        load_bed(tmp_path / "missing.h5")


def _build_in_process(directory, marker_dir, index):
    cache = BedCache(directory)
    bed = _tiny_bed()

    def build():
        (marker_dir / f"built-{index}").write_text("x")
        time.sleep(0.5)
        return bed

    got, from_cache = cache.get_or_build(bed.key, build, model_json=bed.model_json, spec=bed.spec)
    assert np.array_equal(got.particles["position"], bed.particles["position"])


def test_cache_reuses_beds_and_is_safe_for_two_processes(tmp_path, monkeypatch):
    markers = tmp_path / "markers"
    markers.mkdir()
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_build_in_process, args=(tmp_path / "cache", markers, i)) for i in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert len(list(markers.iterdir())) == 1  # the second process waited and loaded
    files = sorted(x.name for x in (tmp_path / "cache").iterdir())
    assert files == sorted([f"{_tiny_bed().key}.h5", f"{_tiny_bed().key}.lock"])
    # a corrupt entry is rebuilt, not returned
    (tmp_path / "cache" / f"{_tiny_bed().key}.h5").write_bytes(b"junk")
    with pytest.warns(bedmod.BedCacheWarning):
        bed, from_cache = BedCache(tmp_path / "cache").get_or_build(
            _tiny_bed().key, _tiny_bed, model_json=_tiny_bed().model_json, spec=_tiny_bed().spec)
    assert not from_cache
    monkeypatch.setenv("SANDSWIM_CACHE", str(tmp_path / "env"))
    assert bedmod.default_cache_dir() == tmp_path / "env" / "beds"


def test_bed_key_depends_on_spec_and_model():
    spec = BedSpec(n_particles=10, radius=0.003)
    assert bed_key(spec, "{}") == bed_key(BedSpec(n_particles=10, radius=0.003), "{}")
    assert bed_key(spec, "{}") != bed_key(BedSpec(n_particles=10, radius=0.003, seed=1), "{}")
    assert bed_key(spec, "{}") != bed_key(spec, '{"a":1}')


def test_bed_key_covers_engine_version_and_arch(monkeypatch, tmp_path):
    """Beds of an older engine, or of another backend, are never reused."""
    import dem.version
    spec = BedSpec(n_particles=10, radius=0.003)
    assert bed_key(spec, "{}") == bed_key(spec, "{}", arch="cpu")     # this machine has no GPU: cpu
    assert bed_key(spec, "{}", arch="cpu") != bed_key(spec, "{}", arch="cuda")
    before = bed_key(spec, "{}")
    monkeypatch.setattr(bedmod, "ENGINE_VERSION", dem.version.ENGINE_VERSION + "-next")
    assert bed_key(spec, "{}") != before
    path = save_bed(tmp_path / "b.h5", _tiny_bed())
    with h5py.File(path, "r") as f:
        assert f.attrs["engine_version"] == dem.version.ENGINE_VERSION + "-next" and f.attrs["arch"] == "cpu"


def _flip_one_bit_in(path, dataset):
    """Flip one bit inside the raw data of ``/particles/<dataset>`` (the HDF5 structure stays valid)."""
    with h5py.File(path, "r") as f:
        offset = f[f"particles/{dataset}"].id.get_offset()
    data = bytearray(path.read_bytes())
    data[offset + 5] ^= 0x10
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["truncated", "bit_flip"])
def test_damaged_cached_bed_is_moved_aside_and_rebuilt(tmp_path, damage):
    bed = _tiny_bed()
    cache = BedCache(tmp_path / "cache")
    path = save_bed(cache.path(bed.key), bed)
    assert load_bed(path).key == bed.key                     # intact: loads, checksum matches
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    else:
        _flip_one_bit_in(path, "position")
        with pytest.raises(BedFileError, match="checksum"):
            load_bed(path)
    built = []

    def build():
        built.append(1)
        return bed
    with pytest.warns(bedmod.BedCacheWarning, match=str(path.name)) as record:
        got, from_cache = cache.get_or_build(bed.key, build, model_json=bed.model_json, spec=bed.spec)
    assert not from_cache and built == [1]
    aside = sorted(cache.directory.glob(f"{bed.key}.h5.corrupt-*"))
    assert len(aside) == 1 and aside[0].name in str(record[0].message)
    assert np.array_equal(load_bed(path).particles["position"], bed.particles["position"])   # rebuilt, intact
    got, from_cache = cache.get_or_build(bed.key, build, model_json=bed.model_json, spec=bed.spec)
    assert from_cache and built == [1]


# ------------------------------------------------------------------ settling (real engine)
def _small_bed_setup(n=250):
    radius = 0.003
    side = 8 * 2 * radius
    spec = BedSpec(n_particles=n, radius=radius, seed=1, check_every=250, fill_fraction=0.35)
    model = bedmod.plastic_sphere_model((side, side), bedmod.container_height_for(spec, side * side, 0.0))
    # 10x softer than the project's medium, so that a 2.5x larger step is stable: a quick test
    softer = dataclasses.replace(model.material, youngs_modulus=5e6)
    return model.replace(material=softer, dt=2.5e-5), spec


@pytest.fixture(scope="module")
def small_bed_cache(taichi_runtime, tmp_path_factory):
    """A cache folder holding the small bed, settled once for this module: ``(cache folder, bed)``."""
    model, spec = _small_bed_setup()
    folder = tmp_path_factory.mktemp("small_bed_cache")
    bed, from_cache = bedmod.build_bed(model, spec, cache=folder)
    assert not from_cache
    return folder, bed


def test_settle_a_small_bed_then_reuse_it_from_the_cache(small_bed_cache):
    model, spec = _small_bed_setup()
    tmp_path, bed = small_bed_cache
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{bed.key}.h5", f"{bed.key}.lock"]  # no settling file
    info = bed.info
    assert info["kinetic_energy_per_particle"] < info["kinetic_energy_threshold"]
    # settled at least for the free-fall time of the fill column
    assert info["settle_time"] >= np.sqrt(2 * info["fill_top"] / 9.81)
    pos, rad = bed.particles["position"], bed.particles["radius"]
    lower, upper = np.asarray(model.container.lower), np.asarray(model.container.upper)
    check_inside(pos, rad, lower, upper, open_top=True, tolerance=0.05)
    # everything fell: the bed is about as high as its solid volume says (0.55-0.66 packing)
    area = (upper[0] - lower[0]) * (upper[1] - lower[1])
    solid_height = np.sum(4 / 3 * np.pi * rad**3) / area
    assert solid_height / 0.66 < info["surface_height"] < solid_height / 0.50 + 2 * rad.max()
    assert np.max(pos[:, 2]) < info["surface_height"] + rad.max()
    # small overlaps (soft contacts at rest under a few layers)
    pairs = cKDTree(pos).query_pairs(2 * rad.max(), output_type="ndarray")
    overlap = rad[pairs].sum(axis=1) - np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
    assert overlap.max() < 0.01 * 2 * spec.radius
    np.testing.assert_array_equal(bed.particles["particle_id"], np.arange(spec.n_particles))

    again, from_cache = bedmod.build_bed(model, spec, cache=tmp_path)
    assert from_cache and again.key == bed.key
    for name, value in bed.particles.items():
        assert np.array_equal(again.particles[name], value), name
    stiffer = model.replace(material=dataclasses.replace(model.material, youngs_modulus=1e7))
    with pytest.raises(BedFileError, match="youngs_modulus"):
        load_bed(BedCache(tmp_path).path(bed.key), model_json=bedmod.settling_model_json(stiffer))
    # the body laws do not change the bed's key
    other_body = model.replace(particle_body=dataclasses.replace(model.particle_body, friction=0.9))
    assert bedmod.settling_model_json(other_body) == bedmod.settling_model_json(model)


class Crash(Exception):
    """Stands for a process killed without warning (kill -9, a lost machine)."""


def test_an_interrupted_settling_resumes_to_the_same_bed(small_bed_cache, tmp_path, monkeypatch):
    """Settling stopped twice, once by a crash (it resumes from the last periodic checkpoint) and once by Ctrl-C
    (a checkpoint of the very step), ends in the bed of a settling that never stopped, bit for bit; the settling
    checkpoint is gone once the bed is stored."""
    model, spec = _small_bed_setup()
    unbroken = small_bed_cache[1]
    assert unbroken.info["settle_steps"] > 7_000
    cache = BedCache(tmp_path)
    key = unbroken.key
    monkeypatch.setattr(bedmod, "SETTLE_CHECKPOINT_EVERY", 2_000)

    def stop_at(step, how):
        seen = []

        def progress(steps, ke_ratio):
            seen.append(steps)
            if steps == step:
                if how == "crash":
                    raise Crash()
                os.kill(os.getpid(), signal.SIGINT)
        return progress, seen

    progress, seen = stop_at(4_250, "crash")
    with pytest.raises(Crash):
        bedmod.build_bed(model, spec, cache=cache, progress=progress)
    assert read_checkpoint(cache.settling_path(key)).step == 4_000 and not cache.path(key).exists()

    progress, seen = stop_at(6_750, "sigint")
    with pytest.raises(KeyboardInterrupt):
        bedmod.build_bed(model, spec, cache=cache, progress=progress)
    assert seen[0] == 4_250 and read_checkpoint(cache.settling_path(key)).step == 6_750

    resumed, from_cache = bedmod.build_bed(model, spec, cache=cache)
    assert not from_cache and not cache.settling_path(key).exists()
    assert resumed.info["settle_steps"] == unbroken.info["settle_steps"]
    assert bedmod.content_checksum(resumed.particles) == bedmod.content_checksum(unbroken.particles)


def test_an_unusable_settling_checkpoint_is_moved_aside(taichi_runtime, tmp_path):
    """A settling checkpoint of another bed (here: another seed's) is not resumed from: it is moved aside with a
    warning naming it, and the bed settles from its own fill."""
    model, spec = _small_bed_setup(n=20)
    cache = BedCache(tmp_path)
    key = bed_key(spec, bedmod.settling_model_json(model))
    other = dataclasses.replace(spec, seed=7)
    bedmod.settle_bed(model, other, checkpoint_path=cache.settling_path(key), checkpoint_every=250)
    assert cache.settling_path(key).exists()       # the other bed's last checkpoint, under this bed's name
    with pytest.warns(bedmod.BedCacheWarning, match="another bed spec"):
        bed, _ = bedmod.build_bed(model, spec, cache=cache)
    assert len(list(tmp_path.glob(f"{key}.settling.h5.corrupt-*"))) == 1
    assert bedmod.content_checksum(bed.particles) == bedmod.content_checksum(bedmod.settle_bed(model, spec).particles)


def test_particles_outside_the_container_are_refused_before_settling(taichi_runtime):
    model, spec = _small_bed_setup(n=20)
    particles, _ = bedmod.fill_particles(model, spec)
    particles["position"][5, 0] = -0.01
    with pytest.raises(ValueError, match="particle 5"):
        bedmod.make_engine_and_state(model, particles)


@pytest.mark.slow
def test_check_packing_fraction_passes():
    result = bedmod.check_packing_fraction()
    assert set(result) == {"name", "measured", "expected", "tolerance", "unit", "passed"}
    assert result["passed"], result
