"""Ending a campaign: kill -9 of its parent leaves no run running, Ctrl-C ends its runs and says how to resume,
dask cancels its tasks and their processes, and a lock left by a dead worker is taken over."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
CAMPAIGN = """
[campaign]
name = "slow"
sweeps = { "gait.amplitude" = [0.5, 1.0] }
workers = 2
[campaign.prediction]
grid = [-2.5, 2.5, 13]
directions = 8
steps = 120
curve_points = 5
"""


def alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper is not)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return "\nState:\tZ" not in status


def wait_for(predicate, timeout=60.0, step=0.1):
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        if predicate():
            return True
        time.sleep(step)
    return False


def started_pids(out: Path) -> list[int]:
    return [int(x) for f in sorted(out.glob("runs/*/started.txt")) for x in f.read_text().split()]


def env_with_tests(**extra):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(ROOT)]), ENABLE_TAICHI_HEADER_PRINT="0")
    env.update(extra)
    return env


LAUNCH = """
import functools, sys
import campaign_fakes
import validation.campaign as vc
vc.run_campaign = functools.partial(vc.run_campaign, run_function=campaign_fakes.{run}, compare=False)
from validation.cli import main
sys.exit(main(sys.argv[1:]))
"""


def launch(tmp_path, *extra, run="trivial_run", **popen):
    config = tmp_path / "slow.toml"
    config.write_text(CAMPAIGN)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", LAUNCH.format(run=run), "campaign", "run", str(config), "--out",
                             str(out), *extra], env=env_with_tests(FAKE_SLEEP="120"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path, **popen)
    assert wait_for(lambda: len(started_pids(out)) == 2 or proc.poll() is not None, timeout=90), \
        "the runs did not start"
    assert proc.poll() is None, proc.communicate()
    return proc, out


def test_kill_9_of_the_campaign_leaves_no_run_running(tmp_path):
    proc, out = launch(tmp_path)
    children = started_pids(out)
    assert all(alive(p) for p in children)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert wait_for(lambda: not any(alive(p) for p in children), timeout=10), \
        f"runs still running after their campaign was killed: {[p for p in children if alive(p)]}"


def test_ctrl_c_ends_the_runs_and_says_how_to_resume(tmp_path):
    proc, out = launch(tmp_path)
    children = started_pids(out)
    os.kill(proc.pid, signal.SIGINT)  # to the campaign only, not its process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("sandswim:")]
    assert lines and "interrupted" in lines[-1] and str(out) in lines[-1] and "resum" in lines[-1]
    assert wait_for(lambda: not any(alive(p) for p in children), timeout=10)
    manifest = json.loads((out / "campaign.json").read_text())
    assert {r["status"] for r in manifest["runs"]} == {"interrupted"}


@pytest.mark.parametrize("to_the_group", [True, False])
def test_sigterm_lets_the_runs_checkpoint_before_they_end(tmp_path, to_the_group):
    """SIGTERM to the campaign's process group (continue.sh's kill, a session's end) or to the campaign alone: each
    run gets SIGTERM (once or twice), and is given the time to write its checkpoint before anything kills it."""
    proc, out = launch(tmp_path, run="checkpointing_run", start_new_session=True)
    children = started_pids(out)
    if to_the_group:
        os.killpg(proc.pid, signal.SIGTERM)
    else:
        os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert wait_for(lambda: not any(alive(p) for p in children), timeout=10)
    assert len(list(out.glob("runs/*/checkpoint.h5"))) == 2, err
    assert "2 unfinished run(s) resume from their checkpoints" in err


def test_a_lock_left_by_a_dead_worker_is_taken_over(tmp_path):
    import socket
    from validation.campaign.runner import is_stale, run_lock
    lock = tmp_path / "run.lock"
    dead = subprocess.Popen(["true"])
    dead.wait()
    # a process that holds the lock although the file names another, dead process as its holder (e.g. a
    # descriptor inherited from a dead worker)
    code = ("import fcntl, os, sys, time\n"
            "fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\n"
            "os.write(fd, (sys.argv[2] + ' ' + sys.argv[3] + '\\n').encode())\n"
            "print('held', flush=True); time.sleep(60)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(lock), socket.gethostname(), str(dead.pid)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert is_stale(lock)
        t0 = time.perf_counter()
        with run_lock(lock) as waited:
            assert waited and time.perf_counter() - t0 < 10
            assert lock.read_text().split() == [socket.gethostname(), str(os.getpid())]
            assert not is_stale(lock)
    finally:
        holder.kill()
        holder.wait()


def test_a_live_holder_is_not_taken_over(tmp_path):
    from validation.campaign.runner import is_stale
    lock = tmp_path / "run.lock"
    code = ("import sys, time; from validation.campaign.runner import run_lock\n"
            "with run_lock(sys.argv[1]):\n    print('got', flush=True); time.sleep(30)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(lock)], stdout=subprocess.PIPE, text=True,
                              env=env_with_tests())
    try:
        assert holder.stdout.readline().strip() == "got"
        assert not is_stale(lock)
    finally:
        holder.kill()
        holder.wait()


def test_dask_cancel_ends_the_task_and_its_process(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    import campaign_fakes
    from validation.campaign.runner import DaskExecutor, execute_run
    from validation.config import load_config
    monkeypatch.setenv("FAKE_SLEEP", "120")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), str(ROOT)]))
    cfg = load_config()
    run = tmp_path / "run"
    pool = DaskExecutor(1)
    try:
        fut = pool.submit(execute_run, cfg.resolved(), str(run), campaign_fakes.trivial_run, True)
        assert wait_for(lambda: (run / "started.txt").exists(), timeout=90)
        pid = int((run / "started.txt").read_text().split()[0])
        assert alive(pid)
        pool.cancel([fut])
        assert wait_for(lambda: not alive(pid), timeout=15), "the cancelled task's process is still running"
        assert fut.cancelled() or fut.status in ("cancelled", "error")
    finally:
        pool.close()
