"""RFT from DEM: drag one box link through the settled bed and fit the granular force law (REFERENCE.md 3, 6).

What one calibration run does (``run_drag``), for each link length factor k in ``drag.lengths_in_links``:

1. Bury one box of ``k robot.link_length`` x ``robot.link_width`` x ``robot.link_height`` (axis along world x,
   height along z) with its top ``robot.burial_depth`` below the settled free surface, at the start point
   c0 = bed centre - (travel / 2) (1, 1, 0) / sqrt(2) (so that every drag direction psi in [0, 90] deg ends as far
   from the bed centre as it started); particles overlapping it are removed and the bed resettles around the
   held box (``validation.runs.medium.bury``). That state is copied to the host once (``state.to_numpy``).
2. For each speed U and angle psi: restore the copy (``state.load_numpy``: every drag starts from the same
   undisturbed bed), then move the box kinematically (prescribed, not free) with constant velocity
   U (cos psi, sin psi, 0), without rotation, for ``drag.travel`` metres: before each engine step the pose at
   t + dt and the velocity are set (the step order of ``dem.step``), after it the particles' force on the box
   is read.
3. Steady forces. F is the particles' force on the box (world frame). With t = (1, 0, 0) the link axis and
   n = (0, 1, 0) its horizontal normal (the velocity has v_t, v_n >= 0), the drag components opposing the motion
   are F_par = -F.t and F_perp = -F.n (positive when they oppose it); F_lift = F.z. The steady window is every
   step after the box has travelled ``drag.steady_start`` x travel (default the first third is transient);
   the mean over it is the measurement and its standard error is the standard deviation of the means of
   ``drag.error_blocks`` equal consecutive blocks divided by sqrt(blocks) (block averaging: the force series is
   strongly correlated from step to step, so the naive per-step error would be far too small).
4. Per unit length: F / (k L). With two or more lengths, per angle and speed, F(L) = f L + F_end is fitted
   (``rft_model.calibrate.separate_end_force``): f [N/m] is the per-length side law (what RFT applies along the
   links), F_end [N] the force of the two blunt end faces together. With one length the law is F / (k L) and
   includes the end faces (the law file's provenance says so).
5. Law: the Maladen form fitted (``rft_model.calibrate.fit_maladen``, unweighted) to the law data at the
   slowest speed (the lowest inertial number: the quasi-static limit RFT assumes); fits at every speed are in
   the summary, to show rate (in)dependence beside the raw forces.

Faces (issue 10; when the engine reports per-face forces, ``validation.runs.faces``: on by default). Every step
of a drag also reads the force on each of the link's six faces (-x, +x end faces; -y, +y sides; -z, +z bottom and
top); before the drags of a length the link is held still for REST_STEPS steps to measure each face's force at
rest. Means over the same steady window (block errors, also of the long-face and end-face sums as sums). Then:
- the long faces (sides, bottom, top: their force grows with the length) give the per-length SIDE law:
  (F_par, F_perp) of their summed force / link length, Maladen-fitted (``fit_maladen``) at every speed;
- the end faces give the END-FACE law: the leading face (v.n_out > 0: +x for psi in [0, 90) deg; +x also at 90)
  at phi = psi and the trailing face at phi = pi - psi, with N, T their stresses in excess of rest per unit face
  area (link_width x link_height), fitted with ``fit_end_face`` (EndFaceMaladen) at every speed;
  both on the dragged length closest to the robot's link (``reference_length_index``);
- ``drag_law_v2.json`` (sandswim-law/2: side + end_face at the law speed, length_unit "m", applied to the config's
  robot with the inner faces shielded) BESIDE ``drag_law.json``, which stays the sandswim-law/1 whole-link fit
  (F / L of one length, or the two-length side law f); the same face-split law at each faster speed U in
  ``drag_law_v2_U<U>.json`` (``v2_law_name``): a prediction with it beside the calibrated one shows what the
  rate dependence does to RFT's answer (a law scaled as a whole moves no RFT swimmer; a changed shape does);
- with two or more lengths, the two-length difference F_end is a cross-check of the end faces' measured force:
  they agree when |F_end - F_end faces| <= 3 combined standard errors + 2 END_ZONE_DIAMETERS d / L |F_long| (the
  difference also counts the long faces' end zones, a band of about one diameter at each end, as end force).
drag.h5 group ``faces/``: face_force, se_face_force (K, S, A, 6, 3) [N, world], face_force_link (the same on the
link's own axes: along, across, vertical; the dragged link is not rotated, so equal), face_rest (K, 6, 3),
long_* / end_* (F_par, F_perp, F_lift of the two groups) [N], long_*_per_length [N/m], leading_face /
trailing_face (A,) and phi_leading / phi_trailing (A,) [rad], N_leading, T_leading, N_trailing, T_trailing
(K, S, A) [N/m^2], side_fit_coefficients (S, 4), end_fit_coefficients (2, 4) (leading, trailing), the fitted
data end_face_data_*; every series/ group also face_force and face_force_link (chunk means, N). drag_summary.json
``faces``: the split per angle (total, long faces, end faces, end share), the end-face stresses, the three laws
(side, end face, whole link) and the cross-check.

Return pass (issue 11 item 6, ``drag.return_pass = true``; off by default, then nothing below happens and every
output is as without the key): right after the first pass of each (length, speed, psi), with no restore, the link
is dragged straight back along -U over the same travel from where the first pass ended, through the bed that pass
sheared. Its steady force is measured the same way (window after steady_start x travel of the return, block
errors) in the convention "positive when opposing the return motion" ((F.x, F.y, F.z): ``motion_components``),
so the two passes compare directly: return / first per component and of the horizontal magnitude |(F_par,
F_perp)| (``wake_analysis``), and with faces the long-face / end-face split of both (on the return the end faces
swap roles). This sizes the swimmer's "moving through its own wake" against drags in undisturbed beds. The law
fit, the face laws and every first-pass number stay the first pass's (bitwise the same as with the key off);
drag.return_pass is in the drag digest only when true. drag.h5 group ``wake/`` (``WAKE_CONVENTIONS``): F_par,
F_perp, F_lift (K, S, A) [N] of the return and se_*, drift_*, first_* (the first pass's, for the ratio),
ratio_*, se_ratio_*, ratio_horizontal [1], with faces long_first, end_first, long_return, end_return (K, S, A,
3) [N], end_share_first / end_share_return (K, S, A, 2) [1] and face_force_return, se_face_force_return
(K, S, A, 6, 3) [N, world]; series/ groups also return_time, return_travelled,
return_force. drag_summary.json ``wake``: those per (length, speed, psi) under ``cases`` and the range of the
horizontal ratio; ``drag_wake.png`` (``wake_figure``).

Mobilisation (drag_summary.json ``mobilization``): per (length, speed, psi) the travel from rest at which the
horizontal force first reaches 50 % and 90 % of its steady mean (``mobilization_travel``): RFT's force is the steady
one at once, the DEM's builds up over this distance, which a swimmer's strokes must be long beside.

Inertial number (reported per speed): I = gamma_dot d / sqrt(P / rho) with gamma_dot = U / d (the brief's
estimate; then I = U / sqrt(P / rho), independent of d), P = phi rho g z the lithostatic pressure at the depth z
of the link's centre below the free surface (z = burial_depth + link_height / 2), phi the bed's measured packing
fraction, rho the particle density. Quasi-static flow needs I << 1 (I < ~1e-2 .. 1e-1).

Outputs in ``out_dir`` (all written under a temporary name, then renamed):
- ``drag.h5``: datasets ``psi`` (A,) [rad], ``speed`` (S,) [m/s], ``length_factor`` (K,), ``link_length`` (K,) [m],
  ``F_par``, ``F_perp``, ``F_lift`` (K, S, A) [N] and ``se_*`` their standard errors, ``F_par_per_length``,
  ``F_perp_per_length`` (K, S, A) [N/m] and ``se_*``, ``law_F_par``, ``law_F_perp`` (S, A) [N/m] with ``se_*``
  (the data the law is fitted to), with two lengths also ``side_F_par``, ``side_F_perp`` (S, A) [N/m] and
  ``end_F_par``, ``end_F_perp`` (S, A) [N] with ``se_*``, ``inertial_number`` (S,), ``fit_coefficients``
  (S, 4) = (C_S, C_F, C_L, gamma) [N/m] and ``fit_r2`` (S, 3) (F_par, F_perp, combined), ``drift_F_par``,
  ``drift_F_perp``, ``drift_F_lift`` (K, S, A) [N] (second-half minus first-half mean of the steady window: a
  force still growing at the end of the travel shows here; the summary gives the largest relative drift); group ``series/`` with
  the force history of every drag (means over chunks of steps). Attributes: ``units`` and ``conventions`` (JSON
  / text), ``config`` (the resolved config JSON), ``config_digest`` (``SwimConfig.drag_digest``: what changes the
  drag, not [gait] or [rft]), ``inertial_number``, ``law_speed``.
- ``drag_law.json`` (kind maladen, N/m), ``drag_law_tabulated.json`` (kind tabulated, one table per speed, N/m;
  tiny negative means from noise clipped to 0, since a table holds magnitudes), ``drag_summary.json``,
  ``drag_law.png`` (``validation.analysis.figures.drag_law_figure``).
- ``parts/``: one small file per finished drag, so an interrupted run resumes where it stopped (files of
  another drag digest are ignored); beside them ``<digest>_bed.json`` (the settled bed's surface height, packing
  fraction and size) and ``<digest>_L<k>_setup.json`` (each length's burial: particles removed and left, time
  step). With every part there, a run does no DEM work at all: no settling, no burial (a clone with the
  committed parts regenerates every file above in seconds).

No Taichi work happens at import; ``run_drag`` initialises ``dem.runtime`` (cfg.run.arch, cfg.run.threads) unless
the process already has a runtime of that arch (then it uses that one; ``validation.runs.medium.ensure_runtime``).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from dem import diagnostics
from dem.io import atomic_path, atomic_write_text
from rft_model.calibrate import end_face_table, fit_end_face, fit_maladen, separate_end_force
from rft_model.laws import LAW_FORMAT, LawWithEndFaces, Maladen, face_dimensions

from .faces import (END_FACES, FACE_LINK_UNITS, FACE_NAMES, FACE_NORMALS, FACE_RULE, FACE_UNITS, LONG_FACES,
                    end_face_stress, face_force_reader, face_phi, faces_supported, leading_end_face, on_link_axes)

#: clearance between the swept link and the side walls, in particle diameters (checked before any work)
WALL_CLEARANCE_DIAMETERS = 2.0
#: points kept per drag in the saved force history (chunk means)
SERIES_POINTS = 600
#: steps between blow-up checks during a drag
HEALTH_EVERY = 2000
#: engine steps the buried link is held still to measure its at-rest face forces (once per link length)
REST_STEPS = 400
#: the two-length cross-check's allowance for the long faces' end zones: a band this many particle diameters
#: wide at each end of the long faces, whose force the two-length difference counts as end force
END_ZONE_DIAMETERS = 1.0
GRAVITY = 9.81

CONVENTIONS = (
    "Link axis t = world x, horizontal normal n = world y, z up. Drag velocity U (cos psi, sin psi, 0), psi in "
    "[0, pi/2] the angle between velocity and axis. F is the particles' force on the link; F_par = -F.t and "
    "F_perp = -F.n are positive when they oppose the motion; F_lift = F.z. Means over the steady window (after "
    "steady_start x travel), standard errors from block means. Per unit length: divided by the dragged link's "
    "length. side_* = per-length part f and end_* = end-face part F_end of F(L) = f L + F_end. Inertial number "
    "I = U / sqrt(P / rho), P = phi rho g z at the link centre's depth z.")
UNITS = {"psi": "rad", "speed": "m/s", "link_length": "m", "F_par": "N", "F_perp": "N", "F_lift": "N",
         "F_par_per_length": "N/m", "F_perp_per_length": "N/m", "law_F_par": "N/m", "law_F_perp": "N/m",
         "side_F_par": "N/m", "side_F_perp": "N/m", "end_F_par": "N", "end_F_perp": "N", "inertial_number": "1",
         "fit_coefficients": "N/m (C_S, C_F, C_L), 1 (gamma)", "time": "s", "travelled": "m", "force": "N"}


class DragSetupError(ValueError):
    """A drag configuration that cannot work (names the config key and the allowed range)."""


# ------------------------------------------------------------------------------------------------ geometry
def link_half_extents(cfg, length_factor: float) -> np.ndarray:
    r = cfg.robot
    return np.array([0.5 * length_factor * r.link_length, 0.5 * r.link_width, 0.5 * r.link_height])


def start_xy(cfg) -> np.ndarray:
    """The link centre's start point in the footprint (module docstring, step 1)."""
    b = cfg.bed
    return np.array([0.5 * b.length, 0.5 * b.width]) - 0.5 * cfg.drag.travel * np.array([1.0, 1.0]) / math.sqrt(2)


def drag_direction(psi: float) -> np.ndarray:
    return np.array([math.cos(psi), math.sin(psi), 0.0])


def check_drag(cfg) -> None:
    """Refuse, before any work, a drag whose link would come closer than 2 diameters to a side wall."""
    problems = []
    clearance = WALL_CLEARANCE_DIAMETERS * cfg.particles.diameter
    x0 = start_xy(cfg)
    for k in cfg.drag.lengths_in_links:
        half = link_half_extents(cfg, k)[:2]
        for a in cfg.drag.angles_deg:
            end = x0 + cfg.drag.travel * drag_direction(math.radians(a))[:2]
            lo = np.minimum(x0, end) - half
            hi = np.maximum(x0, end) + half
            for axis, key, size in ((0, "bed.length", cfg.bed.length), (1, "bed.width", cfg.bed.width)):
                gap = min(lo[axis], size - hi[axis])
                if gap < clearance:
                    need = size - gap + clearance
                    problems.append(
                        f"{key}: a link of {k:g} link lengths dragged {cfg.drag.travel:g} m at {a:g} deg comes "
                        f"{gap:.4g} m from the wall; allowed >= {clearance:.4g} m ({WALL_CLEARANCE_DIAMETERS:g} "
                        f"diameters): make {key} >= {need:.4g} m or lower drag.travel / drag.lengths_in_links")
    if problems:
        seen = list(dict.fromkeys(problems))
        raise DragSetupError("; ".join(seen[:4]) + (f" (and {len(seen) - 4} more)" if len(seen) > 4 else ""))


def inertial_number(speed, cfg, packing_fraction: float) -> np.ndarray:
    """I = U / sqrt(P / rho), P = phi rho g z at the link centre's depth (module docstring)."""
    phi = packing_fraction if np.isfinite(packing_fraction) else 0.6
    z = cfg.robot.burial_depth + 0.5 * cfg.robot.link_height
    pressure = phi * cfg.particles.density * GRAVITY * z
    return np.asarray(speed, float) / math.sqrt(pressure / cfg.particles.density)


# ----------------------------------------------------------------------------------------------- averaging
#: fractions of the steady horizontal force whose first reach ``mobilization_travel`` reports
MOBILIZATION_FRACTIONS = (0.5, 0.9)


def mobilization_travel(travelled: np.ndarray, force: np.ndarray, steady: float,
                        fractions=MOBILIZATION_FRACTIONS) -> np.ndarray:
    """Travel [m] at which the link's horizontal force |(F_x, F_y)| first reaches each fraction of its steady
    value ``steady`` [N] (NaN where it never does): how far a link must move from rest before the granular drag
    is mobilised. RFT assumes the steady force at once; a swimmer's links reverse within a stroke, so a
    mobilisation distance that is not small beside the stroke lowers the DEM's forces against the law's. A drag
    starts at full speed, so its impact spike can pass a fraction at once (travel 0, as at 30 cm/s in the
    validation bed); the slow law speed's value is the granular build-up.
    travelled (n,), force (n, 3) world-frame force (chunk means of the series)."""
    horizontal = np.hypot(force[:, 0], force[:, 1])
    out = np.full(len(fractions), np.nan)
    for i, q in enumerate(fractions):
        hit = np.flatnonzero(horizontal >= q * steady)
        if hit.size:
            out[i] = travelled[hit[0]]
    return out


def steady_mean(values: np.ndarray, travelled: np.ndarray, travel: float, steady_start: float, blocks: int):
    """(mean, standard error) over samples with travelled >= steady_start x travel, by block averaging.

    values (n, m), travelled (n,). Raises ValueError when the window holds fewer samples than blocks."""
    window = values[travelled >= steady_start * travel * (1 - 1e-12)]
    if window.shape[0] < blocks:
        raise ValueError(f"drag.steady_start / drag.travel: the steady window holds {window.shape[0]} samples, "
                         f"fewer than drag.error_blocks = {blocks}")
    n = window.shape[0] // blocks * blocks
    block_means = window[window.shape[0] - n:].reshape(blocks, n // blocks, -1).mean(axis=1)
    return window.mean(axis=0), block_means.std(axis=0, ddof=1) / math.sqrt(blocks)


def steady_drift(travelled: np.ndarray, force: np.ndarray, travel: float, steady_start: float) -> np.ndarray:
    """Second-half minus first-half mean of (F_par, F_perp, F_lift) over the steady window (a steadiness check:
    near zero when the force has stopped growing). travelled (n,), force (n, 3) world-frame force on the link."""
    comp = np.stack([-force[:, 0], -force[:, 1], force[:, 2]], axis=1)
    window = comp[travelled >= steady_start * travel * (1 - 1e-12)]
    half = window.shape[0] // 2
    if half == 0:
        return np.full(3, np.nan)
    return window[-half:].mean(axis=0) - window[:half].mean(axis=0)


# ------------------------------------------------------------------------------------------------ the drive
def drag_once(engine, state, start, psi: float, speed: float, travel: float, progress=None, done_steps=0,
              face_reader=None, reverse: bool = False):
    """Drag the single body of ``state`` from ``start`` at angle psi and constant ``speed`` for ``travel`` m
    (``reverse``: along -U (cos psi, sin psi, 0) instead, the return pass).

    Returns per-step arrays: time [s] since the start, travelled [m], force (n, 3) [N] and torque (n, 3) [N m]
    of the particles on the body (world frame), and with ``face_reader`` (``faces.face_force_reader``) the force
    on each face, face_force (n, 6, 3) [N, world]. Kinematic: the pose at t + dt and the velocity are set before
    every step (``dem.step`` order), so the body follows x(t) = start + U e t exactly; ``end`` is the last pose
    set (where the body stands after the drag)."""
    dt = engine.dt
    n_steps = max(int(round(travel / (speed * dt))), 1)
    e = -drag_direction(psi) if reverse else drag_direction(psi)
    velocity = (speed * e)[None, :]
    rotation = np.eye(3)[None]
    forces = np.zeros((n_steps, 3))
    torques = np.zeros((n_steps, 3))
    face_forces = np.zeros((n_steps, 6, 3)) if face_reader is not None else None
    for k in range(n_steps):
        engine.set_bodies(state, (start + speed * (k + 1) * dt * e)[None, :], rotation, velocity)
        engine.step(state, 1)
        f, t = engine.body_wrenches(state)
        forces[k], torques[k] = f[0], t[0]
        if face_forces is not None:
            face_forces[k] = face_reader(state)[0]
        if (k + 1) % HEALTH_EVERY == 0 or k + 1 == n_steps:
            problem = diagnostics.health(engine, state)
            if problem is not None:
                raise RuntimeError(f"drag at psi = {math.degrees(psi):.4g} deg, U = {speed:g} m/s blew up at step "
                                   f"{k + 1}: particle {problem[0]}: {problem[1]}")
        if progress is not None and (k + 1) % 200 == 0:
            progress.update(done_steps + k + 1, engine.rebuilds)
    time_s = dt * np.arange(1, n_steps + 1)
    out = {"time": time_s, "travelled": speed * time_s, "force": forces, "torque": torques,
           "end": start + speed * n_steps * dt * e}
    if face_forces is not None:
        out["face_force"] = face_forces
    return out


def rest_face_forces(engine, state, centre, face_reader, steps: int = None):
    """Mean and block standard error (6, 3) of the face forces [N, world] on the body held still at ``centre`` for
    ``steps`` engine steps (default REST_STEPS): the at-rest face forces the end-face law's stresses are in excess
    of (``faces`` module docstring). Changes ``state`` (the caller restores its snapshot)."""
    steps = REST_STEPS if steps is None else int(steps)
    rotation, still = np.eye(3)[None], np.zeros((1, 3))
    samples = np.zeros((steps, 18))
    for k in range(steps):
        engine.set_bodies(state, np.asarray(centre, float)[None, :], rotation, still)
        engine.step(state, 1)
        samples[k] = face_reader(state)[0].ravel()
    blocks = 8
    n = steps // blocks * blocks
    block_means = samples[steps - n:].reshape(blocks, n // blocks, 18).mean(axis=1)
    return samples.mean(axis=0).reshape(6, 3), (block_means.std(axis=0, ddof=1) / math.sqrt(blocks)).reshape(6, 3)


def motion_components(force, reverse: bool = False) -> np.ndarray:
    """(F_par, F_perp, F_lift) of world-frame forces (..., 3), positive when they oppose the motion: the first
    pass moves along +U (v.t, v.n >= 0), so (-F.x, -F.y, F.z); the return pass along -U, so (F.x, F.y, F.z)."""
    force = np.asarray(force, float)
    s = 1.0 if reverse else -1.0
    return np.stack([s * force[..., 0], s * force[..., 1], force[..., 2]], axis=-1)


def return_record(back: dict, d) -> dict:
    """The part-file entries of a return pass (``drag_once(..., reverse=True)``'s arrays ``back``, config [drag]
    ``d``): steady means, block errors and drift of (F_par, F_perp, F_lift) opposing the return motion
    (``motion_components(reverse=True)``), over the same window as the first pass's (after d.steady_start x travel
    of the return); with faces the six faces' and the long / end groups' world-frame means; the series."""
    comp = motion_components(back["force"], reverse=True)
    m, s = steady_mean(comp, back["travelled"], d.travel, d.steady_start, d.error_blocks)
    # steady_drift takes world forces in the first pass's sign: (-F.x, -F.y, F.z) of these is the return's comp
    drift = steady_drift(back["travelled"], back["force"] * np.array([-1.0, -1.0, 1.0]), d.travel, d.steady_start)
    rec = {"ret_mean": m, "ret_se": s, "ret_drift": drift, "ret_time": _chunk_means(back["time"], SERIES_POINTS),
           "ret_travelled": _chunk_means(back["travelled"], SERIES_POINTS),
           "ret_force": _chunk_means(back["force"], SERIES_POINTS)}
    if "face_force" in back:
        ff = back["face_force"]
        groups = np.stack([ff[:, list(LONG_FACES)].sum(axis=1), ff[:, list(END_FACES)].sum(axis=1)], axis=1)
        fmean, fse = steady_mean(np.concatenate([ff.reshape(-1, 18), groups.reshape(-1, 6)], axis=1),
                                 back["travelled"], d.travel, d.steady_start, d.error_blocks)
        rec.update(ret_face_mean=fmean[:18].reshape(6, 3), ret_face_se=fse[:18].reshape(6, 3),
                   ret_group_mean=fmean[18:].reshape(2, 3), ret_group_se=fse[18:].reshape(2, 3))
    return rec


def _chunk_means(x: np.ndarray, points: int) -> np.ndarray:
    m = max(1, x.shape[0] // points)
    n = x.shape[0] // m * m
    return x[:n].reshape(n // m, m, *x.shape[1:]).mean(axis=1)


def _atomic_npz(path: Path, **arrays) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


# ------------------------------------------------------------------------------------------------- the run
def run_drag(cfg, out_dir, cache=True, progress=True) -> dict:
    """The drag calibration of a config (module docstring); returns the summary dict (also drag_summary.json).

    cfg: a validated ``SwimConfig``. out_dir: created if needed. cache: the settled-bed cache (True: the default,
    ``$SANDSWIM_CACHE/beds`` or ``~/.cache/sandswim/beds``; a directory; False: settle without caching).
    progress: show a progress bar when stdout is a terminal (False: never).
    Errors in the setup (link too close to a wall, unwritable out_dir) are raised before any DEM work.
    """
    from dem.io import ensure_writable_dir
    from dem.progress import ProgressDisplay

    from validation.runs import medium

    check_drag(cfg)
    out = ensure_writable_dir(out_dir, what="drag output directory")
    parts = ensure_writable_dir(out / "parts", what="drag parts directory")
    digest = cfg.drag_digest()
    medium.ensure_runtime(cfg)
    d = cfg.drag
    psi = np.radians(np.asarray(sorted(set(d.angles_deg)), float))
    speeds = np.asarray(d.speeds, float)
    factors = np.asarray(d.lengths_in_links, float)
    shape = (factors.size, speeds.size, psi.size)
    mean = {c: np.zeros(shape) for c in ("F_par", "F_perp", "F_lift")}
    se = {c: np.zeros(shape) for c in ("F_par", "F_perp", "F_lift")}
    drift = {c: np.zeros(shape) for c in ("F_par", "F_perp", "F_lift")}
    series, overlaps, setup_info = {}, {}, []
    wake = {k: np.zeros(shape + (3,)) for k in ("mean", "se", "drift")} if d.return_pass else None
    with_faces = faces_supported()
    if wake is not None and with_faces:
        wake.update(face_mean=np.zeros(shape + (6, 3)), face_se=np.zeros(shape + (6, 3)),
                    group_mean=np.zeros(shape + (2, 3)), group_se=np.zeros(shape + (2, 3)))
    face_shape = shape + (6, 3)
    fm = {"mean": np.zeros(face_shape), "se": np.zeros(face_shape), "group_mean": np.zeros(shape + (2, 3)),
          "group_se": np.zeros(shape + (2, 3)), "rest": np.zeros((factors.size, 6, 3)),
          "rest_se": np.zeros((factors.size, 6, 3))} if with_faces else None
    t_start = time.perf_counter()

    def json_part(path, make):
        """The record in a small JSON part; written first (atomically) by ``make()`` when it is not there."""
        if not path.exists():
            atomic_write_text(path, json.dumps(make(), indent=1) + "\n")
        return json.loads(path.read_text())

    def part_done(path):
        if not path.exists():
            return False
        if not with_faces and not d.return_pass:
            return True
        with np.load(path) as z:  # a part of an engine without face forces is dragged again
            return (not with_faces or "face_mean" in z.files) and (not d.return_pass or "ret_mean" in z.files)

    def setup_part(ki):
        return parts / f"{digest}_L{ki}_setup.json"

    def length_done(ki):
        return (setup_part(ki).exists() and (not with_faces or (parts / f"{digest}_L{ki}_rest.npz").exists())
                and all(part_done(parts / f"{digest}_L{ki}_U{si}_A{ai}.npz")
                        for si in range(speeds.size) for ai in range(psi.size)))

    display = ProgressDisplay(enabled=None if progress else False, description="drag")
    bed, bed_source = None, "parts"

    def settled():
        nonlocal bed, bed_source
        if bed is None:
            bed, from_cache = medium.settled_bed(cfg, cache=cache)
            bed_source = "cache" if from_cache else "settled"
        return bed

    try:
        if not all(length_done(ki) for ki in range(factors.size)):
            settled()
        bed_info = json_part(parts / f"{digest}_bed.json", lambda: {
            "surface_height": float(settled().info["surface_height"]),
            "packing_fraction": float(settled().info.get("packing_fraction", float("nan"))),
            "n_bed_particles": int(settled().n_particles)})
        surface, packing = bed_info["surface_height"], bed_info["packing_fraction"]
        for ki, factor in enumerate(factors):
            half = link_half_extents(cfg, factor)
            centre = np.array([*start_xy(cfg), surface - cfg.robot.burial_depth - half[2]])
            todo = [(si, ai) for si in range(speeds.size) for ai in range(psi.size)
                    if not part_done(parts / f"{digest}_L{ki}_U{si}_A{ai}.npz")]
            rest_part = parts / f"{digest}_L{ki}_rest.npz"
            setup = reader = None
            if todo or (with_faces and not rest_part.exists()) or not setup_part(ki).exists():
                setup = medium.bury(cfg, settled(), centre[None], np.eye(3)[None], half[None])
                snapshot = setup.state.to_numpy()
                dt_est = setup.engine.dt
                reader = face_force_reader(setup.engine) if with_faces else None
                total = sum(int(round(d.travel / (speeds[si] * dt_est))) for si, _ in todo) * (
                    2 if d.return_pass else 1)
                display.start(0, total, setup.state.n_particles, dt=dt_est)
            setup_info.append(json_part(setup_part(ki), lambda: {
                "length_factor": float(factor), "removed_particles": setup.removed,
                "n_particles": int(setup.state.n_particles), "dt": float(setup.engine.dt)}))
            if with_faces:
                if not rest_part.exists():
                    rest_mean, rest_se = rest_face_forces(setup.engine, setup.state, centre, reader)
                    _atomic_npz(rest_part, rest=rest_mean, rest_se=rest_se)
                with np.load(rest_part) as z:
                    fm["rest"][ki], fm["rest_se"][ki] = z["rest"], z["rest_se"]
            done = 0
            for si, speed in enumerate(speeds):
                for ai, angle in enumerate(psi):
                    part = parts / f"{digest}_L{ki}_U{si}_A{ai}.npz"
                    if (si, ai) not in todo:
                        rec = dict(np.load(part))
                    else:
                        setup.state.load_numpy(snapshot)
                        raw = drag_once(setup.engine, setup.state, centre, float(angle), float(speed), d.travel,
                                        progress=display, done_steps=done, face_reader=reader)
                        done += raw["time"].size
                        comp = np.stack([-raw["force"][:, 0], -raw["force"][:, 1], raw["force"][:, 2]], axis=1)
                        m, s = steady_mean(comp, raw["travelled"], d.travel, d.steady_start, d.error_blocks)
                        ov = diagnostics.overlap_stats(setup.engine, setup.state)
                        rec = {"mean": m, "se": s, "time": _chunk_means(raw["time"], SERIES_POINTS),
                               "travelled": _chunk_means(raw["travelled"], SERIES_POINTS),
                               "force": _chunk_means(raw["force"], SERIES_POINTS),
                               "torque": _chunk_means(raw["torque"], SERIES_POINTS),
                               "mean_overlap_over_diameter": ov["mean_overlap_over_diameter"],
                               "max_overlap_over_diameter": ov["max_overlap"] / ov["mean_diameter"]}
                        if reader is not None:
                            ff = raw["face_force"]
                            groups = np.stack([ff[:, list(LONG_FACES)].sum(axis=1),
                                               ff[:, list(END_FACES)].sum(axis=1)], axis=1)  # (n, 2, 3)
                            fmean, fse = steady_mean(np.concatenate([ff.reshape(-1, 18), groups.reshape(-1, 6)],
                                                                    axis=1),
                                                     raw["travelled"], d.travel, d.steady_start, d.error_blocks)
                            rec.update(face_mean=fmean[:18].reshape(6, 3), face_se=fse[:18].reshape(6, 3),
                                       group_mean=fmean[18:].reshape(2, 3), group_se=fse[18:].reshape(2, 3),
                                       face_force=_chunk_means(ff, SERIES_POINTS))
                        if d.return_pass:  # straight back through the bed the first pass left (no restore)
                            back = drag_once(setup.engine, setup.state, raw["end"], float(angle), float(speed),
                                             d.travel, progress=display, done_steps=done, face_reader=reader,
                                             reverse=True)
                            done += back["time"].size
                            rec.update(return_record(back, d))
                        _atomic_npz(part, **rec)
                    dr = steady_drift(rec["travelled"], rec["force"], d.travel, d.steady_start)
                    for ci, c in enumerate(("F_par", "F_perp", "F_lift")):
                        mean[c][ki, si, ai] = rec["mean"][ci]
                        se[c][ki, si, ai] = rec["se"][ci]
                        drift[c][ki, si, ai] = dr[ci]
                    if with_faces:
                        for key in ("mean", "se", "group_mean", "group_se"):
                            fm[key][ki, si, ai] = rec["face_" + key if key in ("mean", "se") else key]
                    if wake is not None:
                        for key in wake:
                            wake[key][ki, si, ai] = rec["ret_" + key]
                    series[(ki, si, ai)] = rec
                    overlaps[(ki, si, ai)] = (float(rec["mean_overlap_over_diameter"]),
                                              float(rec["max_overlap_over_diameter"]))
            display.stop()
    finally:
        display.stop()
    wall = time.perf_counter() - t_start

    measured = {"psi": psi, "speed": speeds, "length_factor": factors, "mean": mean, "se": se, "drift": drift,
                "faces": fm, "wake": wake, "series": series, "overlaps": overlaps, "setup": setup_info,
                "surface_height": surface, "packing_fraction": packing, "bed_source": bed_source,
                "n_bed_particles": bed_info["n_bed_particles"], "wall_time_s": wall}
    return analyse_and_write(cfg, out, measured)


def analyse_and_write(cfg, out, measured: dict) -> dict:
    """Everything after the DEM: the analysis of the measured drags and every output file; returns the summary.

    ``measured`` (what ``run_drag`` collects; a test can build it from synthetic forces): psi (A,) [rad],
    speed (S,), length_factor (K,); mean, se, drift: {F_par, F_perp, F_lift} (K, S, A) [N]; faces: None or
    {mean, se (K, S, A, 6, 3), rest, rest_se (K, 6, 3), optional group_mean, group_se (K, S, A, 2, 3): the
    long faces' and the end faces' summed force, block-averaged as sums} [N, world]; series {(k, s, a): record}, overlaps
    {(k, s, a): (mean, max)}, setup (list), surface_height, packing_fraction, bed_source ("settled", "cache" or
    "parts": where this invocation's bed came from), n_bed_particles, wall_time_s (this invocation's); optional
    wake (drag.return_pass): None or {mean, se, drift (K, S, A, 3): the return pass's
    (F_par, F_perp, F_lift) opposing the return motion [N], optional group_mean, group_se (K, S, A, 2, 3) [N,
    world]}; a series record may then hold ret_time, ret_travelled, ret_force."""
    m = measured
    factors = np.asarray(m["length_factor"], float)
    lengths = factors * cfg.robot.link_length
    result = _analyse(cfg, m["psi"], m["speed"], factors, lengths, m["mean"], m["se"], m["packing_fraction"])
    result["drift"] = m["drift"]
    if m.get("faces") is not None:
        result["faces"] = face_analysis(cfg, result, m["faces"])
        result.update({"faces_" + k: np.asarray(m["faces"][k], float) for k in ("mean", "se", "rest", "rest_se")})
    if m.get("wake") is not None:
        result["wake"] = wake_analysis(result, m["wake"])
    result.update({k: m[k] for k in ("series", "overlaps", "setup", "surface_height", "packing_fraction",
                                     "bed_source", "n_bed_particles", "wall_time_s")})
    return _write_outputs(cfg, Path(out), result)


def _analyse(cfg, psi, speeds, factors, lengths, mean, se, packing) -> dict:
    per_length = {c: mean[c] / lengths[:, None, None] for c in mean}
    se_per_length = {c: se[c] / lengths[:, None, None] for c in se}
    res = {"psi": psi, "speed": speeds, "length_factor": factors, "link_length": lengths, "mean": mean, "se": se,
           "per_length": per_length, "se_per_length": se_per_length,
           "inertial_number": inertial_number(speeds, cfg, packing)}
    if factors.size >= 2:
        side, end = {}, {}
        for c in ("F_par", "F_perp"):
            f, f_end, se_f, se_end = separate_end_force(lengths, mean[c], se[c])
            side[c], side["se_" + c], end[c], end["se_" + c] = f, se_f, f_end, se_end
        res["side"], res["end"] = side, end
        law = {"F_par": side["F_par"], "F_perp": side["F_perp"], "se_F_par": side["se_F_par"],
               "se_F_perp": side["se_F_perp"]}
        res["law_basis"] = "side"
    else:
        law = {"F_par": per_length["F_par"][0], "F_perp": per_length["F_perp"][0],
               "se_F_par": se_per_length["F_par"][0], "se_F_perp": se_per_length["F_perp"][0]}
        res["law_basis"] = "total"
    res["law_data"] = law
    fits = []
    for si in range(speeds.size):
        if psi.size >= 3:
            try:
                fit, r2 = fit_maladen(psi, law["F_par"][si], law["F_perp"][si])
            except Exception as err:  # noqa: BLE001 - a failed fit is reported in the summary, not fatal
                fit, r2 = None, {"error": str(err)}
        else:
            fit, r2 = None, {"error": f"need at least 3 angles to fit, got {psi.size}"}
        fits.append((fit, r2))
    res["fits"] = fits
    res["law_speed_index"] = int(np.argmin(speeds))
    return res


def _opposing(force):
    """(F_par, F_perp, F_lift) = (-F.x, -F.y, F.z) of world-frame forces (..., 3): the drag convention."""
    force = np.asarray(force, float)
    return np.stack([-force[..., 0], -force[..., 1], force[..., 2]], axis=-1)


def reference_length_index(factors) -> int:
    """The dragged length the face laws are fitted on: the one closest to the robot's own link (factor 1)."""
    return int(np.argmin(np.abs(np.asarray(factors, float) - 1.0)))


def face_analysis(cfg, res: dict, faces: dict) -> dict:
    """The split of the drag force by faces (module docstring, "Faces"): long faces -> per-length side law, end
    faces -> end-face law against phi, the two-length cross-check. Pure numpy on the measured means."""
    psi, speeds, factors, lengths = res["psi"], res["speed"], res["length_factor"], res["link_length"]
    mean, se, rest, rest_se = (np.asarray(faces[k], float) for k in ("mean", "se", "rest", "rest_se"))
    long_f, end_f = mean[..., list(LONG_FACES), :].sum(axis=-2), mean[..., list(END_FACES), :].sum(axis=-2)
    if "group_se" in faces:
        se_long, se_end = (np.asarray(faces["group_se"], float)[..., i, :] for i in (0, 1))
    else:  # faces taken as independent
        se_long = np.sqrt((se[..., list(LONG_FACES), :] ** 2).sum(axis=-2))
        se_end = np.sqrt((se[..., list(END_FACES), :] ** 2).sum(axis=-2))
    total = np.stack([res["mean"][c] for c in ("F_par", "F_perp", "F_lift")], axis=-1)  # (K, S, A, 3) opposing
    long_c, end_c = _opposing(long_f), _opposing(end_f)
    se_long_c, se_end_c = np.abs(_opposing(se_long)), np.abs(_opposing(se_end))
    # faces sum to the link: |sum of the six faces - link force| relative to the largest link force component
    scale = max(float(np.max(np.abs(total))), 1e-300)
    closure = float(np.max(np.abs(long_c + end_c - total))) / scale

    width, height = cfg.robot.link_width, cfg.robot.link_height
    area = width * height
    A = psi.size
    lead_idx, trail_idx = np.zeros(A, int), np.zeros(A, int)
    phi_lead, phi_trail = np.zeros(A), np.zeros(A)
    shape = mean.shape[:3]
    N = {side: np.zeros(shape) for side in ("leading", "trailing")}
    T = {side: np.zeros(shape) for side in ("leading", "trailing")}
    se_N = {side: np.zeros(shape) for side in ("leading", "trailing")}
    se_T = {side: np.zeros(shape) for side in ("leading", "trailing")}
    excess = mean - rest[:, None, None]
    se_excess = np.sqrt(se ** 2 + rest_se[:, None, None] ** 2)
    for ai, angle in enumerate(psi):
        v = drag_direction(float(angle))  # the link is not rotated: body frame = world frame
        lead_idx[ai], trail_idx[ai] = leading_end_face(v)
        phi_lead[ai], phi_trail[ai] = face_phi(v, lead_idx[ai]), face_phi(v, trail_idx[ai])
        for side, f in (("leading", lead_idx[ai]), ("trailing", trail_idx[ai])):
            N[side][:, :, ai], T[side][:, :, ai] = end_face_stress(excess[:, :, ai, f], v, f, area)
            se_N[side][:, :, ai] = np.abs(se_excess[:, :, ai, f] @ FACE_NORMALS[f]) / area
            se_T[side][:, :, ai] = se_excess[:, :, ai, f, 1] / area

    ref, li = reference_length_index(factors), res["law_speed_index"]
    L = lengths[ref]
    out = {"reference_length_index": ref, "closure": closure, "area": area, "width": width, "height": height,
           "long": long_c, "se_long": se_long_c, "end": end_c, "se_end": se_end_c,
           "long_per_length": long_c / lengths[:, None, None, None],
           "se_long_per_length": se_long_c / lengths[:, None, None, None],
           "leading_face": lead_idx, "trailing_face": trail_idx, "phi_leading": phi_lead, "phi_trailing": phi_trail,
           "N": N, "T": T, "se_N": se_N, "se_T": se_T}
    # per-length side law from the four long faces of the reference link, at every speed
    side_fits = []
    for si in range(speeds.size):
        try:
            side_fits.append(fit_maladen(psi, out["long_per_length"][ref, si, :, 0],
                                         out["long_per_length"][ref, si, :, 1],
                                         name="dem-drag-side", units="N/m (force per unit length)"))
        except ValueError as err:
            side_fits.append((None, {"error": str(err)}))
    out["side_fits"] = side_fits
    # the whole-link fit of the same link (force / length, end faces folded in), what one length would calibrate
    whole_fits = []
    for si in range(speeds.size):
        try:
            whole_fits.append(fit_maladen(psi, res["per_length"]["F_par"][ref, si], res["per_length"]["F_perp"][ref, si],
                                          name="dem-drag-whole", units="N/m (force per unit length)"))
        except ValueError as err:
            whole_fits.append((None, {"error": str(err)}))
    out["whole_fits"] = whole_fits
    # end-face law from the leading (phi = psi) and trailing (phi = pi - psi) faces, at every speed like the side
    # law (the law file is the law speed's; the others show rate dependence in a prediction: drag_law_v2_<U>.json)
    phi = np.concatenate([phi_lead, phi_trail])
    normal = [np.concatenate([N["leading"][ref, si], N["trailing"][ref, si]]) for si in range(speeds.size)]
    tangential = [np.concatenate([T["leading"][ref, si], T["trailing"][ref, si]]) for si in range(speeds.size)]
    end_fits = []
    for n_si, t_si in zip(normal, tangential):
        try:
            end_fits.append(fit_end_face(phi, n_si, t_si, units="N/m^2 (force per unit face area)"))
        except ValueError as err:
            end_fits.append((None, {"error": str(err)}))
    out["end_fits"], out["end_fit"] = end_fits, end_fits[li]
    n_data, t_data = normal[li], tangential[li]
    out["end_face_data"] = {"phi": phi, "normal": n_data, "tangential": t_data}
    try:
        out["end_table"] = end_face_table(phi, n_data, np.maximum(t_data, 0.0))
    except ValueError as err:
        out["end_table"] = None
        out["end_table_error"] = str(err)
    # the two-length cross-check (it also folds in the long faces' end zones)
    if "end" in res:
        d = cfg.particles.diameter
        cross = {}
        for ci, c in enumerate(("F_par", "F_perp")):
            two, se_two = res["end"][c], res["end"]["se_" + c]                # (S, A) [N]
            faces_end, se_faces = end_c[ref, :, :, ci], se_end_c[ref, :, :, ci]
            zone = END_ZONE_DIAMETERS * 2.0 * d / L * np.abs(long_c[ref, :, :, ci])
            tol = 3.0 * np.hypot(se_two, se_faces) + zone
            cross[c] = {"two_length": two, "faces": faces_end, "difference": two - faces_end, "tolerance": tol,
                        "within": np.abs(two - faces_end) <= tol,
                        "side_two_length": res["side"][c], "side_faces": out["long_per_length"][ref, :, :, ci]}
        out["cross_check"] = cross
    return out


def _ratio_and_error(num, se_num, den, se_den):
    """num / den (NaN where den = 0) and its first-order standard error |r| sqrt((se_n/n)^2 + (se_d/d)^2)."""
    num, se_num, den, se_den = (np.asarray(x, float) for x in (num, se_num, den, se_den))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(den != 0, num / den, np.nan)
        se = np.abs(r) * np.sqrt((se_num / num) ** 2 + (se_den / den) ** 2)
    return r, se


def _horizontal(c, se_c):
    """|(F_par, F_perp)| of (..., 3) components and its first-order standard error."""
    h = np.hypot(c[..., 0], c[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        se = np.where(h > 0, np.hypot(c[..., 0] * se_c[..., 0], c[..., 1] * se_c[..., 1]) / h, 0.0)
    return h, se


def wake_analysis(res: dict, wake: dict) -> dict:
    """The return pass beside the first (module docstring, "Return pass"): both in the convention "positive when
    opposing that pass's motion", ratios return / first per component and of the horizontal magnitude
    |(F_par, F_perp)| (defined at every angle, where a component's ratio is not: F_par at 90 deg is ~0), with
    first-order errors; with faces the long-face / end-face split of both passes. Pure numpy.

    ``wake``: mean, se, drift (K, S, A, 3) of the return (already sign-corrected, ``return_record``); optional
    group_mean, group_se (K, S, A, 2, 3) [N, world] (long faces, end faces)."""
    first = np.stack([res["mean"][c] for c in ("F_par", "F_perp", "F_lift")], axis=-1)
    se_first = np.stack([res["se"][c] for c in ("F_par", "F_perp", "F_lift")], axis=-1)
    ret, se_ret = np.asarray(wake["mean"], float), np.asarray(wake["se"], float)
    ratio, se_ratio = _ratio_and_error(ret, se_ret, first, se_first)
    h_first, se_h_first = _horizontal(first, se_first)
    h_ret, se_h_ret = _horizontal(ret, se_ret)
    ratio_h, se_ratio_h = _ratio_and_error(h_ret, se_h_ret, h_first, se_h_first)
    out = {"first": first, "se_first": se_first, "return": ret, "se_return": se_ret,
           "drift_return": np.asarray(wake["drift"], float), "ratio": ratio, "se_ratio": se_ratio,
           "horizontal_first": h_first, "horizontal_return": h_ret, "ratio_horizontal": ratio_h,
           "se_ratio_horizontal": se_ratio_h}
    if wake.get("group_mean") is not None and "faces" in res:
        gm, gs = np.asarray(wake["group_mean"], float), np.asarray(wake["group_se"], float)
        fc = res["faces"]
        out["faces"] = {"long_first": fc["long"], "end_first": fc["end"],
                        "long_return": motion_components(gm[..., 0, :], reverse=True),
                        "end_return": motion_components(gm[..., 1, :], reverse=True),
                        "se_long_return": gs[..., 0, :], "se_end_return": gs[..., 1, :]}
        if wake.get("face_mean") is not None:  # each face's force on the return, world frame (K, S, A, 6, 3)
            out["faces"]["face_force_return"] = np.asarray(wake["face_mean"], float)
            out["faces"]["se_face_force_return"] = np.asarray(wake["face_se"], float)
        with np.errstate(divide="ignore", invalid="ignore"):
            for p in ("first", "return"):
                tot = out[p][..., :2]
                out["faces"][f"end_share_{p}"] = np.where(tot != 0, out["faces"][f"end_{p}"][..., :2] / tot, np.nan)
    return out


def _ratio(a, b):
    return float(a / b) if b != 0 else float("nan")


def _dragged(psi, deg):
    """(index, angle in degrees) of the dragged angle ``deg``, or (None, None) when it was not dragged (a summary
    ratio at an angle that was not dragged is left out, never taken from the nearest angle)."""
    hits = np.flatnonzero(np.abs(np.degrees(psi) - deg) < 1e-6)
    return (int(hits[0]), float(deg)) if hits.size else (None, None)


def _at(arr, *index):
    return None if any(i is None for i in index) else float(arr[index])


def _ratio_at(a, ia, b, ib):
    return None if ia is None or ib is None else _ratio(a[ia], b[ib])


def _write_outputs(cfg, out: Path, res: dict) -> dict:
    from validation.analysis.figures import drag_law_figure

    digest = cfg.drag_digest()
    psi, speeds = res["psi"], res["speed"]
    law = res["law_data"]
    li = res["law_speed_index"]
    fit, r2 = res["fits"][li]
    includes_ends = res["law_basis"] == "total"
    basis_text = ("the per-length side law f of F(L) = f L + F_end fitted over link lengths "
                  f"{', '.join(f'{x:g}' for x in res['link_length'])} m (end faces excluded)" if not includes_ends
                  else f"total force / link length of one {res['link_length'][0]:g} m link: the law INCLUDES the "
                       "two blunt end faces (give two drag.lengths_in_links to separate them)")
    def base_at(si):
        return (f"sandswim drag, DEM link-drag calibration, drag digest {digest}; link "
                f"{cfg.robot.link_length:g} x {cfg.robot.link_width:g} x {cfg.robot.link_height:g} m at "
                f"{cfg.robot.burial_depth:g} m burial in {cfg.particles.diameter:g} m spheres "
                f"(E = {cfg.particles.youngs_modulus:g} Pa); Maladen fit at U = {speeds[si]:g} m/s "
                f"(inertial number {res['inertial_number'][si]:.3g})")
    base = base_at(li)
    provenance = f"{base}; {basis_text}"

    # ---- law files
    law_paths = {}
    if fit is not None:
        law_obj = Maladen(C_S=fit.C_S, C_F=fit.C_F, C_L=fit.C_L, gamma=fit.gamma, name=f"dem-drag-{digest}",
                          provenance=provenance + f"; R^2 F_par {r2['F_par']:.4f}, F_perp {r2['F_perp']:.4f}, "
                                                  f"combined {r2['combined']:.4f}",
                          units="N/m (force per unit length)")
        doc = law_obj.to_dict()
        doc.update({"r2": r2, "speed": float(speeds[li]), "config_digest": digest,
                    "includes_end_faces": includes_ends})
        law_paths["maladen"] = _write_json(out / "drag_law.json", doc)
    tables = []
    for si, u in enumerate(speeds):
        tables.append({"speed": float(u), "psi": [float(x) for x in psi],
                       "F_par": [float(max(x, 0.0)) for x in law["F_par"][si]],
                       "F_perp": [float(max(x, 0.0)) for x in law["F_perp"][si]]})
    tab_doc = {"format": LAW_FORMAT, "kind": "tabulated", "name": f"dem-drag-table-{digest}",
               "units": "N/m (force per unit length)",
               "provenance": provenance.replace("Maladen fit at", "measured table (one per speed); fit reported at")
               + "; negative noise clipped to 0", "tables": tables, "config_digest": digest,
               "includes_end_faces": includes_ends}
    if psi.size >= 2:
        law_paths["tabulated"] = _write_json(out / "drag_law_tabulated.json", tab_doc)
    if "faces" in res:
        for si, u in enumerate(speeds):
            v2 = _law_v2_doc(cfg, res, base_at(si), si)
            if v2 is not None:
                key, name = ("v2", "drag_law_v2.json") if si == li else (f"v2_{u:g}", v2_law_name(u))
                law_paths[key] = _write_json(out / name, v2)

    # ---- HDF5
    h5_path = out / "drag.h5"
    with atomic_path(h5_path) as tmp, h5py.File(tmp, "w") as h5:
        def put(name, arr):
            ds = h5.create_dataset(name, data=np.asarray(arr))
            base = name.split("/")[-1].removeprefix("se_")
            if base in UNITS:
                ds.attrs["units"] = UNITS[base]
        put("psi", psi)
        put("speed", speeds)
        put("length_factor", res["length_factor"])
        put("link_length", res["link_length"])
        for c in ("F_par", "F_perp", "F_lift"):
            put(c, res["mean"][c])
            put("se_" + c, res["se"][c])
        for c in ("F_par", "F_perp"):
            put(c + "_per_length", res["per_length"][c])
            put("se_" + c + "_per_length", res["se_per_length"][c])
            put("law_" + c, law[c])
            put("se_law_" + c, law["se_" + c])
        h5["F_par_per_length"].attrs["units"] = "N/m"
        h5["F_perp_per_length"].attrs["units"] = "N/m"
        if "side" in res:
            for c in ("F_par", "F_perp"):
                put("side_" + c, res["side"][c])
                put("se_side_" + c, res["side"]["se_" + c])
                put("end_" + c, res["end"][c])
                put("se_end_" + c, res["end"]["se_" + c])
        for c in ("F_par", "F_perp", "F_lift"):
            put("drift_" + c, res["drift"][c])
        put("inertial_number", res["inertial_number"])
        coef = np.full((speeds.size, 4), np.nan)
        r2s = np.full((speeds.size, 3), np.nan)
        for si, (f, r) in enumerate(res["fits"]):
            if f is not None:
                coef[si] = f.C_S, f.C_F, f.C_L, f.gamma
                r2s[si] = r["F_par"], r["F_perp"], r["combined"]
        put("fit_coefficients", coef)
        put("fit_r2", r2s)
        grp = h5.create_group("series")
        for (ki, si, ai), rec in res["series"].items():
            g = grp.create_group(f"L{ki}_U{si}_A{ai}")
            g.attrs.update({"length_factor": float(res["length_factor"][ki]), "speed": float(speeds[si]),
                            "psi": float(psi[ai])})
            for name in ("time", "travelled", "force", "torque"):
                g.create_dataset(name, data=rec[name]).attrs["units"] = UNITS.get(name, "N m")
            if "face_force" in rec:  # the dragged link is not rotated: its own axes are the world's
                g.create_dataset("face_force", data=rec["face_force"]).attrs["units"] = FACE_UNITS
                g.create_dataset("face_force_link", data=on_link_axes(rec["face_force"], np.eye(3))
                                 ).attrs["units"] = FACE_LINK_UNITS
                g.attrs["leading_face"] = FACE_NAMES[int(res["faces"]["leading_face"][ai])] if "faces" in res \
                    else ""
            if "ret_force" in rec:  # the return pass (drag.return_pass), along -U from where the first ended
                for name in ("time", "travelled", "force"):
                    g.create_dataset("return_" + name, data=rec["ret_" + name]).attrs["units"] = UNITS[name]
        if "faces" in res:
            _write_faces_h5(h5.create_group("faces"), res)
        if "wake" in res:
            _write_wake_h5(h5.create_group("wake"), res["wake"])
        h5.attrs["units"] = json.dumps(UNITS)
        h5.attrs["conventions"] = CONVENTIONS
        h5.attrs["config"] = json.dumps(cfg.resolved(), sort_keys=True)
        h5.attrs["config_digest"] = digest
        h5.attrs["inertial_number"] = np.asarray(res["inertial_number"])
        h5.attrs["law_speed"] = float(speeds[li])
        h5.attrs["law_basis"] = res["law_basis"]
        h5.attrs["steady_start"] = float(cfg.drag.steady_start)
        h5.attrs["error_blocks"] = int(cfg.drag.error_blocks)
        h5.attrs["provenance"] = provenance

    # ---- summary
    summary = _summary(cfg, res, provenance)
    # the files beside the summary, relative to its folder, so that the folder reads the same in any checkout
    files = {"h5": h5_path, **law_paths, "figure": drag_law_figure(read_drag(h5_path), out)}
    if "wake" in res:
        files["wake_figure"] = wake_figure(res, out)
    summary["files"] = {k: os.path.relpath(v, out) for k, v in files.items()}
    summary["files"]["summary"] = os.path.relpath(_write_json(out / "drag_summary.json", summary), out)
    return summary


def _summary(cfg, res, provenance) -> dict:
    psi, speeds = res["psi"], res["speed"]
    law = res["law_data"]
    i0, a0 = _dragged(psi, 0.0)
    i45, a45 = _dragged(psi, 45.0)
    i90, a90 = _dragged(psi, 90.0)
    per_speed = []
    for si, u in enumerate(speeds):
        fit, r2 = res["fits"][si]
        entry = {"speed": float(u), "inertial_number": float(res["inertial_number"][si]),
                 "F_par_0": _at(law["F_par"], si, i0), "F_perp_90": _at(law["F_perp"], si, i90),
                 "F_perp_90_over_F_par_0": _ratio_at(law["F_perp"][si], i90, law["F_par"][si], i0),
                 "F_perp_45_over_F_perp_90": _ratio_at(law["F_perp"][si], i45, law["F_perp"][si], i90),
                 "total_F_perp_90_over_F_par_0": [_ratio_at(res["mean"]["F_perp"][k, si], i90,
                                                            res["mean"]["F_par"][k, si], i0)
                                                  for k in range(res["length_factor"].size)],
                 "fit": None if fit is None else {"C_S": fit.C_S, "C_F": fit.C_F, "C_L": fit.C_L,
                                                  "gamma": fit.gamma, "r2": r2},
                 "fit_error": r2.get("error")}
        if fit is not None:
            entry["fit_F_perp_45_over_max"] = float(fit.F_perp(np.pi / 4) / fit.F_perp(np.pi / 2))
            entry["fit_F_perp_90_over_F_par_0"] = float(fit.F_perp(np.pi / 2) / fit.F_par(0.0))
        per_speed.append(entry)
    # rate dependence: relative change of every measured law point against the slowest speed
    ref = int(np.argmin(speeds))
    scale = max(float(np.max(np.abs(law["F_perp"][ref]))), 1e-300)
    rate = [{"speed": float(u), "max_abs_change_over_max_F_perp": float(np.max(np.abs(
        np.concatenate([law["F_par"][si] - law["F_par"][ref], law["F_perp"][si] - law["F_perp"][ref]]))) / scale),
        "mean_ratio_to_slowest": float(np.mean(np.concatenate([law["F_par"][si], law["F_perp"][si]]))
                                       / np.mean(np.concatenate([law["F_par"][ref], law["F_perp"][ref]])))}
        for si, u in enumerate(speeds)]
    ov = np.array(list(res["overlaps"].values())) if res["overlaps"] else np.zeros((0, 2))
    # steadiness: |second-half - first-half mean| / |mean| where the component is at least 20 % of its largest value
    rel = []
    for c in ("F_par", "F_perp"):
        m, dr = res["mean"][c], res["drift"][c]
        big = np.abs(m) >= 0.2 * np.max(np.abs(m), axis=2, keepdims=True)
        rel.append(np.where(big, np.abs(dr) / np.maximum(np.abs(m), 1e-300), 0.0))
    worst = np.maximum(*rel)  # (K, S, A)
    out = {"config_digest": cfg.drag_digest(), "provenance": provenance, "law_basis": res["law_basis"],
           "law_speed": float(speeds[res["law_speed_index"]]),
           "angles_used_deg": {"0": a0, "45": a45, "90": a90},
           "angles_not_dragged_deg": [a for a, i in ((0.0, i0), (45.0, i45), (90.0, i90)) if i is None],
           "per_speed": per_speed, "rate_dependence": rate,
           "inertial_number": [float(x) for x in res["inertial_number"]],
           "psi_deg": [float(x) for x in np.degrees(psi)],
           "law_F_par": law["F_par"].tolist(), "law_F_perp": law["F_perp"].tolist(),
           "law_se_F_par": law["se_F_par"].tolist(), "law_se_F_perp": law["se_F_perp"].tolist(),
           "surface_height": res["surface_height"], "packing_fraction": res["packing_fraction"],
           "n_bed_particles": res["n_bed_particles"], "bed_source": res["bed_source"],
           "setup": res["setup"], "wall_time_s": res["wall_time_s"],
           "steady_drift": {"max_relative": float(worst.max()),
                            "at": {"length_factor": float(res["length_factor"][np.unravel_index(worst.argmax(),
                                                                                            worst.shape)[0]]),
                                   "speed": float(speeds[np.unravel_index(worst.argmax(), worst.shape)[1]]),
                                   "psi_deg": float(np.degrees(psi[np.unravel_index(worst.argmax(),
                                                                                    worst.shape)[2]]))},
                            "per_angle_max": worst.max(axis=(0, 1)).tolist(),
                            "note": "|second-half - first-half mean| / |mean| over the steady window"},
           "mean_overlap_over_diameter": float(ov[:, 0].mean()) if ov.size else None,
           "max_overlap_over_diameter": float(ov[:, 1].max()) if ov.size else None,
           "lammps_reference": {"F_perp_90_over_F_par_0": 2.1, "F_perp_45_over_max": 0.9,
                                "note": "one 14.7 cm link, 5.5 cm burial, 4 cm/s, 6 mm spheres (REFERENCE.md 6)"}}
    mob = np.full(worst.shape + (len(MOBILIZATION_FRACTIONS),), np.nan)
    for (k, si, a), rec in res["series"].items():
        steady = float(np.hypot(res["mean"]["F_par"][k, si, a], res["mean"]["F_perp"][k, si, a]))
        mob[k, si, a] = mobilization_travel(np.asarray(rec["travelled"]), np.asarray(rec["force"]), steady)
    out["mobilization"] = {"fractions": list(MOBILIZATION_FRACTIONS),
                           "travel": np.where(np.isnan(mob), None, mob).tolist(),
                           "units": "m, (length, speed, psi, fraction)",
                           "note": "travel from rest at which the horizontal force (series chunk means) first "
                                   "reaches each fraction of its steady mean (mobilization_travel; null: never)"}
    if "side" in res:
        out["end_face"] = {"F_par": res["end"]["F_par"].tolist(), "F_perp": res["end"]["F_perp"].tolist(),
                           "se_F_par": res["end"]["se_F_par"].tolist(),
                           "se_F_perp": res["end"]["se_F_perp"].tolist(), "units": "N"}
    out["faces"] = _faces_summary(cfg, res) if "faces" in res else {
        "available": False, "note": "this dem engine reports no per-face forces: whole-link law only"}
    if "wake" in res:
        out["wake"] = _wake_summary(res)
    return out


def _fit_entry(fit, r2):
    if fit is None:
        return {"error": r2.get("error")}
    return {"C_S": fit.C_S, "C_F": fit.C_F, "C_L": fit.C_L, "gamma": fit.gamma, "r2": r2}


def v2_law_name(speed: float) -> str:
    """The file of the face-split law fitted at a drag speed other than the law speed, e.g.
    drag_law_v2_U0.3.json (0.3 m/s): the same law at the swimmer's faster link speeds, to predict with beside the
    calibrated one (rate dependence in RFT's terms)."""
    return f"drag_law_v2_U{speed:g}.json"


def _law_v2_doc(cfg, res, provenance, si):
    """The sandswim-law/2 file of the face split at drag speed index ``si`` (side law from the long faces,
    end-face law from the end faces), applied to the config's robot with the inner faces shielded; None when
    either fit failed."""
    fc = res["faces"]
    side, side_r2 = fc["side_fits"][si]
    face, face_r2 = fc["end_fits"][si]
    if side is None or face is None:
        return None
    L = res["link_length"][fc["reference_length_index"]]
    text = (f"{provenance}; FACE SPLIT of the {L:g} m link: side law = force of the four long faces (sides, top, "
            f"bottom) per unit length, Maladen fit R^2 F_par {side_r2['F_par']:.4f}, F_perp {side_r2['F_perp']:.4f}; "
            f"end-face law = the end faces' force in excess of rest per unit face area "
            f"({cfg.robot.link_width:g} x {cfg.robot.link_height:g} m) against phi (leading phi = psi, trailing "
            f"pi - psi), R^2 normal {face_r2['normal']:.4f}, tangential {face_r2['tangential']:.4f}")
    side = Maladen(C_S=side.C_S, C_F=side.C_F, C_L=side.C_L, gamma=side.gamma, name=f"dem-drag-side-{cfg.drag_digest()}",
                   provenance=text, units="N/m (force per unit length)")
    face = type(face)(leading=face.leading, trailing=face.trailing, provenance=text, units=face.units)
    at = "" if si == res["law_speed_index"] else f"-U{res['speed'][si]:g}"
    law = LawWithEndFaces(side=side, end_face=face, length_unit="m", name=f"dem-drag-v2-{cfg.drag_digest()}{at}",
                          provenance=text, units="side N/m, end_face N/m^2",
                          **face_dimensions(cfg.geometry(), "m"))
    doc = law.to_dict()
    doc.update({"r2": {"side": side_r2, "end_face": face_r2}, "speed": float(res["speed"][si]),
                "config_digest": cfg.drag_digest(), "includes_end_faces": False,
                "v1_law": "drag_law.json (sandswim-law/1: " + (
                    "the whole-link fit, end faces included)" if res["law_basis"] == "total" else
                    "the two-length side law f of F(L) = f L + F_end)")})
    return doc


def _faces_summary(cfg, res) -> dict:
    fc = res["faces"]
    psi, li, ref = res["psi"], res["law_speed_index"], fc["reference_length_index"]
    total = np.stack([res["mean"][c] for c in ("F_par", "F_perp")], axis=-1)[ref, li]  # (A, 2)
    long_c, end_c = fc["long"][ref, li, :, :2], fc["end"][ref, li, :, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(np.abs(total) > 0, end_c / total, np.nan)
    side_fit, side_r2 = fc["side_fits"][li]
    end_fit, end_r2 = fc["end_fit"]
    whole_fit, whole_r2 = fc["whole_fits"][li]
    out = {"available": True, "rule": FACE_RULE, "faces": list(FACE_NAMES),
           "reference_length": float(res["link_length"][ref]), "speed": float(res["speed"][li]),
           "face_area": fc["area"], "closure_max_relative": fc["closure"],
           "psi_deg": [float(x) for x in np.degrees(psi)],
           "split": {"total_F_par": total[:, 0].tolist(), "total_F_perp": total[:, 1].tolist(),
                     "long_faces_F_par": long_c[:, 0].tolist(), "long_faces_F_perp": long_c[:, 1].tolist(),
                     "end_faces_F_par": end_c[:, 0].tolist(), "end_faces_F_perp": end_c[:, 1].tolist(),
                     "end_share_F_par": share[:, 0].tolist(), "end_share_F_perp": share[:, 1].tolist(),
                     "units": "N (the reference link at the law speed)"},
           "leading_face": [FACE_NAMES[i] for i in fc["leading_face"]],
           "end_face_stress": {"phi_leading_deg": np.degrees(fc["phi_leading"]).tolist(),
                               "phi_trailing_deg": np.degrees(fc["phi_trailing"]).tolist(),
                               **{f"{q}_{side}": fc[q][side][ref, li].tolist() for q in ("N", "T")
                                  for side in ("leading", "trailing")},
                               "rest_normal_stress": [float(-(fc_rest @ FACE_NORMALS[f]) / fc["area"])
                                                      for f, fc_rest in ((f, res["faces_rest"][ref][f])
                                                                         for f in END_FACES)],
                               "units": "N/m^2 in excess of rest (rest_normal_stress: at rest, faces -x, +x)"},
           "side_law": _fit_entry(side_fit, side_r2), "end_face_law": (
               {"leading": asdict(end_fit.leading), "trailing": asdict(end_fit.trailing), "r2": end_r2}
               if end_fit is not None else {"error": end_r2.get("error")}),
           "whole_link_law": _fit_entry(whole_fit, whole_r2)}
    if res["law_basis"] == "side":
        out["two_length_side_law"] = _fit_entry(*res["fits"][li])
    if side_fit is not None and whole_fit is not None:
        out["side_F_perp_90_over_F_par_0"] = float(side_fit.F_perp(np.pi / 2) / side_fit.F_par(0.0))
        out["whole_F_perp_90_over_F_par_0"] = float(whole_fit.F_perp(np.pi / 2) / whole_fit.F_par(0.0))
    if "cross_check" in fc:
        cc = fc["cross_check"]
        out["two_length_cross_check"] = {
            "tolerance": f"|F_end(two lengths) - F_end(end faces)| <= 3 combined standard errors + the force of "
                         f"the long faces' end zones, {END_ZONE_DIAMETERS:g} particle diameter at each end: "
                         f"2 x {END_ZONE_DIAMETERS:g} d / L x |long-face force| (the two-length difference also "
                         f"folds in those zones)",
            "all_within": bool(all(np.all(cc[c]["within"]) for c in cc)),
            **{c: {k: np.asarray(v).tolist() for k, v in cc[c].items()} for c in cc},
            "units": "N (end forces), N/m (side_*), per speed and angle"}
    return out


def _write_faces_h5(g, res):
    """Group ``faces/`` of drag.h5 (module docstring, "Faces")."""
    fc = res["faces"]

    def put(name, arr, units):
        g.create_dataset(name, data=np.asarray(arr)).attrs["units"] = units

    put("face_force", res["faces_mean"], FACE_UNITS)
    put("se_face_force", res["faces_se"], FACE_UNITS)
    put("face_force_link", on_link_axes(res["faces_mean"], np.eye(3)), FACE_LINK_UNITS)
    put("face_rest", res["faces_rest"], FACE_UNITS + ", held at rest before the drags")
    put("se_face_rest", res["faces_rest_se"], FACE_UNITS)
    for part in ("long", "end"):
        for ci, c in enumerate(("F_par", "F_perp", "F_lift")):
            put(f"{part}_{c}", fc[part][..., ci], "N")
            put(f"se_{part}_{c}", fc["se_" + part][..., ci], "N")
        if part == "long":
            for ci, c in enumerate(("F_par", "F_perp")):
                put(f"long_{c}_per_length", fc["long_per_length"][..., ci], "N/m")
                put(f"se_long_{c}_per_length", fc["se_long_per_length"][..., ci], "N/m")
    put("leading_face", fc["leading_face"], "face index (0..5 in face_names)")
    put("trailing_face", fc["trailing_face"], "face index (0..5 in face_names)")
    put("phi_leading", fc["phi_leading"], "rad")
    put("phi_trailing", fc["phi_trailing"], "rad")
    for q in ("N", "T"):
        for side in ("leading", "trailing"):
            put(f"{q}_{side}", fc[q][side], "N/m^2 (in excess of rest)")
            put(f"se_{q}_{side}", fc["se_" + q][side], "N/m^2")
    coef = np.full((res["speed"].size, 4), np.nan)
    for si, (f, _) in enumerate(fc["side_fits"]):
        if f is not None:
            coef[si] = f.C_S, f.C_F, f.C_L, f.gamma
    put("side_fit_coefficients", coef, "N/m (C_S, C_F, C_L), 1 (gamma): Maladen fit of the long faces per length")
    coef = np.full((res["speed"].size, 4), np.nan)
    for si, (f, _) in enumerate(fc["whole_fits"]):
        if f is not None:
            coef[si] = f.C_S, f.C_F, f.C_L, f.gamma
    put("whole_fit_coefficients", coef, "N/m (C_S, C_F, C_L), 1 (gamma): Maladen fit of the reference link's force "
                                        "per length (end faces folded in)")
    face = fc["end_fit"][0]
    end_coef = np.full((2, 4), np.nan) if face is None else np.array(
        [[c.C_S, c.C_F, c.C_L, c.gamma] for c in (face.leading, face.trailing)])
    put("end_fit_coefficients", end_coef, "N/m^2 (C_S, C_F, C_L), 1 (gamma): leading, trailing (EndFaceMaladen)")
    for k in ("phi", "normal", "tangential"):
        put(f"end_face_data_{k}", fc["end_face_data"][k], "rad" if k == "phi" else "N/m^2")
    g.attrs["face_names"] = json.dumps(list(FACE_NAMES))
    g.attrs["rule"] = FACE_RULE
    g.attrs["reference_length_index"] = int(fc["reference_length_index"])
    g.attrs["face_area"] = float(fc["area"])
    g.attrs["closure_max_relative"] = float(fc["closure"])
    g.attrs["conventions"] = (
        "Arrays (K lengths, S speeds, A angles[, 6 faces, 3]). long_* = sides + bottom + top, end_* = the two end "
        "faces, in the drag convention (F_par = -F.x, F_perp = -F.y, F_lift = F.z). Leading end face: v.n_out > 0 "
        "(+x at v.n = 0); phi_leading = psi, phi_trailing = pi - psi. N = -(F - F_rest).n / A, "
        "T = -(F - F_rest).e sgn(v.e) / A, e = body y, A = link_width x link_height.")


WAKE_CONVENTIONS = (
    "Return pass (drag.return_pass): after the first pass of each (length, speed, psi) the link is dragged straight "
    "back along -U (cos psi, sin psi, 0) over the same travel through the bed the first pass left (no restore). "
    "Both passes in the convention 'positive when opposing that pass's motion': first (-F.x, -F.y, F.z), return "
    "(F.x, F.y, F.z); F_lift = F.z in both. Steady window and block errors as the first pass's. ratio_* = return / "
    "first (NaN where the first is 0); ratio_horizontal = |(F_par, F_perp)| return / first; se_* first-order. "
    "Arrays (K lengths, S speeds, A angles[, 3 = F_par, F_perp, F_lift]). On the return the end faces swap roles "
    "(the first pass's trailing face leads). The law is fitted to the first pass only.")


def _wake_cases(res) -> list:
    w = res["wake"]
    psi, speeds, factors = res["psi"], res["speed"], res["length_factor"]
    comps = ("F_par", "F_perp", "F_lift")
    cases = []
    for idx in np.ndindex(w["first"].shape[:3]):
        ki, si, ai = idx
        case = {"length_factor": float(factors[ki]), "speed": float(speeds[si]),
                "psi_deg": float(np.degrees(psi[ai]))}
        for p in ("first", "return"):
            case[p] = {c: float(w[p][idx][i]) for i, c in enumerate(comps)}
            case[p].update({"se_" + c: float(w["se_" + p][idx][i]) for i, c in enumerate(comps)})
            case[p]["horizontal"] = float(w["horizontal_" + p][idx])
        case["return_over_first"] = {c: float(w["ratio"][idx][i]) for i, c in enumerate(comps)}
        case["return_over_first"].update({"se_" + c: float(w["se_ratio"][idx][i]) for i, c in enumerate(comps)})
        case["return_over_first"]["horizontal"] = float(w["ratio_horizontal"][idx])
        case["return_over_first"]["se_horizontal"] = float(w["se_ratio_horizontal"][idx])
        case["return_drift"] = {c: float(w["drift_return"][idx][i]) for i, c in enumerate(comps)}
        if "faces" in w:
            f = w["faces"]
            case["faces"] = {f"{part}_{p}": {c: float(f[f"{part}_{p}"][idx][i]) for i, c in enumerate(comps)}
                             for part in ("long", "end") for p in ("first", "return")}
            case["faces"].update({f"end_share_{p}": {c: float(f[f"end_share_{p}"][idx][i])
                                                     for i, c in enumerate(comps[:2])} for p in ("first", "return")})
        cases.append(case)
    return cases


def _wake_summary(res) -> dict:
    """drag_summary.json ``wake``: the return pass beside the first, per (length, speed, psi)."""
    w = res["wake"]
    rh = w["ratio_horizontal"][np.isfinite(w["ratio_horizontal"])]
    return {"return_pass": True, "conventions": WAKE_CONVENTIONS,
            "units": "N (forces), 1 (ratios)", "faces": "faces" in w,
            "ratio_horizontal_mean": float(rh.mean()) if rh.size else None,
            "ratio_horizontal_min": float(rh.min()) if rh.size else None,
            "ratio_horizontal_max": float(rh.max()) if rh.size else None,
            "cases": _wake_cases(res)}


def _write_wake_h5(g, w: dict):
    """Group ``wake/`` of drag.h5 (``WAKE_CONVENTIONS``)."""
    def put(name, arr, units):
        g.create_dataset(name, data=np.asarray(arr)).attrs["units"] = units

    for i, c in enumerate(("F_par", "F_perp", "F_lift")):
        put(c, w["return"][..., i], "N (return pass, opposing the return motion)")
        put("se_" + c, w["se_return"][..., i], "N")
        put("first_" + c, w["first"][..., i], "N (first pass, as the top-level " + c + ")")
        put("drift_" + c, w["drift_return"][..., i], "N (second-half minus first-half mean of the return's window)")
        put("ratio_" + c, w["ratio"][..., i], "1 (return / first)")
        put("se_ratio_" + c, w["se_ratio"][..., i], "1")
    put("ratio_horizontal", w["ratio_horizontal"], "1 (|(F_par, F_perp)| return / first)")
    put("se_ratio_horizontal", w["se_ratio_horizontal"], "1")
    if "faces" in w:
        for key, arr in w["faces"].items():
            put(key, arr, FACE_UNITS + ", return pass" if "face_force" in key else
                "1 (end faces / link, F_par, F_perp)" if key.startswith("end_share") else
                "N (F_par, F_perp, F_lift opposing that pass's motion)")
    g.attrs["conventions"] = WAKE_CONVENTIONS


def wake_figure(res, out_dir) -> Path:
    """``drag_wake.png``: per speed, the reference length's F_par and F_perp against psi, first pass (filled) and
    return pass through the wake (open), with standard errors; below, the return / first ratio of the horizontal
    force |(F_par, F_perp)|."""
    from validation.analysis.figures import plt

    w = res["wake"]
    psi_deg = np.degrees(res["psi"])
    ref = reference_length_index(res["length_factor"])
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(7.0, 6.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    colours = plt.cm.viridis(np.linspace(0.0, 0.8, max(res["speed"].size, 1)))
    for si, u in enumerate(res["speed"]):
        col = colours[si]
        for i, (c, mk) in enumerate((("F_par", "s"), ("F_perp", "o"))):
            ax.errorbar(psi_deg, w["first"][ref, si, :, i], yerr=w["se_first"][ref, si, :, i], fmt=mk + "-",
                        color=col, ms=5, capsize=2, label=f"{u:g} m/s {c} first pass")
            ax.errorbar(psi_deg, w["return"][ref, si, :, i], yerr=w["se_return"][ref, si, :, i], fmt=mk + "--",
                        color=col, mfc="none", ms=6, capsize=2, label=f"{u:g} m/s {c} return (wake)")
        axr.errorbar(psi_deg, w["ratio_horizontal"][ref, si], yerr=w["se_ratio_horizontal"][ref, si], fmt="o-",
                     color=col, capsize=2, label=f"{u:g} m/s")
    axr.axhline(1.0, color="0.5", lw=0.8)
    ax.set(ylabel="force opposing the motion (N)",
           title=f"Drag through its own wake: link of {res['link_length'][ref]:g} m")
    axr.set(xlabel=r"angle $\psi$ between velocity and axis (deg)", ylabel="|F| return / first", xlim=(-2, 92))
    ax.legend(fontsize=7)
    axr.legend(fontsize=7)
    for a in (ax, axr):
        a.grid(alpha=0.3)
    path = Path(out_dir) / "drag_wake.png"
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _write_json(path: Path, doc) -> Path:
    atomic_write_text(path, json.dumps(doc, indent=2, default=_json_default) + "\n")
    return path


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def read_drag(path) -> dict:
    """drag.h5 as a plain dict: every top-level dataset by name, ``attrs`` (dict), ``faces`` (the faces/ group's
    datasets and ``attrs``, when the run had per-face forces), ``series`` skipped."""
    def attrs(obj):
        return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in obj.attrs.items()}

    with h5py.File(path, "r") as h5:
        data = {name: h5[name][()] for name in h5 if isinstance(h5[name], h5py.Dataset)}
        data["attrs"] = attrs(h5)
        for group in ("faces", "wake"):
            if group in h5:
                g = h5[group]
                data[group] = {name: g[name][()] for name in g}
                data[group]["attrs"] = attrs(g)
    return data
