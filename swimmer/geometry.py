"""Geometry and kinematics of the Purcell three-link swimmer (REFERENCE.md sections 1, 2 and 6).

Links are numbered 1 (back), 2 (middle), 3 (front). Shape alpha = (alpha1, alpha2): alpha1 is the orientation
of the middle link minus that of the back link, alpha2 that of the front link minus the middle link; positive
turns the distal link counter-clockwise. The default body frame sits at the midpoint of the middle link with +x
along the middle link towards the front link. Joints sit on the links' end faces' centre lines, so link i's
midpoint is half a link length from its joint along the link axis.

Two unit systems are used: physical (metres, kilograms) for the DEM robot, and body lengths (BL, one BL = three
link lengths) for RFT and geometric outputs. ``Geometry.normalised()`` gives the BL version.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import se2


@dataclass(frozen=True)
class Geometry:
    """The three-link body. Defaults: the paper's robot (14.7 x 2.8 x 5.4 cm links, 0.56 kg in all)."""

    link_length: float = 0.147  # m, along the link axis
    link_width: float = 0.028  # m, in the plane, across the link
    link_height: float = 0.054  # m, vertical extent (an assumption of REFERENCE.md section 1)
    total_mass: float = 0.56  # kg, shared equally by the three links

    def __post_init__(self):
        for name in ("link_length", "link_width", "link_height", "total_mass"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"geometry.{name} must be a positive finite number, got {value!r}")

    @property
    def body_length(self) -> float:
        """One body length (BL): three link lengths."""
        return 3.0 * self.link_length

    @property
    def link_mass(self) -> float:
        return self.total_mass / 3.0

    @property
    def link_yaw_inertia(self) -> float:
        """Moment of inertia of one box link about its vertical axis through its centre."""
        return self.link_mass * (self.link_length**2 + self.link_width**2) / 12.0

    def normalised(self) -> "Geometry":
        """The same shape with lengths in body lengths (mass unchanged)."""
        s = 1.0 / self.body_length
        return replace(self, link_length=self.link_length * s, link_width=self.link_width * s,
                       link_height=self.link_height * s)


#: The RFT model's body: three equal slender links, lengths in BL.
SLENDER_BL = Geometry(link_length=1.0 / 3.0, link_width=0.028 / 0.441, link_height=0.054 / 0.441)


def link_angles(alpha):
    """Orientations of links 1, 2, 3 in the middle-link frame: (-alpha1, 0, alpha2); shape (..., 3)."""
    alpha = np.asarray(alpha, float)
    return np.stack([-alpha[..., 0], np.zeros_like(alpha[..., 0]), alpha[..., 1]], axis=-1)


def link_angle_rates(alpha_dot):
    """Shape-driven angular rates of links 1, 2, 3 relative to the middle-link frame."""
    return link_angles(alpha_dot)


def link_midpoints(alpha, link_length):
    """Midpoints of links 1, 2, 3 in the middle-link frame; shape (..., 3, 2)."""
    alpha = np.asarray(alpha, float)
    h = 0.5 * link_length
    a1, a2 = alpha[..., 0], alpha[..., 1]
    zero = np.zeros_like(a1)
    x = np.stack([-h - h * np.cos(a1), zero, h + h * np.cos(a2)], axis=-1)
    y = np.stack([h * np.sin(a1), zero, h * np.sin(a2)], axis=-1)
    return np.stack([x, y], axis=-1)


def link_midpoint_jacobian(alpha, link_length):
    """d(midpoint of link i)/d(alpha_j) in the middle-link frame; shape (..., 3 links, 2 xy, 2 shape)."""
    alpha = np.asarray(alpha, float)
    h = 0.5 * link_length
    a1, a2 = alpha[..., 0], alpha[..., 1]
    jac = np.zeros(alpha.shape[:-1] + (3, 2, 2))
    jac[..., 0, 0, 0] = h * np.sin(a1)
    jac[..., 0, 1, 0] = h * np.cos(a1)
    jac[..., 2, 0, 1] = -h * np.sin(a2)
    jac[..., 2, 1, 1] = h * np.cos(a2)
    return jac


def link_poses_body(alpha, link_length):
    """Poses (x, y, theta) of the three link centres in the middle-link frame; shape (..., 3, 3)."""
    mid = link_midpoints(alpha, link_length)
    return np.concatenate([mid, link_angles(alpha)[..., None]], axis=-1)


def link_poses(g, alpha, link_length):
    """World poses of the three link centres for body pose g (middle-link frame) and shape alpha."""
    local = link_poses_body(alpha, link_length)
    g = np.asarray(g, float)
    return se2.compose(g[..., None, :], local)


def joint_positions(alpha, link_length):
    """Joints (back-middle, middle-front) in the middle-link frame: always (-L/2, 0) and (L/2, 0)."""
    alpha = np.asarray(alpha, float)
    out = np.zeros(alpha.shape[:-1] + (2, 2))
    out[..., 0, 0] = -0.5 * link_length
    out[..., 1, 0] = 0.5 * link_length
    return out


def link_end_points(alpha, link_length):
    """Both ends of each link centre line, (..., 3 links, 2 ends (rear, front), 2 xy), middle-link frame."""
    mid = link_midpoints(alpha, link_length)
    ang = link_angles(alpha)
    t = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return np.stack([mid - 0.5 * link_length * t, mid + 0.5 * link_length * t], axis=-2)


def outer_links_clearance(alpha, geometry: Geometry):
    """Smallest distance between the back and front boxes (negative when they overlap).

    The body is the union of its boxes: neighbouring links may overlap near a bent joint (REFERENCE.md
    section 6); only the back and front links touching makes a shape invalid. Computed exactly for two
    rectangles in the plane by the separating-axis distance of their corner sets.
    """
    alpha = np.asarray(alpha, float)
    poses = link_poses_body(alpha, geometry.link_length)
    corners = _box_corners(poses, geometry.link_length, geometry.link_width)  # (..., 3, 4, 2)
    back, front = corners[..., 0, :, :], corners[..., 2, :, :]
    return _rectangle_distance(back, front)


def link_corners(g, alpha, link_length, link_width):
    """World (x, y) of the four plan-view corners of each link box, shape (..., 3 links, 4, 2), for body pose g
    (middle-link frame) and shape alpha."""
    return _box_corners(link_poses(g, alpha, link_length), link_length, link_width)


def _box_corners(poses, length, width):
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    rx = c[..., None] * local[:, 0] - s[..., None] * local[:, 1]
    ry = s[..., None] * local[:, 0] + c[..., None] * local[:, 1]
    return np.stack([poses[..., 0][..., None] + rx, poses[..., 1][..., None] + ry], axis=-1)


def _segment_point_distance(p, a, b):
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _rectangle_distance(r1, r2):
    """Distance between two convex quadrilaterals (corners in order); negative depth if they overlap."""
    # Separating axis: the largest gap over the four edge normals is the signed separation when negative.
    gaps = []
    for a, b in ((r1, r2), (r2, r1)):
        for k in range(2):
            edge = a[..., (k + 1) % 4, :] - a[..., k, :]
            normal = np.stack([-edge[..., 1], edge[..., 0]], -1)
            normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
            pa = np.einsum("...ij,...j->...i", a, normal)
            pb = np.einsum("...ij,...j->...i", b, normal)
            gaps.append(np.maximum(pb.min(-1) - pa.max(-1), pa.min(-1) - pb.max(-1)))
    separation = np.max(np.stack(gaps, -1), -1)
    # When separated, the true distance is the smallest corner-to-edge distance.
    dists = []
    for a, b in ((r1, r2), (r2, r1)):
        for i in range(4):
            for k in range(4):
                dists.append(_segment_point_distance(a[..., i, :], b[..., k, :], b[..., (k + 1) % 4, :]))
    distance = np.min(np.stack(dists, -1), -1)
    return np.where(separation > 0, distance, separation)
