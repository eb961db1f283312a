"""Campaigns: a config's sweeps expanded into runs, each run in its own spawned process, then the comparisons.

Layout of a campaign folder (``sandswim campaign run CONFIG --out OUT``; default ``out/campaign/<name>``):

  OUT/campaign.json              the last campaign run here: its resolved config, the comparison law, and per
                                 run: index, group, swept values, digest, folder, status, error
  OUT/runs/<digest>/             one run, named by its run digest (``SwimConfig.digest``: what changes the DEM
                                 trajectory and the engine version; not [rft], so runs that differ only in
                                 the comparison law or frame share a folder):
      config.json                  the resolved run config (written before the run starts)
      run.lock                     the run's lock file (fcntl.flock; held while a process works on the run)
      checkpoint.h5                while the run is unfinished (``validation.runs.swim`` resumes from it)
      summary.json, swim.h5        the results (written atomically at the end: a folder with summary.json of the
                                   same digest is finished and skipped)
      error.txt                    the traceback of a failed attempt (removed when a later attempt finishes)
      progress.log                 the run's progress lines (``dem.progress``: a line every ~30 s and a closing
                                   one, appended by every attempt); off a terminal the campaign's own ~30 s line
                                   names each run in progress with its latest line (``running_runs``)
  OUT/calibration/<digest>/      with ``law = "calibrate"``: ``validation.runs.drag.run_drag`` of the base config
                                 (``SwimConfig.drag_digest``: not [gait] or [rft])
  OUT/comparison/                ``validation.analysis.compare``'s data (comparison.h5, summary.csv) and figures/
  OUT/report.md (or .html)       ``validation.analysis.report``

Processes: the parent never initialises Taichi (forking after ``ti.init`` hangs); every run goes to a
*spawned* process (``multiprocessing.get_context("spawn")``, one fresh process per run, so no Taichi fields
pile up), or with ``executor="dask"`` to the workers of a dask.distributed cluster, where each task starts
its own fresh ``python -m validation.campaign`` process for the run (dask workers are daemonic and cannot have
multiprocessing children); start workers with ``dask worker ADDRESS --nthreads 1`` so that one machine's
cores are not oversubscribed (each run uses ``run.threads``).
Locks: a worker takes an exclusive ``flock`` on the run's lock file before it looks at the run, so two
campaigns sharing an output folder never run or write the same run at once; the second waits, then finds
the run finished and skips it. The lock file records the holder's host and pid: a lock still held although
its recorded process on this host is dead (its descriptor leaked into another process, or a network file
system that kept it) is stale, and is taken over. A campaign killed with SIGKILL loses at most one checkpoint
interval of each run (``run.checkpoint_every``); rerunning the same command resumes every unfinished run.

Ending a campaign: Ctrl-C or SIGTERM cancels what has not started and stops the running runs (locally: their
processes; on dask: ``client.cancel`` and a cancel event that makes each task stop the process it started), each
with SIGTERM first, so that it checkpoints the step it reached (a run that had the signal already, from Ctrl-C or
a signal to the process group, takes the repeat as the same request), and SIGKILL after ``STOP_GRACE_S`` seconds
(``stop_gracefully``); it writes the manifest, and the command says how to resume. Killing the campaign's
process, even with ``kill -9``, never leaves a run running: each run process ends with its parent (``die_with_parent``: Linux
``prctl(PR_SET_PDEATHSIG, SIGKILL)`` and a parent-pid watchdog thread as the fallback).
"""

from __future__ import annotations

import fcntl
import importlib
import json
import os
import signal
import socket
import sys
import threading
import time
import traceback
from contextlib import contextmanager
from multiprocessing import get_context
from pathlib import Path

from dem.io import atomic_write_text

from ..config import CampaignConfig, CampaignRun, SwimConfig
from .manifest import FINISHED, MANIFEST_NAME, build_manifest, read_manifest, recorded_path, write_manifest

RUN_FUNCTION = "validation.runs.swim:run_swim"
CALIBRATION_FUNCTION = "validation.runs.drag:run_drag"
#: the law files of a calibration, in order of preference (validation.runs.drag writes them)
CALIBRATED_LAWS = ("drag_law_v2.json", "drag_law.json", "drag_law_tabulated.json")
#: each run's progress lines, in its folder (module docstring)
PROGRESS_LOG = "progress.log"
EXECUTORS = ("local", "dask")


def default_out_dir(campaign: CampaignConfig) -> Path:
    return Path("out/campaign") / campaign.campaign.name


def run_dir(out_dir, run: CampaignRun | SwimConfig) -> Path:
    """``OUT/runs/<run digest>`` (``SwimConfig.digest``)."""
    cfg = run.config if isinstance(run, CampaignRun) else run
    return Path(out_dir) / "runs" / cfg.digest()


#: result files of a finished run (besides summary.json): a run folder without them is not finished
RESULT_FILES = ("swim.h5",)


def is_finished(directory, digest: str) -> bool:
    """A summary.json of this digest that says finished, and the run's result files beside it."""
    path = Path(directory) / "summary.json"
    if not path.exists():
        return False
    try:
        done = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    if not isinstance(done, dict) or done.get("config_digest") != digest or not done.get("finished", True):
        return False
    return all(_readable(Path(directory) / name) for name in RESULT_FILES)


def running_runs(out: Path, runs, outcomes: dict, within: float) -> list[str]:
    """'run <index> [<label>]: <its latest progress line>' for every run not yet done whose progress.log was
    written in the last ``within`` seconds and does not end with a closing line (the runs in progress, whichever
    executor runs them)."""
    now, found = time.time(), []
    for r in runs:
        path = run_dir(out, r) / PROGRESS_LOG
        if r.index in outcomes or not path.exists():
            continue
        try:
            if now - path.stat().st_mtime > within:
                continue
            lines = path.read_text().splitlines()
        except OSError:
            continue
        if lines and not any(word in lines[-1] for word in (": finished ", ": stopped at ")):
            found.append(f"run {r.index} [{r.label()}]: {lines[-1].removeprefix('swim: ')}")
    return found


def _readable(path: Path) -> bool:
    if not path.exists():
        return False
    if path.suffix == ".h5":
        import h5py
        try:
            with h5py.File(path, "r"):
                return True
        except OSError:
            return False
    return True


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_holder(path) -> tuple[str, int] | None:
    """(host, pid) recorded in a lock file, or None."""
    try:
        host, pid = Path(path).read_text().split()[:2]
        return host, int(pid)
    except (OSError, ValueError):
        return None


def is_stale(path) -> bool:
    """A lock whose recorded holder is a dead process of this host."""
    holder = lock_holder(path)
    return holder is not None and holder[0] == socket.gethostname() and not _pid_alive(holder[1])


@contextmanager
def run_lock(path, poll: float = 0.5):
    """Hold an exclusive flock on ``path`` (created if needed); yields True when another process held it first.

    The lock is released when the process ends, however it ends. The file records ``host pid``; a lock held by
    a process other than the recorded one, which is dead (``is_stale``), is taken over: the file is replaced by a
    new one (a new inode), which this process locks; a waiter on the old file notices the change and follows.
    """
    path = Path(path)
    waited = False
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            waited = True
            if is_stale(path):
                try:
                    if os.stat(path).st_ino == os.fstat(fd).st_ino:
                        os.unlink(path)  # take it over: the next round creates and locks a fresh file
                except FileNotFoundError:
                    pass
            else:
                time.sleep(poll)
            os.close(fd)
            continue
        try:  # locked: still the file at ``path``? (a taken-over lock was replaced meanwhile)
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{socket.gethostname()} {os.getpid()}\n".encode())
        yield waited
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int, poll: float = 1.0) -> None:
    """End this process (SIGKILL) when its parent ``parent_pid`` ends, however it ends.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (the kernel kills this process when the parent's thread that
    started it ends); everywhere, and for a parent that died before the prctl: a daemon thread that polls the
    parent pid. Call it first thing in a run's process."""
    try:
        import ctypes
        import ctypes.util
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the watchdog alone
        pass

    def watchdog():
        while True:
            if os.getppid() != parent_pid:
                os.kill(os.getpid(), signal.SIGKILL)
            time.sleep(poll)

    if os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGKILL)
    threading.Thread(target=watchdog, name="sandswim-parent-watchdog", daemon=True).start()


def _resolve_function(function):
    if callable(function):
        return function
    module, _, name = str(function).partition(":")
    return getattr(importlib.import_module(module), name)


def execute_run(config_data: dict, directory: str, run_function=RUN_FUNCTION, cache=True) -> dict:
    """Do one run in this (worker) process: lock it, skip it if finished, else run or resume it.

    Returns {digest, dir, status (skipped | finished | unfinished | failed), waited_for_lock, wall_s, error,
    summary}. Never raises: a failure is reported (and its traceback written to error.txt).
    """
    t0 = time.perf_counter()
    from ..preflight import check_checkpoint

    cfg = SwimConfig.model_validate(config_data)
    digest = cfg.digest()
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    out = {"digest": digest, "dir": str(d), "waited_for_lock": False, "error": None, "summary": None}
    try:
        with run_lock(d / "run.lock") as waited:
            out["waited_for_lock"] = waited
            if is_finished(d, digest):
                out["status"] = "skipped"
                out["summary"] = json.loads((d / "summary.json").read_text())
            else:
                check_checkpoint(d, digest)  # a checkpoint of another config: refused before config.json is written
                atomic_write_text(d / "config.json", json.dumps(cfg.resolved(), indent=2))
                from dem.progress import ProgressDisplay
                with (d / PROGRESS_LOG).open("a", buffering=1) as log:
                    display = ProgressDisplay(enabled="log", description="swim", stream=log)
                    summary = _resolve_function(run_function)(cfg, d, cache=cache, progress=display)
                out["summary"] = summary
                out["status"] = "finished" if summary.get("finished") else "unfinished"
                if summary.get("finished"):
                    (d / "error.txt").unlink(missing_ok=True)
    except Exception as err:  # noqa: BLE001 - a run's failure must not end the campaign
        out["status"] = "failed"
        out["error"] = f"{type(err).__name__}: {err}"
        try:
            (d / "error.txt").write_text(traceback.format_exc())
        except OSError:
            pass
    out["wall_s"] = time.perf_counter() - t0
    return out


def execute_calibration(config_data: dict, directory: str, calibration_function=CALIBRATION_FUNCTION,
                        cache=True) -> dict:
    """``run_drag`` of a config in this (worker) process under the folder's lock; returns {law_path, summary}."""
    cfg = SwimConfig.model_validate(config_data)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with run_lock(d / "run.lock"):
        summary = _resolve_function(calibration_function)(cfg, d, cache=cache, progress=False)
    law = calibrated_law(d)
    if law is None:
        raise RuntimeError(f"the calibration in {d} finished without writing any of {', '.join(CALIBRATED_LAWS)}")
    return {"law_path": str(law.resolve()), "summary": summary}


def calibrated_law(directory) -> Path | None:
    """The law file a finished calibration in ``directory`` gives the comparison, or None (not finished): the box
    robot's own law first, the side law of the four long faces plus the end-face law (sandswim-law/2); then the v1
    per-length fit; with fewer than 3 angles (no fit) the measured table, interpolated in psi."""
    return next((Path(directory) / name for name in CALIBRATED_LAWS if (Path(directory) / name).exists()), None)


# --------------------------------------------------------------------------------------------- executors
#: seconds a run process is given after SIGTERM to write its checkpoint (``dem.simulation`` defers the signal to
#: the next step boundary, then checkpoints; a SIGTERM it already had changes nothing) before it is killed
STOP_GRACE_S = 120.0


def _alive(p) -> bool:
    return p.is_alive() if hasattr(p, "is_alive") else p.poll() is None


def stop_gracefully(procs, grace: float = STOP_GRACE_S) -> None:
    """Stop run processes (``multiprocessing.Process`` or ``subprocess.Popen``) so that each keeps the step it
    reached: SIGTERM, up to ``grace`` seconds in all for them to end, then SIGKILL what is left."""
    procs = [p for p in procs if _alive(p)]
    for p in procs:
        try:
            p.terminate()
        except (OSError, ValueError):
            pass
    deadline = time.monotonic() + grace
    for p in procs:
        left = max(deadline - time.monotonic(), 0.0)
        try:
            p.join(left) if hasattr(p, "join") else p.wait(left)
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: killed below
            pass
    for p in procs:
        if _alive(p):
            p.kill()


def _child_main(conn, fn, args, parent_pid=None):
    if parent_pid is not None:
        die_with_parent(parent_pid)
    try:
        conn.send(("ok", fn(*args)))
    except BaseException as err:  # noqa: BLE001 - reported to the parent
        conn.send(("error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}"))
    finally:
        conn.close()


def in_spawned_process(fn, *args, processes=None, cancelled=None):
    """``fn(*args)`` in a fresh spawned process (which ends if this process ends); its result, or RuntimeError if
    it failed or died. ``processes``: a set the running process is kept in (for cancelling); ``cancelled``: a
    callable, true when the process must not run (checked once it has started, against a race with a cancel)."""
    ctx = get_context("spawn")
    receiver, sender = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child_main, args=(sender, fn, args, os.getpid()))
    proc.start()
    if processes is not None:
        processes.add(proc)
    if cancelled is not None and cancelled():
        proc.kill()
    sender.close()
    try:
        message = receiver.recv()
    except EOFError:
        message = None
    finally:
        receiver.close()
        proc.join()
        if processes is not None:
            processes.discard(proc)
    if message is None:
        raise RuntimeError(f"its process ended with exit code {proc.exitcode} before reporting")
    kind, value = message
    if kind != "ok":
        raise RuntimeError(value)
    return value


class LocalExecutor:
    """At most ``workers`` runs at once, each in a fresh spawned process (a process that dies fails its own
    run only)."""

    def __init__(self, workers: int):
        from concurrent.futures import ThreadPoolExecutor
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sandswim-run")
        self.processes: set = set()
        self.cancelled = False

    def _run(self, fn, *args):
        if self.cancelled:
            raise RuntimeError("cancelled before it started")
        return in_spawned_process(fn, *args, processes=self.processes, cancelled=lambda: self.cancelled)

    def submit(self, fn, *args):
        return self.pool.submit(self._run, fn, *args)

    def as_completed(self, futures):
        from concurrent.futures import as_completed
        return as_completed(futures)

    def cancel(self, futures=()):
        """Cancel the runs not started and stop the running ones (``stop_gracefully``: each checkpoints the step
        it reached)."""
        self.cancelled = True
        for fut in futures:
            fut.cancel()
        stop_gracefully(list(self.processes))

    def close(self):
        self.pool.shutdown(wait=True, cancel_futures=True)


RESULT_MARK = "sandswim-campaign-result: "


def _function_name(function) -> str:
    return function if isinstance(function, str) else f"{function.__module__}:{function.__qualname__}"


def _cancelled(event_name: str | None) -> bool:
    if not event_name:
        return False
    try:
        from distributed import Event
        return Event(event_name).is_set()
    except Exception:  # noqa: BLE001 - no cluster (a plain call): never cancelled
        return False


def in_subprocess(task, config_data: dict, directory: str, function, cache=True, cancel_event=None,
                  poll: float = 1.0) -> dict:
    """``task`` (execute_run or execute_calibration) in a fresh ``python -m validation.campaign`` process: for
    dask workers, which are daemonic (no multiprocessing children) and would otherwise keep one Taichi runtime
    across runs, off the main thread. The process ends with this one (``die_with_parent``), and is killed when
    the dask ``Event`` named ``cancel_event`` is set (the campaign was cancelled)."""
    import subprocess

    payload = json.dumps({"task": task.__name__, "config": config_data, "dir": str(directory),
                          "function": _function_name(function),
                          "cache": cache if isinstance(cache, bool) else str(cache), "parent_pid": os.getpid()})
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen([sys.executable, "-m", "validation.campaign"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    given = payload
    while True:
        try:
            stdout, stderr = proc.communicate(input=given, timeout=poll)
            break
        except subprocess.TimeoutExpired:
            given = None
            if _cancelled(cancel_event):
                stop_gracefully([proc])
                proc.communicate()
                raise RuntimeError("cancelled: the campaign was interrupted (the run resumes from its checkpoint)")
    proc = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_MARK):
            kind, value = json.loads(line[len(RESULT_MARK):])
            if kind != "ok":
                raise RuntimeError(value)
            return value
    raise RuntimeError(f"its process ended with exit code {proc.returncode} before reporting: "
                       f"{proc.stderr.strip()[-2000:]}")


class DaskExecutor:
    """Runs on a dask.distributed cluster: the scheduler at ``address``, or a LocalCluster of ``workers``
    single-threaded worker processes."""

    def __init__(self, workers: int, address: str | None = None):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ValueError("--executor dask needs dask.distributed: pip install 'sandswim[dask]'") from None
        import uuid
        self.cluster = None
        if address:
            try:
                self.client = Client(address)
            except (OSError, TimeoutError) as err:
                raise ValueError(f"--scheduler {address}: {err}") from None
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None)
            self.client = Client(self.cluster)
        self.cancel_event = f"sandswim-cancel-{uuid.uuid4().hex}"

    def submit(self, fn, *args):
        # one fresh process per task, as locally
        return self.client.submit(in_subprocess, fn, *args, cancel_event=self.cancel_event, pure=False)

    def as_completed(self, futures):
        from distributed import as_completed
        return as_completed(futures)

    def cancel(self, futures=()):
        """Cancel the tasks (``client.cancel``) and end the run processes they started (the cancel event)."""
        from distributed import Event
        try:
            Event(self.cancel_event, client=self.client).set()
        finally:
            self.client.cancel(list(futures), force=True)

    def close(self):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(executor: str, workers: int, scheduler: str | None = None):
    check_executor(executor, workers, scheduler)
    return DaskExecutor(workers, scheduler) if executor == "dask" else LocalExecutor(workers)


def check_executor(executor: str, workers: int, scheduler: str | None = None):
    if executor not in EXECUTORS:
        raise ValueError(f"--executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if scheduler and executor != "dask":
        raise ValueError("--scheduler needs --executor dask")


# --------------------------------------------------------------------------------------------- progress
class CampaignProgress:
    """The campaign's progress: on a terminal a rich bar over its runs and one line per finished run; off a
    terminal (CI logs, nohup) the same lines on stderr, a line every ~30 s (runs done, elapsed, ETA) and a closing
    line; nothing when disabled. enabled: None (by the terminal), True (the bar), "log" (lines), False."""

    def __init__(self, total: int, enabled: bool | str | None = None, description: str = "campaign",
                 interval: float | None = None, running=None):
        from dem.progress import log_interval
        if enabled is None:
            self.mode = "bar" if sys.stdout.isatty() else "log"
        else:
            self.mode = "log" if enabled == "log" else ("bar" if enabled else "off")
        self.enabled = self.mode != "off"
        self.total, self.description, self.count = total, description, 0
        self.worked = 0  # runs done by this call (not skipped): the ETA's basis
        self.running = running  # None or a callable(within seconds) -> lines of the runs in progress
        self.t0 = time.perf_counter()
        self.progress = None
        self._note = ""
        self._stop = threading.Event()
        if self.mode == "bar":
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TextColumn("{task.fields[note]}"))
            self.progress.start()
            self.task = self.progress.add_task(description, total=total, note="")
        elif self.mode == "log":
            self.interval = log_interval() if interval is None else float(interval)
            self._line(f"{total} runs")
            self._beat = threading.Thread(target=self._heartbeat, name="sandswim-campaign-progress", daemon=True)
            self._beat.start()

    def _line(self, text: str):
        from dem.progress import log_line
        log_line(f"{self.description}: {text}")

    def _heartbeat(self):
        from dem.progress import _duration
        while not self._stop.wait(self.interval):
            elapsed = time.perf_counter() - self.t0
            eta = (f", ETA {_duration(elapsed / self.worked * (self.total - self.count))} at this call's pace"
                   if self.worked else "")
            busy = self.running(3 * self.interval + 60) if self.running is not None else []
            self._line(f"{self.count} of {self.total} runs done, {_duration(elapsed)} elapsed{eta}"
                       + (f" ({self._note})" if self._note else "")
                       + "".join(f"; {line}" for line in busy))

    def note(self, text: str):
        self._note = text
        if self.progress is not None:
            self.progress.update(self.task, note=text)

    def done(self, line: str, skipped: bool = False):
        self.count += 1
        self.worked += not skipped
        if self.progress is not None:
            self.progress.console.print(line)
            self.progress.advance(self.task)
        elif self.mode == "log":
            self._line(f"{line} ({self.count} of {self.total})")

    def stop(self, result: str | None = None):
        self._stop.set()
        if self.progress is not None:
            self.progress.stop()
            self.progress = None
        elif self.mode == "log" and result is not None:
            from dem.progress import _duration
            self._line(f"{result} in {_duration(time.perf_counter() - self.t0)}")


def preflight_campaign(campaign: CampaignConfig, runs: list[CampaignRun], out: Path, cache=True) -> None:
    """Everything the campaign's runs will need, checked before any run starts: the memory of every run's bed,
    the Taichi arch (probed in a fresh process: this one never initialises Taichi), the prediction grid, and
    the output folder. Raises ``PreflightError`` naming the run and the key."""
    from ..preflight import (PreflightError, check_cache, check_dem_memory, check_grid_memory, check_model,
                             check_out_dir, check_steps_memory, probe_arch)

    problems = []
    seen = set()
    for run in runs:
        key = (run.config.bed, run.config.particles, run.config.contact, run.config.run, run.config.gait)
        if key in seen:
            continue
        seen.add(key)
        try:
            check_model(run.config, 3)
            check_dem_memory(run.config, n_bodies=3)
        except PreflightError as err:
            problems.append(f"run {run.index} ({run.label()}): {err}")
    pc = campaign.campaign.prediction
    limit = max(abs(pc.grid[0]), abs(pc.grid[1]))
    for run in runs:  # the comparison predicts every gait on the connection grid: it must reach the gait's shapes
        import numpy as np
        reach = float(np.abs(run.config.gait_object().shape(np.linspace(0, 2 * np.pi, 721))).max())
        if reach > limit + 1e-12:
            problems.append(f"run {run.index} ({run.label()}): the {run.config.gait.name} gait reaches {reach:.3f} "
                            f"rad, beyond campaign.prediction.grid's {limit:g} rad; widen the grid or lower "
                            "gait.amplitude")
    try:
        check_grid_memory(int(pc.grid[2]), pc.directions, what="campaign.prediction.grid")
        check_steps_memory(pc.steps, what="campaign.prediction.steps")
    except PreflightError as err:
        problems.append(str(err))
    if problems:
        raise PreflightError("; ".join(problems))
    for arch in sorted({r.config.run.arch for r in runs}):
        probe_arch(arch)
    check_out_dir(out / "runs", what="--out")
    check_cache(cache)
    manifest = out / "campaign.json"
    if manifest.exists():  # a campaign folder is reused (skips, resumes); someone else's file is not overwritten
        try:
            ours = json.loads(manifest.read_text()).get("format") == "sandswim-campaign"
        except (OSError, UnicodeDecodeError, ValueError, AttributeError):
            ours = False
        if not ours:
            raise PreflightError(f"--out: {manifest} exists and is not a sandswim campaign manifest; choose another "
                                 "--out or move it away")


# --------------------------------------------------------------------------------------------- the campaign
def run_campaign(campaign: CampaignConfig, out_dir=None, workers: int | None = None, executor: str = "local",
                 scheduler: str | None = None, cache=True, progress=None, source=None,
                 run_function=RUN_FUNCTION, calibration_function=CALIBRATION_FUNCTION, compare: bool = True) -> dict:
    """Run every run of a campaign (skipping finished ones, resuming unfinished ones), then compare and report.

    campaign: a validated ``CampaignConfig`` (``validation.config.load_campaign``). out_dir: the campaign folder
    (default out/campaign/<name>). workers: runs at once (default [campaign].workers). executor: "local"
    (spawned processes) or "dask" (scheduler: its address; none: a LocalCluster). cache: the settled-bed cache
    (as ``run_swim``). progress: None (a bar on a terminal, lines off one), True, "log", False.
    run_function / calibration_function: "module:function" or a picklable function with run_swim's / run_drag's
    signature (tests inject fakes). compare: write the comparisons, figures and report afterwards.
    Returns {out, runs: [...outcomes], law, failed, comparison, report}. Ctrl-C (KeyboardInterrupt) cancels
    the runs (module docstring), records them as "interrupted" in the manifest and is raised again.
    """
    runs = campaign.runs()
    out = Path(out_dir) if out_dir is not None else default_out_dir(campaign)
    workers = workers or campaign.campaign.workers
    check_executor(executor, workers, scheduler)
    if campaign.campaign.law == "calibrate":
        from ..runs.drag import check_drag
        check_drag(SwimConfig.model_validate(campaign.resolved()))  # a drag that would hit a wall: refused now
    preflight_campaign(campaign, runs, out, cache)
    pool = make_executor(executor, workers, scheduler)
    outcomes: dict[int, dict] = {}
    law = campaign.campaign.law
    display = CampaignProgress(len(runs), progress, description=f"campaign {campaign.campaign.name}",
                               running=lambda within: running_runs(out, runs, outcomes, within))
    futures: dict = {}
    closing = None
    try:
        if law == "calibrate":
            base = SwimConfig.model_validate(campaign.resolved())
            display.note("calibrating the law (link drag)")
            cal_dir = out / "calibration" / base.drag_digest()
            fut = pool.submit(execute_calibration, base.resolved(), str(cal_dir), calibration_function, cache)
            futures = {fut: None}
            law = fut.result()["law_path"]
        write_manifest(out, build_manifest(campaign, runs, out, source, recorded_path(law, out), outcomes))
        display.note(f"{workers} at once")
        futures = {pool.submit(execute_run, r.config.resolved(), str(run_dir(out, r)), run_function, cache): r
                   for r in runs}
        for fut in pool.as_completed(list(futures)):
            run = futures[fut]
            try:
                result = fut.result()
            except Exception as err:  # noqa: BLE001 - e.g. a worker process that died
                result = {"status": "failed", "error": f"{type(err).__name__}: {err}", "wall_s": None}
            outcomes[run.index] = result
            write_manifest(out, build_manifest(campaign, runs, out, source, recorded_path(law, out), outcomes))
            wall = result.get("wall_s")
            display.done(f"run {run.index} [{run.label()}] {run.digest}: {result['status']}"
                         + (f" in {wall:.0f} s" if wall else "") + (f" - {result['error']}" if result.get("error")
                                                                     else ""), skipped=result["status"] == "skipped")
        done = sum(o.get("status") in ("finished", "skipped") for o in outcomes.values())
        closing = f"{done} of {len(runs)} runs finished"
    except KeyboardInterrupt:
        closing = "interrupted"
        try:
            pool.cancel(list(futures))
        finally:
            for r in runs:
                if r.index not in outcomes:
                    outcomes[r.index] = {"status": "interrupted", "error": None, "wall_s": None}
            try:
                write_manifest(out, build_manifest(campaign, runs, out, source, recorded_path(law, out), outcomes))
            except OSError:
                pass
        raise
    finally:
        display.stop(closing)
        pool.close()
    failed = [r.index for r in runs if outcomes.get(r.index, {}).get("status") != "finished"
              and outcomes.get(r.index, {}).get("status") != "skipped"]
    result = {"out": str(out), "law": law, "runs": [outcomes.get(r.index) for r in runs], "failed": failed,
              "comparison": None, "report": None}
    if compare and len(failed) < len(runs):
        from ..analysis.report import report_campaign
        result.update(report_campaign(out))
    return result


def refresh_manifest(campaign: CampaignConfig, out_dir, source=None) -> dict:
    """Rewrite a campaign folder's manifest from its config and the runs on disk, running nothing; returns it.

    For runs made outside ``run_campaign`` (one run alone: ``results/validation/continue.sh study:N``), so that the
    report sees them. A run whose folder holds its finished results (``is_finished``) is "finished"; any other
    keeps the status and wall time the old manifest gave the same digest, except that one recorded as finished
    whose results are gone is "pending" again. The law is the config's; for a calibrated campaign the law file of
    its finished calibration (OUT/calibration/<drag digest>/, ``calibrated_law``), else the old manifest's; with
    neither, an error that says to calibrate first.
    """
    out = Path(out_dir)
    old = {}
    law = campaign.campaign.law
    previous = read_manifest(out) if (out / MANIFEST_NAME).exists() else None
    if previous is not None:
        old = {r["digest"]: r for r in previous["runs"]}
    if law == "calibrate":
        cal_dir = out / "calibration" / SwimConfig.model_validate(campaign.resolved()).drag_digest()
        found = calibrated_law(cal_dir)
        law = str(found.resolve()) if found is not None else (previous or {}).get("law", "calibrate")
        if law == "calibrate":
            raise RuntimeError(f"{out}: campaign.law = \"calibrate\" and its calibration ({cal_dir}) has not "
                               "finished: run `sandswim campaign run` (or `sandswim drag` of the config into that "
                               "folder) first")
    runs = campaign.runs()
    outcomes = {}
    for run in runs:
        before = old.get(run.digest, {})
        if is_finished(run_dir(out, run), run.digest):
            outcomes[run.index] = {"status": "finished", "error": None, "wall_s": before.get("wall_s")}
        elif before and before.get("status") not in FINISHED:
            outcomes[run.index] = {k: before.get(k) for k in ("status", "error", "wall_s")}
    manifest = build_manifest(campaign, runs, out, source, recorded_path(law, out), outcomes)
    write_manifest(out, manifest)
    return manifest


def subprocess_task_main():
    """One task of ``in_subprocess``: the payload (JSON) on stdin, the result on stdout."""
    job = json.loads(sys.stdin.read())
    if job.get("parent_pid"):
        die_with_parent(int(job["parent_pid"]))
    cache = job["cache"] if isinstance(job["cache"], bool) else Path(job["cache"])
    task = {"execute_run": execute_run, "execute_calibration": execute_calibration}[job["task"]]
    try:
        result = ["ok", task(job["config"], job["dir"], job["function"], cache)]
    except Exception as err:  # noqa: BLE001 - reported to the parent
        result = ["error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}"]
    print(RESULT_MARK + json.dumps(result, default=str), flush=True)
