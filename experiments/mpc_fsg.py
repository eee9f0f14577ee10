"""Issue 4 acceptance run: the RTI MPC on the FSG layout, realistic plant (150 ms steering dead
time, 100 ms SLAM latency, calibration bias, load transfer), 10 laps, for each delay handling:
festgp's prediction vs the thesis's work-around (apply the 3rd or the 5th command of the plan).

    .venv/bin/python experiments/mpc_fsg.py --out out/experiments/mpc_fsg [--laps 10] [--seeds 0 1]

``--track A B ...``: other layouts (files or built-in names such as ``trackdrive-5``), each
raced with every variant and seed (results keyed ``"<track> <variant>"``).
``--seeds``: the sensor-noise seeds of the plant; each variant runs once per seed (results keyed
``"<variant> seed <k>"``), since one closed-loop run is a single sample of a chaotic process.
``--variants predict``: only some delay handlings. ``--vehicle FILE``: the MPC's car (e.g.
the parameters ``festgp fit`` identified from logged laps; the QSS reference stays the plant's
nominal car). ``--mpc '{"constraints": {...}}'``: MPC
options (JSON, as ``festgp.mpc.config`` keys) for every variant, e.g. an ablation of one term.

Writes results.json and prints a table (lap times, ratio to the QSS limit, cones, track-limit
violations, max |e|, the lap time of the MPC's target-speed profile itself, step times,
fallbacks).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from festgp.control.speed import qss_reference
from festgp.factory import make_controller, make_plant
from festgp.physics.params import load_car
from festgp.study import drive
from festgp.track import load_track
from festgp.track.qss import profile_lap_time

FSG = Path(__file__).resolve().parents[2] / "shared/data/tracks/fssim/FSG.yaml"
VARIANTS = {
    "predict": {"delay": {"mode": "predict"}},
    "3rd command": {"delay": {"mode": "nth-command", "command_index": 2}},
    "5th command": {"delay": {"mode": "nth-command", "command_index": 4}},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("out/experiments/mpc_fsg"))
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument(
        "--track", nargs="+", default=[str(FSG)], help="layouts (files or built-in names)"
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--plant", default="fest18_real", help="plant config (name or YAML path)")
    ap.add_argument("--mpc", type=json.loads, default={}, help="MPC options as JSON")
    ap.add_argument(
        "--vehicle",
        type=Path,
        default=None,
        help="the MPC's vehicle YAML (e.g. a festgp fit result); default: the plant's nominal car",
    )
    args = ap.parse_args()
    results = {}
    runs = [(tr, v, VARIANTS[v], s) for tr in args.track for s in args.seeds for v in args.variants]
    tracks = {name: load_track(name) for name in args.track}
    for track_name, variant, options, seed in runs:
        track = tracks[track_name]
        name = variant if len(args.seeds) == 1 else f"{variant} seed {seed}"
        if len(args.track) > 1:
            name = f"{Path(track_name).stem} {name}"
        plant = make_plant(args.plant, track)
        params = plant.car.params
        qss = qss_reference(track, params)
        model = params if args.vehicle is None else load_car(args.vehicle).params
        delay = {**args.mpc.get("delay", {}), **options["delay"]}  # --mpc's delay keys stay
        ctrl = make_controller("mpc", model, **{**args.mpc, "delay": delay})
        s, res = drive(track, ctrl, plant, args.laps, qss, seed=seed)
        target_lap = profile_lap_time(ctrl.track, ctrl.speed.v_ref)  # the path it follows
        # The QSS lap of the path the MPC follows: the centre line's, or a racing line's.
        path_qss = qss if ctrl.track is track else qss_reference(ctrl.track, params)
        laps = s["lap_times_s"]
        flying = laps[1:] if len(laps) > 1 else laps
        results[name] = {
            "qss_lap_time_s": qss,
            "path": ctrl.track.name,
            "path_qss_lap_time_s": path_qss,
            "mean_flying_ratio_to_path_qss": float(np.mean(flying)) / path_qss if flying else None,
            "target_profile_lap_time_s": target_lap,
            "target_profile_ratio_to_qss": target_lap / qss,
            "lap_times_s": laps,
            "best_ratio_to_qss": min(flying) / qss if flying else None,
            "mean_flying_ratio_to_qss": float(np.mean(flying)) / qss if flying else None,
            "cones_hit": s["cones_hit"],
            "min_cone_clearance_m": s.get("min_cone_clearance_m"),
            "track_limit_violations": s["track_limit_violations"],
            "max_abs_lateral_error_m": s["max_abs_lateral_error_m"],
            "rms_lateral_error_m": float(np.sqrt(np.mean(res.e_lat**2))),
            "step_time_ms": s["step_time_ms"],
            "aborted": s["aborted"],
            "controller_stats": s["controller_stats"],
        }
        r = results[name]
        print(
            f"{name:>19}: laps {len(laps)}/{args.laps}, flying mean "
            f"{r['mean_flying_ratio_to_qss'] or float('nan'):.3f} x QSS ({qss:.2f} s; "
            f"{r['mean_flying_ratio_to_path_qss'] or float('nan'):.3f} x its path's "
            f"{path_qss:.2f} s), cones "
            f"{r['cones_hit']} (closest {r['min_cone_clearance_m'] or float('nan'):.2f} m), "
            f"violations {r['track_limit_violations']}, max|e| "
            f"{r['max_abs_lateral_error_m']:.2f} m, rms e {r['rms_lateral_error_m']:.2f} m, "
            f"target profile {r['target_profile_ratio_to_qss']:.3f} x QSS, step "
            f"p99 {r['step_time_ms']['p99']:.2f} ms, aborted {r['aborted']}",
            flush=True,
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    print(f"written {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
