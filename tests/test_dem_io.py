"""Trajectory writer, XDMF index, atomic writes, canonical hashes (numpy fake engine, no Taichi)."""

import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from dem.io import OutputPathError, atomic_path, canonical_json, ensure_writable_dir, stable_hash
from dem.simulation import Simulation
from dem.writer import TrajectoryWriter
from dem.xdmf import XdmfError, check_xdmf
from dem_fakes import FakeEngine, FakeState


def run_with_writer(tmp_path, n=12, steps=50, every=10, **kw):
    state = FakeState(n)
    writer = TrajectoryWriter(tmp_path / "traj.h5", fields=("position", "velocity"), every=every, **kw)
    sim = Simulation(FakeEngine(), state, observers=[writer], progress=None)
    sim.run(steps)
    sim.close()
    return state, writer


def test_trajectory_file_layout_units_and_particle_order(tmp_path):
    state, writer = run_with_writer(tmp_path)
    with h5py.File(writer.path, "r") as f:
        assert f.attrs["format"] == "sandswim-dem-trajectory" and bool(f.attrs["complete"])
        assert f["frames/step"][()].tolist() == [0, 10, 20, 30, 40, 50]
        np.testing.assert_allclose(f["frames/time"][()], np.arange(6) * 10 * 1e-3)
        assert f["frames/position"].shape == (6, 12, 3) and f["frames/position"].chunks == (1, 12, 3)
        assert f["frames/position"].maxshape == (None, 12, 3)
        assert f["frames/position"].attrs["units"] == "m" and f["frames/velocity"].attrs["units"] == "m/s"
        assert f["frames/time"].attrs["units"] == "s" and f["particles/radius"].attrs["units"] == "m"
        # rows are in particle_id order although the engine reorders memory
        order = np.argsort(state.particle_id)
        np.testing.assert_array_equal(f["frames/position"][5], state.position[order])
        np.testing.assert_array_equal(f["particles/particle_id"][()], np.arange(12))


def test_xdmf_is_well_formed_and_resolves(tmp_path):
    _, writer = run_with_writer(tmp_path)
    root = ET.parse(writer.xdmf_path).getroot()
    assert root.tag == "Xdmf"
    info = check_xdmf(writer.xdmf_path)
    assert info["n_frames"] == 6 and info["n_particles"] == 12
    assert info["attributes"] == ["particle_id", "radius", "velocity"]
    np.testing.assert_allclose(info["times"], np.arange(6) * 0.01)
    topo = root.find("Domain/Grid/Grid/Topology")
    assert topo.get("TopologyType") == "Polyvertex" and topo.get("NumberOfElements") == "12"


def test_check_xdmf_catches_broken_references(tmp_path):
    _, writer = run_with_writer(tmp_path)
    text = writer.xdmf_path.read_text()
    bad = tmp_path / "bad.xdmf"
    bad.write_text(text.replace("/frames/velocity", "/frames/nothing", 1))
    with pytest.raises(XdmfError, match="not a dataset"):
        check_xdmf(bad)
    bad.write_text(text.replace('Dimensions="6 12 3"', 'Dimensions="7 12 3"', 1))
    with pytest.raises(XdmfError, match="shape"):
        check_xdmf(bad)
    bad.write_text(text[:-30])
    with pytest.raises(XdmfError, match="well-formed"):
        check_xdmf(bad)


def test_resumed_writer_drops_frames_after_the_checkpoint(tmp_path):
    writer = TrajectoryWriter(tmp_path / "t.h5", every=10)
    sim = Simulation(FakeEngine(), FakeState(5), observers=[writer], progress=None)
    sim.run(20)
    sim.save_checkpoint(tmp_path / "c20.h5")
    sim.run(25)  # frames 30, 40 written by a run that will be "lost"
    writer.close()
    resumed, _ = Simulation.from_checkpoint(
        FakeEngine(), FakeState(5), tmp_path / "c20.h5", progress=None,
        observers=[TrajectoryWriter(tmp_path / "t.h5", every=10, append=True)])
    assert resumed.step == 20
    resumed.run(15)
    resumed.close()
    with h5py.File(tmp_path / "t.h5", "r") as f:
        assert f["frames/step"][()].tolist() == [0, 10, 20, 30]
        assert bool(f.attrs["complete"])
    assert check_xdmf(tmp_path / "t.xdmf")["n_frames"] == 4


def test_unwritable_output_is_refused_up_front(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputPathError, match="trajectory"):
        TrajectoryWriter(blocker / "out" / "t.h5")
    with pytest.raises(OutputPathError, match="not a directory|cannot be created"):
        ensure_writable_dir(blocker)


def test_atomic_path_leaves_old_file_on_error(tmp_path):
    final = tmp_path / "f.txt"
    final.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(final) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert final.read_text() == "old" and len(list(tmp_path.iterdir())) == 1


def test_canonical_hash_is_order_independent_and_exact():
    assert canonical_json({"b": 1, "a": (0.1, 2)}) == canonical_json({"a": [0.1, 2], "b": 1})
    assert stable_hash({"x": 0.1}) != stable_hash({"x": 0.1 + 1e-17 + 1e-16})


def test_vtk_xdmf_reader_opens_the_series(tmp_path):
    """ParaView's XDMF reader (VTK's vtkXdmfReader) reads every frame; skipped without VTK."""
    xdmf2 = pytest.importorskip("vtkmodules.vtkIOXdmf2")
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline as pipeline
    state, writer = run_with_writer(tmp_path)
    reader = xdmf2.vtkXdmfReader()
    reader.SetFileName(str(writer.xdmf_path))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(pipeline.TIME_STEPS())
    np.testing.assert_allclose(times, np.arange(6) * 0.01)
    reader.UpdateTimeStep(times[-1])
    grid = reader.GetOutputDataObject(0)
    assert grid.GetNumberOfPoints() == 12 and grid.GetNumberOfCells() == 12
    order = np.argsort(state.particle_id)
    np.testing.assert_allclose(grid.GetPoint(3), state.position[order][3])
