"""The campaign manifest ``OUT/campaign.json``: which runs a campaign has, their digests, folders and status.

Its own module so that the runner (which writes it) and the analysis (which reads it) do not import each other.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from dem.io import atomic_write_text

MANIFEST_NAME = "campaign.json"


def build_manifest(campaign, runs, out: Path, source, law, outcomes) -> dict:
    rows = []
    for run in runs:
        o = outcomes.get(run.index, {})
        rows.append({"index": run.index, "group": run.group, "values": run.values, "label": run.label(),
                     "digest": run.digest, "dir": str(Path("runs") / run.digest),
                     "status": o.get("status", "pending"), "error": o.get("error"),
                     "wall_s": o.get("wall_s")})
    config = recorded_config(campaign.campaign_resolved(), out)
    return {"format": "sandswim-campaign", "format_version": 1, "name": campaign.campaign.name,
            "source": None if source is None else str(source), "config": config,
            "law": law, "runs": rows}


def write_manifest(out: Path, manifest: dict):
    atomic_write_text(Path(out) / MANIFEST_NAME, json.dumps(manifest, indent=2))


#: what the comparison and the report read from a manifest: key paths (dots), and the keys of each run entry
REQUIRED_KEYS = ("name", "law", "runs", "config.campaign.prediction.grid", "config.campaign.prediction.directions",
                 "config.campaign.prediction.steps", "config.campaign.prediction.curve_points",
                 "config.campaign.outputs.figures", "config.campaign.outputs.report",
                 "config.campaign.outputs.figure_format")
#: the [campaign.prediction] lists whose files the manifest records relative to the campaign folder (law files
#: and drag summaries beside it move or clone with it)
PREDICTION_FILE_KEYS = ("contrast", "evidence_drags")
RUN_KEYS = ("index", "group", "label", "digest", "dir", "status")
FINISHED = ("finished", "skipped")


def check_manifest(manifest, path) -> dict:
    """The manifest, or a ValueError naming the file and every missing or mis-typed key."""
    if not isinstance(manifest, dict):
        raise ValueError(f"{path}: not a campaign manifest (expected a JSON object)")
    if manifest.get("format", "sandswim-campaign") != "sandswim-campaign":
        raise ValueError(f"{path}: not a campaign manifest (format {manifest.get('format')!r})")
    problems = []
    for key in REQUIRED_KEYS:
        node = manifest
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                problems.append(f"missing {key}")
                break
            node = node[part]
    runs = manifest.get("runs")
    if "runs" in manifest and not isinstance(runs, list):
        problems.append("runs: expected a list")
    elif isinstance(runs, list):
        for i, entry in enumerate(runs):
            if not isinstance(entry, dict):
                problems.append(f"runs[{i}]: expected an object")
                continue
            missing = [k for k in RUN_KEYS if k not in entry]
            if missing:
                problems.append(f"runs[{i}]: missing {', '.join(missing)}")
    if problems:
        raise ValueError(f"{path}: " + "; ".join(problems) + " (rerun `sandswim campaign run CONFIG --out "
                         f"{Path(path).parent}` to rewrite it)")
    return manifest


def read_manifest(out) -> dict:
    """``OUT/campaign.json``, checked (``check_manifest``); a ValueError naming the file otherwise."""
    path = Path(out) / MANIFEST_NAME
    if not Path(out).is_dir():
        raise ValueError(f"{out}: no such campaign folder")
    if not path.exists():
        raise ValueError(f"{out} is not a campaign folder (no {MANIFEST_NAME})")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: unreadable ({err})") from None
    manifest = check_manifest(manifest, path)
    manifest["law"] = resolved_path(manifest["law"], out)
    _map_files(manifest["config"], resolved_path, out)
    return manifest


def recorded_config(config: dict, out) -> dict:
    """A copy of a resolved campaign config with the files it names (a law file as campaign.law, contrast laws,
    evidence drags) as ``recorded_path`` records them: what the manifest stores and the report prints, free of this
    checkout's absolute paths."""
    return _map_files(json.loads(json.dumps(config)), recorded_path, out)


def _map_files(config: dict, convert, out) -> dict:
    """``config`` with campaign.law and each file of its PREDICTION_FILE_KEYS lists replaced by
    ``convert(file, out)``, in place."""
    campaign = config["campaign"]
    if "law" in campaign:
        campaign["law"] = convert(campaign["law"], out)
    prediction = campaign["prediction"]
    for key in PREDICTION_FILE_KEYS:
        if key in prediction:
            prediction[key] = [convert(p, out) for p in prediction[key]]
    return config


def recorded_path(path: str, out) -> str:
    """A JSON file the campaign reads (a law, or a drag summary of the prediction's evidence) as the manifest
    records it: relative to the campaign folder (the calibration's calibration/<digest>/drag_law.json inside it,
    or e.g. ../drag_paper_link/drag_law_v2.json beside it), so that the folder and its files moved or cloned
    together (a repository checkout) still find each other; anything else (a preset's name) as it is."""
    if not (isinstance(path, str) and path.endswith(".json") and Path(path).is_file()):
        return path
    return os.path.relpath(Path(path).resolve(), Path(out).resolve())


def resolved_path(law, out):
    """A manifest's recorded law or drag summary (``recorded_path``) as a path to read: relative files against the
    folder."""
    if isinstance(law, str) and law.endswith(".json") and not Path(law).is_absolute():
        return str((Path(out) / law).resolve())
    return law


def run_file_problem(directory: Path, digest: str) -> str | None:
    """What is wrong with a finished run's results (summary.json of its digest, swim.h5 with its record), or None."""
    import h5py

    summary = Path(directory) / "summary.json"
    swim = Path(directory) / "swim.h5"
    if not summary.exists():
        return f"{summary} is missing"
    try:
        data = json.loads(summary.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        return f"{summary} is unreadable ({err})"
    if not isinstance(data, dict) or data.get("config_digest") != digest:
        return f"{summary} is not the summary of run {digest}"
    if not swim.exists():
        return f"{swim} is missing"
    try:
        with h5py.File(swim, "r") as f:
            if "record" not in f:
                return f"{swim} has no /record"
    except OSError as err:
        return f"{swim} is unreadable ({err})"
    return None


def check_run_files(out, manifest) -> list[int]:
    """The indices of the runs with valid results; a ValueError naming every file of a run the manifest calls
    finished that is missing or unreadable, or saying that no run has results."""
    out = Path(out)
    problems, ok = [], []
    for entry in manifest["runs"]:
        d = out / entry["dir"]
        recorded = entry["status"] in FINISHED
        if not recorded and not (d / "summary.json").exists():
            continue
        why = run_file_problem(d, entry["digest"])
        if why is None:
            ok.append(entry["index"])
        elif recorded:
            problems.append(f"run {entry['index']} ({entry['label']}): {why}")
    if problems:
        raise ValueError(f"{out / MANIFEST_NAME} lists finished runs whose results are not there: "
                         + "; ".join(problems) + " (rerun `sandswim campaign run` on its config to redo them)")
    if not ok:
        statuses = sorted({str(e["status"]) for e in manifest["runs"]}) or ["no runs"]
        raise ValueError(f"{out}: no run has results to report (run statuses: {', '.join(statuses)})")
    return ok
