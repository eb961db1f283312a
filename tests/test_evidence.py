"""Issue 11 item 6's answers in the report: compare.paper_agreement (the 15 % and sign goals, from contrast.csv's
rows) and validation.analysis.evidence (each run's and calibration's distance from RFT's assumptions)."""

import json

import pytest

from validation.analysis import evidence
from validation.analysis.compare import dem_over_laws, paper_agreement


def row(index, gait, amplitude, label, prediction, x, dem_x, theta=0.0, dem_theta=0.0):
    return {"index": index, "label": f"{gait}_{amplitude}", "gait": gait, "amplitude": amplitude,
            "law_label": label, "prediction": prediction, "x": x, "dem_x": dem_x, "dem_std_x": 0.001,
            "theta": theta, "dem_theta": dem_theta, "dem_std_theta": 0.01}


def test_agreement_counts_the_goal_only_where_it_applies_and_the_sign_everywhere():
    rows = [row(0, "circle", 1.0, "campaign", "rft", 0.050, 0.056),            # +12 %: within 15 %
            row(1, "circle", 0.5, "campaign", "rft", 0.020, 0.030),            # +50 %: a miss
            row(2, "circle", 1.5, "campaign", "rft", 0.080, 0.200),            # +150 %, but above 1 rad: no goal
            row(3, "figure8", 1.0, "campaign", "rft", 0.0, 0.0, -0.60, -0.50),  # theta -0.5 / -0.6 - 1 = -16.7 %: a miss
            row(4, "butterfly", 1.0, "campaign", "rft", 0.10, -0.02),          # wrong sign
            row(0, "circle", 1.0, "campaign_side_only", "rft", 0.060, 0.056),  # -6.7 %
            row(0, "circle", 1.0, "viscous", "rft", 0.030, 0.056)]             # a contrast law: not judged
    a = paper_agreement(rows)
    c = a["summary"]["campaign"]["rft"]
    assert c == {"runs": 5, "sign_right": 4, "goal_runs": 3, "within_goal": 1}
    assert a["summary"]["campaign_side_only"]["rft"] == {"runs": 1, "sign_right": 1, "goal_runs": 1, "within_goal": 1}
    assert "viscous" not in a["summary"]
    by = {(e["index"], e["law_label"]): e for e in a["runs"]}
    assert by[(0, "campaign")]["reldiff"] == pytest.approx(0.12)
    assert by[(3, "campaign")]["component"] == "theta" and by[(3, "campaign")]["reldiff"] == pytest.approx(-1 / 6)
    assert not by[(2, "campaign")]["goal_applies"] and by[(4, "campaign")]["sign_right"] is False
    text = " ".join(a["statements"])
    assert "nonlinear RFT: 1 of 3 within 15 %, sign right in 4 of 5" in text
    misses = [s for s in a["statements"] if s.startswith("Miss")]
    assert [m.split(" (")[0] for m in misses] == ["Miss: run 1", "Miss: run 3", "Miss: run 4"]
    assert "wrong sign" in misses[2]
    assert paper_agreement([])["statements"] == ["Agreement: no finished run."]


def test_the_relative_difference_reads_alike_for_either_sign():
    """Mirror symmetry: a gait and its mirror image (every displacement of the DEM and of RFT negated) have the same
    relative difference, a shortfall reads negative in both, and a wrong sign reads below -100 %."""
    from validation.analysis.compare import relative_difference
    assert relative_difference(0.056, 0.123) == pytest.approx(relative_difference(-0.056, -0.123))
    assert relative_difference(-0.056, -0.123) == pytest.approx(0.056 / 0.123 - 1) and 0.056 / 0.123 - 1 < 0
    assert relative_difference(-0.7786, -0.7638) > 0  # a first cycle that turns further than the later ones
    assert relative_difference(0.02, -0.10) == pytest.approx(-1.2)
    assert relative_difference(0.02, 1e-12) != relative_difference(0.02, 1e-12)  # NaN: no reference to compare with
    mirrored = [row(3, "figure8", 1.0, "campaign", "rft", 0.0, 0.0, s * -0.60, s * -0.50) for s in (1, -1)]
    assert [e["reldiff"] for e in paper_agreement(mirrored)["runs"]] == pytest.approx([-1 / 6, -1 / 6])


def test_dem_over_each_law_uses_the_main_component_and_every_label():
    rows = [row(0, "circle", 1.0, "campaign", "rft", 0.050, 0.040),
            row(0, "circle", 1.0, "campaign", "connection", 0.060, 0.040),        # not nonlinear RFT: not used
            row(0, "circle", 1.0, "viscous", "rft", 0.020, 0.040),
            row(3, "figure8", 1.0, "campaign", "rft", 0.3, 0.0, -0.60, -0.30),    # theta: 0.5
            row(3, "figure8", 1.0, "viscous", "rft", 0.3, 0.0, 0.0, -0.30)]       # |RFT theta| ~ 0: no ratio
    r = dem_over_laws(rows)
    assert r["labels"] == ["campaign", "viscous"]
    by = {e["index"]: e for e in r["runs"]}
    assert by[0]["component"] == "x" and by[0]["ratio"] == pytest.approx({"campaign": 0.8, "viscous": 2.0})
    assert by[3]["component"] == "theta" and by[3]["ratio"]["campaign"] == pytest.approx(0.5)
    assert by[3]["ratio"]["viscous"] != by[3]["ratio"]["viscous"]  # NaN


def test_evidence_reads_each_run_and_calibration(tmp_path):
    run = tmp_path / "runs" / "abc"
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({
        "inertial_number": 0.8, "cycles": 4,
        "wall_clearance": {"diameters": {"min": 3.2, "per_cycle": [20, 10, 3.2, 9]}},
        "surface_heave": {"cover_nominal": 0.055, "per_link": {"cover_median": [0.05, 0.0512, 0.06]},
                          "heave_max": 0.0317, "far_field_change": -0.0011},
        "vertical": {"mean_particle_force_z": 1.5, "mean_constraint_force_z": 4.5}}))
    manifest = {"runs": [{"index": 0, "dir": "runs/abc"}, {"index": 1, "dir": "runs/missing"}]}
    rows = [{"index": "0", "label": "circle.base", "status": "finished", "dem_x": "0.1", "dem_over_rft_x": "2.2",
             "dem_over_rft_theta": "", "cycles_used": "2"},
            {"index": "1", "label": "pending one", "status": "pending", "dem_x": ""}]
    runs = evidence.run_evidence(tmp_path, manifest, rows)
    assert len(runs) == 1
    r = runs[0]
    assert r["middle_cover_change"] == pytest.approx(-0.0038) and r["particle_weight_share"] == pytest.approx(0.25)
    assert r["wall_clearance_diameters"] == 3.2 and r["dem_over_rft_theta"] is None
    cells = evidence.run_table(runs)[0]
    assert cells[:6] == ["0: circle.base", "2.2", "", "0.8", "3.2", "2 of 4"]
    assert cells[6:] == ["-3.8", "31.7", "-1.1", "25%"]

    cal = tmp_path / "calibration" / "d1"
    cal.mkdir(parents=True)
    (cal / "drag_summary.json").write_text(json.dumps({
        "law_speed": 0.04, "inertial_number": [0.05, 0.4],
        "rate_dependence": [{"speed": 0.04, "mean_ratio_to_slowest": 1.0},
                            {"speed": 0.3, "mean_ratio_to_slowest": 1.31}],
        "faces": {"psi_deg": [0.0, 45.0, 90.0], "split": {"end_share_F_par": [0.65, 0.7, -4.9]}},
        "wake": {"return_pass": True, "ratio_horizontal_min": 0.7, "ratio_horizontal_mean": 0.8,
                 "ratio_horizontal_max": 0.9},
        # two lengths (x 2 first), two speeds, three angles, fractions 0.5 and 0.9: the link at the law speed counts
        "setup": [{"length_factor": 2.0}, {"length_factor": 1.0}],
        "per_speed": [{"speed": 0.04}, {"speed": 0.3}],
        "mobilization": {"fractions": [0.5, 0.9],
                         "travel": [[[[0.001, 0.05]] * 3, [[0.0, 0.0]] * 3],
                                    [[[0.001, 0.011], [0.002, None], [0.0005, 0.0061]], [[0.0, 0.0]] * 3]]}}))
    (said,) = evidence.calibration_statements(evidence.calibration_evidence(tmp_path))
    assert "30 cm/s: 1.31x" in said and "psi = 0: 65%" in said and "first pass (horizontal force): 0.8" in said
    assert "90 % of the steady force at the law speed (the link; RFT assumes it at once): 6.1-11.0 mm" in said
    lines = evidence.markdown_section(tmp_path, manifest, rows)
    assert lines[0].startswith("## Evidence") and any(line.startswith("| 0: circle.base |") for line in lines)
    assert evidence.markdown_section(tmp_path / "empty", {"runs": []}, []) == []

    # a drag run outside the campaign, named in [campaign.prediction] evidence_drags, follows the calibrations
    wake = tmp_path.parent / "drag_wake"
    wake.mkdir()
    (wake / "drag_summary.json").write_text(json.dumps({
        "law_speed": 0.04, "inertial_number": [0.056], "rate_dependence": [],
        "wake": {"return_pass": True, "ratio_horizontal_min": 0.92, "ratio_horizontal_mean": 0.955,
                 "ratio_horizontal_max": 0.99}}))
    manifest["config"] = {"campaign": {"prediction": {"evidence_drags": [str(wake / "drag_summary.json")]}}}
    said = [line for line in evidence.markdown_section(tmp_path, manifest, rows) if line.startswith("- ")]
    assert said[0].startswith("- Calibration `calibration/d1`")
    assert said[1].startswith("- Drag `../drag_wake`") and "first pass (horizontal force): 0.955" in said[1]
    assert "../drag_wake" in evidence.html_section(tmp_path, manifest, rows)


def test_evidence_drags_are_checked_when_the_config_loads_and_recorded_beside_the_campaign(tmp_path):
    """[campaign.prediction] evidence_drags: a missing file is refused naming the key before any run; an existing
    one is stored absolute in the config and relative to the campaign folder in its manifest, resolved on read."""
    from pathlib import Path

    from validation.campaign.manifest import build_manifest, read_manifest, write_manifest
    from validation.config import load_campaign

    root = Path(__file__).resolve().parents[1]
    text = (root / "configs" / "ci_small.toml").read_text()
    drag = tmp_path / "drag_wake" / "drag_summary.json"
    drag.parent.mkdir()
    config = tmp_path / "campaign.toml"
    config.write_text(text.replace("[campaign.prediction]\n",
                                   '[campaign.prediction]\nevidence_drags = ["drag_wake/drag_summary.json"]\n', 1))
    with pytest.raises(ValueError, match=r"campaign\.prediction\.evidence_drags\.0"):
        load_campaign(config)
    drag.write_text(json.dumps({"law_speed": 0.04}))
    campaign = load_campaign(config)
    assert campaign.campaign.prediction.evidence_drags == (str(drag.resolve()),)
    out = tmp_path / "campaigns" / "ci_small"
    out.mkdir(parents=True)
    write_manifest(out, build_manifest(campaign, campaign.runs(), out, config, "plastic-6mm", {}))
    stored = json.loads((out / "campaign.json").read_text())["config"]["campaign"]["prediction"]["evidence_drags"]
    assert stored == ["../../drag_wake/drag_summary.json"]
    assert read_manifest(out)["config"]["campaign"]["prediction"]["evidence_drags"] == [str(drag.resolve())]
    # the report prints the config as the manifest records it: no path of this checkout
    from validation.analysis.report import _markdown
    from validation.campaign.manifest import recorded_config
    manifest = read_manifest(out)
    assert recorded_config(manifest["config"], out) == json.loads((out / "campaign.json").read_text())["config"]
    block = _markdown(manifest, [], [], out).split("## Campaign config")[1]
    assert "../../drag_wake/drag_summary.json" in block and str(tmp_path) not in block


def test_force_statement_attributes_the_excess_push_and_picks_the_base():
    """k = 0.5 and a law pushing 2 N (1 N x k) whose long faces give 3 N (1.5 N x k): with the DEM's end faces
    (-1.2 N) the push left is 0.3 N, so the end faces make 70 % of the excess; a study's base run is the one
    described, wherever it stands in the list."""
    def run(index, label, dem_end):
        return {"index": index, "label": label,
                "forces": {"scale": 0.5, "law_net_forward": 2.0,
                           "forward": {"law_side": 3.0, "law_end": -1.0, "dem_side": 1.2, "dem_end": dem_end},
                           "outer_faces": {"head": {"phi_deg": [60.0, 90.0], "share": 0.9, "speed": 0.3,
                                                    "dem": 2.0, "law": 1.3, "rest": 0.6}}}}
    said = evidence.force_statement([run(1, "circle.seeds bed.seed=1", -1.5), run(0, "circle.base", -1.2)])
    assert said.startswith("Run 0 (circle.base)")
    assert "+1.00 N forward" in said and "+0.30 N" in said and "make 70% of the excess" in said
    assert "2.00 N in the DEM, 1.30 N by the law plus rest" in said
    assert evidence.force_statement([{"index": 0, "label": "a", "forces": None}]) is None


def test_build_up_study_reads_the_calibration_and_the_report_reads_its_table(tmp_path):
    """s0 = s90 / ln 10 from the calibration's mobilisation (the reference link at the law speed); the table
    written, read back and said in the Evidence section, with the share of the smallest miss computed."""
    import math

    from validation.analysis import build_up_study as study

    cal = tmp_path / "calibration" / "d1"
    cal.mkdir(parents=True)
    (cal / "drag_summary.json").write_text(json.dumps({
        "law_speed": 0.04, "setup": [{"length_factor": 1.0}], "per_speed": [{"speed": 0.04}],
        "mobilization": {"fractions": [0.5, 0.9], "travel": [[[[0.001, 0.0046], [0.002, 0.0092]]]]}}))
    low, high = study.build_up_lengths(tmp_path)
    assert low == pytest.approx(0.0046 / math.log(10)) and high == pytest.approx(0.0092 / math.log(10))
    row = {"index": 2, "label": "circle_0.5", "gait": "circle", "amplitude": 0.5, "frame": "optimal",
           "component": "x", "s0_low_mm": 2.0, "s0_high_mm": 4.0, "rft_plain": 0.04, "rft_build_up_low": 0.0396,
           "rft_build_up_high": 0.0392, "build_up_over_plain_low": 0.99, "build_up_over_plain_high": 0.98,
           "half_steps_over_plain_low": 0.985, "half_steps_over_plain_high": 0.97, "dem_over_rft": 0.5,
           "steps": 800, "elements_per_link": 30, "cycles": 3, "unconverged": 0}
    study.write(tmp_path, [row, dict(row, label="circle_1.0", dem_over_rft=0.6, build_up_over_plain_high=1.01)])
    back = study.read(tmp_path)
    assert [r["label"] for r in back] == ["circle_0.5", "circle_1.0"]
    (said,) = study.statements(back)
    # shifts 2 % (miss 50 %) and 1 % (miss 40 %): the largest share of a run's own miss is 4 %
    assert "at most 2.0 %" in said and "of a run's own miss at most 4 % (circle_0.5: 2.0 of 50 points)" in said
    assert "circle_0.5 (x) 0.990 / 0.980 (at half the steps 0.985 / 0.970)" in said
    lines = evidence.markdown_section(tmp_path, {"runs": []}, [])
    assert any(line.startswith("- RFT with the calibration's force build-up") for line in lines)
    assert study.read(tmp_path / "none") == [] and study.statements([]) == []
