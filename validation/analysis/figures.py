"""The paper's RFT figures, drawn from saved study data (``validation.analysis.rft_study``), never from live solvers.

Axes in BL and radians; xi = A alpha_dot (paper sign). Each function writes one PNG and returns its path.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROWS = ("x", "y", r"\theta")
_PRED_STYLE = {"rft": ("-", "nonlinear RFT"), "connection": ("--", "connection integral"),
               "ccf": (":", "CCF area integral")}


def _save(fig, out_dir, name):
    path = Path(out_dir) / name
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def force_laws(data, out_dir):
    """Fig. 1c: F_par and F_perp vs psi, each law scaled to max F_par = 1."""
    psi = np.degrees(data["psi"])
    fig, ax = plt.subplots(figsize=(6, 4))
    colours = {"plastic-6mm": "tab:orange", "glass-3mm": "tab:red", "viscous": "tab:blue"}
    for name, colour in colours.items():
        fp, fn = data[f"law/{name}/F_par"], data[f"law/{name}/F_perp"]
        s = 1.0 / fp.max()
        ax.plot(psi, fp * s, color=colour, ls="--", label=f"{name} $F_\\parallel$")
        ax.plot(psi, fn * s, color=colour, ls="-", label=f"{name} $F_\\perp$")
    ax.set(xlabel=r"angle $\psi$ between velocity and axis (deg)", ylabel=r"force per length / max $F_\parallel$",
           title="Resistive force laws (scaled to equal max $F_\\parallel$)", xlim=(0, 90))
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    return _save(fig, out_dir, "fig1c_force_laws.png")


def body_velocity_fit(data, out_dir):
    """Fig. 2: xi components vs shape-velocity direction at alpha = (0.85, -1.14), with the fitted planes."""
    dirs, xi, A, r2 = data["fig2/alpha_dot"], data["fig2/xi"], data["fig2/A"], data["fig2/r2"]
    ang = np.degrees(np.arctan2(dirs[:, 1], dirs[:, 0])) % 360
    order = np.argsort(ang)
    fitted = dirs @ A.T
    shape = json.loads(data["attrs"]["fig2_shape"])
    fig, axes = plt.subplots(2, 3, figsize=(11, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    for r in range(3):
        ax, ax_err = axes[0, r], axes[1, r]
        ax.plot(ang[order], xi[order, r], "o", ms=4, label="force-balance solutions")
        ax.plot(ang[order], fitted[order, r], "-", label=f"fitted plane, $R^2$ = {r2[r]:.3f}")
        ax.set(title=f"$\\xi_{{{ROWS[r]}}}$", ylabel=f"$\\xi_{{{ROWS[r]}}}$ (BL or rad per rad of shape)")
        ax.legend(fontsize=7)
        ax_err.plot(ang[order], xi[order, r] - fitted[order, r], "k.-", ms=3)
        ax_err.set(xlabel=r"direction of $\dot\alpha$ (deg, unit $|\dot\alpha|$)", ylabel="fit error")
        for a in (ax, ax_err):
            a.grid(alpha=0.3)
    fig.suptitle(f"Granular body velocity vs shape velocity at $\\alpha$ = ({shape[0]}, {shape[1]}) rad")
    fig.tight_layout()
    return _save(fig, out_dir, "fig2_body_velocity_fit.png")


def connection_fields(data, out_dir, label="granular", circle_amplitude=1.0):
    """Fig. 3A: the three rows of A as vector fields over shape space, with a circle gait drawn."""
    a1, a2, A = data[f"{label}/alpha1"], data[f"{label}/alpha2"], data[f"{label}/A"]
    step = max(1, len(a1) // 20)
    g1, g2 = np.meshgrid(a1[::step], a2[::step], indexing="ij")
    t = np.linspace(0, 2 * np.pi, 200)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    for r, ax in enumerate(axes):
        u, v = A[::step, ::step, r, 0], A[::step, ::step, r, 1]
        ax.quiver(g1, g2, u, v, np.hypot(u, v), cmap="viridis")
        ax.plot(circle_amplitude * np.sin(t), circle_amplitude * np.cos(t), "r-", lw=1.5,
                label=f"circle gait, amplitude {circle_amplitude} rad (cw)")
        ax.set(xlabel=r"$\alpha_1$ (rad)", ylabel=r"$\alpha_2$ (rad)", aspect="equal",
               title=f"$A_{{{ROWS[r]}}}$ ({data['attrs']['frame']} frame)")
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Connection vector fields, {label} RFT ($\\xi = A\\,\\dot\\alpha$)")
    fig.tight_layout()
    return _save(fig, out_dir, "fig3a_connection_fields.png")


def ccf_maps(data, out_dir):
    """Fig. 4: CCFs x, y, theta, granular beside viscous, in the optimised frame; shared colour scale per row."""
    fig, axes = plt.subplots(3, 2, figsize=(8.5, 11))
    for r in range(3):
        vmax = max(np.abs(data[f"{lab}/ccf"][..., r]).max() for lab in ("granular", "viscous"))
        for c, lab in enumerate(("granular", "viscous")):
            a1, a2, ccf = data[f"{lab}/alpha1"], data[f"{lab}/alpha2"], data[f"{lab}/ccf"][..., r]
            ax = axes[r, c]
            im = ax.pcolormesh(a1, a2, ccf.T, cmap="RdBu_r", vmin=-vmax, vmax=vmax, shading="auto")
            ax.set(xlabel=r"$\alpha_1$ (rad)", ylabel=r"$\alpha_2$ (rad)", aspect="equal",
                   title=f"{lab} CCF$_{{{ROWS[r]}}}$")
            fig.colorbar(im, ax=ax, shrink=0.8, label="BL/rad$^2$" if r < 2 else "rad/rad$^2$")
    fig.suptitle(f"Constraint curvature functions ({data['attrs']['frame']} frame)")
    fig.tight_layout()
    return _save(fig, out_dir, "fig4_ccf.png")


def circle_sweep(data, out_dir):
    """Fig. 5A (RFT part): forward displacement per cycle vs circle amplitude, three predictions each."""
    amp = data["circle_amplitudes"]
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for lab, colour in (("granular", "tab:orange"), ("viscous", "tab:blue")):
        for key, (ls, name) in _PRED_STYLE.items():
            ax.plot(amp, data[f"{lab}/circle/{key}"][:, 0], ls=ls, color=colour, label=f"{lab}: {name}")
        ax.axhline(data[f"{lab}/butterfly/rft"][0], color=colour, lw=0.8, alpha=0.6)
    ax.set(xlabel="circle amplitude (rad), clockwise", ylabel="x displacement per cycle (BL)",
           title=f"Circle gaits ({data['attrs']['frame']} frame); thin lines: butterfly (RFT)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, out_dir, "fig5a_circle_sweep.png")


def figure8_sweep(data, out_dir):
    """Fig. 5B (RFT part): net rotation per cycle vs figure-eight amplitude."""
    amp = data["figure8_amplitudes"]
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for lab, colour in (("granular", "tab:orange"), ("viscous", "tab:blue")):
        for key, (ls, name) in _PRED_STYLE.items():
            ax.plot(amp, data[f"{lab}/figure8/{key}"][:, 2], ls=ls, color=colour, label=f"{lab}: {name}")
    ax.set(xlabel="figure-eight amplitude a (rad)", ylabel=r"net rotation per cycle (rad)",
           title="Figure-eight gaits: turning in place")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, out_dir, "fig5b_figure8_sweep.png")


RFT_FIGURES = (force_laws, body_velocity_fit, connection_fields, ccf_maps, circle_sweep, figure8_sweep)


def draw_rft_figures(data, out_dir):
    return [fig(data, out_dir) for fig in RFT_FIGURES]


def drag_law_figure(data, out_dir):
    """DEM analogue of Fig. 1c: link-drag forces per unit length vs psi (points +- standard error, one colour per
    speed), the Maladen fit of each speed, and the glass-3mm and plastic-6mm presets scaled to the same max F_par
    as the fit at the law speed. ``data``: ``validation.runs.drag.read_drag(drag.h5)``.

    With per-face forces (``data["faces"]``) a second panel and the face split: on the left also the four long
    faces' force per length at the law speed (the side law's data, diamonds) and its Maladen fit (thick grey), beside
    the whole-link fit; on the right the end-face law, normal N and tangential T stress in excess of rest against
    phi (leading phi < 90 deg, trailing > 90 deg) with the fitted face law."""
    from rft_model.calibrate import maladen_components
    from rft_model.laws import preset

    psi, speeds = np.asarray(data["psi"]), np.atleast_1d(data["speed"])
    coef = np.atleast_2d(data["fit_coefficients"])
    law_speed = float(data["attrs"].get("law_speed", speeds.min()))
    li = int(np.argmin(np.abs(speeds - law_speed)))
    grid = np.linspace(0.0, np.pi / 2, 181)
    faces = data.get("faces")
    fit_name = "two-length side-law fit" if data["attrs"].get("law_basis", "total") == "side" else "whole-link fit"
    if faces is None:
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
    else:
        fig, (ax, ax_end) = plt.subplots(1, 2, figsize=(14.5, 4.8), gridspec_kw={"width_ratios": [1.25, 1]})
    colours = plt.cm.viridis(np.linspace(0.0, 0.8, max(speeds.size, 1)))
    for si, u in enumerate(speeds):
        col = colours[si]
        lab = f"DEM {u:g} m/s"
        ax.errorbar(np.degrees(psi), data["law_F_par"][si], yerr=data["se_law_F_par"][si], fmt="s", color=col,
                    mfc="none", ms=5, capsize=2, label=f"{lab} $F_\\parallel$")
        ax.errorbar(np.degrees(psi), data["law_F_perp"][si], yerr=data["se_law_F_perp"][si], fmt="o", color=col,
                    ms=5, capsize=2, label=f"{lab} $F_\\perp$")
        if np.all(np.isfinite(coef[si])):
            fp, fn = maladen_components(grid, *coef[si])
            r2 = data["fit_r2"][si]
            ax.plot(np.degrees(grid), fp, "--", color=col, lw=1.2)
            ax.plot(np.degrees(grid), fn, "-", color=col, lw=1.2,
                    label=f"{fit_name} {u:g} m/s ($R^2$ = {r2[2]:.3f})")
    if np.all(np.isfinite(coef[li])):
        target = float(maladen_components(grid, *coef[li])[0].max())
    else:
        target = float(np.nanmax(data["law_F_par"][li]))
    for name, col in (("glass-3mm", "tab:red"), ("plastic-6mm", "tab:orange")):
        law = preset(name)
        s = target / float(np.max(law.F_par(grid)))
        ax.plot(np.degrees(grid), law.F_par(grid) * s, ":", color=col, lw=1)
        ax.plot(np.degrees(grid), law.F_perp(grid) * s, "-.", color=col, lw=1, label=f"{name} (scaled)")
    basis = data["attrs"].get("law_basis", "total")
    what = "per-length side law" if basis == "side" else "force / link length (end faces included)"
    if faces is not None:
        _drag_face_panels(ax, ax_end, faces, psi, li, grid, basis)
        what += " | long faces"
    ax.set(xlabel=r"angle $\psi$ between velocity and axis (deg)", ylabel="force per unit length (N/m)",
           title=f"DEM link drag: {what}", xlim=(0, 90))
    ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    if faces is not None:
        fig.subplots_adjust(wspace=0.95)
    return _save(fig, out_dir, "drag_law.png")


def _drag_face_panels(ax, ax_end, faces, psi, li, grid, basis):
    """The face split of drag_law_figure: long-face points and side-law fit on ``ax`` (and the one link's whole-link
    fit when the main fit is the two-length side law), end-face law on ``ax_end``."""
    from rft_model.calibrate import maladen_components
    from rft_model.laws import EndFaceMaladen, FaceCoefficients

    ref = int(faces["attrs"].get("reference_length_index", 0))
    deg = np.degrees(psi)
    for c, mk, lab in (("F_par", "D", r"long faces $F_\parallel$"), ("F_perp", "d", r"long faces $F_\perp$")):
        ax.errorbar(deg, faces[f"long_{c}_per_length"][ref, li], yerr=faces[f"se_long_{c}_per_length"][ref, li],
                    fmt=mk, color="0.35", ms=5, capsize=2, label=lab)
    whole = np.atleast_2d(faces.get("whole_fit_coefficients", np.full((li + 1, 4), np.nan)))[li]
    if np.all(np.isfinite(whole)) and basis == "side":  # else the whole-link fit is the fit drawn above
        fp, fn = maladen_components(grid, *whole)
        ax.plot(np.degrees(grid), fp, ":", color="k", lw=1.4)
        ax.plot(np.degrees(grid), fn, "-.", color="k", lw=1.4, label="whole-link fit (one link)")
    side = np.atleast_2d(faces["side_fit_coefficients"])[li]
    if np.all(np.isfinite(side)):
        fp, fn = maladen_components(grid, *side)
        ax.plot(np.degrees(grid), fp, "--", color="0.35", lw=2.4, alpha=0.7)
        ax.plot(np.degrees(grid), fn, "-", color="0.35", lw=2.4, alpha=0.7, label="side law (long faces) fit")
    phi_g = np.linspace(0.0, np.pi, 361)
    for side_name, phi_key, mk in (("leading", "phi_leading", "o"), ("trailing", "phi_trailing", "s")):
        x = np.degrees(faces[phi_key])
        ax_end.errorbar(x, faces[f"N_{side_name}"][ref, li], yerr=faces[f"se_N_{side_name}"][ref, li], fmt=mk,
                        color="tab:blue", ms=5, capsize=2, label=f"N {side_name}")
        ax_end.errorbar(x, faces[f"T_{side_name}"][ref, li], yerr=faces[f"se_T_{side_name}"][ref, li], fmt=mk,
                        color="tab:red", mfc="none", ms=5, capsize=2, label=f"T {side_name}")
    end = np.asarray(faces["end_fit_coefficients"])
    if np.all(np.isfinite(end)):
        law = EndFaceMaladen(leading=FaceCoefficients(*end[0]), trailing=FaceCoefficients(*end[1]))
        ax_end.plot(np.degrees(phi_g), law.normal(phi_g), "-", color="tab:blue", lw=1.2, label="end-face law N")
        ax_end.plot(np.degrees(phi_g), law.tangential(phi_g), "--", color="tab:red", lw=1.2, label="end-face law T")
    ax_end.axhline(0.0, color="k", lw=0.6)
    ax_end.axvline(90.0, color="k", lw=0.6, ls=":")
    ax_end.set(xlabel=r"angle $\phi$ between velocity and the face's outward normal (deg)",
               ylabel="stress in excess of rest (N/m$^2$)", xlim=(0, 180),
               title="end faces: leading (< 90) | trailing (> 90)")
    ax_end.legend(fontsize=7, loc="upper right")
    ax_end.grid(alpha=0.3)


# ------------------------------------------------------------------------------------ campaign comparisons
# Drawn from ``validation.analysis.compare``'s comparison.h5 (``load_comparison``): DEM beside rft_model, BL and rad.
_DEM_STYLE = dict(color="k", lw=1.6, alpha=0.6, zorder=3)
_PRED_COLOURS = {"rft": "tab:blue", "connection": "tab:orange", "ccf": "tab:green"}
_CONTRAST_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def _save_as(fig, out_dir, name, fmt):
    return _save(fig, out_dir, f"{name}.{fmt}")


def campaign_run_figure(data, digest, out_dir, fmt="png"):
    """Fig. 3C for one run: xi(s) per cycle and the displacement over a cycle, DEM (every cycle) beside nonlinear
    RFT and the connection integral, the CCF estimate as a marker at s = 1."""
    base = f"runs/{digest}"
    attrs = data[f"attrs/{base}"]
    phase, cycle = data[f"{base}/dem/phase"], data[f"{base}/dem/cycle"]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharex=True)
    fig.subplots_adjust(wspace=0.38)
    names = ("x (BL)", "y (BL)", r"$\theta$ (rad)")
    for r in range(3):
        ax_xi, ax_d = axes[0, r], axes[1, r]
        for k in np.unique(cycle):
            sel = cycle == k
            lab = "DEM" if k == 0 else None
            ax_xi.plot(phase[sel], data[f"{base}/dem/xi"][sel, r], **_DEM_STYLE, label=lab)
            ax_d.plot(phase[sel], data[f"{base}/dem/displacement"][sel, r], **_DEM_STYLE, label=lab)
        for p in ("rft", "connection"):
            ls, name = _PRED_STYLE[p]
            ax_xi.plot(data[f"{base}/{p}/phase"], data[f"{base}/{p}/xi"][:, r], ls=ls, color=_PRED_COLOURS[p],
                       label=name)
            ax_d.plot(data[f"{base}/{p}/displacement_phase"], data[f"{base}/{p}/displacement"][:, r], ls=ls,
                      color=_PRED_COLOURS[p], label=name)
        ax_d.plot([1.0], [data[f"{base}/ccf/net"][r]], "s", color=_PRED_COLOURS["ccf"], label=_PRED_STYLE["ccf"][1])
        ax_xi.set(title=f"$\\xi_{{{ROWS[r]}}}$ T", ylabel=f"{names[r]} per cycle")
        ax_d.set(xlabel="gait phase t / T", ylabel=f"displacement {names[r]}")
        ax_xi.grid(alpha=0.3)
        ax_d.grid(alpha=0.3)
    axes[1, 0].legend(fontsize=7)
    fig.suptitle(f"{attrs['label']} ({attrs['gait']}, amplitude {attrs['amplitude']:g}, {attrs['direction']}, "
                 f"{attrs['frequency']:g} Hz): {attrs['frame']} frame, law {Path(str(attrs['law'])).name}",
                 fontsize=10)
    return _save_as(fig, out_dir, f"fig3c_{digest}", fmt)


def _sweep_axes(data, label, component, ax, ylabel):
    base = f"sweeps/{label}"
    amp = data[f"{base}/amplitude"]
    for p in PREDICTION_ORDER:
        ls, name = _PRED_STYLE[p]
        if len(amp):
            ax.plot(amp, data[f"{base}/{p}"][:, component], ls=ls, color=_PRED_COLOURS[p], label=name)
    others = sorted({k.split("/")[3] for k in data if k.startswith(f"{base}/contrast/") and k.endswith("/rft")})
    for law, colour in zip(others, _CONTRAST_COLOURS):  # contrast laws: nonlinear RFT only, dashed, in their frames
        c_amp = data[f"{base}/contrast/{law}/amplitude"]
        if len(c_amp):
            ax.plot(c_amp, data[f"{base}/contrast/{law}/rft"][:, component], ls=(0, (7, 2, 1, 2)), lw=1.1,
                    color=colour, label=f"contrast {law}: nonlinear RFT")
    ax.errorbar(data[f"{base}/dem_amplitude"], data[f"{base}/dem_mean"][:, component],
                yerr=data[f"{base}/dem_std"][:, component], fmt="o", color="k", capsize=3,
                label="DEM (mean, std over cycles)")
    ax.axhline(0, color="0.6", lw=0.6)
    ax.set(xlabel="amplitude (rad)", ylabel=ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


PREDICTION_ORDER = ("rft", "connection", "ccf")


def butterfly_levels(data, sweep_attrs) -> list[tuple[str, float, float]]:
    """The butterfly runs a circle sweep is drawn against (the paper's Fig. 5A: the butterfly beats every circle):
    (label, DEM x mean, nonlinear RFT x) per run of gait butterfly in the sweep's frame and direction, in BL."""
    levels = []
    for key in sorted(k for k in data if k.startswith("attrs/runs/") and k.count("/") == 2):
        a = data[key]
        if (a.get("gait"), a.get("frame"), a.get("direction")) != ("butterfly", sweep_attrs["frame"],
                                                                   sweep_attrs["direction"]):
            continue
        base = key.removeprefix("attrs/")
        levels.append((a["label"], float(data[f"{base}/dem/mean"][0]), float(data[f"{base}/rft/net"][0])))
    return levels


def campaign_sweep_figures(data, out_dir, fmt="png"):
    """Figs. 5A (x displacement per cycle vs circle amplitude) and 5B (net rotation per cycle vs figure-eight
    amplitude): DEM points over the RFT curves (the comparison law's three predictions; each contrast law's
    nonlinear RFT dashed, in its own frame); in 5A each butterfly run's DEM and nonlinear RFT x as dotted
    horizontal lines (``butterfly_levels``); one figure per sweep in the data."""
    paths = []
    labels = sorted({k.split("/")[1] for k in data if k.startswith("sweeps/")})
    for label in labels:
        attrs = data[f"attrs/sweeps/{label}"]
        fig, ax = plt.subplots(figsize=(6, 4.2))
        if attrs["gait"] == "circle":
            for name, dem_x, rft_x in butterfly_levels(data, attrs):  # under the circles: drawn first
                ax.axhline(dem_x, color="k", lw=1.2, ls=(0, (1, 1.5)), label=f"{name}: DEM")
                ax.axhline(rft_x, color=_PRED_COLOURS["rft"], lw=1.0, ls=(0, (1, 1.5)),
                           label=f"{name}: nonlinear RFT")
            _sweep_axes(data, label, 0, ax, "x displacement per cycle (BL)")
            ax.set_title(f"Fig. 5A: {attrs['direction']} circles, {attrs['frame']} frame", fontsize=10)
            name = f"fig5a_{label}"
        else:
            _sweep_axes(data, label, 2, ax, r"net rotation per cycle $\theta$ (rad)")
            ax.set_title(f"Fig. 5B: figure-eights, {attrs['frame']} frame", fontsize=10)
            name = f"fig5b_{label}"
        paths.append(_save_as(fig, out_dir, name, fmt))
    return paths


def campaign_agreement_figure(data, out_dir, fmt="png"):
    """Every run's DEM displacement per cycle against each prediction, per component (the 1:1 line dashed)."""
    digests = sorted({k.split("/")[1] for k in data if k.startswith("runs/") and k.endswith("/dem/mean")})
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    fig.subplots_adjust(wspace=0.38)
    names = ("x (BL)", "y (BL)", r"$\theta$ (rad)")
    for r, ax in enumerate(axes):
        lo, hi = 0.0, 0.0
        for p, marker in zip(PREDICTION_ORDER, "o^s"):
            pred = [data[f"runs/{d}/{p}/net"][r] for d in digests]
            dem = [data[f"runs/{d}/dem/mean"][r] for d in digests]
            ax.plot(pred, dem, marker, color=_PRED_COLOURS[p], ls="none", label=_PRED_STYLE[p][1])
            lo, hi = min([lo, *pred, *dem]), max([hi, *pred, *dem])
        pad = 0.05 * (hi - lo or 1.0)
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "k--", lw=0.7)
        ax.set(xlabel=f"predicted {names[r]} per cycle", ylabel=f"DEM {names[r]} per cycle")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("DEM against rft_model, every run (same law, frame, gait)", fontsize=10)
    return _save_as(fig, out_dir, "dem_vs_rft", fmt)


def draw_campaign_figures(data, out_dir, fmt="png"):
    """Every campaign figure: one Fig. 3C per run, the sweep figures, the agreement plot; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digests = sorted({k.split("/")[1] for k in data if k.startswith("runs/") and k.endswith("/dem/mean")})
    paths = [campaign_run_figure(data, d, out_dir, fmt) for d in digests]
    paths += campaign_sweep_figures(data, out_dir, fmt)
    if digests:
        paths.append(campaign_agreement_figure(data, out_dir, fmt))
    return paths


def outer_face_figure(samples_by_run: dict, out_dir, fmt="png"):
    """The head's and the tail's normal force against the angle phi of the face's velocity from its outward normal
    (``validation.analysis.link_forces.outer_face_samples``): every run's DEM samples as dots, and over all runs
    pooled the DEM's and the law's (plus the resting force) means in 10 deg bins. samples_by_run: {label: samples}."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    edges = np.arange(0.0, 181.0, 10.0)
    centres = 0.5 * (edges[1:] + edges[:-1])
    for name, colour in (("head", "C3"), ("tail", "C0")):
        pooled = {k: np.concatenate([s[name][k] for s in samples_by_run.values()]) for k in ("phi_deg", "dem", "law")}
        ax.plot(pooled["phi_deg"], pooled["dem"], ".", ms=2, color=colour, alpha=0.15)
        which = np.digitize(pooled["phi_deg"], edges) - 1
        filled = [b for b in range(len(centres)) if np.any(which == b)]
        for key, style, what in (("dem", "o-", "DEM"), ("law", "s--", "law + rest")):
            ax.plot(centres[filled], [pooled[key][which == b].mean() for b in filled], style, color=colour, ms=4,
                    label=f"{name}: {what}")
        rests = [s[name]["rest"] for s in samples_by_run.values() if s[name]["rest"] is not None]
        if rests:
            ax.axhline(float(np.mean(rests)), color=colour, lw=0.7, ls=":")
    ax.set(xlabel=r"$\varphi$: face velocity from its outward normal (deg; 0 pushed in, 90 sliding, 180 pulled out)",
           ylabel="normal force, compressive (N)", xlim=(0, 180))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"Outer end faces along the DEM's motion ({len(samples_by_run)} runs; dotted: at rest)", fontsize=9)
    return _save_as(fig, out_dir, "outer_faces", fmt)
