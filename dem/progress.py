"""Progress display for long DEM runs: a rich progress bar on a terminal, silent otherwise.

The run loop calls ``start(step, end, n_particles)``, ``update(step)`` at the steps returned by
``next_step`` (about 200 updates per run, so the display never splits the engine's work into
small chunks) and ``stop()``. Shown: steps done / total, simulated steps per second, particle
steps per second, time remaining.
"""

from __future__ import annotations

import sys
import time


class ProgressDisplay:
    """Progress bar for :class:`dem.simulation.Simulation`.

    enabled: None (default) shows it only when stdout is a terminal; True / False force it.
    updates: about how many times per run the display is refreshed.
    description: label shown before the bar.
    """

    def __init__(self, enabled: bool | None = None, updates: int = 200, description: str = "DEM"):
        self.enabled = sys.stdout.isatty() if enabled is None else bool(enabled)
        self.updates = max(1, int(updates))
        self.description = description
        self._progress = None
        self._task = None
        self._interval = 1
        self._t0 = 0.0
        self._start_step = 0
        self._n_particles = None

    def start(self, step: int, end: int, n_particles: int | None = None) -> None:
        self._interval = max(1, (end - step) // self.updates)
        self._start_step = step
        self._n_particles = n_particles
        self._t0 = time.perf_counter()
        if not self.enabled or end <= step:
            return
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeRemainingColumn)
        self._progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                  MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                                  TimeRemainingColumn(), transient=False)
        self._progress.start()
        self._task = self._progress.add_task(self.description, total=end - step, completed=0, rate="")

    def next_step(self, step: int) -> int:
        if self._progress is None:
            return sys.maxsize
        return step + self._interval - step % self._interval

    def update(self, step: int) -> None:
        if self._progress is None:
            return
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        done = step - self._start_step
        rate = f"{done / elapsed:,.0f} steps/s"
        if self._n_particles:
            rate += f"  {done * self._n_particles / elapsed:.3g} particle-steps/s"
        self._progress.update(self._task, completed=done, rate=rate)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
