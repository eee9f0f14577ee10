"""festgp benchmarks: ``make bench``. Writes bench/results/bench.json and prints a table.

Every speed figure in the README and the issue notes comes from here. Timings are wall clock on
this machine, after jit warm-up, median and p99 over repeated calls (one Python call each).
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np
from closed_loop import bench_closed_loop  # bench/closed_loop.py, beside this script
from closed_loop import table as closed_loop_table
from sysid_bench import bench_sysid  # bench/sysid_bench.py, beside this script

import festgp
from festgp.physics.dynamic import dynamic_bicycle
from festgp.physics.integrators import discretize
from festgp.physics.params import load_car


def _time_calls(fn, n: int) -> dict:
    """Median/p99/max of n calls of fn() (already warmed up), in microseconds."""
    gc.disable()
    try:
        times = np.empty(n)
        for i in range(n):
            t0 = time.perf_counter()
            fn()
            times[i] = time.perf_counter() - t0
    finally:
        gc.enable()
    us = times * 1e6
    return {
        "n": n,
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


def bench_model(params, substeps: int) -> dict:
    step = jax.jit(discretize(dynamic_bicycle, "rk4", 0.05, substeps))
    x = np.array([0.0, 0.0, 0.0, 12.0, 0.3, 0.4, 0.05])
    u = np.array([1.0, 0.1])
    step(x, u, params).block_until_ready()
    single = _time_calls(lambda: step(x, u, params).block_until_ready(), 2000)

    batch = jax.jit(jax.vmap(step, in_axes=(0, 0, None)))
    rng = np.random.default_rng(0)
    xs = np.tile(x, (1000, 1)) + rng.normal(0.0, 0.1, (1000, 7))
    us = np.tile(u, (1000, 1))
    batch(xs, us, params).block_until_ready()
    vm = _time_calls(lambda: batch(xs, us, params).block_until_ready(), 300)
    vm["states_per_s"] = 1000.0 / (vm["median_us"] * 1e-6)

    jac = jax.jit(jax.jacfwd(step, argnums=(0, 1)))
    jax.block_until_ready(jac(x, u, params))
    jt = _time_calls(lambda: jax.block_until_ready(jac(x, u, params)), 2000)

    jac_b = jax.jit(jax.vmap(jax.jacfwd(step, argnums=(0, 1)), in_axes=(0, 0, None)))
    xs40, us40 = xs[:40], us[:40]
    jax.block_until_ready(jac_b(xs40, us40, params))
    jb = _time_calls(lambda: jax.block_until_ready(jac_b(xs40, us40, params)), 500)
    return {
        "substeps": substeps,
        "step_single": single,
        "step_vmap_1000": vm,
        "jacobian_single": jt,
        "jacobian_vmap_40": jb,
    }


def bench_tyre_fit() -> dict:
    from festgp.demo import reference_rig_data
    from festgp.physics.tyre_fit import fit_mf52, select_tests
    from festgp.physics.tyre_rig import split_tests

    data = reference_rig_data(seed=0)
    tests = select_tests(split_tests(data), pressure_kpa=83.0)
    fit_mf52(tests)  # warm-up: jit compile of the residual and its Jacobian
    t0 = time.perf_counter()
    result = fit_mf52(tests)
    wall = time.perf_counter() - t0
    return {
        "tests": len(tests),
        "points": int(sum(len(t.alpha_rad) for t in tests)),
        "fit_wall_s": wall,
        "rms_residual_n": float(result.rms_n),
    }


FSG_TRACK = Path(__file__).resolve().parents[2] / "shared/data/tracks/fssim/FSG.yaml"


def bench_mpc(laps: int = 2) -> dict:
    """RTI MPC on the FSG layout (realistic plant): per-step times over whole laps, IPOPT on the
    same recorded problems, lap time vs QSS, and the baselines on the same plant."""
    from festgp.control.baselines import BASELINES
    from festgp.control.speed import qss_reference
    from festgp.factory import make_controller, make_plant
    from festgp.stats import percentiles
    from festgp.study import (
        drive,
        record_qps,
        record_solver_calls,
        replay_qps,
        replay_with_ipopt,
    )
    from festgp.track import load_track

    if not FSG_TRACK.exists():
        return {"skipped": f"{FSG_TRACK} not found (../shared absent)"}
    track = load_track(FSG_TRACK)
    plant = make_plant(track=track)
    params = plant.car.params
    qss = qss_reference(track, params)
    mpc = make_controller("mpc", params)
    calls = record_solver_calls(mpc)
    qps = record_qps(mpc)
    s, _ = drive(track, mpc, plant, laps, qss)
    rti_ms = [c["ms"] for c in calls]
    rti_total_ms = [c["total_ms"] for c in calls]
    ipopt = replay_with_ipopt(mpc, calls)
    qp_solvers = {
        mpc.config.solver.qp_solver: {
            "solve_ms": percentiles([q["ms"] for q in qps], count=True),
            "iterations": percentiles([q["iterations"] for q in qps]),
            "in_the_loop": True,
        }
    }
    for other in ("piqp", "osqp"):
        if other not in qp_solvers:
            qp_solvers[other] = replay_qps(mpc, qps, other)
    # The QSS lap of the path the MPC follows (a racing line if configured) next to the
    # centre line's, which is the reference every ratio here is taken to.
    path_qss = qss if mpc.track is track else qss_reference(mpc.track, params)
    out = {
        "track": str(FSG_TRACK.name),
        "qss_lap_time_s": qss,
        "path": mpc.track.name,
        "path_qss_lap_time_s": path_qss,
        "mpc": {
            "lap_times_s": s["lap_times_s"],
            "lap_time_ratio_to_qss": s.get("lap_time_ratio_to_qss"),
            "cones_hit": s["cones_hit"],
            "track_limit_violations": s["track_limit_violations"],
            "max_abs_lateral_error_m": s["max_abs_lateral_error_m"],
            "controller_step_ms": s["step_time_ms"],
            "prepare_ms": s["prepare_time_ms"],
            "cycle_ms": s["cycle_time_ms"],
            "feedback": mpc.config.solver.feedback,
            "rti_solve_ms": percentiles(rti_ms),
            "rti_solve_plus_prepare_ms": percentiles(rti_total_ms),
            "stats": s["controller_stats"],
            "aborted": s["aborted"],
        },
        "ipopt_same_problems": ipopt,
        "qp_solvers": qp_solvers,
    }
    # IPOPT against the whole RTI optimisation of a step (preparation + feedback solve)
    rti = out["mpc"]["rti_solve_plus_prepare_ms"]
    out["ipopt_over_rti_p99"] = ipopt["solve_ms"]["p99"] / rti["p99"]
    rti_med = rti["median"]
    out["ipopt_over_rti_median"] = ipopt["solve_ms"]["median"] / rti_med
    # the other feedback (advanced step <-> QP solve at the step) on the same plant and laps
    other = "qp" if mpc.config.solver.feedback != "qp" else "advanced-step"
    o, _ = drive(
        track,
        make_controller("mpc", params, solver={"feedback": other}),
        make_plant(track=track),
        laps,
        qss,
    )
    out["mpc_other_feedback"] = {
        "feedback": other,
        "lap_times_s": o["lap_times_s"],
        "cones_hit": o["cones_hit"],
        "track_limit_violations": o["track_limit_violations"],
        "max_abs_lateral_error_m": o["max_abs_lateral_error_m"],
        "controller_step_ms": o["step_time_ms"],
        "prepare_ms": o["prepare_time_ms"],
        "cycle_ms": o["cycle_time_ms"],
        "aborted": o["aborted"],
    }
    for name in BASELINES:
        b, _ = drive(track, make_controller(name, params), make_plant(track=track), laps, qss)
        out[name] = {
            "lap_times_s": b["lap_times_s"],
            "cones_hit": b["cones_hit"],
            "track_limit_violations": b["track_limit_violations"],
            "aborted": b["aborted"],
        }
    return out


def bench_gp_mpc(laps: int = 2) -> dict:
    """GP-MPC (physics + GP mean, variance tightening, 50 inducing points per output) on FSG: per
    step times. Its GP is trained here on a recorded run of the physics MPC on festgp-trackdrive
    (fest18_real plant) against the nominal car, once per training setting of
    festgp.gp.data.TRAINING_PRESETS (the default's and data/ablation/racing.yaml's)."""
    import tempfile

    from festgp.control.speed import qss_reference
    from festgp.factory import make_controller, make_plant
    from festgp.gp import TrainConfig
    from festgp.gp.data import TRAINING_PRESETS, train_from_logs
    from festgp.session import simulate
    from festgp.study import drive
    from festgp.track import load_track

    if not FSG_TRACK.exists():
        return {"skipped": f"{FSG_TRACK} not found (../shared absent)"}
    track = load_track(FSG_TRACK)
    params = make_plant(track=track).car.params
    qss = qss_reference(track, params)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "rec"
        simulate("festgp-trackdrive", "mpc", laps=2, out=rec, record=True, show_progress=False)
        for name, preset in TRAINING_PRESETS.items():
            config = TrainConfig(n_inducing=50, steps=300)
            res, report = train_from_logs([rec / "bag"], params, preset, config)
            mpc = make_controller("gp-mpc", params, gp=res.predictor)
            s, _ = drive(track, mpc, make_plant(track=track), laps, qss)
            out[name] = {
                "pairs": len(report.pairs),
                "train_s": report.train_s,
                "lap_times_s": s["lap_times_s"],
                "cones_hit": s["cones_hit"],
                "track_limit_violations": s["track_limit_violations"],
                "controller_step_ms": s["step_time_ms"],
                "prepare_ms": s["prepare_time_ms"],
                "cycle_ms": s["cycle_time_ms"],
                "aborted": s["aborted"],
            }
    return out


def _table(results: dict) -> str:
    lines = [f"{'benchmark':<60} {'median':>12} {'p99':>12}"]
    for m in results["model"]:
        tag = f"RK4 dt=50ms, {m['substeps']} substep(s)"
        for key, label in (
            ("step_single", "one step"),
            ("step_vmap_1000", "vmapped step, 1000 states"),
            ("jacobian_single", "Jacobian d(step)/d(x,u)"),
            ("jacobian_vmap_40", "Jacobians, 40 stages (vmap)"),
        ):
            r = m[key]
            lines.append(
                f"{label + ' [' + tag + ']':<60} {r['median_us']:>9.1f} us {r['p99_us']:>9.1f} us"
            )
        lines.append(
            f"{'  -> throughput, vmapped':<60} {m['step_vmap_1000']['states_per_s']:>9.3g} states/s"
        )
    if "tyre_fit" in results:
        t = results["tyre_fit"]
        lines.append(
            f"{'tyre MF5.2 fit (' + str(t['points']) + ' points)':<60} {t['fit_wall_s']:>10.3f} s"
        )
    if "sysid" in results:
        f = results["sysid"]
        label = f"system identification, {f['laps']} synthetic laps ({f['windows']} windows)"
        fits = " / ".join(f"{s:.1f}" for s in f["fit_s"])
        lines.append(f"{label:<60} {fits:>10} s (cold / warm)")
    if "closed_loop" in results:
        lines.append(closed_loop_table(results["closed_loop"]))
    m = results.get("mpc", {})
    if "mpc" in m:
        r, ip = m["mpc"], m["ipopt_same_problems"]["solve_ms"]
        for label, v in (
            ("MPC controller step, FSG (RTI N=40): estimate -> command", r["controller_step_ms"]),
            (f"  RTI solve (feedback phase, {r['feedback']})", r["rti_solve_ms"]),
            ("  RTI preparation after the command", r["prepare_ms"]),
            ("  controller step + preparation (compute per period)", r["cycle_ms"]),
            ("  RTI preparation + solve (the whole optimisation)", r["rti_solve_plus_prepare_ms"]),
            ("  IPOPT, same problems", ip),
        ):
            lines.append(f"{label:<60} {v['median']:>9.2f} ms {v['p99']:>9.2f} ms")
        lines.append(
            f"{'  IPOPT / (RTI preparation + solve) at p99':<60} {m['ipopt_over_rti_p99']:>9.1f} x"
        )
        for name, q in m.get("qp_solvers", {}).items():
            label = f"  QP {name}, the same QPs ({q['iterations']['p99']:.0f} iterations at p99)"
            v = q["solve_ms"]
            lines.append(f"{label:<60} {v['median']:>9.2f} ms {v['p99']:>9.2f} ms")
        laps = ", ".join(f"{t:.2f}" for t in r["lap_times_s"])
        label = f"  MPC laps (s), QSS {m['qss_lap_time_s']:.2f} s"
        if m.get("path_qss_lap_time_s") not in (None, m["qss_lap_time_s"]):
            label += f" (its path's {m['path_qss_lap_time_s']:.2f} s)"
        lines.append(f"{label:<60} {laps}")
        if "mpc_other_feedback" in m:
            o = m["mpc_other_feedback"]
            for label, v in (
                (f"MPC with feedback {o['feedback']}: controller step", o["controller_step_ms"]),
                ("  controller step + preparation (compute per period)", o["cycle_ms"]),
            ):
                lines.append(f"{label:<60} {v['median']:>9.2f} ms {v['p99']:>9.2f} ms")
            laps = ", ".join(f"{t:.2f}" for t in o["lap_times_s"])
            label = (
                f"  laps (s), cones {o['cones_hit']}, max |e| {o['max_abs_lateral_error_m']:.2f} m"
            )
            lines.append(f"{label:<60} {laps}")
        for name in ("pure-pursuit", "stanley"):
            b = m.get(name, {})
            laps = ", ".join(f"{t:.2f}" for t in b.get("lap_times_s", [])) or str(b.get("aborted"))
            lines.append(f"{'  ' + name + ' laps (s)':<60} {laps}")
    elif m:
        lines.append(f"MPC benchmark skipped: {m.get('skipped')}")
    g = results.get("gp_mpc", {})
    if "skipped" in g:
        lines.append(f"GP-MPC benchmark skipped: {g['skipped']}")
    for name, r in (g if "skipped" not in g else {}).items():
        for label, v in (
            (f"GP-MPC controller step, FSG ({name})", r["controller_step_ms"]),
            ("  controller step + preparation (compute per period)", r["cycle_ms"]),
        ):
            lines.append(f"{label:<60} {v['median']:>9.2f} ms {v['p99']:>9.2f} ms")
        laps = ", ".join(f"{t:.2f}" for t in r["lap_times_s"]) or str(r["aborted"])
        label = f"  laps (s), cones {r['cones_hit']}, GP trained {r['train_s']:.1f} s"
        lines.append(f"{label:<60} {laps}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args()
    params = load_car().params
    results = {
        "festgp_version": festgp.__version__,
        "jax_version": jax.__version__,
        "machine": platform.platform(),
        "cpu_count": __import__("os").cpu_count(),
        "model": [bench_model(params, s) for s in (1, 4)],
        "tyre_fit": bench_tyre_fit(),
        "sysid": {k: v for k, v in bench_sysid().items() if k != "table"},
        "closed_loop": bench_closed_loop(),
        "mpc": bench_mpc(),
        "gp_mpc": bench_gp_mpc(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(results, indent=2))
    print(_table(results))
    print(f"\nwritten {args.out / 'bench.json'}")


if __name__ == "__main__":
    main()
