"""Data for gradient-descent system identification: logs -> fixed-length rollout windows.

A log is read as :class:`~festgp.logs.arrays.LogArrays` (:func:`festgp.logs.arrays.from_dataset`,
the reader GP training and model validation share: velocity reference, steering source, sample
ages, lap index). :func:`make_windows` cuts windows of ``H`` steps starting every ``stride``
rows: the measured initial state, the inputs over the window and the targets at steps 1..H. A
window is dropped (and counted) if it holds a non-finite value (``nan``), an invalid row or a
time jump (``gap``), a lap change (``lap_change``: whole laps go to one side of the split) or a
speed below ``min_speed_mps`` (``slow``: the kinematic blend carries no tyre or inertia
information). :func:`split_by_lap` splits by whole laps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from festgp.errors import FestgpError
from festgp.logs.arrays import LogArrays

DROP_REASONS = ("nan", "gap", "lap_change", "slow")


class SysidError(FestgpError, ValueError):
    """Too little usable data for a fit, or input a fit cannot use."""


@dataclass(frozen=True)
class WindowSet:
    """W rollout windows of H steps at ``dt_s`` (numpy; SI units).

    ``pos[w, j, c]`` is the fractional step (0..H) at which target ``target[w, j, c]`` (the row
    j + 1 after the start) was measured; ``weight`` is 0 for a held repeat of an older sample.
    ``counts`` holds the candidate windows, those kept and those dropped per reason.
    """

    dt_s: float
    v0: np.ndarray  # (W, 3) measured initial v_x, v_y, r
    steer: np.ndarray  # (W, H+1) steering angle at the start of each step, rad
    ddelta: np.ndarray  # (W, H) steering rate over each step, rad/s
    accel: np.ndarray  # (W, H) acceleration over each step, m/s^2
    target: np.ndarray  # (W, H, 3) measured v_x, v_y, r at steps 1..H
    pos: np.ndarray  # (W, H, 3) fractional step of each target's measurement time
    weight: np.ndarray  # (W, H, 3) 0/1
    log: np.ndarray  # (W,) index into ``logs``
    lap: np.ndarray  # (W,) lap index within the log
    start_s: np.ndarray  # (W,) start time, s
    logs: tuple[str, ...] = ()
    counts: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.v0.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.accel.shape[1])

    def subset(self, mask: np.ndarray) -> WindowSet:
        """The windows where ``mask`` is True (counts kept as they were)."""
        per_window = ("v0", "steer", "ddelta", "accel", "target", "pos", "weight", "log", "lap")
        changes = {k: getattr(self, k)[mask] for k in (*per_window, "start_s")}
        return dataclasses.replace(self, **changes)

    def groups(self) -> list[tuple[int, int]]:
        """The (log, lap) pairs present, in order."""
        return sorted({(int(a), int(b)) for a, b in zip(self.log, self.lap, strict=True)})

    def arrays(self) -> dict[str, np.ndarray]:
        """What the loss needs, as a dict of arrays (a PyTree for ``jax.jit``)."""
        i0 = np.floor(self.pos).astype(np.int32)
        return {
            "v0": self.v0,
            "steer": self.steer,
            "ddelta": self.ddelta,
            "accel": self.accel,
            "target": self.target,
            "i0": i0,
            "frac": self.pos - i0,
            "weight": self.weight,
        }


def _cum(bad: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(bad)])


def _log_windows(log: LogArrays, h: int, stride: int, min_speed: float):
    n = int(log.t.shape[0])
    counts = dict.fromkeys(DROP_REASONS, 0)
    if n <= h:
        return None, counts, 0
    fields = [log.t[:, None], log.v, log.steer_rad[:, None], log.accel_mps2[:, None]]
    if log.age_s is not None:
        fields.append(log.age_s)
    nonfinite = ~np.isfinite(np.concatenate(fields, axis=1)).all(axis=1)
    invalid = np.zeros(n, bool) if log.valid is None else ~np.asarray(log.valid, bool)
    dt = 1.0 / log.rate_hz
    jump = np.abs(np.diff(log.t) - dt) > 0.25 * dt  # (n-1,) between row i and i+1
    lapchg = np.diff(log.lap) != 0
    slow = ~(log.v[:, 0] >= min_speed)

    age_rows = np.zeros((n, 3)) if log.age_s is None else np.nan_to_num(log.age_s) / dt
    starts = np.arange(0, n - h, stride)
    if log.age_s is not None:  # snap each start to the freshest sample within its stride
        win = np.clip(starts[:, None] + np.arange(stride)[None, :], 0, n - h - 1)
        starts = np.unique(win[np.arange(len(starts)), np.argmin(age_rows[win, 0], axis=1)])
    ends = starts + h
    c_nan, c_inv, c_jump, c_lap, c_slow = (
        _cum(nonfinite),
        _cum(invalid),
        _cum(jump),
        _cum(lapchg),
        _cum(slow),
    )
    reasons = {
        "nan": c_nan[ends + 1] - c_nan[starts] > 0,
        "gap": (c_inv[ends + 1] - c_inv[starts] > 0) | (c_jump[ends] - c_jump[starts] > 0),
        "lap_change": c_lap[ends] - c_lap[starts] > 0,
        "slow": c_slow[ends + 1] - c_slow[starts] > 0,
    }
    keep = np.ones(len(starts), bool)
    for reason in DROP_REASONS:
        counts[reason] = int((keep & reasons[reason]).sum())
        keep &= ~reasons[reason]
    s = starts[keep]
    idx = s[:, None] + np.arange(h + 1)[None, :]  # (W, H+1)
    steer = log.steer_rad[idx]
    ddelta = np.diff(steer, axis=1) / dt if log.ramp_steering else np.zeros((len(s), h))
    j = np.arange(1, h + 1, dtype=float)[None, :, None]
    age = age_rows[idx[:, 1:]]  # (W, H, 3)
    pos = j - age
    fresh = np.concatenate([np.ones((len(s), 1, 3), bool), np.diff(age, axis=1) < 0.5], axis=1)
    # Each sample counts once: where the held sample changed (its age fell, or stayed 0 for a
    # sensor at the grid rate), and only if it was measured after the start (pos > 0).
    weight = (fresh & (pos > 0.0)).astype(float)
    out = {
        "v0": log.v[s],
        "steer": steer,
        "ddelta": ddelta,
        "accel": log.accel_mps2[idx[:, :-1]],
        "target": log.v[idx[:, 1:]],
        "pos": np.clip(pos, 0.0, float(h)),
        "weight": weight,
        "lap": log.lap[s],
        "start_s": log.t[s],
    }
    return out, counts, len(starts)


def make_windows(
    logs: Sequence[LogArrays],
    horizon_s: float = 0.5,
    stride_s: float = 0.1,
    *,
    min_speed_mps: float = 3.0,
) -> WindowSet:
    """Rollout windows of ``horizon_s`` starting every ``stride_s`` in every log.

    Raises:
        SysidError: logs at different rates, or a horizon/stride that is not a whole number of
            grid periods.
    """
    logs = list(logs)
    if not logs:
        raise SysidError("no logs given")
    rates = {float(lg.rate_hz) for lg in logs}
    if len(rates) != 1:
        raise SysidError(f"logs at different grid rates {sorted(rates)}: load them at one rate")
    rate = rates.pop()
    h, stride = round(horizon_s * rate), round(stride_s * rate)
    for what, value, steps in (("horizon_s", horizon_s, h), ("stride_s", stride_s, stride)):
        if steps < 1 or abs(steps - value * rate) > 1e-6:
            raise SysidError(
                f"{what} = {value!r} s is not a positive multiple of the grid period {1 / rate:g} s"
            )
    parts, counts = [], dict.fromkeys(("candidates", "kept", *DROP_REASONS), 0)
    for i, log in enumerate(logs):
        out, c, n_cand = _log_windows(log, h, stride, min_speed_mps)
        counts["candidates"] += n_cand
        for k, v in c.items():
            counts[k] += v
        if out is not None and len(out["v0"]):
            out["log"] = np.full(len(out["v0"]), i)
            parts.append(out)
    keys = ("v0", "steer", "ddelta", "accel", "target", "pos", "weight", "log", "lap", "start_s")
    tails = {"v0": (3,), "steer": (h + 1,), "ddelta": (h,), "accel": (h,)}
    tails.update({"target": (h, 3), "pos": (h, 3), "weight": (h, 3)})
    cat = {
        k: np.concatenate([p[k] for p in parts]) if parts else np.zeros((0, *tails.get(k, ())))
        for k in keys
    }
    counts["kept"] = int(cat["v0"].shape[0])
    return WindowSet(
        dt_s=1.0 / rate,
        **{k: cat[k].astype(int) if k in ("log", "lap") else cat[k] for k in keys},
        logs=tuple(lg.name for lg in logs),
        counts=counts,
    )


def split_by_lap(
    windows: WindowSet, val_fraction: float = 0.2, val_laps: Sequence[tuple[int, int]] | None = None
) -> tuple[WindowSet, WindowSet]:
    """(train, validation) by whole laps: ``val_laps`` as (log, lap) pairs, or every k-th lap
    (about ``val_fraction`` of them, evenly spread, at least one).

    Raises:
        SysidError: fewer than two laps hold windows.
    """
    groups = windows.groups()
    if len(groups) < 2:
        raise SysidError(
            f"too little data: {len(windows)} usable windows from {len(groups)} lap(s) "
            f"(dropped: {_dropped(windows.counts)}); a train/validation split by lap needs "
            "windows from at least 2 laps"
        )
    if val_laps is None:
        n_val = min(len(groups) - 1, max(1, round(val_fraction * len(groups))))
        picks = {int((i + 0.5) * len(groups) / n_val) for i in range(n_val)}
        val_laps = [groups[i] for i in sorted(picks)]
    val = {(int(a), int(b)) for a, b in val_laps}
    is_val = np.array(
        [(int(a), int(b)) in val for a, b in zip(windows.log, windows.lap, strict=True)]
    )
    return windows.subset(~is_val), windows.subset(is_val)


def _dropped(counts: dict) -> str:
    return ", ".join(f"{counts.get(k, 0)} {k}" for k in DROP_REASONS)
