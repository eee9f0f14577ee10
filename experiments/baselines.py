"""Baseline controllers on the ideal and the realistic FEST18 plant: lap table.

    .venv/bin/python experiments/baselines.py [--track NAME_OR_FILE] [--laps N] [--out DIR]

Shows what the thesis saw on the real car: geometric controllers that lap the ideal car well
degrade once the 150 ms steering delay, 100 ms SLAM latency and the steering-map bias are on.
Writes DIR/baselines.json and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from festgp.control.baselines import BASELINES
from festgp.control.speed import qss_reference
from festgp.factory import make_controller, make_plant
from festgp.sim.runner import run_closed_loop
from festgp.track import load_track


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--track", default="festgp-trackdrive")
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("out/experiments/baselines"))
    args = ap.parse_args()
    track = load_track(args.track)
    rows = []
    for plant_name in ("ideal", "fest18_real"):
        plant = make_plant(plant_name)
        qss = qss_reference(track, plant.car.params)
        for name in BASELINES:
            ctrl = make_controller(name, plant.car.params)
            res = run_closed_loop(track, ctrl, plant, laps=args.laps, qss_lap_time_s=qss)
            s = res.summary
            rows.append({"plant": plant_name, "controller": name, **s})
            laps = " ".join(f"{t:6.2f}" for t in s["lap_times_s"]) or "  -   "
            print(
                f"{plant_name:12s} {name:13s} laps [{laps}] s  QSS {qss:6.2f} s  cones "
                f"{s['cones_hit']:3d}  off-track {s['track_limit_violations']:3d}  max|e| "
                f"{s['max_abs_lateral_error_m']:5.2f} m  {s['aborted'] or ''}"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "baselines.json").write_text(json.dumps(rows, indent=1))
    print(f"written {args.out / 'baselines.json'}")


if __name__ == "__main__":
    main()
