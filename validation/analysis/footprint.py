"""The bed a swim needs: the region every link corner sweeps over a run, from nonlinear RFT, and the bed around it.

Why: the links collide with particles only, never with the container (``validation.runs.swim.wall_clearance``), and
a bed sized from RFT's own travel is too short when the DEM swims farther: the first study base swam 2.2x as far as
plastic-6mm RFT and ran into its end wall. So the region is RFT's motion with its travel scaled by
``travel_factor`` (the DEM's displacement per cycle over RFT's, measured in a run of the same gait and bed):

- one cycle of nonlinear RFT (``rft_model.predict.rft_motions``, the run's [rft].law), g(tau) in the middle-link
  frame, and its net motion per cycle n; the DEM model: every cycle's g(tau) with x, y and theta times the factor,
  cycle k starting at (factor n)^k (SE(2) composition);
- the straight robot at the start and each sample's link corners (``swimmer.geometry.link_corners``) over
  ``cycles`` cycles (the ramp's shapes lie between the straight one and the gait's first: the straight one is
  included, the ramp not sampled);
- the region about the start pose (the middle link's centre, heading +x); the bed: region + ``margin`` on every
  side, the robot started at the region's x centre (``robot.start_x`` = -centre) and centred in y (swim.py has no
  start offset across the bed, so the width is twice the larger side plus the margins).

``python -m validation.analysis.footprint CONFIG [--travel-factor F] [--cycles C] [--margin M]`` prints, per run
of a campaign (or for a run config), the region, the bed it needs and the clearance the configured bed leaves.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from swimmer import se2
from swimmer.geometry import link_corners

#: bed beyond the swept region on every side [m] (configs/validation_study.toml: the margin of
#: configs/drag_paper_link.toml's link, about 1.6 link heights or 14 diameters of 6 mm)
DEFAULT_MARGIN = 0.086


def swept_region(cfg, cycles: float | None = None, travel_factor: float = 1.0, steps: int = 200) -> dict:
    """{x: (min, max), y: (min, max)} [m] of every link corner about the start pose (module docstring) over
    ``cycles`` cycles (default: the run's ramp + cycles), and the RFT net motion per cycle [BL, BL, rad]."""
    from rft_model.laws import load_law
    from rft_model.predict import rft_motions

    r = cfg.robot
    bl = 3 * r.link_length
    gait = cfg.gait_object()
    motion = rft_motions(load_law(cfg.rft.law), [gait], steps)[0]
    n_cycles = cfg.gait.cycles + cfg.gait.ramp_cycles if cycles is None else cycles
    to_m = np.array([bl, bl, 1.0])
    one = motion.poses * to_m * travel_factor  # (steps + 1, 3): g(tau) of one cycle, travel scaled
    whole = int(np.ceil(n_cycles))
    poses, tau = [], []
    start = np.zeros(3)
    for k in range(whole):
        poses.append(se2.compose(start, one))
        tau.append(motion.tau)
        start = se2.compose(start, one[-1])
    poses, tau = np.concatenate(poses), np.concatenate(tau)
    keep = np.arange(len(poses)) <= n_cycles / whole * (len(poses) - 1)  # (a fractional last cycle)
    alpha = gait.shape(tau[keep])  # (motion.tau: the gait phase in rad)
    corners = link_corners(poses[keep], alpha, r.link_length, r.link_width).reshape(-1, 2)
    straight = link_corners(np.zeros(3), np.zeros(2), r.link_length, r.link_width).reshape(-1, 2)
    pts = np.concatenate([corners, straight])
    return {"x": (float(pts[:, 0].min()), float(pts[:, 0].max())),
            "y": (float(pts[:, 1].min()), float(pts[:, 1].max())),
            "cycles": float(n_cycles), "travel_factor": float(travel_factor),
            "rft_net_per_cycle": motion.net.tolist(), "law": cfg.rft.law}


def bed_for(region: dict, margin: float = DEFAULT_MARGIN) -> dict:
    """The bed around a swept region: length, width [m] and robot.start_x (module docstring)."""
    (x0, x1), (y0, y1) = region["x"], region["y"]
    return {"length": x1 - x0 + 2 * margin, "width": 2 * max(-y0, y1) + 2 * margin, "start_x": -0.5 * (x0 + x1),
            "margin": margin}


def clearance(cfg, region: dict) -> float:
    """The least distance [m] from the swept region to a side wall of the configured bed (negative: through it)."""
    b = cfg.bed
    cx, cy = 0.5 * b.length + cfg.robot.start_x, 0.5 * b.width
    (x0, x1), (y0, y1) = region["x"], region["y"]
    return float(min(cx + x0, b.length - (cx + x1), cy + y0, b.width - (cy + y1)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m validation.analysis.footprint", description=__doc__.split("\n")[0])
    p.add_argument("config", help="a run config or a campaign config (every run)")
    p.add_argument("--travel-factor", type=float, default=1.0,
                   help="the DEM's displacement per cycle over nonlinear RFT's (default 1: RFT's own)")
    p.add_argument("--cycles", type=float, default=None, help="cycles to sweep (default: ramp + gait.cycles)")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN, help="bed beyond the region [m]")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    from ..config import ConfigError, load_campaign

    try:
        campaign = load_campaign(args.config)
    except ConfigError as err:
        print("\n".join(err.problems), file=sys.stderr)
        return 2
    rows = []
    for run in campaign.runs():
        cfg = run.config
        region = swept_region(cfg, args.cycles, args.travel_factor)
        rows.append({"index": run.index, "label": run.label(), "region": region, "bed": bed_for(region, args.margin),
                     "configured": {"length": cfg.bed.length, "width": cfg.bed.width, "start_x": cfg.robot.start_x},
                     "clearance": clearance(cfg, region)})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'idx':>3} {'run':<34} {'x range [cm]':>15} {'y range [cm]':>15} {'needs L x W, start_x [cm]':>27} "
          f"{'has':>20} {'clear [cm]':>10}")
    for r in rows:
        g, b, c = r["region"], r["bed"], r["configured"]
        print(f"{r['index']:>3} {r['label'][:34]:<34} {100 * g['x'][0]:>7.1f}{100 * g['x'][1]:>+8.1f} "
              f"{100 * g['y'][0]:>7.1f}{100 * g['y'][1]:>+8.1f} "
              f"{100 * b['length']:>10.1f} x {100 * b['width']:<5.1f} {100 * b['start_x']:>+7.1f} "
              f"{100 * c['length']:>7.1f} x {100 * c['width']:<5.1f} {100 * c['start_x']:>+5.1f} "
              f"{100 * r['clearance']:>10.1f}")
    print(f"travel factor {args.travel_factor:g} (DEM / nonlinear RFT displacement per cycle), margin "
          f"{100 * args.margin:g} cm; 'clear': the configured bed's least distance to the region")
    return 0


if __name__ == "__main__":
    sys.exit(main())
