"""The learning workflow against the datasheet MPC on plants the vehicle file does not describe.

For each plant and seed: the physics MPC on the vehicle file at its default rules (the
"datasheet" MPC) races ``--race-laps`` laps on the race track; the learning workflow
(festgp.ablation.jobs.learn_and_race: exploration lap by lap on the exploration track, then the
learned car) races the same laps. Both against the plant's own QSS lap where the plant states
its grip.

    .venv/bin/python experiments/learn_plants.py --out out/experiments/learn_plants \
        [--plants fest18_real fest18_low_grip ...] [--seeds 0 1 2] [--workers 2]

Writes results.json (every job's result), table.md and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from festgp.outputs import write_text_atomic
from festgp.sweep import Job, run_jobs

REPO = Path(__file__).resolve().parents[1]
PLANTS = (
    "fest18_real",
    "fest18_low_grip",
    "fest18_real_patch",
    "fest18_real_bias",
    "fest18_late_steering",
    str(REPO / "tests" / "plants" / "single_track.yaml"),
)


def _flying(r: dict) -> float:
    ratios = (r or {}).get("lap_time_ratio_to_qss") or []
    return float(np.min(ratios[1:])) if len(ratios) > 1 else float("nan")


def jobs(a) -> list[Job]:
    out = []
    for plant in a.plants:
        name = Path(plant).stem
        for seed in a.seeds:
            key = f"{name}-s{seed}"
            out.append(
                Job(
                    key=f"learn-{key}",
                    fn="festgp.ablation.jobs:learn_and_race",
                    kwargs=dict(
                        explore_track=a.explore_track,
                        race_track=a.race_track,
                        plant=plant,
                        seed=seed,
                        out=str(a.out / "runs" / f"learn-{key}"),
                        race_laps=a.race_laps,
                        max_laps=a.max_laps,
                    ),
                )
            )
            if a.baseline:
                out.append(
                    Job(
                        key=f"datasheet-{key}",
                        fn="festgp.ablation.jobs:drive",
                        kwargs=dict(
                            track=a.race_track,
                            controller="mpc",
                            caution=a.caution,
                            laps=a.race_laps,
                            plant=plant,
                            seed=seed + 1000,
                            out=str(a.out / "runs" / f"datasheet-{key}"),
                            rules="default",
                        ),
                    )
                )
    return out


def table(res: dict, a) -> str:
    lines = [
        "| plant | seed | datasheet: cones / viol. / flying / QSS | learn: laps / cones / grip "
        "used / friction +- sigma | learned race: cones / viol. / flying / QSS |",
        "|---|---|---|---|---|",
    ]
    for plant in a.plants:
        name = Path(plant).stem
        for seed in a.seeds:
            key = f"{name}-s{seed}"
            d, lr = res.get(f"datasheet-{key}"), res.get(f"learn-{key}")
            if d is None:
                ds = "-"
            elif not d.ok:
                ds = f"failed: {d.error[:60]}"
            else:
                v = d.value
                ds = f"{v['cones_hit']} / {v['track_limit_violations']} / {_flying(v):.3f}"
            if not lr.ok:
                lcol, rcol = f"failed: {lr.error[:60]}", "-"
            else:
                v = lr.value
                last = v["laps"][-1]
                lcol = (
                    f"{v['laps_needed']} / {v['exploration_cones']} / {v['grip']:.3f} / "
                    f"{last['friction_scale']:.3f} +- {last['friction_sigma']:.3f}"
                )
                r = v["race"]
                rcol = f"{r['cones_hit']} / {r['track_limit_violations']} / {_flying(r):.3f}"
            lines.append(f"| {name} | {seed} | {ds} | {lcol} | {rcol} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("out/experiments/learn_plants"))
    ap.add_argument("--plants", nargs="+", default=list(PLANTS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--explore-track", default="trackdrive-11")
    ap.add_argument("--race-track", default="festgp-trackdrive")
    ap.add_argument("--race-laps", type=int, default=3)
    ap.add_argument("--max-laps", type=int, default=8, help="exploration lap budget")
    ap.add_argument("--caution", type=float, default=0.74, help="the datasheet MPC's grip caution")
    ap.add_argument("--no-baseline", dest="baseline", action="store_false")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args()
    # the example plant's factory (tests.plants.single_track) imports from the repository root
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p
    )
    res = run_jobs(jobs(a), workers=a.workers, out_dir=a.out / "results", resume=True)
    md = table(res, a)
    write_text_atomic(
        a.out / "results.json",
        json.dumps(
            {k: (r.value if r.ok else {"error": r.error}) for k, r in res.items()}, indent=1
        ),
    )
    write_text_atomic(a.out / "table.md", md + "\n")
    print(md)


if __name__ == "__main__":
    main()
