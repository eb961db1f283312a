"""RFT with force build-up over travel (rft_model.mobilization): closed forms, homogeneity, and its s0 = 0 limit
against the batched nonlinear RFT of rft_model.predict (an independent code path)."""

import numpy as np
import pytest

from rft_model import balance, laws, mobilization, predict
from swimmer import gaits

PLASTIC = laws.preset("plastic-6mm")
W, H = 0.028 / 0.441, 0.054 / 0.441  # the paper's faces in BL
FACE = laws.EndFaceMaladen(laws.FaceCoefficients(C_S=3.0, C_F=0.8, C_L=-0.3, gamma=1.2),
                           laws.FaceCoefficients(C_S=0.7, C_F=0.6, C_L=-0.1, gamma=0.5), provenance="test")
WITH_FACES = laws.LawWithEndFaces(side=PLASTIC, end_face=FACE, face_width=W, face_height=H)


def test_mobilized_fraction_closed_form():
    s0 = 0.01
    assert mobilization.mobilized_fraction(0.0, s0) == 0.0
    assert mobilization.mobilized_fraction(s0 * np.log(2), s0) == pytest.approx(0.5, rel=1e-12)
    assert mobilization.mobilized_fraction(s0 * np.log(10), s0) == pytest.approx(0.9, rel=1e-12)
    assert np.all(mobilization.mobilized_fraction(np.array([0.0, 1.0]), 0.0) == 1.0)  # s0 = 0: plain RFT


def test_travel_accumulates_and_restarts_at_a_reversal():
    v = np.array([[0.3, 0.4]])  # speed 0.5
    s = mobilization.advance_travel(np.array([0.2]), v, v, 0.1)
    assert s == pytest.approx([0.25])
    turned = np.array([[-0.4, 0.3]])  # 90 degrees: not reversed (v . v_prev = 0)
    assert mobilization.advance_travel(s, v, turned, 0.1) == pytest.approx([0.3])
    back = np.array([[-0.3, -0.4]])  # reversed: the travel starts again from this step's own
    assert mobilization.advance_travel(s, v, back, 0.1) == pytest.approx([0.05])


def test_element_and_face_velocities_of_a_rigid_link():
    a, b, omega = np.array([[0.1, 0.2, 0.3]]), np.array([[-0.5, 0.0, 0.5]]), np.array([[1.0, -2.0, 3.0]])
    side, face = mobilization.element_velocities(a, b, omega, 4)
    s = balance.element_positions(4)
    assert np.allclose(side[0, 2, :, 0], 0.3) and np.allclose(side[0, 2, :, 1], 0.5 + 3.0 * s)
    L = balance.BODY_LINK_LENGTH
    assert np.allclose(face[0, 0], [0.1, -0.5 - 1.0 * L / 2])  # back face of link 1: s = -L/2
    assert np.allclose(face[0, 1], [0.3, 0.5 + 3.0 * L / 2])  # front face of link 3: s = +L/2


def test_uniform_scale_scales_the_wrench_and_zero_faces_leave_the_side_law():
    rng = np.random.default_rng(3)
    alpha, alpha_dot, xi = rng.uniform(-1.5, 1.5, (5, 2)), rng.normal(size=(5, 2)), rng.normal(size=(5, 3))
    quad = balance.Quadrature(method="midpoint", elements_per_link=50)
    plain = balance.body_wrench(WITH_FACES, alpha, alpha_dot, xi, quad)
    ones = balance.body_wrench(WITH_FACES, alpha, alpha_dot, xi, quad, element_scale=np.ones((5, 3, 50)),
                               face_scale=np.ones((5, 6)))
    assert np.allclose(ones, plain, rtol=1e-13, atol=0)
    half = balance.body_wrench(WITH_FACES, alpha, alpha_dot, xi, quad, element_scale=np.full((5, 3, 50), 0.5),
                               face_scale=np.full((5, 6), 0.5))
    assert np.allclose(half, 0.5 * plain, rtol=1e-13, atol=1e-15)  # the force law is homogeneous in the scale
    no_faces = balance.body_wrench(WITH_FACES, alpha, alpha_dot, xi, quad, face_scale=np.zeros((5, 6)))
    side = balance.body_wrench(PLASTIC, alpha, alpha_dot, xi, quad)
    assert np.allclose(no_faces, side, rtol=1e-12, atol=1e-15)


def test_no_build_up_is_plain_nonlinear_rft():
    """s0 = 0: every element at its steady force from the start; the time-stepped, warm-started solve must give
    the batched solve's displacement (the same midpoint quadrature), for a circle and a figure-eight."""
    steps, n_el = 48, 12
    gs = [gaits.Circle(amplitude=1.0, direction="cw"), gaits.FigureEight(amplitude=0.8)]
    got = mobilization.mobilized_motions(WITH_FACES, gs, [0.0], n_steps=steps, cycles=1, elements_per_link=n_el)
    ref = predict.rft_motions(WITH_FACES, gs, steps, balance.Quadrature(method="midpoint", elements_per_link=n_el))
    assert got.unconverged == 0
    for g, r in enumerate(ref):
        assert np.allclose(got.net[g, 0], r.net, rtol=1e-7, atol=1e-9)
    assert np.all(got.side_fraction == 1.0) and np.all(got.outer_face_fraction == 1.0)


def test_build_up_lowers_the_mobilised_share_as_s0_grows():
    gs = [gaits.Circle(amplitude=0.5, direction="cw")]
    got = mobilization.mobilized_motions(WITH_FACES, gs, [0.0, 0.005, 0.05], n_steps=40, cycles=2,
                                         elements_per_link=8)
    assert got.side_fraction[0, 0] == 1.0
    assert 1.0 > got.side_fraction[0, 1] > got.side_fraction[0, 2] > 0.0
    assert np.all(np.isfinite(got.net))


@pytest.mark.parametrize("bad", [[-0.01], [np.nan]])
def test_bad_build_up_lengths_are_refused(bad):
    with pytest.raises(ValueError, match="build_up_lengths"):
        mobilization.mobilized_motions(PLASTIC, [gaits.Circle(amplitude=1.0)], bad)
