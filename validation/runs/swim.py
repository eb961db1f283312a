"""One robot in one bed: couple ``swimmer.robot`` to a ``dem`` engine, record, and measure the swimming.

Set-up: the robot starts straight, centred in the bed's footprint (or ``robot.start_x`` from its centre along x),
its middle link along +x, its top ``robot.burial_depth`` below the settled free surface; overlapping particles are removed and the bed resettles
(``validation.runs.medium.bury``). The drive ramps smoothly from the straight shape to the gait's tau = 0 shape over
``gait.ramp_cycles`` periods, then runs ``gait.cycles`` cycles. The time step is the configured (or derived) one,
shortened so that a period and the ramp are whole numbers of steps: every cycle starts exactly on a step.

Per step (the coupling observer runs after every engine step; the order matches dem.step's velocity Verlet):
  W(t) = the links' wrenches -> robot half kick -> [record] -> robot half kick -> drift to t + dt ->
  set the links' poses/twists -> engine step (forces at t + dt).
Snapshots (``SliceSnapshots``, ``snapshots.h5``, ``run.snapshot_frames`` frames, f32): the particles of a
horizontal slab at the robot's mid-height +- one diameter and the link poses, for animations
(``validation.analysis.swim_views``); an observer that only reads, not part of the run digest.
Recorded every ``run.output_every`` steps and at every cycle start: time, pose (middle-link frame, world, m and
rad), body velocity xi (middle-link frame components), alpha, alpha_dot, each link's force and torque (world,
about the link centre), the net planar wrench, and where the engine reports them the force on each face of each link
(``face_force`` (3, 6, 3) [N, world] and ``face_force_link`` on each link's own axes: along, across, vertical;
``validation.runs.faces``). The record and the robot's state travel in every checkpoint, so
a resumed run equals an unbroken one.

The run stores its record in the middle-link frame only: frames that depend on an RFT law (the optimal frame)
or on a choice of comparison (``rft.frame``) are computed by ``validation.analysis.compare`` with the campaign's
law, so they can change without rerunning the DEM (the run digest leaves [rft] out). Results (``summary.json``
and ``swim.h5`` in the run directory): the net displacement of each cycle, from that cycle's starting
middle-link frame, in body lengths and radians (directly comparable with ``sandswim predict --frame middle``);
their mean; the inertial number; the mean and largest particle overlaps; ``vertical`` (height and vertical forces);
``surface_heave`` (``surface_heave``: the free surface over each link at the end of the run against the far-field
surface, from the final particle state; an output, not in the run digest); ``wall_clearance`` (the least distance
of a link corner to a side wall, per cycle: the links do not collide with the container, see ``wall_clearance``).
"""

from __future__ import annotations

import json
import math
import time as wallclock
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from dem.io import atomic_path, atomic_write_text
from swimmer import se2
from swimmer.robot import Drive, Robot, RobotState, planar_wrench

from .faces import FACE_LINK_UNITS, FACE_NAMES, FACE_RULE, FACE_UNITS, face_force_reader, on_link_axes
from .medium import bury, dem_model, ensure_runtime, make_engine, settled_bed

RECORD_FIELDS = ("step", "time", "pose", "xi", "alpha", "alpha_dot", "link_force", "link_torque", "wrench",
                 "height")
#: recorded too when the engine reports per-face forces (validation.runs.faces): (3, 6, 3) per row
FACE_FIELDS = ("face_force", "face_force_link")


@dataclass(frozen=True)
class Schedule:
    dt: float
    ramp_steps: int
    steps_per_cycle: int
    cycles: int

    @property
    def total_steps(self) -> int:
        return self.ramp_steps + self.cycles * self.steps_per_cycle

    def cycle_start(self, k: int) -> int:
        return self.ramp_steps + k * self.steps_per_cycle


def make_schedule(cfg, dt_max: float) -> Schedule:
    period = 1.0 / cfg.gait.frequency
    steps_per_cycle = int(math.ceil(period / dt_max - 1e-9))
    dt = period / steps_per_cycle
    ramp_steps = int(round(cfg.gait.ramp_cycles * period / dt))
    return Schedule(dt=dt, ramp_steps=ramp_steps, steps_per_cycle=steps_per_cycle, cycles=cfg.gait.cycles)


def make_robot(cfg, schedule: Schedule) -> Robot:
    drive = Drive(gait=cfg.gait_object(), frequency=cfg.gait.frequency, ramp_time=schedule.ramp_steps * schedule.dt)
    return Robot(geometry=cfg.geometry(), drive=drive, vertical=cfg.robot.vertical)


def initial_robot_state(cfg, surface_height: float) -> RobotState:
    b, r = cfg.bed, cfg.robot
    z = surface_height - r.burial_depth - 0.5 * r.link_height
    return RobotState(pose=np.array([0.5 * b.length + r.start_x, 0.5 * b.width, 0.0]), height=float(z))


class RobotCoupling:
    """The observer that drives the robot, integrates its free pose, and records it (see the module docstring)."""

    def __init__(self, robot: Robot, state: RobotState, schedule: Schedule, output_every: int, engine):
        from dem.simulation import Periodic

        self.trigger = Periodic(1)
        self.robot, self.rs, self.schedule, self.output_every, self.engine = robot, state, schedule, output_every, engine
        self.face_reader = face_force_reader(engine)
        self.record = {k: [] for k in RECORD_FIELDS + (FACE_FIELDS if self.face_reader is not None else ())}
        # (mean, max particle/wall overlap, max body overlap [m], inside-box events so far) per output step
        self.overlaps = []
        self.inside_offset = 0  # inside-box events of the engines before the last resume
        self._positions = None
        self.last_step = -1  # the last step whose wrench was taken: a resumed run does not take it twice

    # -- the step -------------------------------------------------------------------------------------------
    def _wrench(self, sim):
        forces, torques = self.engine.body_wrenches(sim.state)
        if self._positions is None:  # the link centres the engine used for these wrenches
            self._positions = self.robot.link_frames(self.rs)[0]
        return forces, torques, planar_wrench(self._positions, forces, torques)

    def _advance_and_set(self, sim, forces, wrench):
        dt = self.schedule.dt
        self.robot.kick(self.rs, wrench, forces[:, 2].sum(), 0.5 * dt)
        self.robot.drift(self.rs, dt)
        pos, rot, vel, ang = self.robot.link_frames(self.rs)
        self.engine.set_bodies(sim.state, pos, rot, vel, ang)
        self._positions = pos

    def start(self, sim):
        if sim.step == 0 and self.last_step < 0:  # fresh run: the bed resettled with the links held here
            forces, torques, wrench = self._wrench(sim)
            self._record(sim, forces, torques, wrench)
            self._advance_and_set(sim, forces, wrench)
            self.last_step = 0

    def observe(self, sim):
        if sim.step <= self.last_step:
            return
        self.last_step = sim.step
        dt = self.schedule.dt
        forces, torques, wrench = self._wrench(sim)
        self.robot.kick(self.rs, wrench, forces[:, 2].sum(), 0.5 * dt)
        if self._due(sim.step):
            self._record(sim, forces, torques, wrench)
        if sim.step < self.schedule.total_steps:
            self._advance_and_set(sim, forces, wrench)

    def _due(self, step):
        s = self.schedule
        at_cycle_start = step >= s.ramp_steps and (step - s.ramp_steps) % s.steps_per_cycle == 0
        return step % self.output_every == 0 or at_cycle_start or step == s.total_steps

    def _record(self, sim, forces, torques, wrench):
        rs, drive = self.rs, self.robot.drive
        xi = self.robot.body_velocity(rs.pose, rs.time, rs.momentum)
        row = {"step": sim.step, "time": rs.time, "pose": rs.pose.copy(), "xi": xi,
               "alpha": drive.shape(rs.time), "alpha_dot": drive.shape_rate(rs.time), "link_force": forces,
               "link_torque": torques, "wrench": wrench, "height": rs.height}
        if self.face_reader is not None:  # the faces of the same force evaluation, and on each link's own axes
            faces = self.face_reader(sim.state)[:3]
            row["face_force"] = faces
            row["face_force_link"] = on_link_axes(faces, sim.state.body_rotation.to_numpy()[:3])
        for k, v in row.items():
            self.record[k].append(np.asarray(v, float) if k != "step" else int(v))
        if sim.step % self.output_every == 0:
            from dem.diagnostics import overlap_stats
            stats = overlap_stats(self.engine, sim.state)
            self.overlaps.append((stats["mean_overlap"], stats["max_overlap"], stats["body_max_overlap"],
                                  self.inside_offset + stats["inside_box_events"]))

    # -- checkpointing --------------------------------------------------------------------------------------
    def extra_state(self) -> dict:
        out = {"robot": self.rs.to_dict(), "overlaps": np.asarray(self.overlaps, float).reshape(-1, 4),
               "inside_box_events": int(self.inside_offset + self.engine.inside_box_events),
               "last_step": int(self.last_step)}
        out["record"] = {k: np.asarray(v) for k, v in self.record.items()}
        return out

    def restore(self, extra: dict):
        self.rs = RobotState.from_dict(extra["robot"])
        self.last_step = int(extra["last_step"])
        self.overlaps = [tuple(x) for x in np.asarray(extra["overlaps"]).reshape(-1, 4)]
        self.inside_offset = int(extra.get("inside_box_events", 0))
        rec = extra["record"]
        if any(k not in rec for k in FACE_FIELDS):  # a checkpoint recorded without face forces goes on without them
            self.face_reader = None
        fields = RECORD_FIELDS + (FACE_FIELDS if self.face_reader is not None else ())
        self.record = {k: [np.asarray(x) if k != "step" else int(x) for x in np.asarray(rec[k])] for k in fields}


SNAPSHOT_UNITS = {"step": "1", "time": "s", "offset": "1 (frame k's particles: offset[k]:offset[k+1])",
                  "position": "m (world)", "speed": "m/s", "slab_height": "m (the robot's mid-height)",
                  "link_pose": "m, m, rad (each link's centre and heading in the world: back, middle, front)",
                  "body_pose": "m, m, rad (middle-link frame in the world)"}


class SliceSnapshots:
    """A light observer for animations: every ``every`` steps, the particles in the horizontal slab
    |z - h| <= ``half_thickness`` around the robot's mid-height h (positions and speeds |v|, f32) and the poses of
    the links and of the body frame, appended to ``path`` (``snapshots.h5``, layout ``SNAPSHOT_UNITS``).

    It only reads (``sim.snapshot()``, the coupling's robot state), so a run is bitwise the same with or without
    it, and it is not part of the run digest. Put it before the coupling in the observer list: it then sees the
    links where the engine had them for this step. On a resumed run, frames after the checkpoint are dropped
    (they are written again); an unreadable file is started afresh.
    """

    def __init__(self, path, every: int, coupling, half_thickness: float, resume_step: int | None = None,
                 attrs: dict | None = None):
        from dem.simulation import Periodic

        self.path, self.coupling, self.half_thickness = Path(path), coupling, float(half_thickness)
        self.trigger = Periodic(int(every))
        self.attrs = attrs or {}
        self.last_step = -1
        if resume_step is None:
            self.path.unlink(missing_ok=True)
        else:
            self.last_step = self._truncate(int(resume_step))

    def _truncate(self, step: int) -> int:
        """Drop frames after ``step``; the last step kept (-1: none)."""
        if not self.path.exists():
            return -1
        try:
            with h5py.File(self.path, "a") as f:
                steps = f["step"][()]
                keep = int(np.searchsorted(steps, step, side="right"))
                n_particles = int(f["offset"][keep])
                for name in ("step", "time", "slab_height", "link_pose", "body_pose"):
                    f[name].resize(keep, axis=0)
                f["offset"].resize(keep + 1, axis=0)
                for name in ("position", "speed"):
                    f[name].resize(n_particles, axis=0)
                return int(steps[keep - 1]) if keep else -1
        except (OSError, KeyError, ValueError):
            self.path.unlink(missing_ok=True)
            return -1

    def start(self, sim):
        self.observe(sim)  # before the coupling's start moves the links for the first step

    def observe(self, sim):
        if sim.step <= self.last_step or not self.trigger.fires(sim.step):
            return
        snap = sim.snapshot()
        height = float(self.coupling.rs.height)
        sel = np.abs(snap["position"][:, 2] - height) <= self.half_thickness
        rot = snap["body_rotation"]
        links = np.c_[snap["body_position"][:, :2], np.arctan2(rot[:, 1, 0], rot[:, 0, 0])]
        self._append(sim.step, float(self.coupling.rs.time), height, snap["position"][sel],
                     np.linalg.norm(snap["velocity"][sel], axis=1), links, self.coupling.rs.pose)
        self.last_step = sim.step

    def _append(self, step, time, height, position, speed, links, body):
        f32 = np.float32
        with h5py.File(self.path, "a") as f:
            if "step" not in f:
                for name, shape, dtype in (("step", (), np.int64), ("time", (), np.float64),
                                           ("slab_height", (), f32), ("link_pose", (3, 3), f32),
                                           ("body_pose", (3,), f32), ("position", (3,), f32), ("speed", (), f32)):
                    f.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype, chunks=True)
                f.create_dataset("offset", data=np.zeros(1, np.int64), maxshape=(None,), chunks=True)
                for name, unit in SNAPSHOT_UNITS.items():
                    f[name].attrs["units"] = unit
                f.attrs.update({"format": "sandswim-snapshots", "format_version": 1,
                                "half_thickness": self.half_thickness, **self.attrs})
            k, n0 = f["step"].shape[0], int(f["offset"][-1])
            rows = {"step": step, "time": time, "slab_height": height, "link_pose": links, "body_pose": body}
            for name, value in rows.items():
                f[name].resize(k + 1, axis=0)
                f[name][k] = value
            for name, value in (("position", position), ("speed", speed)):
                f[name].resize(n0 + len(value), axis=0)
                f[name][n0:] = np.asarray(value, f32)
            f["offset"].resize(k + 2, axis=0)
            f["offset"][k + 1] = n0 + len(position)


def snapshot_observer(cfg, out: Path, schedule, coupling, resume_step=None):
    """The run's SliceSnapshots (``run.snapshot_frames`` frames over the whole run), or None when 0."""
    frames = cfg.run.snapshot_frames
    if frames <= 0:
        return None
    every = max(1, math.ceil(schedule.total_steps / frames))
    r = cfg.robot
    attrs = {"link_half_extents": coupling.robot.half_extents(), "particle_diameter": cfg.particles.diameter,
             "bed_footprint": np.array([cfg.bed.length, cfg.bed.width]), "every": every,
             "ramp_steps": schedule.ramp_steps, "steps_per_cycle": schedule.steps_per_cycle,
             "cycles": schedule.cycles, "dt": schedule.dt, "config_digest": cfg.digest(),
             "body_length": 3 * r.link_length}
    return SliceSnapshots(out / "snapshots.h5", every, coupling, cfg.particles.diameter, resume_step, attrs)


def swim_model_and_schedule(cfg):
    """The DEM model of a swim, with its time step shortened to fit whole steps in a period and the ramp."""
    base = dem_model(cfg, 3)
    radius = 0.5 * cfg.particles.diameter * (1 - cfg.bed.polydispersity)
    mass = cfg.particles.density * 4 / 3 * math.pi * radius**3
    schedule = make_schedule(cfg, base.resolve_dt(radius, mass, n_bodies=3))
    return base.replace(dt=schedule.dt), schedule


def prepare_fresh(cfg, bed, model, schedule):
    """Bury the straight robot in a settled bed: (engine, state, coupling, setup info)."""
    robot = make_robot(cfg, schedule)
    rs = initial_robot_state(cfg, float(bed.info["surface_height"]))
    pos, rot, _, _ = robot.link_frames(rs)
    setup = bury(cfg, bed, pos, rot, robot.half_extents(), model=model)
    coupling = RobotCoupling(robot, rs, schedule, cfg.run.output_every, setup.engine)
    info = {"surface_height": setup.surface_height, "removed_particles": setup.removed,
            "n_particles": setup.state.n_particles}
    return setup.engine, setup.state, coupling, info


def run_swim(cfg, out_dir, cache=True, progress="auto", stop_after=None) -> dict:
    """Run (or resume, or skip if finished) one swim in ``out_dir``; returns the summary.

    ``stop_after``: stop after this many steps of this call (a checkpoint is written), to split a run.
    """
    from dem.checkpoint import read_checkpoint
    from dem.simulation import Simulation
    from dem.state import State

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary_path, checkpoint_path = out / "summary.json", out / "checkpoint.h5"
    digest = cfg.digest()
    if summary_path.exists():
        done = json.loads(summary_path.read_text())
        if done.get("config_digest") == digest:
            return done
    from validation.preflight import check_swim
    check_swim(cfg, out)  # memory, the checkpoint's config, the folder: all before config.json and any DEM work
    atomic_write_text(out / "config.json", json.dumps(cfg.resolved(), indent=2))
    ensure_runtime(cfg)
    t0 = wallclock.perf_counter()

    model, schedule = swim_model_and_schedule(cfg)
    resumed = checkpoint_path.exists()
    if resumed:
        ck = read_checkpoint(checkpoint_path)
        if ck.extra_state.get("config_digest") != digest:
            raise ValueError(f"{checkpoint_path} belongs to another configuration; use another output directory")
        state = State.from_numpy(ck.state)
        engine = make_engine(cfg, model)
        coupling = RobotCoupling(make_robot(cfg, schedule), RobotState(), schedule, cfg.run.output_every, engine)
        coupling.restore(ck.extra_state)
        setup_info = ck.extra_state["setup"]
        start_step = ck.step
    else:
        bed, _ = settled_bed(cfg, cache=cache)
        engine, state, coupling, setup_info = prepare_fresh(cfg, bed, model, schedule)
        start_step = 0

    def extra():
        d = coupling.extra_state()
        d.update({"config_digest": digest, "setup": setup_info})
        return d

    snapshots = snapshot_observer(cfg, out, schedule, coupling, start_step if resumed else None)
    sim = Simulation(engine, state, observers=[o for o in (snapshots, coupling) if o is not None],
                     checkpoint_path=checkpoint_path,
                     checkpoint_every=cfg.run.checkpoint_every, extra_state=extra, step=start_step,
                     progress=progress)
    remaining = schedule.total_steps - sim.step
    n = remaining if stop_after is None else min(remaining, int(stop_after))
    sim.run(n)
    if sim.step < schedule.total_steps:
        return {"finished": False, "step": sim.step, "total_steps": schedule.total_steps}
    summary = analyse(cfg, schedule, coupling, setup_info)
    summary["surface_heave"] = surface_heave_summary(cfg, state.to_numpy(), setup_info.get("surface_height"))
    summary.update({"config_digest": digest, "wall_time_s_this_call": wallclock.perf_counter() - t0,
                    "finished": True})
    write_swim_h5(out / "swim.h5", cfg, coupling, summary)
    atomic_write_text(summary_path, json.dumps(summary, indent=2))
    checkpoint_path.unlink(missing_ok=True)
    return summary


def cycle_displacements(cfg, schedule: Schedule, record: dict, whole_only: bool = False):
    """Net (x, y, theta) of each cycle in its starting middle-link frame, x and y in body lengths, shape
    (cycles, 3). ``whole_only``: the cycles the record has reached the end of (an unfinished run's record),
    else every cycle of the schedule must be recorded."""
    steps = np.asarray(record["step"])
    poses = np.asarray(record["pose"]).reshape(-1, 3)
    index = {int(s): i for i, s in enumerate(steps)}
    bl = 3 * cfg.robot.link_length
    out = []
    for k in range(schedule.cycles):
        if whole_only and schedule.cycle_start(k + 1) not in index:
            break
        a, b = index[schedule.cycle_start(k)], index[schedule.cycle_start(k + 1)]
        d = se2.relative(poses[a], poses[b])
        out.append([d[0] / bl, d[1] / bl, d[2]])
    return np.array(out).reshape(-1, 3)


def cycles_so_far(out_dir) -> dict:
    """The whole cycles of a swim so far, finished or not: per_cycle (x, y, theta as summary.json) from its
    summary.json when it is finished, else from the record in its checkpoint.h5 (a run going on, or stopped by
    a signal or a session's end), with step, total_steps and finished. Reads files only (no Taichi)."""
    from dem.checkpoint import read_checkpoint
    from validation.config import SwimConfig

    out = Path(out_dir)
    if not (out / "config.json").exists():
        raise ValueError(f"{out}: no config.json (not a swim folder, or it never started)")
    cfg = SwimConfig.model_validate(json.loads((out / "config.json").read_text()))
    _, schedule = swim_model_and_schedule(cfg)
    base = {"digest": cfg.digest(), "cycles": schedule.cycles, "total_steps": schedule.total_steps,
            "units": "x, y in body lengths; theta in rad"}
    summary_path = out / "summary.json"
    if summary_path.exists():
        done = json.loads(summary_path.read_text())
        if done.get("config_digest") == base["digest"] and done.get("finished", True):
            return {**base, "finished": True, "step": schedule.total_steps, "per_cycle": done["per_cycle"]}
    if not (out / "checkpoint.h5").exists():
        raise ValueError(f"{out}: neither a finished summary.json nor a checkpoint.h5 (no step recorded yet)")
    ck = read_checkpoint(out / "checkpoint.h5")
    per_cycle = cycle_displacements(cfg, schedule, ck.extra_state["record"], whole_only=True)
    return {**base, "finished": False, "step": ck.step, "per_cycle": per_cycle.tolist()}


def analyse(cfg, schedule, coupling, setup_info) -> dict:
    record = {k: np.asarray(v) for k, v in coupling.record.items()}
    per_cycle = cycle_displacements(cfg, schedule, record)
    result = {"displacement_per_cycle": per_cycle.mean(0).tolist(), "cycles": schedule.cycles,
              "per_cycle": per_cycle.tolist(), "frame": "middle", "units": "x, y in body lengths; theta in rad"}
    # Inertial number I = gamma_dot d / sqrt(P / rho_p) with gamma_dot = U / d (an upper estimate), i.e.
    # I = U / sqrt(P / rho_p): U the fastest link-tip speed of the gait (after the ramp), P the lithostatic pressure
    # at the robot's mid-depth (solid fraction 0.6).
    alpha_dot = record["alpha_dot"][np.asarray(record["step"]) >= schedule.ramp_steps]  # the gait, not the ramp
    tip_speed = float(np.max(np.abs(alpha_dot)) * cfg.robot.link_length) if len(alpha_dot) else 0.0
    depth = cfg.robot.burial_depth + 0.5 * cfg.robot.link_height
    pressure = 0.6 * cfg.particles.density * 9.81 * depth
    result["inertial_number"] = tip_speed / math.sqrt(pressure / cfg.particles.density)
    ov = np.asarray(coupling.overlaps, float).reshape(-1, 4)
    d = cfg.particles.diameter
    result["mean_overlap_over_diameter"] = float(ov[:, 0].mean() / d) if len(ov) else 0.0
    result["max_overlap_over_diameter"] = float(ov[:, 1].max() / d) if len(ov) else 0.0
    # Body overlaps, and contacts with a sphere's centre inside a link (each a sign of too coarse a time step):
    result["max_body_overlap_over_diameter"] = float(ov[:, 2].max() / d) if len(ov) else 0.0
    result["inside_box_events"] = int(coupling.inside_offset + coupling.engine.inside_box_events)
    # The vertical: with robot.vertical the height is free (gravity and the particles' lift act on it); without,
    # it is held and the constraint supplies m g - F_z. F_z: the particles' total vertical force on the links.
    height, lift = record["height"], record["link_force"][:, :, 2].sum(axis=1)
    weight = cfg.robot.total_mass * coupling.robot.gravity
    result["vertical"] = {"free": bool(cfg.robot.vertical), "height_start": float(height[0]),
                          "height_end": float(height[-1]), "height_min": float(height.min()),
                          "mean_particle_force_z": float(lift.mean()),
                          "mean_constraint_force_z": 0.0 if cfg.robot.vertical else float(weight - lift.mean()),
                          "units": "m; N (z up)"}
    result["wall_clearance"] = wall_clearance(cfg, schedule, record)
    result.update({"dt": schedule.dt, "steps": schedule.total_steps, "steps_per_cycle": schedule.steps_per_cycle,
                   "ramp_steps": schedule.ramp_steps, **setup_info})
    return result


def wall_clearance(cfg, schedule: Schedule, record: dict) -> dict:
    """summary.json ``wall_clearance``: the least distance [m] from any link box corner to a side wall of the bed
    (x = 0, x = bed.length, y = 0, y = bed.width), over the recorded samples of each cycle (``per_cycle``) and of
    the whole run (``min``, and ``wall``: which wall). The links collide with particles only, never with the
    container, so a negative value is a link through a wall; within a few diameters the wall shapes the flow.
    ``diameters``: the same in particle diameters."""
    from swimmer.geometry import link_corners

    steps = np.asarray(record["step"])
    corners = link_corners(np.asarray(record["pose"]), np.asarray(record["alpha"]), cfg.robot.link_length,
                           cfg.robot.link_width)                           # (samples, 3, 4, 2)
    x, y = corners[..., 0].reshape(len(steps), -1), corners[..., 1].reshape(len(steps), -1)
    gaps = np.stack([x.min(1), cfg.bed.length - x.max(1), y.min(1), cfg.bed.width - y.max(1)], 1)  # (samples, 4)
    per_cycle = []
    for k in range(schedule.cycles):
        sel = (steps >= schedule.cycle_start(k)) & (steps <= schedule.cycle_start(k + 1))
        per_cycle.append(float(gaps[sel].min()) if sel.any() else float("nan"))
    walls = ("x=0", "x=length", "y=0", "y=width")
    d = cfg.particles.diameter
    least = float(gaps.min())
    return {"per_cycle": per_cycle, "min": least, "wall": walls[int(np.argmin(gaps.min(0)))],
            "diameters": {"per_cycle": [c / d for c in per_cycle], "min": least / d}, "units": "m"}


def cycles_clear_of_walls(summary: dict, min_diameters: float) -> int | None:
    """How many leading cycles of a run keep every link corner at least ``min_diameters`` particle diameters from
    the side walls (summary.json ``wall_clearance.diameters.per_cycle``): the first cycle closer than that and
    every later one are wall-driven (the walls shape the flow and the links pass through them unhindered; once
    the wall has shaped the bed's state, later cycles inherit it). None: the summary has no wall_clearance (a
    run from before it was recorded), so nothing can be said."""
    per_cycle = ((summary.get("wall_clearance") or {}).get("diameters") or {}).get("per_cycle")
    if per_cycle is None:
        return None
    close = [k for k, c in enumerate(per_cycle) if not c >= min_diameters]  # (nan: no samples: not clear)
    return close[0] if close else len(per_cycle)


#: columns of the heave measure, in particle diameters: the settled bed's own surface rule (``dem.bed.surface_height``:
#: the highest sphere top in 2d x 2d columns), so the far-field surface compares with the bed's initial one
HEAVE_COLUMN_DIAMETERS = 2.0
#: columns this many diameters from a side wall are left out of the far field (wall layering)
HEAVE_WALL_DIAMETERS = 2.0


def surface_heave(position, radius, link_centres, link_rotations, half_extents, footprint, column: float,
                  far_margin: float, wall_margin: float, fallback_reference: float | None = None) -> dict:
    """The free surface over each link against the far field, from one particle state (numpy, no kernels).

    The footprint [0, footprint[0]] x [0, footprint[1]] is cut into square columns of side ``column``; a column's
    surface is its highest sphere top max(z + r) (``dem.bed.surface_height``'s rule). A column belongs to link j
    when its centre lies in the link's horizontal footprint (|a| <= hx, |b| <= hy on the link's own horizontal axes
    a, b); the far field is every column whose centre is more than ``far_margin`` from every link's footprint and at
    least ``wall_margin`` from the side walls, its surface the median of theirs. The reference surface is the far
    field's, or ``fallback_reference`` when no column is far enough (``reference`` says which). Heave = column
    surface - reference [m]: the median (robust to a sphere thrown up over one column) and the max per link and
    over every column above the robot; cover = median column surface over a link - the link's top (centre z + hz)
    [m]. Empty columns are ignored. position (N, 3), radius (N,), link_centres (B, 3), link_rotations (B, 3, 3),
    half_extents (B, 3) [m]."""
    position, radius = np.asarray(position, float), np.asarray(radius, float)
    centres, rotations = np.asarray(link_centres, float), np.asarray(link_rotations, float)
    half = np.asarray(half_extents, float)
    nx, ny = (max(1, int(math.ceil(footprint[i] / column - 1e-9))) for i in (0, 1))
    ix = np.clip(np.floor(position[:, 0] / column).astype(int), 0, nx - 1)
    iy = np.clip(np.floor(position[:, 1] / column).astype(int), 0, ny - 1)
    tops = np.full(nx * ny, -np.inf)
    np.maximum.at(tops, ix * ny + iy, position[:, 2] + radius)
    gx, gy = np.meshgrid((np.arange(nx) + 0.5) * column, (np.arange(ny) + 0.5) * column, indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel(), np.zeros(nx * ny)], axis=1)           # column centres (nx ny, 3)
    local = np.einsum("bji,bcj->bci", rotations, xy[None] - np.c_[centres[:, :2], np.zeros(len(centres))][:, None])
    out_a = np.maximum(np.abs(local[..., 0]) - half[:, None, 0], 0.0)
    out_b = np.maximum(np.abs(local[..., 1]) - half[:, None, 1], 0.0)
    over = (out_a == 0) & (out_b == 0) & np.isfinite(tops)[None]               # (B, columns)
    distance = np.hypot(out_a, out_b).min(axis=0)
    inside = ((xy[:, 0] >= wall_margin) & (xy[:, 0] <= footprint[0] - wall_margin)
              & (xy[:, 1] >= wall_margin) & (xy[:, 1] <= footprint[1] - wall_margin))
    far = (distance > far_margin) & inside & np.isfinite(tops)
    far_surface = float(np.median(tops[far])) if far.any() else None
    reference = far_surface if far_surface is not None else fallback_reference
    link_top = centres[:, 2] + half[:, 2]

    def stat(values, f, minus=0.0):
        return float(f(values) - minus) if values.size and minus is not None else None

    per_link = {"columns": [], "surface_median": [], "surface_max": [], "cover_median": [], "heave_median": [],
                "heave_max": []}
    for j in range(len(centres)):
        t = tops[over[j]]
        per_link["columns"].append(int(t.size))
        per_link["surface_median"].append(stat(t, np.median))
        per_link["surface_max"].append(stat(t, np.max))
        per_link["cover_median"].append(stat(t, np.median, link_top[j]))
        per_link["heave_median"].append(stat(t, np.median, reference))
        per_link["heave_max"].append(stat(t, np.max, reference))
    robot = tops[over.any(axis=0)]
    return {"far_field_surface": far_surface, "n_far_columns": int(far.sum()),
            "reference": "far_field" if far_surface is not None else (
                "fallback" if fallback_reference is not None else None),
            "reference_surface": None if reference is None else float(reference),
            "heave_median": stat(robot, np.median, reference), "heave_max": stat(robot, np.max, reference),
            "per_link": per_link}


def surface_heave_summary(cfg, state: dict, initial_surface) -> dict:
    """summary.json ``surface_heave``: ``surface_heave`` of the final particle state (``State.to_numpy()``) for the
    config's robot (the first three bodies: back, middle, front), with column 2 d, far field more than
    burial_depth + link_height (the link's bottom depth: a 45 degree spread) from every link, walls 2 d, and the
    settled bed's surface before burial (same rule, every column) as the reference where no column is that far
    (``reference`` "initial_surface"); beside it the nominal cover burial_depth."""
    d, r, b = cfg.particles.diameter, cfg.robot, cfg.bed
    far_margin = r.burial_depth + r.link_height
    initial = None if initial_surface is None else float(initial_surface)
    out = surface_heave(state["position"], state["radius"], state["body_position"][:3], state["body_rotation"][:3],
                        state["body_half_extents"][:3], (b.length, b.width), HEAVE_COLUMN_DIAMETERS * d, far_margin,
                        HEAVE_WALL_DIAMETERS * d, fallback_reference=initial)
    if out["reference"] == "fallback":
        out["reference"] = "initial_surface"
    far = out["far_field_surface"]
    out.update({"initial_surface": initial,
                "far_field_change": None if far is None or initial is None else far - initial,
                "cover_nominal": float(r.burial_depth), "column": HEAVE_COLUMN_DIAMETERS * d,
                "far_margin": far_margin, "wall_margin": HEAVE_WALL_DIAMETERS * d,
                "definition": "column surface = highest sphere top in square columns of side `column`; heave = "
                              "column surface over a link - reference_surface (the median far-field column "
                              "surface: columns more than far_margin from every link and wall_margin from the "
                              "walls; else the bed's surface before burial); median and max per link (back, "
                              "middle, front) and over the robot; cover = median column surface over a link - "
                              "that link's top; at the end of the run",
                "units": "m"})
    return out


def write_swim_h5(path: Path, cfg, coupling, summary):
    record = {k: np.asarray(v) for k, v in coupling.record.items()}
    units = {"step": "1", "time": "s", "pose": "m, m, rad (middle-link frame in the world)",
             "xi": "m/s, m/s, rad/s (middle-link frame components)", "alpha": "rad", "alpha_dot": "rad/s",
             "link_force": "N (world, links back/middle/front)", "link_torque": "N m (world, about link centres)",
             "wrench": "N, N, N m (planar, torque about the world origin)", "height": "m",
             "face_force": FACE_UNITS + "; links back/middle/front", "face_force_link": FACE_LINK_UNITS}
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        g = f.create_group("record")
        for k, v in record.items():
            g[k] = v
            g[k].attrs["units"] = units[k]
        f["displacement_per_cycle"] = np.asarray(summary["per_cycle"])
        f["displacement_per_cycle"].attrs["units"] = "BL, BL, rad (each cycle's starting middle-link frame)"
        if "face_force" in record:
            g["face_force"].attrs.update({"face_names": json.dumps(list(FACE_NAMES)), "rule": FACE_RULE})
        f.attrs.update({"config": json.dumps(cfg.resolved()), "summary": json.dumps(summary),
                        "conventions": "z up; body frame at the middle link's midpoint, +x towards the front "
                                       "link; alpha1 = middle - back, alpha2 = front - middle orientation",
                        "format": "sandswim-swim", "format_version": 2})
