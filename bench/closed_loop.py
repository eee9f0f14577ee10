"""Closed-loop simulation speed: real-time factor per controller with the bag on and off, and
where one control period's wall time goes.

    .venv/bin/python bench/closed_loop.py [--track FILE] [--laps 1] [--controllers ...]
        [--profile] [--out bench/results]

Each controller drives ``--laps`` laps (after a short warm-up run that compiles everything) on
the fest18_real plant, one process, one core (the BLAS / XLA thread settings of the sweep
workers, :data:`festgp.sweep.WORKER_ENV`, are applied before JAX loads). ``--profile`` also
times the parts of a period (plant, sensors, metrics, controller step and preparation and inside
them the QP assembly, the QP solve and the advanced step's factorisation) by wrapping them with
timers: the profile's total runs a little slower than the plain run. The GP-MPC's GP is trained
here on a recorded physics-MPC run (50 inducing points, festgp-trackdrive). ``make bench``
calls :func:`bench_closed_loop`.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__":  # before numpy / JAX load: one thread each, as in a sweep worker
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from festgp.sweep import WORKER_ENV

    for _k, _v in WORKER_ENV.items():
        os.environ.setdefault(_k, _v)


FSG_TRACK = Path(__file__).resolve().parents[2] / "shared/data/tracks/fssim/FSG.yaml"
CONTROLLERS = ("pure-pursuit", "mpc", "gp-mpc")


def _gp_predictor(params, tmp: Path):
    """A GP for the GP-MPC: trained on 2 laps of the physics MPC on festgp-trackdrive."""
    from festgp.gp import TrainConfig
    from festgp.gp.data import TRAINING_PRESETS, train_from_logs
    from festgp.session import simulate

    rec = tmp / "gp_rec"
    simulate("festgp-trackdrive", "mpc", laps=2, out=rec, record=True, show_progress=False)
    preset = TRAINING_PRESETS["slam-10Hz"]  # the library's default
    res, _ = train_from_logs([rec / "bag"], params, preset, TrainConfig(n_inducing=50, steps=300))
    return res.predictor


class _Timers:
    """Wraps methods with wall-clock accumulators (and restores them)."""

    def __init__(self):
        self.total = collections.defaultdict(float)
        self.calls = collections.Counter()
        self._undo = []

    def wrap(self, owner, name: str, label: str, block: bool = False) -> None:
        fn = getattr(owner, name, None)
        if fn is None:
            return

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            if block:  # a JAX call: wait for its arrays
                import jax

                jax.block_until_ready(out)
            self.total[label] += time.perf_counter() - t0
            self.calls[label] += 1
            return out

        setattr(owner, name, timed)
        self._undo.append((owner, name, fn))

    def restore(self) -> None:
        for owner, name, fn in reversed(self._undo):
            setattr(owner, name, fn)
        self._undo.clear()


def _instrument(timers: _Timers, controller, plant) -> None:
    from festgp.logs import BagRecorder
    from festgp.sim.metrics import RunMetrics
    from festgp.sim.sensors import Estimator, SensorSuite

    timers.wrap(type(plant), "advance", "plant (1 kHz steps, blocked)", block=True)
    timers.wrap(SensorSuite, "sample", "sensors")
    timers.wrap(Estimator, "update", "estimator update")
    timers.wrap(Estimator, "estimate", "estimator estimate")
    timers.wrap(RunMetrics, "update", "metrics")
    for name in ("ground_truth", "command", "diagnostics", "slam_odom", "imu", "wheel_speeds",
                 "steering"):  # fmt: skip
        timers.wrap(BagRecorder, name, f"bag: {name}")
        timers.wrap(BagRecorder, f"{name}_batch", f"bag: {name} (batch)")
    timers.wrap(type(controller), "step", "controller step")
    timers.wrap(type(controller), "prepare", "controller prepare")
    solver = getattr(controller, "solver", None)
    if solver is not None and hasattr(solver, "assemble"):
        timers.wrap(solver, "assemble", "  QP assembly (JAX, blocked)", block=True)
        timers.wrap(type(solver.qp), "solve", "  QP solve")
        timers.wrap(type(solver.qp), "sensitivity", "  advanced step: KKT factorisation")
        predictor = getattr(controller, "predictor", None)
        if predictor is not None:
            timers.wrap(type(predictor), "predict", "  delay prediction")


def run_one(name: str, track, params, *, laps: int, record: bool, profile: bool, gp, tmp: Path):
    """One closed-loop run: its real-time factor and, with ``profile``, ms per period by part."""
    from festgp.factory import make_controller, make_plant
    from festgp.logs import BagRecorder
    from festgp.sim.runner import GT_EXTRAS, run_closed_loop

    options = {"gp": gp} if name.startswith("gp") else {}
    controller = make_controller(name, params, **options)
    plant = make_plant(track=track)
    run_closed_loop(track, controller, plant, laps=1, seed=0, max_time_s=5.0)  # warm-up
    timers = _Timers()
    if profile:
        _instrument(timers, controller, plant)
    folder = tmp / f"{name}-{'bag' if record else 'nobag'}-{time.monotonic_ns()}"
    recorder = BagRecorder(folder / "bag", extra_state_fields=GT_EXTRAS) if record else None
    t0 = time.perf_counter()
    try:
        if recorder is not None:
            with recorder:
                res = run_closed_loop(track, controller, plant, laps=laps, recorder=recorder)
        else:
            res = run_closed_loop(track, controller, plant, laps=laps)
    finally:
        timers.restore()
    wall = time.perf_counter() - t0
    s = res.summary
    periods = max(len(res.t), 1)
    row = {
        "controller": name,
        "bag": record,
        "sim_time_s": s["sim_time_s"],
        "wall_time_s": wall,
        "real_time_factor": s["sim_time_s"] / wall,
        "ms_per_period": wall / periods * 1e3,
        "lap_times_s": s["lap_times_s"],
        "cones_hit": s["cones_hit"],
        "aborted": s["aborted"],
    }
    if profile:
        row["profile_ms_per_period"] = {
            k: v / periods * 1e3 for k, v in sorted(timers.total.items(), key=lambda kv: -kv[1])
        }
    return row


def bench_closed_loop(
    track_file=None, laps: int = 1, controllers=CONTROLLERS, profile: bool = False
) -> dict:
    """Real-time factors (and profiles) of ``controllers`` with the bag off and on."""
    from festgp.factory import make_plant
    from festgp.track import load_track

    track_file = track_file or (FSG_TRACK if FSG_TRACK.exists() else "festgp-trackdrive")
    track = load_track(track_file)
    params = make_plant(track=track).car.params
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        gp = _gp_predictor(params, tmp) if any(c.startswith("gp") for c in controllers) else None
        for name in controllers:
            for record in (False, True):
                rows.append(
                    run_one(
                        name, track, params, laps=laps, record=record, profile=profile, gp=gp,
                        tmp=tmp,
                    )
                )  # fmt: skip
    return {"track": str(track_file), "laps": laps, "runs": rows}


def table(result: dict) -> str:
    lines = [f"closed loop on {Path(result['track']).stem}, {result['laps']} lap(s), one core"]
    for r in result["runs"]:
        bag = "bag on " if r["bag"] else "bag off"
        laps = ", ".join(f"{t:.2f}" for t in r["lap_times_s"]) or str(r["aborted"])
        lines.append(
            f"  {r['controller']:<14} {bag}: {r['real_time_factor']:6.1f} x real time "
            f"({r['ms_per_period']:.2f} ms per period; laps {laps}; cones {r['cones_hit']})"
        )
        for part, ms in r.get("profile_ms_per_period", {}).items():
            lines.append(f"      {part:<44} {ms:7.3f} ms/period")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--track", default=None, help="layout file or built-in name (default FSG)")
    ap.add_argument("--laps", type=int, default=1)
    ap.add_argument("--controllers", nargs="+", default=list(CONTROLLERS))
    ap.add_argument("--profile", action="store_true", help="time the parts of a period")
    ap.add_argument("--out", type=Path, default=None, help="write closed_loop.json here")
    args = ap.parse_args()
    res = bench_closed_loop(args.track, args.laps, args.controllers, args.profile)
    print(table(res))
    if args.out is not None:
        from festgp.outputs import write_text_atomic

        args.out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(args.out / "closed_loop.json", json.dumps(res, indent=2))
        print(f"written {args.out / 'closed_loop.json'}")


if __name__ == "__main__":
    main()
