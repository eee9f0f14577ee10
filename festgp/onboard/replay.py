"""Open-loop bag replay: feed a recorded rosbag2 through the car's control loop and record what
it would have commanded.

Messages are delivered at their log (arrival) time, as the node would have received them; the
loop ticks at its rate on the same timeline. The output bag holds ``/control/command`` (what the
loop commanded, at each tick), ``/control/diagnostics`` (mode, fault, solve time) and a copy of the
inputs, so a reviewer sees the inputs and the decisions side by side. When the input bag holds the
commands that were actually sent, :func:`replay_bag` also reports how far the replayed ones are
from them (the loop sees the same inputs, not the same history: the plant did not react to the
replayed commands). The output bag is written beside ``out`` and moved into place when the replay
ends (:func:`festgp.outputs.output_dir`): a replay that fails or is interrupted leaves a bag that
was at ``out`` as it was.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from festgp.errors import LogFileError
from festgp.logs import topics as T
from festgp.logs.bag import BAG_FILES, BagRecorder, iter_raw, verify_bag
from festgp.onboard import messages as M
from festgp.onboard.loop import ControlLoop, TickMode
from festgp.outputs import check_output, output_dir
from festgp.stats import percentiles

INPUTS = (T.SLAM_ODOM, T.IMU, T.STEERING)
READ = (*INPUTS, T.COMMAND)
"""Topics a replay reads: the loop's inputs and the commands the run sent."""

Sample = tuple[str, int, tuple[float, ...]]
"""``(topic, log_time_ns, values)``: one message of :data:`READ` as the loop reads it."""


@dataclass(frozen=True)
class ReplayLog:
    """A bag's replay inputs, read and checked once (:func:`read_replay_log`): the messages of
    :data:`READ` in log-time order as :data:`Sample` rows, with the values of
    :mod:`festgp.onboard.messages` (odometry, IMU, steering angle; a command's stamp,
    acceleration and steering rate)."""

    path: Path
    samples: tuple[Sample, ...]

    def slam_xy(self) -> np.ndarray:
        """(N, 2) positions of the SLAM poses."""
        xy = [v[1:3] for topic, _, v in self.samples if topic == T.SLAM_ODOM]
        return np.asarray(xy, dtype=float).reshape(-1, 2)


def _values(topic: str, msg) -> tuple[float, ...]:
    if topic == T.SLAM_ODOM:
        return M.odometry_values(msg)
    if topic == T.IMU:
        return M.imu_values(msg)
    if topic == T.STEERING:
        return M.steering_angle(msg)
    return (
        M.stamp_s(msg),
        M.joint_value(msg, T.COMMAND_FIELDS[0]),
        M.joint_value(msg, T.COMMAND_FIELDS[1]),
    )


def _samples(messages: Iterable[tuple[str, int, object]]) -> Iterator[Sample]:
    for topic, log_ns, msg in messages:
        yield topic, log_ns, _values(topic, msg)


def read_replay_log(bag: str | Path) -> ReplayLog:
    """``bag``'s files checked against their recorded checksums
    (:func:`festgp.logs.bag.verify_bag`), then its :data:`READ` messages in one pass; errors as
    :class:`LogFileError`."""
    bag = Path(bag)
    verify_bag(bag)
    return ReplayLog(bag, tuple(_samples(iter_raw(bag, READ))))


def check_replay_output(bag: str | Path, out: str | Path) -> Path:
    """Refuse an ``out`` that is, lies inside or holds ``bag``, is a file or under one, or is a
    folder holding files other than a bag's (:func:`festgp.outputs.check_output`)."""
    return check_output(out, inputs=(bag,), known=BAG_FILES)


def replay_bag(
    loop: ControlLoop,
    bag: str | Path | ReplayLog,
    out: str | Path | None = None,
    *,
    rack_of=None,
    progress=None,
    overwrite: bool = False,
) -> dict:
    """Replay ``bag`` (a bag, or a :class:`ReplayLog` already read) through ``loop`` (activated
    here); write ``out`` when given.

    ``rack_of(delta_rad) -> rack_m`` fills the rack column of the recorded commands (NaN without
    it); ``progress(done_s, total_s)`` is called once per tick. Returns a summary: ticks by mode,
    the loop's events, the step-time distribution and, when the bag has them, the differences to
    the recorded commands. ``out`` is replaced only when the replay succeeds; without
    ``overwrite`` an existing bag there is an error.
    """
    log = bag if isinstance(bag, ReplayLog) else None
    bag = log.path if log is not None else Path(bag)
    if out:
        path = check_replay_output(bag, out)
        if not overwrite and path.exists() and any(path.iterdir()):
            raise LogFileError(out, "already exists; refusing to overwrite a run log")
    if log is None:
        verify_bag(bag)
    rate = loop.config.rate_hz
    period = 1.0 / rate
    recorded = []
    rec = None
    next_tick = None
    t_first = t_last = None
    modes = {str(m): 0 for m in TickMode}
    ticks = []
    step_ms = []

    def tick_until(t_s: float):
        nonlocal next_tick
        while next_tick is not None and next_tick <= t_s:
            t0 = time.perf_counter()
            o = loop.tick(next_tick)
            step_ms.append((time.perf_counter() - t0) * 1e3)
            modes[o.mode] += 1
            ticks.append((next_tick, o.accel_mps2, o.steer_rate_radps, o.delta_cmd_rad))
            if rec is not None:
                rack = rack_of(o.delta_cmd_rad) if rack_of else math.nan
                rec.command(next_tick, o.accel_mps2, o.steer_rate_radps, o.delta_cmd_rad, rack)
                rec.diagnostics(
                    next_tick,
                    {"mode": str(o.mode), "fault": o.fault or "", "solve_ms": float(o.solve_ms)},
                    level=0 if o.mode == TickMode.DRIVE else 2,
                )
            if progress is not None:
                progress(next_tick - t_first, None)
            next_tick += period

    with contextlib.ExitStack() as outputs:
        if out:
            work = outputs.enter_context(output_dir(out, inputs=(bag,), known=BAG_FILES))
            rec = BagRecorder(work, metadata={"replay_of": str(bag)}, overwrite=True)
            outputs.enter_context(rec)  # closed first: finalised (aborted on an error), then moved
        loop.activate()
        samples = log.samples if log is not None else _samples(iter_raw(bag, READ))
        for topic, log_ns, vals in samples:
            t = log_ns * 1e-9
            if t_first is None:
                t_first, next_tick = t, t + period
            t_last = t
            tick_until(t)
            if topic == T.SLAM_ODOM:
                loop.odometry(t, *vals)
                if rec is not None and all(math.isfinite(v) for v in vals[1:5]):
                    st, x, y, yaw, vx, vy, r = vals
                    vy = 0.0 if not math.isfinite(vy) else vy
                    rec.slam_odom(st, t, x, y, yaw, vx, vy, r)
            elif topic == T.IMU:
                loop.imu_sample(t, *vals)
            elif topic == T.STEERING:
                loop.steering(t, *vals)
            elif topic == T.COMMAND:
                recorded.append(vals)
    summary = {
        "bag": str(bag),
        "duration_s": (t_last - t_first) if t_first is not None else 0.0,
        "ticks": modes,
        "events": dict(sorted(loop.events.items())),
        "step_ms": percentiles(step_ms, count=True),
    }
    if recorded and ticks:
        rt = np.asarray(recorded)
        tk = np.asarray(ticks)
        a_rec = np.interp(tk[:, 0], rt[:, 0], rt[:, 1])
        r_rec = np.interp(tk[:, 0], rt[:, 0], rt[:, 2])
        summary["vs_recorded"] = {
            "accel_abs_diff_mps2": percentiles(np.abs(tk[:, 1] - a_rec), count=True),
            "steer_rate_abs_diff_radps": percentiles(np.abs(tk[:, 2] - r_rec), count=True),
        }
    if out:
        summary["out"] = str(out)
    return summary
