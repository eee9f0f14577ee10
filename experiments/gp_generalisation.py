"""How much of the physics model's one-step residual a GP explains on a log it was not trained on
(leave one log out), with the car's own states (SLAM pose and velocity, IMU yaw rate) and with
the simulator's ground truth, for a feature set with and without the steering rate.

    .venv/bin/python experiments/gp_generalisation.py [--logs out/ablation/train/*/bag]
        [--params data/fest18/vehicle.yaml] [--out out/experiments/gp_generalisation]

For each log held out: a GP (``--inducing`` points, ``--steps`` Adam steps) is trained on the
others' pairs (festgp.gp.data.train_from_logs against the physics of ``--params``) and scored
on the held-out pairs: explained variance 1 - mean((y - mean)^2) / var(y) per output (dv_y,
dr), next to the same score on its own training pairs. A high training score with a low
held-out one means the residual is a function of the features that the GP does not carry over
to other laps (the laps cover other parts of the feature space); a low training score with SLAM
and a high one with ground truth means sensor noise. Writes results.json and prints a table.
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np

from festgp.gp import TrainConfig, predict
from festgp.gp.data import TrainingData, pairs_from_logs, train_from_logs
from festgp.gp.features import DEFAULT_FEATURES, FeatureSet
from festgp.logs import load_dataset
from festgp.logs.arrays import from_dataset
from festgp.physics.params import load_car

FEATURE_SETS = {
    "base": DEFAULT_FEATURES,
    "+ddelta": FeatureSet(names=(*DEFAULT_FEATURES.names, "ddelta")),
}
RATE_HZ, STEP_S = 20.0, 0.1


def _explained(gp, x, y) -> list[float]:
    m = np.asarray(predict(gp, x)[0])
    return (1.0 - np.mean((y - m) ** 2, axis=0) / np.var(y, axis=0)).round(3).tolist()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--logs", nargs="+", default=sorted(glob.glob("out/ablation/train/*/bag")))
    ap.add_argument("--params", default=None, help="vehicle YAML (default: the FEST18 file)")
    ap.add_argument("--inducing", type=int, default=50)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--out", type=Path, default=Path("out/experiments/gp_generalisation"))
    args = ap.parse_args()
    if len(args.logs) < 2:
        raise SystemExit("need at least 2 logs (run `festgp ablation` first or pass --logs)")
    params = (load_car(args.params) if args.params else load_car()).params
    datasets = [load_dataset(p, RATE_HZ) for p in args.logs]
    cfg = TrainConfig(n_inducing=args.inducing, steps=args.steps, eval_every=100, seed=0)
    rows = []
    for ref in ("slam", "ground_truth"):
        logs = [from_dataset(d, reference=ref) for d in datasets]
        for name, fs in FEATURE_SETS.items():
            data = TrainingData(ref, RATE_HZ, STEP_S, fs.names)
            for held in range(len(logs)):
                train = [log for i, log in enumerate(logs) if i != held]
                res, report = train_from_logs(train, params, data, cfg)
                gp, x, y = res.predictor, report.pairs.x, report.pairs.y
                test = pairs_from_logs([logs[held]], params, fs, step_s=STEP_S)
                row = {
                    "reference": ref,
                    "features": name,
                    "held_out": str(args.logs[held]),
                    "target_std": np.std(test.y, axis=0).round(3).tolist(),
                    "explained_held_out": _explained(gp, test.x, test.y),
                    "explained_training": _explained(gp, x, y),
                }
                rows.append(row)
                print(
                    f"{ref:>12} {name:>8} held out {Path(args.logs[held]).parent.name:>22}: "
                    f"target std {row['target_std']}, explained (dvy, dr) held out "
                    f"{row['explained_held_out']}, training {row['explained_training']}",
                    flush=True,
                )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"logs": args.logs, "rows": rows}, indent=1))
    print(f"written {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
