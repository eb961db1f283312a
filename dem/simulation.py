"""The run loop: step the engine, call observers on their triggers, checkpoint, catch blow-ups.

Observers (HOOMD's writers / OpenMM's reporters): any object with a ``trigger`` (something
with ``fires(step) -> bool`` and ``next_step(after) -> int``, e.g. :class:`Periodic`) and an
``observe(sim)`` method; optional ``start(sim)`` (called once before the first step of a run)
and ``close()`` (called by :meth:`Simulation.close`). An observer sees the state *after*
``sim.step`` steps; it reads particle data through :meth:`Simulation.snapshot` (one host copy
per step, shared by all observers) and must not change the state, except a driver that sets
the bodies' pose and twist for the next step (``engine.set_bodies``), which is exactly what a
robot coupling needs: with a ``Periodic(1)`` trigger it runs after every step, i.e. before the
next one.

Order within a run, for each step number s reached (s = start+1, ..., end):

1. ``engine.step(state, k)`` for the k steps up to the next event (no Python work between);
2. every ``health_every`` steps and before each checkpoint: ``dem.diagnostics.health(engine, state)``; a blow-up
   raises :class:`BlowUpError` naming the step, the particle and the reason, and keeps the last
   good checkpoint (the bad state is never checkpointed);
3. observers whose trigger fires at s, in the order given;
4. a checkpoint when s is a multiple of ``checkpoint_every`` (atomic write), and always at the
   end of :meth:`Simulation.run`;
5. a SIGINT or SIGTERM that arrived since the last event (Ctrl-C, kill, a session or batch time limit): with a
   checkpoint path, the health check and a checkpoint of step s (so the run resumes from where it was stopped,
   not from the last periodic checkpoint), the progress display's closing line ("stopped at step s"), then the
   signal's own handler (KeyboardInterrupt, the CLI's Terminated, or the default action). The handlers are only
   deferred while ``run`` steps, in the main thread; a second SIGINT acts at once, a repeated SIGTERM changes
   nothing. A signal the process ignores (SIG_IGN) stays ignored.

The checkpoint (:mod:`dem.checkpoint`) stores ``state.to_numpy()`` and the step counter, plus
``extra_state``: the dict returned by the ``extra_state`` callable given to the simulation
(the robot's momentum, gait phase, ...). :meth:`Simulation.from_checkpoint` restores the
particles and returns that dict for the caller to restore its own state.

Example (a run that writes frames, checkpoints, and later resumes)::

    engine, state = Engine(model), State.from_particles(particles)
    writer = TrajectoryWriter("run/traj.h5", fields=("position", "velocity"), every=1000)
    sim = Simulation(engine, state, observers=[writer], checkpoint_path="run/checkpoint.h5",
                     checkpoint_every=10_000, extra_state=lambda: {"robot": robot_state_dict()})
    sim.run(200_000)
    sim.close()
    # later, in a new process:
    sim, extra = Simulation.from_checkpoint(
        Engine(model), None, "run/checkpoint.h5", checkpoint_every=10_000,
        observers=[TrajectoryWriter("run/traj.h5", every=1000, append=True)])
    restore_robot(extra["robot"])
    sim.run(100_000)
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import threading
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from dem import diagnostics
from dem.checkpoint import read_checkpoint, write_checkpoint
from dem.io import check_writable_file


@contextlib.contextmanager
def deferred_signals(signals=(signal.SIGINT, signal.SIGTERM)):
    """While the block runs, SIGINT / SIGTERM are only recorded (yields the list of those received); on leaving
    it the previous handlers come back and the first recorded signal is raised again, so it acts as it would
    have, only at a step boundary. A second SIGINT inside the block acts at once (Ctrl-C twice still stops a
    stuck run); a SIGTERM while a signal is pending is the same request again and changes nothing (a campaign
    passes SIGTERM on to runs that may already have had the signal: ``validation.campaign.runner``). Outside the
    main thread, or for a signal the process ignores, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    pending: list[int] = []
    previous = {}

    def record(signum, frame):
        if pending and signum == signal.SIGINT:   # Ctrl-C again: act now, as the previous handler would
            signal.signal(signum, previous[signum])
            signal.raise_signal(signum)
            return
        if not pending:
            pending.append(signum)

    for sig in signals:
        old = signal.getsignal(sig)
        if old is signal.SIG_IGN or old is None:  # ignored (a background job's SIGINT) or not set from Python
            continue
        previous[sig] = old
        signal.signal(sig, record)
    try:
        yield pending
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
    if pending:
        signal.raise_signal(pending[0])


@dataclasses.dataclass(frozen=True)
class Periodic:
    """Fires at steps ``phase, phase + every, phase + 2 every, ...``."""

    every: int
    phase: int = 0

    def __post_init__(self) -> None:
        if int(self.every) != self.every or self.every < 1:
            raise ValueError(f"Periodic.every = {self.every!r}: allowed an integer >= 1")
        if int(self.phase) != self.phase or self.phase < 0:
            raise ValueError(f"Periodic.phase = {self.phase!r}: allowed an integer >= 0")

    def fires(self, step: int) -> bool:
        return step >= self.phase and (step - self.phase) % self.every == 0

    def next_step(self, after: int) -> int:
        """The first step > ``after`` at which this trigger fires."""
        if after < self.phase:
            return self.phase
        return after + self.every - (after - self.phase) % self.every


class BlowUpError(RuntimeError):
    """The engine's state became unphysical; the message names the step and the particle."""

    def __init__(self, step: int, last_good_step: int, particle_id: int, reason: str,
                 checkpoint: Path | None, checkpoint_step: int | None):
        self.step = step
        self.last_good_step = last_good_step
        self.particle_id = particle_id
        self.reason = reason
        self.checkpoint = checkpoint
        self.checkpoint_step = checkpoint_step
        where = (f"last good checkpoint: {checkpoint} (step {checkpoint_step})" if checkpoint
                 else "no checkpoint was written")
        super().__init__(
            f"DEM blow-up detected at step {step} (state was healthy at step {last_good_step}): "
            f"particle {particle_id}: {reason}; {where}")


class Simulation:
    """Runs ``engine`` on ``state`` with observers, checkpoints and blow-up detection.

    engine: a :class:`dem.step` engine (``step``, ``health``, ``model``).
    state: its device state (``to_numpy``, ``load_numpy``).
    observers: see the module docstring.
    checkpoint_path: file for checkpoints (directory checked for writing now); None: none.
    checkpoint_every: steps between checkpoints (None: only at the end of each ``run``).
    health_every: steps between blow-up checks (>= 1); a check costs one small reduction.
    extra_state: callable returning the caller's dict to store in every checkpoint.
    step: the step counter to start from (default: ``state.step`` if the state has one, else 0).
    progress: a :class:`dem.progress.ProgressDisplay` or None; ``"auto"``: one that shows only
        when stdout is a terminal.
    """

    def __init__(self, engine, state, *, observers: Sequence[Any] = (),
                 checkpoint_path: str | os.PathLike | None = None,
                 checkpoint_every: int | None = None, health_every: int = 100,
                 extra_state: Callable[[], Mapping[str, Any]] | None = None, step: int | None = None,
                 progress: Any = "auto"):
        if int(health_every) != health_every or health_every < 1:
            raise ValueError(f"health_every = {health_every!r}: allowed an integer >= 1")
        if checkpoint_every is not None and (int(checkpoint_every) != checkpoint_every
                                             or checkpoint_every < 1):
            raise ValueError(f"checkpoint_every = {checkpoint_every!r}: allowed an integer >= 1 or None")
        if checkpoint_every is not None and checkpoint_path is None:
            raise ValueError("checkpoint_every is set but checkpoint_path is None")
        self.engine = engine
        self.state = state
        if hasattr(engine, "prepare"):
            engine.prepare(state)  # bad particles or time step: a clear error now, not mid-run
        self.observers = list(observers)
        for obs in self.observers:
            if not hasattr(obs, "trigger") or not hasattr(obs, "observe"):
                raise TypeError(f"observer {obs!r} needs a 'trigger' and an 'observe(sim)' method")
        self.checkpoint_path = (None if checkpoint_path is None else
                                check_writable_file(checkpoint_path, what="checkpoint file"))
        self.checkpoint_every = checkpoint_every
        self.health_every = int(health_every)
        self.extra_state = extra_state
        if step is None:  # the state's own step counter when it has one
            step = int(getattr(state, "step", 0) or 0)
        self.step = int(step)
        self.last_checkpoint_step: int | None = None
        if progress == "auto":
            from dem.progress import ProgressDisplay
            progress = ProgressDisplay()
        self.progress = progress
        self._snapshot: tuple[int, dict] | None = None
        self._started: set[int] = set()

    # ------------------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        dt = getattr(self.engine, "dt", None)
        return float(self.engine.model.dt if dt is None else dt)

    @property
    def time(self) -> float:
        """Simulated time [s]: the state's own clock when it has one, else step * dt."""
        t = getattr(self.state, "time", None)
        return float(t) if t is not None else self.step * self.dt

    @property
    def model_json(self) -> str:
        from dem.io import canonical_json
        try:
            return canonical_json(self.engine.model)
        except TypeError:
            return ""

    def snapshot(self) -> dict[str, np.ndarray]:
        """Host copy of the state at the current step (memory order), cached for the step."""
        if self._snapshot is None or self._snapshot[0] != self.step:
            self._snapshot = (self.step, self.state.to_numpy())
        return self._snapshot[1]

    def check_health(self, last_good_step: int) -> None:
        problem = diagnostics.health(self.engine, self.state)
        if problem is not None:
            particle_id, reason = problem
            raise BlowUpError(self.step, last_good_step, int(particle_id), str(reason),
                              self.checkpoint_path if self.last_checkpoint_step is not None else None,
                              self.last_checkpoint_step)

    # ------------------------------------------------------------------------------------------
    def run(self, n_steps: int) -> None:
        """Advance ``n_steps`` steps (see the module docstring for the order of events)."""
        if int(n_steps) != n_steps or n_steps < 0:
            raise ValueError(f"n_steps = {n_steps!r}: allowed an integer >= 0")
        end = self.step + int(n_steps)
        for obs in self.observers:
            if id(obs) not in self._started and hasattr(obs, "start"):
                obs.start(self)
            self._started.add(id(obs))
        if not self._observed_current:
            self._notify_observers()
        if self.progress is not None:
            self.progress.start(self.step, end, n_particles=self._n_particles(), dt=getattr(self.engine, "dt", None),
                                builds=getattr(self.engine, "rebuilds", None))
        last_good = self.step
        try:
            with deferred_signals() as pending:
                while self.step < end:
                    target = self._next_event(end)
                    self.engine.step(self.state, target - self.step)
                    self.step = target
                    checkpoint_due = (self.checkpoint_every is not None
                                      and self.step % self.checkpoint_every == 0)
                    if self.step % self.health_every == 0 or checkpoint_due or self.step == end:
                        self.check_health(last_good)
                        last_good = self.step
                    self._notify_observers()
                    if checkpoint_due:
                        self.save_checkpoint()
                    if self.progress is not None:
                        self.progress.update(self.step, getattr(self.engine, "rebuilds", None))
                    if pending:
                        break
                if self.checkpoint_path is not None and self.last_checkpoint_step != self.step:
                    if pending:
                        self.check_health(last_good)
                    self.save_checkpoint()
                if pending and self.progress is not None:
                    # the closing line ("stopped at step s") before the signal acts: SIGTERM's default action
                    # ends the process at once, and the finally below would never run
                    self.progress.stop()
        finally:
            if self.progress is not None:
                self.progress.stop()

    @property
    def _observed_current(self) -> bool:
        return getattr(self, "_observed_step", None) == self.step

    def _notify_observers(self) -> None:
        for obs in self.observers:
            if obs.trigger.fires(self.step):
                obs.observe(self)
        self._observed_step = self.step

    def _next_event(self, end: int) -> int:
        candidates = [end, self.step + self.health_every - self.step % self.health_every]
        if self.checkpoint_every is not None:
            candidates.append(self.step + self.checkpoint_every - self.step % self.checkpoint_every)
        for obs in self.observers:
            candidates.append(obs.trigger.next_step(self.step))
        if self.progress is not None:
            candidates.append(self.progress.next_step(self.step))
        return min(candidates)

    def _n_particles(self) -> int | None:
        for name in ("n_particles", "n"):
            value = getattr(self.state, name, None)
            if isinstance(value, (int, np.integer)):
                return int(value)
        return None

    # ------------------------------------------------------------------------------------------
    def save_checkpoint(self, path: str | os.PathLike | None = None) -> Path:
        """Write a checkpoint of the current step (atomic); default path: ``checkpoint_path``."""
        target = self.checkpoint_path if path is None else Path(path)
        if target is None:
            raise ValueError("no checkpoint path: give one here or to Simulation(checkpoint_path=...)")
        extra = dict(self.extra_state()) if self.extra_state is not None else {}
        write_checkpoint(target, self.state.to_numpy(), step=self.step, time=self.time,
                         model_json=self.model_json, extra_state=extra)
        if path is None:
            self.last_checkpoint_step = self.step
        return target

    @classmethod
    def from_checkpoint(cls, engine, state, path: str | os.PathLike, **kwargs) -> tuple["Simulation", dict]:
        """Load checkpoint ``path`` into ``state`` (a device state of the right size, or None for a
        new ``dem.state.State``); resume from it.

        Returns ``(simulation, extra_state)``: the caller restores its own state from
        ``extra_state``. ``kwargs`` go to :class:`Simulation` (observers, checkpointing, ...);
        ``checkpoint_path`` defaults to ``path``.
        """
        sim_probe = cls.__new__(cls)
        sim_probe.engine = engine
        checkpoint = read_checkpoint(path, model_json=Simulation.model_json.fget(sim_probe) or None)
        if state is None:
            from dem.state import State
            state = State.from_numpy(checkpoint.state)
        else:
            state.load_numpy(checkpoint.state)
        kwargs.setdefault("checkpoint_path", path)
        sim = cls(engine, state, step=checkpoint.step, **kwargs)
        sim.last_checkpoint_step = checkpoint.step
        return sim, checkpoint.extra_state

    def close(self) -> None:
        """Close every observer that has a ``close`` method."""
        for obs in self.observers:
            if hasattr(obs, "close"):
                obs.close()

    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
