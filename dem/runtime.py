"""The one Taichi runtime of a process: explicit, idempotent initialisation.

The engine is f64 throughout: CUDA and the CPU have it, Vulkan only on devices with f64 support, Metal never,
so ``arch="metal"`` is refused up front.  Taichi silently falls back to the CPU when the requested GPU backend
is not available; :func:`init` detects that after ``ti.init`` and raises :class:`ArchUnavailableError` naming
the arch, rather than running on the CPU under a GPU label.
Nothing in ``dem`` calls ``ti.init`` at import time.  Call :func:`init` once (tests do it in a session
fixture); a second call with the same settings is a no-op, one with different settings raises, because
Taichi cannot re-initialise without invalidating every field and compiled kernel of the process.
Positions are f64 (``default_fp=ti.f64``).  ``fast_math`` is off so that results follow IEEE rules
(reproducible, and NaN/inf stay detectable).  Parallel runs must use *spawned* processes: forking after
``ti.init`` hangs.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import subprocess
import sys

_SETTINGS: dict | None = None
_SPINNERS: list = []

SUPPORTED_ARCHS = ("cpu", "cuda", "vulkan", "gpu")
REFUSED_ARCHS = {"metal": "Metal has no f64 (double precision), which the DEM engine needs throughout"}
_CPU_ARCHS = ("x64", "arm64", "cpu")


class ArchUnavailableError(ValueError):
    """The requested backend cannot run the engine here (not available, or no f64): a user error."""


def init(arch: str = "cpu", threads: int | None = None, debug: bool = False) -> dict:
    """Initialise Taichi once for this process and return the settings in effect.

    arch: "cpu" (default), "cuda", "vulkan" or "gpu" (Taichi picks a GPU backend); "metal" is refused (no f64).
    threads: CPU worker threads (None: Taichi's default, all cores); ignored on GPU backends.
    debug: Taichi debug mode (bounds checks; slow).
    Raises ValueError on unknown arch / bad thread count, :class:`ArchUnavailableError` (a ValueError) for
    "metal" or a GPU backend this machine does not have, RuntimeError when called again with other settings.
    """
    global _SETTINGS
    if arch in REFUSED_ARCHS:
        raise ArchUnavailableError(f"arch {arch!r} is not supported: {REFUSED_ARCHS[arch]}; use one of "
                                   f"{SUPPORTED_ARCHS}")
    if arch not in SUPPORTED_ARCHS:
        raise ValueError(f"arch must be one of {SUPPORTED_ARCHS}, got {arch!r}")
    if threads is not None and (int(threads) != threads or threads < 1):
        raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
    wanted = {"arch": arch, "threads": None if threads is None else int(threads), "debug": bool(debug)}
    if _SETTINGS is not None:
        requested = {k: wanted[k] for k in ("arch", "threads", "debug")}
        current = {k: _SETTINGS[k] for k in ("arch", "threads", "debug")}
        if requested != current:
            raise RuntimeError(
                f"dem.runtime already initialised with {current}; cannot re-initialise with {requested} "
                "in the same process (start a new, spawned process instead)")
        return dict(_SETTINGS)

    import taichi as ti

    kwargs = dict(arch=getattr(ti, arch), default_fp=ti.f64, default_ip=ti.i32, fast_math=False,
                  debug=bool(debug), offline_cache=True, log_level=ti.WARN, random_seed=0)
    if threads is not None:
        kwargs["cpu_max_num_threads"] = int(threads)
    with contextlib.redirect_stdout(sys.stderr):  # Taichi announces its arch on stdout; keep stdout for results
        ti.init(**kwargs)
    actual = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    if arch != "cpu" and actual in _CPU_ARCHS:
        ti.reset()                     # drop the CPU runtime Taichi fell back to; init may be called again
        raise ArchUnavailableError(
            f"arch {arch!r} is not available on this machine (Taichi found no usable "
            f"{'GPU backend' if arch == 'gpu' else arch} device and would silently run on the CPU); "
            "use arch 'cpu', or run where that backend exists")
    _SETTINGS = dict(wanted, actual_arch=actual, pid=os.getpid())
    return dict(_SETTINGS)


#: one idle-priority busy loop: dies with its parent (PR_SET_PDEATHSIG), takes only cycles nothing else wants
KEEP_AWAKE_SPINNER = """\
import ctypes, os, signal, sys
ctypes.CDLL(None).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG: killed when the process that started it ends
if os.getppid() != int(sys.argv[1]):
    os._exit(0)                               # that process ended before prctl took effect
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
while True:
    pass
"""


def keep_cores_awake(count: int | None = None) -> int:
    """Start ``count`` (default: one per core) idle-priority busy loops for the rest of this process; returns
    how many run (0 where Linux's SCHED_IDLE is not available). Idempotent: a second call starts no more.

    Why: Taichi's CPU workers sleep on a condition variable between parallel loops, and on a virtual machine an
    idle vCPU halts; waking it costs the hypervisor's rescheduling latency, paid by every parallel loop of every
    step (the engine's step has five). A SCHED_IDLE busy loop keeps each vCPU running without taking cycles from
    any other thread of its group (the kernel preempts it at once for a woken worker). On the 2-core
    development VM (2026-12-20, the study's 294k-sphere bed, 2 threads) the kick, body and half-kick passes,
    which without it ran on one thread, became about 2x faster and the force pass 51 -> 39 ms; a whole swim step
    1.08-1.17x (README, Benchmarks). On a contended host (steal 26-46 %) it made no difference. Results are
    unchanged bit for bit (scheduling only); the price is cores shown 100 % busy, and power on a laptop.

    The loops are this process's children, in its session. With Linux's autogroup scheduling
    (/proc/sys/kernel/sched_autogroup_enabled) CPU time is shared between sessions first, so busy loops started
    from another session (``setsid``, another terminal) compete with the run as an equal group: measured, they
    took the study's run from 12 to 6 swim steps per second. Idle priority only works inside the run's group."""
    if _SPINNERS:
        return len(_SPINNERS)
    if not sys.platform.startswith("linux") or not hasattr(os, "SCHED_IDLE"):
        return 0
    n = (os.cpu_count() or 1) if count is None else int(count)
    if n < 1:
        raise ValueError(f"keep_cores_awake: count must be at least 1, got {count!r}")
    for _ in range(n):
        _SPINNERS.append(subprocess.Popen([sys.executable, "-c", KEEP_AWAKE_SPINNER, str(os.getpid())],
                                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL))
    atexit.register(stop_keeping_awake)
    return n


def stop_keeping_awake() -> None:
    """End the busy loops of :func:`keep_cores_awake` (also run at exit)."""
    while _SPINNERS:
        proc = _SPINNERS.pop()
        proc.kill()
        proc.wait()


def is_initialised() -> bool:
    """True once :func:`init` has run in this process."""
    return _SETTINGS is not None


def settings() -> dict:
    """The settings passed to :func:`init` plus the arch Taichi actually chose (``actual_arch``)."""
    if _SETTINGS is None:
        raise RuntimeError("dem.runtime.init(arch, threads) has not been called in this process")
    return dict(_SETTINGS)


def require() -> None:
    """Raise a clear error when a kernel is about to run before :func:`init`."""
    if _SETTINGS is None:
        raise RuntimeError("call dem.runtime.init(arch='cpu', threads=None) before using the DEM engine")
