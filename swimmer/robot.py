"""The driven three-link robot: prescribed shape, free pose, Newton-Euler from the wrenches it is given.

The shape alpha(t) follows a gait (``Drive``); the pose of the whole body is free and moves under the total
external wrench on its links (planar by default: x, y, theta free, height and tilt held; optionally the height
moves too). Momentum form of Newton-Euler for a body of prescribed shape:

  mu_w = (p_x, p_y, L_O): linear momentum and angular momentum about the world origin, world frame;
  d mu_w / dt = W = (F_x, F_y, tau_O): the total external force and torque about the world origin;
  in the body frame mu_b = M(alpha) xi + M_alpha(alpha) alpha_dot, with M the locked (composite) inertia and
  M_alpha the shape coupling, so xi = M^-1 (mu_b - M_alpha alpha_dot).

With no external wrench mu_w stays 0 and xi = A_inertial(alpha) alpha_dot, A_inertial = -M^-1 M_alpha: the
momentum-conserving connection (the centre of mass stays put; a closed shape loop may still turn the body).

Time stepping matches the DEM's velocity Verlet (``dem.step``): half kick of mu_w with the last wrench, drift of
the pose with the body velocity at the half step, set the links' poses/twists for the next force evaluation,
the engine's step, then the second half kick with the new wrench. This module knows nothing of the DEM: the
caller passes the wrenches in and takes link poses and twists out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import se2
from .gaits import Gait
from .geometry import Geometry, link_angle_rates, link_angles, link_midpoint_jacobian, link_midpoints

GRAVITY = 9.81


def smoothstep(u):
    """C2 ramp 10u^3 - 15u^4 + 6u^5 on [0, 1] and its derivative."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2


@dataclass(frozen=True)
class Drive:
    """alpha(t): a smooth ramp from the straight shape to the gait's tau = 0 shape, then the gait at frequency f."""

    gait: Gait
    frequency: float  # Hz
    ramp_time: float = 0.0  # s

    def __post_init__(self):
        if not (np.isfinite(self.frequency) and self.frequency > 0):
            raise ValueError(f"drive frequency must be a positive number of Hz, got {self.frequency!r}")
        if not (np.isfinite(self.ramp_time) and self.ramp_time >= 0):
            raise ValueError(f"drive ramp_time must be >= 0 s, got {self.ramp_time!r}")

    @property
    def period(self) -> float:
        return 1.0 / self.frequency

    def phase(self, t):
        """Gait phase tau (unwrapped, 0 at the end of the ramp; negative during it)."""
        return 2 * np.pi * self.frequency * (np.asarray(t, float) - self.ramp_time)

    def shape(self, t):
        t = np.asarray(t, float)
        start = self.gait.shape(0.0)
        if self.ramp_time > 0:
            s, _ = smoothstep(t / self.ramp_time)
            ramp = s[..., None] * start
        else:
            ramp = np.broadcast_to(start, t.shape + (2,))
        return np.where((t < self.ramp_time)[..., None], ramp, self.gait.shape(self.phase(t)))

    def shape_rate(self, t):
        t = np.asarray(t, float)
        start = self.gait.shape(0.0)
        if self.ramp_time > 0:
            _, ds = smoothstep(t / self.ramp_time)
            ramp = (ds / self.ramp_time)[..., None] * start
        else:
            ramp = np.zeros(t.shape + (2,))
        gait = 2 * np.pi * self.frequency * self.gait.shape_rate(self.phase(t))
        return np.where((t < self.ramp_time)[..., None], ramp, gait)


def locked_inertia(geometry: Geometry, alpha):
    """M (..., 3, 3) and M_alpha (..., 3, 2): body-frame momentum = M xi + M_alpha alpha_dot (about the origin).

    Closed form for equal box links of mass m and yaw inertia I with midpoints (x_i, y_i):
    M = sum_i [[m, 0, -m y_i], [0, m, m x_i], [-m y_i, m x_i, I + m (x_i^2 + y_i^2)]];
    M_alpha = sum_i [[m J_i,x], [m J_i,y], [I e_i + m (x_i J_i,y - y_i J_i,x)]] with J_i = d(x_i, y_i)/d alpha and
    e_i the link's angle-rate row (-1, 0), (0, 0), (0, 1).
    """
    alpha = np.asarray(alpha, float)
    L, m, I = geometry.link_length, geometry.link_mass, geometry.link_yaw_inertia
    mid = link_midpoints(alpha, L)
    x, y = mid[..., 0], mid[..., 1]
    jac = link_midpoint_jacobian(alpha, L)
    jx, jy = jac[..., 0, :], jac[..., 1, :]  # (..., 3, 2)
    M = np.zeros(alpha.shape[:-1] + (3, 3))
    M[..., 0, 0] = M[..., 1, 1] = 3 * m
    M[..., 0, 2] = M[..., 2, 0] = -m * y.sum(-1)
    M[..., 1, 2] = M[..., 2, 1] = m * x.sum(-1)
    M[..., 2, 2] = 3 * I + m * (x * x + y * y).sum(-1)
    rates = np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    M_alpha = np.stack([m * jx.sum(-2), m * jy.sum(-2),
                        I * rates.sum(0) + m * (x[..., None] * jy - y[..., None] * jx).sum(-2)], -2)
    return M, M_alpha


def body_momentum(geometry: Geometry, alpha, alpha_dot, xi):
    """(p_x, p_y, L) of the three links in the body frame, L about the body origin (direct sum over links)."""
    L, m, I = geometry.link_length, geometry.link_mass, geometry.link_yaw_inertia
    mid = link_midpoints(alpha, L)
    vel = np.einsum("...ijk,...k->...ij", link_midpoint_jacobian(alpha, L), alpha_dot)
    xi = np.asarray(xi, float)
    vx = xi[..., None, 0] - xi[..., None, 2] * mid[..., 1] + vel[..., 0]
    vy = xi[..., None, 1] + xi[..., None, 2] * mid[..., 0] + vel[..., 1]
    omega = xi[..., None, 2] + link_angle_rates(alpha_dot)
    ang = I * omega + m * (mid[..., 0] * vy - mid[..., 1] * vx)
    return np.stack([m * vx.sum(-1), m * vy.sum(-1), ang.sum(-1)], -1)


def inertial_connection(geometry: Geometry, alpha):
    """A_inertial = -M^-1 M_alpha: the body velocity of a free body in vacuum, xi = A_inertial alpha_dot."""
    M, M_alpha = locked_inertia(geometry, alpha)
    return -np.linalg.solve(M, M_alpha)


def momentum_world_to_body(pose, mu_w):
    """Body-frame momentum (force-like components rotate; the moment moves from the world origin to the body)."""
    x, y, th = pose[..., 0], pose[..., 1], pose[..., 2]
    px, py, L0 = mu_w[..., 0], mu_w[..., 1], mu_w[..., 2]
    c, s = np.cos(th), np.sin(th)
    return np.stack([c * px + s * py, -s * px + c * py, L0 - (x * py - y * px)], -1)


def momentum_body_to_world(pose, mu_b):
    x, y, th = pose[..., 0], pose[..., 1], pose[..., 2]
    c, s = np.cos(th), np.sin(th)
    px, py = c * mu_b[..., 0] - s * mu_b[..., 1], s * mu_b[..., 0] + c * mu_b[..., 1]
    return np.stack([px, py, mu_b[..., 2] + (x * py - y * px)], -1)


@dataclass
class RobotState:
    """Everything that evolves, so that a checkpoint of it resumes exactly."""

    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))  # middle-link frame (x, y, theta), world
    momentum: np.ndarray = field(default_factory=lambda: np.zeros(3))  # mu_w = (p_x, p_y, L about origin)
    height: float = 0.0  # z of the links' centres [m]
    vertical_velocity: float = 0.0
    time: float = 0.0
    xi: np.ndarray = field(default_factory=lambda: np.zeros(3))  # last body velocity (for reports)

    def to_dict(self) -> dict:
        return {"pose": self.pose.copy(), "momentum": self.momentum.copy(), "height": np.float64(self.height),
                "vertical_velocity": np.float64(self.vertical_velocity), "time": np.float64(self.time),
                "xi": self.xi.copy()}

    @classmethod
    def from_dict(cls, d: dict) -> "RobotState":
        return cls(pose=np.array(d["pose"], float), momentum=np.array(d["momentum"], float),
                   height=float(d["height"]), vertical_velocity=float(d["vertical_velocity"]),
                   time=float(d["time"]), xi=np.array(d["xi"], float))


@dataclass(frozen=True)
class Robot:
    """The static robot: geometry, drive, and whether the height is free (gravity acts on it only then)."""

    geometry: Geometry
    drive: Drive
    vertical: bool = False
    gravity: float = GRAVITY
    # shape_terms of the last two times asked for (a step asks for each of its two times twice): no bit changes
    _recent: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def shape_terms(self, t):
        """(alpha, alpha_dot, M, M_alpha) at time t (read-only arrays: they are shared between calls)."""
        key = float(t)
        terms = self._recent.get(key)
        if terms is None:
            alpha, alpha_dot = self.drive.shape(t), self.drive.shape_rate(t)
            terms = (alpha, alpha_dot, *locked_inertia(self.geometry, alpha))
            for a in terms:
                a.flags.writeable = False
            if len(self._recent) >= 2:
                self._recent.pop(next(iter(self._recent)))
            self._recent[key] = terms
        return terms

    def body_velocity(self, pose, t, momentum_w):
        _, alpha_dot, M, M_alpha = self.shape_terms(t)
        mu_b = momentum_world_to_body(pose, momentum_w)
        return np.linalg.solve(M, mu_b - M_alpha @ alpha_dot)

    def kick(self, state: RobotState, wrench_xy_tau, force_z, dt):
        """Half of a velocity-Verlet step for the momentum: mu_w += dt W (call with dt/2)."""
        state.momentum = state.momentum + dt * np.asarray(wrench_xy_tau, float)
        if self.vertical:
            state.vertical_velocity += dt * (force_z / self.geometry.total_mass - self.gravity)

    def drift(self, state: RobotState, dt):
        """Advance the pose over dt with the body velocity at the half step (momentum fixed during the drift)."""
        t_mid = state.time + 0.5 * dt
        guess = se2.compose(state.pose, se2.exp(0.5 * dt * state.xi))
        xi = self.body_velocity(guess, t_mid, state.momentum)
        guess = se2.compose(state.pose, se2.exp(0.5 * dt * xi))  # one fixed-point refinement: second order
        xi = self.body_velocity(guess, t_mid, state.momentum)
        state.pose = se2.compose(state.pose, se2.exp(dt * xi))
        state.xi = xi
        if self.vertical:
            state.height += dt * state.vertical_velocity
        state.time += dt

    def link_frames(self, state: RobotState):
        """World positions (3, 3), rotation matrices (3, 3, 3), linear (3, 3) and angular (3, 3) velocities.

        Velocities are evaluated at the state's time with the current momentum (the half-step momentum when
        called between drift and force evaluation, which is what the particle contacts see).
        """
        t = state.time
        alpha, alpha_dot, _, _ = self.shape_terms(t)
        xi = self.body_velocity(state.pose, t, state.momentum)
        L = self.geometry.link_length
        local = np.concatenate([link_midpoints(alpha, L), link_angles(alpha)[:, None]], -1)
        world = se2.compose(state.pose[None, :], local)  # (3, 3) link centre poses
        vel_body = np.einsum("ijk,k->ij", link_midpoint_jacobian(alpha, L), alpha_dot)
        vx = xi[0] - xi[2] * local[:, 1] + vel_body[:, 0]
        vy = xi[1] + xi[2] * local[:, 0] + vel_body[:, 1]
        c, s = np.cos(state.pose[2]), np.sin(state.pose[2])
        positions = np.c_[world[:, :2], np.full(3, state.height)]
        velocities = np.c_[c * vx - s * vy, s * vx + c * vy, np.full(3, state.vertical_velocity)]
        omega = xi[2] + link_angle_rates(alpha_dot)
        angular = np.c_[np.zeros(3), np.zeros(3), omega]
        cz, sz = np.cos(world[:, 2]), np.sin(world[:, 2])
        rotations = np.zeros((3, 3, 3))
        rotations[:, 0, 0], rotations[:, 0, 1], rotations[:, 1, 0], rotations[:, 1, 1] = cz, -sz, sz, cz
        rotations[:, 2, 2] = 1.0
        return positions, rotations, velocities, angular

    def half_extents(self):
        g = self.geometry
        return np.tile([0.5 * g.link_length, 0.5 * g.link_width, 0.5 * g.link_height], (3, 1))


def planar_wrench(positions, forces, torques):
    """(F_x, F_y, tau_z about the world origin) of per-link forces/torques (world frame, torque about centres)."""
    positions, forces, torques = (np.asarray(a, float) for a in (positions, forces, torques))
    tau = torques[:, 2] + positions[:, 0] * forces[:, 1] - positions[:, 1] * forces[:, 0]
    return np.array([forces[:, 0].sum(), forces[:, 1].sum(), tau.sum()])


def centre_of_mass(robot: Robot, state: RobotState):
    positions, *_ = robot.link_frames(state)
    return positions[:, :2].mean(0)  # equal link masses
