"""Changing the comparison (law, frame) of a finished campaign reruns no DEM run, only the comparison (issue 8,
section 3), with fake runs whose recorded motion is nonlinear RFT's own (tests/campaign_fakes.kinematic_run)."""

import json
from pathlib import Path

import h5py
import pytest

import campaign_fakes
from validation.analysis.compare import read_summary_csv
from validation.campaign import run_campaign, run_dir
from validation.config import load_campaign, parse_overrides

FAST = """
[campaign.prediction]
grid = [-2.5, 2.5, 13]
directions = 8
steps = 120
curve_points = 4
"""


def counting_run(cfg, out_dir, cache=True, progress=None):
    """kinematic_run, logging each call in executions.txt (one line per DEM run actually executed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "executions.txt").open("a") as fh:
        fh.write(f"{cfg.rft.frame}\n")
    return campaign_fakes.kinematic_run(cfg, out_dir, cache, progress)


def executions(d):
    path = Path(d) / "executions.txt"
    return path.read_text().split() if path.exists() else []


def write_campaign(tmp_path, body):
    path = tmp_path / "c.toml"
    path.write_text(f'[campaign]\nname = "rerun"\n{body}\n{FAST}')
    return path


def rows_of(result):
    return {r["label"]: r for r in read_summary_csv(result["csv"])}


def test_a_changed_comparison_law_or_frame_reruns_only_the_comparison(tmp_path):
    path = write_campaign(tmp_path, """
[[campaign.groups]]
name = "circle"
set = { "robot.link_length" = 0.1 }
sweeps = { "gait.amplitude" = [0.6, 1.0] }
""")
    out = tmp_path / "out"
    first = run_campaign(load_campaign(path), out, run_function=counting_run, progress=False)
    assert [r["status"] for r in first["runs"]] == ["finished", "finished"]
    dirs = [run_dir(out, r) for r in load_campaign(path).runs()]
    stamps = [(d / "swim.h5").stat().st_mtime_ns for d in dirs]
    before = rows_of(first)

    # [rft].frame changed: no DEM run again (the fake counts its executions; swim.h5 untouched), and the comparison
    # is in the new frame for DEM and RFT alike
    moved = load_campaign(path, parse_overrides(["rft.frame='average'"]))
    assert [r.digest for r in moved.runs()] == [r.digest for r in load_campaign(path).runs()]
    second = run_campaign(moved, out, run_function=counting_run, progress=False)
    assert [r["status"] for r in second["runs"]] == ["skipped", "skipped"]
    assert [executions(d) for d in dirs] == [["middle"], ["middle"]]
    assert [(d / "swim.h5").stat().st_mtime_ns for d in dirs] == stamps
    after = rows_of(second)
    for label, row in after.items():
        assert row["frame"] == "average" and before[label]["frame"] == "middle"
        # the fake swims RFT's motion exactly: DEM = RFT in whichever frame the comparison uses
        for c in ("x", "y"):
            assert float(row[f"dem_{c}"]) == pytest.approx(float(row[f"rft_{c}"]), abs=3e-4)
        assert abs(float(row["dem_y"]) - float(before[label]["dem_y"])) > 1e-3  # the frame really changed
        assert float(row["dem_theta"]) == pytest.approx(float(before[label]["dem_theta"]), abs=1e-12)

    # [campaign].law changed: the DEM side stays, the prediction follows the new law
    relawed = load_campaign(path, parse_overrides(["campaign.law='viscous'"]))
    third = run_campaign(relawed, out, run_function=counting_run, progress=False)
    assert [r["status"] for r in third["runs"]] == ["skipped", "skipped"]
    assert [executions(d) for d in dirs] == [["middle"], ["middle"]]
    for label, row in rows_of(third).items():
        assert row["law"] == "viscous"
        assert row["dem_x"] == before[label]["dem_x"] and row["rft_x"] != before[label]["rft_x"]
    assert json.loads((out / "campaign.json").read_text())["law"] == "viscous"


def test_runs_differing_only_in_the_frame_share_one_dem_run(tmp_path):
    path = write_campaign(tmp_path, 'sweeps = { "rft.frame" = ["middle", "average"], "robot.link_length" = [0.1] }')
    c = load_campaign(path)
    assert len({r.digest for r in c.runs()}) == 1
    result = run_campaign(c, tmp_path / "out", run_function=counting_run, progress=False)
    assert len(executions(run_dir(tmp_path / "out", c.runs()[0]))) == 1
    rows = read_summary_csv(result["csv"])
    assert [r["frame"] for r in rows] == ["middle", "average"] and rows[0]["dem_y"] != rows[1]["dem_y"]
    with h5py.File(result["comparison"]) as f:
        keys = sorted(f["runs"])
        assert keys == sorted(f"{c.runs()[0].digest}_{i}" for i in (0, 1))
        assert {f["runs"][k].attrs["frame"] for k in keys} == {"middle", "average"}
