"""RFT with the force's build-up over travel: a hypothesis test for where rate-independent RFT misses.

Plain RFT gives every element its steady force at once. A DEM link dragged from rest needs travel to get there
(the calibration's ``mobilization``: 90 % of the steady force after 6-18 mm at 4 cm/s), and in a swim an element
starts again each time its motion reverses. This module adds that lag and nothing else, as a one-parameter model:

    f_element = m(s) f_law(v_element),   m(s) = 1 - exp(-s / s0)                      (s0 = 0: m = 1, plain RFT)

where s is the element's travel since its velocity last reversed (turned by more than 90 degrees within one step
of the gait: v_prev . v_now < 0) and s0 the build-up length (exponential: s50 = s0 ln 2, s90 = s0 ln 10). Side
elements are the midpoint quadrature's (``elements_per_link`` per link), each end face is one element moving
with its centre. The swimmer is still free and inertia-less; at each step of the gait phase tau the balance is
solved with the current factors (explicit in m), the travels advanced by the element speeds over the step, and
the body moves by the 4th-order Magnus step (rft_model.predict). The gait is repeated ``cycles`` times from rest
(s = 0 everywhere) and the last cycle is the displacement per cycle. It is not a calibrated law: the DEM's
force after a reversal is not a fresh drag from rest, so the model brackets, with s0 over the measured range,
how much of the miss a build-up of that size could make.

Rate independence holds (s and s0 are lengths, tau stands in for time), and a uniform factor changes nothing
(the balance is homogeneous in the force), so a miss the model makes comes from where along the body and when
in the cycle the factor is low.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swimmer import se2
from swimmer.frames import Frame, MiddleFrame, displacement_in_frame
from swimmer.gaits import Gait

from .balance import BODY_LINK_LENGTH, END_FACES, Quadrature, element_positions, link_motion, solve_body_velocity
from .laws import ForceLaw, LawWithEndFaces
from .predict import magnus_nodes


def mobilized_fraction(travel, build_up_length):
    """m(s) = 1 - exp(-s / s0): the share of the steady force an element has after travel s since its last
    reversal; s0 = 0 gives 1 (plain RFT). Lengths in the same unit (here BL)."""
    travel = np.asarray(travel, float)
    s0 = np.asarray(build_up_length, float)
    with np.errstate(divide="ignore"):
        return np.where(s0 > 0, -np.expm1(-travel / np.where(s0 > 0, s0, 1.0)), 1.0)


def advance_travel(travel, v_prev, v_now, dtau):
    """Travel since the last reversal after one step: |v| dtau where v_now . v_prev < 0 (the motion reversed),
    else travel + |v| dtau. Velocities (..., 2) per unit tau, travel (...)."""
    step = np.linalg.norm(v_now, axis=-1) * dtau
    reversed_ = np.einsum("...k,...k->...", v_prev, v_now) < 0
    return np.where(reversed_, step, travel + step)


def element_velocities(a, b, omega, n_el, link_length=BODY_LINK_LENGTH):
    """Velocities (v_t, v_n) of the side elements, shape (..., 3, n_el, 2), and of the end faces' centres,
    (..., 6, 2), in each link's axes, from the links' (a, b, omega) of rft_model.balance.link_motion."""
    s = element_positions(n_el, link_length)
    side = np.stack([np.broadcast_to(a[..., None], a.shape + (n_el,)), b[..., None] + omega[..., None] * s], -1)
    links = np.array([f[0] for f in END_FACES])
    sign = np.array([f[1] for f in END_FACES])
    face = np.stack([a[..., links], b[..., links] + omega[..., links] * sign * 0.5 * link_length], -1)
    return side, face


@dataclass
class MobilizedMotion:
    """Per gait and build-up length: the last cycle's net motion (x, y, theta) in the frame, (G, S, 3); the
    mean mobilised fraction of the side elements and of the two outer faces over that cycle, (G, S); solver
    points that did not converge."""

    net: np.ndarray
    build_up_lengths: np.ndarray
    side_fraction: np.ndarray
    outer_face_fraction: np.ndarray
    unconverged: int
    max_residual: float


def mobilized_motions(law: ForceLaw, gaits: list[Gait], build_up_lengths, frame: Frame = MiddleFrame(),
                      n_steps: int = 200, cycles: int = 3, elements_per_link: int = 60,
                      quadrature: Quadrature = Quadrature()) -> MobilizedMotion:
    """RFT with build-up over travel for every gait and build-up length s0 [BL] at once (module docstring).

    The balance is solved at the two Magnus nodes of each step for all (gait, s0) pairs in one batch; the
    side law is integrated by the midpoint rule with ``elements_per_link`` elements (also at s0 = 0, which is
    then plain nonlinear RFT with that quadrature)."""
    s0 = np.asarray(build_up_lengths, float).ravel()
    if not np.all(np.isfinite(s0)) or np.any(s0 < 0):
        raise ValueError(f"build_up_lengths must be finite lengths >= 0 (BL), got {s0.tolist()}")
    if n_steps < 8 or cycles < 1 or elements_per_link < 1:
        raise ValueError("n_steps must be >= 8, cycles >= 1 and elements_per_link >= 1")
    G, S, n = len(gaits), len(s0), elements_per_link
    tau, dtau = magnus_nodes(n_steps)  # (n_steps, 2)
    alpha = np.stack([g.shape(tau) for g in gaits])  # (G, n_steps, 2 nodes, 2)
    alpha_dot = np.stack([g.shape_rate(tau) for g in gaits])
    has_faces = isinstance(law, LawWithEndFaces) and law.end_face is not None
    side_travel, face_travel = np.zeros((G, S, 3, n)), np.zeros((G, S, 6))
    side_prev, face_prev = np.zeros((G, S, 3, n, 2)), np.zeros((G, S, 6, 2))
    xi = None
    last = np.empty((n_steps, G, S, 2, 3))
    side_sum, face_sum = np.zeros((G, S)), np.zeros((G, S))
    unconverged, worst = 0, 0.0
    for cycle in range(cycles):
        for k in range(n_steps):
            a_k = np.broadcast_to(alpha[:, None, k], (G, S, 2, 2)).reshape(-1, 2)
            ad_k = np.broadcast_to(alpha_dot[:, None, k], (G, S, 2, 2)).reshape(-1, 2)
            # m at the step's middle, predicted with the last step's speed (a reversal inside a step is seen at its
            # end: the error is first order in the step there, hence build_up_study's half-step column)
            m_side = mobilized_fraction(side_travel + 0.5 * dtau * np.linalg.norm(side_prev, axis=-1),
                                        s0[None, :, None, None])
            m_face = mobilized_fraction(face_travel + 0.5 * dtau * np.linalg.norm(face_prev, axis=-1),
                                        s0[None, :, None])
            el = np.repeat(m_side.reshape(G * S, 1, 3, n), 2, axis=1).reshape(-1, 3, n)
            fa = np.repeat(m_face.reshape(G * S, 1, 6), 2, axis=1).reshape(-1, 6) if has_faces else None
            sol = solve_body_velocity(law, a_k, ad_k, quadrature, xi0=xi, element_scale=el, face_scale=fa)
            unconverged += sol.n_failed
            worst = max(worst, float(sol.residual.max(initial=0.0)))
            xi = sol.xi
            _, _, _, a, b, omega = link_motion(a_k, ad_k, xi)
            side_v, face_v = element_velocities(a, b, omega, n)
            side_v = side_v.reshape(G, S, 2, 3, n, 2).mean(axis=2)
            face_v = face_v.reshape(G, S, 2, 6, 2).mean(axis=2)
            side_travel = advance_travel(side_travel, side_prev, side_v, dtau)
            face_travel = advance_travel(face_travel, face_prev, face_v, dtau)
            side_prev, face_prev = side_v, face_v
            if cycle == cycles - 1:
                last[k] = xi.reshape(G, S, 2, 3)
                side_sum += m_side.mean(axis=(-2, -1))
                face_sum += m_face[..., :2].mean(axis=-1)
    net = np.empty((G, S, 3))
    for g, gait in enumerate(gaits):
        beta0 = frame.beta(gait.shape(0.0))
        for j in range(S):
            net[g, j] = displacement_in_frame(se2.integrate_body_velocity(last[:, g, j], dtau)[-1], beta0)
    return MobilizedMotion(net=net, build_up_lengths=s0, side_fraction=side_sum / n_steps,
                           outer_face_fraction=face_sum / n_steps, unconverged=unconverged, max_residual=worst)
