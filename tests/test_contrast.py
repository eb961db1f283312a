"""The comparison's contrast laws (issue 11 items 4 and 6): every run also predicted with the comparison law's side law
alone (when it has end faces) and with [campaign.prediction].contrast's laws; contrast.csv, comparison.h5's contrast
groups, the report's "Contrast" section and its two measured paper-contrast answers.

The 'DEM' runs are campaign_fakes.kinematic_run (nonlinear RFT's own motion with the run's [rft].law, plastic-6mm),
in the middle-link frame, so the symmetries below hold exactly for every law."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

import campaign_fakes
from rft_model.laws import preset
from validation.analysis.compare import CONTRAST_COLUMNS, SUMMARY_COLUMNS, paper_contrast, read_summary_csv
from validation.campaign import run_campaign
from validation.config import ConfigError, load_campaign, parse_overrides

FAST = """
[robot]
link_length = 0.05
link_width = 0.024
link_height = 0.024
total_mass = 0.1
burial_depth = 0.012
[bed]
length = 0.5
width = 0.3
depth = 0.1
[gait]
frequency = 2.0
cycles = 2
[campaign.prediction]
grid = [-2.5, 2.5, 13]
directions = 8
steps = 120
curve_points = 4
contrast = ["plastic-6mm", "viscous", "viscous_x7.json"]
"""
GROUPS = """
[[campaign.groups]]
name = "cw"
set = { "gait.amplitude" = 1.0, "gait.direction" = "cw" }
[[campaign.groups]]
name = "ccw"
set = { "gait.amplitude" = 1.0, "gait.direction" = "ccw" }
[[campaign.groups]]
name = "fly"
set = { "gait.name" = "butterfly" }
"""
LABELS = ["campaign", "campaign_side_only", "plastic-6mm", "viscous", "viscous_x7"]
#: REFERENCE.md section 7: viscous swimmer (drag ratio 2), middle-link frame, BL, counter-clockwise unit circle from (1, 0)
VISCOUS_CCW_UNIT_CIRCLE = (-0.04950, 0.01340, 0.0)


def law_files(tmp: Path):
    side = preset("plastic-6mm").to_dict()
    face = {"kind": "maladen", "units": "dimensionless", "provenance": "test",
            "leading": {"C_S": 20.0, "C_F": 1.0, "C_L": -0.5, "gamma": 1.0},
            "trailing": {"C_S": 8.0, "C_F": 1.0, "C_L": -0.5, "gamma": 1.0}}
    (tmp / "faces.json").write_text(json.dumps({"format": "sandswim-law/2", "name": "faces", "side": side,
                                                "end_face": face, "length_unit": "BL", "units": "dimensionless",
                                                "provenance": "test"}))
    (tmp / "side.json").write_text(json.dumps(side))
    (tmp / "viscous_x7.json").write_text(json.dumps({"format": "sandswim-law/1", "kind": "viscous", "drag_ratio": 2.0,
                                                     "coefficient": 7.0, "units": "N s/m^2", "provenance": "test"}))


def run(tmp: Path, law: str, out: Path, name="con"):
    cfg = tmp / f"{name}.toml"
    cfg.write_text(f'[campaign]\nname = "{name}"\nlaw = "{law}"\n{FAST}{GROUPS}')
    c = load_campaign(cfg)
    return c, run_campaign(c, out, run_function=campaign_fakes.kinematic_run, progress=False, source=cfg.name)


@pytest.fixture(scope="module")
def contrast_campaign(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("contrast")
    law_files(tmp)
    out = tmp / "out"
    c, result = run(tmp, "faces.json", out)
    return tmp, c, out, result


def table(out: Path):
    rows = read_summary_csv(out / "comparison" / "contrast.csv")
    return rows, {(int(r["index"]), r["law_label"], r["prediction"]): r for r in rows}


def net(row):
    return np.array([float(row[c]) for c in ("x", "y", "theta")])


def test_one_row_per_run_label_and_prediction(contrast_campaign):
    _, c, out, _ = contrast_campaign
    rows, by = table(out)
    assert list(rows[0]) == CONTRAST_COLUMNS and len(rows) == len(c.runs()) * len(LABELS) * 3
    assert list(dict.fromkeys(r["law_label"] for r in rows)) == LABELS
    assert {r["law_source"] for r in rows if r["law_label"] == "viscous"} == {"viscous"}
    assert "without end faces" in by[0, "campaign_side_only", "rft"]["description"]
    assert "end faces" in by[0, "campaign", "rft"]["description"]
    # summary.csv keeps its columns, and its numbers are the campaign label's
    summary = read_summary_csv(out / "comparison" / "summary.csv")
    assert list(summary[0]) == SUMMARY_COLUMNS
    for s in summary:
        for p in ("rft", "connection", "ccf"):
            assert float(s[f"{p}_x"]) == pytest.approx(float(by[int(s["index"]), "campaign", p]["x"]), rel=1e-5)
    # middle frame: the DEM is the same for every law
    for i in range(3):
        dem = {tuple(float(by[i, lab, "rft"][f"dem_{k}"]) for k in ("x", "y", "theta")) for lab in LABELS}
        assert len(dem) == 1


def test_viscous_prediction_is_the_closed_form_and_scale_free(contrast_campaign):
    _, c, out, _ = contrast_campaign
    _, by = table(out)
    ccw = next(r.index for r in c.runs() if r.group == "ccw")
    for p in ("rft", "connection"):  # the viscous connection is exact: both are the loop integral
        assert net(by[ccw, "viscous", p]) == pytest.approx(VISCOUS_CCW_UNIT_CIRCLE, abs=2e-4)
    for i in range(3):  # only ratios matter: 7 x the coefficient moves nothing
        for p in ("rft", "connection", "ccf"):
            assert net(by[i, "viscous_x7", p]) == pytest.approx(net(by[i, "viscous", p]), rel=1e-7, abs=1e-12)


def test_clockwise_is_the_mirror_image_of_counter_clockwise(contrast_campaign):
    # swapping alpha1 and alpha2 (cw = swapped ccw, started at the swapped point) is the body reflected
    # front-to-back: (x, y, theta) -> (-x, y, -theta) in the middle-link frame, for every reflection-symmetric law
    _, c, out, _ = contrast_campaign
    _, by = table(out)
    cw, ccw = (next(r.index for r in c.runs() if r.group == g) for g in ("cw", "ccw"))
    for lab in LABELS:
        for p in ("rft", "connection", "ccf"):
            a, b = net(by[cw, lab, p]), net(by[ccw, lab, p])
            assert a == pytest.approx(b * np.array([-1, 1, -1]), abs=2e-5), (lab, p)
        assert float(by[cw, lab, "rft"]["x"]) > 0.01  # the clockwise circle swims forward
    a, b = (np.array([float(by[i, "campaign", "rft"][f"dem_{k}"]) for k in ("x", "y", "theta")]) for i in (cw, ccw))
    assert a == pytest.approx(b * np.array([-1, 1, -1]), abs=2e-5)


def test_the_side_law_alone_is_the_side_law_file_itself(contrast_campaign, tmp_path):
    tmp, _, out, _ = contrast_campaign
    _, by = table(out)
    for i in range(3):
        faces, side = net(by[i, "campaign", "rft"]), net(by[i, "campaign_side_only", "rft"])
        assert np.abs(faces - side).max() > 1e-3  # the end faces matter
    # the same campaign compared with the side law file directly: no run reruns, its campaign rows are the side's
    again = tmp_path / "again"
    shutil.copytree(out, again)
    _, result2 = run(tmp, "side.json", again)
    assert all(o["status"] == "skipped" for o in result2["runs"])
    rows2, by2 = table(again)
    assert {r["law_label"] for r in rows2} == {"campaign", "plastic-6mm", "viscous", "viscous_x7"}  # no faces
    for i in range(3):
        for p in ("rft", "connection", "ccf"):
            assert net(by2[i, "campaign", p]) == pytest.approx(net(by[i, "campaign_side_only", p]), abs=1e-9)


def test_comparison_h5_holds_the_contrast_with_units(contrast_campaign):
    _, c, out, _ = contrast_campaign
    _, by = table(out)
    run0 = c.runs()[0]
    with h5py.File(out / "comparison" / "comparison.h5") as f:
        for lab in LABELS:
            g = f[f"runs/{run0.digest}/contrast/{lab}"]
            assert "BL" in g.attrs["units"] and g.attrs["law_label"] == lab
            for p in ("rft", "connection", "ccf"):
                assert g[f"{p}/net"][()] == pytest.approx(net(by[0, lab, p]), rel=1e-5, abs=1e-9)
            assert g["dem/per_cycle"].shape == (2, 3)
        sweep = f["sweeps/circle_cw/contrast/viscous"]
        assert sweep["rft"].shape == (len(sweep["amplitude"][()]), 3) and len(sweep["amplitude"][()]) > 0


def test_the_report_has_the_contrast_and_the_measured_paper_answers(contrast_campaign):
    out = contrast_campaign[2]
    report = (out / "report.md").read_text()
    assert "## Contrast" in report and "### The paper's contrast, measured" in report
    assert "Unit circle, run 0 (cw: cw circle, middle frame)" in report and "Butterfly, run 2" in report
    contrast, evidence = report.split("## Evidence")
    from validation.analysis.report import RATIO_TEXT
    contrast, ratios = contrast.split(RATIO_TEXT)
    assert contrast.count("| 0: ") == len(LABELS)  # one table row per law for run 0
    # then one row per run of DEM / RFT by law; a viscous law is scale-free, so x 7 gives the same ratio
    head, *ratio_rows = [line.strip("| ").split(" | ") for line in ratios.splitlines() if line.startswith("| ")]
    assert len(ratio_rows) == 3 and all(len(r) == 2 + len(LABELS) for r in ratio_rows)
    assert all(r[head.index("DEM / viscous")] == r[head.index("DEM / viscous_x7")] for r in ratio_rows)
    assert "### The agreement question, measured" in contrast
    assert "- Agreement with the comparison law (goal: circles up to 1 rad" in contrast
    assert "- Agreement with its side law alone (no end faces)" in contrast
    table = evidence.split("## Figures")[0]
    assert all(table.count(f"| {i}: ") == 1 for i in range(3))  # one evidence row per run


def rows_for(index, gait, amplitude, direction, x_by_label, dem_x, dem_std=0.001):
    out = []
    for lab, (kind, xs) in x_by_label.items():
        for p, x in zip(("rft", "connection", "ccf"), xs):
            out.append({"index": index, "label": f"{gait}_{amplitude}", "gait": gait, "amplitude": amplitude,
                        "direction": direction, "frame": "middle", "law_label": lab, "law_kind": kind,
                        "prediction": p, "x": x, "dem_x": dem_x, "dem_std_x": dem_std})
    return out


def test_paper_contrast_answers_from_rows():
    def laws(granular, viscous):
        return {"campaign": ("with_end_faces", granular), "viscous": ("viscous", viscous)}

    rows = (rows_for(0, "circle", 1.0, "cw", laws((0.08, 0.09, 0.07), (0.05, 0.05, 0.04)), dem_x=0.062)
            + rows_for(1, "circle", 1.5, "cw", laws((0.10, 0.11, 0.10), (0.06, 0.06, 0.06)), dem_x=0.07)
            + rows_for(2, "circle", 1.0, "ccw", laws((-0.2, -0.2, -0.2), (-0.05, -0.05, -0.04)), dem_x=-0.3)
            + rows_for(3, "butterfly", 1.0, "cw", laws((0.12, 0.15, 0.30), (0.05, 0.05, 0.05)), dem_x=0.2))
    answer = paper_contrast(rows)
    unit = {u["index"]: u for u in answer["unit_circle"]}
    assert set(unit) == {0, 2}
    assert unit[0]["dem_over_viscous"]["rft"] == pytest.approx(1.24)
    assert unit[0]["laws"]["campaign"] == pytest.approx({"rft": 1.6, "connection": 1.8, "ccf": 1.75})
    fly = answer["butterfly"][0]
    # the counter-clockwise circle swims backwards: its forward displacement is -x, 0.3 (DEM) and 0.2 (RFT)
    assert fly["dem"]["exceeds"] is False and fly["dem"]["best_circle_x"] == pytest.approx(0.3)
    assert fly["laws"]["campaign"]["rft"]["exceeds"] is False
    assert fly["laws"]["campaign"]["ccf"]["exceeds"] is True
    assert fly["laws"]["viscous"]["rft"]["exceeds"] is False  # 0.05 vs the 1.5 rad circle's 0.06
    assert any("1.24 x viscous" in s for s in answer["statements"])
    no_viscous = [r for r in rows if r["law_label"] != "viscous"]
    said = paper_contrast(no_viscous)["statements"]
    assert any("no viscous law" in s for s in said)
    assert paper_contrast([])["statements"] == ["Unit circle: no finished circle run of amplitude 1 rad.",
                                                "Butterfly: no finished butterfly run."]


@pytest.mark.parametrize("value, expected", [
    ('["plastic-6mm", "glas"]', "campaign.prediction.contrast.1: 'glas' is neither a preset"),
    ('["rft"]', "'rft' and 'calibrate' are campaign.law choices only"),
    ('["viscous", "viscous"]', "campaign.prediction.contrast.1: 'viscous' is listed twice"),
])
def test_bad_contrast_laws_are_named(value, expected):
    with pytest.raises(ConfigError) as err:
        load_campaign(overrides=parse_overrides([f"campaign.prediction.contrast={value}"]))
    assert expected in str(err.value)
    assert "viscous, glass-3mm, plastic-6mm" in str(err.value) or "twice" in expected


def test_contrast_law_files_resolve_beside_the_config(tmp_path):
    law_files(tmp_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[campaign]\nname = "x"\n[campaign.prediction]\ncontrast = ["viscous_x7.json", "glass-3mm"]\n')
    c = load_campaign(cfg)
    assert c.campaign.prediction.contrast == (str((tmp_path / "viscous_x7.json").resolve()), "glass-3mm")
    assert load_campaign(overrides=parse_overrides(['campaign.name="x"'])).campaign.prediction.contrast == \
        ("plastic-6mm", "viscous")


def v2_drag(cfg, out_dir, cache=True, progress=True):
    """A calibration stand-in that writes a sandswim-law/2 law with end faces (as the two-length drag does)."""
    law_files(Path(out_dir))
    shutil.copy(Path(out_dir) / "faces.json", Path(out_dir) / "drag_law_v2.json")
    return {"fake": True}


def test_a_calibrated_v2_law_gets_its_side_law_and_regenerates_after_a_move(tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "cal.toml"
    cfg.write_text('[campaign]\nname = "cal"\nlaw = "calibrate"\n' + FAST.replace(', "viscous_x7.json"', "")
                   + '[[campaign.groups]]\nname = "cw"\n')
    out = tmp_path / "cal"
    result = run_campaign(load_campaign(cfg), out, run_function=campaign_fakes.kinematic_run,
                          calibration_function=v2_drag, progress=False, source="cal.toml")
    assert result["law"].endswith("drag_law_v2.json")
    rows, by = table(out)
    assert [r["law_label"] for r in rows[::3]] == ["campaign", "campaign_side_only", "plastic-6mm", "viscous"]
    law_source = by[0, "campaign_side_only", "rft"]["law_source"]
    assert law_source.startswith("calibration/") and law_source.endswith("drag_law_v2.json")  # inside the folder
    before = (out / "comparison" / "contrast.csv").read_text()
    dest = tmp_path / "elsewhere" / "cal"
    keep = ["campaign.json", "runs/*/summary.json", "runs/*/config.json", "runs/*/swim.h5",
            "calibration/*/drag_law_v2.json"]
    for pattern in keep:
        for path in out.glob(pattern):
            (dest / path.relative_to(out)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest / path.relative_to(out))
    shutil.rmtree(out)
    r = subprocess.run([sys.executable, "-m", "validation.cli", "campaign", "report", str(dest)],
                       capture_output=True, text=True, timeout=300, cwd=dest.parent)
    assert r.returncode == 0, r.stderr
    assert (dest / "comparison" / "contrast.csv").read_text() == before
    assert "`campaign_side_only`" in (dest / "report.md").read_text()


def test_a_contrast_law_file_beside_the_folder_is_recorded_relative_and_moves_with_it(tmp_path):
    """A law file outside the campaign folder (results/validation/drag_paper_link/ beside a study's folder): the
    manifest records it relative to the folder, so a clone of both elsewhere regenerates the same comparison."""
    import subprocess
    import sys

    law_files(tmp_path)
    out = tmp_path / "out"
    run(tmp_path, "plastic-6mm", out, name="beside")
    manifest = json.loads((out / "campaign.json").read_text())
    assert manifest["config"]["campaign"]["prediction"]["contrast"] == ["plastic-6mm", "viscous",
                                                                        "../viscous_x7.json"]
    before = (out / "comparison" / "contrast.csv").read_text()
    dest = tmp_path / "clone"
    shutil.copytree(out, dest / "out")
    shutil.copy2(tmp_path / "viscous_x7.json", dest / "viscous_x7.json")
    shutil.rmtree(out)
    (tmp_path / "viscous_x7.json").unlink()
    (dest / "out" / "comparison" / "contrast.csv").unlink()
    r = subprocess.run([sys.executable, "-m", "validation.cli", "campaign", "report", str(dest / "out")],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (dest / "out" / "comparison" / "contrast.csv").read_text() == before


def test_a_contrast_law_file_that_is_gone_is_named_before_any_comparison(contrast_campaign, tmp_path):
    from validation.analysis.compare import compare_campaign

    out = tmp_path / "moved"
    shutil.copytree(contrast_campaign[2], out)
    manifest = json.loads((out / "campaign.json").read_text())
    manifest["config"]["campaign"]["prediction"]["contrast"] = ["viscous", str(tmp_path / "gone.json")]
    (out / "campaign.json").write_text(json.dumps(manifest))
    (out / "comparison" / "contrast.csv").unlink()
    with pytest.raises(ValueError, match=r"campaign.prediction.contrast.1 .*gone.json"):
        compare_campaign(out)
    assert not (out / "comparison" / "contrast.csv").exists()


def test_dem_means_leave_out_the_start_up_cycles(tmp_path):
    """[campaign.convergence].skip_cycles: per_cycle keeps every cycle, mean and std use the later ones only."""
    from swimmer.frames import MiddleFrame
    from validation.analysis.compare import dem_cycles, spread_text

    ramp, spc, cycles, dt = 10, 100, 4, 1e-3
    advance = np.array([0.5, 1.0, 1.0, 1.0])      # m per cycle: a slow first cycle, then steady
    step = np.arange(ramp + cycles * spc + 1)
    k = np.clip((step - ramp) / spc, 0, cycles)
    x = np.array([advance[:int(c)].sum() + (c - int(c)) * (advance[int(c)] if int(c) < cycles else 0) for c in k])
    n = step.size
    pose = np.stack([x, np.zeros(n), np.zeros(n)], 1)
    with h5py.File(tmp_path / "swim.h5", "w") as f:
        g = f.create_group("record")
        for name, value in {"step": step, "time": step * dt, "pose": pose, "xi": np.zeros((n, 3)),
                            "alpha": np.zeros((n, 2)), "alpha_dot": np.zeros((n, 2))}.items():
            g[name] = value
    (tmp_path / "summary.json").write_text(json.dumps({"ramp_steps": ramp, "steps_per_cycle": spc,
                                                       "cycles": cycles, "dt": dt}))
    body_length = 2.0
    every = dem_cycles(tmp_path, MiddleFrame(), body_length)
    later = dem_cycles(tmp_path, MiddleFrame(), body_length, skip_cycles=1)
    np.testing.assert_allclose(every["per_cycle"][:, 0], advance / body_length, atol=1e-12)
    np.testing.assert_allclose(later["per_cycle"], every["per_cycle"])
    assert every["mean"][0] == pytest.approx(advance.mean() / body_length) and every["skipped"] == 0
    assert later["mean"][0] == pytest.approx(1.0 / body_length) and later["std"][0] == pytest.approx(0.0, abs=1e-12)
    assert later["skipped"] == 1
    # a run with no more cycles than the skip keeps them all (and says so)
    assert dem_cycles(tmp_path, MiddleFrame(), body_length, skip_cycles=4)["skipped"] == 0
    # cycles from the first one near a wall are left out (validation.runs.swim.cycles_clear_of_walls)
    clear = dem_cycles(tmp_path, MiddleFrame(), body_length, skip_cycles=1, clear_cycles=3)
    assert clear["used"] == (1, 3) and clear["mean"][0] == pytest.approx(1.0 / body_length)
    early = dem_cycles(tmp_path, MiddleFrame(), body_length, clear_cycles=2)
    assert early["used"] == (0, 2) and early["mean"][0] == pytest.approx(0.75 / body_length)
    np.testing.assert_allclose(early["per_cycle"], every["per_cycle"])  # every cycle is still recorded
    # one cycle used has no spread: NaN (not 0, which would read as a perfectly repeatable swim), and the text says so
    one = dem_cycles(tmp_path, MiddleFrame(), body_length, skip_cycles=1, clear_cycles=2)
    assert one["used"] == (1, 2) and np.isnan(one["std"]).all()
    assert spread_text(one["std"][0]) == "(one cycle: no spread)" and spread_text(0.0123) == "+- 0.012"


def test_runs_near_a_wall_are_cut_or_refused_in_the_comparison(tmp_path):
    """summary.json wall_clearance (campaign_fakes.NEAR_WALLS): cw passes 2 diameters from a wall in its second
    cycle (its mean is its first), the butterfly in its first (no clear cycle: a row without DEM values), ccw stays
    clear."""
    law_files(tmp_path)
    cfg = tmp_path / "walls.toml"
    cfg.write_text(f'[campaign]\nname = "walls"\nlaw = "plastic-6mm"\n{FAST}{GROUPS}')
    out = tmp_path / "out"
    run_campaign(load_campaign(cfg), out, run_function=campaign_fakes.kinematic_run_near_walls, progress=False,
                 source=cfg.name)
    rows = {r["group"]: r for r in read_summary_csv(out / "comparison" / "summary.csv")}
    assert rows["cw"]["cycles_used"] == "1" and rows["ccw"]["cycles_used"] == "2"
    assert rows["fly"]["status"].startswith("wall-limited (within 5 diameters of a wall from cycle 1)")
    assert rows["fly"]["dem_x"] == ""
    # the kinematic 'DEM' repeats one cycle: the cut leaves cw's mean unchanged, equal to ccw's mirror image
    assert float(rows["cw"]["dem_x"]) == pytest.approx(-float(rows["ccw"]["dem_x"]), rel=1e-9)
    with h5py.File(out / "comparison" / "comparison.h5") as f:
        used = {f["runs"][k].attrs["group"]: list(f["runs"][k]["dem"].attrs["cycles_used"]) for k in f["runs"]}
    assert used == {"cw": [0, 1], "ccw": [0, 2]}
