"""Speed of the RFT model: prints JSON figures (not a test).

- the granular connection with R^2 and CCF on a 41 x 41 grid over +-2.5 rad with 24 directions (goal < 5 s);
- a nonlinear-RFT prediction of one gait cycle of 400 steps (goal < 1 s).
Usage: python benchmarks/rft_speed.py [--law plastic-6mm] [--repeat 3]
"""

import argparse
import json
import time

import numpy as np

from rft_model.connection import fit_connection
from rft_model.curvature import ccf_grid
from rft_model.laws import load_law
from rft_model.predict import rft_motions
from swimmer.gaits import Circle


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--law", default="plastic-6mm")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    law = load_law(args.law)
    axis = np.linspace(-2.5, 2.5, 41)

    def connection():
        field = fit_connection(law, axis, axis, 24)
        return field, ccf_grid(field)

    t_conn, (field, _) = best_of(connection, args.repeat)
    t_rft, motions = best_of(lambda: rft_motions(law, [Circle(1.0, direction="cw")], 400), args.repeat)
    print(json.dumps({"law": law.name, "connection_41x41x24_s": round(t_conn, 3), "goal_connection_s": 5.0,
                      "unconverged": field.n_unconverged, "r2_mean": field.r2.mean(axis=(0, 1)).round(3).tolist(),
                      "rft_cycle_400_steps_s": round(t_rft, 3), "goal_rft_cycle_s": 1.0,
                      "rft_unit_circle_cw_x": float(motions[0].net[0])}))


if __name__ == "__main__":
    main()
