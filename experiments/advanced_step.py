"""Issue 4 study: is the advanced step the QP's solution, and what does it cost per change?

Drives the RTI MPC (advanced-step feedback, fest18_real plant) on the FSG layout and, at every
step with a preparation, also solves the step's QP for the same x0 with PIQP. Prints, over the
laps: how many steps the homotopy settled (and in how many active-set changes), the difference
of its first command to the QP's, and its time by the number of changes.

    .venv/bin/python experiments/advanced_step.py [--laps 2] [--out out/experiments/advanced_step]

Needs ``../shared`` (the FSG layout). Writes results.json. The homotopy is timed on its own;
the reference QP solves run inside the controller's step, so this study reports no step times
(``make bench`` does).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np

from festgp.control.speed import qss_reference
from festgp.factory import make_controller, make_plant
from festgp.mpc.problem import IA, IDD
from festgp.mpc.rti import RTISolver
from festgp.stats import percentiles
from festgp.study import drive
from festgp.track import load_track

FSG = Path(__file__).resolve().parents[2] / "shared/data/tracks/fssim/FSG.yaml"
BINS = (0, 1, 2, 5, 10, 20, 30)


def _record(solver: RTISolver, log: list):
    """Wrap ``solver._advanced_step``: time it, then solve the QP for the same x0."""
    inner = solver._advanced_step

    def wrapped(prepared, d_x0):
        t0 = time.perf_counter()
        out = inner(prepared, d_x0)
        ms = (time.perf_counter() - t0) * 1e3
        x, _, changes, exact = out
        px, q, ax, lo, hi = prepared.arrays
        lo, hi = lo.copy(), hi.copy()
        a, b = solver.structure.rows["x0"]
        lo[a:b] = hi[a:b] = d_x0
        res = solver.qp.solve(px, q, ax, lo, hi, 1.0, None)
        err = math.nan
        if x is not None and res.status == "solved":
            dw, dw_qp = solver.structure.split(x)[1][0], solver.structure.split(res.x)[1][0]
            err = float(np.max(np.abs((dw - dw_qp)[[IA, IDD]])))
        log.append({"ms": ms, "changes": changes, "exact": exact, "first_command_diff": err})
        return out

    solver._advanced_step = wrapped


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--out", default="out/experiments/advanced_step")
    args = ap.parse_args()
    if not FSG.exists():
        raise SystemExit(f"{FSG} not found (../shared absent)")
    track = load_track(FSG)
    plant = make_plant(track=track)
    params = plant.car.params
    mpc = make_controller("mpc", params, solver={"feedback": "advanced-step"})
    log: list = []
    _record(mpc.solver, log)
    summary, _ = drive(track, mpc, plant, args.laps, qss_reference(track, params))
    exact = [r for r in log if r["exact"]]
    diffs = [r["first_command_diff"] for r in exact if math.isfinite(r["first_command_diff"])]
    by_changes = {}
    for lo, hi in zip(BINS, (*BINS[1:], 10**9), strict=True):
        ms = [r["ms"] for r in log if lo <= r["changes"] < hi]
        if ms:
            by_changes[f"{lo}-{hi - 1}" if hi < 10**9 else f">={lo}"] = percentiles(ms, count=True)
    result = {
        "laps": args.laps,
        "steps_with_preparation": len(log),
        "settled": len(exact),
        "changes": dict(sorted(Counter(r["changes"] for r in exact).items())),
        "first_command_diff_to_qp": percentiles(diffs, count=True),
        "ms_by_changes": by_changes,
        "events": summary["controller_stats"]["events"],
        "lap_times_s": summary["lap_times_s"],
        "cones_hit": summary["cones_hit"],
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2))
    print(f"steps with a preparation: {len(log)}, settled by the homotopy: {len(exact)}")
    d = result["first_command_diff_to_qp"]
    print(
        f"first command vs the QP (max over a, ddelta): median {d['median']:.2e}, "
        f"p99 {d['p99']:.2e}, max {d['max']:.2e}"
    )
    print("active-set changes (settled steps):", result["changes"])
    for k, v in by_changes.items():
        n, med, top = v["n"], v["median"], v["max"]
        print(f"  {k:>6} changes: n {n:4d}, median {med:.3f} ms, max {top:.3f} ms")
    print(f"events: {dict(result['events'])}")
    print(f"written {out / 'results.json'}")


if __name__ == "__main__":
    main()
