"""Progress of long runs: a rich progress bar on a terminal, a line every ~30 s off a terminal (CI logs, nohup).

The run loop calls ``start(step, end, n_particles, dt, builds)``, ``update(step, builds)`` at the steps returned by
``next_step`` (about 200 updates per run, so the display never splits the engine's work into small chunks) and
``stop()``.

On a terminal (``ProgressDisplay(enabled=None)`` when stdout is a tty, or ``enabled=True``): a rich bar with
steps done / total, steps per second, particle steps per second and the time remaining.
Off a terminal (``enabled=None`` otherwise, or ``enabled="log"``): on stderr (stdout carries the commands'
results) a line every ``interval`` seconds (default 30; ``$SANDSWIM_PROGRESS_INTERVAL``)::

    swim: step 12000/40300 (29.8 %), t = 0.3360 s, 402 steps/s (3.78e+06 particle-steps/s), ETA 70 s;
          since the last line 380 steps/s, a neighbour-list build every 11.4 steps, resident memory 1.02 GiB

(one line; the rate before the ETA is the run's mean, the tail says whether the pace holds and the memory stays
put: the rate over the last interval, where the caller passes the engine's build count the steps per
neighbour-list build over it, and the process's resident memory)

and a closing line when the run ends or stops::

    swim: finished 40300 steps (t = 1.1284 s) in 312 s, 129 steps/s

``SettleProgress`` is the same line for bed settling (``dem.bed.settle``'s ``progress(steps, ke_ratio)``
callback), whose end is not known in advance: steps, rate and the kinetic energy over the settling threshold.
"""

from __future__ import annotations

import os
import sys
import time

from dem.memory import resident_bytes


def log_interval() -> float:
    """Seconds between progress lines off a terminal (``$SANDSWIM_PROGRESS_INTERVAL``, default 30)."""
    try:
        return max(float(os.environ.get("SANDSWIM_PROGRESS_INTERVAL", "30")), 0.0)
    except ValueError:
        return 30.0


def _duration(seconds: float) -> str:
    seconds = max(float(seconds), 0.0)
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def log_line(text: str, stream=None) -> None:
    """One progress line on stderr (flushed: a log file shows it at once)."""
    stream = sys.stderr if stream is None else stream
    print(text, file=stream, flush=True)


class ProgressDisplay:
    """Progress of :class:`dem.simulation.Simulation` (or any loop with start/next_step/update/stop).

    enabled: None (default): a bar on a terminal, lines off one; True: the bar; "log": lines; False: nothing.
    updates: about how many times per run the display is refreshed.
    description: label shown before the bar / at the start of each line.
    interval: seconds between lines (default ``log_interval()``).
    """

    def __init__(self, enabled: bool | str | None = None, updates: int = 200, description: str = "DEM",
                 interval: float | None = None, stream=None):
        if enabled is None:
            self.mode = "bar" if sys.stdout.isatty() else "log"
        elif enabled == "log":
            self.mode = "log"
        else:
            self.mode = "bar" if enabled else "off"
        self.enabled = self.mode != "off"
        self.updates = max(1, int(updates))
        self.description = description
        self.interval = log_interval() if interval is None else float(interval)
        self.stream = stream
        self._progress = None
        self._task = None
        self._every = 1
        self._t0 = 0.0
        self._last_line = 0.0
        self._last_line_step = 0
        self._last_builds = None
        self._start_step = 0
        self._step = 0
        self._end = 0
        self._dt = None
        self._n_particles = None
        self._active = False

    def start(self, step: int, end: int, n_particles: int | None = None, dt: float | None = None,
              builds: int | None = None) -> None:
        self._every = max(1, (end - step) // self.updates)
        self._start_step = self._step = step
        self._end = end
        self._n_particles = n_particles
        self._dt = dt
        self._t0 = self._last_line = time.perf_counter()
        self._last_line_step = step
        self._last_builds = builds
        self._active = self.enabled and end > step
        if not self._active or self.mode != "bar":
            return
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeRemainingColumn)
        self._progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                  MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                                  TimeRemainingColumn(), transient=False)
        self._progress.start()
        self._task = self._progress.add_task(self.description, total=end - step, completed=0, rate="")

    def next_step(self, step: int) -> int:
        if not self._active:
            return sys.maxsize
        return step + self._every - step % self._every

    def _rates(self, step: int) -> tuple[float, str]:
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        done = step - self._start_step
        rate = done / elapsed
        text = f"{rate:,.0f} steps/s"
        if self._n_particles:
            text += f" ({rate * self._n_particles:.3g} particle-steps/s)"
        return rate, text

    def _sim_time(self, step: int) -> str:
        return "" if not self._dt else f", t = {step * self._dt:.4f} s"

    def update(self, step: int, builds: int | None = None) -> None:
        """The run is at ``step``; ``builds``: the engine's neighbour-list builds so far (optional)."""
        if not self._active:
            return
        self._step = step
        if self.mode == "bar":
            self._progress.update(self._task, completed=step - self._start_step, rate=self._rates(step)[1])
            return
        now = time.perf_counter()
        if now - self._last_line < self.interval or step >= self._end:
            return
        rate, text = self._rates(step)
        total = self._end - self._start_step
        pct = 100.0 * (step - self._start_step) / total if total else 100.0
        eta = f", ETA {_duration((self._end - step) / rate)}" if rate > 0 else ""
        recent = (step - self._last_line_step) / max(now - self._last_line, 1e-9)
        tail = f"; since the last line {recent:,.0f} steps/s"
        if builds is not None and self._last_builds is not None and builds > self._last_builds:
            per_build = (step - self._last_line_step) / (builds - self._last_builds)
            tail += f", a neighbour-list build every {per_build:.1f} steps"
        resident = resident_bytes()
        if resident is not None:
            tail += f", resident memory {resident / 2**30:.2f} GiB"
        self._last_line, self._last_line_step, self._last_builds = now, step, builds
        log_line(f"{self.description}: step {step}/{self._end} ({pct:.1f} %){self._sim_time(step)}, {text}{eta}"
                 f"{tail}", self.stream)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        if self._active and self.mode == "log":
            wall = time.perf_counter() - self._t0
            _, text = self._rates(self._step)
            done = self._step - self._start_step
            what = (f"finished {done} steps" if self._step >= self._end
                    else f"stopped at step {self._step} of {self._end} ({done} steps)")
            log_line(f"{self.description}: {what}{self._sim_time(self._step).replace(', t', ' (t')}"
                     f"{')' if self._dt else ''} in {_duration(wall)}, {text}", self.stream)
        self._active = False


class SettleProgress:
    """``dem.bed.settle``'s progress callback: a line every ``interval`` seconds (on any stream: settling has no
    bar), ``resumed_at(step)`` for a settling resumed from its checkpoint, and ``close()`` for the closing line."""

    def __init__(self, description: str = "bed", interval: float | None = None, stream=None,
                 n_particles: int | None = None):
        self.description = description
        self.interval = log_interval() if interval is None else float(interval)
        self.stream = stream
        self.n_particles = n_particles
        self._t0 = None
        self._last = None
        self._steps = 0
        self._first_steps = 0
        self._ratio = None
        self._resumed_at = None

    def resumed_at(self, step: int) -> None:
        self._resumed_at = int(step)
        log_line(f"{self.description}: settling resumed from its checkpoint at step {step}", self.stream)

    def __call__(self, steps: int, ke_ratio: float) -> None:
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = self._last = now
            self._first_steps = int(steps)
        self._steps, self._ratio = int(steps), float(ke_ratio)
        if now - self._last >= self.interval:
            self._last = now
            rate = (steps - self._first_steps) / max(now - self._t0, 1e-9)
            log_line(f"{self.description}: settling, step {steps}, {rate:,.0f} steps/s, kinetic energy "
                     f"{ke_ratio:.3g} x the settled threshold", self.stream)

    def close(self) -> None:
        if self._t0 is not None:
            resumed = "" if self._resumed_at is None else f" (resumed at step {self._resumed_at})"
            log_line(f"{self.description}: settled in {self._steps} steps{resumed}, "
                     f"{_duration(time.perf_counter() - self._t0)}", self.stream)
