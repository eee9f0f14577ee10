"""Which training data makes the GP residual predict best: velocity source, grid and features.

Takes a finished ablation folder (``festgp ablation --out DIR``): its training bags, fitted car
(``fit/vehicle.yaml``) and model-RMSE test logs (``model_rmse/<track>/bag``, physics MPC on tracks
not used for training). For each variant it trains the GP on the training bags as the ablation
does (festgp.gp.data) and reports the 1 s multi-step prediction RMSE of fitted physics + GP
against the fitted physics (festgp.sim.validation, measured steering ramped), against SLAM/IMU and
against the simulator's true state, averaged over the test logs. It also reports how close the
offline smoother's velocities (festgp.logs.smoother) are to the truth on the training bags.

    python experiments/gp_targets.py --ablation out/ablation-racing --out out/gp_targets
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from festgp.gp import TrainConfig
from festgp.gp.data import TRAINING_PRESETS, TrainingData, train_from_logs
from festgp.logs import load_dataset
from festgp.logs import topics as T
from festgp.logs.smoother import smooth_dataset, smooth_log
from festgp.physics.params import load_car
from festgp.sim.validation import validate_bag

BASE = ("vx", "vy", "r", "delta", "a")
VARIANTS = {
    # name: how the pairs are formed (reference, grid Hz, pair step s, features); presets first
    "slam-10Hz": TRAINING_PRESETS["slam-10Hz"],
    "smoothed-0.1s": TrainingData("smoothed", 20.0, 0.1, BASE),
    "smoothed-0.05s": TrainingData("smoothed", 20.0, 0.05, BASE),
    "smoothed-0.02s": TrainingData("smoothed", 50.0, 0.02, BASE),
    "smoothed-0.02s+ddelta": TRAINING_PRESETS["smoothed-0.02s+ddelta"],
    "truth-0.02s+ddelta": TrainingData("ground_truth", 50.0, 0.02, (*BASE, "ddelta")),  # sim only
}


def smoother_accuracy(bags) -> dict:
    """v_x, v_y RMSE against the truth: raw fresh SLAM samples, the smoother at the IMU's 100 Hz
    (what training uses) and the smoother run on a 20 Hz grid (accelerations held longer)."""
    rows = []
    for b in bags:
        ds = load_dataset(b, 50.0)
        v, _ = smooth_log(ds)
        ok = ds.valid & (ds.gt("vx") > 3.0)
        fresh = ok & ds.fresh(T.SLAM_ODOM)
        d20 = load_dataset(b, 20.0)
        v20 = smooth_dataset(d20).v
        ok20 = d20.valid & (d20.gt("vx") > 3.0)
        row = []
        for i, k in enumerate(("vx", "vy")):
            row.append(np.sqrt(np.mean((ds.slam_v[fresh, i] - ds.gt(k)[fresh]) ** 2)))
            row.append(np.sqrt(np.mean((v[ok, i] - ds.gt(k)[ok]) ** 2)))
            row.append(np.sqrt(np.mean((v20[ok20, i] - d20.gt(k)[ok20]) ** 2)))
        rows.append(row)
    m = np.mean(rows, axis=0)
    names = [f"{k}_{w}" for k in ("vx", "vy") for w in ("raw", "smoothed", "smoothed_20Hz")]
    return dict(zip(names, m.tolist(), strict=True))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ablation", type=Path, required=True, help="a finished ablation folder")
    ap.add_argument("--out", type=Path, default=Path("out/gp_targets"))
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--inducing", type=int, default=50)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args(argv)
    summary = json.loads((a.ablation / "summary.json").read_text())
    bags = summary["artifacts"]["training_bags"]
    car = a.ablation / "fit" / "vehicle.yaml"
    params = load_car(car).params
    tests = sorted((a.ablation / "model_rmse").glob("*/bag"))
    if not tests:
        raise SystemExit(f"{a.ablation}: no model_rmse/<track>/bag test logs")
    test_ds = [load_dataset(b) for b in tests]
    a.out.mkdir(parents=True, exist_ok=True)
    results: dict = {"ablation": str(a.ablation), "test_logs": [str(b) for b in tests]}
    results["smoother"] = smoother_accuracy(bags)
    print("smoother vs truth (training bags):", json.dumps(results["smoother"]), flush=True)
    rows = {}
    for name in a.variants:
        t0 = time.perf_counter()
        config = TrainConfig(n_inducing=a.inducing, steps=a.steps)
        res, report = train_from_logs(bags, params, VARIANTS[name], config)
        seconds = time.perf_counter() - t0
        pairs = report.pairs
        row = {"pairs": len(pairs), "seconds": seconds}
        for against in ("slam", "ground_truth"):
            acc = []
            for ds in test_ds:
                rep = validate_bag(
                    ds, params, gp=res.predictor, reference=against, steering="measured-ramp"
                )
                f, g = rep.rmse["dynamic"][1.0], rep.rmse["dynamic+gp"][1.0]
                acc.append(
                    [f["vy_rmse_mps"], f["r_rmse_radps"], g["vy_rmse_mps"], g["r_rmse_radps"]]
                )
            fv, fr, gv, gr = np.mean(acc, axis=0)
            row[against] = {"fitted_vy": fv, "fitted_r": fr, "gp_vy": gv, "gp_r": gr,
                            "vy_change": gv / fv - 1, "r_change": gr / fr - 1}  # fmt: skip
        rows[name] = row
        s, g = row["slam"], row["ground_truth"]
        print(
            f"{name:24s} {len(pairs):6d} pairs {seconds:5.1f} s | vs SLAM "
            f"v_y {s['vy_change']:+.1%} r {s['r_change']:+.1%} | vs truth "
            f"v_y {g['vy_change']:+.1%} r {g['r_change']:+.1%}",
            flush=True,
        )
    results["variants"] = rows
    lines = [
        "| variant | pairs | train s | v_y 1 s vs SLAM | r 1 s vs SLAM | v_y 1 s vs truth "
        "| r 1 s vs truth |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        s, g = r["slam"], r["ground_truth"]
        lines.append(
            f"| {name} | {r['pairs']} | {r['seconds']:.1f} "
            f"| {s['gp_vy']:.4f} ({s['vy_change']:+.1%}) | {s['gp_r']:.4f} ({s['r_change']:+.1%}) "
            f"| {g['gp_vy']:.4f} ({g['vy_change']:+.1%}) | {g['gp_r']:.4f} ({g['r_change']:+.1%}) |"
        )
    (a.out / "gp_targets.md").write_text("\n".join(lines) + "\n")
    (a.out / "gp_targets.json").write_text(json.dumps(results, indent=1, default=float))
    print("\n".join(lines))
    return results


if __name__ == "__main__":
    main()
