"""Progress off a terminal: a line every interval (step, simulated time, rate, ETA) and a closing line."""

import io
import time

from dem.progress import ProgressDisplay, SettleProgress


def test_log_lines_off_a_terminal():
    out = io.StringIO()
    p = ProgressDisplay(enabled="log", description="swim", interval=0.02, stream=out)
    p.start(0, 1000, n_particles=10, dt=1e-3)
    step = 0
    while step < 1000:
        step = min(p.next_step(step), 1000)
        time.sleep(0.0005)
        p.update(step)
    p.stop()
    lines = out.getvalue().splitlines()
    assert len(lines) >= 2
    assert lines[0].startswith("swim: step ") and "/1000 (" in lines[0] and "t = " in lines[0]
    assert "steps/s" in lines[0] and "particle-steps/s" in lines[0] and "ETA" in lines[0]
    assert lines[-1].startswith("swim: finished 1000 steps (t = 1.0000 s) in ")


def test_log_lines_give_the_recent_pace_and_the_steps_per_list_build():
    """The tail of each line: the rate since the previous line (here the second half runs 4x slower, so the
    recent rate falls below the run's mean) and the steps per neighbour-list build over that interval
    (the engine's build count passed in: a build every 10 steps, then every 25)."""
    out = io.StringIO()
    p = ProgressDisplay(enabled="log", description="swim", updates=8, interval=0.04, stream=out)
    p.start(0, 400, n_particles=10, dt=1e-3, builds=0)     # updates every 50 steps
    step = builds = 0
    while step < 400:
        nxt = min(p.next_step(step), 400)
        slow = step >= 200
        builds += (nxt - step) // (25 if slow else 10)
        time.sleep((0.004 if slow else 0.001) * (nxt - step))
        step = nxt
        p.update(step, builds)
    p.stop()
    lines = [line for line in out.getvalue().splitlines() if line.startswith("swim: step ")]
    assert len(lines) >= 3 and all("; since the last line " in line for line in lines)
    fast = [line for line in lines if int(line.split()[2].split("/")[0]) <= 200]
    assert fast and all("a neighbour-list build every 10.0 steps" in line for line in fast)
    last = lines[-1]
    mean = float(last.split(", ")[2].split()[0].replace(",", ""))
    recent = float(last.split("since the last line ")[1].split()[0].replace(",", ""))
    assert recent < 0.7 * mean
    assert "a neighbour-list build every 25.0 steps" in last
    resident = float(last.split("resident memory ")[1].split()[0])
    assert 0.01 < resident < 64       # GiB: this test process


def test_a_stopped_run_says_where_it_stopped_and_quiet_modes_print_nothing(capsys):
    out = io.StringIO()
    p = ProgressDisplay(enabled="log", description="drag", interval=100, stream=out)
    p.start(0, 100)
    p.update(40)
    p.stop()
    assert out.getvalue().splitlines() == [out.getvalue().splitlines()[0]]
    assert "stopped at step 40 of 100" in out.getvalue()
    q = ProgressDisplay(enabled=False)
    q.start(0, 100)
    assert q.next_step(0) > 10**9
    q.update(50)
    q.stop()
    assert capsys.readouterr().err == ""


def test_off_a_terminal_is_the_default(capsys):
    p = ProgressDisplay()  # pytest's stdout is not a terminal
    assert p.mode == "log"


def test_settle_progress_lines():
    out = io.StringIO()
    s = SettleProgress(interval=0.0, stream=out)
    s(1000, 50.0)
    s(2000, 0.5)
    s.close()
    lines = out.getvalue().splitlines()
    assert "settling, step 2000" in lines[-2] and "0.5 x the settled threshold" in lines[-2]
    assert lines[-1].startswith("bed: settled in 2000 steps,")


def test_settle_progress_of_a_resumed_settling():
    """Resumed at step 6000: a line says so, the rate counts only the steps done since (not the 6000 before the
    checkpoint), and the closing line names the step it resumed at."""
    out = io.StringIO()
    s = SettleProgress(interval=0.0, stream=out)
    s.resumed_at(6000)
    s(6500, 5.0)
    time.sleep(0.05)
    s(7000, 0.5)
    s.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == "bed: settling resumed from its checkpoint at step 6000"
    rate = float(lines[-2].split(", ")[2].split()[0].replace(",", ""))
    assert 0 < rate <= 500 / 0.05
    assert lines[-1].startswith("bed: settled in 7000 steps (resumed at step 6000),")


def test_campaign_progress_lines_off_a_terminal(tmp_path, monkeypatch, capsys):
    import campaign_fakes
    from validation.campaign import run_campaign
    from validation.config import load_campaign
    monkeypatch.setenv("SANDSWIM_PROGRESS_INTERVAL", "0.3")
    monkeypatch.setenv("FAKE_SLEEP", "1.0")
    (tmp_path / "c.toml").write_text('[campaign]\nname = "p"\nsweeps = { "gait.amplitude" = [0.5, 1.0] }\n'
                                     "[campaign.prediction]\ngrid = [-2.5, 2.5, 13]\ndirections = 8\n")
    run_campaign(load_campaign(tmp_path / "c.toml"), tmp_path / "out", run_function=campaign_fakes.trivial_run,
                 compare=False)  # progress=None: pytest's stdout is not a terminal -> lines
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("campaign p:")]
    assert lines[0] == "campaign p: 2 runs"
    assert any("runs done" in ln and "elapsed" in ln for ln in lines)  # the ~30 s line (0.3 s here)
    assert sum(": finished in" in ln for ln in lines) == 2
    assert lines[-1].startswith("campaign p: 2 of 2 runs finished in ")


def test_each_run_logs_its_progress_and_the_campaign_line_names_the_runs_in_progress(tmp_path, monkeypatch, capsys):
    import campaign_fakes
    from validation.campaign import run_campaign, run_dir
    from validation.config import load_campaign
    monkeypatch.setenv("SANDSWIM_PROGRESS_INTERVAL", "0.3")
    monkeypatch.setenv("FAKE_SLEEP", "2.0")
    (tmp_path / "c.toml").write_text('[campaign]\nname = "q"\nsweeps = { "gait.amplitude" = [0.5, 1.0] }\n'
                                     "[campaign.prediction]\ngrid = [-2.5, 2.5, 13]\ndirections = 8\n")
    campaign = load_campaign(tmp_path / "c.toml")
    run_campaign(campaign, tmp_path / "out", run_function=campaign_fakes.progress_run, compare=False, workers=2)
    for r in campaign.runs():
        log = (run_dir(tmp_path / "out", r) / "progress.log").read_text().splitlines()
        assert any(ln.startswith("swim: step ") and "particle-steps/s" in ln for ln in log)
        assert log[-1].startswith("swim: finished 100 steps")
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("campaign q:")]
    beats = [ln for ln in lines if "runs done" in ln]
    assert any("; run 0 [" in ln and "step " in ln for ln in beats) and any("; run 1 [" in ln for ln in beats)
    # a second call skips both runs: no ETA from skipped runs, no run in progress
    run_campaign(campaign, tmp_path / "out", run_function=campaign_fakes.progress_run, compare=False)
    again = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("campaign q:")]
    assert not any("ETA" in ln or "; run " in ln for ln in again)
