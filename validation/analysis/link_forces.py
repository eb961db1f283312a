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

The two outer end faces apart (``outer_face_samples``): the head (the front link's +x face) and the tail (the back
link's -x face), per sample the angle phi between the face centre's velocity and the face's outward normal (0: pushed
straight into the sand, 90 deg: sliding along its own plane, 180 deg: pulled away from it), the DEM's compressive
normal force, and the law's normal force plus the DEM's own resting pressure on that face (the record's first
sample, taken before the gait moves; the law's end-face stress is the excess over rest, as the drag measures it).
``link_force_evidence`` adds their means where each face spends most of a circle: the head sliding sideways
(``SLIDING_HEAD_DEG``), the tail the same way (``SLIDING_TAIL_DEG``).

Forces are in N: the law's per-length forces times lengths in metres (body length = 3 x robot.link_length).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np

LINK_NAMES = ("back", "middle", "front")
# The outer end faces: (link index, index of the face in face_force_link's -x, +x, ..., sign of its outward normal
# along the link's axis).
OUTER_FACES = {"head": (2, 1, 1.0), "tail": (0, 0, -1.0)}
SLIDING_HEAD_DEG = (60.0, 90.0)
SLIDING_TAIL_DEG = (90.0, 120.0)


def law_link_forces(law, alpha, alpha_dot, xi, body_length: float) -> dict:
    """The law's force on each link along a motion, on each link's own axes [N].

    alpha, alpha_dot (T, 2) [rad, rad/s]; xi (T, 3): the middle-link frame's velocity (m/s, m/s, rad/s), its
    components in that frame; body_length [m]. Returns {"total", "end"} (T, 3 links, 2: along, across),
    "body" (T, 3 links, 3): the force (x, y) and torque in the middle-link frame (torque in N m about each link's
    midpoint), "tangent", "normal" (T, 3 links, 2): each link's unit axes in that frame, and "velocity" (T, 3
    links, 2): each link midpoint's velocity on its own axes [m/s], "omega" (T, 3 links): its rate of turn [rad/s]."""
    from rft_model.balance import link_motion, link_wrenches

    from .compare import side_law

    alpha, alpha_dot = np.asarray(alpha, float), np.asarray(alpha_dot, float)
    xi_bl = np.asarray(xi, float).copy()
    xi_bl[..., :2] /= body_length  # the balance works in body lengths
    _, t, n, a, b, omega = link_motion(alpha, alpha_dot, xi_bl)

    def on_links(w):
        return np.stack([(w[..., :2] * t).sum(-1), (w[..., :2] * n).sum(-1)], -1) * body_length

    wrench = link_wrenches(law, alpha, alpha_dot, xi_bl)
    total = on_links(wrench)
    side = side_law(law)
    end = total - on_links(link_wrenches(side, alpha, alpha_dot, xi_bl)) if side is not None else np.zeros_like(total)
    body = np.concatenate([wrench[..., :2] * body_length, wrench[..., 2:] * body_length ** 2], -1)
    return {"total": total, "end": end, "body": body, "tangent": t, "normal": n,
            "velocity": np.stack([a, b], -1) * body_length, "omega": omega}


def fit_scale(dem, law) -> tuple[float, float]:
    """(k, residual): the least-squares k of dem ~ k law over every element, and rms(dem - k law) / rms(dem)."""
    dem, law = np.asarray(dem, float).ravel(), np.asarray(law, float).ravel()
    k = float(dem @ law / (law @ law)) if law @ law > 0 else float("nan")
    rms = float(np.sqrt(np.mean(dem ** 2)))
    return k, (float(np.sqrt(np.mean((dem - k * law) ** 2))) / rms if rms > 0 else float("nan"))


def _read_record(run_directory, skip_cycles: int):
    """(alpha, alpha_dot, xi, face_force_link) after the start-up cycles, face_force_link at rest (the record's
    first sample, if it is taken before the gait moves; else None) and the cycles left out; None without a
    per-face record. A run with no cycle after the start-up ones (gait.cycles <= skip_cycles: the study's
    footprint run) keeps its last whole cycle, as the convergence study's start-up window does."""
    d = Path(run_directory)
    summary = json.loads((d / "summary.json").read_text())
    cycles = summary.get("cycles")
    skipped = int(skip_cycles) if cycles is None else min(int(skip_cycles), max(int(cycles) - 1, 0))
    with h5py.File(d / "swim.h5", "r") as f:
        rec = f["record"]
        if "face_force_link" not in rec:
            return None
        step = rec["step"][()]
        keep = step >= summary["ramp_steps"] + skipped * summary["steps_per_cycle"]
        alpha, alpha_dot, xi, faces = (rec[k][()] for k in ("alpha", "alpha_dot", "xi", "face_force_link"))
    at_rest = faces[0] if step[0] == 0 and not (np.any(alpha_dot[0]) or np.any(xi[0])) else None
    return alpha[keep], alpha_dot[keep], xi[keep], faces[keep], at_rest, skipped


def outer_face_samples(run_directory, law, body_length: float, skip_cycles: int = 1) -> dict | None:
    """The head's and the tail's normal force along a finished run's motion (module docstring): {"head", "tail"}
    each {"phi_deg" (T,), "speed" (T,) [m/s], "dem" (T,) [N, compressive > 0], "law" (T,) [N]: the law's normal
    force plus the resting one, "rest" [N]: the DEM's at rest (None: the record does not start at rest; then
    "law" is the law's excess alone)}. None without a per-face record or where the law has no end faces."""
    return _outer_faces(_read_record(run_directory, skip_cycles), law, body_length)


def _outer_faces(record, law, body_length: float) -> dict | None:
    """``outer_face_samples`` of a record read by ``_read_record``."""
    from rft_model.laws import LawWithEndFaces

    if record is None or not isinstance(law, LawWithEndFaces) or law.end_face is None:
        return None
    alpha, alpha_dot, xi, faces, at_rest, _ = record
    # the end faces alone, the inner ones shielded: the back link's end-face force is the tail's, the front's the head's
    outer = law_link_forces(dataclasses.replace(law, side=None, inner_faces="shielded"), alpha, alpha_dot, xi,
                            body_length)
    half = body_length / 6.0
    out = {}
    for name, (link, face, sign) in OUTER_FACES.items():
        v_out = sign * outer["velocity"][:, link, 0]
        v_e = outer["velocity"][:, link, 1] + sign * outer["omega"][:, link] * half
        rest = None if at_rest is None else float(-sign * at_rest[link, face, 0])
        out[name] = {"phi_deg": np.degrees(np.arctan2(np.abs(v_e), v_out)), "speed": np.hypot(v_out, v_e),
                     "dem": -sign * faces[:, link, face, 0],
                     "law": -sign * outer["total"][:, link, 0] + (rest or 0.0), "rest": rest}
    return out


def _sliding_means(samples: dict) -> dict:
    """Per outer face, where it spends most of a circle (SLIDING_*_DEG): the share of the samples, their mean speed
    [m/s] (in a swim the angle and the speed go together: a face slides fastest) and the DEM's and the law's (plus
    rest) mean normal force there [N]."""
    found = {}
    for name, (lo, hi) in (("head", SLIDING_HEAD_DEG), ("tail", SLIDING_TAIL_DEG)):
        face = samples[name]
        sel = (face["phi_deg"] >= lo) & (face["phi_deg"] < hi)
        found[name] = {"phi_deg": [lo, hi], "share": float(sel.mean()), "rest": face["rest"],
                       "speed": float(face["speed"][sel].mean()) if sel.any() else None,
                       "dem": float(face["dem"][sel].mean()) if sel.any() else None,
                       "law": float(face["law"][sel].mean()) if sel.any() else None}
    return found


def link_force_evidence(run_directory, law, body_length: float, skip_cycles: int = 1) -> dict | None:
    """The law's forces against the DEM's along a finished run's motion (module docstring); body_length [m]: three
    links (3 x robot.link_length); skip_cycles: the start-up cycles left out. None where the record has no per-face
    forces (an engine without them). ``skip_cycles`` in the result: the cycles left out (fewer than asked for in
    a run with no cycle after the start-up ones: ``_read_record``)."""
    record = _read_record(run_directory, skip_cycles)
    if record is None:
        return None
    outer = _outer_faces(record, law, body_length)
    alpha, alpha_dot, xi, faces, _, skipped = record
    faces = faces[..., :2]  # (T, 3, 6, 2): along, across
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
    return {"samples": len(alpha), "skip_cycles": skipped, "body_length": body_length,
            "scale": k, "residual": residual,
            "law_net_forward": float(model["body"][..., 0].sum(-1).mean()),
            "dem_net_forward": split["dem_side"] + split["dem_end"], "forward": split,
            "outer_faces": None if outer is None else _sliding_means(outer),
            "links": {name: {"dem_along": float(dem_total[:, i, 0].mean()),
                             "law_along": float(model["total"][:, i, 0].mean()),
                             "dem_end_along": float(dem_end[:, i, 0].mean()),
                             "law_end_along": float(model["end"][:, i, 0].mean()),
                             "dem_across_rms": float(np.sqrt(np.mean(dem_total[:, i, 1] ** 2))),
                             "law_across_rms": float(np.sqrt(np.mean(model["total"][:, i, 1] ** 2)))}
                      for i, name in enumerate(LINK_NAMES)}}
