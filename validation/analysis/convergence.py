"""Convergence study of a campaign (issue 11 item 1): each factor's signed effect beside the noise floor.

Which runs: groups named ``<study>.base`` (exactly one run: the reference), ``<study>.seeds`` (the base in other
bed seeds: the noise floor) and ``<study>.<factor>`` or ``<study>.<factor>.<level>`` (one factor varied; several
levels of one factor share its name, e.g. ``circle.frequency.half`` and ``circle.frequency.quarter``). A campaign
without a ``*.base`` group has no convergence study. What a factor run varies is read from the configs (each run's
resolved config against the base's, leaving out the keys in ``NOT_A_FACTOR``: the record, the cycle count, the
comparison), not from the name.

The measured value: the study's component of the displacement per cycle in the middle-link frame (each run's
summary.json ``per_cycle``: x in BL, theta in rad), for a study whose base gait is the figure-eight its theta
(it turns in place; its translation is second order), for every other gait its x. Runs may have different cycle
counts (the base runs more, to show the start-up transient): every comparison uses a common window, the cycles
``skip`` ... ``skip + n - 1`` of both runs, with ``skip`` = ``[campaign.convergence].skip_cycles`` (the start-up
cycles) and n the smaller of the two runs' remaining cycles. With B the base's mean over that window and F the
factor run's:

- effect = (F - B) / |B| (signed, relative);
- noise floor = the larger of (a) the seed noise: the standard deviation (ddof = 1) over the base and its seed
  runs of each one's n_ref-cycle mean, and (b) the cycle noise: the standard error of an n_ref-cycle mean from the
  cycle-to-cycle spread, s / sqrt(n_ref), with s the pooled standard deviation of the cycles after skip over the
  base and its seed runs (replicates of one configuration: s^2 = sum (n_i - 1) s_i^2 / sum (n_i - 1) over the runs
  with at least two such cycles, so a base of one clear cycle still gets a cycle noise from 3-cycle seed runs);
  both relative to |B| of the base's first n_ref cycles after skip, with n_ref the seed runs' window (else the
  factor runs' smallest window).
  (A difference of two independent means has sqrt(2) times this spread: "below the noise" is the stricter test.)
- verdict: "converged" when |effect| < tolerance (default 5 %) or |effect| < noise floor, else "not converged";
- the start-up window: a factor run with no cycle after the start-up ones (``gait.cycles`` = ``skip``: a run too
  long for a session at more cycles, configs/validation_study.toml's footprint run) is compared over the start-up
  cycles 0 ... skip - 1 instead, F and B their means there, beside its own noise floor: the seed noise of the
  start-up window (std, ddof 1, over the base and its seed runs of each one's start-up mean, over |B|); no cycle
  noise (one window a run). Its row has ``window`` = "start-up" and the verdict says so: a weaker test, since the
  start-up cycles spread more between seeds and a factor's effect on them may differ from its effect later
  (every run with both windows also gets ``startup_effect``, its effect over the start-up window, to show how
  far the two agree). Combinations and ladders use the later window only;
- interaction: a run whose varied keys are exactly the union of two or three single-factor runs' (same values) is
  a combination; its interaction = its effect - the sum of theirs. Combinations stay out of the budget. A run
  that contains one other run's keys and adds its own (its other part not run) gets ``beyond``: its effect minus
  that run's, the effect of the keys it adds (a factor split in two: restitution in the swim alone, the bed
  settled as the base's);
- ladder: a factor run at several levels of one numeric key (frequency 2 -> 1 -> 0.5 Hz) also compares each
  level with the level before it, nearer the base, over their common window (``ladder_steps``: effect and
  verdict as above): the last step says whether the factor has converged at the level before it;
- error budget: per factor the largest |effect| of its levels, summed (a bound: errors adding up), and their
  root-sum-square beside it (independent errors).

Outputs (``write_convergence``), in ``OUT/comparison/``: ``convergence.csv`` (one row per study run),
``convergence.json`` (per study: component, window, base cycles and start-up, noise, factors, budget) and
``figures/convergence_<study>.png`` (horizontal bars of each factor's signed effect, noise band shaded, the
tolerance dashed). ``validation.analysis.report`` adds its "Convergence" section.

Cost model (``run_cost``, ``campaign_cost``; REFERENCE.md section 6): particle-steps = N x (resettle + ramp +
cycles x steps per cycle), with N and the time step exactly as ``sandswim swim`` builds them, plus settling each
distinct bed once (``SETTLE_TIME`` simulated seconds, assumed); hours at ``THROUGHPUT`` particle-steps per
CPU-second per core (a run's progress line gives particle-steps per second in all: on 2 threads pass half of it),
times ``HISTORY_LAW_COST`` for a run with the Mindlin law. ``python -m validation.analysis.convergence cost CONFIG``
prints the table of a campaign;
``python -m validation.analysis.convergence analyse OUT`` writes the outputs above;
``python -m validation.analysis.convergence startup RUN_DIR`` applies the start-up and cycle-count rule
(``startup_decision``) to a finished base run; ``python -m validation.analysis.convergence cycles RUN_DIR``
prints a run's whole cycles so far, finished or not (``validation.runs.swim.cycles_so_far``).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from dem.io import atomic_path
from dem.model import HISTORY_LAWS

from ..config import ConvergenceConfig, manifest_convergence
from ..runs.swim import cycles_clear_of_walls, cycles_so_far
from .compare import main_component, relative_difference  # main_component: theta for the figure-eight, else x

#: resolved-config keys (or key prefixes ending in ".") that are not factors: the record, cycles, the comparison
NOT_A_FACTOR = ("gait.cycles", "run.output_every", "run.threads", "run.checkpoint_every", "run.snapshot_frames",
                "run.arch", "rft.", "drag.")
COMPONENTS = ("x", "y", "theta")
SMALL = 1e-9
#: particle-steps per CPU-second per core (benchmarks/dem_throughput.py, 2026-12-12: 3.25e6 on 1 thread at
#: 100k spheres, 3.3e6 at 20k); the engine of issue 9 will change it: pass --throughput
THROUGHPUT = 3.3e6
#: cost of a step under a history law (dem.model.HISTORY_LAWS: Mindlin) relative to the Coulomb law without
#: history, for the particle-particle contacts' law (most of a step's work): a history law reads and writes a
#: per-contact spring at every step, remaps them at every neighbour-list build and rebuilds the list more often.
#: Measured on one 2-core VM, each run alone on 2 threads (results/validation/study/PROVENANCE.md, sessions 33-34):
#: the study's Mindlin bed settled in 15 500 steps in 19.0 min against 17 000 steps in 13.9 min for a Coulomb seed
#: bed (299k and 304k spheres: 1.5x a particle-step); the Mindlin swim made 2.0-3.1e6 particle-steps/s against
#: 5.3-6.2e6 for the Coulomb swims (2.2-2.6x); weighted by the base's settling (15 %) and swim (85 %): 2.2.
HISTORY_LAW_COST = 2.2
#: simulated seconds to settle a bed from the loose fill (measured: 0.425 s for the 100k-sphere benchmark bed,
#: 10.5 cm deep at E = 5e7 Pa; 0.449 s, 16000 steps, for a 14 cm deep 8 x 8 cm column of 4753 spheres at E = 5e6 Pa,
#: the study's depth and stiffness; assumed 0.5 s for any bed here)
SETTLE_TIME = 0.5
CSV_COLUMNS = ("study", "component", "role", "group", "factor", "level", "index", "label", "digest", "status",
               "varies", "window", "cycles_used", "value", "base_value", "effect", "noise_floor", "verdict",
               "startup_effect", "combines",
               "interaction", "from_level", "from_level_effect", "from_level_verdict", "inertial_number",
               "mean_overlap_over_diameter", "max_overlap_over_diameter", "mean_constraint_force_z", "height_change")


def parse_group(name: str):
    """(study, role, factor, level) of a group name, role in base, seeds, factor; None when not a study group."""
    parts = str(name).split(".", 2)
    if len(parts) < 2 or not parts[0] or not parts[1]:
        return None
    study, rest = parts[0], parts[1:]
    if rest == ["base"]:
        return study, "base", "", ""
    if rest == ["seeds"]:
        return study, "seeds", "", ""
    return study, "factor", rest[0], rest[1] if len(rest) > 1 else ""


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(_flat(v, path))
        else:
            out[path] = v
    return out


def varied_keys(cfg: dict, base: dict) -> dict:
    """Key path -> (base value, value) of the physics keys in which ``cfg`` differs from ``base``."""
    a, b = _flat(base), _flat(cfg)
    out = {}
    for k in sorted(set(a) | set(b)):
        if any(k == n or (n.endswith(".") and k.startswith(n)) for n in NOT_A_FACTOR):
            continue
        if a.get(k) != b.get(k):
            out[k] = (a.get(k), b.get(k))
    return out


def _value_text(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _describe(varies: dict) -> str:
    return "; ".join(f"{k}: {_value_text(v0)} -> {_value_text(v1)}" for k, (v0, v1) in varies.items())


def window_mean(per_cycle: np.ndarray, component: int, skip: int, n: int) -> float:
    return float(np.mean(per_cycle[skip:skip + n, component]))


def startup_decision(values, tolerance: float = 0.05) -> dict:
    """The cycle count rule of configs/validation_study.toml, from the base's per-cycle values of its component.

    Start-up: skip the first cycle when it differs from the mean m of the later ones by more than ``tolerance``
    |m| or by more than 2 of their standard deviations (ddof 1). Cycles: n after the skip so that the standard
    error of an n-cycle mean, s / sqrt(n) with s = std(cycles after the skip, ddof 1) / |their mean|, is at most
    tolerance / 2; at least 2. Returns {first_vs_rest, skip_cycles, relative_spread, cycles_after_skip, cycles}."""
    x = np.asarray(values, float)
    if x.size < 3:
        raise ValueError(f"the start-up test needs at least 3 cycles of the base (got {x.size})")
    rest = x[1:]
    m, sd = float(rest.mean()), float(rest.std(ddof=1))
    dev = x[0] - m
    skip = int(abs(dev) > tolerance * abs(m) or abs(dev) > max(2 * sd, 1e-9 * abs(m)))  # (identical cycles: 0)
    kept = x[skip:]
    spread = float(kept.std(ddof=1) / abs(kept.mean())) if abs(kept.mean()) > SMALL else float("inf")
    n = max(2, int(math.ceil((spread / (tolerance / 2)) ** 2 - 1e-12)))
    return {"first_vs_rest": _rel(x[0], m), "skip_cycles": skip,
            "relative_spread": spread, "cycles_after_skip": n, "cycles": skip + n}


def _run_data(out: Path, entry: dict, configs: dict, wall_clearance: float = 0.0) -> dict | None:
    """A finished run's per-cycle values, summary and resolved config; None when it has no valid results.
    Only the cycles before the first one closer than ``wall_clearance`` particle diameters to a side wall are
    kept (``validation.runs.swim.cycles_clear_of_walls``); ``wall_cut``: (cycles clear, cycles run) when some were
    cut, else None."""
    d = out / entry["dir"]
    try:
        summary = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("config_digest") != entry["digest"]:
        return None
    per_cycle = summary.get("per_cycle")
    if per_cycle is None and summary.get("displacement_per_cycle") is not None:
        per_cycle = [summary["displacement_per_cycle"]]  # a summary without cycles: its mean as one cycle
    if per_cycle is None:
        return None
    cfg = configs.get(entry["index"])
    if cfg is None and (d / "config.json").exists():
        cfg = json.loads((d / "config.json").read_text())
    if cfg is None:
        return None
    per_cycle = np.asarray(per_cycle, float).reshape(-1, 3)
    clear = cycles_clear_of_walls(summary, wall_clearance)
    wall_cut = (clear, per_cycle.shape[0]) if clear is not None and clear < per_cycle.shape[0] else None
    return {"per_cycle": per_cycle[:clear], "summary": summary, "config": cfg, "wall_cut": wall_cut,
            "wall_known": clear is not None}


def find_studies(manifest: dict) -> dict:
    """study -> {base: entry, seeds: [entries], factors: [entries]} for every study with one base run."""
    studies: dict = {}
    for entry in manifest["runs"]:
        parsed = parse_group(entry.get("group", ""))
        if parsed is None:
            continue
        study, role, _, _ = parsed
        s = studies.setdefault(study, {"base": [], "seeds": [], "factors": []})
        s["base" if role == "base" else "seeds" if role == "seeds" else "factors"].append(entry)
    out = {}
    for study, s in studies.items():
        if len(s["base"]) == 1:
            out[study] = {"base": s["base"][0], "seeds": s["seeds"], "factors": s["factors"]}
    return out


def _rel(value: float, ref: float) -> float:
    return relative_difference(value, ref, SMALL)


def _verdict(effect: float, noise: float, tolerance: float) -> str:
    if not np.isfinite(effect):
        return "no data"
    e = abs(effect)  # (no "|" in the text: it goes into markdown tables)
    if e < tolerance:
        return f"converged (size {100 * e:.2g} % < {100 * tolerance:.3g} %)"
    if np.isfinite(noise) and e < noise:
        return f"converged (size {100 * e:.2g} % below the noise {100 * noise:.2g} %)"
    noise_text = f" and > the noise {100 * noise:.2g} %" if np.isfinite(noise) else " (no noise estimate)"
    return f"NOT converged (size {100 * e:.2g} % > {100 * tolerance:.3g} %{noise_text})"


def _extras(summary: dict) -> dict:
    v = summary.get("vertical") or {}
    height = (v["height_end"] - v["height_start"]) if "height_end" in v and "height_start" in v else ""
    return {"inertial_number": summary.get("inertial_number", ""),
            "mean_overlap_over_diameter": summary.get("mean_overlap_over_diameter", ""),
            "max_overlap_over_diameter": summary.get("max_overlap_over_diameter", ""),
            "mean_constraint_force_z": v.get("mean_constraint_force_z", ""), "height_change": height}


def analyse_study(name: str, study: dict, runs: dict, skip: int, tolerance: float) -> dict:
    """One study's numbers (module docstring). runs: run index -> ``_run_data`` (or None: no results yet)."""
    base_entry = study["base"]
    base = runs.get(base_entry["index"])
    result = {"study": name, "skip_cycles": skip, "tolerance": tolerance, "base": None, "seeds": None,
              "noise": None, "factors": [], "budget": None, "component": None}
    if base is None:
        result["note"] = f"the base run {base_entry['index']} ({base_entry['label']}) has no results yet"
        result["factors"] = [{"index": e["index"], "group": e["group"], "label": e["label"],
                              "digest": e["digest"], "status": "no results"} for e in study["factors"]]
        return result
    comp_name = main_component(base["config"]["gait"]["name"])
    comp = COMPONENTS.index(comp_name)
    result["component"] = comp_name
    bpc = base["per_cycle"]
    n_base = bpc.shape[0] - skip
    result["wall_cut"] = {e["label"]: list(r["wall_cut"]) for e in [base_entry, *study["seeds"], *study["factors"]]
                          if (r := runs.get(e["index"])) is not None and r["wall_cut"] is not None}
    result["wall_unknown"] = [e["label"] for e in [base_entry, *study["seeds"], *study["factors"]]
                              if (r := runs.get(e["index"])) is not None and not r["wall_known"]]
    if n_base < 1 and base["wall_cut"] is not None:
        result["note"] = (f"the base run {base_entry['index']} ({base_entry['label']}) comes within the wall "
                          f"clearance in cycle {base['wall_cut'][0] + 1} of {base['wall_cut'][1]}: no clear cycle "
                          f"after the {skip} start-up cycles")
        result["component"] = None
        return result
    if n_base < 1:
        raise ValueError(f"convergence study {name!r}: the base run has {bpc.shape[0]} cycles and "
                         f"campaign.convergence.skip_cycles is {skip}: no cycle is left")
    later = bpc[skip:, comp]
    first = bpc[0, comp]
    rest = bpc[1:, comp]
    result["base"] = {"index": base_entry["index"], "label": base_entry["label"], "digest": base_entry["digest"],
                      "per_cycle": bpc[:, comp].tolist(), "mean": float(later.mean()),
                      "std": float(later.std(ddof=1)) if later.size > 1 else float("nan"),
                      "cycles": int(bpc.shape[0]),
                      # the start-up test: the first cycle against the mean of the later ones
                      "first_cycle_vs_rest": _rel(first, float(rest.mean())) if rest.size else float("nan"),
                      "startup": startup_decision(bpc[:, comp], tolerance) if bpc.shape[0] >= 3 else None,
                      **_extras(base["summary"])}

    seeds = [(e, runs.get(e["index"])) for e in study["seeds"]]
    seeds_ok = [(e, r) for e, r in seeds if r is not None and r["per_cycle"].shape[0] > skip]
    factor_data = [(e, runs.get(e["index"])) for e in study["factors"]]
    factor_windows = [r["per_cycle"].shape[0] - skip for _, r in factor_data if r is not None]
    if seeds_ok:
        n_ref = min([n_base] + [r["per_cycle"].shape[0] - skip for _, r in seeds_ok])
    elif factor_windows:
        n_ref = max(1, min([n_base] + factor_windows))
    else:
        n_ref = n_base
    b_ref = window_mean(bpc, comp, skip, n_ref)
    seed_values = [b_ref] + [window_mean(r["per_cycle"], comp, skip, n_ref) for _, r in seeds_ok]
    seed_rel = (float(np.std(seed_values, ddof=1)) / abs(b_ref)
                if len(seed_values) > 1 and abs(b_ref) > SMALL else float("nan"))
    # the base and its seed runs are replicates of one configuration: pool their cycle-to-cycle variances
    replicates = [(base_entry["index"], later)] + [(e["index"], r["per_cycle"][skip:, comp]) for e, r in seeds_ok]
    pooled = [(i, v) for i, v in replicates if v.size > 1]
    dof = sum(v.size - 1 for _, v in pooled)
    cycle_std = (math.sqrt(sum((v.size - 1) * float(v.var(ddof=1)) for _, v in pooled) / dof)
                 if dof else float("nan"))
    cycle_rel = cycle_std / math.sqrt(n_ref) / abs(b_ref) if dof and abs(b_ref) > SMALL else float("nan")
    finite = [v for v in (seed_rel, cycle_rel) if np.isfinite(v)]
    noise = max(finite) if finite else float("nan")
    result["seeds"] = {"indices": [base_entry["index"]] + [e["index"] for e, _ in seeds_ok],
                       "seeds": [base["config"]["bed"]["seed"]] + [r["config"]["bed"]["seed"] for _, r in seeds_ok],
                       "values": seed_values, "missing": [e["index"] for e, r in seeds if r is None]}
    result["noise"] = {"window_cycles": n_ref, "base_value": b_ref, "seed_std_relative": seed_rel,
                       "cycle_std_error_relative": cycle_rel, "cycle_runs": [i for i, _ in pooled],
                       "cycle_dof": dof, "floor": noise,
                       "from": ("seeds" if np.isfinite(seed_rel) and seed_rel >= (cycle_rel if np.isfinite(cycle_rel)
                                                                                  else -1) else
                                "cycles" if np.isfinite(cycle_rel) else "none"),
                       "estimator": "max(std over seeds (ddof 1) of n-cycle means, the pooled cycle-to-cycle "
                                    "std of the base and its seed runs / sqrt(n)) / |base mean over the same n "
                                    "cycles|"}
    # the start-up window's own noise: the spread of the base's and its seeds' start-up means (module docstring)
    b_startup = window_mean(bpc, comp, 0, skip) if skip >= 1 else float("nan")
    startup_values = [b_startup] + [window_mean(r["per_cycle"], comp, 0, skip) for _, r in seeds_ok] if skip else []
    startup_noise = (float(np.std(startup_values, ddof=1)) / abs(b_startup)
                     if len(startup_values) > 1 and abs(b_startup) > SMALL else float("nan"))
    result["noise"]["startup"] = {"window_cycles": skip, "base_value": b_startup, "values": startup_values,
                                  "std_relative": startup_noise,
                                  "estimator": "std over the base and its seed runs (ddof 1) of each one's mean "
                                               "over the start-up cycles / |the base's|"}
    for e, r in seeds:
        row = {"role": "seeds", "index": e["index"], "group": e["group"], "label": e["label"],
               "digest": e["digest"], "status": "no results" if r is None else "finished"}
        if r is not None:
            row.update({"value": window_mean(r["per_cycle"], comp, skip, n_ref), "window": "after start-up",
                        "cycles_used": n_ref,
                        "varies": _describe(varied_keys(r["config"], base["config"])), **_extras(r["summary"])})
        result.setdefault("seed_rows", []).append(row)

    rows = []
    for e, r in factor_data:
        _, _, factor, level = parse_group(e["group"])
        row = {"role": "factor", "index": e["index"], "group": e["group"], "label": e["label"],
               "digest": e["digest"], "factor": factor, "level": level, "status": "no results", "window": "",
               "effect": float("nan"), "verdict": "no data"}
        if r is not None:
            pc = r["per_cycle"]
            n = min(n_base, pc.shape[0] - skip)
            startup_only = n < 1 and r["wall_cut"] is None and skip >= 1 and pc.shape[0] == skip
            if n < 1 and r["wall_cut"] is not None:
                row.update({"status": "wall-limited", "verdict": f"no data (within the wall clearance from "
                                                                 f"cycle {r['wall_cut'][0] + 1})"})
            if n >= 1 or startup_only:
                varies = varied_keys(r["config"], base["config"])
                start, n, floor = (0, skip, startup_noise) if startup_only else (skip, n, noise)
                value = window_mean(pc, comp, start, n)
                bval = window_mean(bpc, comp, start, n)
                effect = _rel(value, bval)
                verdict = _verdict(effect, floor, tolerance) + (" (start-up window only)" if startup_only else "")
                row.update({"status": "finished", "window": "start-up" if startup_only else "after start-up",
                            "cycles_used": n, "value": value, "base_value": bval, "effect": effect,
                            "noise_floor": floor, "varies": _describe(varies), "_varies": varies,
                            "verdict": verdict, **_extras(r["summary"])})
                if not startup_only and skip >= 1:
                    row["startup_effect"] = _rel(window_mean(pc, comp, 0, skip), b_startup)
        rows.append(row)

    # combinations: varied keys = the union of 2 or 3 single-factor runs' (disjoint, same values)
    singles = [r for r in rows if r["status"] == "finished" and r["window"] != "start-up"]
    for row in singles:
        mine = row["_varies"]
        found = None
        for size in (2, 3):
            for combo in itertools.combinations([s for s in singles if s is not row], size):
                keys = [set(s["_varies"]) for s in combo]
                if sum(len(k) for k in keys) != len(mine) or set().union(*keys) != set(mine):
                    continue
                if all(s["_varies"][k] == mine[k] for s in combo for k in s["_varies"]):
                    found = combo
                    break
            if found:
                break
        if found:
            row["combines"] = [s["group"] for s in found]
            row["interaction"] = row["effect"] - sum(s["effect"] for s in found)
        else:  # a part missing: still a combination when it contains another run's factor (no interaction yet)
            inside = [s for s in singles if s is not row and s["_varies"]
                      and set(s["_varies"]) < set(mine) and all(mine[k] == v for k, v in s["_varies"].items())]
            if inside:
                row["combines"] = [s["group"] for s in inside]
                row["interaction"] = float("nan")
                if len(inside) == 1 and inside[0]["cycles_used"] == row["cycles_used"]:
                    # what the keys it adds do, on top of that run's: a factor split in two (the restitution of
                    # the swim alone, the bed settled as the base's: circle.restitution_motion.e0.9)
                    s = inside[0]
                    extra = {k: v for k, v in mine.items() if k not in s["_varies"]}
                    row["beyond"] = {"group": s["group"], "group_effect": s["effect"], "varies": _describe(extra),
                                     "effect": row["effect"] - s["effect"]}
    ladder_steps(rows, {e["index"]: r for e, r in factor_data if r is not None}, comp, skip, n_base, noise,
                 tolerance)
    combined_factors = {r["factor"] for r in rows if r.get("combines")}
    per_factor: dict = {}
    for row in rows:
        if row["status"] != "finished" or row["factor"] in combined_factors or not np.isfinite(row["effect"]):
            continue
        per_factor[row["factor"]] = max(per_factor.get(row["factor"], 0.0), abs(row["effect"]))
    values = list(per_factor.values())
    result["budget"] = {"per_factor": per_factor, "sum": float(sum(values)),
                        "rss": float(math.sqrt(sum(v * v for v in values))),
                        "left_out": sorted(combined_factors),
                        "note": "per factor the largest |effect| of its levels (a start-up window's where that is "
                                "all a run has); combinations left out"}
    for row in rows:
        row.pop("_varies", None)
    result["factors"] = rows
    return result


def ladder_steps(rows: list, data: dict, comp: int, skip: int, n_base: int, noise: float, tolerance: float):
    """A factor run at several levels of one numeric key on the same side of the base (frequency 2 -> 1 -> 0.5
    Hz): each level against the level before it, nearer the base (by |log(value / base value)|), over their
    common window, as ``row["from_level"]`` = {group, value, cycles_used, effect, verdict}. The last step's
    verdict says whether the factor has converged at the level before it, whatever the step from the base was
    (in place). Levels on opposite sides of the base (x 2 and x 1/2) are each compared with the base only."""
    by_factor: dict = {}
    for row in rows:
        varies = row.get("_varies") or {}
        if row["status"] == "finished" and row["window"] != "start-up" and len(varies) == 1:
            (key, (v0, v1)), = varies.items()
            if isinstance(v0, (int, float)) and isinstance(v1, (int, float)) and v0 > 0 and v1 > 0:
                side = v1 > v0
                by_factor.setdefault((row["factor"], key, side), []).append((abs(math.log(v1 / v0)), row))
    for levels in by_factor.values():
        levels.sort(key=lambda t: t[0])
        for (_, prev), (_, row) in zip(levels, levels[1:]):
            pc_prev, pc_row = data[prev["index"]]["per_cycle"], data[row["index"]]["per_cycle"]
            n = min(n_base, pc_prev.shape[0] - skip, pc_row.shape[0] - skip)
            if n < 1:
                continue
            effect = _rel(window_mean(pc_row, comp, skip, n), window_mean(pc_prev, comp, skip, n))
            row["from_level"] = {"group": prev["group"], "value": window_mean(pc_prev, comp, skip, n),
                                 "cycles_used": n, "effect": effect, "verdict": _verdict(effect, noise, tolerance)}


def analyse(out_dir) -> dict | None:
    """The convergence studies of the campaign folder ``out_dir`` (module docstring); None when it has none."""
    from ..campaign.manifest import read_manifest
    from .compare import campaign_run_configs

    out = Path(out_dir)
    manifest = read_manifest(out)
    studies = find_studies(manifest)
    if not studies:
        return None
    conv = manifest_convergence(manifest)
    skip, tolerance, wall = conv.skip_cycles, conv.tolerance, conv.wall_clearance
    configs = campaign_run_configs(manifest)
    runs = {e["index"]: _run_data(out, e, configs, wall) for e in manifest["runs"]}
    return {"campaign": manifest["name"], "skip_cycles": skip, "tolerance": tolerance, "wall_clearance": wall,
            "studies": {name: analyse_study(name, s, runs, skip, tolerance) for name, s in studies.items()}}


def _csv_rows(result: dict) -> list[dict]:
    rows = []
    for name, st in result["studies"].items():
        base = st.get("base")
        common = {"study": name, "component": st.get("component") or ""}
        if base:
            rows.append({**common, "role": "base", "group": f"{name}.base", "index": base["index"],
                         "label": base["label"], "digest": base["digest"], "status": "finished",
                         "window": "after start-up", "cycles_used": base["cycles"] - st["skip_cycles"],
                         "value": base["mean"],
                         **{k: base.get(k, "") for k in CSV_COLUMNS[-5:]}})
        for row in st.get("seed_rows", []):
            rows.append({**common, **row})
        noise = (st.get("noise") or {}).get("floor", "")
        for row in st["factors"]:
            step = row.get("from_level") or {}
            rows.append({**common, "noise_floor": noise, **{k: v for k, v in row.items() if k != "from_level"},
                         "combines": " + ".join(row.get("combines", [])), "from_level": step.get("group", ""),
                         "from_level_effect": step.get("effect", ""), "from_level_verdict": step.get("verdict", "")})
    return rows


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return v


def _json_clean(x):
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def convergence_figure(study: dict, path: Path) -> Path | None:
    """Horizontal bars of each factor run's signed effect (%), the noise band shaded, +-tolerance dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in study["factors"] if r.get("status") == "finished" and np.isfinite(r["effect"])]
    if not rows:
        return None
    labels = [r["group"].split(".", 1)[1] + (" (start-up window)" if r.get("window") == "start-up" else "")
              for r in rows]
    effects = np.array([100 * r["effect"] for r in rows])
    noise = 100 * (study.get("noise") or {}).get("floor", float("nan"))
    tol = 100 * study["tolerance"]
    fig, ax = plt.subplots(figsize=(7, 0.45 * len(rows) + 1.6))
    y = np.arange(len(rows))[::-1]
    colours = ["tab:green" if r["verdict"].startswith("converged") else "tab:red" for r in rows]
    ax.barh(y, effects, color=colours, height=0.6,
            hatch=["//" if r.get("window") == "start-up" else "" for r in rows])
    startup_noise = 100 * ((study.get("noise") or {}).get("startup") or {}).get("std_relative", float("nan"))
    startup_y = [yi for yi, r in zip(y, rows) if r.get("window") == "start-up"]
    if startup_y and np.isfinite(startup_noise):  # a start-up-only run's own noise floor, as a bracket
        ax.errorbar(np.zeros(len(startup_y)), startup_y, xerr=startup_noise, fmt="none", ecolor="0.3", capsize=4,
                    label=f"start-up window's noise +-{startup_noise:.2g} %")
    if np.isfinite(noise):
        ax.axvspan(-noise, noise, color="0.85", zorder=0, label=f"noise floor +-{noise:.2g} %")
    ax.axvline(-tol, color="k", ls="--", lw=0.8)
    ax.axvline(tol, color="k", ls="--", lw=0.8, label=f"tolerance +-{tol:.3g} %")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(y, labels)
    comp = study.get("component") or "x"
    bud = study.get("budget") or {}
    budget = (f"; budget {100 * bud['sum']:.2g} % (RSS {100 * bud['rss']:.2g} %)" if bud.get("per_factor") else "")
    ax.set(xlabel=f"signed effect on {comp} per cycle, factor / base - 1 (%)",
           title=f"Convergence study '{study['study']}' (green: converged){budget}")
    ax.legend(loc="best", fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def write_convergence(out_dir, figure_format: str = "png", figures: bool = True) -> dict | None:
    """convergence.csv, convergence.json and (``figures``) the figures of ``out_dir``'s studies; None when it has
    no study."""
    from dem.io import atomic_write_text

    out = Path(out_dir)
    result = analyse(out)
    if result is None:
        return None
    cdir = out / "comparison"
    cdir.mkdir(parents=True, exist_ok=True)
    csv_path = cdir / "convergence.csv"
    with atomic_path(csv_path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for row in _csv_rows(result):
            w.writerow({k: _fmt(row.get(k, "")) for k in CSV_COLUMNS})
    drawn = {}
    for name, st in result["studies"].items() if figures else ():
        fig = convergence_figure(st, cdir / "figures" / f"convergence_{name}.{figure_format}")
        if fig is not None:
            drawn[name] = str(fig)
    result["figures"] = drawn
    json_path = cdir / "convergence.json"
    atomic_write_text(json_path, json.dumps(_json_clean(result), indent=2))
    return {"csv": str(csv_path), "json": str(json_path), "figures": drawn, "result": result}


def _pct(v) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{100 * v:+.2f} %"


def _size(v) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{100 * v:.2f} %"


def _vertical_line(st: dict) -> str:
    """The vertical, every run (issue 11 item 1): the held robot's constraint force m g - F_z, and the height change
    of the runs whose height is free."""
    rows = [st["base"]] + st.get("seed_rows", []) + [r for r in st["factors"] if r.get("status") == "finished"]
    held = [float(r["mean_constraint_force_z"]) for r in rows if r.get("mean_constraint_force_z") not in ("", None)
            and "robot.vertical" not in str(r.get("varies", ""))]
    free = [(r.get("group", ""), float(r["height_change"])) for r in rows
            if "robot.vertical" in str(r.get("varies", "")) and r.get("height_change") not in ("", None)]
    text = "- Vertical: "
    text += (f"mean constraint force m g - F_z of the held robot from {min(held):.3g} to {max(held):.3g} N over "
             f"{len(held)} runs (base {float(st['base']['mean_constraint_force_z']):.3g} N)"
             if held and st["base"].get("mean_constraint_force_z") not in ("", None) else "no constraint force reported")
    text += "".join(f"; {g}: height change {1000 * h:+.2f} mm" for g, h in free)
    return text + "."


def _wall_line(study: dict, result: dict) -> str:
    margin = f"{result['wall_clearance']:g} particle diameters"
    cut, unknown = study.get("wall_cut") or {}, study.get("wall_unknown") or []
    text = (f"- Walls: cycles from the first one closer than {margin} to a side wall are left out: "
            + "; ".join(f"{label} keeps {a} of {b}" for label, (a, b) in cut.items()) if cut else
            f"- Walls: every link corner stayed at least {margin} from the side walls in every cycle used")
    return text + (f"; wall clearance not recorded (kept whole): {', '.join(unknown)}." if unknown else ".")


def _startup_line(st: dict) -> list[str]:
    """The start-up window's noise and, for the runs with both windows, their effect on it beside their effect
    after it: how far a start-up-only verdict can be trusted (module docstring)."""
    su = (st.get("noise") or {}).get("startup") or {}
    if not su.get("window_cycles") or not np.isfinite(su.get("std_relative", float("nan"))):
        return []
    both = [r for r in st["factors"] if r.get("window") == "after start-up" and "startup_effect" in r]
    only = [r["group"] for r in st["factors"] if r.get("window") == "start-up"]
    k = su["window_cycles"]
    window = "cycle" if k == 1 else f"{k} cycles"
    text = (f"- Start-up window (the first {window}, the comparison of a run with no later "
            f"cycle{': ' + ', '.join(only) if only else ''}): seed noise {_size(su['std_relative'])} over "
            f"{len(su['values'])} runs")
    if both:
        text += ("; the same factor's effect over the start-up window against its effect after it, "
                 + ", ".join(f"{r['group'].split('.', 1)[1]} {_pct(r['startup_effect'])} against {_pct(r['effect'])}"
                             for r in both))
    return [text + "."]


def markdown_section(result: dict, out: Path) -> list[str]:
    """The report's "Convergence" section (lines of markdown)."""
    lines = ["## Convergence", "",
             "Each factor's signed relative effect on the base's displacement per cycle (middle-link frame; x "
             "for circles, theta for the figure-eight), factor / base - 1 (positive: further in the base's direction) over a common window of cycles "
             f"(start-up cycles left out: {result['skip_cycles']}), beside the noise floor (the larger of the "
             "std over bed seeds and the cycle-to-cycle standard error pooled over the base and its seed runs). "
             "Verdict: converged when below "
             f"{100 * result['tolerance']:.3g} % or below the noise. Data: "
             "[comparison/convergence.csv](comparison/convergence.csv), "
             "[comparison/convergence.json](comparison/convergence.json).", ""]
    for name, st in result["studies"].items():
        lines += [f"### Study `{name}`", ""]
        if st.get("base") is None:
            lines += [f"- {st.get('note', 'no base results')}", ""]
            continue
        b, nz = st["base"], st["noise"]
        pc = ", ".join(f"{v:.4g}" for v in b["per_cycle"])
        lines += [f"- Base: run {b['index']} ({b['label']}), {st['component']} per cycle = {pc} "
                  f"(mean {b['mean']:.4g} after {st['skip_cycles']} skipped); start-up: the first cycle differs "
                  f"from the mean of the later ones by {_pct(b['first_cycle_vs_rest'])}"
                  + (f"; the cycle rule (configs/validation_study.toml) says skip_cycles = "
                     f"{b['startup']['skip_cycles']}, cycles = {b['startup']['cycles']} (spread "
                     f"{_size(b['startup']['relative_spread'])} a cycle)." if b.get("startup") else "."),
                  f"- Noise floor ({nz['window_cycles']}-cycle means): seeds {_size(nz['seed_std_relative'])} "
                  f"(bed seeds {st['seeds']['seeds']}), cycles {_size(nz['cycle_std_error_relative'])} "
                  f"(pooled over runs {nz['cycle_runs']}, {nz['cycle_dof']} "
                  f"degree{'' if nz['cycle_dof'] == 1 else 's'} of freedom) -> {_size(nz['floor'])} "
                  f"(from {nz['from']})."]
        lines += _startup_line(st)
        lines += [_wall_line(st, result), ""]
        lines += ["| group | varies | cycles | effect | interaction | verdict |", "|---|---|---|---|---|---|"]
        for r in st["factors"]:
            inter = (f"{_pct(r['interaction'])} (vs {' + '.join(r['combines'])})" if r.get("combines") else "")
            cycles = f"{r.get('cycles_used', '')}{' (start-up)' if r.get('window') == 'start-up' else ''}"
            lines.append(f"| {r['group']} | {r.get('varies', '')} | {cycles} | "
                         f"{_pct(r['effect'])} | {inter} | {r['verdict']} |")
        for r in st["factors"]:
            if r.get("beyond"):
                b = r["beyond"]
                lines.append(f"- {r['group']} ({_pct(r['effect'])}) against {b['group']} "
                             f"({_pct(b['group_effect'])}): what it adds ({b['varies']}) changes "
                             f"{st['component']} by {_pct(b['effect'])} of the base.")
            if r.get("from_level"):
                f = r["from_level"]
                lines.append(f"- Step {f['group']} -> {r['group']} (common window {f['cycles_used']} cycles): "
                             f"{_pct(f['effect'])}: {f['verdict']}, i.e. the factor is "
                             f"{'' if f['verdict'].startswith('conv') else 'NOT '}converged at {f['group']}.")
        lines += ["", _vertical_line(st)]
        bud = st["budget"]
        lines += [f"- Error budget (sum of |effects|, largest level per factor): {100 * bud['sum']:.2f} %; "
                  f"root-sum-square {100 * bud['rss']:.2f} %"
                  + (f"; combinations left out: {', '.join(bud['left_out'])}" if bud["left_out"] else "") + ".",
                  ""]
        fig = (result.get("figures") or {}).get(name)
        if fig:
            lines += [f"![convergence {name}]({os.path.relpath(fig, out)})", ""]
    return lines


def html_section(result: dict, out: Path) -> str:
    """The same section for report.html (the markdown table as an HTML table, figures as images)."""
    import html as _html
    esc = _html.escape
    parts = ["<h2>Convergence</h2>", "<p>Signed relative effect of each factor beside the noise floor; "
             f"converged when below {100 * result['tolerance']:.3g} % or below the noise. "
             "<a href='comparison/convergence.csv'>convergence.csv</a></p>"]
    for name, st in result["studies"].items():
        parts.append(f"<h3>Study {esc(name)}</h3>")
        if st.get("base") is None:
            parts.append(f"<p>{esc(st.get('note', 'no base results'))}</p>")
            continue
        parts.append(f"<p>Noise floor {esc(_size(st['noise']['floor']))}; error budget "
                     f"{100 * st['budget']['sum']:.2f} % (RSS {100 * st['budget']['rss']:.2f} %)</p><table border='1'>"
                     "<tr><th>group</th><th>varies</th><th>effect</th><th>verdict</th></tr>")
        for r in st["factors"]:
            parts.append(f"<tr><td>{esc(r['group'])}</td><td>{esc(str(r.get('varies', '')))}</td>"
                         f"<td>{esc(_pct(r['effect']))}</td><td>{esc(r['verdict'])}</td></tr>")
        parts.append("</table>")
        fig = (result.get("figures") or {}).get(name)
        if fig:
            parts.append(f"<img src='{esc(os.path.relpath(fig, out))}' style='max-width:100%'>")
    return "".join(parts)


# ------------------------------------------------------------------------------------------------ cost model
def run_cost(cfg) -> dict:
    """Particles, time step and steps of one swim (as ``validation.runs.swim`` builds them) and its particle-steps
    (resettle after burial + ramp + cycles)."""
    from ..preflight import bed_particles
    from ..runs.swim import swim_model_and_schedule

    _, schedule = swim_model_and_schedule(cfg)
    n = bed_particles(cfg)
    resettle = int(round(cfg.run.resettle_time / schedule.dt))
    steps = resettle + schedule.total_steps
    return {"n_particles": n, "dt": schedule.dt, "steps_per_cycle": schedule.steps_per_cycle,
            "ramp_steps": schedule.ramp_steps, "resettle_steps": resettle, "cycles": schedule.cycles,
            "steps": steps, "particle_steps": float(n) * steps, "step_cost": step_cost(cfg)}


def step_cost(cfg) -> float:
    """A step's cost relative to the Coulomb law without history (``HISTORY_LAW_COST`` for a history law)."""
    return HISTORY_LAW_COST if cfg.contact.particle_particle.tangential in HISTORY_LAWS else 1.0


def bed_identity(cfg) -> str:
    """What names a settled bed (``dem.bed.bed_key`` without the engine version and arch): spec + settling model."""
    from dem.bed import settling_model_json
    from ..runs.medium import bed_spec, dem_model

    spec = bed_spec(cfg)
    return json.dumps({"spec": [spec.n_particles, spec.radius, spec.polydispersity, spec.seed],
                       "model": json.loads(settling_model_json(dem_model(cfg, settling=True)))}, sort_keys=True)


def campaign_cost(campaign, throughput: float = THROUGHPUT, cores: int = 2) -> dict:
    """Per run: group, label, particles, steps, particle-steps, hours on ``cores`` cores; per distinct bed its
    settling (``SETTLE_TIME``); totals per group and in all."""
    from ..runs.medium import dem_model

    rate = throughput * cores
    rows, beds = [], {}
    for run in campaign.runs():
        c = run_cost(run.config)
        key = bed_identity(run.config)
        settle = 0.0
        if key not in beds:
            r = 0.5 * run.config.particles.diameter * (1 - run.config.bed.polydispersity)
            m = run.config.particles.density * 4 / 3 * math.pi * r ** 3
            dt_bed = dem_model(run.config).resolve_dt(r, m, 0)
            settle = c["n_particles"] * SETTLE_TIME / dt_bed
            beds[key] = settle
        total = c["particle_steps"] + settle
        rows.append({"index": run.index, "group": run.group, "label": run.label(), "digest": run.digest, **c,
                     "settle_particle_steps": settle, "total_particle_steps": total,
                     "hours": total * c["step_cost"] / rate / 3600})
    groups: dict = {}
    for r in rows:
        g = groups.setdefault(r["group"], {"runs": 0, "particle_steps": 0.0, "hours": 0.0})
        g["runs"] += 1
        g["particle_steps"] += r["total_particle_steps"]
        g["hours"] += r["hours"]
    return {"rows": rows, "groups": groups, "beds": len(beds),
            "total_particle_steps": sum(r["total_particle_steps"] for r in rows),
            "hours": sum(r["hours"] for r in rows), "throughput_per_core": throughput, "cores": cores}


def _print_cost(cost: dict, file=sys.stdout):
    print(f"{'idx':>3} {'group':<38} {'N':>8} {'dt [s]':>9} {'steps/cyc':>9} {'cyc':>3} {'p-steps':>9} "
          f"{'+settle':>9} {'cost':>4} {'hours':>6}", file=file)
    for r in cost["rows"]:
        print(f"{r['index']:>3} {r['group'][:38]:<38} {r['n_particles']:>8} {r['dt']:>9.3e} {r['steps_per_cycle']:>9} "
              f"{r['cycles']:>3} {r['particle_steps']:>9.3g} {r['settle_particle_steps']:>9.3g} "
              f"{r['step_cost']:>4.1f} {r['hours']:>6.2f}", file=file)
    print(f"total: {len(cost['rows'])} runs, {cost['beds']} beds to settle, {cost['total_particle_steps']:.3g} "
          f"particle-steps, {cost['hours']:.1f} hours on {cost['cores']} cores at "
          f"{cost['throughput_per_core']:.3g} particle-steps per CPU-second per core", file=file)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m validation.analysis.convergence", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("cost", help="cost table of a campaign config (particle-steps, hours)")
    c.add_argument("config")
    c.add_argument("--throughput", type=float, default=THROUGHPUT, help="particle-steps per CPU-second per core (half the rate in all of a run on 2 threads)")
    c.add_argument("--cores", type=int, default=2)
    c.add_argument("--json", action="store_true")
    c.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override a key of the config (e.g. gait.cycles=3: every run but those whose group sets it)")
    a = sub.add_parser("analyse", help="convergence.csv/json and figures of a campaign folder")
    a.add_argument("out")
    s = sub.add_parser("startup", help="the start-up and cycle-count rule from a finished base run's folder")
    s.add_argument("run_dir")
    s.add_argument("--tolerance", type=float, default=ConvergenceConfig().tolerance)
    s.add_argument("--wall-clearance", type=float, default=ConvergenceConfig().wall_clearance,
                   help="particle diameters: cycles from the first one closer to a side wall are left out")
    w = sub.add_parser("cycles", help="a swim's whole cycles so far (finished: summary.json; unfinished: its "
                       "checkpoint), and the mean after skip_cycles")
    w.add_argument("run_dir")
    w.add_argument("--skip", type=int, default=None, help="start-up cycles left out of the mean (default: "
                   "[campaign.convergence].skip_cycles of the campaign folder the run is in, else 0)")
    args = p.parse_args(argv)
    try:
        if args.command == "cost":
            from ..config import load_campaign, parse_overrides
            cost = campaign_cost(load_campaign(args.config, parse_overrides(args.set)), args.throughput, args.cores)
            if args.json:
                print(json.dumps(cost, indent=2))
            else:
                _print_cost(cost)
        elif args.command == "cycles":
            so_far = cycles_so_far(args.run_dir)
            cfg = json.loads((Path(args.run_dir) / "config.json").read_text())
            comp = main_component(cfg["gait"]["name"])
            skip = args.skip
            if skip is None:  # RUN_DIR is CAMPAIGN/runs/<digest>
                manifest = Path(args.run_dir).resolve().parents[1] / "campaign.json"
                skip = (manifest_convergence(json.loads(manifest.read_text())).skip_cycles if manifest.exists()
                        else ConvergenceConfig().skip_cycles)
            values = [row[COMPONENTS.index(comp)] for row in so_far["per_cycle"]]
            after = values[skip:]
            print(json.dumps({**so_far, "component": comp, comp: values, "skip_cycles": skip,
                              "mean_after_skip": float(np.mean(after)) if after else None}, indent=2))
        elif args.command == "startup":
            summary = json.loads((Path(args.run_dir) / "summary.json").read_text())
            cfg = json.loads((Path(args.run_dir) / "config.json").read_text())
            comp = main_component(cfg["gait"]["name"])
            values = np.asarray(summary["per_cycle"], float)[:, COMPONENTS.index(comp)]
            clear = cycles_clear_of_walls(summary, args.wall_clearance)
            decision = startup_decision(values[:clear], args.tolerance)
            print(json.dumps({"component": comp, "per_cycle": values.tolist(),
                              "cycles_clear_of_walls": len(values) if clear is None else clear,
                              "wall_clearance_recorded": clear is not None, **decision}, indent=2))
        else:
            res = write_convergence(args.out)
            if res is None:
                print(f"{args.out}: no convergence study (no group named <study>.base)", file=sys.stderr)
                return 1
            print(json.dumps({k: res[k] for k in ("csv", "json", "figures")}, indent=2))
    except ValueError as err:
        print(f"convergence: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
