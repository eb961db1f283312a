"""Issue 11 item 6, "say why": could the force's build-up over travel make RFT's misses? Measured, per run.

The calibration's drag measures how far a link travels from rest before its force reaches 90 % of the steady one
(drag_summary.json ``mobilization``, the reference link at the law speed: s90 over the drag angles). RFT gives the
steady force at once. ``rft_model.mobilization`` adds exactly that lag to the comparison law, with an exponential
build-up m(s) = 1 - exp(-s / s0) whose 90 % travel is the measured one (s0 = s90 / ln 10), restarted wherever an
element's motion reverses. For each finished run of a compared campaign this study predicts the run's gait in its
frame with s0 = 0 (plain nonlinear RFT, the same midpoint quadrature) and with the least and largest measured s0,
at ``steps`` and at half of them (their difference is the time discretisation's share), and writes

    <campaign>/comparison/build_up.csv

one row per run: the run's main component (x; theta for a figure-eight), plain RFT, the two lagged predictions and
their ratios to plain RFT, the half-step ratios, DEM / plain RFT from summary.csv, the settings and the solver's
unconverged points. The report's Evidence section reads it when it is there (``statements``).

    python -m validation.analysis.build_up_study results/validation/validation [--steps 800] [--elements 30]

About 2 minutes on one core for five runs at the defaults (the balance is solved for all runs and lengths at once).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

BUILD_UP_CSV = "build_up.csv"
COLUMNS = ("index", "label", "gait", "amplitude", "frame", "component", "s0_low_mm", "s0_high_mm", "rft_plain",
           "rft_build_up_low", "rft_build_up_high", "build_up_over_plain_low", "build_up_over_plain_high",
           "half_steps_over_plain_low", "half_steps_over_plain_high", "dem_over_rft", "steps", "elements_per_link",
           "cycles", "unconverged")


def build_up_lengths(out: Path):
    """(least, largest) s0 [m] = s90 / ln 10 of the campaign's calibration (its drag_summary.json), or None."""
    from .evidence import calibration_evidence

    for cal in calibration_evidence(out):
        if cal["kind"] == "calibration" and cal.get("mobilization_90"):
            low, high = cal["mobilization_90"]
            return low / math.log(10.0), high / math.log(10.0)
    return None


def compute(out_dir, steps: int = 800, elements_per_link: int = 30, cycles: int = 3, log=print) -> list[dict]:
    """The study's rows for the campaign in ``out_dir`` (module docstring); raises ValueError where the campaign
    has no compared runs or no calibration with a measured build-up."""
    from rft_model.mobilization import mobilized_motions

    from ..campaign.manifest import read_manifest
    from .compare import COMPONENTS, Predictors, _gait_of, _law_for, main_component, read_summary_csv
    from .evidence import _finished_runs, runs_missing_from_summary

    out = Path(out_dir)
    if steps < 16 or steps % 2:
        raise ValueError(f"steps must be an even number >= 16, got {steps}")
    manifest = read_manifest(out)
    summary_csv = out / "comparison" / "summary.csv"
    if not summary_csv.exists():
        raise ValueError(f"{summary_csv}: missing; run `sandswim campaign report` first (it writes summary.csv)")
    lengths = build_up_lengths(out)
    if lengths is None:
        raise ValueError(f"{out}: no calibration drag_summary.json with a measured build-up (mobilization)")
    pc = manifest["config"]["campaign"]["prediction"]
    predictors = Predictors(pc["grid"], pc["directions"], pc["steps"])
    summary = read_summary_csv(summary_csv)
    stale = runs_missing_from_summary(manifest, summary)
    if stale:
        raise ValueError(f"{summary_csv}: older than campaign.json, it lacks the finished run(s) {', '.join(stale)}; "
                         f"run `sandswim campaign report {out}` first (it rewrites summary.csv)")
    runs = [(row, entry, cfg) for row, entry, cfg in _finished_runs(manifest, summary) if cfg is not None]
    if not runs:
        raise ValueError(f"{out}: no finished, compared run")
    rows = []
    by_law = {}
    for row, entry, cfg in runs:
        by_law.setdefault((_law_for(cfg, manifest["law"]), cfg["rft"]["frame"], 3 * cfg["robot"]["link_length"]),
                          []).append((row, cfg))
    for (law_source, frame_name, body_length), group in by_law.items():
        predictor = predictors.get(law_source, frame_name)
        s0 = np.array([0.0, lengths[0], lengths[1]]) / body_length  # BL
        gaits = [_gait_of(cfg) for _, cfg in group]
        log(f"build-up: {len(gaits)} run(s), law {Path(str(law_source)).name}, {frame_name} frame, "
            f"s0 = {1e3 * lengths[0]:.2f} and {1e3 * lengths[1]:.2f} mm, {steps} and {steps // 2} steps")
        full = mobilized_motions(predictor.law, gaits, s0, predictor.frame, steps, cycles, elements_per_link)
        half = mobilized_motions(predictor.law, gaits, s0, predictor.frame, steps // 2, cycles, elements_per_link)
        for g, (row, cfg) in enumerate(group):
            comp = main_component(cfg["gait"]["name"])
            k = COMPONENTS.index(comp)
            plain, low, high = full.net[g, :, k]
            h_plain, h_low, h_high = half.net[g, :, k]
            rows.append({
                "index": row["index"], "label": row["label"], "gait": cfg["gait"]["name"],
                "amplitude": cfg["gait"]["amplitude"], "frame": frame_name, "component": comp,
                "s0_low_mm": 1e3 * lengths[0], "s0_high_mm": 1e3 * lengths[1], "rft_plain": plain,
                "rft_build_up_low": low, "rft_build_up_high": high,
                "build_up_over_plain_low": low / plain, "build_up_over_plain_high": high / plain,
                "half_steps_over_plain_low": h_low / h_plain, "half_steps_over_plain_high": h_high / h_plain,
                "dem_over_rft": row.get(f"dem_over_rft_{comp}", ""), "steps": steps,
                "elements_per_link": elements_per_link, "cycles": cycles,
                "unconverged": full.unconverged + half.unconverged})
    return rows


def write(out_dir, rows: list[dict]) -> Path:
    from .compare import write_csv

    folder = Path(out_dir) / "comparison"
    folder.mkdir(parents=True, exist_ok=True)
    return write_csv(folder / BUILD_UP_CSV, rows, COLUMNS)


def read(out_dir) -> list[dict]:
    from .compare import read_summary_csv

    path = Path(out_dir) / "comparison" / BUILD_UP_CSV
    return read_summary_csv(path) if path.exists() else []


def statements(rows: list[dict]) -> list[str]:
    """The report's reading of build_up.csv's rows (strings or numbers)."""
    if not rows:
        return []
    f = lambda v: float(v)  # noqa: E731
    parts, worst, share = [], 0.0, None
    for r in rows:
        lo, hi = f(r["build_up_over_plain_low"]), f(r["build_up_over_plain_high"])
        hlo, hhi = f(r["half_steps_over_plain_low"]), f(r["half_steps_over_plain_high"])
        shift = max(abs(lo - 1.0), abs(hi - 1.0))
        worst = max(worst, shift)
        dem = ""
        if r.get("dem_over_rft") not in ("", None):
            miss = abs(1.0 - f(r["dem_over_rft"]))
            dem = f"; DEM / RFT {f(r['dem_over_rft']):.3g}"
            if miss > 0 and (share is None or shift / miss > share[0]):
                share = (shift / miss, r["label"], 100 * miss)
        parts.append(f"{r['label']} ({r['component']}) {lo:.3f} / {hi:.3f} (at half the steps {hlo:.3f} / "
                     f"{hhi:.3f}){dem}")
    r0 = rows[0]
    verdict = (f"; of a run's own miss at most {100 * share[0]:.0f} % ({share[1]}: {100 * share[0] * share[2] / 100:.1f} "
               f"of {share[2]:.0f} points)" if share else "")
    return [f"RFT with the calibration's force build-up over travel (module rft_model.mobilization: each element's "
            f"force times 1 - exp(-s / s0), s its travel since its motion last reversed, s0 = s90 / ln 10 = "
            f"{f(r0['s0_low_mm']):.2f} and {f(r0['s0_high_mm']):.2f} mm; {r0['steps']} steps a cycle, "
            f"{r0['elements_per_link']} elements a link, the last of {r0['cycles']} cycles from rest), over plain "
            f"RFT, least / largest s0: " + "; ".join(parts) + ". A build-up of the measured size moves RFT's "
            f"prediction by at most {100 * worst:.1f} %{verdict} (comparison/{BUILD_UP_CSV})."]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m validation.analysis.build_up_study",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("campaign", help="a compared campaign folder (after `sandswim campaign report`, which writes comparison/summary.csv)")
    ap.add_argument("--steps", type=int, default=800, help="gait steps a cycle (even, >= 16; also run at half)")
    ap.add_argument("--elements", type=int, default=30, help="midpoint elements a link")
    ap.add_argument("--cycles", type=int, default=3, help="cycles from rest; the last is kept")
    args = ap.parse_args(argv)
    try:
        rows = compute(args.campaign, args.steps, args.elements, args.cycles)
    except ValueError as err:
        print(f"build_up_study: {err}", file=sys.stderr)
        return 2
    path = write(args.campaign, rows)
    for line in statements(rows):
        print(line)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
