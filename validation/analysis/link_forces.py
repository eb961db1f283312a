"""The comparison law's forces along the DEM's own motion: where RFT misses, link by link (issue 11 item 6).

RFT predicts a gait in two steps: a force law gives each link's force for a given motion, and force balance turns
those forces into the body's velocity. This module tests the first step alone. Along a finished DEM run's recorded
motion (swim.h5 ``record``: joint angles ``alpha``, their rates ``alpha_dot`` and the middle-link frame's velocity
``xi``, after the start-up cycles) it evaluates the law's force on each link (``rft_model.balance.link_wrenches``;
a rate-independent law, so the magnitudes are those of the law's calibration speed) and sets it beside the DEM's:
the particles' force on each link (``face_force_link`` summed over the six faces, on the link's own axes: along,
across), each split into the two end faces and the four long faces (for the law: itself less its side law alone,
where it has end faces; else all "long").

What it gives per run (``link_force_evidence``):

- per link (back, middle, front) the time-mean of the along-axis force, DEM and law, total and end faces' part [N];
- ``scale``: the least-squares factor k of DEM ~ k law over every sample, link and in-plane component, and
  ``residual``: rms(DEM - k law) / rms(DEM) (0: the law has the DEM's forces up to a common factor, such as
  rate dependence; 1: nothing in common);
- ``law_net_forward``: the mean of the law's net force along the middle link's axis (body x) over the DEM's motion
  [N]. The DEM's own forces balance (up to the robot's small inertia: ``dem_net_forward``), so a positive value says
  that at the speed the DEM swims the law still pushes forward: RFT's swimmer would swim faster than the DEM, and the
  links whose means differ most say where;
- ``forward``: that push split by faces, the time-mean along body x of the long faces' ("side") and the end faces'
  ("end") force summed over the links, DEM and law: ``dem_side + dem_end`` is ``dem_net_forward``, ``law_side +
  law_end`` is ``law_net_forward``. Swapping one part of k law for the DEM's (``k law_side + dem_end``: the law with
  the DEM's end faces) says how much of the law's excess push each part makes.

Forces are in N: the law's per-length forces times lengths in metres (body length = 3 x robot.link_length).
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

LINK_NAMES = ("back", "middle", "front")


def law_link_forces(law, alpha, alpha_dot, xi, body_length: float) -> dict:
    """The law's force on each link along a motion, on each link's own axes [N].

    alpha, alpha_dot (T, 2) [rad, rad/s]; xi (T, 3): the middle-link frame's velocity (m/s, m/s, rad/s), its
    components in that frame; body_length [m]. Returns {"total", "end"} (T, 3 links, 2: along, across),
    "body" (T, 3 links, 3): the force (x, y) and torque in the middle-link frame (torque in N m about each link's
    midpoint), and "tangent", "normal" (T, 3 links, 2): each link's unit axes in that frame."""
    from rft_model.balance import link_motion, link_wrenches

    from .compare import side_law

    alpha, alpha_dot = np.asarray(alpha, float), np.asarray(alpha_dot, float)
    xi_bl = np.asarray(xi, float).copy()
    xi_bl[..., :2] /= body_length  # the balance works in body lengths
    _, t, n, *_ = link_motion(alpha, alpha_dot, xi_bl)

    def on_links(w):
        return np.stack([(w[..., :2] * t).sum(-1), (w[..., :2] * n).sum(-1)], -1) * body_length

    wrench = link_wrenches(law, alpha, alpha_dot, xi_bl)
    total = on_links(wrench)
    side = side_law(law)
    end = total - on_links(link_wrenches(side, alpha, alpha_dot, xi_bl)) if side is not None else np.zeros_like(total)
    body = np.concatenate([wrench[..., :2] * body_length, wrench[..., 2:] * body_length ** 2], -1)
    return {"total": total, "end": end, "body": body, "tangent": t, "normal": n}


def fit_scale(dem, law) -> tuple[float, float]:
    """(k, residual): the least-squares k of dem ~ k law over every element, and rms(dem - k law) / rms(dem)."""
    dem, law = np.asarray(dem, float).ravel(), np.asarray(law, float).ravel()
    k = float(dem @ law / (law @ law)) if law @ law > 0 else float("nan")
    rms = float(np.sqrt(np.mean(dem ** 2)))
    return k, (float(np.sqrt(np.mean((dem - k * law) ** 2))) / rms if rms > 0 else float("nan"))


def link_force_evidence(run_directory, law, body_length: float, skip_cycles: int = 1) -> dict | None:
    """The law's forces against the DEM's along a finished run's motion (module docstring); body_length [m]: three
    links (3 x robot.link_length); skip_cycles: the start-up cycles left out. None where the record has no per-face
    forces (an engine without them) or no sample after the start-up."""
    d = Path(run_directory)
    summary = json.loads((d / "summary.json").read_text())
    with h5py.File(d / "swim.h5", "r") as f:
        rec = f["record"]
        if "face_force_link" not in rec:
            return None
        step = rec["step"][()]
        keep = step >= summary["ramp_steps"] + skip_cycles * summary["steps_per_cycle"]
        if not keep.any():
            return None
        alpha, alpha_dot, xi = (rec[k][()][keep] for k in ("alpha", "alpha_dot", "xi"))
        faces = rec["face_force_link"][()][keep][..., :2]  # (T, 3, 6, 2): along, across
    dem_total, dem_end = faces.sum(2), faces[:, :, :2].sum(2)
    model = law_link_forces(law, alpha, alpha_dot, xi, body_length)
    k, residual = fit_scale(dem_total, model["total"])
    t, n = model["tangent"], model["normal"]

    def forward(on_links):
        """The time-mean of the links' summed force along the middle link's axis (body x) [N]: each link's
        (along, across) back to that frame."""
        return float((on_links[..., 0] * t[..., 0] + on_links[..., 1] * n[..., 0]).sum(-1).mean())

    split = {"dem_side": forward(dem_total - dem_end), "dem_end": forward(dem_end),
             "law_side": forward(model["total"] - model["end"]), "law_end": forward(model["end"])}
    return {"samples": int(keep.sum()), "skip_cycles": int(skip_cycles), "body_length": body_length,
            "scale": k, "residual": residual,
            "law_net_forward": float(model["body"][..., 0].sum(-1).mean()),
            "dem_net_forward": split["dem_side"] + split["dem_end"], "forward": split,
            "links": {name: {"dem_along": float(dem_total[:, i, 0].mean()),
                             "law_along": float(model["total"][:, i, 0].mean()),
                             "dem_end_along": float(dem_end[:, i, 0].mean()),
                             "law_end_along": float(model["end"][:, i, 0].mean()),
                             "dem_across_rms": float(np.sqrt(np.mean(dem_total[:, i, 1] ** 2))),
                             "law_across_rms": float(np.sqrt(np.mean(model["total"][:, i, 1] ** 2)))}
                      for i, name in enumerate(LINK_NAMES)}}
