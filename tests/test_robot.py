"""The driven robot in vacuum: momentum conservation and the inertial connection."""

import numpy as np
import pytest

from swimmer import gaits, se2
from swimmer.geometry import Geometry
from swimmer.robot import Drive, Robot, RobotState, centre_of_mass, inertial_connection, locked_inertia, \
    planar_wrench

GEO = Geometry()


def run_vacuum(robot, t_end, dt):
    state = RobotState()
    for _ in range(int(round(t_end / dt))):
        robot.kick(state, np.zeros(3), 0.0, 0.5 * dt)
        robot.drift(state, dt)
        robot.kick(state, np.zeros(3), 0.0, 0.5 * dt)
    return state


def test_locked_inertia_closed_form_matches_direct_momentum_sums():
    from swimmer.robot import body_momentum
    rng = np.random.default_rng(2)
    alpha, alpha_dot, xi = rng.normal(size=(3, 10, 3))[..., :3]
    alpha, alpha_dot = alpha[:, :2], alpha_dot[:, :2]
    M, M_alpha = locked_inertia(GEO, alpha)
    direct = body_momentum(GEO, alpha, alpha_dot, xi)
    assert np.allclose(np.einsum("...ij,...j->...i", M, xi) + np.einsum("...ij,...j->...i", M_alpha, alpha_dot),
                       direct, atol=1e-14)


def test_locked_inertia_is_symmetric_positive_and_matches_point_masses():
    M, _ = locked_inertia(GEO, np.array([0.4, -0.9]))
    assert np.allclose(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    M0, _ = locked_inertia(GEO, np.zeros(2))
    m, L = GEO.link_mass, GEO.link_length
    assert M0[0, 0] == pytest.approx(3 * m)
    assert M0[2, 2] == pytest.approx(3 * GEO.link_yaw_inertia + 2 * m * L**2)


def test_vacuum_centre_of_mass_stays_and_loop_turns_as_inertial_connection_predicts():
    gait = gaits.Circle(0.8, centre=(0.3, 0.2), direction="ccw")
    drive = Drive(gait=gait, frequency=1.0)
    robot = Robot(GEO, drive)
    start = RobotState()
    com0 = centre_of_mass(robot, start)
    state = run_vacuum(robot, 1.0, 1e-3)
    assert np.allclose(centre_of_mass(robot, state), com0, atol=1e-6)
    assert np.allclose(state.momentum, 0.0)
    # Independent prediction: integrate xi = A_inertial(alpha) alpha_dot with the fourth-order Magnus rule.
    n = 400
    tau = (np.arange(n)[:, None] + np.array([0.5 - np.sqrt(3) / 6, 0.5 + np.sqrt(3) / 6])) * (2 * np.pi / n)
    xi = np.einsum("...rc,...c->...r", inertial_connection(GEO, gait.shape(tau)), gait.shape_rate(tau))
    expected = se2.integrate_body_velocity(xi, 2 * np.pi / n)[-1]
    assert abs(expected[2]) > 1e-3  # the loop does turn the body
    assert np.allclose(state.pose, expected, atol=2e-6)


def test_external_force_changes_momentum_and_moves_centre_of_mass():
    drive = Drive(gait=gaits.Circle(0.5), frequency=1.0)
    robot = Robot(GEO, drive)
    state = RobotState()
    force = np.array([0.56, 0.0, 0.0])  # 1 m/s^2 on 0.56 kg
    com0 = centre_of_mass(robot, state)
    dt = 1e-3
    for _ in range(1000):
        robot.kick(state, force, 0.0, 0.5 * dt)
        robot.drift(state, dt)
        robot.kick(state, force, 0.0, 0.5 * dt)
    com = centre_of_mass(robot, state)
    assert com[0] - com0[0] == pytest.approx(0.5, rel=1e-4)  # x = a t^2 / 2
    assert com[1] - com0[1] == pytest.approx(0.0, abs=1e-6)


def test_link_frames_are_consistent_with_pose_derivatives():
    drive = Drive(gait=gaits.FigureEight(0.6), frequency=0.5, ramp_time=0.2)
    robot = Robot(GEO, drive)
    state = RobotState(pose=np.array([0.1, -0.2, 0.3]), momentum=np.array([0.01, 0.02, 0.003]), time=0.7)
    pos, rot, vel, ang = robot.link_frames(state)
    h = 1e-6
    later = RobotState(pose=state.pose.copy(), momentum=state.momentum.copy(), time=state.time, xi=state.xi)
    robot.drift(later, h)
    pos2, rot2, *_ = robot.link_frames(later)
    assert np.allclose((pos2 - pos) / h, vel, atol=1e-4)
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    yaw2 = np.arctan2(rot2[:, 1, 0], rot2[:, 0, 0])
    assert np.allclose((yaw2 - yaw) / h, ang[:, 2], atol=1e-4)
    assert np.allclose(rot @ np.swapaxes(rot, 1, 2), np.eye(3))


def test_ramp_is_smooth_and_reaches_the_gait_start():
    gait = gaits.Circle(1.0, direction="cw")
    drive = Drive(gait=gait, frequency=0.5, ramp_time=0.4)
    assert np.allclose(drive.shape(0.0), 0.0)
    assert np.allclose(drive.shape(0.4), gait.shape(0.0))
    assert np.allclose(drive.shape(0.4 + 2.0), gait.shape(0.0))  # one period later
    t = np.linspace(0.01, 0.39, 50)
    fd = (drive.shape(t + 1e-6) - drive.shape(t - 1e-6)) / 2e-6
    assert np.allclose(drive.shape_rate(t), fd, atol=1e-5)
    with pytest.raises(ValueError, match="frequency"):
        Drive(gait=gait, frequency=0.0)


def test_planar_wrench_moment_about_origin():
    w = planar_wrench(np.array([[1.0, 0, 0], [0, 0, 0], [0, 0, 0]]), np.array([[0, 2.0, 0], [0, 0, 0], [1, 0, 0]]),
                      np.array([[0, 0, 0.5], [0, 0, 0], [0, 0, 0]]))
    assert np.allclose(w, [1.0, 2.0, 2.5])


def test_shape_terms_are_the_drive_and_inertia_at_that_time_kept_for_two_times():
    """Robot.shape_terms: a step asks for each of its two times twice; the kept arrays are the fresh ones' bits."""
    geo = Geometry(link_length=0.05, link_width=0.024, link_height=0.024, total_mass=0.1)
    robot = Robot(geometry=geo, drive=Drive(gait=gaits.Circle(amplitude=1.0), frequency=2.0, ramp_time=0.1))
    for t in (0.05, 0.3, 0.05, 0.3, 0.7):  # during the ramp and after it
        alpha, alpha_dot, M, M_alpha = robot.shape_terms(t)
        fresh = (robot.drive.shape(t), robot.drive.shape_rate(t), *locked_inertia(geo, robot.drive.shape(t)))
        for kept, new in zip((alpha, alpha_dot, M, M_alpha), fresh):
            assert np.array_equal(kept, new) and not kept.flags.writeable
        assert len(robot._recent) <= 2
    assert list(robot._recent) == [0.3, 0.7]
    assert robot == Robot(geometry=geo, drive=robot.drive)  # the cache is not part of the robot's identity
