"""The run loop: triggers, observers, checkpoints, resume, blow-ups (numpy fake engine, no Taichi)."""

import os
import signal

import numpy as np
import pytest

from dem.checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from dem.io import OutputPathError
from dem.simulation import BlowUpError, Periodic, Simulation
from dem_fakes import FakeEngine, FakeState


class Recorder:
    def __init__(self, every, phase=0):
        self.trigger = Periodic(every, phase)
        self.steps = []

    def observe(self, sim):
        self.steps.append(sim.step)


def test_periodic_trigger():
    t = Periodic(5, 2)
    assert [s for s in range(20) if t.fires(s)] == [2, 7, 12, 17]
    assert t.next_step(0) == 2 and t.next_step(2) == 7 and t.next_step(6) == 7 and t.next_step(7) == 12
    with pytest.raises(ValueError, match="every"):
        Periodic(0)


def test_observers_fire_on_their_steps_and_engine_runs_in_chunks():
    engine = FakeEngine()
    rec3, rec10 = Recorder(3), Recorder(10, 5)
    sim = Simulation(engine, FakeState(10), observers=[rec3, rec10], health_every=50, progress=None)
    sim.run(31)
    assert rec3.steps == list(range(0, 32, 3))
    assert rec10.steps == [5, 15, 25]
    assert sum(engine.steps_called) == 31 and sim.step == 31
    assert max(engine.steps_called) <= 3  # no Python work between events, but no step skipped


def test_split_run_equals_unsplit_run_bitwise(tmp_path):
    ref = FakeState(20)
    Simulation(FakeEngine(), ref, progress=None).run(100)

    state = FakeState(20)
    sim = Simulation(FakeEngine(), state, checkpoint_path=tmp_path / "c.h5", checkpoint_every=40,
                     progress=None, extra_state=lambda: {"phase": 0.25, "momentum": np.arange(3.0)})
    sim.run(60)
    assert sim.last_checkpoint_step == 60  # end of run writes one
    sim2, extra = Simulation.from_checkpoint(FakeEngine(), FakeState(20, seed=9), tmp_path / "c.h5",
                                             progress=None)
    assert sim2.step == 60 and extra["phase"] == 0.25
    np.testing.assert_array_equal(extra["momentum"], np.arange(3.0))
    sim2.run(40)
    for name, value in ref.to_numpy().items():
        assert np.array_equal(value, sim2.state.to_numpy()[name]), name


class SignalAt:
    """An observer that sends this process ``signum`` once, at step ``at`` (as kill or Ctrl-C would)."""

    def __init__(self, at, signum=signal.SIGTERM, times=1):
        self.trigger, self.at, self.signum, self.times = Periodic(1), at, signum, times

    def observe(self, sim):
        if sim.step == self.at:
            for _ in range(self.times):
                os.kill(os.getpid(), self.signum)


class Stopped(Exception):
    pass


def _raise_stopped(signum, frame):
    raise Stopped(signum)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_checkpoints_the_step_it_arrived_at_then_acts(tmp_path, signum):
    """SIGTERM / SIGINT mid-run: a checkpoint of that very step (not the last periodic one), then the process's
    own handler; resuming from it gives the uninterrupted run bit for bit."""
    ref = FakeState(20)
    Simulation(FakeEngine(), ref, progress=None).run(100)

    previous = signal.signal(signum, _raise_stopped)
    try:
        sim = Simulation(FakeEngine(), FakeState(20), checkpoint_path=tmp_path / "c.h5", checkpoint_every=40,
                         progress=None, observers=[SignalAt(57, signum)])
        with pytest.raises(Stopped):
            sim.run(100)
        assert signal.getsignal(signum) is _raise_stopped      # the process's handler is back
    finally:
        signal.signal(signum, previous)
    assert sim.step == 57 and sim.last_checkpoint_step == 57
    sim2, _ = Simulation.from_checkpoint(FakeEngine(), FakeState(20, seed=9), tmp_path / "c.h5", progress=None)
    assert sim2.step == 57
    sim2.run(43)
    for name, value in ref.to_numpy().items():
        assert np.array_equal(value, sim2.state.to_numpy()[name]), name


class RecordingProgress:
    """A progress display that records its calls (``dem.progress.ProgressDisplay``'s interface)."""

    def __init__(self):
        self.calls = []

    def start(self, step, end, **kw):
        self.calls.append("start")

    def next_step(self, step):
        return step + 10

    def update(self, step, builds=None):
        self.calls.append("update")

    def stop(self):
        self.calls.append("stop")


def test_a_signal_closes_the_progress_display_before_it_acts(tmp_path):
    """The progress log's closing line ("stopped at step s") is written before the signal's handler runs: SIGTERM's
    default action ends the process there, so a stop after it would never be logged."""
    progress, seen = RecordingProgress(), []

    def handler(signum, frame):
        seen.append(list(progress.calls))
        raise Stopped(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        sim = Simulation(FakeEngine(), FakeState(20), checkpoint_path=tmp_path / "c.h5", progress=progress,
                         observers=[SignalAt(33)])
        with pytest.raises(Stopped):
            sim.run(100)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert seen and seen[0][0] == "start" and seen[0][-1] == "stop"
    assert sim.last_checkpoint_step == 33


def test_a_second_ctrl_c_acts_at_once_a_repeated_sigterm_does_not_and_an_ignored_one_stays_ignored(tmp_path):
    previous = signal.signal(signal.SIGINT, _raise_stopped)
    try:
        sim = Simulation(FakeEngine(), FakeState(20), checkpoint_path=tmp_path / "c.h5", progress=None,
                         observers=[SignalAt(30, signal.SIGINT, times=2)])
        with pytest.raises(Stopped):
            sim.run(100)
        assert sim.last_checkpoint_step is None and sim.step == 30   # stopped in the observer, not checkpointed
    finally:
        signal.signal(signal.SIGINT, previous)
    previous = signal.signal(signal.SIGTERM, _raise_stopped)
    try:  # SIGTERM twice (a campaign passing on the signal its run already had): one request, checkpointed
        sim = Simulation(FakeEngine(), FakeState(20), checkpoint_path=tmp_path / "d.h5", progress=None,
                         observers=[SignalAt(30, times=2)])
        with pytest.raises(Stopped):
            sim.run(100)
        assert sim.last_checkpoint_step == 30 and read_checkpoint(tmp_path / "d.h5").step == 30
    finally:
        signal.signal(signal.SIGTERM, previous)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)        # a background job: SIGINT ignored
    try:
        sim = Simulation(FakeEngine(), FakeState(20), progress=None, observers=[SignalAt(30, signal.SIGINT)])
        sim.run(100)
        assert sim.step == 100
    finally:
        signal.signal(signal.SIGINT, previous)


def test_blow_up_names_step_and_particle_and_keeps_last_good_checkpoint(tmp_path):
    engine = FakeEngine(blow_up_at=57)
    state = FakeState(10)
    sim = Simulation(engine, state, checkpoint_path=tmp_path / "c.h5", checkpoint_every=20,
                     health_every=10, progress=None)
    with pytest.raises(BlowUpError) as info:
        sim.run(100)
    err = info.value
    assert err.step == 60 and err.last_good_step == 50 and err.checkpoint_step == 40
    assert err.particle_id == int(state.particle_id[3]) or "particle" in str(err)
    assert "step 60" in str(err) and f"particle {err.particle_id}" in str(err)
    assert read_checkpoint(tmp_path / "c.h5").step == 40
    assert np.all(np.isfinite(read_checkpoint(tmp_path / "c.h5").state["position"]))


def test_unwritable_checkpoint_directory_fails_before_running(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    engine = FakeEngine()
    with pytest.raises(OutputPathError, match="checkpoint"):
        Simulation(engine, FakeState(3), checkpoint_path=blocker / "sub" / "c.h5", progress=None)
    assert engine.steps_called == []


def test_checkpoint_extra_state_round_trip_and_errors(tmp_path):
    extra = {"a": 1, "b": 2.5, "flag": True, "name": "gait", "arr": np.eye(3),
             "robot": {"momentum": np.array([1.0, 2.0, 3.0]), "phase": 0.5},
             "names": ["back", "middle", "front"], "nothing": None, "pose": (1.0, 2.0)}
    path = write_checkpoint(tmp_path / "x.h5", {"p": np.arange(4.0), "s": np.int64(3)}, step=7,
                            time=0.07, model_json="{}", extra_state=extra)
    cp = read_checkpoint(path)
    assert cp.step == 7 and cp.time == 0.07 and cp.state["s"] == 3
    assert cp.extra_state["a"] == 1 and cp.extra_state["b"] == 2.5 and cp.extra_state["flag"] is True
    assert cp.extra_state["name"] == "gait" and cp.extra_state["robot"]["phase"] == 0.5
    np.testing.assert_array_equal(cp.extra_state["robot"]["momentum"], [1.0, 2.0, 3.0])
    assert cp.extra_state["names"] == ["back", "middle", "front"] and cp.extra_state["nothing"] is None
    np.testing.assert_array_equal(cp.extra_state["pose"], [1.0, 2.0])
    with pytest.raises(CheckpointError, match="other model"):
        read_checkpoint(path, model_json='{"x":1}')
    with pytest.raises(ValueError, match="unsupported type"):
        write_checkpoint(tmp_path / "y.h5", {}, step=0, time=0.0, extra_state={"f": object()})
    (tmp_path / "bad.h5").write_bytes(b"not hdf5")
    with pytest.raises(CheckpointError, match="not a readable HDF5"):
        read_checkpoint(tmp_path / "bad.h5")
    assert not list(tmp_path.glob(".*.tmp"))  # failed writes leave no temporary files


# ------------------------------------------------------------------ with the real engine (Taichi)
def _real_system(n=300, seed=3):
    from dem.bed import BedSpec, fill_particles, make_engine_and_state, plastic_sphere_model
    model = plastic_sphere_model((0.05, 0.05), 0.12)
    particles, _ = fill_particles(model, BedSpec(n_particles=n, radius=0.003, seed=seed, fill_fraction=0.3))
    rng = np.random.default_rng(seed)
    particles["velocity"] = rng.normal(0.0, 0.5, (n, 3))  # collisions and neighbour rebuilds soon
    return model, particles, make_engine_and_state(model, particles)


def test_real_engine_split_run_equals_unsplit_bitwise(taichi_runtime, tmp_path):
    from dem.state import State
    from dem.step import Engine

    model, particles, (engine, state) = _real_system()
    Simulation(engine, state, progress=None).run(400)
    reference = state.to_numpy()
    assert engine.rebuilds > 2

    model, particles, (engine1, state1) = _real_system()
    first = Simulation(engine1, state1, checkpoint_path=tmp_path / "c.h5", progress=None,
                       extra_state=lambda: {"gait_phase": 0.125})
    first.run(170)
    # a fresh engine and state, as a new process would have them
    second, extra = Simulation.from_checkpoint(Engine(model), None, tmp_path / "c.h5", progress=None)
    assert isinstance(second.state, State) and second.state is not state1
    assert second.step == 170 and extra == {"gait_phase": 0.125}
    second.run(230)
    result = second.state.to_numpy()
    assert set(result) == set(reference)
    for name in reference:
        assert np.array_equal(result[name], reference[name]), name


def test_real_engine_stopped_by_a_signal_resumes_bitwise(taichi_runtime, tmp_path):
    from dem.step import Engine

    model, particles, (engine, state) = _real_system()
    Simulation(engine, state, progress=None).run(400)
    reference = state.to_numpy()
    model, particles, (engine1, state1) = _real_system()
    previous = signal.signal(signal.SIGTERM, _raise_stopped)
    try:
        first = Simulation(engine1, state1, checkpoint_path=tmp_path / "c.h5", checkpoint_every=100, progress=None,
                           observers=[SignalAt(173)])
        with pytest.raises(Stopped):
            first.run(400)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert first.last_checkpoint_step == 173
    second, _ = Simulation.from_checkpoint(Engine(model), None, tmp_path / "c.h5", progress=None)
    second.run(400 - 173)
    result = second.state.to_numpy()
    for name in reference:
        assert np.array_equal(result[name], reference[name]), name


def test_real_engine_blow_up_names_particle_and_step(taichi_runtime, tmp_path):
    from dem.bed import make_engine_and_state
    model, particles, _ = _real_system(n=50)
    particles["velocity"][:] = 0.0
    particles["velocity"][17] = (0.0, 0.0, 2000.0)  # leaves through the open top within ~10 steps
    engine, state = make_engine_and_state(model, particles)
    sim = Simulation(engine, state, checkpoint_path=tmp_path / "c.h5", checkpoint_every=5,
                     health_every=5, progress=None)
    with pytest.raises(BlowUpError, match=r"particle 17: left the container") as info:
        sim.run(100)
    assert info.value.step <= 20 and info.value.checkpoint_step == info.value.last_good_step
    assert read_checkpoint(tmp_path / "c.h5").step == info.value.checkpoint_step


def test_real_engine_trajectory_and_xdmf(taichi_runtime, tmp_path):
    from dem.writer import TrajectoryWriter
    from dem.xdmf import check_xdmf
    model, particles, (engine, state) = _real_system(n=120)
    writer = TrajectoryWriter(tmp_path / "out" / "traj.h5", fields=("position", "velocity", "angular_velocity"),
                              every=25)
    with Simulation(engine, state, observers=[writer], progress=None) as sim:
        sim.run(100)
    info = check_xdmf(tmp_path / "out" / "traj.xdmf")
    assert info["n_frames"] == 5 and info["n_particles"] == 120
    assert info["times"][-1] == pytest.approx(100 * engine.dt)
    import h5py
    with h5py.File(tmp_path / "out" / "traj.h5", "r") as f:
        by_id = state.to_numpy(by_id=True)
        np.testing.assert_array_equal(f["frames/position"][-1], by_id["position"])
        np.testing.assert_array_equal(f["particles/radius"][()], by_id["radius"])


def test_progress_display_logs_off_a_terminal_and_works_on_one(capsys):
    from dem.progress import ProgressDisplay
    quiet = ProgressDisplay()  # pytest captures stdout: not a terminal -> lines on stderr, stdout untouched
    assert quiet.mode == "log"
    sim = Simulation(FakeEngine(), FakeState(4), progress=quiet)
    sim.run(30)
    captured = capsys.readouterr()
    assert captured.out == "" and "DEM: finished 30 steps" in captured.err
    shown = ProgressDisplay(enabled=True, updates=3)
    engine = FakeEngine()
    Simulation(engine, FakeState(4), progress=shown).run(30)
    assert sum(engine.steps_called) == 30 and len(engine.steps_called) >= 3


def test_checkpoint_of_another_model_is_refused(tmp_path):
    from dem_fakes import FakeModel
    sim = Simulation(FakeEngine(FakeModel(dt=1e-3)), FakeState(4), checkpoint_path=tmp_path / "c.h5",
                     progress=None)
    sim.run(5)
    with pytest.raises(CheckpointError, match="other model"):
        Simulation.from_checkpoint(FakeEngine(FakeModel(dt=2e-3)), FakeState(4), tmp_path / "c.h5",
                                   progress=None)
