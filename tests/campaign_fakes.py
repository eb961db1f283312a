"""Stand-ins for ``validation.runs.swim.run_swim`` and ``validation.runs.drag.run_drag`` (same signatures), for testing
the campaign runner, comparisons and reports without Taichi or DEM.

``trivial_run``: logs each call (pid, start, end) to calls.txt and its pid to started.txt in the run folder, sleeps
``FAKE_SLEEP`` seconds (environment), writes summary.json and a stand-in swim.h5, honours a checkpoint: with a file ``interrupt`` in the run folder and no checkpoint yet it writes
checkpoint.h5 and kills its own process (a killed run); the next call resumes from it.
``kinematic_run``: a swim whose recorded motion is nonlinear RFT's own (law = the run's rft.law) in physical
units, in the exact format of run_swim's swim.h5 and summary.json, so the comparison must find DEM = RFT.
"""

import json
import os
import time
from pathlib import Path

import h5py
import numpy as np


def _log(out: Path, text: str):
    with (out / "calls.txt").open("a") as fh:
        fh.write(text + "\n")


def _summary(cfg, extra):
    s = {"config_digest": cfg.digest(), "finished": True, "cycles": cfg.gait.cycles}
    s.update(extra)
    return s


def trivial_run(cfg, out_dir, cache=True, progress=None):
    out = Path(out_dir)
    start = time.time()
    with (out / "started.txt").open("a") as fh:  # the pid of every process that started this run
        fh.write(f"{os.getpid()}\n")
    resumed = (out / "checkpoint.h5").exists()
    if (out / "interrupt").exists() and not resumed:
        (out / "checkpoint.h5").write_text("half done")
        _log(out, f"{os.getpid()} {start} killed")
        os._exit(9)
    time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
    summary = _summary(cfg, {"displacement_per_cycle": [cfg.gait.amplitude, 0.0, 0.0], "resumed": resumed})
    with h5py.File(out / "swim.h5", "w") as fh:  # a stand-in: the record group only
        fh.create_group("record")
    (out / "summary.json").write_text(json.dumps(summary))
    (out / "checkpoint.h5").unlink(missing_ok=True)
    _log(out, f"{os.getpid()} {start} {time.time()}")
    return summary


def progress_run(cfg, out_dir, cache=True, progress=None):
    """trivial_run after 100 'steps' shown on the progress display it is given (FAKE_SLEEP seconds in all)."""
    progress.start(0, 100, n_particles=10, dt=1e-3)
    for step in range(10, 101, 10):
        time.sleep(float(os.environ.get("FAKE_SLEEP", "0")) / 10)
        progress.update(step)
    progress.stop()
    return trivial_run(cfg, out_dir, cache)


def checkpointing_run(cfg, out_dir, cache=True, progress=None):
    """trivial_run, except that SIGTERM makes it 'checkpoint' as dem.simulation does: at its next 'step' (0.1 s),
    taking 1 s to write checkpoint.h5, then it ends as the signal would."""
    import signal
    out = Path(out_dir)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with (out / "started.txt").open("a") as fh:
        fh.write(f"{os.getpid()}\n")
    for _ in range(int(float(os.environ.get("FAKE_SLEEP", "0")) / 0.1)):
        if stop:
            time.sleep(1.0)
            (out / "checkpoint.h5").write_text("the step it reached")
            raise SystemExit(143)
        time.sleep(0.1)
    return trivial_run(cfg, out_dir, cache)


def failing_run(cfg, out_dir, cache=True, progress=None):
    raise RuntimeError("this run always fails")


def fake_drag(cfg, out_dir, cache=True, progress=True):
    from rft_model.laws import preset, write_law
    write_law(preset("plastic-6mm"), Path(out_dir) / "drag_law.json")
    return {"fake": True}


def kinematic_run(cfg, out_dir, cache=True, progress=None, steps_per_cycle=240, ramp_steps=12, output_every=1):
    """Record nonlinear RFT's motion (middle-link frame, world pose in m, xi in m/s) as if the DEM had swum it."""
    from rft_model.balance import Quadrature, solve_body_velocity
    from rft_model.laws import load_law
    from rft_model.predict import rft_motions
    from swimmer import se2

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    law, gait, f = load_law(cfg.rft.law), cfg.gait_object(), cfg.gait.frequency
    bl = 3 * cfg.robot.link_length
    period = 1.0 / f
    dt = period / steps_per_cycle
    cycles = cfg.gait.cycles
    motion = rft_motions(law, [gait], steps_per_cycle)[0]  # poses at every step boundary of one cycle
    g0 = np.array([0.3, 0.2, 0.4])
    poses, steps = [], []
    for k in range(cycles):
        start = g0
        for _ in range(k):
            start = se2.compose(start, motion.net * np.array([bl, bl, 1.0]))
        for j in range(steps_per_cycle + (k == cycles - 1)):
            s = ramp_steps + k * steps_per_cycle + j
            if j % output_every == 0 or j == 0 or (k == cycles - 1 and j == steps_per_cycle):
                poses.append(se2.compose(start, motion.poses[j] * np.array([bl, bl, 1.0])))
                steps.append(s)
    ramp = list(range(0, ramp_steps, output_every))
    steps = np.array(ramp + steps)
    poses = np.array([g0] * len(ramp) + poses)
    tau = 2 * np.pi * (steps - ramp_steps) / steps_per_cycle
    alpha = np.where((steps < ramp_steps)[:, None], 0.0, gait.shape(tau))
    alpha_dot = np.where((steps < ramp_steps)[:, None], 0.0, 2 * np.pi * f * gait.shape_rate(tau))
    sol = solve_body_velocity(law, gait.shape(tau), gait.shape_rate(tau), Quadrature())
    xi = sol.xi * 2 * np.pi * f * np.array([bl, bl, 1.0])
    xi[steps < ramp_steps] = 0.0
    n = len(steps)
    record = {"step": steps, "time": steps * dt, "pose": poses, "xi": xi, "alpha": alpha, "alpha_dot": alpha_dot,
              "link_force": np.zeros((n, 3, 3)), "link_torque": np.zeros((n, 3, 3)), "wrench": np.zeros((n, 3)),
              "height": np.zeros(n)}
    per_cycle = np.array([motion.net] * cycles)
    summary = _summary(cfg, {"displacement_per_cycle": per_cycle.mean(0).tolist(), "per_cycle": per_cycle.tolist(),
                             "frame": "middle", "inertial_number": 0.01, "mean_overlap_over_diameter": 0.001,
                             "max_overlap_over_diameter": 0.01, "dt": dt, "steps": ramp_steps + cycles * steps_per_cycle,
                             "steps_per_cycle": steps_per_cycle, "ramp_steps": ramp_steps, "n_particles": 0,
                             "wall_time_s_this_call": 0.0})
    with h5py.File(out / "swim.h5", "w") as fh:
        g = fh.create_group("record")
        for k, v in record.items():
            g[k] = v
        fh.attrs["format"] = "sandswim-swim"
    (out / "summary.json").write_text(json.dumps(summary))
    return summary


#: wall clearance per cycle [particle diameters] of kinematic_run_near_walls, by gait (test_contrast's groups)
NEAR_WALLS = {"cw": [30.0, 2.0], "ccw": [30.0, 30.0], "butterfly": [1.0, 30.0]}


def kinematic_run_near_walls(cfg, out_dir, **kw):
    """kinematic_run with summary.json's wall_clearance set from ``NEAR_WALLS`` (butterfly, else by direction)."""
    summary = kinematic_run(cfg, out_dir, **kw)
    key = "butterfly" if cfg.gait.name == "butterfly" else cfg.gait.direction
    summary["wall_clearance"] = {"diameters": {"per_cycle": NEAR_WALLS[key]}}
    (Path(out_dir) / "summary.json").write_text(json.dumps(summary))
    return summary
