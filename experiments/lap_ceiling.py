"""How fast can any controller lap the plant? Its steady-state grip, the QSS ceiling it sets on
the controllers' path, and where an ablation's laps lose time against their own target.

1. The plant's steady-state lateral limit a_y,max(v) (festgp.sim.limits: a zero of the plant's
   own derivatives, continued in a_y to its fold), against the QSS friction circle the lap-time
   ratios are measured with (mu at the static tyre loads, with downforce), and checked by a slow
   ramp-steer run of the plant in the time domain.
2. Per track, as ratios to the centre-line QSS lap (the ablation's denominator): the MPC's own
   target-speed profile on its path (racing line, g-g ellipse, acceleration bounds, 24 m/s) at
   each grip caution, and the ceiling: that profile at caution 1 with mu scaled by the plant's
   grip fraction f(v).
3. With ``--ablation DIR``: each controller's flying laps on the nominal plant (tuning and race
   runs), beside its target at the same caution: the loss to the target is tracking, transients
   and safety margins, the gap from the target to the ceiling is the caution.

    python experiments/lap_ceiling.py --ablation out/ablation-racing --out out/lap_ceiling
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from festgp.ablation.bounds import SPEEDS_MPS, lap_bounds, mpc_config
from festgp.ablation.pipeline import Setting
from festgp.control.speed import SpeedTarget
from festgp.factory import make_plant
from festgp.mpc.config import speed_limit_mps
from festgp.mpc.reference import controller_path, target_car
from festgp.physics.params import load_car
from festgp.sim.limits import SteadyStateSolver, ceiling_profile, grip_fraction
from festgp.track import load_track

RUN = re.compile(
    r"^(?P<ctrl>.+?)-c(?P<c>[0-9.]+)(?:-m(?P<m>[0-9.]+))?-(?P<track>.+)-(?P<plant>fest18_[a-z_]+)-s\d+$"
)
"""An ablation run's folder name: controller, caution, path margin (absent: the MPC's own), track,
plant, seed (festgp.ablation.pipeline.Setting.key)."""


def ramp_steer_check(plant, speed_mps: float, duration_s: float = 40.0) -> float:
    """Largest quasi-steady lateral acceleration (m/s^2) of a slow open-loop steer ramp (0 to
    0.45 rad over ``duration_s``) with a PI speed hold: over the 20 ms steps within 0.3 m/s of
    the speed whose yaw and side-slip rates are small (|dr/dt| < 0.1 rad/s^2, |dv_y/dt| <
    0.1 m/s^2), which leaves out the limit cycle the car falls into past the limit."""
    plant.reset(speed_mps=speed_mps)
    dt, integ, best = 0.02, 0.0, 0.0
    n = int(duration_s / dt)
    prev = np.asarray(plant.state.body)
    for k in range(n):
        err = speed_mps - float(plant.state.body[3])
        integ += err * dt
        out = plant.advance(4.0 * err + 4.0 * integ, 0.45 * k / n, dt)
        body = np.asarray(out.body)[-1]
        steady = abs(body[5] - prev[5]) < 0.1 * dt and abs(body[4] - prev[4]) < 0.1 * dt
        if steady and abs(body[3] - speed_mps) < 0.3:
            best = max(best, float(np.mean(np.asarray(out.accel)[:, 1])))
        prev = body
        if abs(body[4]) > 4.0:  # spun
            break
    return best


def grip_table(plant, car_qss, speeds, ramp_speeds) -> dict:
    solver = SteadyStateSolver(plant)
    left = [solver.limit(v) for v in speeds]
    right = [solver.limit(v, first_step_mps2=-1.0) for v in speeds]
    frac = grip_fraction(left, car_qss)
    rows = []
    for i, v in enumerate(speeds):
        rows.append(
            {
                "speed_mps": float(v),
                "ay_max_left_mps2": left[i].lat_accel_mps2,
                "ay_max_right_mps2": -right[i].lat_accel_mps2,
                "qss_circle_mps2": car_qss.grip_n(v) / car_qss.mass_kg,
                "fraction": float(frac[i]),
                "vy_at_limit_mps": left[i].vy_mps,
                "rack_at_limit_mm": 1e3 * left[i].rack_m,
            }
        )
    ramps = {f"{v:g}": ramp_steer_check(plant, v) for v in ramp_speeds}
    return {
        "rows": rows,
        "fraction": frac.tolist(),
        "ramp_steer_max_ay_mps2": ramps,
        "points": left,
    }


def achieved(ablation: Path, plant: str) -> dict:
    """{(controller, caution, margin m or None, track): [flying-lap ratios]} of the nominal-plant
    runs."""
    res = defaultdict(list)
    for stage in ("tune", "race"):
        for f in sorted((ablation / stage).glob("*/summary.json")):
            m = RUN.match(f.parent.name)
            if not m or m["plant"] != plant:
                continue
            ratios = json.loads(f.read_text()).get("lap_time_ratio_to_qss") or []
            if len(ratios) > 1:
                margin = float(m["m"]) if m["m"] else None
                key = (m["ctrl"], float(m["c"]), margin, m["track"])
                res[key].append(float(np.mean(ratios[1:])))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plant", default="fest18_real")
    ap.add_argument(
        "--tracks",
        nargs="+",
        default=["festgp-trackdrive", "trackdrive-21", "trackdrive-11", "trackdrive-12"],
    )
    ap.add_argument("--cautions", nargs="+", type=float, default=[0.74, 0.8, 0.86])
    ap.add_argument("--ablation", type=Path, help="a finished ablation folder to compare with")
    ap.add_argument("--out", type=Path, default=Path("out/lap_ceiling"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    plant = make_plant(args.plant)
    config = plant.config
    fitted = args.ablation / "fit" / "vehicle.yaml" if args.ablation else None
    car_file = fitted if fitted and fitted.exists() else config.car_path()
    car_params = load_car(car_file).params
    car_full = target_car(car_params, mpc_config(1.0, "default"))
    grip = grip_table(plant, car_full, SPEEDS_MPS, ramp_speeds=[10.0, 15.0, 20.0])
    print(f"plant {args.plant}: steady-state lateral limit vs the QSS friction circle")
    print("| v m/s | a_y,max left | right | QSS circle | fraction | v_y at limit | rack mm |")
    print("|---|---|---|---|---|---|---|")
    for r in grip["rows"]:
        print(
            f"| {r['speed_mps']:.0f} | {r['ay_max_left_mps2']:.2f} | {r['ay_max_right_mps2']:.2f}"
            f" | {r['qss_circle_mps2']:.2f} | {r['fraction']:.3f} | {r['vy_at_limit_mps']:.2f}"
            f" | {r['rack_at_limit_mm']:.1f} |"
        )
    print("ramp-steer check (time domain, max a_y m/s^2):", grip["ramp_steer_max_ay_mps2"])

    done = achieved(args.ablation, args.plant) if args.ablation else {}
    rows = {Setting(c).label: c for c in args.cautions}
    rows.update({Setting(c, m).label: (c, m) for _, c, m, _ in sorted(done, key=str)})
    bounds = lap_bounds(args.tracks, args.plant, car_file, rows, "default", points=grip["points"])[
        "tracks"
    ]
    for name, b in bounds.items():
        tgt = ", ".join(f"{c}: {b['targets'][c]:.3f}" for c in map("{:g}".format, args.cautions))
        print(
            f"{name}: QSS {b['qss_s']:.2f} s; target at caution {tgt}; "
            f"ceiling on the MPC's own path {next(iter(b['ceiling'].values())):.3f}"
        )
        for (ctrl_name, c, m, track), ratios in sorted(done.items(), key=str):
            if track != name:
                continue
            row = Setting(c, m).label
            t, ceil, mean = b["targets"][row], b["ceiling"][row], float(np.mean(ratios))
            b.setdefault("achieved", {})[f"{ctrl_name}@{row}"] = mean
            print(
                f"    {ctrl_name:>12} @ {row}: {mean:.3f} ({len(ratios)} laps), "
                f"{100 * (mean / t - 1):+.1f} % vs its target, "
                f"{100 * (mean / ceil - 1):+.1f} % vs the ceiling {ceil:.3f}"
            )
    _plot(grip, bounds, args, car_params)
    (args.out / "lap_ceiling.json").write_text(
        json.dumps({"plant": args.plant, "grip": grip, "tracks": bounds}, indent=2, default=str)
    )
    print(f"wrote {args.out / 'lap_ceiling.json'} and {args.out / 'lap_ceiling.png'}")


def _plot(grip, bounds, args, car_params):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    rows = grip["rows"]
    v = [r["speed_mps"] for r in rows]
    ax[0].plot(v, [r["qss_circle_mps2"] for r in rows], "k--", label="QSS friction circle")
    ax[0].plot(v, [r["ay_max_left_mps2"] for r in rows], "C0o-", label="plant steady state")
    ramp = grip["ramp_steer_max_ay_mps2"]
    ax[0].plot([float(k) for k in ramp], list(ramp.values()), "C3x", ms=9, label="ramp steer")
    ax[0].set(xlabel="speed (m/s)", ylabel="max lateral acceleration (m/s²)")
    ax[0].set_title(f"{args.plant}: steady-state grip")
    ax[0].legend()
    name = next(iter(bounds))
    full = mpc_config(1.0, "default")
    path, _ = controller_path(load_track(name), full)
    car = target_car(car_params, full)
    v_max = speed_limit_mps(full, car_params.limits.top_speed_mps)
    v_ceiling, _ = ceiling_profile(path, car, SPEEDS_MPS, grip["fraction"], v_max_mps=v_max)
    ax[1].plot(
        path.s,
        v_ceiling,
        "k-",
        label=f"ceiling ({next(iter(bounds[name]['ceiling'].values())):.3f} × QSS)",
    )
    for c in args.cautions:
        cfg = mpc_config(c, "default")
        prof = SpeedTarget.build(path, target_car(car_params, cfg), v_max_mps=v_max, caution=1.0)
        ax[1].plot(path.s, prof.v_ref, lw=1, label=f"MPC target at caution {c:g}")
    ax[1].set(xlabel="arc length on the racing line (m)", ylabel="speed (m/s)", title=name)
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "lap_ceiling.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
