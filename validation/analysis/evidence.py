"""Where RFT may miss, and why (issue 11 item 6): the measures a campaign's files hold of how far each run and each
calibration drag is from what RFT assumes, gathered for the report's "Evidence" section.

RFT assumes a quasi-static, rate-independent medium, undisturbed by the body's earlier motion, at the nominal depth,
far from walls, with the forces of the side walls only (or of the sides and end faces, with a sandswim-law/2 law).
Each assumption and the measure that tests it:

- rate independence: each run's inertial number (summary.json ``inertial_number``, the project's upper estimate
  U_tip / sqrt(P / rho)), and the calibration drag's forces at its faster speeds over the slowest
  (drag_summary.json ``rate_dependence``, ``mean_ratio_to_slowest``);
- end faces: the calibration's end faces' share of F_par at psi = 0 (``faces.split.end_share_F_par``) and the
  Contrast section's side-law-alone rows;
- an undisturbed bed: the calibration's return pass through its own wake over the first pass
  (``wake.ratio_horizontal_*``, with ``drag.return_pass = true``), and that of any drag the campaign names in
  ``[campaign.prediction] evidence_drags`` (e.g. configs/drag_wake.toml's, run outside the campaign);
- depth: the free surface over the middle link at the end of a run (``surface_heave.per_link.cover_median`` against
  the nominal cover, robot.burial_depth) and the far field's change since the bed settled;
- walls: the least distance of a link corner to a side wall (``wall_clearance``) and the cycles the comparison kept;
- support: the share of the held robot's weight the particles carry (``vertical``: the particles' mean upward force
  over it plus the constraint's);
- the force law itself: the comparison law's forces along the DEM's own motion against the DEM's, link by link and
  with the end faces apart (``validation.analysis.link_forces``): which links' forces the law misses, and whether
  at the DEM's speed it would push the body forward (RFT swims faster) or hold it back;
- the force's build-up over travel (RFT gives the steady force at once): the calibration's travel to 90 % of the
  steady force (drag_summary.json ``mobilization``) and, where ``validation.analysis.build_up_study`` has been run
  (comparison/build_up.csv), how far RFT with that build-up moves from plain RFT.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .link_forces import LINK_NAMES


def _load(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _finished_runs(manifest: dict, rows):
    """(row, manifest entry, expanded config or None) of each finished run of summary.csv's ``rows`` with DEM
    values and a manifest entry."""
    from .compare import campaign_run_configs

    by_index = {e["index"]: e for e in manifest["runs"]}
    configs = campaign_run_configs(manifest)
    for row in rows:
        if row.get("status") == "finished" and row.get("dem_x") and int(row["index"]) in by_index:
            yield row, by_index[int(row["index"])], configs.get(int(row["index"]))


def runs_missing_from_summary(manifest: dict, rows) -> list[str]:
    """Labels of the manifest's finished runs that summary.csv's ``rows`` do not hold as finished (no row, another
    digest, or the status of a run not yet finished when the report was written): a summary.csv older than
    campaign.json, which would leave those runs out of whatever reads it."""
    from ..campaign.manifest import FINISHED

    by_index = {int(r["index"]): r for r in rows}
    missing = []
    for e in manifest["runs"]:
        row = by_index.get(e["index"])
        reported = row is not None and row.get("digest") == e["digest"] and (
            row.get("status") in FINISHED or str(row.get("status")).startswith("wall-limited"))
        if e["status"] in FINISHED and not reported:
            missing.append(e["label"])
    return missing


def run_evidence(out: Path, manifest: dict, rows) -> list[dict]:
    """One dict per finished run of summary.csv's ``rows`` (with DEM values), from its summary.json; missing
    measures are None."""
    from ..config import manifest_convergence

    found = []
    for row, entry, cfg in _finished_runs(manifest, rows):
        s = _load(out / entry["dir"] / "summary.json")
        if s is None:
            continue
        heave = s.get("surface_heave") or {}
        cover = _get(heave, "per_link", "cover_median")
        vertical = s.get("vertical") or {}
        up, held = vertical.get("mean_particle_force_z"), vertical.get("mean_constraint_force_z")
        forces = _link_forces(out / entry["dir"], manifest, cfg)
        found.append({
            "index": int(row["index"]), "label": row["label"], "forces": forces,
            "forces_from_start_up": (forces is not None
                                     and forces["skip_cycles"] < manifest_convergence(manifest).skip_cycles),
            "dem_over_rft_x": _num(row.get("dem_over_rft_x")), "dem_over_rft_theta": _num(row.get("dem_over_rft_theta")),
            "inertial_number": s.get("inertial_number"),
            "wall_clearance_diameters": _get(s, "wall_clearance", "diameters", "min"),
            "cycles_used": _num(row.get("cycles_used")), "cycles": s.get("cycles"),
            "middle_cover_change": (cover[1] - heave["cover_nominal"]) if cover and "cover_nominal" in heave else None,
            "heave_max": heave.get("heave_max"), "far_field_change": heave.get("far_field_change"),
            "particle_weight_share": up / (up + held) if up is not None and held is not None and up + held > 0
            else None})
    return found


def _with_law(evaluate, run_directory: Path, manifest: dict, cfg: dict | None):
    """``evaluate(run_directory, law, body_length, skip_cycles)`` of a run (its expanded config ``cfg``) with its
    comparison law; None without a config, a law or a record."""
    from rft_model.laws import load_law

    from ..config import manifest_convergence
    from .compare import _law_for

    if cfg is None or manifest.get("law") is None or not (Path(run_directory) / "swim.h5").exists():
        return None
    return evaluate(run_directory, load_law(_law_for(cfg, manifest["law"])), 3.0 * cfg["robot"]["link_length"],
                    manifest_convergence(manifest).skip_cycles)


def _link_forces(run_directory: Path, manifest: dict, cfg: dict | None) -> dict | None:
    """``link_forces.link_force_evidence`` of a run with its comparison law (None without a config, a law or a
    record with per-face forces)."""
    from .link_forces import link_force_evidence
    return _with_law(link_force_evidence, run_directory, manifest, cfg)


def draw_outer_faces(out: Path, manifest: dict, rows, out_dir, fmt="png") -> Path | None:
    """The outer end faces' figure (``figures.outer_face_figure``) over every finished run of summary.csv's
    ``rows`` with a per-face record and a law with end faces; None where there is no such run."""
    from .figures import outer_face_figure
    from .link_forces import outer_face_samples

    samples = {}
    for row, entry, cfg in _finished_runs(manifest, rows):
        found = _with_law(outer_face_samples, out / entry["dir"], manifest, cfg)
        if found is not None:
            samples[row["label"]] = found
    if not samples:
        return None
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    return outer_face_figure(samples, out_dir, fmt)


def calibration_evidence(out: Path, evidence_drags=()) -> list[dict]:
    """One dict per calibration drag (``OUT/calibration/*/drag_summary.json``), then per drag summary the
    campaign names in ``[campaign.prediction] evidence_drags`` (drags run outside it, e.g. the wake drag)."""
    found = []
    named = [(Path(p), "drag") for p in evidence_drags]
    for path, kind in [(p, "calibration") for p in sorted((out / "calibration").glob("*/drag_summary.json"))] + named:
        d = _load(path)
        if d is None:
            continue
        psi = list(_get(d, "faces", "psi_deg") or [])
        share = _get(d, "faces", "split", "end_share_F_par")
        found.append({
            "kind": kind, "folder": os.path.relpath(path.parent, out), "law_speed": d.get("law_speed"),
            "inertial_number": d.get("inertial_number"),
            "rate": [(r["speed"], r["mean_ratio_to_slowest"]) for r in d.get("rate_dependence") or []],
            "end_share_F_par_psi0": share[psi.index(0.0)] if share and 0.0 in psi else None,
            "wake_ratio": ((_get(d, "wake", "ratio_horizontal_min"), _get(d, "wake", "ratio_horizontal_mean"),
                            _get(d, "wake", "ratio_horizontal_max")) if _get(d, "wake", "return_pass") else None),
            "mobilization_90": _mobilization_range(d)})
    return found


def _mobilization_range(summary: dict):
    """(least, largest) travel [m] over the angles to 90 % of the steady force (drag_summary.json
    ``mobilization``) of the link closest to the robot's own (length factor 1) at the law speed; None without."""
    from ..runs.drag import reference_length_index
    mob, factors = summary.get("mobilization"), [s.get("length_factor") for s in summary.get("setup") or []]
    speeds = [s.get("speed") for s in summary.get("per_speed") or []]
    if not mob or 0.9 not in mob["fractions"] or not factors or summary.get("law_speed") not in speeds:
        return None
    travel = [row[mob["fractions"].index(0.9)] for row in mob["travel"][reference_length_index(factors)][speeds.index(summary["law_speed"])]]
    travel = [t for t in travel if t is not None]
    return (min(travel), max(travel)) if travel else None


def _num(value):
    """compare's reading of a CSV cell, with None for a missing or non-finite one (the table leaves it blank)."""
    from .compare import _num as number
    x = number(value)
    return x if np.isfinite(x) else None


def _f(value, fmt="{:.3g}", scale=1.0):
    return "" if value is None else fmt.format(scale * value)


RUN_TABLE = ("run", "DEM/RFT x", "DEM/RFT θ", "inertial number", "least wall distance [d]", "cycles used",
             "cover over the middle link - nominal [mm]", "largest heave [mm]", "far field since settling [mm]",
             "weight the particles carry")


def run_table(runs: list[dict]) -> list[list[str]]:
    return [[f"{r['index']}: {r['label']}", _f(r["dem_over_rft_x"]), _f(r["dem_over_rft_theta"]),
             _f(r["inertial_number"]), _f(r["wall_clearance_diameters"], "{:.1f}"),
             "" if r["cycles_used"] is None else f"{int(r['cycles_used'])} of {r['cycles']}",
             _f(r["middle_cover_change"], "{:+.1f}", 1e3), _f(r["heave_max"], "{:.1f}", 1e3),
             _f(r["far_field_change"], "{:+.1f}", 1e3), _f(r["particle_weight_share"], "{:.0%}")] for r in runs]


FORCE_TABLE = ("run", "k: DEM ~ k law", "residual", "law's net forward push at the DEM's motion, x k [N]",
               "forward push of the long faces / end faces [N]: DEM; law x k",
               "law x k with the DEM's end faces: net push [N]",
               "outer end faces' normal force where they spend most of the cycle, DEM / law + rest [N]: head "
               "sliding (phi 60-90 deg), tail (90-120 deg)",
               "along-axis force, DEM / law x k [N]: back, middle, front",
               "of it the end faces, DEM / law x k [N]: back, middle, front")


def force_table(runs: list[dict]) -> list[list[str]]:
    rows = []
    for r in runs:
        f = r.get("forces")
        if not f:
            continue
        k, links, fw = f["scale"], [f["links"][name] for name in LINK_NAMES], f["forward"]
        window = " (its start-up cycles: no later one)" if r.get("forces_from_start_up") else ""
        rows.append([f"{r['index']}: {r['label']}{window}", f"{k:.3g}", f"{f['residual']:.2f}",
                     f"{k * f['law_net_forward']:+.2f}",
                     f"{fw['dem_side']:+.2f} / {fw['dem_end']:+.2f}; "
                     f"{k * fw['law_side']:+.2f} / {k * fw['law_end']:+.2f}",
                     f"{k * fw['law_side'] + fw['dem_end']:+.2f}",
                     _outer_faces_cell(f.get("outer_faces")),
                     ", ".join(f"{li['dem_along']:.2f} / {k * li['law_along']:.2f}" for li in links),
                     ", ".join(f"{li['dem_end_along']:.2f} / {k * li['law_end_along']:.2f}" for li in links)])
    return rows


def _outer_faces_cell(outer: dict | None) -> str:
    if not outer:
        return ""
    return ", ".join(f"{name} {_f(outer[name]['dem'], '{:.2f}')} / {_f(outer[name]['law'], '{:.2f}')} "
                     f"({outer[name]['share']:.0%} of the samples, {_f(outer[name]['speed'], '{:.2f}')} m/s)"
                     for name in ("head", "tail"))


def force_statement(runs: list[dict]) -> str | None:
    """The force evidence of one run in words: how much of the law's excess forward push (x k) the end faces make
    (the push left with the DEM's end faces in place of the law's), and the head's normal force where it slides.
    The run: the first whose label ends in ".base" (a study's base), else the first with forces."""
    with_forces = [r for r in runs if r.get("forces")]
    if not with_forces:
        return None
    r = next((r for r in with_forces if r["label"].split(" ")[0].endswith(".base")), with_forces[0])
    f, fw = r["forces"], r["forces"]["forward"]
    k = f["scale"]
    push, left = k * f["law_net_forward"], k * fw["law_side"] + fw["dem_end"]
    said = (f"Run {r['index']} ({r['label']}): at the DEM's motion the law (x k = {k:.2f}) pushes {push:+.2f} N "
            f"forward; with the DEM's end faces in place of its own, {left:+.2f} N")
    if push > 0:
        said += (f": the end faces make {1 - left / push:.0%} of the excess, the long faces' thrust the rest "
                 f"(law x k {k * fw['law_side']:.2f} N, DEM {fw['dem_side']:.2f} N)")
    head = (f.get("outer_faces") or {}).get("head")
    if head and head["dem"] is not None:
        said += (f". The head, sliding (phi {head['phi_deg'][0]:g}-{head['phi_deg'][1]:g} deg, {head['share']:.0%} "
                 f"of the samples, {head['speed']:.2f} m/s): {head['dem']:.2f} N in the DEM, {head['law']:.2f} N "
                 f"by the law plus rest")
    return said + "."


FORCE_TEXT = ("The comparison law's forces along each run's own recorded motion (after the start-up cycles) beside "
              "the DEM's, on each link's axes (module `validation.analysis.link_forces`): k is the least-squares "
              "factor of DEM ~ k law (rate dependence would show here), the residual rms(DEM - k law) / rms(DEM). "
              "The DEM's forces balance; where the law's do not at the DEM's motion, a positive net forward push "
              "says that RFT's swimmer would go faster than the DEM, a negative one slower. That push split by faces "
              "(along the middle link's axis, summed over the links: the long faces' thrust, the end faces' "
              "resistance), and what is left of it when the law's end faces are replaced by the DEM's, say how much "
              "of the miss is in each; the along-axis means per link (negative: resisting the forward motion) say "
              "which links make the difference. The outer end faces' normal force (compressive) is the DEM's beside "
              "the law's at its calibration speed (not x k) plus the DEM's own force on that face at rest; "
              "figure outer_faces shows it against the angle phi of the face's velocity from its outward normal "
              "(in a swim the angle and the speed go together: a face slides fastest, and is pushed straight in only "
              "where its sweep turns).")


def calibration_statements(cals: list[dict]) -> list[str]:
    said = []
    for c in cals:
        rate = ", ".join(f"{100 * v:g} cm/s: {m:.3g}x" for v, m in c["rate"] if v != c["law_speed"])
        inertial = ", ".join(f"{i:.3g}" for i in (c["inertial_number"] or []))
        wake = c["wake_ratio"]
        said.append(
            f"{c['kind'].capitalize()} `{c['folder']}` (law speed {100 * (c['law_speed'] or 0):g} cm/s, inertial number "
            f"{inertial or 'not recorded'}): forces at the faster speeds over the slowest: {rate or 'one speed only'}; "
            f"end faces' share of F_par at psi = 0: {_f(c['end_share_F_par_psi0'], '{:.0%}') or 'not measured'}; "
            + (f"travel from rest to 90 % of the steady force at the law speed (the link; RFT assumes it at "
               f"once): {1e3 * c['mobilization_90'][0]:.1f}-{1e3 * c['mobilization_90'][1]:.1f} mm over the "
               f"angles; " if c.get("mobilization_90") else "")
            + (f"return pass through its own wake / first pass (horizontal force): {wake[1]:.3g} "
               f"(range {wake[0]:.3g} to {wake[2]:.3g})." if wake else
               "no return pass in this drag (drag.return_pass = false): it does not size the wake."))
    return said


def _evidence_drags(manifest: dict) -> list:
    return list(((manifest.get("config") or {}).get("campaign") or {}).get("prediction", {}).get("evidence_drags")
                or [])


def _markdown_table(head, rows) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def markdown_section(out: Path, manifest: dict, rows) -> list[str]:
    runs, cals = run_evidence(out, manifest, rows), calibration_evidence(out, _evidence_drags(manifest))
    if not runs and not cals:
        return []
    lines = ["## Evidence: how far each run is from what RFT assumes", "",
             "RFT assumes a quasi-static, rate-independent medium, undisturbed by the body's own wake, at the "
             "nominal depth, away from walls (module `validation.analysis.evidence`). Per run: the inertial "
             "number (upper estimate; quasi-static below about 1e-3, inertial above about 0.1), the least distance "
             "of a link corner to a side wall in particle diameters and the cycles kept clear of the walls, the "
             "surface over the middle link at the end against the nominal cover, and the share of the held "
             "robot's weight the particles carry. The depth's variation over the link's own height is in the law "
             "already (a calibration drags the same link at the same burial); what a swim can change is the "
             "cover, which the surface columns measure.", ""]
    if runs:
        lines += _markdown_table(RUN_TABLE, run_table(runs)) + [""]
    forces = force_table(runs)
    if forces:
        lines += [FORCE_TEXT, ""] + _markdown_table(FORCE_TABLE, forces) + [""]
        lines += [f"- {force_statement(runs)}"]
    build_up = _build_up_statements(out)
    lines += [f"- {s}" for s in calibration_statements(cals) + build_up]
    return lines + ([""] if cals or build_up else [])


def _build_up_statements(out: Path) -> list[str]:
    """What comparison/build_up.csv says (validation.analysis.build_up_study), where the study has been run."""
    from . import build_up_study

    return build_up_study.statements(build_up_study.read(out))


def html_section(out: Path, manifest: dict, rows) -> str:
    import html as _html
    esc = _html.escape
    runs, cals = run_evidence(out, manifest, rows), calibration_evidence(out, _evidence_drags(manifest))
    if not runs and not cals:
        return ""
    def table(head, rows):
        cells = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>" for row in rows)
        return "<table border='1'><tr>" + "".join(f"<th>{esc(c)}</th>" for c in head) + f"</tr>{cells}</table>"

    said = "".join(f"<li>{esc(s)}</li>" for s in calibration_statements(cals) + _build_up_statements(out))
    forces = force_table(runs)
    force_html = (f"<p>{esc(FORCE_TEXT)}</p>{table(FORCE_TABLE, forces)}<p>{esc(force_statement(runs))}</p>"
                  if forces else "")
    return (f"<h2>Evidence: how far each run is from what RFT assumes</h2>{table(RUN_TABLE, run_table(runs))}"
            f"{force_html}<ul>{said}</ul>")
