"""Constraint curvature functions (CCFs) and their area integrals over gaits (REFERENCE.md section 2).

For xi = A alpha_dot: CCF = dA + [A_1, A_2], dA = dA_{.,2}/d alpha1 - dA_{.,1}/d alpha2 (per row), with the se(2)
bracket of the columns. A small counter-clockwise loop moves the body by about the area integral of the CCF over
the region it encloses (clockwise: minus); the theta row has no bracket, so its integral is the loop's net
rotation exactly (Stokes). Derivatives come from the connection's cubic splines, so the CCF is consistent with
the connection that :mod:`rft_model.predict` integrates along gaits.

The area integral is weighted by the winding number of the gait around each shape (figure-eights have lobes of
opposite sense), computed by Green's theorem: with F(alpha1, alpha2) = integral from the grid's lower alpha1 edge
to alpha1 of CCF(s, alpha2) ds, the winding-weighted area integral equals the loop integral of F d alpha2.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_simpson
from scipy.interpolate import RectBivariateSpline

from swimmer.se2 import bracket

from .connection import ConnectionField, shape_grid


def ccf_at(field: ConnectionField, alpha):
    """CCF (x, y, theta) at shapes alpha (..., 2), from the field's splines."""
    A = field.evaluate(alpha)
    dA2_d1 = field.evaluate(alpha, d1=1)[..., 1]
    dA1_d2 = field.evaluate(alpha, d2=1)[..., 0]
    return dA2_d1 - dA1_d2 + bracket(A[..., 0], A[..., 1])


def ccf_grid(field: ConnectionField):
    """The CCF at the grid nodes, shape (N1, N2, 3)."""
    return ccf_at(field, shape_grid(field.alpha1, field.alpha2))


def exterior_derivative_grid(field: ConnectionField):
    """dA alone (no bracket) at the grid nodes, (N1, N2, 3)."""
    grid = shape_grid(field.alpha1, field.alpha2)
    return field.evaluate(grid, d1=1)[..., 1] - field.evaluate(grid, d2=1)[..., 0]


class AreaIntegrator:
    """Winding-number-weighted area integrals of a field's CCF over closed shape loops (Green's theorem)."""

    def __init__(self, field: ConnectionField, refine: int = 4):
        a1 = _refined(field.alpha1, refine)
        a2 = _refined(field.alpha2, refine)
        ccf = ccf_at(field, shape_grid(a1, a2))  # (n1, n2, 3)
        F = cumulative_simpson(ccf, x=a1, axis=0, initial=0.0)
        self.field = field
        self._splines = [RectBivariateSpline(a1, a2, F[..., k], kx=3, ky=3, s=0) for k in range(3)]

    def integrate(self, gait, n_samples: int = 2048):
        """Area integral of the CCF enclosed by the gait (x, y, theta), signed by the winding number."""
        tau = np.linspace(0.0, 2 * np.pi, n_samples, endpoint=False)
        alpha = gait.shape(tau)
        self.field.check_inside(alpha, what=f"the {gait.name} gait")
        d2 = gait.shape_rate(tau)[:, 1]
        F = np.stack([s(alpha[:, 0], alpha[:, 1], grid=False) for s in self._splines], -1)
        # Periodic trapezoid rule: spectrally accurate for smooth closed gaits.
        return (F * d2[:, None]).sum(0) * (2 * np.pi / n_samples)


def _refined(nodes, factor):
    """Nodes with ``factor`` - 1 equally spaced points inserted in every interval."""
    nodes = np.asarray(nodes, float)
    t = np.arange(factor) / factor
    inner = (nodes[:-1, None] + np.diff(nodes)[:, None] * t[None, :]).ravel()
    return np.concatenate([inner, nodes[-1:]])
