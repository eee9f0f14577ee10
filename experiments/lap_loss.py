"""Where a controller's flying lap loses time against its own target-speed profile.

Drives (and records) one run per grip caution with the ablation's rules (racing line, g-g
ellipse, the fitted car of a finished ablation, its GP for a GP controller), then takes the
simulator's true state of the flying lap (lap 2), projects it on the MPC's path and splits the
time lost against the target, dt - ds_path / v_target(s), by the phase of the target (speeding
up, braking, constant) and, while speeding up, by the lateral acceleration; beside each, the
mean longitudinal acceleration the plant gave against the one commanded.

    python experiments/lap_loss.py --ablation out/ablation-racing --track trackdrive-11 \
        --cautions 0.74 0.86 --out out/lap_loss
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from festgp.ablation.jobs import controller_options, drive
from festgp.ablation.pipeline import Setting
from festgp.factory import make_controller
from festgp.logs import load_dataset
from festgp.physics.params import load_car
from festgp.track import load_track

AY_BANDS = ((0.0, 4.0), (4.0, 8.0), (8.0, 12.0), (12.0, np.inf))
"""|a_y| bands (m/s^2) of the speeding-up phase."""


def lap_loss(
    run_dir: Path, track_name: str, car_params, caution: float, margin_m=None, rate_hz=50.0
) -> dict:
    """The decomposition of one recorded run's lap 2 (see the module docstring); ``margin_m``:
    the run's path margin (None: the MPC's own)."""
    summary = json.loads((run_dir / "summary.json").read_text())
    laps = summary.get("lap_times_s") or []
    if len(laps) < 2:
        raise ValueError(
            f"{run_dir}: no flying lap (laps {laps}, aborted {summary.get('aborted')})"
        )
    options = controller_options("mpc", caution, None, "default", margin_m)
    ctrl = make_controller("mpc", car_params, **options)
    ctrl.reset(load_track(track_name))
    path, v_ref = ctrl.track, ctrl.speed.v_ref
    ds = load_dataset(run_dir / "bag", rate_hz)
    t = ds.t
    lap = (t > laps[0] + 0.5) & (t < laps[0] + laps[1] - 0.5)
    xy = np.stack([ds.gt("X"), ds.gt("Y")], axis=1)[lap]
    s, _, _ = path.project(xy)
    s_un = np.unwrap(s, period=path.length)
    v_t = np.interp(s, path.s, v_ref, period=path.length)[:-1]
    dt = np.diff(t[lap])
    lost = dt - np.diff(s_un) / np.maximum(v_t, 1.0)
    slope = np.interp(s[:-1], path.s, np.gradient(v_ref, path.s), period=path.length)
    phase = np.where(slope > 0.05, "speeding up", np.where(slope < -0.05, "braking", "constant"))
    ax = ds.gt("ax")[lap][:-1]
    ay = np.abs(ds.gt("ay")[lap][:-1])
    a_cmd = ds.cmd[lap, 0][:-1]
    v = np.hypot(ds.gt("vx"), ds.gt("vy"))[lap][:-1]

    def block(sel):
        return {
            "time_s": float(dt[sel].sum()),
            "lost_s": float(lost[sel].sum()),
            "a_x_mps2": float(ax[sel].mean()) if sel.any() else None,
            "a_cmd_mps2": float(a_cmd[sel].mean()) if sel.any() else None,
            "target_dvdt_mps2": float((slope * v_t)[sel].mean()) if sel.any() else None,
            "speed_deficit_mps": float((v_t - v)[sel].mean()) if sel.any() else None,
        }

    out = {
        "lap_s": laps[1],
        "lost_s": float(lost.sum()),
        "cones": summary.get("cones_hit"),
        "phases": {p: block(phase == p) for p in ("speeding up", "braking", "constant")},
        "speeding_up_by_ay": {
            f"{lo:g}-{hi:g}": block((phase == "speeding up") & (ay >= lo) & (ay < hi))
            for lo, hi in AY_BANDS
        },
        "_trace": (s_un[:-1] - s_un[0], v_t, v, np.cumsum(lost)),
    }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ablation", type=Path, required=True, help="a finished ablation folder")
    ap.add_argument("--track", default="trackdrive-11")
    ap.add_argument("--controller", default="mpc")
    ap.add_argument("--cautions", nargs="+", type=float, default=[0.74, 0.86])
    ap.add_argument("--plant", default="fest18_real")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--margin", type=float, help="path margin m (race.margins_m)")
    ap.add_argument("--out", type=Path, default=Path("out/lap_loss"))
    args = ap.parse_args(argv)
    car_file = args.ablation / "fit" / "vehicle.yaml"
    gp_file = args.ablation / "gp" / "gp.npz"
    if not car_file.exists() or (args.controller != "mpc" and not gp_file.exists()):
        raise SystemExit(f"{args.ablation}: needs fit/vehicle.yaml (and gp/gp.npz for a GP)")
    car_params = load_car(car_file).params
    results = {}
    for c in args.cautions:
        setting = Setting(c, args.margin).key
        run = args.out / f"{args.controller}-{setting}-{args.track}-{args.plant}-s{args.seed}"
        if not (run / "summary.json").exists():
            print(f"driving {run.name} ...", flush=True)
            drive(
                track=args.track,
                controller=args.controller,
                caution=c,
                laps=2,
                plant=args.plant,
                seed=args.seed,
                car=str(car_file),
                gp=None if args.controller == "mpc" else str(gp_file),
                out=str(run),
                record=True,
                rules="default",
                margin_m=args.margin,
            )
        r = lap_loss(run, args.track, car_params, c, args.margin)
        results[f"{c:g}"] = r
        print(
            f"caution {c:g}: lap {r['lap_s']:.2f} s, lost {r['lost_s']:.2f} s against the target "
            f"({100 * r['lost_s'] / (r['lap_s'] - r['lost_s']):.1f} %), {r['cones']} cones"
        )
        print("| phase | time s | lost s | a_x m/s² | commanded | target dv/dt | v deficit |")
        print("|---|---|---|---|---|---|---|")
        rows = list(r["phases"].items())
        rows += [(f"speeding up, |a_y| {k}", b) for k, b in r["speeding_up_by_ay"].items()]
        for name, b in rows:
            if b["a_x_mps2"] is None:
                continue
            print(
                f"| {name} | {b['time_s']:.2f} | {b['lost_s']:.2f} | {b['a_x_mps2']:.2f} | "
                f"{b['a_cmd_mps2']:.2f} | {b['target_dvdt_mps2']:.2f} | "
                f"{b['speed_deficit_mps']:.2f} |"
            )
    _plot(results, args)
    for r in results.values():
        r.pop("_trace")
    (args.out / "lap_loss.json").write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out / 'lap_loss.json'} and {args.out / 'lap_loss.png'}")


def _plot(results, args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for i, (c, r) in enumerate(results.items()):
        s, v_t, v, cum = r["_trace"]
        ax[0].plot(s, v_t, f"C{i}--", lw=1, label=f"target, caution {c}")
        ax[0].plot(s, v, f"C{i}-", lw=1.2, label=f"driven, caution {c}")
        ax[1].plot(s, cum, f"C{i}-", label=f"caution {c}")
    ax[0].set(
        ylabel="speed (m/s)", title=f"{args.controller} on {args.track} ({args.plant}), lap 2"
    )
    ax[0].legend(fontsize=8, ncol=2)
    ax[1].set(xlabel="arc length on the path (m)", ylabel="time lost vs target (s)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "lap_loss.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
