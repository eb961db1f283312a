"""validation.analysis.link_forces: a law's forces along a recorded motion, against the record's own."""

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from rft_model.balance import solve_body_velocity
from rft_model.laws import load_law
from swimmer.gaits import make_gait
from validation.analysis.link_forces import fit_scale, law_link_forces, link_force_evidence, outer_face_samples

ROOT = Path(__file__).resolve().parents[1]
LAW = ROOT / "results" / "validation" / "drag_paper_link" / "drag_law_v2.json"  # side law + end faces
BODY_LENGTH = 0.441  # the paper's robot: three 14.7 cm links


@pytest.fixture(scope="module")
def law():
    return load_law(str(LAW))


def rft_motion(law, n=24, frequency=1.0):
    """RFT's own motion over a unit clockwise circle: alpha, alpha_dot [rad/s], xi [m/s, m/s, rad/s]."""
    gait = make_gait("circle", 1.0, "cw")
    tau = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    alpha, alpha_dot = gait.shape(tau), gait.shape_rate(tau) * 2 * np.pi * frequency
    xi = solve_body_velocity(law, alpha, alpha_dot).xi.copy()
    xi[:, :2] *= BODY_LENGTH
    return alpha, alpha_dot, xi


def test_a_straight_body_moving_along_its_axis(law):
    """alpha = 0, the body moving along x at 4 cm/s: no force across any link, the side law's F_par(0) times a
    link length along each, and of the end faces only the outer two (the inner ones shielded at alpha = 0)."""
    alpha, alpha_dot, xi = np.zeros((1, 2)), np.zeros((1, 2)), np.array([[0.04, 0.0, 0.0]])
    f = law_link_forces(law, alpha, alpha_dot, xi, BODY_LENGTH)
    link = BODY_LENGTH / 3
    side_along = f["total"][0, :, 0] - f["end"][0, :, 0]
    np.testing.assert_allclose(side_along, -law.side.F_par(0.0) * link, rtol=1e-6)
    np.testing.assert_allclose(f["total"][0, :, 1], 0.0, atol=1e-9)
    assert f["end"][0, 1, 0] == pytest.approx(0.0, abs=1e-12)  # the middle link: both faces inner
    assert f["end"][0, 2, 0] < 0  # the front link's outer face leads: pushed back
    # the body frame holds the same forces (every link along x here)
    np.testing.assert_allclose(f["body"][0, :, 0], f["total"][0, :, 0], rtol=1e-12)


def test_the_law_balances_along_its_own_motion(law):
    """RFT's velocity is the one at which the law's link forces sum to zero: so evaluated along it (converted to
    metres) the net force vanishes, relative to the links' forces."""
    alpha, alpha_dot, xi = rft_motion(law)
    f = law_link_forces(law, alpha, alpha_dot, xi, BODY_LENGTH)
    net = f["body"][..., :2].sum(axis=1)
    assert np.max(np.abs(net)) < 1e-6 * np.max(np.abs(f["body"][..., :2]))
    # and not along another motion: twice the forward speed is held back
    faster = xi.copy()
    faster[:, 0] *= 2
    assert law_link_forces(law, alpha, alpha_dot, faster, BODY_LENGTH)["body"][..., 0].sum(axis=1).mean() < 0


def test_fit_scale_closed_form():
    law = np.array([1.0, -2.0, 3.0])
    assert fit_scale(2.5 * law, law) == pytest.approx((2.5, 0.0))
    k, residual = fit_scale(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    assert k == 0.0 and residual == pytest.approx(1.0)


def write_run(directory: Path, alpha, alpha_dot, xi, faces, steps_per_cycle, ramp_steps=0, cycles=None):
    directory.mkdir(parents=True)
    (directory / "summary.json").write_text(json.dumps({"ramp_steps": ramp_steps, "steps_per_cycle": steps_per_cycle,
                                                        **({} if cycles is None else {"cycles": cycles})}))
    with h5py.File(directory / "swim.h5", "w") as f:
        rec = f.create_group("record")
        rec["step"] = np.arange(len(alpha)) * 10
        rec["alpha"], rec["alpha_dot"], rec["xi"], rec["face_force_link"] = alpha, alpha_dot, xi, faces


def test_evidence_of_a_record_the_law_made_itself(law, tmp_path):
    """A record whose forces are the law's at twice the magnitude (as a rate effect would make them), end faces on
    an end face and the rest on a side: k = 2, no residual, and both the record and the law balance."""
    alpha, alpha_dot, xi = rft_motion(law, n=32)
    f = law_link_forces(law, alpha, alpha_dot, xi, BODY_LENGTH)
    faces = np.zeros((len(alpha), 3, 6, 3))
    faces[:, :, 0, :2] = 2 * f["end"]
    faces[:, :, 2, :2] = 2 * (f["total"] - f["end"])
    faces[:, :, 4, 2] = 1.0  # vertical support: not part of the comparison
    write_run(tmp_path / "run", alpha, alpha_dot, xi, faces, steps_per_cycle=160)
    e = link_force_evidence(tmp_path / "run", law, BODY_LENGTH, skip_cycles=1)
    assert e["samples"] == 16  # the first cycle's 16 samples left out
    assert e["scale"] == pytest.approx(2.0, rel=1e-9) and e["residual"] == pytest.approx(0.0, abs=1e-9)
    scale = np.max(np.abs(f["total"]))
    assert abs(e["law_net_forward"]) < 1e-6 * scale and abs(e["dem_net_forward"]) < 1e-6 * scale
    split = e["forward"]  # by faces, the record's are twice the law's; the law's parts sum to its net push
    assert split["dem_side"] == pytest.approx(2 * split["law_side"], rel=1e-9)
    assert split["dem_end"] == pytest.approx(2 * split["law_end"], rel=1e-9)
    assert split["law_side"] + split["law_end"] == pytest.approx(e["law_net_forward"], abs=1e-9 * scale)
    assert split["law_end"] < 0 < split["law_side"]  # the long faces push the swimmer, the end faces hold it back
    for i, name in enumerate(("back", "middle", "front")):
        link = e["links"][name]
        assert link["dem_along"] == pytest.approx(2 * link["law_along"], rel=1e-9)
        assert link["dem_end_along"] == pytest.approx(2 * link["law_end_along"], rel=1e-9, abs=1e-12)
        assert link["law_end_along"] == pytest.approx(f["end"][16:, i, 0].mean(), abs=1e-12)
    assert e["skip_cycles"] == 1
    # a run of one cycle (only the start-up one): that cycle, not the record's last sample alone
    write_run(tmp_path / "one", alpha[:16], alpha_dot[:16], xi[:16], faces[:16], steps_per_cycle=160, cycles=1)
    one = link_force_evidence(tmp_path / "one", law, BODY_LENGTH, skip_cycles=1)
    assert one["samples"] == 16 and one["skip_cycles"] == 0
    assert one["scale"] == pytest.approx(2.0, rel=1e-9)


def test_no_face_record_no_evidence(law, tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "summary.json").write_text(json.dumps({"ramp_steps": 0, "steps_per_cycle": 10}))
    with h5py.File(d / "swim.h5", "w") as f:
        f.create_group("record")["step"] = np.arange(5)
    assert link_force_evidence(d, law, BODY_LENGTH) is None


def test_outer_faces_of_a_record_the_law_made_itself(law, tmp_path):
    """A record that starts at rest (resting pressure 0.6 N on every outer face) and then carries, on the head and
    the tail, the law's normal force plus that rest: the DEM's and the law's (plus rest) normal forces agree sample
    by sample; and the angles are those of the faces' own velocities."""
    alpha, alpha_dot, xi = rft_motion(law, n=32)
    alpha = np.concatenate([alpha[:1], alpha])
    alpha_dot = np.concatenate([np.zeros((1, 2)), alpha_dot])
    xi = np.concatenate([np.zeros((1, 3)), xi])
    rest = 0.6
    ends = law_link_forces(dataclasses.replace(law, side=None), alpha, alpha_dot, xi, BODY_LENGTH)  # end faces only
    faces = np.zeros((len(alpha), 3, 6, 3))
    faces[:, 2, 1, 0] = ends["total"][:, 2, 0] - rest  # the head (+x face): compression pushes it back along -x
    faces[:, 0, 0, 0] = ends["total"][:, 0, 0] + rest  # the tail (-x face): pushed along +x
    faces[0] = 0.0
    faces[0, 2, 1, 0], faces[0, 0, 0, 0] = -rest, rest
    write_run(tmp_path / "run", alpha, alpha_dot, xi, faces, steps_per_cycle=10)
    s = outer_face_samples(tmp_path / "run", law, BODY_LENGTH, skip_cycles=1)
    for name in ("head", "tail"):
        assert s[name]["rest"] == pytest.approx(rest)
        np.testing.assert_allclose(s[name]["dem"], s[name]["law"], rtol=1e-9, atol=1e-12)
        assert np.all((s[name]["phi_deg"] >= 0) & (s[name]["phi_deg"] <= 180))
    assert np.mean(s["head"]["dem"]) > rest > np.mean(s["tail"]["dem"])  # the head leads, the tail trails


def test_outer_face_angles_of_a_straight_body_moving_forward(law, tmp_path):
    """alpha = 0, the body moving along +x: the head is pushed straight in (phi = 0), the tail pulled out (180)."""
    n = 4
    alpha, alpha_dot = np.zeros((n, 2)), np.zeros((n, 2))
    xi = np.tile([0.04, 0.0, 0.0], (n, 1))
    write_run(tmp_path / "run", alpha, alpha_dot, xi, np.zeros((n, 3, 6, 3)), steps_per_cycle=10)
    s = outer_face_samples(tmp_path / "run", law, BODY_LENGTH, skip_cycles=0)
    np.testing.assert_allclose(s["head"]["phi_deg"], 0.0, atol=1e-9)
    np.testing.assert_allclose(s["tail"]["phi_deg"], 180.0, atol=1e-9)
    np.testing.assert_allclose(s["head"]["speed"], 0.04, rtol=1e-12)
    assert s["head"]["rest"] is None  # the record does not start at rest
