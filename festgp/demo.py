"""``make demo``: the main job on the bundled defaults, printed and plotted.

1. Tyre: synthesise TTC-layout rig data from the reference Hoosier R25B coefficients (the TTC
   data are not public), write it as a CSV file, read it back, split and fit the MF 5.2 lateral
   model across loads (thesis 4.3.2), write the fitted ``.tir`` and a plot over the data.
2. Vehicle: the constant-steer test on the FEST18 dynamic bicycle, showing the understeer
   characteristic against linear theory.
3. Closed loop: pure pursuit drives 2 laps of the built-in trackdrive layout on the simulated car
   (steering delay, calibration bias, late noisy SLAM, load transfer), recorded as a rosbag2;
   the lap table is printed next to the quasi-steady-state limit.
4. Learning: the small ablation (``data/ablation/small.yaml``): training laps -> physics fit ->
   GP residual -> caution tuning -> races of physics MPC, GP-mean MPC and GP-MPC on a track and
   plant variants not used for training; the table is printed (out/ablation/).

Each part writes its files beside the output folder and moves them in when it is done
(:func:`festgp.outputs.output_dir`); the runs and the ablation keep their own folders the same way
(:mod:`festgp.session`, :mod:`festgp.ablation.pipeline`), so a failed or interrupted demo leaves
the previous results in place.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from festgp.mpc.status import Event
from festgp.outputs import output_dir, output_file
from festgp.physics.dynamic import understeer_gradient
from festgp.physics.maneuvers import constant_steer, plot_constant_steer
from festgp.physics.params import DEFAULT_CAR_FILE, load_car
from festgp.physics.tir import write_tir
from festgp.physics.tyre import HOOSIER_R25B_8PSI, HOOSIER_R25B_12PSI
from festgp.physics.tyre_fit import fit_mf52, plot_fit, select_tests
from festgp.physics.tyre_rig import (
    generate_rig_data,
    read_rig,
    split_tests,
    write_rig_csv,
)

console = Console()

REFERENCE_12PSI = HOOSIER_R25B_12PSI
REFERENCE_8PSI = HOOSIER_R25B_8PSI


def reference_rig_data(seed: int = 0):
    """Rig data at 12 psi (83 kPa) and 8 psi (55 kPa), five loads, in the TTC layout."""
    return generate_rig_data({83: REFERENCE_12PSI, 55: REFERENCE_8PSI}, seed=seed)


def tyre_fit_report(rig: Path, out: Path, pressure_kpa: float = 83.0, fz0: float = 667.0):
    """Read, split, select, fit, plot and write a .tir; prints the fit table."""
    with output_dir(out, inputs=(rig,), merge=True) as work:
        return _tyre_fit(rig, out, work, pressure_kpa, fz0)


def _tyre_fit(rig: Path, out: Path, work: Path, pressure_kpa: float, fz0: float):
    data = read_rig(rig)
    tests = split_tests(data)
    chosen = select_tests(tests, pressure_kpa=pressure_kpa)
    console.print(
        f"[bold]tyre[/]: {len(tests)} tests in {rig}; fitting the {len(chosen)} at "
        f"{chosen[0].p_kpa} kPa, 0 deg inclination"
    )
    result = fit_mf52(chosen, fz0_n=fz0)
    console.print(result.report())
    plot_fit(chosen, result, work / "tyre_fit.png")
    write_tir(work / "tyre_fit.tir", result.tyre, fitted_from=str(rig))
    console.print(f"  plot: {out / 'tyre_fit.png'}\n  tir:  {out / 'tyre_fit.tir'}")
    return result


def constant_steer_report(
    out: Path, car_file: Path | None, steer_deg: float, v_min: float, v_max: float, n: int
):
    """Constant-steer test, table and plot; returns the result."""
    with output_dir(out, merge=True) as work:
        return _constant_steer(out, work, car_file, steer_deg, v_min, v_max, n)


def _constant_steer(out, work, car_file, steer_deg, v_min, v_max, n):
    params = load_car(car_file or DEFAULT_CAR_FILE).params
    speeds = np.linspace(v_min, v_max, n)
    t0 = time.perf_counter()
    res = constant_steer(params, np.deg2rad(steer_deg), speeds)
    wall = time.perf_counter() - t0
    k = float(understeer_gradient(v_min, params))
    k_at = np.array([float(understeer_gradient(v, params)) for v in res.speed_mps])
    table = Table(
        title=f"{params.name}: constant steer {steer_deg:.1f} deg (dynamic bicycle, RK4 2 ms)"
    )
    for col in (
        "v [m/s]",
        "a_y [g]",
        "R [m]",
        "understeer [deg]",
        "K a_y [deg]",
        "alpha_f [deg]",
        "alpha_r [deg]",
        "v_y [m/s]",
    ):
        table.add_column(col, justify="right")
    for row, k_row in zip(res.rows(), k_at, strict=True):
        ay = row["lateral_accel_mps2"]
        table.add_row(
            f"{row['speed_mps']:.1f}",
            f"{ay / 9.81:.2f}",
            f"{row['radius_m']:.1f}",
            f"{row['understeer_angle_deg']:.3f}",
            f"{np.rad2deg(k_row * ay):.3f}",
            f"{row['slip_front_deg']:.2f}",
            f"{row['slip_rear_deg']:.2f}",
            f"{row['vy_mps']:.3f}",
        )
    console.print(table)
    console.print(
        f"  understeer gradient from the parameters at {v_min:.0f} m/s: "
        f"K = {k * 1e3:.3f} mrad/(m/s^2) ({np.rad2deg(k) * 9.81:.3f} deg/g; K(v) changes with "
        f"downforce).\n  The understeer angle follows K a_y at small a_y and departs from it as the"
        f" tyres saturate.  ({wall:.1f} s incl. compile)"
    )
    plot_constant_steer(res, work / "constant_steer.png", k_at)
    console.print(f"  plot: {out / 'constant_steer.png'}")
    (work / "constant_steer.json").write_text(json.dumps(res.rows(), indent=1))
    return res


def closed_loop_report(
    out: Path,
    track: str = "festgp-trackdrive",
    laps: int = 2,
    controllers: tuple[str, ...] = ("pure-pursuit", "mpc"),
):
    """Each controller on the simulated FEST18 (realistic plant); one lap table side by side."""
    from festgp.session import simulate  # lazy: CLI start-up (tyre-fit needs no simulator)

    results = {}
    for name in controllers:
        console.print(f"  driving {laps} laps with {name} ...")
        results[name] = simulate(
            track, name, laps=laps, plant_file="fest18_real", out=out / name.replace("-", "_")
        )
    first = next(iter(results.values())).summary
    qss = first["qss_lap_time_s"]
    plant = Path(first["plant_file"]).name
    table = Table(title=f"{first['track']} ({plant}), QSS limit {qss:.2f} s")
    table.add_column("lap", justify="right")
    for name in results:
        table.add_column(f"{name} [s]", justify="right")
        table.add_column("/ QSS", justify="right")
    for i in range(laps):
        row = [str(i + 1)]
        for res in results.values():
            lt = res.summary["lap_times_s"]
            row += [f"{lt[i]:.2f}", f"{lt[i] / qss:.2f}"] if i < len(lt) else ["-", "-"]
        table.add_row(*row)
    console.print(table)
    for name, res in results.items():
        s = res.summary
        console.print(
            f"  {name}: cones {s['cones_hit']}, track-limit violations "
            f"{s['track_limit_violations']}, max |e| {s['max_abs_lateral_error_m']:.2f} m, "
            f"max |v_y| {s['max_abs_vy_mps']:.2f} m/s; step "
            f"{s['step_time_ms']['median']:.2f} ms median, {s['step_time_ms']['p99']:.2f} ms p99; "
            f"aborted: {s['aborted']}"
        )
        stats = s.get("controller_stats")
        if stats:
            ev = stats["events"]
            fallbacks = ev.get(Event.FALLBACK_SHIFT, 0) + ev.get(Event.FALLBACK_BRAKE, 0)
            console.print(
                f"    QP iterations median {stats['qp_iterations'].get('median', 0):.0f}, "
                f"p99 {stats['qp_iterations'].get('p99', 0):.0f}; fallbacks {fallbacks} of "
                f"{ev.get('steps', 0)} steps"
            )
        console.print(f"    outputs: {out / name.replace('-', '_')}/ (bag, summary.json, run.png)")
    return results


def run_demo(out: Path, car_file: Path | None = None) -> None:
    """Everything ``make demo`` shows."""
    out = Path(out)
    car = load_car(car_file or DEFAULT_CAR_FILE)
    console.rule(f"[bold]festgp demo: {car.name}")
    rig = out / "rig_generated.csv"
    with output_file(rig) as tmp:
        write_rig_csv(tmp, reference_rig_data(seed=0))
    result = tyre_fit_report(rig, out)
    truth = REFERENCE_12PSI
    for fz in (300.0, 667.0, 1000.0):
        k_fit, k_true = (
            float(result.tyre.cornering_stiffness(fz)),
            float(truth.cornering_stiffness(fz)),
        )
        console.print(
            f"  Fz {fz:5.0f} N: cornering stiffness fitted {k_fit:8.0f} N/rad, "
            f"true {k_true:8.0f} ({100 * (k_fit / k_true - 1):+.2f} %)"
        )
    console.rule("vehicle")
    params = car.params
    console.print(
        f"  m {params.chassis.mass_kg:.0f} kg, I_z {params.chassis.yaw_inertia_kgm2:.0f} kg m^2, "
        f"l_f {params.chassis.lf_m:.3f} m, l_r {params.chassis.lr_m:.3f} m, steering range "
        f"+-{np.rad2deg(params.limits.max_steer_rad):.1f} deg (Ackermann table)"
    )
    fitted = dataclasses.replace(result.tyre, lmuy=params.tyre_front.lmuy)
    console.print(
        f"  road tyre from the fit (LMUY {fitted.lmuy}): peak mu at the static front load "
        f"{float(fitted.friction(0.5 * 0.55 * 255 * 9.81)):.2f}"
    )
    constant_steer_report(out, car_file, 4.0, 4.0, 22.0, 10)
    console.rule("closed loop")
    closed_loop_report(out / "sim")
    console.rule("learning: the small ablation")
    from festgp.ablation import load_ablation_config, run_ablation  # lazy: CLI start-up

    run_ablation(load_ablation_config("small"), out / "ablation", progress=True)
    console.rule("done")
    console.print(f"outputs in {out}/")
