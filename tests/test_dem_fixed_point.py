"""The fixed-point contact sums (``Engine.fixed_point_sums``, issue 9's candidate design): their scales, their
agreement with the f64 sums within the rounding they promise, Newton's third law held exactly, the same bits on
1 and 2 threads and across a restart, and an out-of-range contribution reported by ``health``."""

import os
import subprocess
import sys

import numpy as np
import pytest

from dem import diagnostics
from test_dem_step import _dense_system


def _fixed(engine):
    engine.fixed_point_sums = True
    return engine


def test_fixed_point_scales_are_powers_of_two_about_2_to_36_per_lightest_weight():
    from dem.step import STANDARD_GRAVITY, fixed_point_scales
    mass, radius = 1.2e-4, 3.1e-3
    s_f, s_t = fixed_point_scales(mass, radius)
    weight = mass * STANDARD_GRAVITY
    for scale in (s_f, s_t):
        assert np.log2(scale) == np.round(np.log2(scale))
    assert 2 ** -0.5 <= s_f * weight / 2.0 ** 36 <= 2 ** 0.5          # one unit is about W / 2^36
    assert 2 ** -0.5 <= s_t * weight * radius / 2.0 ** 36 <= 2 ** 0.5
    with pytest.raises(ValueError, match="lightest mass"):
        fixed_point_scales(0.0, radius)


@pytest.mark.parametrize("tangential", ["coulomb_nohistory", "mindlin"])
def test_fixed_point_forces_equal_the_f64_sums_within_their_rounding(taichi_runtime, tangential):
    """One force evaluation of the same dense state both ways: each particle's force differs by at most half a
    unit per contact (fixed-point rounding) plus the f64 sums' own rounding; with a Mindlin law the history
    slots written by the pair pass are the same bits (the pair evaluations are the same; only the sums
    differ)."""
    results = {}
    for fixed in (False, True):
        engine, state, _ = _dense_system(tangential=tangential)
        engine.fixed_point_sums = fixed
        engine.prepare(state)
        assert diagnostics.health(engine, state) is None
        results[fixed] = state.to_numpy(), engine
    (a, engine), (b, _) = results[False], results[True]
    s_f, s_t = engine._fixed_scales
    contacts = engine.grid.neighbour_count.to_numpy()[:a["force"].shape[0]]      # an upper bound per particle
    # the f64 sums' rounding: a few ulps of the largest magnitude they add (wall and body contacts included)
    f64_slack = 64 * np.finfo(float).eps * np.abs(a["force"]).max()
    t64_slack = 64 * np.finfo(float).eps * np.abs(a["torque"]).max()
    df = np.abs(a["force"] - b["force"]).max(axis=1)
    dt = np.abs(a["torque"] - b["torque"]).max(axis=1)
    assert np.all(df <= 0.5 * contacts / s_f + f64_slack)
    assert np.all(dt <= 0.5 * contacts / s_t + t64_slack)
    assert df.max() > 0.0                         # they are different sums
    if tangential == "mindlin":
        assert np.abs(a["pair_history"]).max() > 0
        assert np.array_equal(a["pair_history"], b["pair_history"])


def test_fixed_point_sums_keep_newtons_third_law_exactly(taichi_runtime):
    """No gravity, no walls within reach, no body: the particle forces are pair forces only, +q and -q of
    the same integers.  A power-of-two unit converts them exactly (every force here is below 2^17 weights =
    2^53 units), so each force times the scale is an integer and those integers sum to exactly zero."""
    from dem.model import Container
    from dem.step import STANDARD_GRAVITY, Engine
    _, state, model = _dense_system(with_body=False)
    model = model.replace(gravity=(0.0, 0.0, 0.0), container=Container((-1, -1, -1), (1, 1, 1)))
    engine = _fixed(Engine(model))
    engine.prepare(state)
    f = state.force.to_numpy()
    weight = state.mass.to_numpy().min() * STANDARD_GRAVITY
    assert 0 < np.abs(f).max() < 2.0 ** 17 * weight
    units = f * engine._fixed_scales[0]
    assert np.array_equal(units, np.round(units))
    assert np.all(units.astype(np.int64).sum(axis=0) == 0)


def test_fixed_point_restart_is_bitwise_exact(taichi_runtime):
    from dem.state import State
    from dem.step import Engine
    engine, state, model = _dense_system(tangential="mindlin")
    _fixed(engine).step(state, 100)
    snapshot = state.to_numpy()
    engine.step(state, 100)
    unsplit = state.to_numpy()
    restarted = State.from_numpy(snapshot)
    engine2 = _fixed(Engine(model))
    d = snapshot
    engine2.set_bodies(restarted, d["body_position"], d["body_rotation"], d["body_velocity"],
                       d["body_angular_velocity"])
    engine2.step(restarted, 100)
    split = restarted.to_numpy()
    for key in unsplit:
        assert np.array_equal(unsplit[key], split[key]), key


def test_fixed_point_threads_bitwise_identical(tmp_path):
    """``dem.verify.reproducibility_case`` with fixed-point sums, 1 and 2 CPU threads in spawned processes
    (2 with the cores kept awake): identical bytes, and different bits from the f64 gather."""
    code = ("import sys, numpy as np, dem.runtime as rt; rt.init('cpu', int(sys.argv[1]));"
            "int(sys.argv[1]) == 2 and rt.keep_cores_awake();"
            "from dem.verify import reproducibility_case as c; np.savez(sys.argv[2], **c(steps=200, "
            "tangential=sys.argv[3], fixed_point_sums=sys.argv[4] == 'fixed'))")
    env = dict(os.environ, PYTHONHASHSEED="0")
    for tangential in ("coulomb_nohistory", "mindlin"):
        runs = {}
        for mode, threads in (("fixed", 1), ("fixed", 2), ("gather", 1)):
            out = tmp_path / f"{tangential}_{mode}_{threads}.npz"
            subprocess.run([sys.executable, "-c", code, str(threads), str(out), tangential, mode], check=True,
                           env=env, timeout=300)
            runs[mode, threads] = np.load(out)
        a, b = runs["fixed", 1], runs["fixed", 2]
        assert int(a["rebuilds"]) >= 2 and np.abs(a["body_force_series"]).max() > 0
        for key in a.files:
            assert a[key].tobytes() == b[key].tobytes(), (tangential, key)
        assert a["position"].tobytes() != runs["gather", 1]["position"].tobytes()


def test_a_contribution_out_of_range_is_reported_by_health(taichi_runtime):
    """Two spheres pushed almost onto each other (a contact force far beyond 2^20 weights): the conversion
    saturates, and health names the lower particle id."""
    from dem.model import Container, Material, Model
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    pos = [[0.05, 0.05, 0.05], [0.05, 0.05, 0.0506], [0.02, 0.02, 0.02]]
    pa = ParticleArrays.from_density(pos, 0.003, 2500.0)
    state = State.from_particles(pa)
    model = Model(material=Material(youngs_modulus=1e10), container=Container((0, 0, 0), (0.1, 0.1, 0.1)), dt=1e-8)
    engine = _fixed(Engine(model))
    assert engine.fixed_point_fault() is None
    engine.prepare(state)
    ids = state.particle_id.to_numpy()
    assert engine.fixed_point_fault() == int(min(ids[0], ids[1]))
    pid, reason = diagnostics.health(engine, state)
    assert pid == engine.fixed_point_fault() and "fixed-point range" in reason
    gather = Engine(model)
    gather.prepare(State.from_particles(pa))
    assert gather.fixed_point_fault() is None


def test_two_exclusive_summing_modes_are_refused(taichi_runtime):
    engine, state, _ = _dense_system(with_body=False)
    engine.two_sided = True
    _fixed(engine)
    with pytest.raises(ValueError, match="exclude each other"):
        engine.prepare(state)


@pytest.mark.parametrize("tangential", ["coulomb_nohistory", "mindlin"])
def test_memory_accounting_of_the_fixed_point_pair_arrays(taichi_runtime, tangential):
    """dem.memory's pairs part with fixed-point sums equals the bytes of the pair arrays the engine allocated
    (the per-pair results and the entry map are one-element stubs; the particles' i64 sums are added)."""
    from dem import memory
    engine, state, _ = _dense_system(tangential=tangential)
    _fixed(engine).step(state, 20)
    n = state.n_particles
    a = engine._pair_arrays
    size = a["pr_i"].shape[0]
    assert a["pr_f"].shape[0] == 1 and tuple(a["entry_pair"].shape) == (1, 1)
    held = 8 * size + 4 * n + 2 * 24 * a["fx_f"].shape[0]
    if engine.uses_history:
        held += 8 * size
    parts = memory.per_particle_bytes(engine.grid.capacity, 0.0, 1, engine.uses_history,
                                      pairs_per_particle=size / n, fixed_point=True)
    assert parts["pairs"] * n == pytest.approx(held, rel=1e-12)
