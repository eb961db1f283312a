"""The ``sandswim`` command line: thin argument parsing over the library.

Subcommands: ``connection`` (a connection field to HDF5), ``predict`` (one gait's displacement per cycle),
``figures`` (the paper's RFT figures), ``verify`` (the DEM verification suite), ``swim`` (the robot in a DEM
bed), ``drag`` (DEM link-drag calibration of a granular law), ``campaign run`` / ``campaign report`` (a config's
sweeps of DEM runs compared with RFT; ``validation.campaign``), ``show`` (one swim's slice animation and path
plot). Bad input ends with a one-line
``sandswim: error: ...`` and exit status 2, before any long work (``validation.preflight``: memory, output
paths, the arch). Ctrl-C ends with a one-line ``sandswim: interrupted ...`` saying what resumes, exit status 130
(SIGTERM likewise, 143).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path

import numpy as np

from swimmer.gaits import DIRECTIONS, GAIT_NAMES  # the one registry of gait names

JOINT_LIMIT = np.pi


class UsageError(ValueError):
    pass


def _check_grid(grid):
    lo, hi, n = grid
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise UsageError("--grid: MIN and MAX must be finite")
    if not lo < hi:
        raise UsageError(f"--grid: MIN ({lo}) must be below MAX ({hi})")
    if max(abs(lo), abs(hi)) > JOINT_LIMIT:
        raise UsageError(f"--grid: joint angles must lie within +-pi rad, got [{lo}, {hi}]")
    if n != int(n) or n < 3:
        raise UsageError(f"--grid: N must be an integer >= 3, got {n}")
    return float(lo), float(hi), int(n)


def _quadrature(args):
    from rft_model.balance import Quadrature
    if args.directions < 3:
        raise UsageError(f"--directions must be >= 3, got {args.directions}")
    if args.elements < 1:
        raise UsageError(f"--elements must be >= 1, got {args.elements}")
    if not (np.isfinite(args.regularisation) and args.regularisation >= 0):
        raise UsageError(f"--regularisation must be a finite number >= 0, got {args.regularisation}")
    return Quadrature(method=args.quadrature, elements_per_link=args.elements, regularisation=args.regularisation)


def _check_grid_memory(args, n):
    from validation.preflight import check_grid_memory
    check_grid_memory(n, args.directions, args.quadrature, args.elements, what="--grid")


def _is_ours(path: Path, kinds: tuple[str, ...]) -> bool:
    """A file this tool wrote: HDF5 whose ``created_by`` / ``format`` attribute names one of ``kinds``."""
    import h5py
    try:
        with h5py.File(path, "r") as f:
            tags = [f.attrs.get(k) for k in ("created_by", "format")]
    except OSError:
        return False
    tags = [t.decode() if isinstance(t, bytes) else str(t) for t in tags if t is not None]
    return any(t.startswith(kind) for t in tags for kind in kinds)


def _check_overwrite(path: Path, option: str, kinds: tuple[str, ...], what: str, force: bool) -> None:
    if path.is_dir():
        raise UsageError(f"{option}: {path} is a directory")
    if path.exists() and not force and not _is_ours(path, kinds):
        raise UsageError(f"{option}: {path} exists and is not a {what}; pass --force to overwrite it")


def _add_law_options(p):
    p.add_argument("--law", default="plastic-6mm",
                   help="viscous, glass-3mm, plastic-6mm, or a law file (JSON); default plastic-6mm")
    p.add_argument("--frame", default="middle", choices=("middle", "average", "optimal"))
    p.add_argument("--directions", type=int, default=24, help="shape-velocity directions per shape (>= 3)")
    p.add_argument("--quadrature", default="exact", choices=("exact", "midpoint"),
                   help="link integrals: closed form where the law has one, else midpoint")
    p.add_argument("--elements", type=int, default=400, help="elements per link for midpoint quadrature")
    p.add_argument("--regularisation", type=float, default=1e-5,
                   help="regularisation speed relative to |alpha_dot| x 1 BL (default 1e-5)")


def cmd_connection(args):
    from rft_model.connection import connection_for
    from rft_model.curvature import ccf_grid
    from rft_model.io import write_connection
    from rft_model.laws import load_law
    from rft_model.predict import make_frame

    lo, hi, n = _check_grid(args.grid)
    quadrature = _quadrature(args)
    out = Path(args.out)
    if not out.parent.exists():
        raise UsageError(f"--out: directory {out.parent} does not exist")
    _check_overwrite(out, "--out", ("sandswim connection",), "sandswim connection file", args.force)
    law = load_law(args.law)
    _check_grid_memory(args, n)
    axis = np.linspace(lo, hi, n)
    middle = connection_for(law, axis, axis, args.directions, quadrature)
    frame = make_frame(args.frame, middle)
    field = middle.in_frame(frame)
    beta = None if args.frame == "middle" else frame.beta(np.stack(np.meshgrid(axis, axis, indexing="ij"), -1))
    write_connection(out, field, ccf_grid(field), beta)
    summary = {"out": str(out), "law": law.name, "frame": args.frame, "grid": [lo, hi, n],
               "r2_mean": field.r2.mean(axis=(0, 1)).tolist(), "n_unconverged": field.n_unconverged,
               "max_residual": field.max_residual}
    print(json.dumps(summary))
    return 0 if field.n_unconverged == 0 else 1


def cmd_predict(args):
    from rft_model.laws import load_law
    from rft_model.predict import Predictor
    from swimmer.gaits import make_gait

    grid = _check_grid(args.grid)
    quadrature = _quadrature(args)
    if args.steps < 8:
        raise UsageError(f"--steps must be >= 8, got {args.steps}")
    gait = make_gait(args.gait, args.amplitude, args.direction)
    law = load_law(args.law)
    _check_grid_memory(args, grid[2])
    from validation.preflight import check_steps_memory
    check_steps_memory(args.steps)
    lim = max(abs(grid[0]), abs(grid[1]))
    reach = float(np.abs(gait.shape(np.linspace(0, 2 * np.pi, 721))).max())
    if reach > lim:
        raise UsageError(f"the {args.gait} gait reaches {reach:.3f} rad, beyond the grid's {lim} rad; "
                         "lower --amplitude or widen --grid")
    pred = Predictor(law, args.frame, grid, args.directions, quadrature).predict(gait, args.steps)
    if args.json:
        print(json.dumps(pred.as_json()))
    else:
        print(f"{args.gait} gait, amplitude {args.amplitude} rad, {args.direction}, law {law.name}, "
              f"{args.frame} frame: net motion per cycle (x BL, y BL, theta rad)")
        for key in ("rft", "connection", "ccf"):
            x, y, t = getattr(pred, key)
            print(f"  {key:<11s} {x:+.5f} {y:+.5f} {t:+.5f}")
    if pred.rft_unconverged:
        print(f"sandswim: warning: {pred.rft_unconverged} instants of the gait did not reach force balance "
              f"(largest residual {pred.rft_max_residual:.2e})", file=sys.stderr)
        return 1
    return 0


def cmd_figures(args):
    from validation.analysis.figures import draw_rft_figures
    from validation.analysis.rft_study import compute_rft_study, load_study, save_study

    from rft_model.laws import load_law
    from validation.preflight import check_out_dir

    law = load_law(args.law)  # a preset or a law file, as every other command
    out = check_out_dir(args.out, what="--out")
    data_path = out / "rft_figure_data.h5"
    if data_path.exists() and not args.force:
        import h5py
        try:
            with h5py.File(data_path, "r") as f:
                ours = "granular_law" in f.attrs
        except OSError:
            ours = False
        if not ours:
            raise UsageError(f"--out: {data_path} exists and is not sandswim's figure data; pass --force to "
                             "overwrite it")
    save_study(compute_rft_study(granular=law), data_path)
    paths = draw_rft_figures(load_study(data_path), out)
    print(json.dumps({"data": str(data_path), "figures": [str(p) for p in paths]}))
    return 0


def cmd_verify(args):
    from dem import verify
    from validation.preflight import init_runtime

    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    if args.only is not None and not args.only.strip():
        raise UsageError("--only: give a check name (or leave --only out to run every check)")
    if args.only is not None:
        groups = [g for g in verify.CHECKS
                  if args.only in g or args.only.startswith(g.split("_")[0]) or g.startswith(args.only)]
        if not groups:
            raise UsageError(f"--only {args.only!r}: no such check; the checks are {', '.join(verify.CHECKS)}")
    init_runtime(args.arch, args.threads)
    results = verify.run_checks(only=args.only, fixed_point_sums=args.fixed_point)
    if not results:
        raise UsageError(f"--only {args.only!r}: no check matched; the checks are {', '.join(verify.CHECKS)}")
    failed = 0
    for r in results:
        failed += not r["passed"]
        if args.json:
            print(json.dumps(r, default=float))
        else:
            print(f"{'PASS' if r['passed'] else 'FAIL'} {r['name']}: measured {r['measured']}, "
                  f"expected {r['expected']} +- {r['tolerance']} {r.get('unit', '')}")
    return 1 if failed else 0


_RUN_OVERRIDES = {  # option -> config key path
    "gait": "gait.name", "amplitude": "gait.amplitude", "direction": "gait.direction",
    "frequency": "gait.frequency", "cycles": "gait.cycles", "bed_length": "bed.length", "bed_width": "bed.width",
    "bed_depth": "bed.depth", "particle_diameter": "particles.diameter", "threads": "run.threads",
    "arch": "run.arch"}


def _run_config(args):
    from validation.config import load_config, merge, parse_overrides

    overrides = {}
    for option, path in _RUN_OVERRIDES.items():
        value = getattr(args, option, None)
        if value is not None:
            node = overrides
            *parents, leaf = path.split(".")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = value
    overrides = merge(overrides, parse_overrides(args.set))
    return load_config(args.config, overrides)


def _add_run_options(p):
    p.add_argument("config", nargs="?", default=None, help="TOML config (defaults for everything not given)")
    p.add_argument("--out", default=None, help="run directory (default out/<command>/<config hash>)")
    p.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override any config key")
    p.add_argument("--gait", choices=GAIT_NAMES)
    p.add_argument("--amplitude", type=float)
    p.add_argument("--direction", choices=DIRECTIONS)
    p.add_argument("--frequency", type=float, help="Hz")
    p.add_argument("--cycles", type=int)
    p.add_argument("--bed-length", type=float, help="m")
    p.add_argument("--bed-width", type=float, help="m")
    p.add_argument("--bed-depth", type=float, help="m")
    p.add_argument("--particle-diameter", type=float, help="m")
    p.add_argument("--threads", type=int)
    p.add_argument("--arch", choices=("cpu", "cuda", "vulkan", "metal"), help="metal is refused (no f64)")
    p.add_argument("--no-cache", action="store_true", help="settle a fresh bed instead of using the bed cache")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _start_runtime(cfg):
    from validation.preflight import init_runtime
    init_runtime(cfg.run.arch, cfg.run.threads)


def cmd_swim(args):
    from validation.preflight import check_cache, check_ours, check_swim
    from validation.runs.swim import run_swim

    cfg = _run_config(args)
    out = Path(args.out) if args.out else Path("out/swim") / cfg.digest()
    check_swim(cfg, out)
    check_cache(not args.no_cache)
    check_ours(out, ("summary.json", "config.json", "swim.h5"), "--out")
    args.resumable = out
    _start_runtime(cfg)
    from dem.progress import ProgressDisplay
    summary = run_swim(cfg, out, cache=not args.no_cache, progress=ProgressDisplay(description="swim"))
    if args.json:
        print(json.dumps(summary))
    else:
        x, y, t = summary["displacement_per_cycle"]
        print(f"{out}: {summary['cycles']} cycles, mean displacement per cycle (middle-link frame): "
              f"x {x:+.4f} BL, y {y:+.4f} BL, theta {t:+.4f} rad; inertial number "
              f"{summary['inertial_number']:.2e}")
    return 0


def cmd_drag(args):
    from validation.runs.drag import run_drag

    from validation.preflight import check_cache, check_drag, check_ours
    from validation.runs.drag import check_drag as check_drag_geometry

    cfg = _run_config(args)
    out = Path(args.out) if args.out else Path("out/drag") / cfg.drag_digest()
    check_drag_geometry(cfg)
    check_drag(cfg, out)
    check_cache(not args.no_cache)
    check_ours(out, ("drag_summary.json", "drag_law.json", "drag_law_v2.json", "drag_law_tabulated.json",
                     "drag.h5"), "--out")
    args.resumable = out
    _start_runtime(cfg)
    summary = run_drag(cfg, out, cache=not args.no_cache)
    missing = summary.get("angles_not_dragged_deg") or []
    if missing:
        print(f"sandswim: warning: drag.angles_deg has no {', '.join(f'{a:g}' for a in missing)} deg: the summary "
              "ratios at those angles are left out", file=sys.stderr)
    print(json.dumps(summary) if args.json else f"{out}: {json.dumps(summary)}")
    return 0


def cmd_campaign_run(args):
    from validation.campaign import run_campaign
    from validation.config import load_campaign, parse_overrides

    from validation.campaign.runner import default_out_dir

    campaign = load_campaign(args.config, parse_overrides(args.set))
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    args.resumable = Path(args.out) if args.out else default_out_dir(campaign)
    args.resumable_campaign = True
    result = run_campaign(campaign, args.out, workers=args.workers, executor=args.executor,
                          scheduler=args.scheduler, cache=not args.no_cache, source=args.config)
    done = sum(r is not None and r["status"] in ("finished", "skipped") for r in result["runs"])
    print(json.dumps(result) if args.json else
          f"{result['out']}: {done} of {len(result['runs'])} runs finished; report {result['report']}")
    return 1 if result["failed"] else 0


def cmd_campaign_refresh(args):
    from validation.campaign import refresh_manifest
    from validation.campaign.runner import default_out_dir
    from validation.config import load_campaign, parse_overrides

    campaign = load_campaign(args.config, parse_overrides(args.set))
    out = Path(args.out) if args.out else default_out_dir(campaign)
    if not out.is_dir():
        raise UsageError(f"--out: no such campaign folder: {out}")
    manifest = refresh_manifest(campaign, out, source=args.config)
    done = sum(r["status"] in ("finished", "skipped") for r in manifest["runs"])
    print(json.dumps(manifest["runs"]) if args.json else
          f"{out}: manifest rewritten, {done} of {len(manifest['runs'])} runs finished")
    return 0


def cmd_campaign_report(args):
    from validation.analysis.report import report_campaign

    result = report_campaign(args.run_dir)
    print(json.dumps(result) if args.json else f"{args.run_dir}: report {result['report']}")
    return 0


def cmd_show(args):
    from validation.analysis.swim_views import show_run

    result = show_run(args.run_dir, args.out, law=args.law, animation=args.format)
    for note in result["notes"]:
        print(f"sandswim: warning: {note}", file=sys.stderr)
    print(json.dumps(result) if args.json else
          f"{args.run_dir}: path plot {result['path_plot']}; animation {result['animation'] or 'none'}")
    return 0 if result["animation"] else 1


def build_parser():
    parser = argparse.ArgumentParser(prog="sandswim", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("connection", help="fit (or compute exactly) the local connection on a shape grid")
    _add_law_options(p)
    p.add_argument("--grid", nargs=3, type=float, metavar=("MIN", "MAX", "N"), default=(-2.5, 2.5, 41))
    p.add_argument("--out", required=True, help="output HDF5 file")
    p.add_argument("--force", action="store_true", help="overwrite an --out file that is not a connection file")
    p.set_defaults(func=cmd_connection)

    p = sub.add_parser("predict", help="net displacement per cycle of a gait, three ways")
    _add_law_options(p)
    p.add_argument("--gait", default="circle", choices=GAIT_NAMES)
    p.add_argument("--amplitude", type=float, default=1.0, help="rad (butterfly: a scale factor)")
    p.add_argument("--direction", default="ccw", choices=DIRECTIONS)
    p.add_argument("--grid", nargs=3, type=float, metavar=("MIN", "MAX", "N"), default=(-2.5, 2.5, 41),
                   help="connection grid for the connection and CCF predictions")
    p.add_argument("--steps", type=int, default=400, help="integration steps per cycle")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("figures", help="the paper's RFT figures (PNG) and their data (HDF5)")
    p.add_argument("--out", default="out/figures")
    p.add_argument("--law", default="plastic-6mm",
                   help="granular law to set beside the viscous one: a preset or a law file (JSON)")
    p.add_argument("--force", action="store_true", help="overwrite a figure-data file that is not ours")
    p.set_defaults(func=cmd_figures)

    p = sub.add_parser("swim", help="the robot swimming in a DEM bed (one gait)")
    _add_run_options(p)
    p.set_defaults(func=cmd_swim)

    p = sub.add_parser("drag", help="DEM drag of one link -> a granular law file")
    _add_run_options(p)
    p.set_defaults(func=cmd_drag)

    p = sub.add_parser("campaign", help="config-driven DEM campaigns compared with RFT, and their reports")
    csub = p.add_subparsers(dest="campaign_command", required=True)
    c = csub.add_parser("run", help="run every run of a campaign config (skips finished, resumes unfinished)")
    c.add_argument("config", help="TOML config with a [campaign] table")
    c.add_argument("--out", default=None, help="campaign folder (default out/campaign/<campaign.name>)")
    c.add_argument("--workers", type=int, default=None, help="runs at once (default campaign.workers)")
    c.add_argument("--executor", default="local", choices=("local", "dask"))
    c.add_argument("--scheduler", default=None, metavar="ADDRESS", help="dask scheduler (default: a LocalCluster)")
    c.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override any config key")
    c.add_argument("--no-cache", action="store_true", help="settle fresh beds instead of using the bed cache")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_campaign_run)
    c = csub.add_parser("refresh", help="rewrite a campaign folder's manifest from its config and the finished "
                        "runs on disk (after runs made one at a time), running nothing")
    c.add_argument("config", help="TOML config with a [campaign] table")
    c.add_argument("--out", default=None, help="campaign folder (default out/campaign/<campaign.name>)")
    c.add_argument("--set", action="append", metavar="KEY.PATH=VALUE", help="override any config key")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_campaign_refresh)
    c = csub.add_parser("report", help="comparisons, figures and report of a campaign folder")
    c.add_argument("run_dir", help="the campaign folder (holds campaign.json)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_campaign_report)

    p = sub.add_parser("show", help="animation of the bed slice and path plot (DEM beside RFT) of one swim")
    p.add_argument("run_dir", help="a finished swim's folder (summary.json, swim.h5, snapshots.h5)")
    p.add_argument("--out", default=None, help="folder for path.png and slice.gif (default the run folder)")
    p.add_argument("--law", default=None, help="RFT law of the path plot (default the run's rft.law)")
    p.add_argument("--format", default="gif", choices=("gif", "mp4"), help="mp4 needs ffmpeg (else a GIF)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("verify", help="run the DEM verification suite")
    p.add_argument("--json", action="store_true", help="one JSON object per check")
    p.add_argument("--only", default=None, help="run only checks whose name contains this text")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--arch", default="cpu", choices=("cpu", "cuda", "vulkan"),
                   help="Taichi arch (metal has no f64); an arch that is not there is an error")
    p.add_argument("--fixed-point", action="store_true",
                   help="sum the contacts in 64-bit fixed point (Engine.fixed_point_sums, a candidate design)")
    p.set_defaults(func=cmd_verify)
    return parser


def main(argv=None):
    # Taichi prints a banner on stdout at import; stdout carries this command's results (JSON lines).
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    args = build_parser().parse_args(argv)
    previous = _on_sigterm()
    try:
        return args.func(args)
    except (ValueError, OSError) as err:  # input problems: one line, no traceback
        print(f"sandswim: error: {err}", file=sys.stderr)
        return 2
    except MemoryError as err:  # an allocation no estimate foresaw: one line, what to make smaller
        print(f"sandswim: error: not enough memory for this {args.command} ({err}); use a smaller grid, fewer "
              "steps or directions, or a smaller bed", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        print(f"sandswim: {interrupted_message(args)}", file=sys.stderr)
        return 143 if isinstance(err, Terminated) else 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class Terminated(KeyboardInterrupt):
    """SIGTERM (kill, a batch system's time limit): ended like Ctrl-C, with exit status 143."""


def _raise_terminated(signum, frame):
    raise Terminated()


def _on_sigterm():
    """SIGTERM handled like Ctrl-C while a command runs (main thread only); returns the previous handler."""
    import threading
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


def interrupted_message(args) -> str:
    """What an interrupted command leaves: where it resumes from, and how."""
    where = getattr(args, "resumable", None)
    if where is None:
        return "interrupted"
    if getattr(args, "resumable_campaign", False):
        held = sum(1 for _ in Path(where).glob("runs/*/checkpoint.h5"))
        return (f"interrupted; finished runs in {where} are kept, {held} unfinished run(s) resume from their "
                "checkpoints and the others start again (stopped before their first checkpoint; beds already in "
                "the bed cache are kept, and a bed that was settling resumes from its checkpoint there): run the "
                "same command again")
    if (Path(where) / "checkpoint.h5").exists() or any((Path(where) / "parts").glob("*.npz")):
        return f"interrupted; the run in {where} is resumable from its checkpoint: run the same command again"
    return (f"interrupted before the run in {where} wrote its first checkpoint; the same command starts it again "
            "(beds already in the bed cache are kept, and a bed that was settling resumes from its checkpoint there)")


if __name__ == "__main__":
    sys.exit(main())
