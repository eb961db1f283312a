"""Net displacement of a gait per cycle, three ways (REFERENCE.md sections 2 and 5):

1. ``rft``: integrate the full nonlinear force balance along the gait (no linearisation): at every instant the
   body velocity xi solves the balance for the current (alpha, alpha_dot);
2. ``connection``: integrate xi = A(alpha) alpha_dot with the (fitted or exact) connection on its grid;
3. ``ccf``: the area integral of the CCF over the region the gait encloses, in the chosen frame.

Each is the final body frame in the starting body frame, (x, y, theta), BL and radians. The first two integrate
g_dot = g xi_hat with a fourth-order Magnus step over the gait phase tau (rate-independence: only the path
matters, so tau stands in for time); they are computed in the middle-link frame and moved to another frame h =
g beta(alpha) exactly, h0^-1 h_T = beta0^-1 (g0^-1 g_T) beta0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swimmer import se2
from swimmer.frames import AverageFrame, Frame, MiddleFrame, displacement_in_frame, in_frame, \
    minimum_perturbation_frame
from swimmer.gaits import Circle, FigureEight, Gait

from .balance import BODY_LINK_LENGTH, Quadrature, solve_body_velocity
from .connection import ConnectionField, connection_for
from .curvature import AreaIntegrator
from .laws import ForceLaw

FRAME_NAMES = ("middle", "average", "optimal")
DEFAULT_GRID = (-2.5, 2.5, 41)
_GAUSS_OFFSETS = np.array([0.5 - np.sqrt(3) / 6, 0.5 + np.sqrt(3) / 6])


def make_frame(name: str, middle_field: ConnectionField | None = None) -> Frame:
    """'middle', 'average' (equal weights) or 'optimal' (minimum perturbation over the field's grid domain)."""
    if name == "middle":
        return MiddleFrame()
    if name == "average":
        return AverageFrame(link_length=BODY_LINK_LENGTH)
    if name == "optimal":
        if middle_field is None:
            raise ValueError("the optimal frame needs a connection field to optimise over")
        return minimum_perturbation_frame(middle_field.alpha1, middle_field.alpha2, middle_field.A)
    raise ValueError(f"unknown frame {name!r}; choose one of {', '.join(FRAME_NAMES)}")


def magnus_nodes(n_steps):
    """The phase step dtau and the two Gauss nodes of each of the cycle's n_steps steps, tau (n_steps, 2)."""
    dtau = 2 * np.pi / n_steps
    tau = (np.arange(n_steps)[:, None] + _GAUSS_OFFSETS[None, :]) * dtau  # (n_steps, 2)
    return tau, dtau


@dataclass
class Motion:
    """One gait cycle in the middle-link frame: poses at the step boundaries and xi at the Magnus nodes."""

    tau: np.ndarray  # (n_steps + 1,)
    poses: np.ndarray  # (n_steps + 1, 3), g0^-1 g(tau)
    tau_nodes: np.ndarray  # (n_steps, 2)
    xi_nodes: np.ndarray  # (n_steps, 2, 3), per unit d tau
    unconverged: int = 0
    max_residual: float = 0.0

    @property
    def net(self):
        return self.poses[-1]


def _motion_from_xi(xi_nodes, tau_nodes, dtau, **report):
    poses = se2.integrate_body_velocity(xi_nodes, dtau)
    tau = np.arange(len(xi_nodes) + 1) * dtau
    return Motion(tau=tau, poses=poses, tau_nodes=tau_nodes, xi_nodes=xi_nodes, **report)


def rft_motions(law: ForceLaw, gaits: list[Gait], n_steps=400, quadrature=Quadrature()) -> list[Motion]:
    """Nonlinear RFT along each gait, all gaits' instants solved in one batch."""
    tau, dtau = magnus_nodes(n_steps)
    alpha = np.stack([g.shape(tau) for g in gaits])  # (G, n, 2, 2)
    alpha_dot = np.stack([g.shape_rate(tau) for g in gaits])
    sol = solve_body_velocity(law, alpha.reshape(-1, 2), alpha_dot.reshape(-1, 2), quadrature)
    xi = sol.xi.reshape(len(gaits), n_steps, 2, 3)
    ok = sol.converged.reshape(len(gaits), -1)
    res = sol.residual.reshape(len(gaits), -1)
    return [_motion_from_xi(xi[k], tau, dtau, unconverged=int((~ok[k]).sum()), max_residual=float(res[k].max()))
            for k in range(len(gaits))]


def connection_motion(middle_field: ConnectionField, gait: Gait, n_steps=400) -> Motion:
    """Integrate xi = A(alpha) alpha_dot along the gait with the middle-frame connection's splines."""
    tau, dtau = magnus_nodes(n_steps)
    alpha = gait.shape(tau)
    middle_field.check_inside(alpha, what=f"the {gait.name} gait")
    A = middle_field.evaluate(alpha)
    xi = np.einsum("...rc,...c->...r", A, gait.shape_rate(tau))
    return _motion_from_xi(xi, tau, dtau)


def motion_in_frame(motion: Motion, gait: Gait, frame: Frame):
    """Poses h0^-1 h(tau) (step boundaries) and body velocities xi'(tau) (Magnus nodes) of frame h = g beta(alpha)
    along the motion (``swimmer.frames.in_frame``)."""
    h, _ = in_frame(frame, gait.shape(motion.tau), poses=motion.poses)
    _, xi = in_frame(frame, gait.shape(motion.tau_nodes), xi=motion.xi_nodes,
                     alpha_dot=gait.shape_rate(motion.tau_nodes))
    return se2.relative(h[0], h), xi


@dataclass
class Prediction:
    rft: np.ndarray
    connection: np.ndarray
    ccf: np.ndarray
    frame: dict
    gait: dict
    law: dict
    rft_unconverged: int = 0
    rft_max_residual: float = 0.0
    motions: dict = field(default_factory=dict, repr=False)

    def as_json(self) -> dict:
        return {"rft": self.rft.tolist(), "connection": self.connection.tolist(), "ccf": self.ccf.tolist()}


class Predictor:
    """Everything needed to predict gaits for one law in one frame: the connection grid, frame, CCF integrator."""

    def __init__(self, law: ForceLaw, frame: str = "middle", grid=DEFAULT_GRID, directions: int = 24,
                 quadrature=Quadrature(), middle_field: ConnectionField | None = None):
        lo, hi, n = grid
        axis = np.linspace(lo, hi, int(n))
        self.law = law
        self.quadrature = quadrature
        self.middle_field = middle_field or connection_for(law, axis, axis, directions, quadrature)
        self.frame = make_frame(frame, self.middle_field)
        self.field = self.middle_field.in_frame(self.frame)
        self.area = AreaIntegrator(self.field)

    def predict_many(self, gaits: list[Gait], n_steps: int = 400) -> list[Prediction]:
        rft = rft_motions(self.law, gaits, n_steps, self.quadrature)
        out = []
        for gait, motion in zip(gaits, rft):
            beta0 = self.frame.beta(gait.shape(0.0))
            conn = connection_motion(self.middle_field, gait, n_steps)
            out.append(Prediction(
                rft=displacement_in_frame(motion.net, beta0),
                connection=displacement_in_frame(conn.net, beta0),
                ccf=self.area.integrate(gait),
                frame=self.frame.describe(), gait=gait.describe(), law=self.law.to_dict(),
                rft_unconverged=motion.unconverged, rft_max_residual=motion.max_residual,
                motions={"rft": motion, "connection": conn}))
        return out

    def predict(self, gait: Gait, n_steps: int = 400) -> Prediction:
        return self.predict_many([gait], n_steps)[0]


def circle_sweep(predictor: Predictor, amplitudes, direction="cw", n_steps=400):
    """Net motion per cycle of circles of the given amplitudes: arrays (n, 3) for rft, connection, ccf."""
    preds = predictor.predict_many([Circle(amplitude=a, direction=direction) for a in amplitudes], n_steps)
    return {k: np.array([getattr(p, k) for p in preds]) for k in ("rft", "connection", "ccf")}


def figure8_sweep(predictor: Predictor, amplitudes, n_steps=400):
    preds = predictor.predict_many([FigureEight(amplitude=a) for a in amplitudes], n_steps)
    return {k: np.array([getattr(p, k) for p in preds]) for k in ("rft", "connection", "ccf")}
