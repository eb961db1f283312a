"""The convergence study (validation.analysis.convergence, configs/validation_study.toml): fake campaigns whose
summary.json files are written by hand with known effects, checked against hand computations; the shipped study
config expands to the runs it says, each varying the factor its group names; the cost model's numbers."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from validation.analysis import convergence
from validation.campaign.manifest import build_manifest, write_manifest
from validation.config import load_campaign

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "configs" / "validation_study.toml"

FAKE = """
[gait]
frequency = 2.0
cycles = 2
[bed]
length = 0.5
width = 0.3
depth = 0.1
[robot]
link_length = 0.05
link_width = 0.024
link_height = 0.024
total_mass = 0.1
burial_depth = 0.012
[campaign]
name = "fake_study"
[campaign.convergence]
skip_cycles = {skip}
tolerance = {tol}
[[campaign.groups]]
name = "circle.base"
set = {{ "gait.cycles" = 4 }}
[[campaign.groups]]
name = "circle.seeds"
sweeps = {{ "bed.seed" = [1, 2, 3] }}
[[campaign.groups]]
name = "circle.frequency.half"
set = {{ "gait.frequency" = 1.0 }}
[[campaign.groups]]
name = "circle.frequency.quarter"
set = {{ "gait.frequency" = 0.5, "run.output_every" = 400 }}
[[campaign.groups]]
name = "circle.stiffness.x2"
set = {{ "particles.youngs_modulus" = 1e8 }}
[[campaign.groups]]
name = "circle.restitution.e0.9"
set = {{ "particles.restitution" = 0.9 }}
[[campaign.groups]]
name = "circle.frequency_stiffness.half_x2"
set = {{ "gait.frequency" = 1.0, "particles.youngs_modulus" = 1e8 }}
[[campaign.groups]]
name = "figure8.base"
set = {{ "gait.name" = "figure8", "gait.amplitude" = 0.9 }}
[[campaign.groups]]
name = "figure8.frequency.half"
set = {{ "gait.name" = "figure8", "gait.amplitude" = 0.9, "gait.frequency" = 1.0 }}
"""


def per_cycle_x(xs, theta=0.0):
    return [[x, 0.001, theta] for x in xs]


def per_cycle_theta(ts):
    return [[0.002, 0.01, t] for t in ts]


def fake_campaign(tmp_path, values, skip=0, tol=0.05, text=FAKE, missing=(), walls=None):
    """A campaign folder (campaign.json, runs/<digest>/summary.json) with per_cycle values by group label;
    walls: label -> wall clearance per cycle in particle diameters (summary.json wall_clearance), else none."""
    path = tmp_path / "c.toml"
    path.write_text(text.format(skip=skip, tol=tol))
    campaign = load_campaign(path)
    runs = campaign.runs()
    out = tmp_path / "out"
    outcomes = {}
    for run in runs:
        if run.label() in missing:
            continue
        d = out / "runs" / run.digest
        d.mkdir(parents=True)
        pc = values[run.label()]
        (d / "summary.json").write_text(json.dumps({
            "config_digest": run.digest, "finished": True, "cycles": len(pc), "per_cycle": pc,
            "displacement_per_cycle": np.mean(pc, axis=0).tolist(), "inertial_number": 0.5,
            "vertical": {"free": False, "height_start": 0.05, "height_end": 0.05, "mean_constraint_force_z": 0.3},
            **({"wall_clearance": {"diameters": {"per_cycle": walls[run.label()]}}}
               if walls and run.label() in walls else {})}))
        (d / "config.json").write_text(json.dumps(run.config.resolved()))
        outcomes[run.index] = {"status": "finished"}
    write_manifest(out, build_manifest(campaign, runs, out, str(path), "rft", outcomes))
    return out, runs


BASE = [0.050, 0.052, 0.048, 0.050]
VALUES = {
    "circle.base": per_cycle_x(BASE),
    "circle.seeds bed.seed=1": per_cycle_x([0.051, 0.053]),
    "circle.seeds bed.seed=2": per_cycle_x([0.049, 0.047]),
    "circle.seeds bed.seed=3": per_cycle_x([0.050, 0.050]),
    "circle.frequency.half": per_cycle_x([0.0561, 0.0561]),  # base window (first 2 cycles) 0.051: +10 %
    "circle.frequency.quarter": per_cycle_x([0.05712, 0.05712]),  # +12 %
    "circle.stiffness.x2": per_cycle_x([0.053, 0.053]),  # +3.92 %
    "circle.restitution.e0.9": per_cycle_x([0.051 * 0.97] * 2),  # -3 %
    "circle.frequency_stiffness.half_x2": per_cycle_x([0.058, 0.058]),  # +13.73 %
    "figure8.base": per_cycle_theta([-0.60, -0.62]),
    "figure8.frequency.half": per_cycle_theta([-0.66, -0.66]),
}


def rows_by_group(study):
    return {r["group"]: r for r in study["factors"]}


def test_effects_noise_floor_budget_and_verdicts_match_hand_computations(tmp_path):
    out, runs = fake_campaign(tmp_path, VALUES, tol=0.02)
    res = convergence.analyse(out)
    assert set(res["studies"]) == {"circle", "figure8"}
    c = res["studies"]["circle"]
    assert c["component"] == "x" and c["base"]["mean"] == pytest.approx(0.05)
    # noise: the seeds' 2-cycle means beside the base's first two cycles (0.051), std ddof 1, over |0.051|
    seeds = [0.051, 0.052, 0.048, 0.050]
    seed_rel = np.std(seeds, ddof=1) / 0.051
    # cycles: the pooled variance of the base (3 degrees of freedom) and the three 2-cycle seed runs (1 each)
    pooled_var = (3 * np.var(BASE, ddof=1) + 2 * (0.001 ** 2 + 0.001 ** 2 + 0.0)) / 6
    cycle_rel = math.sqrt(pooled_var) / math.sqrt(2) / 0.051
    assert c["noise"]["cycle_runs"] == [0, 1, 2, 3] and c["noise"]["cycle_dof"] == 6
    assert c["noise"]["window_cycles"] == 2
    assert c["noise"]["seed_std_relative"] == pytest.approx(seed_rel, rel=1e-9)
    assert c["noise"]["cycle_std_error_relative"] == pytest.approx(cycle_rel, rel=1e-9)
    assert c["noise"]["floor"] == pytest.approx(max(seed_rel, cycle_rel)) and c["noise"]["from"] == "seeds"
    assert seed_rel == pytest.approx(0.03349, abs=1e-4)
    rows = rows_by_group(c)
    expect = {"circle.frequency.half": 0.10, "circle.frequency.quarter": 0.12,
              "circle.stiffness.x2": 0.002 / 0.051, "circle.restitution.e0.9": -0.03,
              "circle.frequency_stiffness.half_x2": 0.007 / 0.051}
    for group, effect in expect.items():
        assert rows[group]["effect"] == pytest.approx(effect, rel=1e-9), group
        assert rows[group]["cycles_used"] == 2 and rows[group]["base_value"] == pytest.approx(0.051)
    # tolerance 2 %, noise 3.35 %: 3.92 % is above both, -3 % is below the noise
    assert rows["circle.frequency.half"]["verdict"].startswith("NOT converged")
    assert rows["circle.stiffness.x2"]["verdict"].startswith("NOT converged")
    assert rows["circle.restitution.e0.9"]["verdict"].startswith("converged") and \
        "below the noise" in rows["circle.restitution.e0.9"]["verdict"]
    # the frequency ladder: 0.5 Hz against 1 Hz (not the base), 0.05712 / 0.0561 - 1 = 1.8 % < 2 %: converged at 1 Hz
    step = rows["circle.frequency.quarter"]["from_level"]
    assert step["group"] == "circle.frequency.half" and step["cycles_used"] == 2
    assert step["effect"] == pytest.approx(0.05712 / 0.0561 - 1, rel=1e-9) and step["verdict"].startswith("converged")
    assert "from_level" not in rows["circle.frequency.half"] and "from_level" not in rows["circle.stiffness.x2"]
    # what each run varies comes from the configs, the record's output_every left out
    assert rows["circle.frequency.quarter"]["varies"] == "gait.frequency: 2 -> 0.5"
    assert rows["circle.stiffness.x2"]["varies"] == "particles.youngs_modulus: 5e+07 -> 1e+08"
    # the combination and its interaction: 13.73 % - (10 % + 3.92 %)
    combo = rows["circle.frequency_stiffness.half_x2"]
    assert sorted(combo["combines"]) == ["circle.frequency.half", "circle.stiffness.x2"]
    assert combo["interaction"] == pytest.approx(0.007 / 0.051 - 0.10 - 0.002 / 0.051, rel=1e-9)
    # budget: per factor its largest level (frequency: 12 %), the combination left out
    bud = c["budget"]
    assert bud["per_factor"] == pytest.approx({"frequency": 0.12, "stiffness": 0.002 / 0.051, "restitution": 0.03})
    assert bud["sum"] == pytest.approx(0.12 + 0.002 / 0.051 + 0.03)
    assert bud["rss"] == pytest.approx(math.sqrt(0.12 ** 2 + (0.002 / 0.051) ** 2 + 0.03 ** 2))
    assert bud["left_out"] == ["frequency_stiffness"]
    # the figure-eight study measures theta; no seeds: the noise is the base's cycle spread
    f8 = res["studies"]["figure8"]
    assert f8["component"] == "theta"
    # theta -0.66 against the base's -0.61 turns further in the base's direction: a positive effect
    assert rows_by_group(f8)["figure8.frequency.half"]["effect"] == pytest.approx(-0.66 / -0.61 - 1)
    assert f8["noise"]["from"] == "cycles"
    assert f8["noise"]["floor"] == pytest.approx(np.std([-0.60, -0.62], ddof=1) / math.sqrt(2) / 0.61)
    # the start-up line: the first cycle against the mean of the others
    assert c["base"]["first_cycle_vs_rest"] == pytest.approx((0.050 - 0.050) / 0.050, abs=1e-12)


def test_default_tolerance_and_the_outputs(tmp_path):
    out, runs = fake_campaign(tmp_path, VALUES)
    res = convergence.write_convergence(out)
    rows = rows_by_group(res["result"]["studies"]["circle"])
    assert rows["circle.stiffness.x2"]["verdict"].startswith("converged (size 3.9 % < 5 %")
    assert rows["circle.frequency.half"]["verdict"].startswith("NOT converged")
    with open(res["csv"], newline="") as fh:
        table = list(csv.DictReader(fh))
    assert tuple(table[0]) == convergence.CSV_COLUMNS
    assert len(table) == len(runs)  # every study run has its row: bases, seeds, factors
    by = {r["group"] + r["label"]: r for r in table}
    assert float(by["circle.frequency.halfcircle.frequency.half"]["effect"]) == pytest.approx(0.1, rel=1e-5)
    assert by["circle.basecircle.base"]["mean_constraint_force_z"] == "0.3"
    quarter = by["circle.frequency.quartercircle.frequency.quarter"]
    assert quarter["from_level"] == "circle.frequency.half"
    assert float(quarter["from_level_effect"]) == pytest.approx(0.05712 / 0.0561 - 1, rel=1e-5)
    doc = json.loads(Path(res["json"]).read_text())
    assert doc["studies"]["circle"]["noise"]["floor"] == pytest.approx(0.03349, abs=1e-4)
    for name in ("circle", "figure8"):
        assert Path(res["figures"][name]).stat().st_size > 5000
    lines = "\n".join(convergence.markdown_section(res["result"], out))
    assert lines.startswith("## Convergence")
    for r in runs:
        if r.group.split(".")[1] not in ("base", "seeds"):
            assert f"| {r.group} |" in lines
    assert "Error budget" in lines and "comparison/figures/convergence_circle.png" in lines
    assert ("- Step circle.frequency.half -> circle.frequency.quarter (common window 2 cycles): +1.82 %: "
            "converged") in lines
    assert "- Vertical: mean constraint force m g - F_z of the held robot from 0.3 to 0.3 N over 9 runs" in lines


def test_start_up_cycles_are_skipped_in_a_common_window(tmp_path):
    values = dict(VALUES)
    values["circle.base"] = per_cycle_x([0.040, 0.050, 0.052, 0.048])  # a start-up cycle
    values["circle.frequency.half"] = per_cycle_x([0.030, 0.055, 0.055, 0.070])
    text = FAKE.replace('set = {{ "gait.frequency" = 1.0 }}', 'set = {{ "gait.frequency" = 1.0, "gait.cycles" = 4 }}')
    out, _ = fake_campaign(tmp_path, values, skip=1, text=text)
    c = convergence.analyse(out)["studies"]["circle"]
    row = rows_by_group(c)["circle.frequency.half"]
    # both runs: cycles 1..3 (3 after the skip): base (0.050 + 0.052 + 0.048) / 3, factor (0.055 + 0.055 + 0.07) / 3
    assert row["cycles_used"] == 3 and row["base_value"] == pytest.approx(0.05)
    assert row["effect"] == pytest.approx(0.06 / 0.05 - 1)
    # the seed runs have 2 cycles: 1 after the skip; the base's window is its cycle 1 (0.050)
    assert c["noise"]["window_cycles"] == 1
    assert c["noise"]["seed_std_relative"] == pytest.approx(np.std([0.050, 0.053, 0.047, 0.050], ddof=1) / 0.05)
    assert c["base"]["first_cycle_vs_rest"] == pytest.approx(0.040 / 0.050 - 1)
    # the seeds have one clear cycle each: only the base's three clear cycles give the cycle noise
    assert c["noise"]["cycle_runs"] == [0] and c["noise"]["cycle_dof"] == 2
    assert c["noise"]["cycle_std_error_relative"] == pytest.approx(np.std([0.050, 0.052, 0.048], ddof=1) / 0.05)
    # the stiffness run has 2 cycles: 1 after the skip, against the base's cycle 1
    assert rows_by_group(c)["circle.stiffness.x2"]["effect"] == pytest.approx(0.053 / 0.050 - 1)


def test_a_run_of_start_up_cycles_only_is_compared_over_the_start_up_window(tmp_path):
    # the study's footprint run: one cycle (gait.cycles = skip), nothing after the start-up to compare; it is
    # compared with the base's first cycle, beside the spread of the base's and its seeds' first cycles
    values = dict(VALUES)
    values["circle.base"] = per_cycle_x([0.060, 0.050, 0.052, 0.048])
    values["circle.seeds bed.seed=1"] = per_cycle_x([0.063, 0.053])
    values["circle.seeds bed.seed=2"] = per_cycle_x([0.057, 0.047])
    values["circle.seeds bed.seed=3"] = per_cycle_x([0.060, 0.050])
    values["circle.stiffness.x2"] = per_cycle_x([0.066, 0.053])       # start-up +10 %, after it +6 %
    values["circle.footprint.x1.5"] = per_cycle_x([0.0618])           # start-up +3 %
    values["circle.depth_below.x1.5"] = per_cycle_x([0.0654])         # start-up +9 %
    text = FAKE + """
[[campaign.groups]]
name = "circle.footprint.x1.5"
set = {{ "bed.length" = 0.75, "gait.cycles" = 1 }}
[[campaign.groups]]
name = "circle.depth_below.x1.5"
set = {{ "bed.depth" = 0.15, "gait.cycles" = 1 }}
"""
    out, _ = fake_campaign(tmp_path, values, skip=1, text=text)
    result = convergence.analyse(out)
    c = result["studies"]["circle"]
    su = c["noise"]["startup"]
    startup_noise = np.std([0.060, 0.063, 0.057, 0.060], ddof=1) / 0.060   # 4.08 %: above the later window's
    assert su["window_cycles"] == 1 and su["std_relative"] == pytest.approx(startup_noise, rel=1e-9)
    assert c["noise"]["floor"] == pytest.approx(np.std([0.050, 0.053, 0.047, 0.050], ddof=1) / 0.05, rel=1e-9)
    rows = rows_by_group(c)
    foot, depth, stiff = rows["circle.footprint.x1.5"], rows["circle.depth_below.x1.5"], rows["circle.stiffness.x2"]
    assert foot["window"] == "start-up" and foot["cycles_used"] == 1 and foot["base_value"] == pytest.approx(0.060)
    assert foot["effect"] == pytest.approx(0.03) and foot["noise_floor"] == pytest.approx(startup_noise)
    assert foot["verdict"].startswith("converged") and foot["verdict"].endswith("(start-up window only)")
    # 9 %: above 5 % and above the start-up noise (4.1 %)
    assert depth["effect"] == pytest.approx(0.09) and depth["verdict"].startswith("NOT converged")
    # a run with both windows: its effect after the start-up, and the start-up's beside it
    assert stiff["window"] == "after start-up" and stiff["effect"] == pytest.approx(0.053 / 0.050 - 1)
    assert stiff["startup_effect"] == pytest.approx(0.066 / 0.060 - 1)
    assert "startup_effect" not in foot
    # in the budget (all those runs have), out of the combinations
    assert c["budget"]["per_factor"]["footprint"] == pytest.approx(0.03)
    assert "circle.footprint.x1.5" not in (rows["circle.frequency_stiffness.half_x2"].get("combines") or [])
    text = "\n".join(convergence.markdown_section(result, out))
    assert "| circle.footprint.x1.5 | bed.length: 0.5 -> 0.75 | 1 (start-up) | +3.00 % |" in text
    assert ("- Start-up window (the first cycle, the comparison of a run with no later cycle: "
            "circle.footprint.x1.5, circle.depth_below.x1.5): seed noise 4.08 % over 4 runs") in text
    assert "stiffness.x2 +10.00 % against +6.00 %" in text
    res = convergence.write_convergence(out)
    with open(res["csv"], newline="") as fh:
        table = {r["group"]: r for r in csv.DictReader(fh)}
    assert table["circle.footprint.x1.5"]["window"] == "start-up"
    assert float(table["circle.footprint.x1.5"]["noise_floor"]) == pytest.approx(startup_noise, rel=1e-5)
    assert float(table["circle.stiffness.x2"]["startup_effect"]) == pytest.approx(0.1, rel=1e-5)


def test_a_factor_split_in_two_gives_the_effect_of_what_the_split_run_adds(tmp_path):
    # the study's restitution: e = 0.9 settles a denser bed and dissipates less in the swim; the split run swims
    # with e = 0.9 in a bed settled with 0.5 (particles.settling_restitution)
    values = dict(VALUES)
    values["circle.restitution.e0.9"] = per_cycle_x([0.051 * 1.24] * 2)   # +24 %
    values["circle.restitution_motion.e0.9"] = per_cycle_x([0.051 * 1.05] * 2)   # +5 %
    text = FAKE + """
[[campaign.groups]]
name = "circle.restitution_motion.e0.9"
set = {{ "particles.restitution" = 0.9, "particles.settling_restitution" = 0.5 }}
"""
    out, _ = fake_campaign(tmp_path, values, text=text)
    result = convergence.analyse(out)
    c = result["studies"]["circle"]
    row = rows_by_group(c)["circle.restitution_motion.e0.9"]
    assert row["combines"] == ["circle.restitution.e0.9"] and np.isnan(row["interaction"])
    assert row["beyond"]["effect"] == pytest.approx(0.05 - 0.24, rel=1e-9)
    assert row["beyond"]["varies"] == "particles.settling_restitution: None -> 0.5"
    assert "restitution_motion" not in c["budget"]["per_factor"]  # a decomposition, not a factor of its own
    assert c["budget"]["per_factor"]["restitution"] == pytest.approx(0.24)
    text = "\n".join(convergence.markdown_section(result, out))
    assert ("- circle.restitution_motion.e0.9 (+5.00 %) against circle.restitution.e0.9 (+24.00 %): what it adds "
            "(particles.settling_restitution: None -> 0.5) changes x by -19.00 % of the base.") in text


def test_a_base_of_one_clear_cycle_gets_its_cycle_noise_from_longer_seed_runs(tmp_path):
    # the study's own case: a 2-cycle base (1 clear cycle after the start-up) beside 3-cycle seed runs
    values = dict(VALUES)
    values["circle.base"] = per_cycle_x([0.0989, 0.0902])
    values["circle.seeds bed.seed=1"] = per_cycle_x([0.0989, 0.0912, 0.0890])
    text = FAKE.replace('set = {{ "gait.cycles" = 4 }}', 'set = {{ "gait.cycles" = 2 }}')
    out, _ = fake_campaign(tmp_path, values, skip=1, text=text, missing=("circle.seeds bed.seed=2",
                                                                         "circle.seeds bed.seed=3"))
    nz = convergence.analyse(out)["studies"]["circle"]["noise"]
    assert nz["window_cycles"] == 1 and nz["cycle_runs"] == [1] and nz["cycle_dof"] == 1
    assert nz["cycle_std_error_relative"] == pytest.approx(abs(0.0912 - 0.0890) / math.sqrt(2) / 0.0902)
    assert nz["seed_std_relative"] == pytest.approx(abs(0.0912 - 0.0902) / math.sqrt(2) / 0.0902)
    assert nz["from"] == "cycles" and nz["floor"] == pytest.approx(nz["cycle_std_error_relative"])


def test_missing_runs_are_rows_without_effects(tmp_path):
    out, _ = fake_campaign(tmp_path, VALUES, missing=("circle.stiffness.x2", "circle.seeds bed.seed=3"))
    c = convergence.analyse(out)["studies"]["circle"]
    row = rows_by_group(c)["circle.stiffness.x2"]
    assert row["status"] == "no results" and row["verdict"] == "no data"
    assert len(c["seeds"]["values"]) == 3 and c["seeds"]["missing"] == [runs_index(out, "circle.seeds bed.seed=3")]
    # a combination whose part is missing: still left out of the budget, its interaction not known yet
    assert "frequency_stiffness" not in c["budget"]["per_factor"]
    combo = rows_by_group(c)["circle.frequency_stiffness.half_x2"]
    assert combo["combines"] == ["circle.frequency.half"] and np.isnan(combo["interaction"])


def runs_index(out, label):
    manifest = json.loads((out / "campaign.json").read_text())
    return next(e["index"] for e in manifest["runs"] if e["label"] == label)


def test_a_campaign_without_study_groups_has_no_convergence(tmp_path):
    text = FAKE.split("[[campaign.groups]]")[0] + """
[[campaign.groups]]
name = "circle"
[[campaign.groups]]
name = "figure8"
set = {{ "gait.name" = "figure8", "gait.amplitude" = 0.9 }}
"""
    out, _ = fake_campaign(tmp_path, {"circle": per_cycle_x([0.05]), "figure8": per_cycle_theta([-0.6])}, text=text)
    assert convergence.analyse(out) is None and convergence.write_convergence(out) is None
    assert not (out / "comparison" / "convergence.csv").exists()
    assert convergence.parse_group("circle") is None
    assert convergence.parse_group("circle.frequency.half") == ("circle", "factor", "frequency", "half")
    assert convergence.parse_group("circle.footprint.x1.5") == ("circle", "factor", "footprint", "x1.5")


# ------------------------------------------------------------------------------------- the shipped study config
EXPECTED = {  # group -> (its study's base group, the keys it varies against that base)
    "circle.base": ("circle.base", set()),
    "circle.frequency.double": ("circle.base", {"gait.frequency"}),
    "circle.frequency.half": ("circle.base", {"gait.frequency"}),
    "circle.seeds": ("circle.base", {"bed.seed"}),
    "circle.stiffness.x2": ("circle.base", {"particles.youngs_modulus"}),
    "circle.footprint.x1.5": ("circle.base", {"bed.length", "bed.width"}),
    "circle.depth_below.x1.5": ("circle.base", {"bed.depth"}),
    "figure8.base": ("figure8.base", set()),
    "figure8.frequency.half": ("figure8.base", {"gait.frequency"}),
    "figure8.seeds": ("figure8.base", {"bed.seed"}),
    "circle.dt.half": ("circle.base", {"run.dt"}),
    "circle.diameter.w6": ("circle.base", {"particles.diameter"}),
    "circle.frequency_stiffness.half_x2": ("circle.base", {"gait.frequency", "particles.youngs_modulus"}),
    "circle.restitution.e0.9": ("circle.base", {"particles.restitution"}),
    "circle.friction_law.mindlin": ("circle.base", {f"contact.{k}.tangential" for k in
                                                    ("particle_particle", "particle_wall", "particle_body")}),
    "circle.vertical.free": ("circle.base", {"robot.vertical"}),
    "circle.frequency_vertical.double_free": ("circle.base", {"gait.frequency", "robot.vertical"}),
    "circle.restitution_motion.e0.9": ("circle.base", {"particles.restitution", "particles.settling_restitution"}),
}

#: runs done before the base moved to 1 Hz (2026-12-19) that the study keeps: their digests must not change
KEPT = {"circle.base": "486a50ae72d53e22", "circle.frequency.double": "cf6185720a2a66d2",
        "circle.frequency.half": "e495495cfd93e0f9", "circle.frequency_vertical.double_free": "dcd01848f749d187"}


@pytest.fixture(scope="module")
def study():
    return load_campaign(STUDY)


def test_the_study_config_expands_to_its_runs_each_varying_one_factor(study):
    runs = study.runs()
    assert len(runs) == 22 and study.campaign.name == "validation_study"
    assert [g.name for g in study.campaign.groups] == list(EXPECTED)  # the order to run them
    counts = {}
    for r in runs:
        counts[r.group] = counts.get(r.group, 0) + 1
    assert counts["circle.seeds"] == counts["figure8.seeds"] == 3
    assert all(n == 1 for g, n in counts.items() if not g.endswith("seeds"))
    bases = {r.group: r.config.resolved() for r in runs if r.group.endswith(".base")}
    for r in runs:
        base_group, keys = EXPECTED[r.group]
        varied = convergence.varied_keys(r.config.resolved(), bases[base_group])
        assert set(varied) == keys, r.label()
    seeds = sorted(r.config.bed.seed for r in runs if r.group == "circle.seeds")
    assert seeds == [1, 2, 3] and bases["circle.base"]["bed"]["seed"] == 0
    assert {r.group: r.digest for r in runs if r.group in KEPT} == KEPT


def test_the_study_base_keeps_the_paper_robot_and_the_factors_their_sizes(study):
    runs = {r.group: r.config for r in study.runs()}
    base = runs["circle.base"]
    r = base.robot
    assert (r.link_length, r.link_width, r.link_height, r.burial_depth, r.friction) == (0.147, 0.028, 0.054,
                                                                                        0.055, 0.4)
    assert r.link_width / base.particles.diameter == pytest.approx(4.67, abs=0.01)
    assert base.gait.cycles == study.gait.cycles == 2 and runs["circle.seeds"].gait.cycles == 3
    assert base.gait.frequency == 1.0 and runs["figure8.base"].gait.frequency == 0.5
    assert (base.gait.name, base.gait.direction, base.gait.amplitude) == ("circle", "cw", 1.0)
    assert runs["figure8.base"].gait.name == "figure8" and runs["figure8.base"].gait.amplitude == 1.0
    f = base.gait.frequency
    assert runs["circle.frequency.half"].gait.frequency == f / 2
    assert runs["circle.frequency.double"].gait.frequency == 2 * f
    assert runs["figure8.frequency.half"].gait.frequency == runs["figure8.base"].gait.frequency / 2
    e = base.particles.youngs_modulus
    assert runs["circle.stiffness.x2"].particles.youngs_modulus == 2 * e
    assert runs["circle.footprint.x1.5"].bed.length == pytest.approx(1.5 * base.bed.length)
    assert runs["circle.footprint.x1.5"].bed.width == pytest.approx(1.5 * base.bed.width)
    below = base.bed.depth - r.burial_depth - r.link_height
    d = runs["circle.depth_below.x1.5"]
    assert d.bed.depth - r.burial_depth - r.link_height == pytest.approx(1.5 * below)
    assert r.link_width / runs["circle.diameter.w6"].particles.diameter == pytest.approx(6, abs=1e-3)
    assert (base.particles.restitution, runs["circle.restitution.e0.9"].particles.restitution) == (0.5, 0.9)
    assert runs["circle.vertical.free"].robot.vertical and not base.robot.vertical
    # the time step: exactly half the base's (the schedule fits whole steps in a period)
    cost = {g: convergence.run_cost(c) for g, c in runs.items()}
    assert cost["circle.dt.half"]["steps_per_cycle"] == 2 * cost["circle.base"]["steps_per_cycle"]
    assert cost["circle.dt.half"]["dt"] == pytest.approx(cost["circle.base"]["dt"] / 2, rel=1e-9)


def test_the_study_cost_is_what_its_comments_say(study):
    cost = convergence.campaign_cost(study)
    assert cost["total_particle_steps"] == pytest.approx(1.0e12, rel=0.03)
    assert cost["hours"] == pytest.approx(43.7, abs=0.3)
    assert cost["groups"]["circle.base"]["hours"] == pytest.approx(1.3, abs=0.05)
    assert cost["beds"] == 15
    text = STUDY.read_text()
    assert "about 44 hours on 2 cores" in text and "1.0e12 particle-steps" in text
    # the Mindlin run: the restitution run's particle-steps (same N, steps and an own bed) at HISTORY_LAW_COST
    mindlin, restitution = (cost["groups"][g] for g in ("circle.friction_law.mindlin", "circle.restitution.e0.9"))
    assert mindlin["particle_steps"] == pytest.approx(restitution["particle_steps"], rel=1e-9)
    assert mindlin["hours"] == pytest.approx(convergence.HISTORY_LAW_COST * restitution["hours"], rel=1e-9)


def test_drag_paper_link_config():
    from validation.config import load_config
    from validation.preflight import bed_particles
    cfg = load_config(ROOT / "configs" / "drag_paper_link.toml")
    r, p, d = cfg.robot, cfg.particles, cfg.drag
    assert (r.link_length, r.link_width, r.link_height, r.burial_depth) == (0.147, 0.028, 0.054, 0.055)
    assert (p.diameter, p.youngs_modulus, p.restitution, p.poisson_ratio, p.friction, r.friction) == \
        (0.006, 5e7, 0.5, 0.3, 0.1, 0.4)
    assert d.speeds == (0.04,) and d.angles_deg == (0.0, 45.0, 90.0) and d.travel == 0.04 and d.steady_start == 0.5
    assert cfg.bed.length >= 0.36 and cfg.bed.width >= 0.20 and cfg.bed.depth >= 0.14
    assert all(getattr(cfg.contact, k).tsuji_alpha == "polynomial"
               for k in ("particle_particle", "particle_wall", "particle_body"))
    assert 66e3 < bed_particles(cfg) < 68e3  # the comment's 66.8k spheres
    from validation.runs.drag import check_drag
    check_drag(cfg)  # no drag comes too close to a wall


def test_drag_wake_config_drags_back_through_the_wake_in_the_validation_bed():
    from validation.config import load_config
    from validation.runs.drag import check_drag
    cfg = load_config(ROOT / "configs" / "drag_wake.toml")
    assert cfg.drag.return_pass and cfg.drag.angles_deg == (0.0, 90.0) and cfg.drag.lengths_in_links == (1.0,)
    # the validation bed's medium: its settled bed is the calibration drags' (one bed key, one settling)
    assert convergence.bed_identity(cfg) == convergence.bed_identity(load_campaign(ROOT / "configs" /
                                                                                   "validation.toml"))
    check_drag(cfg)  # no drag (out or back) comes too close to a wall


def test_the_start_up_rule():
    # the first cycle 20 % low: skipped; the rest spread 2 % a cycle: 2 cycles suffice (0.02 / sqrt(2) < 2.5 %)
    d = convergence.startup_decision([0.040, 0.050, 0.051, 0.049])
    assert d["skip_cycles"] == 1 and d["first_vs_rest"] == pytest.approx(0.040 / 0.050 - 1)
    assert d["relative_spread"] == pytest.approx(np.std([0.050, 0.051, 0.049], ddof=1) / 0.050)
    assert (d["cycles_after_skip"], d["cycles"]) == (2, 3)
    # no start-up (within 5 % and 2 sd); a 6 % spread needs ceil((0.06 / 0.025)^2) = 6 cycles
    x = [0.050, 0.047, 0.053, 0.050]
    d = convergence.startup_decision(x)
    s = np.std(x, ddof=1) / np.mean(x)
    assert d["skip_cycles"] == 0 and d["cycles"] == math.ceil((s / 0.025) ** 2)
    # a first cycle only 3 % off but 3 sd of very steady later cycles: skipped
    assert convergence.startup_decision([0.0515, 0.0500, 0.0501, 0.0499])["skip_cycles"] == 1
    assert convergence.startup_decision([0.05, 0.05, 0.05])["skip_cycles"] == 0  # identical cycles
    with pytest.raises(ValueError, match="at least 3 cycles"):
        convergence.startup_decision([0.05, 0.05])


def test_the_study_base_can_run_alone_as_a_swim_into_its_campaign_folder(study):
    """results/validation/README.md runs the base with `sandswim swim configs/validation_study.toml`: the same run."""
    from validation.config import load_config
    alone = load_config(STUDY)
    assert alone.digest() == study.runs()[0].digest and study.runs()[0].group == "circle.base"


def test_the_validation_config_shares_the_study_base_runs(study):
    v = load_campaign(ROOT / "configs" / "validation.toml")
    runs = {r.group: r for r in v.runs()}
    assert len(runs) == 7 and v.campaign.law == "calibrate" and v.drag.lengths_in_links == (1.0, 2.0)
    s = {r.group: r.digest for r in study.runs()}
    assert runs["circle_1.0"].digest == s["circle.base"] and runs["figure8_1.0"].digest == s["figure8.base"]
    amps = sorted(r.config.gait.amplitude for r in runs.values() if r.config.gait.name == "circle")
    assert amps == [0.5, 1.0, 1.5, 2.0]
    assert sorted(r.config.gait.amplitude for r in runs.values() if r.config.gait.name == "figure8") == [0.5, 1.0]
    # its header's table is the committed study's: each factor's effect as convergence.csv has it
    text = (ROOT / "configs" / "validation.toml").read_text()
    assert "PROVISIONAL" not in text
    with open(ROOT / "results" / "validation" / "study" / "comparison" / "convergence.csv", newline="") as fh:
        effects = {r["group"]: 100 * float(r["effect"]) for r in csv.DictReader(fh) if r["effect"]}
    said = {"circle.frequency.double": "+15.5 %", "circle.frequency.half": "+0.08 %",
            "circle.stiffness.x2": "+2.96 %", "circle.footprint.x1.5": "-1.73 %",
            "circle.depth_below.x1.5": "-1.00 %", "circle.restitution.e0.9": "+23.9 %",
            "circle.frequency_vertical.double_free": "+12.1 %"}
    for group, value in said.items():
        assert value in text, group
        assert effects[group] == pytest.approx(float(value.split()[0]), abs=0.06), group


def test_cycles_near_a_wall_are_left_out_with_every_later_one(tmp_path):
    walls = {label: [30.0] * len(v) for label, v in VALUES.items()}
    walls["circle.base"] = [20.0, 12.0, 4.9, 30.0]        # cycle 3 within 5 diameters: cycles 3 and 4 are cut
    walls["circle.stiffness.x2"] = [4.0, 30.0]             # no clear cycle at all
    del walls["circle.restitution.e0.9"]                   # not recorded: kept whole, and said
    out, _ = fake_campaign(tmp_path, VALUES, walls=walls)
    result = convergence.analyse(out)
    assert result["wall_clearance"] == 5.0  # the config's default
    c = result["studies"]["circle"]
    assert c["base"]["per_cycle"] == BASE[:2] and c["base"]["mean"] == pytest.approx(0.051)
    assert c["base"]["startup"] is None  # 2 clear cycles: too few for the start-up test
    rows = rows_by_group(c)
    assert rows["circle.stiffness.x2"]["status"] == "wall-limited" and np.isnan(rows["circle.stiffness.x2"]["effect"])
    assert rows["circle.frequency.half"]["effect"] == pytest.approx(0.0561 / 0.051 - 1)
    assert c["wall_cut"] == {"circle.base": [2, 4], "circle.stiffness.x2": [0, 2]}
    assert c["wall_unknown"] == ["circle.restitution.e0.9"]
    text = "\n".join(convergence.markdown_section(result, out))
    assert "circle.base keeps 2 of 4; circle.stiffness.x2 keeps 0 of 2" in text
    assert "not recorded (kept whole): circle.restitution.e0.9" in text
    # a base with no clear cycle: the study says so instead of comparing
    walls["circle.base"] = [3.0, 30.0, 30.0, 30.0]
    (tmp_path / "b").mkdir()
    out2, _ = fake_campaign(tmp_path / "b", VALUES, walls=walls)
    c2 = convergence.analyse(out2)["studies"]["circle"]
    assert c2["base"] is None and "cycle 1 of 4: no clear cycle" in c2["note"]
    assert "no clear cycle" in "\n".join(convergence.markdown_section(convergence.analyse(out2), out2))


def test_the_cost_command_takes_overrides(capsys):
    assert convergence.main(["cost", str(STUDY), "--json"]) == 0
    two = json.loads(capsys.readouterr().out)
    more = f"gait.cycles={load_campaign(STUDY).gait.cycles + 1}"
    assert convergence.main(["cost", str(STUDY), "--json", "--set", more]) == 0
    three = json.loads(capsys.readouterr().out)
    rows2, rows3 = {r["label"]: r for r in two["rows"]}, {r["label"]: r for r in three["rows"]}
    assert rows3["circle.frequency.double"] == rows2["circle.frequency.double"]  # it sets its own 4 cycles
    base = "circle.base"
    assert rows3[base]["particle_steps"] - rows2[base]["particle_steps"] == \
        rows2[base]["n_particles"] * rows2[base]["steps_per_cycle"]  # one more cycle


def test_the_cycles_of_an_unfinished_run_come_from_its_checkpoint(tmp_path, capsys):
    """A run stopped part-way (a session's end) shows its whole cycles from its checkpoint's record: a pose
    moving along its own heading at speed u while turning at a steady rate w gives, in each cycle's starting
    frame, the closed-form arc (sin(wT) u/w, (1 - cos(wT)) u/w, wT) per cycle; the cycle not yet ended is left
    out. Once finished, summary.json's cycles are the answer."""
    from dem.checkpoint import write_checkpoint
    from validation.config import load_config, parse_overrides
    from validation.runs.swim import swim_model_and_schedule

    cfg = load_config(ROOT / "configs" / "ci_small.toml", parse_overrides(["gait.cycles=3"]))
    _, schedule = swim_model_and_schedule(cfg)
    out = tmp_path / "runs" / cfg.digest()
    out.mkdir(parents=True)
    (out / "config.json").write_text(json.dumps(cfg.resolved()))
    u, w = 0.02, 0.4
    steps = np.arange(0, schedule.cycle_start(2) + schedule.steps_per_cycle // 2, 7)  # 2.5 cycles + the ramp
    steps = np.union1d(steps, [schedule.cycle_start(k) for k in range(3)])        # the record has cycle starts
    t = steps * schedule.dt
    pose = np.stack([np.sin(w * t) * u / w, (1 - np.cos(w * t)) * u / w, w * t], 1)
    write_checkpoint(out / "checkpoint.h5", {"x": np.zeros((1, 3))}, step=int(steps[-1]), time=float(t[-1]),
                     extra_state={"record": {"step": steps, "pose": pose}})
    period = schedule.steps_per_cycle * schedule.dt
    bl = 3 * cfg.robot.link_length
    arc = [np.sin(w * period) * u / w / bl, (1 - np.cos(w * period)) * u / w / bl, w * period]
    assert convergence.main(["cycles", str(out), "--skip", "1"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["finished"] is False and shown["step"] == steps[-1] and shown["cycles"] == 3
    np.testing.assert_allclose(shown["per_cycle"], [arc, arc], rtol=1e-9, atol=1e-12)
    assert shown["mean_after_skip"] == pytest.approx(arc[0], rel=1e-9)
    (out / "summary.json").write_text(json.dumps({"config_digest": cfg.digest(), "finished": True,
                                                  "per_cycle": [[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]]}))
    assert convergence.main(["cycles", str(out)]) == 0  # no campaign.json above it: skip 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["finished"] is True and shown["x"] == [0.1, 0.2, 0.3]
    assert shown["mean_after_skip"] == pytest.approx(0.2)


def test_a_ladder_only_chains_levels_on_the_same_side_of_the_base(tmp_path):
    """Frequency x 2, x 1/2 and x 1/4 about a 1 Hz base: x 1/4 is compared with x 1/2 (the step that says whether
    x 1/2 has converged), x 2 and x 1/2 only with the base."""
    head = FAKE[:FAKE.index("[[campaign.groups]]")]
    text = head + """
[[campaign.groups]]
name = "circle.base"
set = {{ "gait.frequency" = 1.0 }}
[[campaign.groups]]
name = "circle.frequency.double"
set = {{ "gait.frequency" = 2.0 }}
[[campaign.groups]]
name = "circle.frequency.half"
set = {{ "gait.frequency" = 0.5 }}
[[campaign.groups]]
name = "circle.frequency.quarter"
set = {{ "gait.frequency" = 0.25 }}
"""
    values = {"circle.base": per_cycle_x([0.09, 0.09]), "circle.frequency.double": per_cycle_x([0.104, 0.104]),
              "circle.frequency.half": per_cycle_x([0.081, 0.081]),
              "circle.frequency.quarter": per_cycle_x([0.080, 0.080])}
    out, _ = fake_campaign(tmp_path, values, text=text)
    rows = rows_by_group(convergence.analyse(out)["studies"]["circle"])
    assert rows["circle.frequency.half"]["effect"] == pytest.approx(-0.1)
    assert "from_level" not in rows["circle.frequency.half"] and "from_level" not in rows["circle.frequency.double"]
    step = rows["circle.frequency.quarter"]["from_level"]
    assert step["group"] == "circle.frequency.half" and step["effect"] == pytest.approx(0.080 / 0.081 - 1)
    assert step["verdict"].startswith("converged")
