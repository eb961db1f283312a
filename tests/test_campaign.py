"""Campaigns: sweep expansion and validation, run folders by digest, skip/resume, locking, dask, comparisons and
reports (with fake runs in spawned processes), and one end-to-end ci_small campaign on the real engine."""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import campaign_fakes
from validation.campaign import run_campaign, run_dir
from validation.analysis.compare import SUMMARY_COLUMNS, read_summary_csv
from validation.config import ConfigError, load_campaign, load_config, parse_overrides

ROOT = Path(__file__).resolve().parents[1]
CI_SMALL = ROOT / "configs" / "ci_small.toml"
FAST_PREDICTION = """
[campaign.prediction]
grid = [-2.5, 2.5, 13]
directions = 8
steps = 120
curve_points = 5
"""


def write(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def campaign(tmp_path, body, name="t"):
    return load_campaign(write(tmp_path, f'[campaign]\nname = "{name}"\n{body}\n{FAST_PREDICTION}'))


# ------------------------------------------------------------------------------------------- configs
def test_sweeps_expand_as_a_cartesian_product_per_group(tmp_path):
    c = campaign(tmp_path, """
sweeps = { "gait.direction" = ["cw", "ccw"] }
[[campaign.groups]]
name = "circles"
sweeps = { gait.amplitude = { start = 0.5, stop = 1.0, num = 3 } }
[[campaign.groups]]
name = "f8"
set = { gait = { name = "figure8" }, "gait.frequency" = 0.17 }
""")
    runs = c.runs()
    assert [r.group for r in runs] == ["circles"] * 6 + ["f8"] * 2
    circles = [(r.config.gait.direction, r.config.gait.amplitude) for r in runs[:6]]
    assert circles == [(d, a) for d in ("cw", "ccw") for a in (0.5, 0.75, 1.0)]
    assert all(r.config.gait.name == "figure8" and r.config.gait.frequency == 0.17 for r in runs[6:])
    assert len({r.digest for r in runs}) == 8
    assert runs[0].values == {"gait.direction": "cw", "gait.amplitude": 0.5}
    assert runs[0].config.campaign is None  # a run's config has no [campaign] table


def test_every_campaign_problem_is_reported_at_once_with_key_paths(tmp_path):
    path = write(tmp_path, """
[bed]
lenght = 1.0
[campaign]
name = "bad"
colour = "red"
law = "no-such-law"
[campaign.sweeps]
"gait.amplitud" = [1.0]
"robot.friction" = 0.3
"gait.frequency" = { start = 1.0, stop = 2.0, num = 0 }
"gait.amplitude" = [0.5, 3.0]
"robot.burial_depth" = [0.055, 0.2]
""")
    with pytest.raises(ConfigError) as err:
        load_campaign(path)
    problems = err.value.problems
    text = "\n".join(problems)
    for expected in ("bed.lenght: unknown key", "campaign.colour: unknown key", "campaign.law:",
                     "campaign.sweeps.gait.amplitud: unknown key 'amplitud' of [gait]",
                     "campaign.sweeps.robot.friction: expected a list",
                     "campaign.sweeps.gait.frequency.num"):
        assert expected in text, expected
    assert len(problems) == 6  # the bad frequency range leaves no runs to check


def test_each_expanded_run_is_checked_and_named(tmp_path):
    path = write(tmp_path, """
[campaign]
sweeps = { "gait.amplitude" = [0.5, 3.0], "robot.burial_depth" = [0.055, 0.2] }
""")
    with pytest.raises(ConfigError) as err:
        load_campaign(path)
    problems = err.value.problems
    assert any(p.startswith("campaign run 1 (gait.amplitude=0.5 robot.burial_depth=0.2): robot.burial_depth")
               for p in problems)
    assert any(p.startswith("campaign run 2 (gait.amplitude=3.0 robot.burial_depth=0.055): gait.amplitude")
               for p in problems)
    assert not any(p.startswith("campaign run 0") for p in problems)


def test_campaign_files_still_work_with_swim_and_share_its_digest():
    plain = load_config(CI_SMALL, parse_overrides(["gait.ramp_cycles=0.1"]))
    assert plain.campaign is not None and plain.campaign.name == "ci_small"
    circle = load_campaign(CI_SMALL).runs()[0]
    assert circle.digest == plain.digest()  # the [campaign] table is not part of a run's digest
    assert "campaign" not in plain.resolved()


def test_shipped_campaigns_are_valid():
    sizes = {"ci_small": 2, "quickstart": 1, "stiffness_check": 2, "paper": 13}
    for name, n in sizes.items():
        c = load_campaign(ROOT / "configs" / f"{name}.toml")
        assert c.campaign.name == name and len(c.runs()) == n
    paper = load_campaign(ROOT / "configs" / "paper.toml")
    assert paper.campaign.law == "calibrate"
    from validation.runs.medium import bed_spec
    assert 4e5 < bed_spec(paper).n_particles < 6e5  # the paper's bed: about 5e5 spheres


def test_law_files_are_found_beside_the_config(tmp_path):
    from rft_model.laws import preset, write_law
    write_law(preset("glass-3mm"), tmp_path / "mylaw.json")
    c = campaign(tmp_path, 'law = "mylaw.json"')
    assert Path(c.campaign.law) == (tmp_path / "mylaw.json").resolve()


# ------------------------------------------------------------------------------------------- the runner
def calls(d):
    path = Path(d) / "calls.txt"
    return path.read_text().split("\n")[:-1] if path.exists() else []


def test_runs_live_in_folders_named_by_digest_with_their_config(tmp_path):
    c = campaign(tmp_path, 'sweeps = { "gait.amplitude" = [0.5, 1.0] }')
    out = tmp_path / "out"
    result = run_campaign(c, out, workers=2, run_function=campaign_fakes.trivial_run, progress=False,
                          compare=False)
    assert [r["status"] for r in result["runs"]] == ["finished", "finished"]
    for run in c.runs():
        d = run_dir(out, run)
        assert d == out / "runs" / run.config.digest()
        assert json.loads((d / "config.json").read_text()) == run.config.resolved()
        pid = int(calls(d)[0].split()[0])
        assert pid != os.getpid()  # each run in its own (spawned) process
    pids = {calls(run_dir(out, r))[0].split()[0] for r in c.runs()}
    assert len(pids) == 2
    manifest = json.loads((out / "campaign.json").read_text())
    assert [r["digest"] for r in manifest["runs"]] == [r.digest for r in c.runs()]


def test_finished_runs_are_skipped_and_interrupted_ones_resume(tmp_path):
    c = campaign(tmp_path, 'sweeps = { "gait.amplitude" = [0.5, 1.0] }')
    out = tmp_path / "out"
    killed = run_dir(out, c.runs()[1])
    killed.mkdir(parents=True)
    (killed / "interrupt").touch()
    first = run_campaign(c, out, run_function=campaign_fakes.trivial_run, progress=False, compare=False)
    assert first["runs"][0]["status"] == "finished"
    assert first["runs"][1]["status"] == "failed" and "exit code 9" in first["runs"][1]["error"]
    assert first["failed"] == [1] and (killed / "checkpoint.h5").exists()
    second = run_campaign(c, out, run_function=campaign_fakes.trivial_run, progress=False, compare=False)
    assert [r["status"] for r in second["runs"]] == ["skipped", "finished"]
    assert second["runs"][1]["summary"]["resumed"] is True and not (killed / "checkpoint.h5").exists()
    assert len(calls(run_dir(out, c.runs()[0]))) == 1  # never run again
    assert len(calls(killed)) == 2  # killed once, resumed once


def test_a_failing_run_does_not_stop_the_others(tmp_path):
    c = campaign(tmp_path, 'sweeps = { "gait.amplitude" = [0.5, 1.0] }')
    result = run_campaign(c, tmp_path / "out", run_function=campaign_fakes.failing_run, progress=False,
                          compare=False)
    assert result["failed"] == [0, 1]
    assert all("this run always fails" in r["error"] for r in result["runs"])
    assert "RuntimeError" in (run_dir(tmp_path / "out", c.runs()[0]) / "error.txt").read_text()


def test_two_campaigns_on_one_folder_never_run_a_run_twice_or_at_once(tmp_path, monkeypatch):
    monkeypatch.setenv("FAKE_SLEEP", "1.0")
    c = campaign(tmp_path, 'sweeps = { "gait.amplitude" = [0.4, 0.8] }')
    out = tmp_path / "out"
    results = []

    def go():
        results.append(run_campaign(c, out, workers=2, run_function=campaign_fakes.trivial_run, progress=False,
                                    compare=False))

    threads = [threading.Thread(target=go) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    statuses = sorted(r["status"] for res in results for r in res["runs"])
    assert statuses == ["finished"] * 2 + ["skipped"] * 2  # each run done once, by one of the two campaigns
    # (whether one waited for the other's lock depends on timing: test_the_lock_excludes_another_process checks it)
    for run in c.runs():
        log = calls(run_dir(out, run))
        assert len(log) == 1  # ran exactly once: the other campaign waited for the lock, then skipped it


def test_the_lock_excludes_another_process(tmp_path):
    lock = tmp_path / "run.lock"
    code = ("import sys, time; from validation.campaign.runner import run_lock\n"
            "with run_lock(sys.argv[1]) as waited:\n    print('got', waited, flush=True); time.sleep(2)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(lock)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "got False"
    from validation.campaign.runner import run_lock
    t0 = time.perf_counter()
    with run_lock(lock) as waited:
        assert waited and time.perf_counter() - t0 > 0.5
    holder.wait(timeout=30)


def test_dask_executor_on_a_local_cluster(tmp_path):
    pytest.importorskip("distributed")
    c = campaign(tmp_path, 'sweeps = { "gait.amplitude" = [0.5, 1.0] }')
    result = run_campaign(c, tmp_path / "out", workers=2, executor="dask", run_function=campaign_fakes.trivial_run,
                          progress=False, compare=False)
    assert [r["status"] for r in result["runs"]] == ["finished", "finished"]
    pids = {calls(run_dir(tmp_path / "out", r))[0].split()[0] for r in c.runs()}
    assert str(os.getpid()) not in pids


def test_calibrate_runs_the_drag_first_and_compares_with_its_law(tmp_path):
    c = campaign(tmp_path, 'law = "calibrate"')
    result = run_campaign(c, tmp_path / "out", run_function=campaign_fakes.kinematic_run,
                          calibration_function=campaign_fakes.fake_drag, progress=False)
    assert result["law"].endswith("drag_law.json") and Path(result["law"]).exists()
    rows = read_summary_csv(result["csv"])
    assert not Path(rows[0]["law"]).is_absolute()  # relative to the campaign folder, as the manifest records it
    assert (tmp_path / "out" / rows[0]["law"]).resolve() == Path(result["law"]).resolve()
    assert str(tmp_path) not in (tmp_path / "out" / "report.md").read_text()


def test_refresh_of_a_calibrated_campaign_takes_its_finished_calibration_law(tmp_path):
    """A calibrated campaign whose runs are made one at a time (continue.sh validation:N) has no manifest from
    `campaign run`: refresh finds the calibration's law itself, and says to calibrate first where there is none."""
    from validation.campaign import refresh_manifest
    from validation.config import SwimConfig
    c = campaign(tmp_path, 'law = "calibrate"')
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="has not finished"):
        refresh_manifest(c, out)
    assert not (out / "campaign.json").exists()
    cal = out / "calibration" / SwimConfig.model_validate(c.resolved()).drag_digest()
    campaign_fakes.fake_drag(None, cal.mkdir(parents=True) or cal)
    manifest = refresh_manifest(c, out)
    assert manifest["law"] == f"calibration/{cal.name}/drag_law.json"  # relative: the folder may move


# ------------------------------------------------------------------------------------------- comparisons
@pytest.fixture(scope="module")
def kinematic_campaign(tmp_path_factory):
    """A campaign whose 'DEM' runs move exactly as nonlinear RFT predicts, in a non-trivial frame."""
    tmp = tmp_path_factory.mktemp("kinematic")
    c = campaign(tmp, """
[[campaign.groups]]
name = "circles"
set = { "rft.frame" = "average", "gait.cycles" = 2, "robot.link_length" = 0.1 }
sweeps = { "gait.amplitude" = [0.6, 1.0] }
[[campaign.groups]]
name = "f8"
set = { "gait.name" = "figure8", "rft.frame" = "average" }
sweeps = { "gait.amplitude" = [0.9] }
""", name="kin")
    out = tmp / "out"
    result = run_campaign(c, out, workers=2, run_function=campaign_fakes.kinematic_run, progress=False,
                          source="kin.toml")
    return c, out, result


def test_comparison_finds_dem_equal_to_rft_when_it_is(kinematic_campaign):
    c, out, result = kinematic_campaign
    rows = read_summary_csv(out / "comparison" / "summary.csv")
    assert list(rows[0]) == SUMMARY_COLUMNS and len(rows) == 3
    for row in rows:
        assert row["status"] == "finished" and row["frame"] == "average"
        for comp in ("x", "y", "theta"):
            dem, rft = float(row[f"dem_{comp}"]), float(row[f"rft_{comp}"])
            # the fake records RFT at 240 steps per cycle; the comparison predicts at 120
            assert abs(dem - rft) < 2e-4 * max(1.0, abs(rft) * 100), (row["label"], comp)
    circle = rows[1]
    assert float(circle["dem_x"]) > 0.02 and abs(float(circle["reldiff_rft_x"])) < 1e-3
    assert float(circle["dem_over_rft_x"]) == pytest.approx(1.0, abs=1e-3)
    assert float(rows[2]["dem_theta"]) < -0.1  # the figure-eight turns


def test_comparison_data_xi_in_the_same_units(kinematic_campaign):
    c, out, result = kinematic_campaign
    digest = c.runs()[1].digest
    with h5py.File(out / "comparison" / "comparison.h5") as f:
        g = f[f"runs/{digest}"]
        phase, cycle, xi = g["dem/phase"][()], g["dem/cycle"][()], g["dem/xi"][()]
        rft_phase, rft_xi = g["rft/phase"][()], g["rft/xi"][()]
        assert set(np.unique(cycle)) == {0, 1} and phase.min() == 0 and phase.max() == 1
        sel = cycle == 0
        for r in range(3):  # DEM xi (m/s -> BL/cycle, middle -> average frame) on RFT's (per d tau -> per cycle)
            on_rft = np.interp(rft_phase, phase[sel], xi[sel, r])
            scale = np.max(np.abs(rft_xi[:, r])) + 1e-9  # (granular xi has kinks: sampling differs there)
            assert np.mean(np.abs(on_rft - rft_xi[:, r])) < 0.01 * scale
            assert np.max(np.abs(on_rft - rft_xi[:, r])) < 0.1 * scale
        d = g["dem/displacement"][()][sel]
        assert np.allclose(d[-1], g["rft/net"][()], atol=2e-4)
        sweep = f["sweeps/circle_cw"]
        assert sweep["rft"].shape == (len(sweep["amplitude"][()]), 3)
        assert list(sweep["dem_amplitude"][()]) == [0.6, 1.0]
        assert f["sweeps/figure8"].attrs["gait"] == "figure8"


def test_report_has_every_figure_and_the_table(kinematic_campaign, tmp_path):
    c, out, result = kinematic_campaign
    report = (out / "report.md").read_text()
    figures = sorted(p.name for p in (out / "comparison" / "figures").glob("*.png"))
    assert {"fig5a_circle_cw.png", "fig5b_figure8.png", "dem_vs_rft.png"} <= set(figures)
    assert sum(f.startswith("fig3c_") for f in figures) == 3
    for name in figures:
        assert f"comparison/figures/{name}" in report
    for run in c.runs():
        assert run.label() in report
    # the CLI regenerates it from the saved runs, and says so in one line
    (out / "report.md").unlink()
    r = subprocess.run([sys.executable, "-m", "validation.cli", "campaign", "report", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (out / "report.md").read_text() == report
    from validation.analysis.report import write_report
    page = write_report(out, sorted((out / "comparison" / "figures").glob("*.png")), "html").read_text()
    assert page.count("<img ") == len(figures) and "<table" in page


def test_cli_refuses_bad_campaigns_in_one_line(tmp_path):
    bad = write(tmp_path, '[campaign]\nsweeps = { "gait.nope" = [1] }\n[gait]\nfrequency = 0\n')
    r = subprocess.run([sys.executable, "-m", "validation.cli", "campaign", "run", str(bad), "--out",
                        str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "campaign.sweeps.gait.nope" in r.stderr and "gait.frequency" in r.stderr
    assert not (tmp_path / "x").exists()


# ------------------------------------------------------------------------------------------- end to end
# Measured here (2026-12-15, engine at commit d12c4dd: ENGINE_VERSION 4, tsuji_alpha = "exact" by default, so the
# bed's restitution is the configured 0.5; 2 cores shared with other jobs, load about 4) for configs/ci_small.toml's
# campaign, BL and rad per cycle in the middle-link frame: circle DEM x = 0.0625 (nonlinear RFT of plastic-6mm:
# 0.0485, DEM/RFT 1.29), figure-eight DEM theta = -0.4015 (RFT -0.4446, DEM/RFT 0.90). (Recorded before, with the
# polynomial Tsuji alpha, i.e. an effective e = 0.65, and the old box lever arm: 0.0574 and -0.408.) The test
# asserts the signs RFT predicts and a +-25 % band around these recorded DEM values (the DEM/RFT ratios are
# reported in summary.csv, not tuned to; a deterministic change of summation order moves them by a few per cent).
# 5.7 min for the two runs with the bed settled fresh, on the busy machine. It runs in CI and reuses the shared
# bed cache (content-keyed), which the README's main job has already filled with this bed. That a run computed
# again from scratch is bitwise the same is tests/test_campaign_engine.py's (dask vs local executor, tiny bed);
# it is not repeated here, where it cost a third ci_small run (6.5 min in CI). The two runs go side by side on one
# thread each (run.threads is in no digest): on the study's 2-core VMs two 1-thread runs did 1.3-1.85x the work of
# one 2-thread run (results/validation/README.md).
RECORDED = {"circle": {"dem_x": 0.0625}, "figure8": {"dem_theta": -0.4015}}
BAND = 0.25


def test_ci_small_campaign_end_to_end(ci_small_campaign_folder):
    t0 = time.perf_counter()
    c = load_campaign(CI_SMALL, parse_overrides(["run.threads=1", "campaign.workers=2"]))
    out = ci_small_campaign_folder
    cache = True  # the shared bed cache ($SANDSWIM_CACHE or ~/.cache/sandswim)
    first = run_campaign(c, out, cache=cache, progress=False, source=str(CI_SMALL))
    print(f"\nci_small campaign: {time.perf_counter() - t0:.0f} s for {len(c.runs())} runs")
    assert first["failed"] == []
    rows = {r["group"]: r for r in read_summary_csv(first["csv"])}
    circle, f8 = rows["circle"], rows["figure8"]
    print({g: {k: r[k] for k in ("dem_x", "dem_y", "dem_theta", "rft_x", "rft_theta", "inertial_number")}
           for g, r in rows.items()})
    assert float(circle["dem_x"]) > 0 and np.sign(float(circle["dem_x"])) == np.sign(float(circle["rft_x"]))
    assert np.sign(float(f8["dem_theta"])) == np.sign(float(f8["rft_theta"])) and abs(float(f8["dem_theta"])) > 0.02
    for group, values in RECORDED.items():
        for key, recorded in values.items():
            if recorded is not None:
                assert abs(float(rows[group][key]) - recorded) <= BAND * abs(recorded), (group, key)

    # rerunning the same campaign skips every run and reproduces the table
    again = run_campaign(c, out, cache=cache, progress=False, source=str(CI_SMALL))
    assert [r["status"] for r in again["runs"]] == ["skipped", "skipped"]
    assert read_summary_csv(again["csv"]) == read_summary_csv(first["csv"])


def test_swept_law_files_are_resolved_beside_the_config(tmp_path, monkeypatch):
    from rft_model.laws import preset, write_law
    write_law(preset("glass-3mm"), tmp_path / "glass.json")
    c = campaign(tmp_path, 'sweeps = { "rft.law" = ["viscous", "glass.json"] }')
    monkeypatch.chdir("/")
    assert [r.config.rft.law for r in c.runs()] == ["viscous", str((tmp_path / "glass.json").resolve())]


def test_sweeps_reach_contact_keys(tmp_path):
    c = campaign(tmp_path, 'sweeps = { "contact.particle_particle.tsuji_alpha" = ["exact", "polynomial"] }')
    assert [r.config.contact.particle_particle.tsuji_alpha for r in c.runs()] == ["exact", "polynomial"]
    assert len({r.digest for r in c.runs()}) == 2


def test_refresh_rewrites_the_manifest_from_the_runs_on_disk(tmp_path):
    """Runs made one at a time (continue.sh study:N) reach the manifest: finished ones by their results on disk,
    a lost result is pending again, other statuses are kept; a rerun of the campaign then skips what is done."""
    c = campaign(tmp_path, 'sweeps = { "gait.amplitude" = [0.5, 1.0, 1.5] }')
    out = tmp_path / "out"
    run_campaign(c, out, run_function=campaign_fakes.failing_run, progress=False, compare=False)
    assert [r["status"] for r in json.loads((out / "campaign.json").read_text())["runs"]] == ["failed"] * 3
    first, second, third = c.runs()
    for r in (first, second):  # two runs done alone, outside the campaign
        run_dir(out, r).mkdir(parents=True, exist_ok=True)
        campaign_fakes.trivial_run(r.config, run_dir(out, r))
    from validation.campaign import refresh_manifest
    manifest = refresh_manifest(c, out, source="c.toml")
    assert [r["status"] for r in manifest["runs"]] == ["finished", "finished", "failed"]
    assert json.loads((out / "campaign.json").read_text()) == manifest
    (run_dir(out, second) / "swim.h5").unlink()  # a finished run's results lost: pending, not finished
    assert [r["status"] for r in refresh_manifest(c, out)["runs"]] == ["finished", "pending", "failed"]
    again = run_campaign(c, out, run_function=campaign_fakes.trivial_run, progress=False, compare=False)
    assert [r["status"] for r in again["runs"]] == ["skipped", "finished", "finished"]
    assert len(calls(run_dir(out, first))) == 1


def test_refresh_from_the_command_line(tmp_path):
    config = write(tmp_path, f'[campaign]\nname = "t"\nsweeps = {{ "gait.amplitude" = [0.5, 1.0] }}\n{FAST_PREDICTION}')
    c = load_campaign(config)
    out = tmp_path / "out"
    run_dir(out, c.runs()[1]).mkdir(parents=True)
    campaign_fakes.trivial_run(c.runs()[1].config, run_dir(out, c.runs()[1]))
    from validation.cli import main
    assert main(["campaign", "refresh", str(config), "--out", str(out)]) == 0
    manifest = json.loads((out / "campaign.json").read_text())
    assert [r["status"] for r in manifest["runs"]] == ["pending", "finished"] and manifest["source"] == str(config)
    assert main(["campaign", "refresh", str(config), "--out", str(tmp_path / "nowhere")]) == 2


def test_fig5a_draws_each_butterfly_of_the_sweeps_frame_and_direction(tmp_path):
    """The paper's Fig. 5A sets the butterfly against the circles: the levels are the butterfly runs' own DEM and
    nonlinear RFT x, and only of runs in the sweep's frame and direction (a circle run or another frame is not one)."""
    from validation.analysis.figures import butterfly_levels, campaign_sweep_figures

    def run(gait, frame, direction, label, dem_x, rft_x):
        return {f"attrs/runs/{label}": {"gait": gait, "frame": frame, "direction": direction, "label": label},
                f"runs/{label}/dem/mean": np.array([dem_x, 0.0, 0.0]),
                f"runs/{label}/rft/net": np.array([rft_x, 0.0, 0.0])}

    amp = np.linspace(0.1, 2.0, 5)
    curve = np.stack([amp / 10, 0 * amp, 0 * amp], axis=1)
    data = {"attrs/sweeps/circle_cw": {"gait": "circle", "direction": "cw", "frame": "optimal"},
            "sweeps/circle_cw/amplitude": amp, "sweeps/circle_cw/dem_amplitude": np.array([1.0]),
            "sweeps/circle_cw/dem_mean": np.array([[0.09, 0.0, 0.0]]),
            "sweeps/circle_cw/dem_std": np.array([[0.0, 0.0, 0.0]]),
            **{f"sweeps/circle_cw/{p}": curve for p in ("rft", "connection", "ccf")},
            **run("butterfly", "optimal", "cw", "butterfly", 0.197, 0.312),
            **run("butterfly", "middle", "cw", "butterfly_middle", 0.5, 0.5),
            **run("butterfly", "optimal", "ccw", "butterfly_ccw", 0.6, 0.6),
            **run("circle", "optimal", "cw", "circle_1.0", 0.093, 0.159)}
    assert butterfly_levels(data, data["attrs/sweeps/circle_cw"]) == [("butterfly", 0.197, 0.312)]
    paths = campaign_sweep_figures(data, tmp_path)
    assert [p.name for p in paths] == ["fig5a_circle_cw.png"] and paths[0].stat().st_size > 0
