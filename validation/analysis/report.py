"""The campaign report: ``OUT/report.md`` (or report.html) with the run table, every figure, and every swim.

``report_campaign(out)`` recomputes the comparisons from the saved runs (``validation.analysis.compare``: data first),
draws the figures from that data (``validation.analysis.figures``), draws for every finished swim its slice
animation and its path beside nonlinear RFT's (``validation.analysis.swim_views``, into
``OUT/comparison/swims/<run key>/``; an animation newer than its run's snapshots.h5 is kept, since it depends on
the run only), then writes the report, which links the figures and the data files by relative paths (the folder
can be moved or archived whole). Its "Contrast" section: every run against each law of contrast.csv, and the
paper's two contrast questions and its agreement question measured (``compare.paper_contrast``,
``compare.paper_agreement``); its "Evidence" section: how far each run and calibration is from what RFT assumes
(``validation.analysis.evidence``). A campaign with convergence-study groups (``<study>.base``, ...) also gets
``validation.analysis.convergence``'s tables and figures and a "Convergence" section.
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path

from . import evidence
from .compare import (COMPONENTS, PREDICTIONS, compare_campaign, dem_over_laws, load_comparison, paper_agreement,
                      paper_contrast, read_summary_csv, spread_text)

TABLE_COLUMNS = (["index", "label", "status", "gait", "amplitude", "direction", "frequency_hz"]
                 + [f"dem_{c}" for c in COMPONENTS] + [f"rft_{c}" for c in COMPONENTS]
                 + [f"dem_over_rft_{c}" for c in COMPONENTS] + ["inertial_number", "max_overlap_over_diameter"])


def _fmt(value: str) -> str:
    try:
        x = float(value)
    except ValueError:
        return value
    return value if value.lstrip("-").isdigit() else f"{x:.4g}"


CONTRAST_TABLE = ("run", "law", "DEM x", "RFT x", "conn. x", "CCF x", "DEM θ", "RFT θ", "conn. θ", "CCF θ")


def _contrast_table(rows) -> tuple[list[tuple[str, str]], list[list[str]]]:
    """(law label -> description, table rows) of contrast.csv: one row per run and law label."""
    laws, table, seen = {}, [], {}
    for r in rows:
        laws.setdefault(r["law_label"], r["description"])
        seen.setdefault((int(r["index"]), r["law_label"]), {})[r["prediction"]] = r
    for (index, label), preds in seen.items():
        head = preds[PREDICTIONS[0]]
        cells = [f"{index}: {head['label']}", label]
        for c in ("x", "theta"):
            cells.append(f"{_fmt(head[f'dem_{c}'])} {spread_text(head[f'dem_std_{c}'], '±')}")
            cells += [_fmt(preds[p][c]) if p in preds else "" for p in PREDICTIONS]
        table.append(cells)
    return list(laws.items()), table


def _ratio_table(rows) -> tuple[list[str], list[list[str]]]:
    """(header, cells) of ``dem_over_laws``: one row per run, one column per law."""
    ratios = dem_over_laws(rows)
    head = ["run", "component"] + [f"DEM / {label}" for label in ratios["labels"]]
    cells = [[f"{r['index']}: {r['label']}", r["component"]]
             + [f"{r['ratio'][lab]:.3g}" if lab in r["ratio"] else "" for lab in ratios["labels"]]
             for r in ratios["runs"]]
    return head, cells


RATIO_TEXT = ("DEM / nonlinear RFT of each run's main component (x; θ for a figure-eight), by law: 1 is agreement, "
              "below 1 the law over-predicts.")


def _contrast_markdown(rows) -> list[str]:
    if not rows:
        return []
    laws, table = _contrast_table(rows)
    lines = ["## Contrast", "",
             "Every finished run predicted with each law below (issue 11 item 4), in the run's `rft.frame` (the optimal "
             "frame is each law's own, and the DEM is moved into it). DEM: mean ± std over the run's cycles (none where one "
             "cycle is used); x in BL, "
             "θ in rad per cycle. Every component and the relative differences: "
             "[comparison/contrast.csv](comparison/contrast.csv).", ""]
    lines += [f"- `{label}`: {description}" for label, description in laws] + [""]
    lines += ["| " + " | ".join(CONTRAST_TABLE) + " |", "|" + "---|" * len(CONTRAST_TABLE)]
    lines += ["| " + " | ".join(cells) + " |" for cells in table]
    lines += ["", "### The paper's contrast, measured", "",
              "The paper (REFERENCE.md section 7): the granular unit circle moves the swimmer about 1.55 times as far "
              "as the viscous one; the butterfly beats every circle. Here, from the rows above:", ""]
    lines += [f"- {s}" for s in paper_contrast(rows)["statements"]] + [""]
    lines += ["### The agreement question, measured", "",
              "Issue 11 item 6's goal: the DEM within 15 % of the DEM-calibrated RFT for circles up to 1 rad (x) "
              "and the figure-eight's rotation (θ), the sign right for every gait. Here, per prediction:", ""]
    lines += [f"- {s}" for s in paper_agreement(rows)["statements"]] + [""]
    head, cells = _ratio_table(rows)
    lines += [RATIO_TEXT, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c) + " |" for c in cells] + [""]
    return lines


def _contrast_html(rows) -> str:
    if not rows:
        return ""
    esc = html.escape
    laws, table = _contrast_table(rows)
    head = "".join(f"<th>{esc(c)}</th>" for c in CONTRAST_TABLE)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in cells) + "</tr>" for cells in table)
    items = "".join(f"<li><code>{esc(lab)}</code>: {esc(d)}</li>" for lab, d in laws)
    said = "".join(f"<li>{esc(s)}</li>" for s in paper_contrast(rows)["statements"])
    agree = "".join(f"<li>{esc(s)}</li>" for s in paper_agreement(rows)["statements"])
    ratio_head, ratio_cells = _ratio_table(rows)
    ratios = ("<p>" + esc(RATIO_TEXT) + "</p><table border='1'><tr>" + "".join(f"<th>{esc(c)}</th>" for c in ratio_head)
              + "</tr>" + "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in ratio_cells)
              + "</table>")
    return (f"<h2>Contrast</h2><p>Every finished run predicted with each law, in the run's rft.frame (DEM: mean ± "
            f"std over cycles; <a href='comparison/contrast.csv'>contrast.csv</a>).</p><ul>{items}</ul>"
            f"<table border='1'><tr>{head}</tr>{body}</table><h3>The paper's contrast, measured</h3><ul>{said}</ul>"
            f"<h3>The agreement question, measured</h3><ul>{agree}</ul>{ratios}")


def _read_contrast(out: Path) -> list[dict]:
    path = out / "comparison" / "contrast.csv"
    return read_summary_csv(path) if path.exists() else []


def _markdown(manifest, rows, figures, out: Path, swims=(), convergence=None) -> str:
    from ..campaign.manifest import recorded_config, recorded_path
    cfg = manifest["config"]
    lines = [f"# Campaign `{manifest['name']}`", "",
             f"Config: `{manifest.get('source')}`. Comparison law: `{recorded_path(manifest['law'], out)}`. "
             f"Runs: {len(rows)} ({sum(r['status'] == 'finished' for r in rows)} finished).", "",
             "Units: displacement per cycle in body lengths (BL = 3 link lengths) and radians, in each run's "
             "`rft.frame`; DEM values are the mean over the run's cycles. `dem_over_rft_*` = DEM / nonlinear RFT. "
             "The inertial number and the largest particle overlap (in diameters) say how far a run is from the "
             "quasi-static, stiff-particle regime RFT assumes.", "",
             "## Runs", "",
             "| " + " | ".join(TABLE_COLUMNS) + " |", "|" + "---|" * len(TABLE_COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(str(r.get(c, ""))) for c in TABLE_COLUMNS) + " |")
    lines += ["", "Full table (every prediction, relative differences, overlaps, wall times): "
              "[comparison/summary.csv](comparison/summary.csv); trajectories: "
              "[comparison/comparison.h5](comparison/comparison.h5).", ""]
    lines += _contrast_markdown(_read_contrast(out))
    lines += evidence.markdown_section(out, manifest, rows)
    lines += ["## Figures", ""]
    for p in figures:
        rel = os.path.relpath(p, out)
        lines += [f"### {Path(p).stem}", "", f"![{Path(p).stem}]({rel})", ""]
    if convergence is not None:  # validation.analysis.convergence: a campaign with <study>.base groups
        from .convergence import markdown_section
        lines += markdown_section(convergence, out)
    if swims:
        lines += ["## Swims", "", "Each swim: a top view of the bed's slice at the robot's mid-height (particles "
                  "coloured by speed, the links, the body frame's path traced) and the body's path in the world "
                  "beside nonlinear RFT's (the run's comparison law), from the same pose after the ramp.", ""]
        for sw in swims:
            lines += [f"### run {sw['index']}: {sw['label']}", ""]
            if sw.get("animation"):
                rel = os.path.relpath(sw["animation"], out)
                lines.append(f"![slice animation]({rel})" if rel.endswith(".gif") else f"[slice animation]({rel})")
            if sw.get("path_plot"):
                lines.append(f"![path beside RFT]({os.path.relpath(sw['path_plot'], out)})")
            lines += [f"- {note}" for note in sw.get("notes", ())] + [""]
    failed = [r for r in manifest["runs"] if r.get("error")]
    if failed:
        lines += ["## Failed runs", ""] + [f"- run {r['index']} ({r['label']}, {r['digest']}): {r['error']}"
                                           for r in failed] + [""]
    lines += ["## Campaign config", "", "```json", json.dumps(recorded_config(cfg, out), indent=2), "```", ""]
    return "\n".join(lines)


def _html(manifest, rows, figures, out: Path, swims=(), convergence=None) -> str:
    from ..campaign.manifest import recorded_config, recorded_path
    esc = html.escape
    law = recorded_path(manifest["law"], out)
    head = "".join(f"<th>{esc(c)}</th>" for c in TABLE_COLUMNS)
    body = "".join("<tr>" + "".join(f"<td>{esc(_fmt(str(r.get(c, ''))))}</td>" for c in TABLE_COLUMNS) + "</tr>"
                   for r in rows)
    figs = "".join(f"<h3>{esc(Path(p).stem)}</h3><img src='{esc(os.path.relpath(p, out))}' style='max-width:100%'>"
                   for p in figures)
    if swims:
        figs += "<h2>Swims</h2>"
    for sw in swims:
        figs += f"<h3>run {sw['index']}: {esc(sw['label'])}</h3>"
        if sw.get("animation"):
            rel = esc(os.path.relpath(sw["animation"], out))
            figs += (f"<video src='{rel}' controls loop style='max-width:48%'></video>" if rel.endswith(".mp4")
                     else f"<img src='{rel}' style='max-width:48%'>")
        if sw.get("path_plot"):
            figs += f"<img src='{esc(os.path.relpath(sw['path_plot'], out))}' style='max-width:48%'>"
        figs += "".join(f"<p>{esc(note)}</p>" for note in sw.get("notes", ()))
    if convergence is not None:
        from .convergence import html_section
        figs += html_section(convergence, out)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{esc(manifest['name'])}</title></head><body>"
            f"<h1>Campaign {esc(manifest['name'])}</h1><p>Comparison law: {esc(str(law))}. Units: BL and "
            f"rad per cycle in each run's rft.frame.</p><table border='1'><tr>{head}</tr>{body}</table>"
            f"<p><a href='comparison/summary.csv'>summary.csv</a>, <a href='comparison/comparison.h5'>"
            f"comparison.h5</a></p>{_contrast_html(_read_contrast(out))}{evidence.html_section(out, manifest, rows)}{figs}<h2>Campaign config</h2><pre>{esc(json.dumps(recorded_config(manifest['config'], out), indent=2))}"
            f"</pre></body></html>")


def write_report(out_dir, figures, fmt: str = "markdown", swims=(), convergence=None) -> Path:
    from ..campaign.manifest import read_manifest

    out = Path(out_dir)
    manifest = read_manifest(out)
    rows = read_summary_csv(out / "comparison" / "summary.csv")
    text = (_html if fmt == "html" else _markdown)(manifest, rows, figures, out, swims, convergence)
    path = out / ("report.html" if fmt == "html" else "report.md")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def report_campaign(out_dir) -> dict:
    """Comparisons (data), figures (from the data) and the report of the campaign folder ``out_dir``."""
    from ..campaign.manifest import check_run_files, read_manifest
    from .figures import draw_campaign_figures

    out = Path(out_dir)
    manifest = read_manifest(out)
    check_run_files(out, manifest)  # a finished run whose summary.json or swim.h5 is not there: an error naming it
    outputs = manifest["config"]["campaign"]["outputs"]
    result = compare_campaign(out)
    figures = []
    if outputs["figures"]:
        figures = draw_campaign_figures(load_comparison(result["comparison"]), out / "comparison" / "figures",
                                        outputs["figure_format"])
        faces = evidence.draw_outer_faces(out, manifest, read_summary_csv(result["csv"]),
                                          out / "comparison" / "figures", outputs["figure_format"])
        figures += [faces] if faces is not None else []
    swims = draw_swims(out, manifest, result["csv"]) if outputs["figures"] else []
    from .convergence import write_convergence
    conv = write_convergence(out, outputs["figure_format"], figures=outputs["figures"])  # None: no study groups
    report = None if outputs["report"] == "none" else write_report(out, figures, outputs["report"], swims,
                                                                   None if conv is None else conv["result"])
    return {"comparison": result["comparison"], "csv": result["csv"], "contrast": result["contrast"],
            "figures": [str(p) for p in figures],
            "swims": swims, "report": None if report is None else str(report),
            "convergence": None if conv is None else {k: conv[k] for k in ("csv", "json", "figures")}}


def draw_swims(out: Path, manifest: dict, csv_path) -> list[dict]:
    """Animation and path plot of every finished swim (module docstring): [{index, label, key, animation,
    path_plot, notes}]; a run whose views cannot be drawn gets a note, not a failed report."""
    from ..campaign.manifest import resolved_path
    from .compare import run_keys
    from .swim_views import show_run

    keys = run_keys(manifest)
    by_index = {e["index"]: e for e in manifest["runs"]}
    swims = []
    for row in read_summary_csv(csv_path):
        if row["status"] != "finished" or not row["dem_x"]:
            continue
        index = int(row["index"])
        entry = by_index[index]
        view = {"index": index, "label": entry["label"], "key": keys[index], "animation": None,
                "path_plot": None, "notes": []}
        try:
            view.update(show_run(out / entry["dir"], out / "comparison" / "swims" / keys[index],
                                 law=resolved_path(row["law"], out), reuse=True))
        except (ValueError, KeyError, OSError, IndexError) as err:
            view["notes"].append(f"views not drawn: {err}")
        view["notes"] = [n.replace(f"{out}{os.sep}", "") for n in view["notes"]]  # relative: the folder can move
        swims.append(view)
    return swims
