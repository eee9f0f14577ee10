"""Fit time of the system identification on synthetic laps (``make bench``; or by hand).

    .venv/bin/python bench/sysid_bench.py [--laps 10] [--rate 50]

The laps come from :func:`festgp.sysid.synthetic.excitation_logs` with the known perturbation
:func:`festgp.sysid.synthetic.perturbed`, so the recovered parameters are scored too.
"""

from __future__ import annotations

import argparse
import json
import math
import time

from festgp.physics.params import load_car
from festgp.sysid.data import make_windows
from festgp.sysid.fit import FitOptions, fit
from festgp.sysid.params import get_value
from festgp.sysid.synthetic import TRUE_STEERING, excitation_logs, perturbed


def bench_sysid(
    laps: int = 10,
    lap_s: float = 25.0,
    rate_hz: float = 50.0,
    horizon_s: float = 0.5,
    stride_s: float = 0.1,
    options=None,
    repeat: int = 2,
) -> dict:
    """Time :func:`~festgp.sysid.fit.fit` on ``laps`` synthetic laps of ``lap_s``.

    Returns the data size, the time to cut windows, the fit time of each repeat (the first
    includes jit compilation) and the relative errors of the recovered parameters.
    """
    car = load_car()
    truth = perturbed(car.params)
    logs = excitation_logs(truth, n_logs=1, laps_per_log=laps, lap_s=lap_s, rate_hz=rate_hz)
    t0 = time.perf_counter()
    windows = make_windows(logs, horizon_s, stride_s)
    t_windows = time.perf_counter() - t0
    fit_s, result = [], None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        result = fit(windows, car, options=options or FitOptions())
        fit_s.append(time.perf_counter() - t0)
    errors = {
        r.name: r.fitted / float(get_value(truth, r.name)) - 1.0
        for r in result.rows
        if r.name != "steering_offset"
    }
    errors["steering_offset_deg"] = math.degrees(
        float(result.params.steering.offset_rad) - TRUE_STEERING["offset_rad"]
    )
    return {
        "laps": laps,
        "rows": int(sum(len(lg.t) for lg in logs)),
        "rate_hz": rate_hz,
        "windows": len(windows),
        "make_windows_s": t_windows,
        "fit_s": fit_s,
        "steps": len(result.history["step"]),
        "stop_reason": result.stop_reason,
        "errors": errors,
        "table": result.table(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--lap-s", type=float, default=25.0)
    ap.add_argument("--rate", type=float, default=50.0, help="grid rate (Hz)")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    out = bench_sysid(a.laps, a.lap_s, a.rate, repeat=a.repeat)
    print(out.pop("table"))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
