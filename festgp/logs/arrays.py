"""A logged run as the plain arrays that models are compared with: one reader for system
identification, GP training data and model validation.

A :class:`~festgp.logs.LogDataset` becomes :class:`LogArrays` (uniform grid, SI units): the
measured velocity states ``v = (v_x, v_y, r)`` with the age of each held sample, the pose, the
steering angle the model takes as input (the angle *before* ``params.steering`` maps it to the
real one, so a calibration offset and gain can be fitted), the longitudinal acceleration input
and a lap index per row (:func:`from_dataset`; bag folders: :func:`read_logs`).

Velocity reference (:data:`Reference`):

* ``"slam"`` (what the car has): v_x, v_y and the pose from ``/slam/odom``, r from the IMU, with
  the age of each held sample, so a target is compared with a prediction at the time it was
  *measured* and a sample held over several grid rows counts once.
* ``"smoothed"``: v_x, v_y from the offline SLAM + IMU smoother (:mod:`festgp.logs.smoother`, at
  the IMU's rate, on every row) and r from the IMU, every row fresh (age 0): for learning, where
  raw SLAM's noise would sit in both the targets and the inputs. The pose is SLAM's, held.
* ``"ground_truth"``: the simulator's true state (age 0).

Steering (:data:`SteeringSource`): ``"measured"``, the rack potentiometer's bicycle angle
(nominal Ackermann table), ramped linearly between grid samples; ``"command"``, the commanded
angle, held. Measured steering already contains the actuator's dead time and lag; the commanded
one does not. Acceleration: the logged ``acceleration`` command (net of drag, as the model takes
it).
"""

from __future__ import annotations

import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from festgp.errors import LogFileError
from festgp.logs import topics as T
from festgp.logs.dataset import load_dataset
from festgp.logs.logmap import LogMap
from festgp.logs.smoother import smooth_log
from festgp.track import load_track
from festgp.track.laps import lap_index

Reference = Literal["slam", "smoothed", "ground_truth"]
"""Where a log's velocity states come from (module docstring)."""
REFERENCES: tuple[str, ...] = typing.get_args(Reference)
SteeringSource = Literal["measured", "command"]
"""Which logged steering angle is the model's input (module docstring)."""
STEERING_SOURCES: tuple[str, ...] = typing.get_args(SteeringSource)
CHANNELS = ("vx", "vy", "r")
"""Columns of :attr:`LogArrays.v`, with units m/s, m/s, rad/s."""


@dataclass(frozen=True)
class LogArrays:
    """One log on a uniform grid at ``rate_hz``; N rows, SI units (see the module docstring)."""

    name: str
    rate_hz: float
    t: np.ndarray
    """(N,) time, s."""
    v: np.ndarray
    """(N, 3) measured v_x (m/s), v_y (m/s), r (rad/s)."""
    steer_rad: np.ndarray
    """(N,) steering angle in the model's input space (before ``params.steering``), rad."""
    accel_mps2: np.ndarray
    """(N,) longitudinal acceleration input, m/s^2."""
    lap: np.ndarray
    """(N,) integer lap index."""
    valid: np.ndarray | None = None
    """(N,) bool; None: all rows valid."""
    age_s: np.ndarray | None = None
    """(N, 3) age of the held measurement per channel, s; None: every row is fresh."""
    ramp_steering: bool = True
    """Steering linear between samples (True) or held over each step (False)."""
    reference: str | None = None
    """The :data:`Reference` ``v`` comes from (None: not read from a log)."""
    xy: np.ndarray | None = None
    """(N, 2) position in the map frame, m (None: not logged)."""
    psi: np.ndarray | None = None
    """(N,) yaw, rad."""
    pose_age_s: np.ndarray | None = None
    """(N,) age of the held pose, s; None: every row is fresh."""
    steer_rate_radps: np.ndarray | None = None
    """(N,) commanded steering rate, rad/s."""
    steer_true_rad: np.ndarray | None = None
    """(N,) true bicycle steering angle at the wheels (simulator runs only), rad."""


def dataset_laps(ds, track=None, lap_s: float = 25.0) -> np.ndarray:
    """Lap index (N,) of a :class:`~festgp.logs.LogDataset`'s rows (:func:`festgp.track.laps.
    lap_index` on the true or, on a car log, the SLAM position).

    ``track``: a :class:`~festgp.track.Track` or a name/file for ``load_track``; default: the
    ``track`` recorded in the bag's run metadata, if it loads and is closed. Otherwise
    consecutive segments of ``lap_s`` seconds.
    """
    if track is None:
        track = (ds.meta.get("run") or {}).get("track") if isinstance(ds.meta, dict) else None
    if isinstance(track, str):
        try:
            track = load_track(track)
        except Exception:  # an unknown name or a moved file: fall back to time segments
            track = None
    if track is None or not track.closed:
        return lap_index(ds.t, None, None, lap_s)
    xy = np.column_stack([ds.gt("X"), ds.gt("Y")]) if ds.gt_state is not None else ds.slam_xy
    return lap_index(ds.t, xy, track, lap_s)


def from_dataset(
    ds,
    *,
    reference: Reference = "slam",
    steering: SteeringSource = "measured",
    laps: np.ndarray | None = None,
    track=None,
    lap_s: float = 25.0,
) -> LogArrays:
    """:class:`LogArrays` from a :class:`~festgp.logs.LogDataset` (see the module docstring).

    ``laps``: a lap index per row; default :func:`dataset_laps` (``track``, ``lap_s``).

    Raises:
        ValueError: an unknown ``reference`` or ``steering``, or ``laps`` of the wrong shape.
        LogFileError: the log lacks a topic the choice needs.
    """
    if reference not in REFERENCES:
        raise ValueError(f"unknown reference {reference!r}; use one of {REFERENCES}")
    if steering not in STEERING_SOURCES:
        raise ValueError(f"unknown steering {steering!r}; use one of {STEERING_SOURCES}")
    if ds.cmd is None:
        raise LogFileError(ds.path, f"no {T.COMMAND} loaded (the acceleration input)")
    n = len(ds)
    xy = psi = pose_age = None
    if reference == "ground_truth":
        if ds.gt_state is None:
            raise LogFileError(ds.path, f"no {T.GT_STATE} (a car log): use reference='slam'")
        v = np.column_stack([ds.gt("vx"), ds.gt("vy"), ds.gt("r")])
        xy, psi = np.column_stack([ds.gt("X"), ds.gt("Y")]), ds.gt("psi")
        age = None
    else:
        if ds.slam_v is None or ds.imu_r is None:
            raise LogFileError(ds.path, f"reference={reference!r} needs {T.SLAM_ODOM} and {T.IMU}")
        xy, psi, pose_age = ds.slam_xy, ds.slam_yaw, np.asarray(ds.age[T.SLAM_ODOM])
        if reference == "smoothed":
            if ds.imu_a is None:
                raise LogFileError(ds.path, "reference='smoothed' needs the IMU accelerations")
            v = np.column_stack([smooth_log(ds)[0], ds.imu_r])
            age = None
        else:
            v = np.column_stack([ds.slam_v[:, 0], ds.slam_v[:, 1], ds.imu_r])
            a_slam, a_imu = np.asarray(ds.age[T.SLAM_ODOM]), np.asarray(ds.age[T.IMU])
            age = np.column_stack([a_slam, a_slam, a_imu])
    if steering == "measured":
        if ds.steer_rad is None:
            raise LogFileError(ds.path, f"steering='measured' needs {T.STEERING}")
        steer = ds.steer_rad
    else:
        if "steering_angle" not in ds.cmd_fields:
            raise LogFileError(ds.path, "steering='command' needs command.steering_angle")
        steer = ds.cmd[:, ds.cmd_fields.index("steering_angle")]
    laps = dataset_laps(ds, track, lap_s) if laps is None else np.asarray(laps, dtype=int)
    if laps.shape != (n,):
        raise ValueError(f"laps must have shape ({n},), got {laps.shape}")
    has_gt = ds.gt_state is not None and "delta" in ds.gt_fields
    return LogArrays(
        name=str(ds.path),
        rate_hz=float(ds.rate_hz),
        t=np.asarray(ds.t, dtype=float),
        v=np.asarray(v, dtype=float),
        steer_rad=np.asarray(steer, dtype=float),
        accel_mps2=np.asarray(ds.cmd[:, ds.cmd_fields.index("acceleration")], dtype=float),
        lap=laps,
        valid=np.asarray(ds.valid, dtype=bool),
        age_s=age,
        ramp_steering=steering == "measured",
        reference=reference,
        xy=None if xy is None else np.asarray(xy, dtype=float),
        psi=None if psi is None else np.asarray(psi, dtype=float),
        pose_age_s=pose_age,
        steer_rate_radps=(
            np.asarray(ds.cmd[:, ds.cmd_fields.index("steering_rate")], dtype=float)
            if "steering_rate" in ds.cmd_fields
            else None
        ),
        steer_true_rad=np.asarray(ds.gt("delta"), dtype=float) if has_gt else None,
    )


def read_logs(
    bags: Sequence[str | Path],
    rate_hz: float,
    *,
    reference: Reference = "slam",
    steering: SteeringSource = "measured",
    track=None,
    lap_s: float = 25.0,
    logmap: LogMap | None = None,
) -> list[LogArrays]:
    """:func:`from_dataset` of each bag folder read at ``rate_hz`` (:func:`~festgp.logs.
    load_dataset`); ``logmap``: where the channels are in logs festgp did not write."""
    return [
        from_dataset(
            load_dataset(b, rate_hz, logmap=logmap),
            reference=reference,
            steering=steering,
            track=track,
            lap_s=lap_s,
        )
        for b in bags
    ]
