"""Closed-loop runner: controller at its own rate, plant at 1 kHz, sensors, metrics, bag.

Each control period: deliver the measurements that have *arrived* by now to the estimator (and the
bag, at their arrival time), ask the controller for a command (timed: compute time and deadline
misses), let it prepare the next step if it can (``prepare()``, the RTI preparation phase: timed
apart, as on the car it runs after the command is sent), integrate the steering rate into the
commanded angle (clipped to the plant's steering range: its ``max_steer_rad`` where it states
one, else its car's limit), hold the command over the period while the plant integrates in 1 ms
steps (one jitted scan), sample the sensors, update the metrics and record the ground truth (one
batch per period). A plant state that is not finite ends the run (``aborted``: "plant state not
finite at t = ...") before the sensors, the metrics or the bag see it.
Seeds make runs deterministic (sensor noise; the controller's compute time is measured, not
simulated, so it does not change the run).
"""

from __future__ import annotations

import gc
import json
import math
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from festgp.control.base import Command, Controller
from festgp.outputs import write_text_atomic
from festgp.sim.metrics import RunMetrics
from festgp.sim.sensors import Estimator, SensorSuite
from festgp.stats import percentiles


@dataclass
class RunResult:
    """Summary dict (the ``summary.json`` content) and the trajectories at the control rate."""

    summary: dict
    t: np.ndarray
    body: np.ndarray  # (n, 6) true X, Y, psi, vx, vy, r at each control tick
    delta_real: np.ndarray
    delta_cmd: np.ndarray
    accel_cmd: np.ndarray
    e_lat: np.ndarray
    step_ms: np.ndarray
    info: list = field(default_factory=list)


def _timed(fn, gc_was: bool):
    """``fn()`` and its wall time in ms, with the garbage collector off meanwhile: its pauses
    are not the controller's."""
    gc.disable()
    t0 = time.perf_counter()
    out = fn()
    ms = (time.perf_counter() - t0) * 1e3
    if gc_was:
        gc.enable()
    return out, ms


def run_closed_loop(
    track,
    controller: Controller,
    plant,
    *,
    laps: int = 1,
    seed: int = 0,
    max_time_s: float | None = None,
    recorder=None,
    qss_lap_time_s: float | None = None,
    progress=None,
    abort_lateral_m: float = 8.0,
) -> RunResult:
    """Drive ``laps`` laps (or to the end of an open track); see the module docstring.

    ``recorder`` is an open :class:`festgp.logs.BagRecorder` (or None); ``progress`` a callable
    ``progress(laps_done, time_s)`` called once per control period.
    """
    car = plant.car
    period = 1.0 / controller.rate_hz
    limits = car.params.limits
    max_rate = float(limits.max_steer_rate_radps)
    plant_steer = getattr(plant, "max_steer_rad", None)  # the plant's own range, if it says
    max_steer = float(limits.max_steer_rad if plant_steer is None else plant_steer)
    sensors = SensorSuite(plant.config.sensors, car, seed=seed)
    estimator = Estimator(car)
    metrics = RunMetrics(track)
    x0, y0, yaw0 = track.start_pose
    plant.reset(x0, y0, yaw0, 0.0)
    controller.reset(track)
    if max_time_s is None:
        max_time_s = 60.0 + laps * max(track.length / 3.0, 20.0)
    pending = []
    t = 0.0
    delta_cmd = 0.0
    log = {k: [] for k in ("t", "body", "dr", "dc", "a", "e", "ms", "prep_ms")}
    infos = []
    deadline_misses = 0
    aborted = None
    out = plant.advance(0.0, 0.0, period)  # one still period so the first pose can arrive
    pending.extend(sensors.sample(out))
    t = float(out.time_s[-1])
    gc_was = gc.isenabled()
    while True:
        arrived = [m for m in pending if m.arrival_s <= t + 1e-9]
        pending = [m for m in pending if m.arrival_s > t + 1e-9]
        for m in arrived:
            estimator.update(m)
        if recorder is not None and arrived:
            _record(recorder, arrived)
        est = estimator.estimate(t, delta_cmd)
        cmd, ms, prep_ms = Command(0.0, 0.0), 0.0, 0.0
        if est is not None:
            cmd, ms = _timed(partial(controller.step, est), gc_was)
            # after the command is out: the RTI preparation of the next step (not in ``ms``)
            _, prep_ms = _timed(controller.prepare, gc_was)
        if ms + prep_ms > period * 1e3:
            deadline_misses += 1
        a = float(cmd.accel_mps2)
        rate = float(cmd.steer_rate_radps)
        if not (math.isfinite(a) and math.isfinite(rate)):
            a, rate = -5.0, 0.0  # never apply garbage: brake in lane
            infos.append({"t": t, "fault": "non-finite command"})
        rate = min(max(rate, -max_rate), max_rate)
        delta_cmd = min(max(delta_cmd + rate * period, -max_steer), max_steer)
        if recorder is not None:
            recorder.command(t, a, rate, delta_cmd, float(plant.rack_target(delta_cmd)))
            if cmd.info:
                recorder.diagnostics(t, {"step_ms": ms, **_scalars(cmd.info)})
        out = plant.advance(a, delta_cmd, period)
        out = type(out)(*(np.asarray(v) for v in out))  # one device->host copy per period
        bad = _first_non_finite(out)
        if bad is not None:  # before anything reads it: sensors, metrics, the bag
            aborted = f"plant state not finite at t = {_step_time(out, bad, t, plant.dt_s):.3f} s"
            break
        pending.extend(sensors.sample(out))
        _, e = metrics.update(out.time_s, out.body, out.slip_rad, plant.dt_s)
        if recorder is not None:
            _record_truth(recorder, out)
        body = out.body[-1].copy()
        t = float(out.time_s[-1])
        log["t"].append(t)
        log["body"].append(body)
        log["dr"].append(float(out.delta_rad[-1]))
        log["dc"].append(delta_cmd)
        log["a"].append(a)
        log["e"].append(e)
        log["ms"].append(ms)
        log["prep_ms"].append(prep_ms)
        if cmd.info:
            infos.append(cmd.info)
        if progress is not None:
            progress(metrics.laps.laps_completed, t)
        if abs(e) > abort_lateral_m:
            aborted = f"left the track by {abs(e):.1f} m"
            break
        if metrics.laps.laps_completed >= laps:
            break
        if t >= max_time_s:
            aborted = f"time limit {max_time_s:.0f} s"
            break
    summary = metrics.summary()
    step_ms = np.asarray(log["ms"])
    summary.update(
        {
            "controller": controller.name,
            "laps_requested": laps,
            "step_time_ms": percentiles(step_ms, nan_when_empty=True),
            "prepare_time_ms": percentiles(np.asarray(log["prep_ms"]), nan_when_empty=True),
            # the controller's whole compute per control period (step + preparation)
            "cycle_time_ms": percentiles(step_ms + np.asarray(log["prep_ms"]), nan_when_empty=True),
            "deadline_misses": deadline_misses,
            "control_rate_hz": controller.rate_hz,
            "qss_lap_time_s": qss_lap_time_s,
            "sim_time_s": t,
            "aborted": aborted,
            "seed": seed,
        }
    )
    stats = controller.statistics()
    if stats:
        summary["controller_stats"] = stats
    if qss_lap_time_s and summary["lap_times_s"]:
        summary["lap_time_ratio_to_qss"] = [lt / qss_lap_time_s for lt in summary["lap_times_s"]]
    return RunResult(
        summary=summary,
        t=np.asarray(log["t"]),
        body=np.asarray(log["body"]).reshape(-1, 6),
        delta_real=np.asarray(log["dr"]),
        delta_cmd=np.asarray(log["dc"]),
        accel_cmd=np.asarray(log["a"]),
        e_lat=np.asarray(log["e"]),
        step_ms=step_ms,
        info=infos,
    )


_CHECKED = ("time_s", "body", "accel", "delta_rad", "rack_m", "wheel_omega_radps", "slip_rad")
"""The :class:`~festgp.sim.plant.StepOutput` fields the runner, sensors and metrics read."""


def _first_non_finite(out) -> int | None:
    """Index of the first step with a non-finite value in a checked field, or None."""
    arrays = [getattr(out, name) for name in _CHECKED]
    if math.isfinite(sum(float(a.sum()) for a in arrays)):
        return None
    bad = np.zeros(len(out.time_s), dtype=bool)
    for a in arrays:
        bad |= ~np.isfinite(a.reshape(len(bad), -1)).all(axis=1)
    return int(np.argmax(bad)) if bad.any() else None  # (else: a finite sum overflowed)


def _step_time(out, i: int, t_start: float, dt_s: float) -> float:
    """Time of step ``i`` of a chunk that began at ``t_start`` (from ``dt_s`` if not finite)."""
    ti = float(out.time_s[i])
    return ti if math.isfinite(ti) else t_start + (i + 1) * dt_s


def _scalars(info: dict) -> dict:
    return {k: float(v) for k, v in info.items() if isinstance(v, int | float | np.floating)}


def _record(rec, measurements) -> None:
    """The measurements (in arrival order) into the bag: one batch per sensor."""
    by_kind: dict[str, list] = {}
    for m in measurements:
        by_kind.setdefault(m.kind, []).append(m)
    for kind, ms in by_kind.items():
        stamps = [m.stamp_s for m in ms]
        arrivals = [m.arrival_s for m in ms]
        values = np.array([m.values for m in ms], dtype=float)
        if kind == "slam":
            rec.slam_odom_batch(stamps, arrivals, values)
        elif kind == "imu":
            rec.imu_batch(stamps, values[:, 0], values[:, 1], values[:, 2], log_time_s=arrivals)
        elif kind == "wheels":
            rec.wheel_speeds_batch(stamps, values, log_time_s=arrivals)
        elif kind == "rack":
            rec.steering_batch(stamps, values[:, 0], values[:, 1], log_time_s=arrivals)


GT_EXTRAS = ("rack_m", "ax", "ay", "slip_fl", "slip_fr", "slip_rl", "slip_rr", "mu_fl")


def _record_truth(rec, out, every: int = 10) -> None:
    """Ground truth at 100 Hz (every 10th 1 ms step), in one batch."""
    i = slice(every - 1, None, every)
    states = np.column_stack([out.body[i], out.delta_rad[i]])
    extras = np.column_stack([out.rack_m[i], out.accel[i], out.slip_rad[i], out.mu_scale[i, 0]])
    rec.ground_truth_batch(out.time_s[i], states, extras)


def write_summary(summary: dict, folder: Path) -> Path:
    """Write ``folder/summary.json`` atomically (temporary file, then ``os.replace``)."""
    return write_text_atomic(Path(folder) / "summary.json", json.dumps(summary, indent=2))
