"""End faces in the RFT: the face law, law files v2, and the balance with faces (closed forms and symmetries)."""

import json

import numpy as np
import pytest

from rft_model import balance, connection, laws, predict
from swimmer import gaits
from swimmer.geometry import Geometry, link_angles, link_midpoints

PLASTIC = laws.preset("plastic-6mm")
W, H = 0.028 / 0.441, 0.054 / 0.441  # the paper's faces in BL
LEAD = laws.FaceCoefficients(C_S=3.0, C_F=0.8, C_L=-0.3, gamma=1.2)
TRAIL = laws.FaceCoefficients(C_S=0.7, C_F=0.6, C_L=-0.1, gamma=0.5)  # C_F + C_L equal: continuous at pi/2
FACE = laws.EndFaceMaladen(LEAD, TRAIL, provenance="test")


def with_faces(side=PLASTIC, face=FACE, **kw):
    return laws.LawWithEndFaces(side=side, end_face=face, face_width=W, face_height=H, **kw)


def random_motion(n, seed, lim=2.0):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0, 2 * np.pi, n)
    return rng.uniform(-lim, lim, (n, 2)), np.c_[np.cos(theta), np.sin(theta)]


# ---- the face law --------------------------------------------------------------------------------------------

def test_maladen_face_is_the_maladen_law_of_an_element_across_the_link():
    """Hatton-lab 'head' construction: psi_head = pi/2 - phi, F_perp along the face normal, F_par along the face."""
    side = laws.Maladen(C_S=LEAD.C_S, C_F=LEAD.C_F, C_L=LEAD.C_L, gamma=LEAD.gamma)
    phi = np.linspace(0.0, np.pi / 2, 50)
    assert np.allclose(FACE.normal(phi), side.F_perp(np.pi / 2 - phi))
    assert np.allclose(FACE.tangential(phi), side.F_par(np.pi / 2 - phi))
    # Trailing faces: their own set, with psi_head measured from the backward normal; N < 0 (less than at rest).
    trail = laws.Maladen(C_S=TRAIL.C_S, C_F=TRAIL.C_F, C_L=TRAIL.C_L, gamma=TRAIL.gamma)
    phi_t = np.pi - phi[:-1]
    assert np.allclose(FACE.normal(phi_t), -trail.F_perp(np.pi / 2 - phi[:-1]))
    assert np.allclose(FACE.tangential(phi_t), trail.F_par(np.pi / 2 - phi[:-1]))
    # The vector form agrees with the phi form, at any speed (rate independence), for either sliding sense.
    for speed, sense in ((3.0, 1), (0.01, -1)):
        v_out, v_e = speed * np.cos(phi_t), sense * speed * np.sin(phi_t)
        s_out, s_e = FACE.stress(v_out, v_e)
        assert np.allclose(s_out, -FACE.normal(phi_t))
        assert np.allclose(s_e, -sense * FACE.tangential(phi_t))


def test_face_stress_is_continuous_and_vanishes_at_rest():
    ang = np.linspace(0, 2 * np.pi, 20001)
    s_out, s_e = FACE.stress(np.cos(ang), np.sin(ang))
    assert np.abs(np.diff(s_out)).max() < 1e-2 and np.abs(np.diff(s_e)).max() < 1e-2  # no jumps at pi/2 or 0
    table = tabulate(FACE)
    for law in (FACE, table):
        assert np.allclose(law.stress(np.zeros(3), np.zeros(3), 1e-6), 0.0)


def tabulate(face, n=721):
    phi = np.linspace(0, np.pi, n)
    return laws.EndFaceTabulated(phi=tuple(phi), normal_table=tuple(face.normal(phi)),
                                 tangential_table=tuple(face.tangential(phi)))


def test_bad_face_laws_are_refused():
    with pytest.raises(laws.LawError, match="pi/2"):  # tangential stress jumps between leading and trailing
        laws.EndFaceMaladen(LEAD, laws.FaceCoefficients(0.7, 0.6, 0.0, 0.5))
    with pytest.raises(laws.LawError, match="C_F"):
        laws.EndFaceMaladen(laws.FaceCoefficients(1.0, -0.1, 0.2, 1.0), laws.FaceCoefficients(1.0, -0.1, 0.2, 1.0))
    with pytest.raises(laws.LawError, match="push the body along"):  # a leading face pulled forward
        laws.EndFaceTabulated(phi=(0.0, np.pi), normal_table=(-1.0, 0.0), tangential_table=(0.0, 0.0))
    with pytest.raises(laws.LawError, match="from 0 to pi"):
        laws.EndFaceTabulated(phi=(0.0, np.pi / 2), normal_table=(1.0, 0.0), tangential_table=(0.0, 0.0))
    with pytest.raises(laws.LawError, match="inner_faces"):
        with_faces(inner_faces="open")


# ---- law files -----------------------------------------------------------------------------------------------

def test_law_files_v2_round_trip_and_still_read_v1(tmp_path):
    law = with_faces(name="v2", provenance="test", inner_faces="exposed", length_unit="BL")
    back = laws.load_law(str(laws.write_law(law, tmp_path / "v2.json")))
    assert back == law
    tab = with_faces(face=tabulate(FACE, 19))
    assert laws.load_law(str(laws.write_law(tab, tmp_path / "t.json"))) == tab
    # A v2 file with no 'applied' block is put on the paper's robot, inner faces shielded.
    doc = law.law_dict()
    doc["length_unit"] = "m"
    (tmp_path / "plain.json").write_text(json.dumps(doc))
    plain = laws.load_law(str(tmp_path / "plain.json"))
    g = Geometry()
    assert plain.face_width == pytest.approx(g.link_width / g.body_length)
    assert plain.face_height == pytest.approx(g.link_height / g.body_length)
    assert plain.body_length == pytest.approx(g.body_length) and plain.inner_faces == "shielded"
    # Without an end face a v2 file is its side law; v1 files read as before.
    (tmp_path / "side.json").write_text(json.dumps({"format": "sandswim-law/2", "side": PLASTIC.to_dict()}))
    assert laws.load_law(str(tmp_path / "side.json")) == PLASTIC
    assert laws.load_law(str(laws.write_law(PLASTIC, tmp_path / "v1.json"))) == PLASTIC
    bad = {"no length_unit": ({**doc, "length_unit": None}, "length_unit"),
           "bad face kind": ({**doc, "end_face": {"kind": "spline"}}, "end_face"),
           "side only v2 without side": ({"format": "sandswim-law/2"}, "side"),
           "format": ({**doc, "format": "sandswim-law/3"}, "format")}
    for name, (d, word) in bad.items():
        (tmp_path / "bad.json").write_text(json.dumps(d))
        with pytest.raises(laws.LawError, match=word):
            laws.load_law(str(tmp_path / "bad.json"))


# ---- the balance with faces ----------------------------------------------------------------------------------

def test_straight_body_of_end_faces_only_along_its_axis():
    """Side law zero: the drag is the leading plus the trailing face force, nothing across, no torque."""
    law = with_faces(side=None, body_length=0.441, length_unit="m")
    area = W * H * 0.441
    for U in (1.0, -0.3):
        w = balance.body_wrench(law, np.zeros((1, 2)), np.zeros((1, 2)), np.array([[U, 0.0, 0.0]]))[0]
        lead, trail = FACE.normal(0.0), FACE.normal(np.pi)  # trail < 0
        assert w[0] == pytest.approx(-np.sign(U) * (lead - trail) * area, rel=1e-12)
        assert abs(w[1]) < 1e-14 and abs(w[2]) < 1e-14
    # Sideways: both faces slide along themselves (phi = pi/2): 2 T(pi/2) across, no torque.
    w = balance.body_wrench(law, np.zeros((1, 2)), np.zeros((1, 2)), np.array([[0.0, 1.0, 0.0]]))[0]
    assert w[1] == pytest.approx(-2 * FACE.tangential(np.pi / 2) * area, rel=1e-12)
    assert abs(w[0]) < 1e-14 and abs(w[2]) < 1e-14


def test_pure_rotation_of_the_straight_body_has_no_net_force():
    law = with_faces(side=None)
    w = balance.body_wrench(law, np.zeros((1, 2)), np.zeros((1, 2)), np.array([[0.0, 0.0, 1.0]]))[0]
    assert abs(w[0]) < 1e-13 and abs(w[1]) < 1e-13
    # The torque: an independent fine midpoint sum of the stress over both outer faces (at x = +-1/2 BL).
    eta = (np.arange(20000) + 0.5) / 20000 * W - W / 2
    torque = 0.0
    for sign in (1.0, -1.0):  # front face (outward +x) and back face (outward -x)
        x, y = sign * 0.5, eta
        vx, vy = -y, x  # omega = 1 about the origin
        n_out, e = np.array([sign, 0.0]), np.array([0.0, 1.0])
        s_out, s_e = FACE.stress(vx * n_out[0] + vy * n_out[1], vx * e[0] + vy * e[1])
        fx, fy = s_out * n_out[0] + s_e * e[0], s_out * n_out[1] + s_e * e[1]
        torque += ((x * fy - y * fx) * H * (W / eta.size)).sum()
    assert w[2] == pytest.approx(torque, rel=1e-6)
    assert w[2] < 0


@pytest.mark.parametrize("inner", ["shielded", "exposed"])
def test_mirror_symmetries(inner):
    """Front-back mirror: (a1, a2) -> (a2, a1) gives xi -> (-x, y, -theta); up-down: alpha -> -alpha, (x, -y, -theta)."""
    law = with_faces(inner_faces=inner)
    alpha, alpha_dot = random_motion(40, 1)
    base = balance.solve_body_velocity(law, alpha, alpha_dot)
    swap = balance.solve_body_velocity(law, alpha[:, ::-1], alpha_dot[:, ::-1])
    flip = balance.solve_body_velocity(law, -alpha, -alpha_dot)
    assert base.converged.all() and swap.converged.all() and flip.converged.all()
    assert np.allclose(swap.xi, base.xi * [-1, 1, -1], atol=1e-8)
    assert np.allclose(flip.xi, base.xi * [1, -1, -1], atol=1e-8)
    field = connection.fit_connection(law, np.array([-0.1, 0.0, 0.1]), np.array([-0.1, 0.0, 0.1]), directions=12)
    A0 = field.A[1, 1]
    assert np.allclose(A0[0], 0.0, atol=1e-9)
    assert A0[1, 0] == pytest.approx(A0[1, 1], abs=1e-9) and A0[2, 0] == pytest.approx(-A0[2, 1], abs=1e-9)


@pytest.mark.parametrize("inner", ["shielded", "exposed"])
def test_zero_end_face_law_is_the_side_only_model_bitwise(inner):
    zero = laws.EndFaceTabulated(phi=(0.0, np.pi), normal_table=(0.0, 0.0), tangential_table=(0.0, 0.0))
    law = with_faces(face=zero, inner_faces=inner)
    alpha, alpha_dot = random_motion(60, 2, 2.5)
    a = balance.solve_body_velocity(PLASTIC, alpha, alpha_dot)
    b = balance.solve_body_velocity(law, alpha, alpha_dot)
    assert np.array_equal(a.xi, b.xi)
    axis = np.linspace(-1, 1, 5)
    fa, fb = (connection.fit_connection(x, axis, axis, directions=8) for x in (PLASTIC, law))
    assert np.array_equal(fa.A, fb.A) and np.array_equal(fa.r2, fb.r2)


def test_end_faces_are_rate_independent_and_odd_only_if_leading_equals_trailing():
    law = with_faces(inner_faces="exposed")
    alpha, alpha_dot = random_motion(60, 3)
    base = balance.solve_body_velocity(law, alpha, alpha_dot)
    assert base.converged.all()
    for lam in (0.01, 7.0):
        scaled = balance.solve_body_velocity(law, alpha, lam * alpha_dot)
        assert np.allclose(scaled.xi, lam * base.xi, atol=1e-8 * lam)
    # Reversing the motion turns leading faces into trailing ones: not odd unless the two laws are the same.
    assert not law.odd
    assert np.abs(balance.solve_body_velocity(law, alpha, -alpha_dot).xi + base.xi).max() > 1e-3
    sym = with_faces(face=laws.EndFaceMaladen(LEAD, LEAD), inner_faces="exposed")
    assert sym.odd and tabulate(laws.EndFaceMaladen(LEAD, LEAD)).odd and not tabulate(FACE).odd
    xi_sym = balance.solve_body_velocity(sym, alpha, alpha_dot).xi
    assert np.allclose(balance.solve_body_velocity(sym, alpha, -alpha_dot).xi, -xi_sym, atol=1e-8)
    # The faces matter: the same motion without them is different.
    side_only = balance.solve_body_velocity(PLASTIC, alpha, alpha_dot)
    assert np.abs(side_only.xi - base.xi).max() > 1e-3


def test_tabulated_face_law_reproduces_the_fitted_form_it_samples():
    alpha, alpha_dot = random_motion(30, 4)
    a, b = (balance.solve_body_velocity(with_faces(face=f, inner_faces="exposed"), alpha, alpha_dot).xi
            for f in (FACE, tabulate(FACE)))
    assert np.abs(a - b).max() < 1e-4 * np.abs(a).max()


def test_exposed_halves_are_outside_the_neighbouring_box():
    """Geometry of the 'exposed' choice: the weighted half of each inner face lies outside its neighbour's box, the
    other half inside (checked with the links' positions, not with the weights' own rule)."""
    law = with_faces(inner_faces="exposed")
    L = balance.BODY_LINK_LENGTH
    for alpha in ([0.6, -0.9], [-1.2, 0.4]):
        alpha = np.array(alpha)
        weights = balance.face_weights(law, alpha)
        mid, phi = link_midpoints(alpha, L), link_angles(alpha)
        t = np.stack([np.cos(phi), np.sin(phi)], -1)
        n = np.stack([-t[:, 1], t[:, 0]], -1)
        for k, (link, sign, joint) in enumerate(balance.END_FACES[2:], start=2):
            other = link + int(sign)  # the neighbour across this joint
            centre = mid[link] + sign * 0.5 * L * t[link]
            for half, eta in ((0, -W / 4), (1, W / 4)):
                p = centre + eta * n[link] - mid[other]
                inside = abs(p @ t[other]) < L / 2 and abs(p @ n[other]) < W / 2
                assert (weights[k, half] > 0) == (not inside)
            assert weights[k].max() == pytest.approx(law.exposure(alpha[joint]))
    assert np.all(balance.face_weights(law, np.zeros(2))[2:] == 0)
    assert law.exposure(1.0) == 1.0 and law.exposure(0.0) == 0.0 and 0 < law.exposure(0.5) < 1


def test_connection_frames_and_predictions_work_with_end_faces():
    law = with_faces(inner_faces="exposed")
    axis = np.linspace(-1.5, 1.5, 13)
    pred = predict.Predictor(law, "optimal", grid=(-1.5, 1.5, 13), directions=12)
    assert pred.middle_field.n_unconverged == 0 and np.all(np.isfinite(pred.field.A))
    assert pred.middle_field.law["format"] == "sandswim-law/2"
    p = pred.predict(gaits.Circle(0.5, direction="cw"), 200)
    assert p.rft_unconverged == 0
    for key in ("rft", "connection", "ccf"):
        assert getattr(p, key)[0] > 0  # a clockwise circle moves forward
    # For a small circle the CCF area integral agrees with integrating the same connection (Stokes, to
    # second order); the nonlinear RFT need not (REFERENCE.md section 7), so it is not compared here.
    assert p.ccf[0] == pytest.approx(p.connection[0], rel=0.02)
    assert axis.size == pred.middle_field.alpha1.size


def test_face_quadrature_and_regularisation_do_not_matter():
    from dataclasses import replace

    alpha, alpha_dot = random_motion(200, 9, 2.5)
    for inner in ("shielded", "exposed"):
        law = with_faces(inner_faces=inner)
        base = balance.solve_body_velocity(law, alpha, alpha_dot).xi
        scale = np.abs(base).max()
        fine = balance.solve_body_velocity(replace(law, face_nodes=24), alpha, alpha_dot).xi
        sharp = balance.solve_body_velocity(law, alpha, alpha_dot, balance.Quadrature(regularisation=1e-6)).xi
        assert np.abs(fine - base).max() / scale < 2e-3  # measured 2e-5 (shielded), 8e-4 (exposed)
        assert np.abs(sharp - base).max() / scale < 2e-3  # measured 7e-4, 5e-4 (the side law alone: < 2e-3)


def test_calibration_recovers_a_face_law_from_per_face_data():
    from rft_model import calibrate

    psi = np.deg2rad(np.arange(0.0, 91.0, 15.0))
    phi = np.concatenate([psi, np.pi - psi])  # leading and trailing faces of a link dragged at psi
    law, r2 = calibrate.fit_end_face(phi, FACE.normal(phi), FACE.tangential(phi), provenance="synthetic")
    for got, want in ((law.leading, LEAD), (law.trailing, TRAIL)):
        for k in ("C_S", "C_F", "C_L", "gamma"):
            assert getattr(got, k) == pytest.approx(getattr(want, k), rel=1e-5)
    assert r2["normal"] > 0.999999 and r2["tangential"] > 0.999999
    table = calibrate.end_face_table(phi, FACE.normal(phi), FACE.tangential(phi))
    assert len(table.phi) == 13  # the two faces at psi = 90 deg share phi = pi/2
    assert np.allclose(table.normal(phi), FACE.normal(phi)) and not table.odd
    with pytest.raises(ValueError, match="phi > pi/2"):
        calibrate.fit_end_face(psi, FACE.normal(psi), FACE.tangential(psi))
