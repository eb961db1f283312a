"""DEM runs beside rft_model's predictions with the same law, frame and gait (the paper's Figs. 3C, 5A, 5B).

Units everywhere: lengths in body lengths (BL = 3 link lengths), angles in radians, time as the gait phase
s = t / T in [0, 1] of a cycle (T = 1 / f). Body velocities are given per cycle: xi T (BL and rad per cycle;
xi in the body frame's own components), which makes the DEM, whose xi is in m/s and rad/s, comparable with
RFT's xi per unit gait phase tau (xi_tau 2 pi). Displacements over a cycle are h(0)^-1 h(s) of the comparison
frame h = g beta(alpha) (``rft.frame`` of the run: middle, average or optimal), from the cycle's start.

The law and the frame come from the campaign (``campaign.json``: its config expanded again, so each run's [rft]
table and the campaign's law), never from the run folder: a run stores its record in the middle-link frame only,
and its digest leaves [rft] out. Changing the comparison law or frame of a finished campaign therefore reruns no
DEM run; only this comparison is recomputed. Runs that differ only in [rft] share one DEM run (one folder).

DEM side (from a run's swim.h5): cycle k spans steps ramp_steps + k steps_per_cycle ... + steps_per_cycle;
its samples are the recorded steps. xi' = Ad_{beta^-1} xi + beta^-1 dbeta/dalpha alpha_dot with the recorded
alpha, alpha_dot (``swimmer.frames.in_frame``, the one frame change). RFT side: ``Predictor(law, frame, grid,
directions).predict(gait, steps)``: nonlinear RFT and the connection integral as trajectories, the CCF area
integral as the net displacement only.

Outputs (``compare_campaign``), in ``OUT/comparison/``:
- ``comparison.h5``: per run ``runs/<key>/`` (key: the run's digest; ``<digest>_<index>`` for each of several
  campaign runs sharing one DEM run): ``dem/phase`` (M,), ``dem/cycle`` (M,) int, ``dem/xi`` (M, 3)
  [BL/cycle, BL/cycle, rad/cycle], ``dem/displacement`` (M, 3) [BL, BL, rad] from each cycle's start,
  ``dem/per_cycle`` (C, 3) net per cycle and ``dem/mean`` (3,) their mean after the start-up cycles
  (``[campaign.convergence].skip_cycles``; attribute ``skipped_cycles``); for p in rft, connection: ``p/phase`` (N,),
  ``p/xi`` (N, 3) (at the integrator's Gauss nodes), ``p/displacement_phase`` (S+1,), ``p/displacement``
  (S+1, 3), ``p/net`` (3,); ``ccf/net`` (3,); attributes digest, gait, amplitude, direction, frequency, frame, law,
  label, group, values (JSON), summary (the run's summary.json). Sweep curves ``sweeps/circle_<direction>/``
  and ``sweeps/figure8/``: ``amplitude`` (K,) [rad], ``rft``, ``connection``, ``ccf`` (K, 3) net per cycle,
  ``dem_amplitude`` (R,), ``dem_mean`` (R, 3), ``dem_std`` (R, 3) (over cycles), ``dem_digest`` (R,) strings.
  File attributes: units, conventions, law, campaign name, format "sandswim-comparison" version 1.
- ``summary.csv``: one row per run, columns ``SUMMARY_COLUMNS`` (relative difference DEM / p - 1, ``relative_difference``, empty
  where |p| < 1e-6; dem_over_rft_* = DEM / RFT likewise; cycles_used: the cycles in the DEM mean).
A law file (the csv's law, the h5's law attributes) is named as the manifest records it (``recorded_path``: relative
to the campaign folder), so the committed tables do not carry this checkout's absolute paths.
Walls: a run's cycles from the first one in which a link corner comes closer than
``[campaign.convergence].wall_clearance`` particle diameters to a side wall are left out of its mean (the links
pass through the container's walls; near one the wall shapes the flow); a run with no clear cycle after the
start-up is a row with status "wall-limited ..." and no DEM values.

Contrast (issue 11 item 4): every finished run is also predicted with more laws (``contrast_laws``), labelled
- ``campaign``: the comparison law itself (the rows of summary.csv again);
- ``campaign_side_only``: where the comparison law is a sandswim-law/2 law with end faces
  (``rft_model.laws.LawWithEndFaces``, e.g. a calibration's drag_law_v2.json), its side law alone, without end faces;
- each law of ``[campaign.prediction].contrast`` (default plastic-6mm and viscous): the preset's name or the law
  file's stem (one the comparison law already is is left out).
Each label in its own ``rft.frame`` (the optimal frame is the law's own: the DEM is moved into each, so the DEM
columns differ between labels only there). Outputs: ``contrast.csv`` (one row per finished run x label x
prediction, columns ``CONTRAST_COLUMNS``; reldiff = DEM / p - 1, empty where |p| < 1e-6), and in comparison.h5
``runs/<key>/contrast/<label>/``: ``dem/mean``, ``dem/std``, ``dem/per_cycle`` and ``{rft,connection,ccf}/net``
(attributes law_label, law_source, law_kind, description, frame, units), and on each sweep
``sweeps/<sweep>/contrast/<label>/``: ``amplitude``, ``rft``, ``connection``, ``ccf`` (the law's curves).
``paper_contrast(rows)`` answers issue 11 item 6's two contrast questions from contrast.csv's rows.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np

from dem.io import atomic_path
from swimmer import se2
from swimmer.frames import in_frame
from swimmer.gaits import GAITS

from ..config import manifest_convergence
from ..runs.swim import cycles_clear_of_walls

PREDICTIONS = ("rft", "connection", "ccf")
COMPONENTS = ("x", "y", "theta")
SMALL = 1e-6  # |prediction| below which a relative difference is not reported
SUMMARY_COLUMNS = (
    ["index", "group", "label", "digest", "status", "gait", "amplitude", "direction", "frequency_hz", "cycles",
     "cycles_used", "frame", "law"]
    + [f"dem_{c}" for c in COMPONENTS] + [f"dem_std_{c}" for c in COMPONENTS]
    + [f"{p}_{c}" for p in PREDICTIONS for c in COMPONENTS]
    + [f"reldiff_{p}_{c}" for p in PREDICTIONS for c in COMPONENTS]
    + [f"dem_over_rft_{c}" for c in COMPONENTS]
    + ["inertial_number", "mean_overlap_over_diameter", "max_overlap_over_diameter", "n_particles", "dt_s",
       "steps", "wall_time_s"])
CONTRAST_COLUMNS = (
    ["index", "digest", "group", "label", "gait", "amplitude", "direction", "frame", "cycles", "law_label",
     "law_source", "law_kind", "description", "prediction"]
    + list(COMPONENTS) + [f"dem_{c}" for c in COMPONENTS] + [f"dem_std_{c}" for c in COMPONENTS]
    + [f"reldiff_{c}" for c in COMPONENTS] + ["rft_unconverged"])
CAMPAIGN_LABEL, SIDE_LABEL = "campaign", "campaign_side_only"
UNITS = {"xi": "BL/cycle, BL/cycle, rad/cycle (xi T, comparison-frame components)",
         "displacement": "BL, BL, rad (h(0)^-1 h(s) of the comparison frame, from the cycle's start)",
         "phase": "t / T within the cycle", "amplitude": "rad (butterfly: scale factor)"}


def _law_for(run_cfg: dict, law: str) -> str:
    return run_cfg["rft"]["law"] if law == "rft" else law


class Predictors:
    """One ``Predictor`` per (law, frame), built on first use (building the connection grid takes seconds)."""

    def __init__(self, grid=(-2.5, 2.5, 41), directions=24, steps=400):
        self.grid, self.directions, self.steps = tuple(grid), int(directions), int(steps)
        self._cache = {}

    def get(self, law: str, frame: str, side_only: bool = False):
        """The predictor of a law (preset or file) in a frame; side_only: the law's side law alone."""
        from rft_model.laws import load_law
        from rft_model.predict import Predictor

        key = (law, frame, side_only)
        if key not in self._cache:
            obj = load_law(law)
            if side_only:
                obj = side_law(obj)
                if obj is None:
                    raise ValueError(f"law {law}: has no side law with end faces to leave out")
            self._cache[key] = Predictor(obj, frame, self.grid, self.directions)
        return self._cache[key]


def side_law(law):
    """The side law of a law with end faces (``rft_model.laws.LawWithEndFaces``), else None."""
    from rft_model.laws import LawWithEndFaces

    if isinstance(law, LawWithEndFaces) and law.end_face is not None and law.side is not None:
        return law.side
    return None


def _law_name(law: str) -> str:
    from rft_model.laws import PRESET_NAMES
    return law if law in PRESET_NAMES else Path(law).stem


def _loaded(source: str, what: str):
    from rft_model.laws import LawError, load_law
    try:
        return load_law(source)
    except LawError as err:
        raise ValueError(f"{what}: {err}") from None


def _law_file_name(law: str) -> str:
    from rft_model.laws import PRESET_NAMES
    return f"preset {law}" if law in PRESET_NAMES else f"law file {Path(law).name}"


def contrast_laws(run_law: str, contrast=()) -> list[dict]:
    """The laws a run is predicted with (module docstring): [{label, source, side_only, kind, description}], the
    comparison law first. A law file that is gone is a ValueError naming it."""
    main = _loaded(run_law, "the comparison law")
    side = side_law(main)
    faces = ", with its end faces (side law + end faces)" if side is not None else ""
    out = [{"label": CAMPAIGN_LABEL, "source": run_law, "side_only": False, "kind": main.kind,
            "description": f"the comparison law ({_law_file_name(run_law)}){faces}"}]
    if side is not None:
        out.append({"label": SIDE_LABEL, "source": run_law, "side_only": True, "kind": side.kind,
                    "description": f"the comparison law's side law alone ({_law_file_name(run_law)}), "
                                   f"without end faces"})
    labels = {e["label"] for e in out}
    for i, source in enumerate(contrast):
        if source == run_law:
            continue
        law = _loaded(source, f"campaign.prediction.contrast.{i}")
        label = _law_name(source)
        while label in labels:
            label = f"{label}_{i}"
        labels.add(label)
        out.append({"label": label, "source": source, "side_only": False, "kind": law.kind,
                    "description": f"contrast law: {_law_file_name(source)}"})
    return out


def dem_cycles(run_directory, frame, body_length: float, skip_cycles: int = 0, clear_cycles: int | None = None
               ) -> dict:
    """The DEM run's cycles in the comparison frame (module docstring); frame: a ``swimmer.frames.Frame``.

    ``per_cycle`` holds every cycle; ``mean`` and ``std`` are over the cycles after the first ``skip_cycles``
    (the start-up transient, ``[campaign.convergence].skip_cycles``), or over all of them when a run has no more
    cycles than that (``skipped`` says how many were left out), and before cycle ``clear_cycles`` (the first one
    within the wall clearance, ``validation.runs.swim.cycles_clear_of_walls``; None: all; ``used``: the cycles
    the mean is over). ``std`` is NaN where the mean is over one cycle (``spread_text`` says so)."""
    d = Path(run_directory)
    summary = json.loads((d / "summary.json").read_text())
    with h5py.File(d / "swim.h5", "r") as f:
        rec = {k: f["record"][k][()] for k in ("step", "time", "pose", "xi", "alpha", "alpha_dot")}
    ramp, spc, cycles = summary["ramp_steps"], summary["steps_per_cycle"], summary["cycles"]
    period = spc * summary["dt"]
    phases, cycle_index, xis, disps, nets = [], [], [], [], []
    for k in range(cycles):
        a, b = ramp + k * spc, ramp + (k + 1) * spc
        sel = np.flatnonzero((rec["step"] >= a) & (rec["step"] <= b))
        to_bl = np.array([1 / body_length, 1 / body_length, 1.0])
        rel = se2.relative(rec["pose"][sel][0], rec["pose"][sel]) * to_bl  # g(0)^-1 g(s), BL
        h, xi = in_frame(frame, rec["alpha"][sel], rel, rec["xi"][sel] * to_bl, rec["alpha_dot"][sel])
        h = se2.relative(h[0], h)  # h(0)^-1 h(s)
        phases.append((rec["step"][sel] - a) / spc)
        cycle_index.append(np.full(sel.size, k))
        xis.append(xi * period)
        disps.append(h)
        nets.append(h[-1])
    per_cycle = np.array(nets)
    end = cycles if clear_cycles is None else int(clear_cycles)
    if end < 1:
        raise ValueError(f"{d}: no cycle clear of the walls")
    skipped = int(skip_cycles) if end > skip_cycles else 0
    kept = per_cycle[skipped:end]
    # one cycle has no spread: NaN, not a std of 0 that would read as a perfectly repeatable swim
    std = kept.std(0) if len(kept) > 1 else np.full(per_cycle.shape[1], np.nan)
    return {"phase": np.concatenate(phases), "cycle": np.concatenate(cycle_index), "xi": np.concatenate(xis),
            "displacement": np.concatenate(disps), "per_cycle": per_cycle, "mean": kept.mean(0),
            "std": std, "skipped": skipped, "used": (skipped, end), "summary": summary}


def predicted_cycle(predictor, gait, steps: int) -> dict:
    """rft_model's three predictions for one gait, as trajectories over a cycle in the predictor's frame."""
    from rft_model.predict import motion_in_frame

    pred = predictor.predict(gait, steps)
    out = {"ccf": {"net": np.asarray(pred.ccf, float)}, "rft_unconverged": pred.rft_unconverged}
    for key in ("rft", "connection"):
        motion = pred.motions[key]
        poses, xi = motion_in_frame(motion, gait, predictor.frame)
        out[key] = {"phase": (motion.tau_nodes / (2 * np.pi)).reshape(-1), "xi": (xi * 2 * np.pi).reshape(-1, 3),
                    "displacement_phase": motion.tau / (2 * np.pi), "displacement": poses,
                    "net": np.asarray(getattr(pred, key), float)}
    return out


def _gait_of(cfg: dict):
    from swimmer.gaits import make_gait
    g = cfg["gait"]
    return make_gait(g["name"], g["amplitude"], g["direction"])


def _reach(gait) -> float:
    return float(np.abs(gait.shape(np.linspace(0, 2 * np.pi, 721))).max())


def sweep_curves(predictors: Predictors, law: str, frame: str, gait_name: str, direction: str, amplitudes,
                 n_points: int, side_only: bool = False) -> dict:
    """RFT curves over amplitude for the sweep figures: from 0.1 rad to 1.15 x the largest run amplitude,
    limited to gaits inside the connection grid."""
    from swimmer.gaits import make_gait

    predictor = predictors.get(law, frame, side_only)
    hi = min(predictors.grid[1], -predictors.grid[0])
    top = 1.15 * max(amplitudes)
    grid = np.linspace(min(0.1, 0.5 * min(amplitudes)), top, n_points)
    gaits, kept = [], []
    for a in grid:
        try:
            g = make_gait(gait_name, float(a), direction).validate()
        except ValueError:
            continue
        if _reach(g) <= hi:
            gaits.append(g)
            kept.append(a)
    preds = predictor.predict_many(gaits, predictors.steps) if gaits else []
    return {"amplitude": np.asarray(kept, float),
            **{k: np.array([getattr(p, k) for p in preds]).reshape(-1, 3) for k in PREDICTIONS}}


def relative_difference(value, reference, small: float = SMALL) -> float:
    """value / reference - 1: how much further value goes than reference in reference's own direction, NaN where
    |reference| <= small. One convention for every sign: a DEM rotation of -0.056 rad against a predicted -0.123 is
    -54 %, as 0.056 against 0.123 is (the (value - reference) / |reference| used before read +54 % there), and a
    wrong sign reads below -100 %. The comparisons' reldiff and the convergence study's effects are this."""
    return value / reference - 1.0 if abs(reference) > small else float("nan")


def _rel(dem, pred):
    rel = relative_difference(dem, pred)
    return "" if not np.isfinite(rel) else rel


def _ratio(dem, pred):
    return "" if abs(pred) < SMALL else dem / pred


def campaign_run_configs(manifest: dict) -> dict[int, dict]:
    """Each run's resolved config (run index -> plain data) as the campaign expands it now: its [rft] table is
    the campaign's, whatever the run folder's config.json says (the run digest leaves [rft] out)."""
    from ..config import CampaignConfig

    try:
        runs = CampaignConfig.model_validate(manifest["config"]).runs()
    except (ValueError, KeyError, TypeError):  # an older or damaged manifest: the run folders' config.json
        return {}
    return {r.index: r.config.resolved() for r in runs}


def run_keys(manifest: dict) -> dict[int, str]:
    """Run index -> its group name in comparison.h5: the digest, or ``<digest>_<index>`` where several campaign
    runs (differing only in [rft]) share one DEM run."""
    counts: dict[str, int] = {}
    for entry in manifest["runs"]:
        counts[entry["digest"]] = counts.get(entry["digest"], 0) + 1
    return {e["index"]: e["digest"] if counts[e["digest"]] == 1 else f"{e['digest']}_{e['index']}"
            for e in manifest["runs"]}


def compare_campaign(out_dir, progress=False) -> dict:
    """Compare every finished run of the campaign in ``out_dir`` with rft_model; write comparison.h5 and
    summary.csv (module docstring). Returns {comparison, csv, runs}."""
    out = Path(out_dir)
    from ..campaign.manifest import read_manifest

    manifest = read_manifest(out)
    law = manifest["law"]
    pc = manifest["config"]["campaign"]["prediction"]
    predictors = Predictors(pc["grid"], pc["directions"], pc["steps"])
    conv = manifest_convergence(manifest)
    skip, wall = conv.skip_cycles, conv.wall_clearance
    contrast = _contrast_of(manifest)
    for i, source in enumerate(contrast):  # a contrast law file that is gone: an error now, not after some runs
        _loaded(source, f"campaign.prediction.contrast.{i} (in {out / 'campaign.json'})")
    expanded, keys = campaign_run_configs(manifest), run_keys(manifest)
    cdir = out / "comparison"
    cdir.mkdir(parents=True, exist_ok=True)
    rows, per_run, sweep_points, contrast_rows = [], {}, {}, []
    for entry in manifest["runs"]:
        d = out / entry["dir"]
        cfg = expanded.get(entry["index"])
        if cfg is None and (d / "config.json").exists():
            cfg = json.loads((d / "config.json").read_text())
        row = {k: "" for k in SUMMARY_COLUMNS}
        row.update({"index": entry["index"], "group": entry["group"], "label": entry["label"],
                    "digest": entry["digest"], "status": entry["status"]})
        finished = (d / "summary.json").exists() and (d / "swim.h5").exists() and cfg is not None
        if cfg is not None:
            g = cfg["gait"]
            row.update({"gait": g["name"], "amplitude": g["amplitude"], "direction": g["direction"],
                        "frequency_hz": g["frequency"], "cycles": g["cycles"], "frame": cfg["rft"]["frame"],
                        "law": _source_for_files(_law_for(cfg, law), out)})
        if not finished:
            rows.append(row)
            continue
        summary = json.loads((d / "summary.json").read_text())
        if summary.get("config_digest") != entry["digest"]:
            rows.append(row)
            continue
        row["status"] = "finished" if entry["status"] in ("finished", "skipped", "pending") else entry["status"]
        clear = cycles_clear_of_walls(summary, wall)
        if clear is not None and clear <= min(skip, summary["cycles"] - 1):  # no cycle after the start-up is clear
            row["status"] = f"wall-limited (within {wall:g} diameters of a wall from cycle {clear + 1})"
            rows.append(row)
            continue
        run_law, frame_name = _law_for(cfg, law), cfg["rft"]["frame"]
        predictor = predictors.get(run_law, frame_name)
        gait = _gait_of(cfg)
        body_length = 3 * cfg["robot"]["link_length"]
        dem = dem_cycles(d, predictor.frame, body_length, skip, clear)
        pred = predicted_cycle(predictor, gait, predictors.steps)
        key = keys[entry["index"]]
        laws = contrast_laws(run_law, contrast)
        versus = {}
        for spec in laws:
            if spec["label"] == CAMPAIGN_LABEL:
                versus[spec["label"]] = {"spec": spec, "dem": dem, "pred": pred, "frame": frame_name}
                continue
            other = predictors.get(spec["source"], frame_name, spec["side_only"])
            # Only the optimal frame depends on the law; in the middle and average frames the DEM is the same.
            other_dem = dem_cycles(d, other.frame, body_length, skip, clear) if frame_name == "optimal" else dem
            versus[spec["label"]] = {"spec": spec, "dem": other_dem,
                                     "pred": predicted_cycle(other, gait, predictors.steps), "frame": frame_name}
        contrast_rows += _contrast_rows(entry, cfg, versus, out)
        per_run[key] = {"dem": dem, "pred": pred, "cfg": cfg, "entry": entry, "law": run_law, "contrast": versus}
        row["cycles_used"] = dem["used"][1] - dem["used"][0]
        for i, c in enumerate(COMPONENTS):
            row[f"dem_{c}"], row[f"dem_std_{c}"] = dem["mean"][i], dem["std"][i]
            for p in PREDICTIONS:
                row[f"{p}_{c}"] = pred[p]["net"][i]
                row[f"reldiff_{p}_{c}"] = _rel(dem["mean"][i], pred[p]["net"][i])
            row[f"dem_over_rft_{c}"] = _ratio(dem["mean"][i], pred["rft"]["net"][i])
        row.update({"inertial_number": summary.get("inertial_number", ""),
                    "mean_overlap_over_diameter": summary.get("mean_overlap_over_diameter", ""),
                    "max_overlap_over_diameter": summary.get("max_overlap_over_diameter", ""),
                    "n_particles": summary.get("n_particles", ""), "dt_s": summary.get("dt", ""),
                    "steps": summary.get("steps", ""), "wall_time_s": summary.get("wall_time_s_this_call", "")})
        rows.append(row)
        kind = GAITS[cfg["gait"]["name"]]
        if kind.swept:
            family = cfg["gait"]["name"] + (f"_{cfg['gait']['direction']}" if kind.directed else "")
            sweep_points.setdefault((family, run_law, frame_name), []).append(key)

    sweeps = {}
    for (family, run_law, frame_name), digests in sweep_points.items():
        first = per_run[digests[0]]["cfg"]["gait"]
        amps = [per_run[dg]["cfg"]["gait"]["amplitude"] for dg in digests]
        name, direction = first["name"], first["direction"]
        label = (family if len({k for k, _, _ in sweep_points}) == len(sweep_points)
                 else f"{family}_{Path(str(run_law)).stem}_{frame_name}")
        curves = sweep_curves(predictors, run_law, frame_name, name, direction, amps, pc["curve_points"])
        contrast_curves = {}
        for spec in contrast_laws(run_law, contrast)[1:]:
            contrast_curves[spec["label"]] = (
                sweep_curves(predictors, spec["source"], frame_name, name, direction, amps, pc["curve_points"],
                             side_only=spec["side_only"]), spec)
        order = np.argsort(amps)
        curves.update({"dem_amplitude": np.asarray(amps, float)[order],
                       "dem_mean": np.array([per_run[digests[i]]["dem"]["mean"] for i in order]),
                       "dem_std": np.array([per_run[digests[i]]["dem"]["std"] for i in order]),
                       "dem_digest": np.array([digests[i] for i in order], dtype="S")})
        sweeps[label] = (curves, {"gait": name, "direction": direction, "law": run_law, "frame": frame_name},
                         contrast_curves)

    h5_path = write_comparison(cdir / "comparison.h5", manifest, per_run, sweeps, out)
    csv_path = write_summary_csv(cdir / "summary.csv", rows)
    contrast_path = write_csv(cdir / "contrast.csv", contrast_rows, CONTRAST_COLUMNS)
    return {"comparison": str(h5_path), "csv": str(csv_path), "contrast": str(contrast_path), "runs": len(per_run)}


def _contrast_of(manifest: dict) -> tuple:
    """[campaign.prediction].contrast of the manifest's campaign (its default where an older manifest has none)."""
    from ..config import PredictionConfig

    pc = manifest["config"]["campaign"]["prediction"]
    return tuple(pc["contrast"]) if "contrast" in pc else PredictionConfig().contrast


def _source_for_files(source: str, out: Path) -> str:
    from ..campaign.manifest import recorded_path
    return recorded_path(source, out)


def _contrast_rows(entry: dict, cfg: dict, versus: dict, out: Path) -> list[dict]:
    """contrast.csv's rows of one run: one per law label and prediction."""
    g = cfg["gait"]
    rows = []
    for label, v in versus.items():
        spec, dem, pred = v["spec"], v["dem"], v["pred"]
        for p in PREDICTIONS:
            row = {"index": entry["index"], "digest": entry["digest"], "group": entry["group"],
                   "label": entry["label"], "gait": g["name"], "amplitude": g["amplitude"],
                   "direction": g["direction"], "frame": v["frame"], "cycles": len(dem["per_cycle"]),
                   "law_label": label, "law_source": _source_for_files(spec["source"], out), "law_kind": spec["kind"],
                   "description": spec["description"], "prediction": p,
                   "rft_unconverged": pred["rft_unconverged"] if p == "rft" else ""}
            for i, c in enumerate(COMPONENTS):
                row[c] = pred[p]["net"][i]
                row[f"dem_{c}"], row[f"dem_std_{c}"] = dem["mean"][i], dem["std"][i]
                row[f"reldiff_{c}"] = _rel(dem["mean"][i], pred[p]["net"][i])
            rows.append(row)
    return rows


def write_comparison(path: Path, manifest: dict, per_run: dict, sweeps: dict, out: Path | None = None) -> Path:
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update({"format": "sandswim-comparison", "format_version": 1, "campaign": manifest["name"],
                        "law": _source_for_files(manifest["law"], out), "units": json.dumps(UNITS),
                        "conventions": "phase s = t/T; xi per cycle = xi T; displacement h(0)^-1 h(s) in the "
                                       "run's rft.frame; DEM xi converted with Ad_{beta^-1} xi + "
                                       "beta^-1 dbeta alpha_dot; BL = 3 link lengths"})
        for key, r in per_run.items():
            g = f.create_group(f"runs/{key}")
            cfg, entry = r["cfg"], r["entry"]
            g.attrs.update({"digest": entry["digest"], "gait": cfg["gait"]["name"],
                            "amplitude": cfg["gait"]["amplitude"],
                            "direction": cfg["gait"]["direction"], "frequency": cfg["gait"]["frequency"],
                            "frame": cfg["rft"]["frame"], "law": _source_for_files(r["law"], out),
                            "label": entry["label"],
                            "group": entry["group"], "values": json.dumps(entry["values"]),
                            "summary": json.dumps(r["dem"]["summary"]),
                            "rft_unconverged": r["pred"]["rft_unconverged"]})
            for k in ("phase", "cycle", "xi", "displacement", "per_cycle", "mean"):
                g[f"dem/{k}"] = r["dem"][k]
            g["dem"].attrs["skipped_cycles"] = r["dem"]["skipped"]  # start-up cycles left out of mean and std
            g["dem"].attrs["cycles_used"] = list(r["dem"]["used"])  # [first, end): after the start-up, clear of walls
            for p in ("rft", "connection"):
                for k, v in r["pred"][p].items():
                    g[f"{p}/{k}"] = v
            g["ccf/net"] = r["pred"]["ccf"]["net"]
            for label, v in r.get("contrast", {}).items():
                c = g.create_group(f"contrast/{label}")
                c.attrs.update(_contrast_attrs(v["spec"], out, frame=v["frame"]))
                for k in ("mean", "std", "per_cycle"):
                    c[f"dem/{k}"] = v["dem"][k]
                for p in PREDICTIONS:
                    c[f"{p}/net"] = v["pred"][p]["net"]
                c.attrs["rft_unconverged"] = v["pred"]["rft_unconverged"]
        for label, (curves, attrs, *more) in sweeps.items():
            g = f.create_group(f"sweeps/{label}")
            g.attrs.update(attrs)
            for k, v in curves.items():
                g[k] = v
            for law_label, (lc, spec) in (more[0] if more else {}).items():
                c = g.create_group(f"contrast/{law_label}")
                c.attrs.update(_contrast_attrs(spec, out))
                for k, v in lc.items():
                    c[k] = v
    return path


def _contrast_attrs(spec: dict, out, **extra) -> dict:
    source = spec["source"] if out is None else _source_for_files(spec["source"], out)
    return {"law_label": spec["label"], "law_source": source, "law_kind": spec["kind"],
            "description": spec["description"], "side_only": spec["side_only"],
            "units": json.dumps({"net": "BL, BL, rad per cycle (x, y, theta) in the label's rft.frame",
                                 "amplitude": UNITS["amplitude"]}), **extra}


def write_summary_csv(path: Path, rows: list[dict]) -> Path:
    return write_csv(path, rows, SUMMARY_COLUMNS)


CSV_SIGNIFICANT_DIGITS = 6  # floats in the CSV tables; a value read back is within CSV_ROUNDING (relative) of the run's
CSV_ROUNDING = 0.5 * 10.0 ** (1 - CSV_SIGNIFICANT_DIGITS)


def write_csv(path: Path, rows: list[dict], columns) -> Path:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.{CSV_SIGNIFICANT_DIGITS}g}" if isinstance(v, (float, np.floating)) else v)
                        for k, v in row.items()})
    return path


def load_comparison(path) -> dict:
    """comparison.h5 as a flat dict: dataset paths -> arrays, ``attrs/<group>`` -> that group's attributes."""
    data = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                data[name] = obj[()]
            else:
                data[f"attrs/{name}"] = dict(obj.attrs)
        f.visititems(visit)
        data["attrs"] = dict(f.attrs)
    return data


def read_summary_csv(path) -> list[dict]:
    with Path(path).open(newline="") as fh:
        return list(csv.DictReader(fh))


PAPER_UNIT_CIRCLE_RATIO = 1.55  # REFERENCE.md section 7: the granular unit circle moves about 1.55 x the viscous one
_PRED_NAMES = {"rft": "nonlinear RFT", "connection": "connection integral", "ccf": "CCF estimate"}


def spread_text(std, sign: str = "+-") -> str:
    """'+- <std>' after a DEM mean over cycles, or what stands in for it where one cycle gave no spread (NaN)."""
    std = _num(std)
    return f"{sign} {std:.2g}" if np.isfinite(std) else "(one cycle: no spread)"


def _num(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def _forward(row, key="x"):
    """Forward displacement per cycle: x, or -x for a counter-clockwise circle (which swims backwards)."""
    x = _num(row[key])
    return -x if row["gait"] == "circle" and row["direction"] == "ccw" else x


#: issue 11 item 6's goal: DEM within 15 % of the DEM-calibrated RFT for circles up to 1 rad, the sign right for
#: every gait, the figure-eight's rotation within 15 %
AGREEMENT_TOLERANCE = 0.15
AGREEMENT_CIRCLE_MAX_AMPLITUDE = 1.0


def main_component(gait_name: str) -> str:
    """The component a gait is judged by: theta for the figure-eight (it turns in place), x otherwise."""
    return "theta" if gait_name == "figure8" else "x"


def paper_agreement(rows) -> dict:
    """Issue 11 item 6's agreement question measured from contrast.csv's rows (strings or numbers), for the
    comparison law (label ``campaign``) and, where it has end faces, its side law alone (``campaign_side_only``):
    per run and prediction, the gait's main component (``main_component``) of the DEM and of the prediction, their
    relative difference, whether the signs agree, and whether the 15 % goal applies (circles up to 1 rad: x;
    figure-eights: theta) and holds. Returns {runs: [...], summary: {label: {prediction: counts}}, statements}."""
    runs, summary = [], {}
    for r in rows:
        label = r["law_label"]
        if label not in (CAMPAIGN_LABEL, SIDE_LABEL):
            continue
        comp = main_component(r["gait"])
        dem, pred = _num(r[f"dem_{comp}"]), _num(r[comp])
        rel = relative_difference(dem, pred)
        goal = ((r["gait"] == "circle" and _num(r["amplitude"]) <= AGREEMENT_CIRCLE_MAX_AMPLITUDE + 1e-9)
                or r["gait"] == "figure8")
        entry = {"index": int(r["index"]), "label": r["label"], "gait": r["gait"], "amplitude": _num(r["amplitude"]),
                 "law_label": label, "prediction": r["prediction"], "component": comp, "dem": dem,
                 "dem_std": _num(r[f"dem_std_{comp}"]), "predicted": pred, "reldiff": rel,
                 "sign_right": bool(np.sign(dem) == np.sign(pred)), "goal_applies": goal,
                 "within_goal": bool(goal and np.isfinite(rel) and abs(rel) <= AGREEMENT_TOLERANCE)}
        runs.append(entry)
        c = summary.setdefault(label, {}).setdefault(r["prediction"], {"runs": 0, "sign_right": 0, "goal_runs": 0,
                                                                        "within_goal": 0})
        c["runs"] += 1
        c["sign_right"] += entry["sign_right"]
        c["goal_runs"] += goal
        c["within_goal"] += entry["within_goal"]
    statements = []
    if not runs:
        statements.append("Agreement: no finished run.")
    names = {CAMPAIGN_LABEL: "the comparison law", SIDE_LABEL: "its side law alone (no end faces)"}
    for label, per in summary.items():
        parts = [f"{_PRED_NAMES[p]}: {c['within_goal']} of {c['goal_runs']} within "
                 f"{100 * AGREEMENT_TOLERANCE:g} %, sign right in {c['sign_right']} of {c['runs']}"
                 for p, c in per.items()]
        statements.append(f"Agreement with {names[label]} (goal: circles up to {AGREEMENT_CIRCLE_MAX_AMPLITUDE:g} "
                          f"rad in x and figure-eights in theta within {100 * AGREEMENT_TOLERANCE:g} %, the sign "
                          f"right for every gait): " + "; ".join(parts) + ".")
    misses = [e for e in runs if e["law_label"] == CAMPAIGN_LABEL and e["prediction"] == "rft"
              and (not e["sign_right"] or (e["goal_applies"] and not e["within_goal"]))]
    for e in misses:
        statements.append(f"Miss: run {e['index']} ({e['label']}), {e['component']} DEM {e['dem']:.4g} "
                          f"{spread_text(e['dem_std'])} vs nonlinear RFT {e['predicted']:.4g} ({_pct_text(e['reldiff'])}"
                          f"{'' if e['sign_right'] else ', wrong sign'}).")
    return {"runs": runs, "summary": summary, "statements": statements}


def dem_over_laws(rows) -> dict:
    """DEM / nonlinear RFT of each run's main component (``main_component``) for every law label of contrast.csv's
    rows (strings or numbers): how far each law is from the DEM side by side (1 = agreement; NaN where |RFT| <
    SMALL). Returns {labels: [law labels in the rows' order], runs: [{index, label, component, ratio: {law
    label: DEM / RFT}}] in the rows' order}."""
    labels, runs = [], {}
    for r in rows:
        if r["prediction"] != "rft":
            continue
        comp = main_component(r["gait"])
        dem, pred = _num(r[f"dem_{comp}"]), _num(r[comp])
        if r["law_label"] not in labels:
            labels.append(r["law_label"])
        run = runs.setdefault(int(r["index"]), {"index": int(r["index"]), "label": r["label"], "component": comp,
                                                 "ratio": {}})
        run["ratio"][r["law_label"]] = dem / pred if abs(pred) > SMALL else float("nan")
    return {"labels": labels, "runs": list(runs.values())}


def _pct_text(rel: float) -> str:
    return f"{100 * rel:+.1f} %" if np.isfinite(rel) else "no relative difference: |prediction| ~ 0"


def paper_contrast(rows) -> dict:
    """Issue 11 item 6's contrast questions measured from contrast.csv's rows (strings or numbers):

    - ``unit_circle``: per circle run of amplitude 1 rad, x of DEM (the campaign law's frame) and of each granular
      law's three predictions over x of the viscous law's same prediction (the paper: about 1.55);
    - ``butterfly``: per butterfly run, whether its forward x exceeds every circle run's (clockwise: x,
      counter-clockwise: -x), for DEM and each law's three predictions.
    Returns {unit_circle: [...], butterfly: [...], statements: [str]}; statements say what is measured, and what is
    missing (no such run, no viscous law among the labels)."""
    by_run: dict[int, dict] = {}
    for r in rows:
        by_run.setdefault(int(r["index"]), {})[(r["law_label"], r["prediction"])] = r
    statements, unit, butterfly = [], [], []

    def first(run):
        return next(iter(run.values()))

    circles = {i: run for i, run in by_run.items() if first(run)["gait"] == "circle"}
    for i, run in sorted(circles.items()):
        head = first(run)
        if abs(_num(head["amplitude"]) - 1.0) > 1e-9:
            continue
        viscous = next((lab for (lab, p), r in run.items() if r["law_kind"] == "viscous"), None)
        own = "; optimal frame: each law's own, the DEM in the comparison law's" if head["frame"] == "optimal" else ""
        where = f"run {i} ({head['label']}: {head['direction']} circle, {head['frame']} frame{own})"
        if viscous is None:
            statements.append(f"Unit circle, {where}: no viscous law among the labels (add \"viscous\" to "
                              f"[campaign.prediction].contrast), so no granular/viscous ratio.")
            continue
        ref = {p: _num(run[(viscous, p)]["x"]) for p in PREDICTIONS}
        dem = run[(CAMPAIGN_LABEL, "rft")]
        entry = {"index": i, "label": head["label"], "viscous_label": viscous, "viscous_x": ref,
                 "dem_x": _num(dem["dem_x"]), "dem_std_x": _num(dem["dem_std_x"]),
                 "dem_over_viscous": {p: _num(dem["dem_x"]) / ref[p] if abs(ref[p]) > SMALL else float("nan")
                                      for p in PREDICTIONS}, "laws": {}}
        for lab in dict.fromkeys(lab for lab, _ in run):
            if run[(lab, "rft")]["law_kind"] == "viscous":
                continue
            entry["laws"][lab] = {p: _num(run[(lab, p)]["x"]) / ref[p] if abs(ref[p]) > SMALL else float("nan")
                                  for p in PREDICTIONS}
        unit.append(entry)
        laws = "; ".join(f"{lab} " + " / ".join(f"{v:.3g}" for v in ratios.values())
                         for lab, ratios in entry["laws"].items())
        statements.append(
            f"Unit circle, {where}: DEM x = {entry['dem_x']:.4g} {spread_text(entry['dem_std_x'])} BL per cycle"
            f"{' (std over cycles)' if np.isfinite(entry['dem_std_x']) else ''} is "
            f"{entry['dem_over_viscous']['rft']:.3g} x viscous RFT's x = {ref['rft']:.4g} BL "
            f"(the paper: about {PAPER_UNIT_CIRCLE_RATIO} for the granular swimmer). Granular law / viscous ratio "
            f"of x, nonlinear RFT / connection integral / CCF estimate: {laws or 'no granular law'}.")
    flies = {i: run for i, run in by_run.items() if first(run)["gait"] == "butterfly"}
    if flies and not circles:
        statements.append("Butterfly: no circle run to compare with.")
    for i, run in sorted(flies.items()) if circles else ():
        head = first(run)
        entry = {"index": i, "label": head["label"], "dem": {}, "laws": {}}
        dem_b = run[(CAMPAIGN_LABEL, "rft")]
        best = max(circles.items(), key=lambda kv: _forward(kv[1][(CAMPAIGN_LABEL, "rft")], "dem_x"))
        best_row = best[1][(CAMPAIGN_LABEL, "rft")]
        b, c = _num(dem_b["dem_x"]), _forward(best_row, "dem_x")
        spread = float(np.hypot(_num(dem_b["dem_std_x"]), _num(best_row["dem_std_x"])))
        entry["dem"] = {"butterfly_x": b, "best_circle_x": c, "best_circle": best_row["label"], "exceeds": b > c,
                        "combined_std": spread}
        parts = []
        for lab in dict.fromkeys(lab for lab, _ in run):
            verdicts = {}
            for p in PREDICTIONS:
                have = {j: _forward(cr[(lab, p)]) for j, cr in circles.items() if (lab, p) in cr}
                if not have:
                    continue
                j = max(have, key=have.get)
                verdicts[p] = {"butterfly_x": _num(run[(lab, p)]["x"]), "best_circle_x": have[j],
                               "best_circle": circles[j][(lab, p)]["label"],
                               "exceeds": _num(run[(lab, p)]["x"]) > have[j]}
            entry["laws"][lab] = verdicts
            if verdicts:
                parts.append(f"{lab}: " + ", ".join(
                    f"{_PRED_NAMES[p]} {v['butterfly_x']:.4g} vs {v['best_circle_x']:.4g} "
                    f"({'exceeds' if v['exceeds'] else 'does not exceed'})" for p, v in verdicts.items()))
        butterfly.append(entry)
        statements.append(
            f"Butterfly, run {i} ({head['label']}, {head['frame']} frame) against {len(circles)} circle run(s): DEM x = "
            f"{b:.4g} BL per cycle {'exceeds' if b > c else 'does not exceed'} the largest circle's "
            f"{c:.4g} ({best_row['label']}; difference {b - c:.2g}, combined std over cycles "
            f"{f'{spread:.2g}' if np.isfinite(spread) else 'none: one cycle'}). "
            f"Each law, butterfly x vs the largest circle x: " + "; ".join(parts) + ".")
    if not unit and not any(s.startswith("Unit circle") for s in statements):
        statements.append("Unit circle: no finished circle run of amplitude 1 rad.")
    if not flies:
        statements.append("Butterfly: no finished butterfly run.")
    return {"unit_circle": unit, "butterfly": butterfly, "statements": statements}
