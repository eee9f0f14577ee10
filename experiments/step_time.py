"""The MPC's controller step and RTI preparation in the closed loop on FSG (default config, the
fest18_real plant), repeated, for a quick before/after comparison of a change to the controller:

    .venv/bin/python experiments/step_time.py [--laps 2] [--repeats 2] [--track FILE]

Prints per repeat the step median / p99 (ms), the preparation's median / p99 / max, the lap
times and cones; ``make bench`` remains the full benchmark.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from festgp.factory import make_plant
from festgp.mpc.controller import MPCController
from festgp.physics.params import load_car
from festgp.sim.runner import run_closed_loop
from festgp.track import load_track

FSG = Path(__file__).resolve().parents[2] / "shared/data/tracks/fssim/FSG.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--track", default=str(FSG), help="layout (file or built-in name)")
    args = ap.parse_args()
    track = load_track(args.track)
    params = load_car().params
    out = []
    for _ in range(args.repeats):
        ctrl = MPCController(params)
        res = run_closed_loop(track, ctrl, make_plant(track=track), laps=args.laps, seed=0)
        steps = res.step_ms[res.step_ms > 0]
        s = res.summary
        out.append(
            {
                "step_median_ms": float(np.median(steps)),
                "step_p99_ms": float(np.percentile(steps, 99)),
                "prepare_ms": s.get("prepare_time_ms"),
                "lap_times_s": s["lap_times_s"],
                "cones_hit": s["cones_hit"],
            }
        )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
