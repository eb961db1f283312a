"""Campaign paths on the real engine, on the tiny bed of tests/tiny_swim.py (1 thread): the dask executor (a
LocalCluster of 1 worker process) gives bitwise the local executor's run, and the "calibrate" campaign drags a
link (two angles, a short travel), compares with the law it measured, and reports."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from tiny_swim import CI_SMALL, TINY
from validation.analysis.compare import CSV_ROUNDING, read_summary_csv
from validation.campaign import run_campaign, run_dir
from validation.config import load_campaign, parse_overrides

# (the tiny bed leaves the links under 2 diameters from its end walls: the comparison's wall cut is off here, these
# tests are of the campaign's paths, not of the physics)
FAST = ["campaign.groups=[]", "campaign.name='tiny'", "campaign.prediction.grid=[-2.5, 2.5, 11]",
        "campaign.prediction.directions=6", "campaign.prediction.steps=60", "campaign.prediction.curve_points=3",
        "campaign.convergence.wall_clearance=0"]


def tiny_campaign(*extra):
    return load_campaign(CI_SMALL, parse_overrides(TINY + FAST + list(extra)))


def test_the_dask_executor_runs_the_real_engine_like_the_local_one(tmp_path):
    pytest.importorskip("distributed")
    c = tiny_campaign()
    assert len(c.runs()) == 1
    on_dask = run_campaign(c, tmp_path / "dask", workers=1, executor="dask", progress=False)
    local = run_campaign(c, tmp_path / "local", workers=1, executor="local", progress=False, compare=False)
    assert on_dask["failed"] == [] and local["failed"] == []
    assert [r["status"] for r in on_dask["runs"]] == ["finished"]
    a, b = (run_dir(tmp_path / x, c.runs()[0]) for x in ("dask", "local"))
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert sa["finished"] and sa["per_cycle"] == sb["per_cycle"]  # bitwise
    with h5py.File(a / "swim.h5") as x, h5py.File(b / "swim.h5") as y:
        assert np.array_equal(x["record/pose"][()], y["record/pose"][()])
    rows = read_summary_csv(on_dask["csv"])
    assert rows[0]["status"] == "finished"  # the CSV holds 6 significant digits, not the run's bits
    assert float(rows[0]["dem_x"]) == pytest.approx(sa["per_cycle"][0][0], rel=CSV_ROUNDING, abs=0)
    report = Path(on_dask["report"]).read_text()  # the swim's animation and path plot are in the report
    key = c.runs()[0].digest
    for name in ("slice.gif", "path.png"):
        assert f"comparison/swims/{key}/{name}" in report and (tmp_path / "dask" / "comparison" / "swims" / key /
                                                               name).exists()


def test_the_calibrate_campaign_end_to_end_on_a_tiny_drag(tmp_path):
    c = tiny_campaign("campaign.law='calibrate'", "drag.angles_deg=[0, 90]", "drag.travel=0.004",
                      "drag.speeds=[0.2]", "drag.error_blocks=4")
    out = tmp_path / "out"
    result = run_campaign(c, out, workers=1, progress=False)
    assert result["failed"] == []
    base = c.runs()[0].config
    cal = out / "calibration" / base.drag_digest()
    law_path = Path(result["law"])
    assert law_path.parent == cal and law_path.exists()
    summary = json.loads((cal / "drag_summary.json").read_text())
    assert summary["config_digest"] == base.drag_digest()
    from rft_model.laws import load_law
    law = load_law(law_path)
    # drag opposes the motion at both angles; broadside (90 deg) resists more than along the axis (0 deg)
    assert law.F_par(0.0) > 0 and law.F_perp(np.pi / 2) > law.F_par(0.0)
    rows = read_summary_csv(result["csv"])
    # the table names the law relative to the campaign folder (no checkout's absolute path in committed results)
    assert rows[0]["law"] == f"calibration/{base.drag_digest()}/{law_path.name}"
    assert rows[0]["status"] == "finished" and rows[0]["rft_x"] != ""
    assert (out / "report.md").exists() and law_path.name in (out / "report.md").read_text()
    # the calibration is keyed by what changes the drag: another gait reuses it
    again = run_campaign(tiny_campaign("campaign.law='calibrate'", "drag.angles_deg=[0, 90]", "drag.travel=0.004",
                                       "drag.speeds=[0.2]", "drag.error_blocks=4", "gait.amplitude=0.5"),
                         out, workers=1, progress=False, compare=False)
    assert again["law"] == result["law"] and len(list((out / "calibration").iterdir())) == 1
