"""Results in the repo (issue 11 item 5; results/validation/README.md): ``sandswim campaign report`` regenerates a
campaign's report from the committed kinds of files alone, in another folder; a convergence study gets its
section, a campaign without study groups none.

The campaign is a fake one (tests/campaign_fakes.kinematic_run: runs that record nonlinear RFT's own motion, with
swim.h5, summary.json and config.json as real runs write them)."""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import campaign_fakes
from validation.campaign import run_campaign
from validation.config import SwimConfig, load_campaign

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "results" / "validation" / "README.md"

#: what a session commits from a campaign folder (the globs of results/validation/README.md)
COMMITTED = ("PROVENANCE.md", "campaign.json", "report.md", "runs/*/summary.json", "runs/*/config.json", "runs/*/swim.h5",
             "comparison/summary.csv", "comparison/contrast.csv", "comparison/comparison.h5",
             "comparison/convergence.csv", "comparison/convergence.json", "comparison/build_up.csv",
             "comparison/figures/*.png",
             "comparison/swims/*/path.png", "calibration/*/drag_summary.json", "calibration/*/drag_law.json",
             "calibration/*/drag_law_v2.json", "calibration/*/drag_law_tabulated.json", "calibration/*/drag_law.png",
             "calibration/*/parts/*.npz", "calibration/*/parts/*.json")
#: never committed (results/validation/.gitignore)
NEVER = ("checkpoint.h5", "snapshots.h5", "run.lock", "slice.gif", "slice.mp4", "drag.h5", "error.txt")

SMALL = """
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
[gait]
frequency = 2.0
cycles = 2
[campaign.prediction]
grid = [-2.5, 2.5, 13]
directions = 8
steps = 120
curve_points = 5
"""

STUDY = SMALL + """
[campaign]
name = "results_study"
law = "rft"
[campaign.convergence]
skip_cycles = 1
[[campaign.groups]]
name = "circle.base"
set = { "gait.cycles" = 3 }
[[campaign.groups]]
name = "circle.seeds"
sweeps = { "bed.seed" = [1] }
[[campaign.groups]]
name = "circle.frequency.half"
set = { "gait.frequency" = 1.0 }
[[campaign.groups]]
name = "figure8.base"
set = { "gait.name" = "figure8", "gait.amplitude" = 0.9 }
"""

PLAIN = SMALL + """
[campaign]
name = "results_plain"
law = "rft"
[[campaign.groups]]
name = "circle"
"""


def committed_copy(out: Path, dest: Path) -> list[str]:
    """Copy only the committed kinds of files of campaign folder ``out`` to ``dest``; their relative paths."""
    kept = []
    for pattern in COMMITTED:
        for path in sorted(out.glob(pattern)):
            rel = path.relative_to(out)
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest / rel)
            kept.append(str(rel))
    return kept


def run_fake(tmp_path, text, name):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(text)
    campaign = load_campaign(cfg)
    out = tmp_path / name
    run_campaign(campaign, out, workers=2, run_function=campaign_fakes.kinematic_run, progress=False,
                 source=f"{name}.toml")
    return campaign, out


def report_cli(folder: Path):
    return subprocess.run([sys.executable, "-m", "validation.cli", "campaign", "report", str(folder)],
                          capture_output=True, text=True, timeout=300, cwd=folder.parent)


def test_the_report_regenerates_from_the_committed_files_alone(tmp_path):
    campaign, out = run_fake(tmp_path, STUDY, "study")
    original = (out / "report.md").read_text()
    assert "## Convergence" in original and (out / "comparison" / "convergence.csv").exists()
    # things that are never committed, as a real campaign folder has them
    run0 = out / "runs" / campaign.runs()[0].digest
    for name in ("checkpoint.h5", "snapshots.h5", "error.txt"):
        (run0 / name).write_text("not committed")
    dest = tmp_path / "elsewhere" / "results_study"
    kept = committed_copy(out, dest)
    shutil.rmtree(out)  # nothing may refer back to the original folder
    assert not any(Path(k).name in NEVER for k in kept)
    for run in campaign.runs():
        for name in ("summary.json", "config.json", "swim.h5"):
            assert f"runs/{run.digest}/{name}" in kept
    # the derived files go too: the report must rebuild them
    (dest / "report.md").unlink()
    for p in ("comparison/summary.csv", "comparison/comparison.h5", "comparison/convergence.csv",
              "comparison/convergence.json"):
        (dest / p).unlink()
    shutil.rmtree(dest / "comparison" / "figures")
    r = report_cli(dest)
    assert r.returncode == 0, r.stderr
    report = (dest / "report.md").read_text()
    for run in campaign.runs():
        assert run.label() in report and run.digest in (dest / "comparison" / "summary.csv").read_text()
    assert "## Convergence" in report and "### Study `circle`" in report and "### Study `figure8`" in report
    assert "| circle.frequency.half |" in report
    for rel in ("comparison/convergence.csv", "comparison/convergence.json",
                "comparison/figures/convergence_circle.png"):
        assert (dest / rel).exists(), rel
    from validation.analysis.convergence import analyse
    from validation.analysis.report import write_report
    page = write_report(dest, [], "html", convergence=analyse(dest)).read_text()
    assert "<h2>Convergence</h2>" in page and "circle.frequency.half" in page
    # the start-up rule on the committed base run folder (3 cycles)
    base_dir = dest / "runs" / campaign.runs()[0].digest
    r = subprocess.run([sys.executable, "-m", "validation.analysis.convergence", "startup", str(base_dir)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["component"] == "x" and json.loads(r.stdout)["cycles"] >= 2
    # the same numbers as before the move (the swims' notes may differ: no snapshots, no animations)
    conv = json.loads((dest / "comparison" / "convergence.json").read_text())
    assert conv["skip_cycles"] == 1
    assert conv["studies"]["circle"]["base"]["cycles"] == 3
    assert report.split("## Convergence")[1].split("## Campaign config")[0].split("## Swims")[0] == \
        original.split("## Convergence")[1].split("## Campaign config")[0].split("## Swims")[0]


def test_a_campaign_without_study_groups_has_no_convergence_section(tmp_path):
    _, out = run_fake(tmp_path, PLAIN, "plain")
    assert "## Convergence" not in (out / "report.md").read_text()
    assert not (out / "comparison" / "convergence.csv").exists()


def test_a_calibrated_campaign_regenerates_after_a_move(tmp_path):
    # the manifest records the calibration's law relative to the campaign folder (runner: recorded_path)
    text = PLAIN.replace('law = "rft"', 'law = "calibrate"').replace('name = "results_plain"',
                                                                   'name = "results_cal"')
    cfg = tmp_path / "cal.toml"
    cfg.write_text(text)
    out = tmp_path / "cal"
    run_campaign(load_campaign(cfg), out, run_function=campaign_fakes.kinematic_run,
                 calibration_function=campaign_fakes.fake_drag, progress=False, source="cal.toml")
    dest = tmp_path / "elsewhere" / "cal"
    committed_copy(out, dest)
    shutil.rmtree(out)
    r = report_cli(dest)
    assert r.returncode == 0, r.stderr


def test_a_law_file_as_campaign_law_is_recorded_relative_and_regenerates_after_a_move(tmp_path):
    """campaign.law a law file beside the campaign folder (as the study names the comparison's calibration): the
    manifest holds no absolute path, and the folder moved together with the law still reports against that law."""
    laws = tmp_path / "laws"
    laws.mkdir()
    shutil.copy2(ROOT / "results" / "validation" / "drag_paper_link" / "drag_law_v2.json", laws / "law.json")
    text = PLAIN.replace('law = "rft"', 'law = "laws/law.json"').replace('name = "results_plain"',
                                                                      'name = "results_lawfile"')
    _, out = run_fake(tmp_path, text, "lawfile")
    manifest = (out / "campaign.json").read_text()
    assert str(tmp_path) not in manifest
    assert json.loads(manifest)["config"]["campaign"]["law"] == json.loads(manifest)["law"] == "../laws/law.json"
    dest = tmp_path / "elsewhere" / "lawfile"
    committed_copy(out, dest)
    shutil.copytree(laws, tmp_path / "elsewhere" / "laws")
    shutil.rmtree(out)
    shutil.rmtree(laws)
    r = report_cli(dest)
    assert r.returncode == 0, r.stderr
    assert "law.json" in (dest / "report.md").read_text()  # the comparison law the report names


def test_the_readme_lists_what_is_committed_and_the_ignore_file_what_is_not():
    text = README.read_text()
    for pattern in COMMITTED:
        assert pattern in text, pattern
    for name in NEVER:
        assert f"`{name}`" in text, name
    if not ((ROOT / ".git").exists() and shutil.which("git")):
        pytest.skip("not a git checkout")
    for name in ("study/runs/abc/checkpoint.h5", "study/runs/abc/snapshots.h5", "study/runs/abc/run.lock",
                 "study/comparison/swims/abc/slice.gif", "study/comparison/swims/abc/slice.mp4",
                 "study/runs/abc/error.txt", "drag_paper_link/drag.h5"):
        r = subprocess.run(["git", "check-ignore", "-q", f"results/validation/{name}"], cwd=ROOT)
        assert r.returncode == 0, f"{name} is not ignored"
    for pattern in COMMITTED:
        name = "study/" + pattern.replace("*", "abc")
        r = subprocess.run(["git", "check-ignore", "-q", f"results/validation/{name}"], cwd=ROOT)
        assert r.returncode == 1, f"{name} is ignored"


@pytest.mark.skipif(not ((ROOT / ".git").exists() and shutil.which("git") and shutil.which("setsid")),
                    reason="needs a git checkout and setsid")
def test_continue_script_runs_the_steps_in_order_from_a_snapshot(tmp_path):
    """results/validation/continue.sh (DRY_RUN): the named steps in order, the base run's digest, the snapshot of
    HEAD, its commit in the log; an unknown step is refused before anything starts."""
    import time

    script = ROOT / "results" / "validation" / "continue.sh"
    env = dict(os.environ, DRY_RUN="1", SANDSWIM_SNAPSHOTS=str(tmp_path / "snap"), SANDSWIM_LOGS=str(tmp_path / "logs"),
               THREADS="1", WORKERS="2")
    bad = subprocess.run(["bash", str(script), "base", "nonsense"], env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and "nonsense" in bad.stderr and not (tmp_path / "logs").exists()
    r = subprocess.run(["bash", str(script), "base", "drag_wake", "study", "calibration", "validation:2"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for _ in range(300):
        logs = list((tmp_path / "logs").glob("*.log"))
        if logs and "== validation:2 ended" in logs[0].read_text():
            break
        time.sleep(0.1)
    text = logs[0].read_text()
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    base = next(r.digest for r in load_campaign(ROOT / "configs" / "validation_study.toml").runs()
                if r.group == "circle.base")
    assert f"commit {head}" in text and (tmp_path / "snap" / head / "dem" / "step.py").exists()
    assert text.index("== base") < text.index("== drag_wake") < text.index("== study")
    assert (f"drag configs/drag_wake.toml --set run.threads=1 --set run.keep_awake=true --out "
            f"{ROOT}/results/validation/drag_wake") in text
    assert (f"swim configs/validation_study.toml --set run.threads=1 --set run.keep_awake=true --out "
            f"{ROOT}/results/validation/study/runs/{base}") in text
    assert "campaign run configs/validation_study.toml --set run.threads=1 --set run.keep_awake=true --workers 2" in text
    assert "threads 1 (single runs 1), workers 2, keep_awake true" in text
    # the comparison campaign's calibration alone, into the folder the campaign gives it (its drag digest)
    calibration = SwimConfig.model_validate(load_campaign(ROOT / "configs" / "validation.toml").resolved()).drag_digest()
    assert (f"drag configs/validation.toml --set run.threads=1 --set run.keep_awake=true --out "
            f"{ROOT}/results/validation/validation/calibration/{calibration}") in text
    assert "validation run 2 alone (configs/validation.toml), 1 threads" in text  # one comparison gait alone


def test_committed_json_results_hold_no_machine_paths():
    """A committed summary reads the same in every checkout: no JSON under results/ names an absolute path, and a
    drag summary's "files" name files beside it (committed, or kinds that are never committed)."""
    def strings(x):
        if isinstance(x, dict):
            for v in x.values():
                yield from strings(v)
        elif isinstance(x, list):
            for v in x:
                yield from strings(v)
        elif isinstance(x, str):
            yield x

    if (ROOT / ".git").exists() and shutil.which("git"):  # the committed ones, not a running campaign's folders
        listed = subprocess.run(["git", "ls-files", "results/*.json"], cwd=ROOT, capture_output=True, text=True)
        found = [ROOT / name for name in listed.stdout.split()]
    else:
        found = sorted((ROOT / "results").rglob("*.json"))
    assert found, "no JSON under results/"
    for path in found:
        doc = json.loads(path.read_text())
        absolute = [s for s in strings(doc) if s.startswith(("/work/", "/home/", "/tmp/", "/root/"))]
        assert not absolute, f"{path.relative_to(ROOT)} holds machine paths: {absolute[:3]}"
    for path in (p for p in found if p.name == "drag_summary.json"):
        for name in json.loads(path.read_text())["files"].values():
            assert (path.parent / name).is_file() or name in NEVER, f"{path.relative_to(ROOT)}: {name}"


def test_build_up_study_predicts_every_finished_run_and_plain_rft_is_the_comparisons(tmp_path):
    """validation.analysis.build_up_study on a compared campaign: one row per finished run; its plain RFT (s0 = 0,
    time-stepped, midpoint quadrature) is the comparison's nonlinear RFT (batched, exact quadrature) to the
    discretisation, and the kinematic runs' DEM / RFT is 1; the report then says what the table holds."""
    from validation.analysis import build_up_study as study

    campaign, out = run_fake(tmp_path, PLAIN, "plain")
    cal = out / "calibration" / "d1"
    cal.mkdir(parents=True)
    (cal / "drag_summary.json").write_text(json.dumps({
        "law_speed": 0.04, "setup": [{"length_factor": 1.0}], "per_speed": [{"speed": 0.04}],
        "mobilization": {"fractions": [0.5, 0.9], "travel": [[[[0.001, 0.004], [0.002, 0.009]]]]}}))
    rows = study.compute(out, steps=40, elements_per_link=20, cycles=2, log=lambda *a: None)
    assert len(rows) == len(campaign.runs()) and all(r["unconverged"] == 0 for r in rows)
    summary = {r["label"]: r for r in csv.DictReader((out / "comparison" / "summary.csv").open())}
    for r in rows:
        assert r["rft_plain"] == pytest.approx(float(summary[r["label"]]["rft_x"]), rel=0.03)
        assert float(r["dem_over_rft"]) == pytest.approx(1.0, rel=1e-3)
        assert 0.5 < r["build_up_over_plain_low"] < 1.5 and 0.5 < r["build_up_over_plain_high"] < 1.5
    study.write(out, rows)
    assert subprocess.run([sys.executable, "-m", "validation.cli", "campaign", "report", str(out)],
                          capture_output=True, text=True, timeout=300).returncode == 0
    assert "force build-up over travel" in (out / "report.md").read_text()
    with pytest.raises(ValueError, match="steps must be an even number"):
        study.compute(out, steps=15)
    # a summary.csv written before a run finished (a refresh without a report) must not leave that run out silently
    path = out / "comparison" / "summary.csv"
    table = list(csv.DictReader(path.open()))
    table[0]["status"] = "pending"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    label = table[0]["label"]
    with pytest.raises(ValueError, match=f"lacks the finished run\\(s\\) {label}; run `sandswim campaign report"):
        study.compute(out, steps=40, elements_per_link=20, cycles=2, log=lambda *a: None)
