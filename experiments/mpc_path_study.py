"""Issue 4 study: where the MPC passes closest to the cones, how far it runs from its own path,
and how often the advanced step's active set changes.

    .venv/bin/python experiments/mpc_path_study.py [--track FSG.yaml] [--laps 3] [--seed 0]
        [--mpc JSON] [--vehicle FILE] [--plant fest18_real] [--out DIR]

Drives the RTI MPC (realistic plant) and prints:

- lap-time ratio to the centre line's QSS lap, cones, track-limit violations, closest pass;
- the closest passes (at the control rate, at most one per 8 m of track): side, speed, target
  speed, distance from the path the MPC follows, lateral velocity, path curvature;
- the mean signed distance from that path (+ left) after the first 20 s, on straights
  (|kappa| < 0.01 1/m), left turns (kappa > 0.03) and right turns (kappa < -0.03): a steering
  error of one hand (calibration offset) shows on the straights, one of the gain or understeer
  in both turns, with opposite signs;
- the advanced step's active-set changes per step (share of steps by count) and the feedback
  solve's time by count;
- the steering calibration's state (festgp.mpc.calibration).

Writes results.json under ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from festgp.control.speed import qss_reference
from festgp.factory import make_controller, make_plant
from festgp.physics.params import load_car
from festgp.sim.metrics import Footprint, cone_clearances
from festgp.stats import percentiles
from festgp.study import drive
from festgp.track import load_track

FSG = Path(__file__).resolve().parents[2] / "shared/data/tracks/fssim/FSG.yaml"
CHANGE_BINS = ((0, 0), (1, 3), (4, 10), (11, 10**6))


def closest_passes(track, body, spacing_m: float = 8.0, count: int = 6):
    """(clearance m, side, index) of the closest passes to a cone, at most one per spacing_m."""
    corners = Footprint().corners(body[:, 0], body[:, 1], body[:, 2])
    clear = np.full(len(body), np.inf)
    side = np.zeros(len(body), dtype=int)
    for sign, cones in ((1, track.cones_left), (-1, track.cones_right)):
        _, d = cone_clearances(cones, corners)
        if len(d):
            d = d.min(axis=0)
            better = d < clear
            clear[better], side[better] = d[better], sign
    s_centre = np.asarray(track.project(body[:, :2])[0])
    out, taken = [], []
    for i in np.argsort(clear):
        if not np.isfinite(clear[i]) or len(out) >= count:
            break
        if any(abs(s_centre[i] - q) < spacing_m for q in taken):
            continue
        taken.append(s_centre[i])
        out.append((float(clear[i]), "left" if side[i] > 0 else "right", int(i)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--track", default=str(FSG))
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plant", default="fest18_real")
    ap.add_argument("--mpc", type=json.loads, default={}, help="MPC options as JSON")
    ap.add_argument("--vehicle", type=Path, default=None, help="the MPC's vehicle YAML")
    ap.add_argument("--out", type=Path, default=Path("out/experiments/mpc_path_study"))
    args = ap.parse_args()
    track = load_track(args.track)
    plant = make_plant(args.plant, track)
    params = plant.car.params
    qss = qss_reference(track, params)
    model = params if args.vehicle is None else load_car(args.vehicle).params
    ctrl = make_controller("mpc", model, **args.mpc)
    steps = []  # (feedback solve ms, active-set changes or -1 when the QP was solved)

    def recorded(event):
        if event.kind == "solve":
            res = event.result
            steps.append((res.solve_ms, int(res.stats.get("advanced_step_changes", -1))))

    ctrl.solver.add_observer(recorded)
    s, res = drive(track, ctrl, plant, args.laps, qss, seed=args.seed)
    path = ctrl.track
    proj = [path.project(xy) for xy in res.body[:, :2]]
    s_path = np.array([float(p[0]) for p in proj])
    e_path = np.array([float(p[1]) for p in proj])
    kappa = np.asarray(path.interpolate(s_path).kappa)
    v = np.hypot(res.body[:, 3], res.body[:, 4])
    laps = s["lap_times_s"]
    flying = laps[1:] if len(laps) > 1 else laps
    out = {
        "track": str(args.track),
        "path": ctrl.path_note,
        "lap_times_s": laps,
        "mean_flying_ratio_to_qss": float(np.mean(flying)) / qss if flying else None,
        "cones_hit": s["cones_hit"],
        "track_limit_violations": s["track_limit_violations"],
        "min_cone_clearance_m": s.get("min_cone_clearance_m"),
        "closest_passes": [],
        "steering_calibration": ctrl.statistics()["steering_calibration"],
    }
    ratio = out["mean_flying_ratio_to_qss"] or float("nan")
    print(
        f"{track.name} ({ctrl.path_note}): flying {ratio:.3f} x QSS ({qss:.2f} s), cones "
        f"{s['cones_hit']}, violations {s['track_limit_violations']}, closest pass "
        f"{s.get('min_cone_clearance_m') or float('nan'):.3f} m"
    )
    for clear, side, i in closest_passes(track, res.body):
        row = {
            "clearance_m": clear,
            "side": side,
            "t_s": float(res.t[i]),
            "s_path_m": float(s_path[i]),
            "v_mps": float(v[i]),
            "v_target_mps": float(ctrl.speed.profile(s_path[i])),
            "from_path_m": float(e_path[i]),
            "vy_mps": float(res.body[i, 4]),
            "kappa_path_1pm": float(kappa[i]),
        }
        out["closest_passes"].append(row)
        print(
            f"  {clear:+.3f} m {side:5s} t {row['t_s']:6.2f} s, s {row['s_path_m']:6.1f} m, "
            f"v {row['v_mps']:5.2f} (target {row['v_target_mps']:5.2f}) m/s, from path "
            f"{row['from_path_m']:+.2f} m, v_y {row['vy_mps']:+.2f} m/s, "
            f"kappa {row['kappa_path_1pm']:+.3f} 1/m"
        )
    late = res.t > 20.0
    masks = {
        "all": late,
        "straights": late & (np.abs(kappa) < 0.01),
        "left_turns": late & (kappa > 0.03),
        "right_turns": late & (kappa < -0.03),
    }
    out["mean_from_path_m"] = {
        k: float(np.mean(e_path[m])) if m.any() else None for k, m in masks.items()
    }
    print(
        "  mean distance from the path (+ left) after 20 s: "
        + ", ".join(f"{k} {val:+.3f} m" for k, val in out["mean_from_path_m"].items() if val)
    )
    ms = np.array([a for a, _ in steps])
    ch = np.array([b for _, b in steps])
    hom = ch >= 0
    out["advanced_step"] = {"steps": len(steps), "qp_solved": int(np.sum(~hom)), "by_changes": []}
    print(f"  advanced step: {int(hom.sum())} of {len(steps)} steps (the rest solved the QP)")
    for lo, hi in CHANGE_BINS:
        m = hom & (ch >= lo) & (ch <= hi)
        if not m.any():
            continue
        row = {"changes": [lo, hi], "share": float(m.sum() / len(steps))}
        row["solve_ms"] = percentiles(ms[m])
        out["advanced_step"]["by_changes"].append(row)
        print(
            f"    {lo}-{hi if hi < 10**6 else 'more'} changes: {100 * row['share']:.0f} % of "
            f"steps, solve median {row['solve_ms']['median']:.2f} ms, "
            f"p99 {row['solve_ms']['p99']:.2f} ms"
        )
    print(f"  steering calibration: {out['steering_calibration']}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(out, indent=2, default=str))
    print(f"written {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
