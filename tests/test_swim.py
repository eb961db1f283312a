"""The robot swimming in a small DEM bed (configs/ci_small.toml): signs, turning, exact resume."""

import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from validation.config import load_config, parse_overrides

CI_SMALL = Path(__file__).resolve().parents[1] / "configs" / "ci_small.toml"


@pytest.fixture(scope="module")
def runtime(taichi_runtime):
    return taichi_runtime          # the one Taichi fixture (tests/conftest.py)


@pytest.fixture(scope="module")
def bed_cache():
    """The shared bed cache ($SANDSWIM_CACHE or ~/.cache/sandswim): beds are keyed by every parameter that
    shapes them and written atomically, so reusing the main job's settled bed is exact and saves minutes."""
    return True


def swim(runtime, bed_cache, out, *overrides, stop_after=None):
    from validation.runs.swim import run_swim
    cfg = load_config(CI_SMALL, parse_overrides(list(overrides)))
    return run_swim(cfg, out, cache=bed_cache, progress=None, stop_after=stop_after)


@pytest.fixture(scope="module")
def circle_runs(runtime, bed_cache, tmp_path_factory, ci_small_campaign_folder):
    """Both circles, one cycle after a 0.1-cycle ramp. The clockwise one is configs/ci_small.toml's campaign's
    circle run, in the campaign's folder (tests/conftest.py): computed once per session."""
    from validation.campaign import run_dir
    from validation.config import load_campaign
    campaign_circle = next(r for r in load_campaign(CI_SMALL).runs() if r.group == "circle")
    folders = {"cw": run_dir(ci_small_campaign_folder, campaign_circle), "ccw": tmp_path_factory.mktemp("swim")}
    runs = {d: swim(runtime, bed_cache, folders[d], f"gait.direction='{d}'", "gait.ramp_cycles=0.1")
            for d in ("cw", "ccw")}
    assert runs["cw"]["config_digest"] == campaign_circle.digest
    return runs


def test_clockwise_circle_swims_forward_and_counter_clockwise_backward(circle_runs):
    cw, ccw = circle_runs["cw"], circle_runs["ccw"]
    assert cw["finished"] and ccw["finished"]
    assert cw["displacement_per_cycle"][0] > 0.005  # BL per cycle
    assert ccw["displacement_per_cycle"][0] < -0.005
    for run in (cw, ccw):
        assert abs(run["displacement_per_cycle"][2]) < 0.05  # rad per cycle


def test_swim_outputs_are_complete_and_documented(circle_runs, tmp_path_factory):
    summary = circle_runs["cw"]
    for key in ("inertial_number", "mean_overlap_over_diameter", "max_overlap_over_diameter", "per_cycle", "dt",
                "wall_clearance", "surface_heave"):
        assert key in summary
    assert 0 < summary["mean_overlap_over_diameter"] < summary["max_overlap_over_diameter"] < 0.1
    assert summary["cycles"] == 1 and len(summary["per_cycle"]) == 1


# The figure-eight's turn against the sign nonlinear RFT predicts is checked on this same bed by
# tests/test_campaign.py::test_ci_small_campaign_end_to_end (the ci_small campaign's figure-eight group).


@pytest.fixture(scope="module")
def unbroken_swims(tmp_path_factory):
    """The unbroken swims of test_resumed_swim_equals_unbroken, by contact_sums: the fixed-point case compares
    itself with the gather's, which is then computed once."""
    return tmp_path_factory.mktemp("unbroken")


@pytest.mark.parametrize("sums", ["gather", "fixed_point"])
def test_resumed_swim_equals_unbroken(runtime, bed_cache, tmp_path, unbroken_swims, sums):
    """Bitwise, for both run.contact_sums (the burial's engine and the resumed one sum the same way)."""
    fast = ("gait.frequency=8.0", "gait.ramp_cycles=0.1", "run.checkpoint_every=1000", "run.output_every=25",
            f"run.contact_sums='{sums}'")
    whole = swim(runtime, bed_cache, unbroken_swims / sums, *fast)
    first = swim(runtime, bed_cache, tmp_path / "split", *fast, stop_after=1500)
    assert not first["finished"] and (tmp_path / "split" / "checkpoint.h5").exists()
    split = swim(runtime, bed_cache, tmp_path / "split", *fast)
    assert split["per_cycle"] == whole["per_cycle"]  # bitwise: the same floats
    with h5py.File(unbroken_swims / sums / "swim.h5") as a, h5py.File(tmp_path / "split" / "swim.h5") as b:
        for name in ("pose", "xi", "link_force", "step"):
            assert np.array_equal(a["record"][name][()], b["record"][name][()])
    assert not (tmp_path / "split" / "checkpoint.h5").exists()
    again = swim(runtime, bed_cache, unbroken_swims / sums, *fast)  # finished: skipped, same result
    assert again == json.loads((unbroken_swims / sums / "summary.json").read_text())
    if sums == "fixed_point":  # the mode reached the engine: another summation, so other bits than the gather's
        gather = swim(runtime, bed_cache, unbroken_swims / "gather", *fast[:-1])  # the gather case's, if it ran
        assert gather["config_digest"] != whole["config_digest"] and gather["per_cycle"] != whole["per_cycle"]
        assert gather["per_cycle"][0][0] == pytest.approx(whole["per_cycle"][0][0], rel=0.05, abs=1e-3)


def test_swim_refuses_bad_input_before_building_the_bed(tmp_path):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "validation.cli", "swim", str(CI_SMALL), "--set",
                        "robot.burial_depth=0.2", "--frequency", "0", "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "robot.burial_depth" in r.stderr or "gait.frequency" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x").exists()


# ------------------------------------------------------------------ the free surface over the robot (issue 11 item 6)
def _heave_bed(d=0.006, size=(0.60, 0.30), z0=0.05):
    """One layer of spheres of diameter d on a square lattice of spacing d, centres at z0, over the footprint."""
    x, y = np.meshgrid(np.arange(0.5, size[0] / d) * d, np.arange(0.5, size[1] / d) * d, indexing="ij")
    pos = np.stack([x.ravel(), y.ravel(), np.full(x.size, z0)], axis=1)
    return pos, np.full(x.size, 0.5 * d)


def _heave_links(heading=math.radians(30.0)):
    """Three paper links (14.7 x 2.8 x 5.4 cm), the middle one turned by ``heading``, tops 5 mm below z0."""
    half = np.tile([0.0735, 0.014, 0.027], (3, 1))
    c, s = math.cos(heading), math.sin(heading)
    rot = np.stack([np.eye(3), np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.eye(3)])
    centres = np.array([[0.12, 0.15, 0.018], [0.30, 0.15, 0.018], [0.48, 0.15, 0.018]])  # 3.3 cm gaps
    return centres, rot, half


def test_surface_heave_is_zero_on_a_flat_bed():
    from validation.runs.swim import surface_heave
    pos, rad = _heave_bed()
    centres, rot, half = _heave_links()
    h = surface_heave(pos, rad, centres, rot, half, (0.60, 0.30), 0.012, 0.02, 0.012)
    assert h["far_field_surface"] == pytest.approx(0.053, abs=1e-15) and h["n_far_columns"] > 0
    assert h["heave_median"] == pytest.approx(0.0, abs=1e-15) and h["heave_max"] == pytest.approx(0.0, abs=1e-15)
    assert h["reference"] == "far_field" and h["reference_surface"] == h["far_field_surface"]
    # cover: the surface 0.053 over link tops at 0.018 + 0.027 = 0.045
    np.testing.assert_allclose(h["per_link"]["cover_median"], 0.008, atol=1e-15)
    assert all(n > 0 for n in h["per_link"]["columns"])


def test_surface_heave_finds_a_known_bump_over_the_turned_link():
    """Spheres over the middle link's footprint (turned 30 deg, grown by one diameter so that every column whose
    centre is over the link holds one) are raised by 4 mm: heave 4 mm over that link exactly, 0 over the others
    (they are off the bump), the far field untouched. An unrotated footprint would take in unraised columns."""
    from validation.runs.swim import surface_heave
    d, bump = 0.006, 0.004
    pos, rad = _heave_bed(d)
    centres, rot, half = _heave_links()
    local = (pos[:, :2] - centres[1, :2]) @ rot[1][:2, :2]
    raised = (np.abs(local[:, 0]) <= half[1, 0] + d) & (np.abs(local[:, 1]) <= half[1, 1] + d)
    pos[raised, 2] += bump
    h = surface_heave(pos, rad, centres, rot, half, (0.60, 0.30), 2 * d, 0.03, 2 * d)
    assert h["far_field_surface"] == pytest.approx(0.053, abs=1e-15)
    assert h["per_link"]["heave_median"][1] == pytest.approx(bump, abs=1e-15)
    assert h["per_link"]["heave_max"][1] == pytest.approx(bump, abs=1e-15)
    assert h["per_link"]["cover_median"][1] == pytest.approx(0.008 + bump, abs=1e-15)
    for j in (0, 2):  # the outer links' columns are not over the bump
        assert h["per_link"]["heave_median"][j] == pytest.approx(0.0, abs=1e-15)
        assert h["per_link"]["heave_max"][j] == pytest.approx(0.0, abs=1e-15)
    n_mid = h["per_link"]["columns"][1]
    assert h["heave_max"] == pytest.approx(bump, abs=1e-15)
    assert h["heave_median"] == pytest.approx(0.0, abs=1e-15)  # a third of the robot's columns are raised
    # the columns whose centre is over the middle link: about its area / column area
    assert abs(n_mid - 4 * half[1, 0] * half[1, 1] / (2 * d) ** 2) < 0.25 * n_mid


def test_surface_heave_summary_reads_a_state_and_names_its_units():
    from validation.runs.swim import surface_heave_summary
    cfg = load_config(None, {"bed": {"length": 0.60, "width": 0.30}, "particles": {"diameter": 0.006}})
    pos, rad = _heave_bed()
    centres, rot, half = _heave_links(0.0)
    state = {"position": pos, "radius": rad, "body_position": centres, "body_rotation": rot,
             "body_half_extents": half}
    h = surface_heave_summary(cfg, state, 0.052)
    assert h["units"] == "m" and h["column"] == pytest.approx(0.012)
    assert h["far_field_change"] == pytest.approx(0.001, abs=1e-15) and h["heave_median"] == pytest.approx(0, abs=1e-15)
    assert h["far_margin"] == pytest.approx(cfg.robot.burial_depth + cfg.robot.link_height)
    json.dumps(h)


def test_surface_heave_median_ignores_a_thrown_sphere_and_falls_back_without_a_far_field():
    from validation.runs.swim import surface_heave
    pos, rad = _heave_bed()
    centres, rot, half = _heave_links(0.0)
    thrown = np.argmin(np.linalg.norm(pos[:, :2] - centres[2, :2], axis=1))  # the sphere under the front link's centre
    pos[thrown, 2] += 0.1
    h = surface_heave(pos, rad, centres, rot, half, (0.60, 0.30), 0.012, 0.02, 0.012)
    assert h["per_link"]["heave_median"][2] == pytest.approx(0.0, abs=1e-15)
    assert h["per_link"]["heave_max"][2] == pytest.approx(0.1, abs=1e-12)
    # a margin wider than the bed: no far column, the given fallback is the reference
    h = surface_heave(pos, rad, centres, rot, half, (0.60, 0.30), 0.012, 1.0, 0.012, fallback_reference=0.050)
    assert h["far_field_surface"] is None and h["n_far_columns"] == 0 and h["reference"] == "fallback"
    assert h["per_link"]["heave_median"][0] == pytest.approx(0.003, abs=1e-15)
    h = surface_heave(pos, rad, centres, rot, half, (0.60, 0.30), 0.012, 1.0, 0.012)
    assert h["reference"] is None and h["heave_median"] is None and h["per_link"]["cover_median"][0] is not None


def test_wall_clearance_per_cycle_is_the_closed_form_of_a_straight_robot():
    """A straight robot sliding along +x: the nearest wall is the far end, at bed.length - (x + 3L/2); a turned one
    (theta = 90 deg) is limited by y = width instead. Negative: through the wall (bodies do not collide with it)."""
    from validation.runs.swim import Schedule, wall_clearance

    cfg = load_config(None)
    L, W, length, width = cfg.robot.link_length, cfg.robot.link_width, cfg.bed.length, cfg.bed.width
    sch = Schedule(dt=1e-3, ramp_steps=10, steps_per_cycle=100, cycles=2)
    steps = np.arange(0, 211)
    x = length / 2 + (steps / 210.0) * (length / 2)            # the middle link's centre, to the far wall
    pose = np.stack([x, np.full(steps.size, width / 2), np.zeros(steps.size)], 1)
    record = {"step": steps, "pose": pose, "alpha": np.zeros((steps.size, 2))}
    got = wall_clearance(cfg, sch, record)
    ends = [110, 210]                                          # the last sample of each cycle is the nearest
    expected = [length - (x[e] + 1.5 * L) for e in ends]
    np.testing.assert_allclose(got["per_cycle"], expected, rtol=0, atol=1e-12)
    assert got["min"] == pytest.approx(expected[-1]) and got["min"] < 0 and got["wall"] == "x=length"
    assert got["diameters"]["min"] == pytest.approx(expected[-1] / cfg.particles.diameter)
    turned = dict(record, pose=np.column_stack([np.full(steps.size, length / 2), np.full(steps.size, width / 2),
                                                np.full(steps.size, math.pi / 2)]))
    got = wall_clearance(cfg, sch, turned)
    assert got["wall"] in ("y=0", "y=width")
    assert got["min"] == pytest.approx(width / 2 - 1.5 * L, abs=1e-12)
    assert got["per_cycle"][0] == pytest.approx(width / 2 - 1.5 * L, abs=1e-12)
