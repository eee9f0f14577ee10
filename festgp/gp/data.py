"""GP training pairs from logged runs (targets as :func:`festgp.gp.features.residual_targets`).

:func:`training_logs` reads the bags: velocities from raw SLAM (``reference="slam"``, the
default: pairs only where a 10 Hz sample arrived) or from the offline SLAM + IMU smoother
(``"smoothed"``, :mod:`festgp.logs.smoother`: a pair possible on every grid row).

What the pair step does (``experiments/gp_targets.py``, 1 s RMSE of fitted physics + GP against
the fitted physics on unseen test logs). A residual d held over a step dt of a mode relaxing with
time constant tau (v_y: m v_x / (C_f + C_r), about 40 ms at 12 m/s) leaves the one-step error
(1 - exp(-dt / tau)) tau d, so the target sees the fraction (1 - exp(-dt / tau)) tau / dt of it:
0.34 at 0.1 s, 0.77 at 0.02 s. On the racing ablation's logs (``data/ablation/racing.yaml``)
smoothed pairs every 20 ms with the steering rate as an input halve the error (v_y -49 %,
r -53 % against the true state; raw 10 Hz SLAM: -16 %, -5 %). On the logs of the end-to-end
test's tiny centre-line ablation (``tests/test_ablation.py``: one training lap per caution) the
same settings made it 1.6-2.5 times worse (with ground-truth velocities: 3 times), while raw
10 Hz SLAM pairs cut it by 40-50 %. Short-step targets are therefore not the
default; which to use should be chosen by multi-step validation on held-out laps.

Per log (:class:`festgp.sysid.data.LogArrays`, what system identification reads too):

* rows: the grid rows where a fresh SLAM sample (v_x, v_y) arrived (age below one grid period),
  so every target uses measured, not held, values; with ground truth (no ages), one row every
  ``step_s``;
* pair k -> k+1 of consecutive rows: state x_k = (0, 0, 0, v_x, v_y, r, delta) with the measured
  steering angle (before the calibration that the fitted parameters apply), input
  u_k = (a_k, (delta_{k+1} - delta_k) / dt_k), target the model's one-step error on v_y and r
  divided by dt_k, against the *fitted* parameters, so the GP learns what the fit could not;
* dropped and counted: pairs with an invalid row or a non-finite value (``invalid``), across a
  lap change (``lap_change``), a step longer than 1.5 x the median (``gap``), or slower than
  ``min_speed_mps`` (``slow``: the kinematic blend carries no slip or inertia information).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from festgp.gp.errors import GPError
from festgp.gp.features import DEFAULT_FEATURES, FeatureSet, one_step_residuals


@dataclass
class TrainingPairs:
    """Features (n, D) and targets (n, P), the lap and log of each pair, and what was dropped."""

    x: np.ndarray
    y: np.ndarray
    lap: np.ndarray
    log: np.ndarray
    dropped: dict = field(default_factory=dict)
    logs: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.x)


@dataclass(frozen=True)
class TrainingData:
    """How GP training pairs are formed from run bags: the velocity ``reference`` and grid
    ``rate_hz`` of :func:`training_logs`, the pair step ``step_s`` (s) of
    :func:`pairs_from_logs` and the GP's input ``features`` (names of
    :class:`~festgp.gp.features.FeatureSet`)."""

    reference: str
    rate_hz: float
    step_s: float
    features: tuple[str, ...]


TRAINING_PRESETS = {
    # raw 10 Hz SLAM pairs: the library's, the CLI's and data/ablation/default.yaml's default
    "slam-10Hz": TrainingData("slam", 20.0, 0.1, DEFAULT_FEATURES.names),
    # smoothed pairs every 20 ms, steering rate an input: data/ablation/racing.yaml
    "smoothed-0.02s+ddelta": TrainingData(
        "smoothed", 50.0, 0.02, (*DEFAULT_FEATURES.names, "ddelta")
    ),
}
"""The two GP training settings in use (module docstring: when each is better); ``make bench``
and ``experiments/gp_targets.py`` read them from here."""


def training_logs(bags: Sequence, reference: str = "slam", rate_hz: float = 20.0) -> list:
    """:class:`~festgp.sysid.data.LogArrays` of run bags for :func:`pairs_from_logs`:
    each bag read at ``rate_hz`` (:func:`festgp.logs.load_dataset`), velocities from
    ``reference`` (``"smoothed"``, ``"slam"`` or ``"ground_truth"``), measured steering."""
    from festgp.logs import load_dataset
    from festgp.sysid.data import from_dataset

    return [from_dataset(load_dataset(b, rate_hz), reference=reference) for b in bags]


def _rows(log, step_s: float) -> np.ndarray:
    if log.age_s is not None:
        return np.flatnonzero(log.age_s[:, 1] < 1.0 / log.rate_hz - 1e-9)
    return np.arange(0, len(log.t), max(round(step_s * log.rate_hz), 1))


def pairs_from_logs(
    logs: Sequence,
    params,
    features: FeatureSet = DEFAULT_FEATURES,
    *,
    step_s: float = 0.1,
    min_speed_mps: float = 4.0,
) -> TrainingPairs:
    """Training pairs from :class:`LogArrays` (see the module docstring)."""
    parts = []
    dropped = dict.fromkeys(("invalid", "lap_change", "gap", "slow"), 0)
    for i, log in enumerate(logs):
        r = _rows(log, step_s)
        if len(r) < 3:
            continue
        a, b = r[:-1], r[1:]
        dt = log.t[b] - log.t[a]
        x = np.zeros((len(r), 7))
        x[:, 3:6], x[:, 6] = log.v[r], log.steer_rad[r]
        u = np.column_stack([log.accel_mps2[a], np.diff(log.steer_rad[r]) / dt])
        valid = np.ones(len(r), bool) if log.valid is None else log.valid[r]
        ok_row = valid & np.isfinite(x).all(1)
        reasons = {
            "invalid": ~(ok_row[:-1] & ok_row[1:] & np.isfinite(u).all(1)),
            "lap_change": log.lap[b] != log.lap[a],
            "gap": ~((dt > 0) & (dt <= 1.5 * np.median(dt[dt > 0]))),
            "slow": x[:-1, 3] < min_speed_mps,
        }
        keep = np.ones(len(a), bool)
        for name, bad in reasons.items():
            dropped[name] += int((bad & keep).sum())
            keep &= ~bad
        k = np.flatnonzero(keep)
        if len(k) == 0:
            continue
        f, y = one_step_residuals(x[:-1][k], u[k], x[1:][k], dt[k], params, features)
        parts.append((f, y, log.lap[a][k], np.full(len(k), i)))
    if not parts:
        raise GPError(f"no usable training pairs in {len(logs)} log(s); dropped {dropped}")
    f, y, lap, ids = (np.concatenate(c) for c in zip(*parts, strict=True))
    return TrainingPairs(f, y, lap, ids, dropped, tuple(str(log.name) for log in logs))
