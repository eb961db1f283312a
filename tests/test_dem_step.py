"""The engine: forces against an independent brute-force NumPy evaluation, bitwise reproducibility (threads,
restart), neighbour-list overflow growth, body wrench balance, input validation and blow-up detection."""

import os
import subprocess
import sys

import numpy as np
import pytest

import dem.runtime
from dem import diagnostics


def _dense_system(n_side=(7, 7, 6), seed=0, with_body=True, capacities=None, tangential="coulomb_nohistory",
                  two_bodies=False):
    from dem.model import Container, ContactLaw, Material, Model
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    rng = np.random.default_rng(seed)
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n_side], indexing="ij"), -1).reshape(-1, 3)
    # Spacing below 2R: most neighbours overlap slightly; some particles overlap the walls.
    pos = 0.0029 + idx * 0.00595 + rng.uniform(-2e-4, 2e-4, idx.shape)
    rng.shuffle(pos)
    radius = 0.003 * rng.uniform(0.98, 1.02, pos.shape[0])
    pa = ParticleArrays.from_density(pos, radius, 1060.0, velocity=rng.normal(0, 0.2, pos.shape),
                                     angular_velocity=rng.normal(0, 20, pos.shape))
    model = Model(material=Material(restitution=0.6),
                  particle_particle=ContactLaw(friction=0.15, x_gamma_t=0.8, tangential=tangential),
                  particle_wall=ContactLaw(friction=0.3, x_gamma_t=1.3, tangential=tangential),
                  particle_body=ContactLaw(friction=0.4, x_gamma_t=0.5, tangential=tangential),
                  container=Container((0, 0, 0), (0.042, 0.042, 0.1)), dt=1e-5)
    if two_bodies:
        model = model.replace(particle_body=(ContactLaw(friction=0.4, x_gamma_t=0.5),
                                             ContactLaw(friction=0.05, x_gamma_t=2.0, restitution=0.9)))
        half = [[0.008, 0.004, 0.003], [0.005, 0.005, 0.005]]
        state = State.from_particles(pa, body_half_extents=half)
        engine = Engine(model, capacities)
        engine.set_bodies(state, [[0.021, 0.02, 0.02], [0.01, 0.03, 0.012]], [np.eye(3), np.eye(3)],
                          [[0.05, 0, 0], [0, 0, -0.1]], [[0, 0, 2.0], [1.0, 0, 0]])
        return engine, state, model
    half = [[0.008, 0.004, 0.003]] if with_body else None
    state = State.from_particles(pa, body_half_extents=half)
    engine = Engine(model, capacities)
    if with_body:
        a = 0.3
        rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        engine.set_bodies(state, [[0.021, 0.02, 0.02]], [rot], [[0.05, 0, 0]], [[0, 0, 2.0]])
    return engine, state, model


def _brute_force(engine, state, model):
    """Forces and torques by an independent O(N^2) NumPy evaluation of every contact."""
    from dem import contact
    d = state.to_numpy()
    x, v, w, r, m = d["position"], d["velocity"], d["angular_velocity"], d["radius"], d["mass"]
    n = x.shape[0]
    rows = [contact.law_row(law, model.material, against) for law, against in model.laws(state.n_bodies)]
    force = m[:, None] * np.array(model.gravity)
    torque = np.zeros((n, 3))
    i, j = np.nonzero(~np.eye(n, dtype=bool))
    f, t = contact.pair_force_np(x[i], v[i], w[i], r[i], m[i], x[j], v[j], w[j], r[j], m[j], rows[0])
    np.add.at(force, i, f)
    np.add.at(torque, i, t)
    for row in model.container.planes():
        s = (x - row[:3]) @ row[3:]
        nrm = np.broadcast_to(row[3:], x.shape)
        f, t = contact.rigid_force_np(x, v, w, r, m, x - s[:, None] * nrm, nrm, r - s, np.zeros_like(x), rows[1])
        force += f
        torque += t
    body_f, body_t = np.zeros((state.n_bodies, 3)), np.zeros((state.n_bodies, 3))
    for b in range(state.n_bodies):
        c, rot = d["body_position"][b], d["body_rotation"][b]
        delta, nrm, q = contact.box_geometry_np(x, r, np.broadcast_to(c, x.shape), np.broadcast_to(rot, (n, 3, 3)),
                                                np.broadcast_to(d["body_half_extents"][b], x.shape))
        vs = d["body_velocity"][b] + np.cross(d["body_angular_velocity"][b], q - c)
        f, t = contact.rigid_force_np(x, v, w, r, m, q, nrm, delta, vs, rows[2 + b])
        force += f
        torque += t
        body_f[b] = -f.sum(axis=0)
        body_t[b] = np.cross(q - c, -f).sum(axis=0)
    return force, torque, body_f, body_t


def test_forces_match_brute_force(taichi_runtime):
    engine, state, model = _dense_system()
    engine.prepare(state)          # computes F(0) through the grid, the Verlet list and the kernels
    stats = diagnostics.overlap_stats(engine, state)
    assert stats["contacts"] > state.n_particles      # a dense, overlapping system
    f_ref, t_ref, bf_ref, bt_ref = _brute_force(engine, state, model)
    scale = np.abs(f_ref).max()
    np.testing.assert_allclose(state.force.to_numpy(), f_ref, rtol=1e-9, atol=1e-11 * scale)
    np.testing.assert_allclose(state.torque.to_numpy(), t_ref, rtol=1e-9, atol=1e-11 * scale * 0.003)
    bf, bt = engine.body_wrenches(state)
    assert np.abs(bf_ref).max() > 0
    np.testing.assert_allclose(bf, bf_ref, rtol=1e-9, atol=1e-11 * scale)
    np.testing.assert_allclose(bt, bt_ref, rtol=1e-9, atol=1e-11 * scale * 0.01)
    # And after some steps with rebuilds and memory reordering, still the same forces.
    engine.step(state, 150)
    assert engine.rebuilds >= 2
    f_ref, t_ref, _, _ = _brute_force(engine, state, model)
    # state.force is F(t) evaluated with the half-step velocities; recompute from the current arrays:
    d = state.to_numpy()
    d["forces_valid"] = np.array(False)
    d["build_valid"] = np.array(False)
    from dem.state import State
    fresh = State.from_numpy(d)
    engine.prepare(fresh)
    f_ref, t_ref, _, _ = _brute_force(engine, fresh, model)
    np.testing.assert_allclose(fresh.force.to_numpy(), f_ref, rtol=1e-9, atol=1e-11 * np.abs(f_ref).max())


def test_per_body_contact_laws_match_brute_force(taichi_runtime):
    engine, state, model = _dense_system(two_bodies=True)
    engine.prepare(state)
    f_ref, t_ref, bf_ref, bt_ref = _brute_force(engine, state, model)
    bf, bt = engine.body_wrenches(state)
    assert np.all(np.abs(bf_ref).max(axis=1) > 0)            # both bodies touch particles
    scale = np.abs(f_ref).max()
    np.testing.assert_allclose(state.force.to_numpy(), f_ref, rtol=1e-9, atol=1e-11 * scale)
    np.testing.assert_allclose(bf, bf_ref, rtol=1e-9, atol=1e-11 * scale)
    np.testing.assert_allclose(bt, bt_ref, rtol=1e-9, atol=1e-13 * scale)


def test_neighbour_overflow_grows_and_gives_same_forces(taichi_runtime):
    from dem.step import Capacities
    engine, state, _ = _dense_system(with_body=False, capacities=Capacities(neighbours_per_particle=2))
    engine.prepare(state)
    assert engine.grid.grow_events >= 1 and engine.grid.capacity > 2
    ref_engine, ref_state, _ = _dense_system(with_body=False)
    ref_engine.prepare(ref_state)
    assert np.array_equal(state.force.to_numpy(), ref_state.force.to_numpy())


def test_restart_is_bitwise_exact(taichi_runtime):
    from dem.state import State
    from dem.step import Engine
    engine, state, model = _dense_system()
    engine.step(state, 120)
    snapshot = state.to_numpy()
    engine.step(state, 120)
    unsplit = state.to_numpy()
    restarted = State.from_numpy(snapshot)
    engine2 = Engine(model)
    d = snapshot
    engine2.set_bodies(restarted, d["body_position"], d["body_rotation"], d["body_velocity"],
                       d["body_angular_velocity"])
    engine2.step(restarted, 120)
    split = restarted.to_numpy()
    assert engine.rebuilds >= 3
    for key in unsplit:
        assert np.array_equal(unsplit[key], split[key]), key


def test_mindlin_rebuilds_do_not_grow_the_process(taichi_runtime):
    """Taichi 1.7 never frees a vector ndarray, so a Mindlin rebuild that made its history anew grew the process
    by the whole history each time (about 0.25 MB a rebuild here: 100 MB over these 400); the engine reuses the
    previous rebuild's arrays instead.  Measured as the resident memory over 400 forced rebuilds after 50."""
    from dem.memory import resident_bytes
    engine, state, _ = _dense_system(tangential="mindlin")
    engine.step(state, 10)
    for _ in range(50):
        engine._rebuild(state)
    before = resident_bytes()
    for _ in range(400):
        engine._rebuild(state)
    engine.step(state, 10)
    assert (resident_bytes() - before) / 2**20 < 20.0


@pytest.mark.parametrize("tangential", ["mindlin", "mindlin_rescale"])
def test_restart_is_bitwise_exact_with_mindlin_history(taichi_runtime, tangential):
    from dem.state import State
    from dem.step import Engine
    engine, state, model = _dense_system(tangential=tangential)
    engine.step(state, 100)
    snapshot = state.to_numpy()
    assert np.abs(snapshot["pair_history"]).max() > 0
    engine.step(state, 100)
    unsplit = state.to_numpy()
    restarted = State.from_numpy(snapshot)
    engine2 = Engine(model)
    engine2.step(restarted, 100)
    split = restarted.to_numpy()
    for key in unsplit:
        assert np.array_equal(unsplit[key], split[key]), key


def test_body_wrench_balances_particle_forces(taichi_runtime):
    """With gravity off and no wall contact, pair forces cancel: sum F_particles = -F_body and angular
    momentum balance holds about the origin."""
    from dem.model import Container
    engine, state, model = _dense_system()
    model = model.replace(gravity=(0.0, 0.0, 0.0), container=Container((-1, -1, -1), (1, 1, 1)))
    from dem.step import Engine
    engine2 = Engine(model)
    d = state.to_numpy()
    engine2.set_bodies(state, d["body_position"], d["body_rotation"], d["body_velocity"], d["body_angular_velocity"])
    engine2.prepare(state)
    d = state.to_numpy()
    bf, bt = engine2.body_wrenches(state)
    total = d["force"].sum(axis=0)
    scale = np.abs(d["force"]).max()
    np.testing.assert_allclose(total, -bf[0], atol=1e-10 * scale)
    l_particles = (np.cross(d["position"], d["force"]) + d["torque"]).sum(axis=0)
    l_body = bt[0] + np.cross(d["body_position"][0], bf[0])
    np.testing.assert_allclose(l_particles, -l_body, atol=1e-10 * scale * 0.05)


def test_threads_bitwise_identical(tmp_path):
    """The same busy system with 1 and 2 CPU threads, in spawned processes: identical bytes (the 2-thread
    process with its cores kept awake, ``dem.runtime.keep_cores_awake``: scheduling must not change a bit)."""
    code = ("import sys, numpy as np, dem.runtime as rt; rt.init('cpu', int(sys.argv[1]));"
            "int(sys.argv[1]) == 2 and rt.keep_cores_awake();"
            "from dem.verify import reproducibility_case as c; np.savez(sys.argv[2], **c(steps=200, "
            "tangential=sys.argv[3]))")
    env = dict(os.environ, PYTHONHASHSEED="0")
    results = {}
    for tangential in ("coulomb_nohistory", "mindlin", "mindlin_rescale"):
        for threads in (1, 2):
            out = tmp_path / f"{tangential}_{threads}.npz"
            subprocess.run([sys.executable, "-c", code, str(threads), str(out), tangential], check=True, env=env,
                           timeout=300)
            results[tangential, threads] = np.load(out)
        a, b = results[tangential, 1], results[tangential, 2]
        assert int(a["rebuilds"]) >= 2
        assert np.abs(a["body_force_series"]).max() > 0
        for key in a.files:
            assert a[key].tobytes() == b[key].tobytes(), (tangential, key)


def test_bad_inputs_are_refused_before_work(taichi_runtime):
    from dem.model import Model
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    with pytest.raises(ValueError, match="radius"):
        ParticleArrays.from_density([[0.01, 0.01, 0.01]], -0.003, 1060.0)
    with pytest.raises(ValueError, match="density"):
        ParticleArrays.from_density([[0.01, 0.01, 0.01]], 0.003, -1.0)
    outside = State.from_particles(ParticleArrays.from_density([[0.5, 0.01, 0.01]], 0.003, 1060.0))
    with pytest.raises(ValueError, match="outside the container"):
        Engine(Model()).prepare(outside)
    ok = State.from_particles(ParticleArrays.from_density([[0.05, 0.05, 0.01]], 0.003, 1060.0))
    with pytest.raises(ValueError, match=r"Model\.dt .* too large"):
        Engine(Model(dt=1e-4)).prepare(ok)
    engine = Engine(Model())
    assert engine.prepare(ok) == pytest.approx(Model().max_stable_dt(0.003, 1060.0 * 4 / 3 * np.pi * 0.003**3))


def test_health_detects_blow_up(taichi_runtime):
    from dem.state import State
    engine, state, _ = _dense_system(with_body=False)
    engine.step(state, 5)
    assert diagnostics.health(engine, state) is None
    d = state.to_numpy()
    state.velocity[3] = [0.0, float("nan"), 0.0]     # as a blow-up would leave it (load_numpy refuses NaN)
    pid, reason = diagnostics.health(engine, state)
    assert pid == int(d["particle_id"][3]) and reason == "non-finite velocity"
    state.velocity[3] = [0.0, 0.0, 0.0]
    state.position[5] = [-1.0, 0.01, 0.01]
    pid, reason = diagnostics.health(engine, state)
    assert pid == int(d["particle_id"][5]) and "left the container" in reason
    with pytest.raises(ValueError, match="finite"):
        d["velocity"][0, 0] = np.inf
        State.from_numpy(d)


def test_kinetic_energy_and_dt(taichi_runtime):
    engine, state, model = _dense_system(with_body=False)
    engine.prepare(state)
    d = state.to_numpy()
    ke = 0.5 * np.sum(d["mass"] * np.sum(d["velocity"]**2, 1)) + \
        0.5 * np.sum(0.4 * d["mass"] * d["radius"]**2 * np.sum(d["angular_velocity"]**2, 1))
    assert diagnostics.kinetic_energy(engine, state) == pytest.approx(ke, rel=1e-12)
    assert engine.dt == model.dt


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")
def test_keep_cores_awake_runs_idle_priority_loops_that_end_with_the_process():
    """Once per process, at SCHED_IDLE, stopped on request, and killed with the process that started them."""
    import signal
    import time
    code = ("import sys, time, dem.runtime as rt; n = rt.keep_cores_awake(2); m = rt.keep_cores_awake(5);"
            "print(n, m, *[p.pid for p in rt._SPINNERS], flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        n, m, *pids = map(int, proc.stdout.readline().split())
        assert (n, m, len(pids)) == (2, 2, 2)             # the second call starts no more
        deadline = time.time() + 20
        while not all(os.sched_getscheduler(p) == os.SCHED_IDLE for p in pids):   # each sets it when it starts
            assert time.time() < deadline
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)                  # no atexit: only PR_SET_PDEATHSIG can end them
        proc.wait()
        proc.stdout.close()
    deadline = time.time() + 20
    while any(_alive(p) for p in pids):
        assert time.time() < deadline, "a busy loop outlived the process that started it"
        time.sleep(0.05)
    assert dem.runtime.keep_cores_awake(1) == 1           # and in this process: stopped on request
    pid = dem.runtime._SPINNERS[0].pid
    dem.runtime.stop_keeping_awake()
    assert not dem.runtime._SPINNERS and not _alive(pid)
    with pytest.raises(ValueError, match="count"):
        dem.runtime.keep_cores_awake(0)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_runtime_init_is_idempotent_and_refuses_other_settings(taichi_runtime):
    assert dem.runtime.is_initialised()
    same = dem.runtime.settings()
    assert dem.runtime.init(same["arch"], same["threads"], same["debug"]) == taichi_runtime
    with pytest.raises(RuntimeError, match="already initialised"):
        dem.runtime.init(same["arch"], threads=7 if same["threads"] != 7 else 5)
    with pytest.raises(ValueError, match="arch"):
        dem.runtime.init("tpu")
    with pytest.raises(dem.runtime.ArchUnavailableError, match="'metal'.*f64"):   # refused before anything
        dem.runtime.init("metal")


def test_unavailable_gpu_arch_is_an_error_not_a_silent_cpu_run():
    """Taichi falls back to the CPU when CUDA is absent; dem.runtime must say so (this machine has no GPU;
    on a machine with CUDA the run must really be on CUDA)."""
    import subprocess
    import sys
    code = ("import dem.runtime as rt\n"
            "try:\n    s = rt.init('cuda')\nexcept rt.ArchUnavailableError as e:\n    print('ERR', e); raise SystemExit(3)\n"
            "print('ARCH', s['actual_arch'])\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    if r.returncode == 0:
        assert "ARCH cuda" in r.stdout, r.stdout           # a machine with CUDA: really on CUDA
    else:
        assert r.returncode == 3, r.stderr[-2000:]
        assert "ERR arch 'cuda' is not available" in r.stdout


def test_state_round_trip_and_ids(taichi_runtime):
    from dem.state import State
    engine, state, _ = _dense_system(with_body=True)
    engine.step(state, 30)
    d = state.to_numpy()
    again = State.from_numpy(d).to_numpy()
    for key in d:
        assert np.array_equal(d[key], again[key]), key
    by_id = state.to_numpy(by_id=True)
    assert np.array_equal(by_id["particle_id"], np.sort(d["particle_id"]))
    assert not np.array_equal(d["particle_id"], by_id["particle_id"])     # the engine did reorder memory


def test_kernels_take_named_argument_packs(taichi_runtime):
    """Grouped, named kernel arguments: a pack given in the wrong place, or a pack member misspelt or of the
    wrong kind, is refused instead of silently running with swapped arrays."""
    from dem.packs import Particles
    from dem.step import kick_drift
    engine, state, _ = _dense_system(with_body=False)
    engine.prepare(state)
    with pytest.raises(Exception):                      # a World pack where the Particles pack belongs
        kick_drift(engine._world, state.position_at_build, 1e-5, 1, False)
    with pytest.raises(Exception):                      # velocity given as the radius: wrong element type
        bad = Particles(x=state.position, v=state.radius, w=state.angular_velocity, f=state.force, t=state.torque,
                        r=state.radius, m=state.mass, pid=state.particle_id, n=state.n_particles)
        kick_drift(bad, state.position_at_build, 1e-5, 1, False)
    with pytest.raises(Exception):                      # a misspelt member leaves one unset
        bad = Particles(x=state.position, vel=state.velocity, w=state.angular_velocity, f=state.force,
                        t=state.torque, r=state.radius, m=state.mass, pid=state.particle_id, n=state.n_particles)
        kick_drift(bad, state.position_at_build, 1e-5, 1, False)


@pytest.mark.parametrize("tangential", ["coulomb_nohistory", "mindlin"])
def test_memory_estimate_bounds_the_engine_accounting(taichi_runtime, tangential):
    """dem.memory.estimate_bytes (before a run) against the accounting of a real engine (after binding)."""
    from dem import contact, memory, step
    assert memory.HISTORY_DIM == contact.HISTORY_DIM and memory.BODY_BLOCK == step.BODY_BLOCK
    assert memory.MAX_CELLS == step.Capacities().max_cells
    engine, state, _ = _dense_system(with_body=True, tangential=tangential)
    engine.step(state, 20)
    n = state.n_particles
    measured = diagnostics.memory_bytes_per_particle(engine, state)
    history = tangential != "coulomb_nohistory"
    assert engine.uses_history == history
    estimate = memory.estimate_bytes(n, n_bodies=1, history=history)
    assert estimate >= n * measured + memory.RUNTIME_BASELINE_BYTES
    # The per-particle part (marginal cost, where the grid is below its cell floor) is within a factor of 2.5 of
    # the engine's own per-particle accounting without the cell ranges (the estimate assumes 32 list slots and
    # a 1.25 allocator margin; this engine has grown to engine.grid.capacity slots).
    big = 100_000
    marginal = (memory.estimate_bytes(2 * big, 1, history) - memory.estimate_bytes(big, 1, history)) / big
    cells_part = 8.0 * engine.grid.spec.n_cells / n
    assert 1.0 <= marginal / (measured - cells_part) <= 2.5, engine.grid.capacity
    assert memory.available_bytes() > 0
    with pytest.raises(ValueError, match="n_particles"):
        memory.estimate_bytes(0)


@pytest.mark.parametrize("tangential", ["coulomb_nohistory", "mindlin"])
def test_memory_accounting_counts_the_pair_arrays_the_engine_holds(taichi_runtime, tangential):
    """dem.memory's pairs part equals the bytes of the pair arrays actually allocated (every law is pair-once;
    a Mindlin law also holds each pair's two history slots)."""
    from dem import memory
    engine, state, _ = _dense_system(with_body=True, tangential=tangential)
    engine.step(state, 20)
    n = state.n_particles
    a = engine._pair_arrays
    size = a["pr_i"].shape[0]
    held = (4 * 2 + 24 * 3) * size + 4 * a["entry_pair"].shape[0] * a["entry_pair"].shape[1] + 4 * n
    if engine.uses_history:
        assert tuple(engine._pair_slots.shape) == (size, 2)
        held += 8 * size
    parts = memory.per_particle_bytes(engine.grid.capacity, 0.0, 1, engine.uses_history,
                                      pairs_per_particle=size / n)
    assert parts["pairs"] * n == pytest.approx(held, rel=1e-12)


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_sphere_centre_inside_a_box(taichi_runtime):
    """A sphere whose centre is inside a (rotated) box, sliding along the nearest face: independent closed
    forms for the normal (that face's outward normal), the overlap R + depth, the Hertz force, the sliding
    friction mu F_n against the slip, and the lever arm: the contact point is on the box's side of the centre
    (arm = -depth n), so the friction spins the sphere as rolling on that face; the body gets the opposite
    force at the same point; the engine counts the event."""
    from dem.model import Container, ContactLaw, Material, Model, effective_modulus
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    radius, mu = 0.003, 0.3
    material = Material(restitution=0.5)
    model = Model(material=material, particle_body=ContactLaw(friction=mu, x_gamma_t=1e4),
                  container=Container((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1)), gravity=(0, 0, 0),
                  dt=1e-8)                               # tiny steps: the centre stays inside for a few of them
    rot = _rotation([1.0, 2.0, 3.0], 0.7)
    centre, half = np.array([0.01, -0.02, 0.03]), np.array([0.01, 0.006, 0.004])
    p_local = np.array([0.002, -0.001, 0.004 - 0.0005])         # depths 0.008, 0.005, 0.0005: the +z' face
    depth = 0.0005
    x = centre + rot @ p_local
    n = rot @ np.array([0.0, 0.0, 1.0])
    u_dir = rot @ np.array([1.0, 0.0, 0.0])                      # sliding along the face
    pa = ParticleArrays.from_density(x[None], radius, material.density, velocity=(0.1 * u_dir)[None])
    state = State.from_particles(pa, body_half_extents=[half])
    engine = Engine(model)
    engine.set_bodies(state, [centre], [rot])
    engine.prepare(state)
    f = state.force.to_numpy()[0]
    t = state.torque.to_numpy()[0]
    delta = radius + depth
    f_n = 4.0 / 3.0 * effective_modulus(material, "rigid") * np.sqrt(radius) * delta**1.5
    expected_f = f_n * n - mu * f_n * u_dir                      # no normal velocity: elastic only
    np.testing.assert_allclose(f, expected_f, rtol=1e-10, atol=1e-12 * f_n)
    arm = -depth * n                                             # centre -> contact point, on the box's side
    np.testing.assert_allclose(t, np.cross(arm, expected_f), rtol=1e-9, atol=1e-12 * f_n * radius)
    assert t @ np.cross(n, u_dir) > 0                            # spins as rolling along +u on that face
    bf, bt = engine.body_wrenches(state)
    np.testing.assert_allclose(bf[0], -expected_f, rtol=1e-10, atol=1e-12 * f_n)
    np.testing.assert_allclose(bt[0], np.cross(x + arm - centre, -expected_f), rtol=1e-9, atol=1e-14)
    stats = diagnostics.overlap_stats(engine, state)
    assert stats["body_contacts"] == 1 and stats["inside_now"] == 1
    assert stats["body_max_overlap"] == pytest.approx(delta, rel=1e-12)
    assert stats["body_mean_overlap"] == pytest.approx(delta, rel=1e-12)
    assert stats["inside_box_events"] == 1                       # one force evaluation so far
    engine.step(state, 3)
    assert engine.inside_box_events == 4
    assert diagnostics.overlap_stats(engine, state)["inside_box_events"] == 4


def test_overlap_stats_of_body_contacts_outside(taichi_runtime):
    """A sphere resting against a box face from outside: one body contact of overlap R - gap, none inside."""
    from dem.model import Container, Model
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    model = Model(container=Container((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1)), gravity=(0, 0, 0))
    half = np.array([0.01, 0.006, 0.004])
    pa = ParticleArrays.from_density(np.array([[0.0, 0.0, 0.004 + 0.0029]]), 0.003, 1060.0)
    state = State.from_particles(pa, body_half_extents=[half])
    engine = Engine(model)
    engine.set_bodies(state, [[0.0, 0.0, 0.0]], [np.eye(3)])
    stats = diagnostics.overlap_stats(engine, state)
    assert stats["body_contacts"] == 1 and stats["inside_now"] == 0 and stats["inside_box_events"] == 0
    assert stats["body_max_overlap"] == pytest.approx(1e-4, rel=1e-9)
    assert stats["contacts"] == 0 and stats["max_overlap"] == 0.0


def _sphere_on_plate(surface_motion, duration, mu=0.3, radius=0.003):
    """A sphere at rest at its static overlap on the top face of a plate (a body) that moves as
    ``surface_motion(t) -> (centre, rotation, velocity, angular velocity)``; returns times and the sphere's
    velocity (world frame), stepped with the plate's pose set before each step (the engine's caller protocol)."""
    from dem.model import Container, ContactLaw, Material, Model, effective_modulus
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    material = Material(restitution=0.5)
    g = 9.81
    model = Model(material=material, particle_body=ContactLaw(friction=mu, x_gamma_t=1.0),
                  container=Container((-0.2, -0.2, 0.0), (0.2, 0.2, 0.2)), gravity=(0.0, 0.0, -g))
    half = np.array([0.06, 0.06, 0.005])
    c0, rot0, _, _ = surface_motion(0.0)
    mass = material.density * 4.0 / 3.0 * np.pi * radius**3
    delta0 = (mass * g / (4.0 / 3.0 * effective_modulus(material, "rigid") * np.sqrt(radius))) ** (2.0 / 3.0)
    start = np.array([0.03, 0.0, c0[2] + half[2] + radius - delta0])
    state = State.from_particles(ParticleArrays.from_density(start[None], radius, material.density),
                                 body_half_extents=[half])
    engine = Engine(model)
    engine.set_bodies(state, [c0], [rot0])
    dt = engine.prepare(state)
    times, vel = [], []
    while state.time < duration:
        c, rot, v_b, w_b = surface_motion(state.time + dt)
        engine.set_bodies(state, [c], [rot], [v_b], [w_b])
        engine.step(state)
        times.append(state.time)
        vel.append(state.velocity.to_numpy()[0].copy())
    return np.array(times), np.array(vel), start, g


def _fit_acceleration(t, v, t0, t1):
    sel = (t > t0) & (t < t1)
    return np.array([np.polyfit(t[sel], v[sel, k], 1)[0] for k in range(3)])


def test_friction_drags_a_sphere_along_a_translating_box(taichi_runtime):
    """A plate slides under a resting sphere at U along +x: the sphere slides (slip U - 3.5 mu g t > 0) and
    accelerates at mu g along +x, the direction of the box's surface velocity relative to it (closed form)."""
    mu, u = 0.3, 0.5
    c0 = np.array([0.0, 0.0, 0.05])
    motion = lambda t: (c0 + np.array([u * t, 0.0, 0.0]), np.eye(3), np.array([u, 0.0, 0.0]), np.zeros(3))
    t_stick = u / (3.5 * mu * 9.81)                     # sliding ends (rolling on the plate) at t_stick
    t, v, _, g = _sphere_on_plate(motion, 0.5 * t_stick, mu)
    a = _fit_acceleration(t, v, 0.1 * t_stick, 0.5 * t_stick)
    np.testing.assert_allclose(a, [mu * g, 0.0, 0.0], atol=0.01 * mu * g)


def test_friction_drags_a_sphere_along_a_rotating_box(taichi_runtime):
    """A plate spins about the vertical through its centre at Omega under a resting sphere at radius rho: the
    box's surface moves at Omega z x r under the sphere, so the sphere accelerates at mu g along e_phi = z x r/|r|
    (tangential, not radial) while it slides (closed form; the box's omega x r enters the slip)."""
    mu, omega = 0.3, 10.0
    c0 = np.array([0.0, 0.0, 0.05])

    def motion(t):
        ang = omega * t
        rot = np.array([[np.cos(ang), -np.sin(ang), 0.0], [np.sin(ang), np.cos(ang), 0.0], [0.0, 0.0, 1.0]])
        return c0, rot, np.zeros(3), np.array([0.0, 0.0, omega])
    rho = 0.03
    t_stick = omega * rho / (3.5 * mu * 9.81)
    t, v, start, g = _sphere_on_plate(motion, 0.5 * t_stick, mu)
    e_phi = np.cross([0.0, 0.0, 1.0], (start - c0) * [1, 1, 0])
    e_phi /= np.linalg.norm(e_phi)
    a = _fit_acceleration(t, v, 0.1 * t_stick, 0.5 * t_stick)
    np.testing.assert_allclose(a, mu * g * e_phi, atol=0.015 * mu * g)
    assert a @ e_phi > 0                                  # along the surface's motion, not against it


# ------------------------------------------------------------------------------------------ per-face forces
def _face_forces_of(positions, centre, rot, half, radius=0.003):
    """One evaluation of spheres at rest touching a box: (face forces (6, 3), body force (3,), particle forces)."""
    from dem.model import Container, ContactLaw, Model
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    model = Model(particle_body=ContactLaw(friction=0.3), container=Container((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1)),
                  gravity=(0, 0, 0))
    pa = ParticleArrays.from_density(np.asarray(positions, float).reshape(-1, 3), radius, 1060.0)
    state = State.from_particles(pa, body_half_extents=[half])
    engine = Engine(model)
    engine.set_bodies(state, [centre], [rot], [[0.01, -0.02, 0.005]], [[0.5, 0.0, -1.0]])
    engine.prepare(state)
    faces = engine.body_face_forces(state)
    bf, _ = engine.body_wrenches(state)
    assert faces.shape == (1, 6, 3)
    return faces[0], bf[0], state.force.to_numpy()


def test_body_face_forces_land_on_the_touched_face(taichi_runtime):
    """A sphere pressed on each face, on an edge and on a corner of a rotated box: the whole reaction lands on
    the face whose outward normal is closest to the contact normal (faces -x, +x, -y, +y, -z, +z of the body
    frame), all other faces get exactly zero, and the faces sum to the body force exactly."""
    from dem.contact import BOX_FACES
    assert BOX_FACES == ("-x", "+x", "-y", "+y", "-z", "+z")
    rot = _rotation([0.3, -1.0, 0.5], 0.9)
    centre, half = np.array([0.01, -0.005, 0.02]), np.array([0.0147 / 2, 0.0028 / 2, 0.0054 / 2])
    gap = 0.003 - 1e-4                                       # overlap 0.1 mm
    cases = []
    for k in range(6):
        axis, sign = k // 2, (1.0 if k % 2 else -1.0)
        local = np.array([0.3, -0.2, 0.25]) * half           # off-centre on the face
        local[axis] = sign * (half[axis] + gap)
        cases.append((f"face {BOX_FACES[k]}", local, k))
    # An edge (+x, +z), pressing more on +x: n = (cos 30, 0, sin 30); a corner (-x, +y, -z), mostly -z.
    n_edge = np.array([np.cos(np.pi / 6), 0.0, np.sin(np.pi / 6)])
    cases.append(("edge +x/+z", np.array([half[0], 0.0, half[2]]) + gap * n_edge, 1))
    n_corner = np.array([-0.3, 0.5, -0.8]) / np.linalg.norm([-0.3, 0.5, -0.8])
    cases.append(("corner -x/+y/-z", np.array([-half[0], half[1], -half[2]]) + gap * n_corner, 4))
    for name, local, face in cases:
        faces, bf, pf = _face_forces_of(centre + rot @ local, centre, rot, half)
        assert np.linalg.norm(bf) > 0, name
        np.testing.assert_array_equal(faces[face], bf, err_msg=name)       # the reaction, on that face
        np.testing.assert_array_equal(faces[face], -pf[0], err_msg=name)
        others = np.delete(faces, face, axis=0)
        assert not np.any(others), name
        assert np.array_equal(faces.sum(axis=0), bf), name
        # World frame: the face's outward normal (body -> world) is the one closest to the force's normal part
        # on the box, which points into it (the body is pushed in): -F . n_face is largest for that face.
        normals = np.array([(-1.0) ** (k + 1) * rot[:, k // 2] for k in range(6)])
        assert int(np.argmax(-normals @ bf)) == face, name


def test_body_face_force_ties_go_to_the_first_face(taichi_runtime):
    """Exact ties (a sphere exactly over an edge or a corner; dyadic coordinates, an unrotated box) go to the
    first face in -x, +x, -y, +y, -z, +z order."""
    half = np.array([2.0**-6, 2.0**-8, 2.0**-7])
    s = 2.0**-10                                             # |d| = s sqrt(2) or s sqrt(3) < R = 3 mm
    cases = [((half[0] + s, half[1] + s, 0.0), 1),           # +x/+y edge -> +x
             ((0.0, -half[1] - s, half[2] + s), 2),          # -y/+z edge -> -y
             ((-half[0] - s, -half[1] - s, -half[2] - s), 0),  # -x/-y/-z corner -> -x
             ((half[0] + s, -half[1] - s, half[2] + s), 1),  # +x/-y/+z corner -> +x
             ((0.001, half[1] + s, -half[2] - s), 3)]        # +y/-z edge -> +y
    for x, face in cases:
        faces, bf, pf = _face_forces_of(np.array(x), np.zeros(3), np.eye(3), half)
        assert np.linalg.norm(bf) > 0, x
        np.testing.assert_array_equal(faces[face], bf, err_msg=str(x))
        assert not np.any(np.delete(faces, face, axis=0)), x


def test_body_face_forces_sum_to_the_body_force_in_a_bed(taichi_runtime):
    """Many contacts on several faces (the dense system's rotated, moving body): the faces sum to the body force
    to rounding, and more than one face carries load."""
    engine, state, model = _dense_system()
    engine.step(state, 30)
    faces = engine.body_face_forces(state)[0]
    bf, _ = engine.body_wrenches(state)
    assert np.sum(np.linalg.norm(faces, axis=1) > 0) >= 3
    np.testing.assert_allclose(faces.sum(axis=0), bf[0], rtol=0, atol=1e-12 * np.abs(faces).sum())


FACE_THREADS_CODE = """
import sys
import numpy as np
import dem.runtime as rt
rt.init('cpu', int(sys.argv[1]))
sys.path.insert(0, sys.argv[3])
from test_dem_step import _dense_system
engine, state, model = _dense_system()
series = []
for k in range(60):
    engine.step(state)
    series.append(engine.body_face_forces(state))
np.save(sys.argv[2], np.array(series))
"""


def test_body_face_forces_bitwise_for_1_and_2_threads(tmp_path):
    """The per-face forces of a busy system, every step, are the same bytes with 1 and 2 CPU threads."""
    tests_dir = os.path.dirname(os.path.abspath(__file__))
    env = dict(os.environ, PYTHONHASHSEED="0")
    out = {}
    for threads in (1, 2):
        path = tmp_path / f"faces_{threads}.npy"
        subprocess.run([sys.executable, "-c", FACE_THREADS_CODE, str(threads), str(path), tests_dir], check=True,
                       env=env, timeout=300)
        out[threads] = np.load(path)
    assert np.abs(out[1]).max() > 0
    assert out[1].tobytes() == out[2].tobytes()


def _sweep_case(steps=150, cull=True, tangential="mindlin"):
    """A box sweeping fast through a loose lattice of ~2000 spheres (many blocks of 64, most far from the box,
    contacts made and broken): final state, body wrench series and the cull's block flags seen."""
    from dem.model import Container, ContactLaw, Material, Model
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    rng = np.random.default_rng(3)
    idx = np.stack(np.meshgrid(np.arange(20), np.arange(10), np.arange(10), indexing="ij"), -1).reshape(-1, 3)
    pos = 0.004 + idx * 0.0061 + rng.uniform(-1e-4, 1e-4, idx.shape)
    radius = 0.003 * rng.uniform(0.98, 1.02, pos.shape[0])
    pa = ParticleArrays.from_density(pos, radius, 1060.0, velocity=rng.normal(0, 0.05, pos.shape))
    model = Model(material=Material(restitution=0.5), particle_particle=ContactLaw(friction=0.2, tangential=tangential),
                  particle_wall=ContactLaw(friction=0.2, tangential=tangential),
                  particle_body=ContactLaw(friction=0.4, tangential=tangential),
                  container=Container((0, 0, 0), (0.13, 0.07, 0.1)), gravity=(0, 0, -9.81), dt=1e-5)
    state = State.from_particles(pa, body_half_extents=[[0.008, 0.004, 0.012]])
    engine = Engine(model)
    rot = _rotation([0.2, 0.1, 1.0], 0.5)
    near_seen, series = [], []
    for k in range(steps):
        x = 0.01 + 2.0 * k * model.dt * 2.0                    # 4 m/s along x (the body moves 4e-5 m a step)
        engine.set_bodies(state, [[x, 0.033, 0.03]], [rot], [[4.0, 0.0, 0.0]], [[0.0, 0.0, 3.0]])
        if k == 0:
            engine.prepare(state)
            if not cull:
                engine._bodies.body_margin = 1e3                # every block is near every body
        engine.step(state)
        series.append(engine.body_wrenches(state)[0])
        near_seen.append(engine._body_near.to_numpy()[0, :engine._body_near.shape[1]].copy())
    out = state.to_numpy()
    out["body_force_series"] = np.array(series)
    return out, np.array(near_seen), engine.rebuilds


@pytest.mark.parametrize("tangential", ["coulomb_nohistory", "mindlin"])
def test_body_cull_changes_nothing(taichi_runtime, tangential):
    """Culling the body contacts by blocks of particles skips many blocks, yet every array (forces, velocities,
    the Mindlin histories of contacts made and broken as the box sweeps through) is bitwise that of the uncull
    evaluation."""
    culled, near, rebuilds = _sweep_case(cull=True, tangential=tangential)
    full, near_full, _ = _sweep_case(cull=False, tangential=tangential)
    assert near_full.all()
    assert 0 < near.mean() < 0.8                               # many blocks skipped
    flips = np.logical_and(near[:-1], ~near[1:].astype(bool))
    assert flips.any()                                         # blocks left behind by the box
    assert np.abs(culled["body_force_series"]).max() > 0 and rebuilds >= 1
    if tangential == "mindlin":
        assert np.abs(culled["body_history"]).max() > 0
    for key in full:
        assert np.array_equal(culled[key], full[key]), key


# ------------------------------------------------ pair-once against the two-sided reference (Mindlin history)
def _planar_system(tangential, steps=0, two_sided=False, seed=1):
    """Spheres in the x-z plane (every y component exactly zero, spins about y only), falling and colliding
    with Mindlin friction: exact zeros in the tangential histories of touching pairs, many rebuilds."""
    from dem.model import Container, ContactLaw, Material, Model
    from dem.state import ParticleArrays, State
    from dem.step import Engine
    rng = np.random.default_rng(seed)
    idx = np.stack(np.meshgrid(np.arange(12), np.arange(10), indexing="ij"), -1).reshape(-1, 2)
    pos = np.zeros((idx.shape[0], 3))
    pos[:, 0] = 0.004 + idx[:, 0] * 0.0059 + rng.uniform(-3e-4, 3e-4, idx.shape[0])
    pos[:, 1] = 0.01
    pos[:, 2] = 0.004 + idx[:, 1] * 0.0059 + rng.uniform(-3e-4, 3e-4, idx.shape[0])
    rng.shuffle(pos)
    radius = 0.003 * rng.uniform(0.98, 1.02, pos.shape[0])
    vel = np.zeros_like(pos)
    vel[:, [0, 2]] = rng.normal(0, 0.3, (pos.shape[0], 2))
    spin = np.zeros_like(pos)
    spin[:, 1] = rng.normal(0, 30, pos.shape[0])
    pa = ParticleArrays.from_density(pos, radius, 1060.0, velocity=vel, angular_velocity=spin)
    model = Model(material=Material(restitution=0.6), particle_particle=ContactLaw(friction=0.1, tangential=tangential),
                  particle_wall=ContactLaw(friction=0.3, tangential=tangential),
                  container=Container((0, 0, 0), (0.075, 0.02, 0.1)), dt=1e-5)
    state = State.from_particles(pa)
    engine = Engine(model)
    engine.two_sided = two_sided
    engine.step(state, steps)
    return engine, state, model


def _assert_same_results(a: dict, b: dict):
    """Every array bitwise equal, except the tangential histories: equal values (the sign of a zero component
    may differ, see dem.contact.partner_history; no result can see it)."""
    from dem.state import HISTORY_KEYS
    assert set(a) == set(b)
    for key in a:
        if key in HISTORY_KEYS:
            assert np.array_equal(a[key], b[key]), key
        else:
            assert a[key].tobytes() == b[key].tobytes(), key


def _active_zero_components(history):
    """How many xi components of touching pairs (slots with a non-zero entry) are exactly zero."""
    active = np.any(history != 0, axis=-1)
    return int(np.sum((history[..., :3] == 0) & active[..., None]))


@pytest.mark.parametrize("tangential", ["coulomb_nohistory", "mindlin", "mindlin_rescale"])
def test_pair_once_equals_the_two_sided_evaluation_bitwise(taichi_runtime, tangential):
    """Each pair evaluated once (history from its first sphere's slot, the second's written as the negation)
    gives bit for bit the forces, torques, velocities, positions and body wrenches of every particle
    evaluating each of its contacts itself with its own slot: a dense system with a moving body and rebuilds
    (so pairs change which sphere is first), and a planar one whose histories hold exact zeros."""
    runs = {}
    for two_sided in (False, True):
        engine, state, model = _dense_system(tangential=tangential)
        engine.two_sided = two_sided
        wrenches = []
        for _ in range(150):
            engine.step(state)
            wrenches.append(np.concatenate(engine.body_wrenches(state), axis=1))
        out = state.to_numpy()
        out["wrenches"] = np.array(wrenches)
        runs[two_sided] = out, engine.rebuilds
    (pair_once, rebuilds), (reference, _) = runs[False], runs[True]
    assert rebuilds >= 2 and np.abs(pair_once["wrenches"]).max() > 0
    for key in pair_once:
        assert pair_once[key].tobytes() == reference[key].tobytes(), key
    if tangential != "coulomb_nohistory":
        assert np.abs(pair_once["pair_history"]).max() > 0
        planar = [_planar_system(tangential, steps=300, two_sided=flag) for flag in (False, True)]
        assert planar[0][0].rebuilds >= 10
        a, b = planar[0][1].to_numpy(), planar[1][1].to_numpy()
        assert _active_zero_components(b["pair_history"]) > 0
        _assert_same_results(a, b)


@pytest.mark.parametrize("tangential", ["mindlin", "mindlin_rescale"])
def test_the_sign_of_a_zero_in_the_history_changes_no_result(taichi_runtime, tangential):
    """Flip the sign of every zero history component of a mid-run state (touching pairs with exact zeros, and
    every empty slot, the contact radius included): the continued run is bit for bit the same."""
    from dem.state import HISTORY_KEYS, State
    from dem.step import Engine
    engine, state, model = _planar_system(tangential, steps=150)
    snapshot = state.to_numpy()
    assert _active_zero_components(snapshot["pair_history"]) > 0
    flipped = dict(snapshot)
    for key in HISTORY_KEYS:
        h = snapshot[key]
        flipped[key] = np.where(h == 0, np.where(np.signbit(h), 0.0, -0.0), h)
        assert flipped[key].tobytes() != h.tobytes()
    results = []
    for d in (snapshot, flipped):
        restarted = State.from_numpy(d)
        Engine(model).step(restarted, 150)
        results.append(restarted.to_numpy())
    _assert_same_results(*results)


@pytest.mark.parametrize("tangential", ["mindlin", "mindlin_rescale"])
def test_a_two_sided_checkpoint_resumes_as_an_uninterrupted_pair_once_run(taichi_runtime, tangential):
    """A state written by the two-sided evaluation (the engine before pair-once), resumed with pair-once,
    continues bit for bit as a pair-once run from the start (the dense system, and the planar one with zeros)."""
    from dem.state import State
    from dem.step import Engine
    for name in ("dense", "planar"):
        engine, state, model = _dense_system(tangential=tangential) if name == "dense" else \
            _planar_system(tangential)
        engine.step(state, 200)
        uninterrupted = state.to_numpy()
        if name == "dense":
            old, old_state, _ = _dense_system(tangential=tangential)
            old.two_sided = True
        else:
            old, old_state, _ = _planar_system(tangential, two_sided=True)
        old.step(old_state, 100)
        restarted = State.from_numpy(old_state.to_numpy())
        engine2 = Engine(model)
        if restarted.n_bodies:
            d = old_state.to_numpy()
            engine2.set_bodies(restarted, d["body_position"], d["body_rotation"], d["body_velocity"],
                               d["body_angular_velocity"])
        engine2.step(restarted, 100)
        assert np.abs(uninterrupted["pair_history"]).max() > 0
        _assert_same_results(uninterrupted, restarted.to_numpy())
