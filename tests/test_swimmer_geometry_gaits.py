"""Three-link geometry, kinematics and the gait library."""

import numpy as np
import pytest

from swimmer import geometry, gaits
from swimmer.geometry import Geometry


def test_links_meet_at_the_joints():
    rng = np.random.default_rng(1)
    alpha = rng.uniform(-2.5, 2.5, size=(50, 2))
    ends = geometry.link_end_points(alpha, 1 / 3)  # (M, 3 links, rear/front, xy)
    joints = geometry.joint_positions(alpha, 1 / 3)
    assert np.allclose(ends[:, 0, 1], joints[:, 0])  # back link's front end = back joint
    assert np.allclose(ends[:, 1, 0], joints[:, 0])
    assert np.allclose(ends[:, 1, 1], joints[:, 1])
    assert np.allclose(ends[:, 2, 0], joints[:, 1])


def test_midpoint_jacobian_matches_finite_differences():
    alpha = np.array([0.7, -1.2])
    jac = geometry.link_midpoint_jacobian(alpha, 0.4)
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (geometry.link_midpoints(alpha + e, 0.4) - geometry.link_midpoints(alpha - e, 0.4)) / (2 * h)
        assert np.allclose(jac[..., j], fd, atol=1e-9)


def test_world_link_poses_follow_body_pose():
    g = np.array([1.0, -2.0, 0.5])
    poses = geometry.link_poses(g, np.array([0.0, 0.0]), 1 / 3)
    direction = np.array([np.cos(0.5), np.sin(0.5)])
    assert np.allclose(poses[1, :2], g[:2])
    assert np.allclose(poses[2, :2], g[:2] + direction / 3)
    assert np.allclose(poses[:, 2], 0.5)


def test_outer_links_clearance():
    geo = Geometry()
    assert geometry.outer_links_clearance(np.array([0.0, 0.0]), geo) == pytest.approx(geo.link_length, rel=1e-9)
    # A tight 'C' folds the back and front links onto each other.
    assert geometry.outer_links_clearance(np.array([2.9, 2.9]), geo) < 0
    assert geometry.outer_links_clearance(np.array([1.0, 1.0]), geo) > 0


def test_geometry_rejects_bad_sizes():
    with pytest.raises(ValueError, match="link_width"):
        Geometry(link_width=-1.0)
    assert Geometry().normalised().link_length == pytest.approx(1 / 3)


@pytest.mark.parametrize("gait", [gaits.Circle(0.8, centre=(0.2, -0.1), direction="cw", phase=0.3),
                                  gaits.Circle(1.0), gaits.FigureEight(0.6), gaits.butterfly(),
                                  gaits.Sampled(samples=tuple(map(tuple, gaits.Circle(0.5).shape(
                                      np.linspace(0, 2 * np.pi, 64, endpoint=False)))))])
def test_gaits_are_closed_and_rates_are_derivatives(gait):
    tau = np.linspace(0.1, 6.0, 50)
    h = 1e-6
    fd = (gait.shape(tau + h) - gait.shape(tau - h)) / (2 * h)
    assert np.allclose(gait.shape_rate(tau), fd, atol=1e-6)
    assert np.allclose(gait.shape(0.0), gait.shape(2 * np.pi), atol=1e-12)


def test_circle_conventions():
    ccw, cw = gaits.Circle(1.0, direction="ccw"), gaits.Circle(1.0, direction="cw")
    assert np.allclose(ccw.shape(0.0), [1, 0]) and np.allclose(ccw.shape(np.pi / 2), [0, 1])
    assert np.allclose(cw.shape(0.0), [0, 1]) and np.allclose(cw.shape(np.pi / 2), [1, 0])
    # Signed area (shoelace): positive for ccw.
    t = np.linspace(0, 2 * np.pi, 1000, endpoint=False)
    for g, sign in ((ccw, 1), (cw, -1)):
        a = g.shape(t)
        area = 0.5 * np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1])
        assert area == pytest.approx(sign * np.pi, rel=1e-4)


def test_figure_eight_lobes_have_opposite_sense_along_the_diagonal():
    g = gaits.FigureEight(0.5)
    t = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    a = g.shape(t)
    first, second = a[t < np.pi], a[t >= np.pi]
    signed = [0.5 * np.sum(x[:-1, 0] * x[1:, 1] - x[1:, 0] * x[:-1, 1]) for x in (first, second)]
    assert signed[0] * signed[1] < 0
    assert abs(signed[0]) == pytest.approx(abs(signed[1]), rel=1e-2)
    # Lobes lie along alpha1 = alpha2.
    lobe_centres = [x.mean(0) for x in (first, second)]
    for c in lobe_centres:
        assert c[0] == pytest.approx(c[1], abs=1e-3)


def test_butterfly_coefficients():
    b = gaits.butterfly()
    tau = np.array([0.0, 1.0])
    n = np.arange(6)
    A = np.array([0, 1.0908, 0, -0.2508, 0, -0.18])
    B = np.array([0, 1.052, 0, 0.0859, 0, 0])
    expected1 = [np.sum(A * np.cos(n * (t + np.pi)) + B * np.sin(n * (t + np.pi))) for t in tau]
    expected2 = [np.sum(A * np.cos(n * (t + np.pi)) - B * np.sin(n * (t + np.pi))) for t in tau]
    assert np.allclose(b.shape(tau)[:, 0], expected1)
    assert np.allclose(b.shape(tau)[:, 1], expected2)


def test_bad_gaits_are_refused(tmp_path):
    with pytest.raises(ValueError, match="allowed range"):
        gaits.Circle(3.5)
    with pytest.raises(ValueError, match="amplitude"):
        gaits.FigureEight(-1)
    with pytest.raises(ValueError, match="direction"):
        gaits.Circle(1.0, direction="sideways")
    bad = tmp_path / "g.csv"
    bad.write_text("1,2,3\n4,5,6\n")
    with pytest.raises(ValueError, match="two columns"):
        gaits.Sampled.from_csv(bad)
    good = tmp_path / "c.csv"
    t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    np.savetxt(good, np.c_[np.cos(t), np.sin(t)], delimiter=",")
    assert np.allclose(gaits.Sampled.from_csv(good).shape(np.pi / 2), [0, 1], atol=1e-3)
