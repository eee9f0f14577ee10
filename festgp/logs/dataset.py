"""Turn a run bag into time-aligned numpy arrays for system identification and GP training.

Time base: a uniform grid ``t`` at ``rate_hz`` on whole multiples of the period (in integer
nanoseconds, so ``t`` is reproducible), over the span where every loaded topic has data: from the
latest first sample to the earliest last sample.

Alignment (``align="stamp"``, the default): every grid time takes, per topic, the latest sample
whose ``header.stamp`` is <= t (zero-order hold, no look-ahead), i.e. the value physically valid
at t. ``/slam/odom`` is stamped at measurement time and logged its latency later
(:data:`~festgp.logs.topics.SLAM_LATENCY_S`), so by stamp the pose at t is the one *measured* at
or before t, although the car only *knew* it at t + latency. With
``align="log_time"`` the hold uses the bag's log (arrival) time instead: what a causal controller
had at t. Ground truth (``/ground_truth/state``) is linearly interpolated between the samples
around t (``psi`` unwrapped first, so a +-pi wrap is not smeared).

A log festgp did not write (other topics, message types, units, frames; ROS 1 bags; CSV or
Parquet tables) is read through a log map (``logmap=``, :mod:`festgp.logs.logmap`) into the same
per-topic series (:func:`festgp.logs.readers.read_series`); the alignment below is the same.

Robustness:

* A sample (message) with any NaN/inf in the values used is dropped before alignment, so the
  hold keeps the previous finite sample; ``LogDataset.dropped[topic]`` counts them. The arrays
  therefore hold no NaN.
* A gap: where the held sample is older than the topic's gap threshold (``gap_factor`` times its
  median sample period, or ``max_gap_s``), ``channel_valid[topic]`` is False at that row; for ground
  truth, where the two samples around t are further apart than the threshold. ``valid`` is the AND
  over the loaded topics. Rows are kept (the grid stays uniform); mask them out yourself.
* A missing, unfinalised or corrupt bag (including one whose files no longer match the
  checksums its ``festgp_run.json`` recorded), a missing required topic, a topic of the wrong
  type or a message lacking a named element, and fewer than ``min_rows`` rows raise
  :class:`LogFileError` naming the bag and, where one is to blame, the topic.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from festgp.errors import LogFileError
from festgp.logs import topics as T
from festgp.logs.bag import (
    bag_topics,
    quaternion_to_yaw,
    read_messages,
    read_run_metadata,
    verify_bag,
)
from festgp.logs.logmap import LogMap
from festgp.logs.readers import Series, read_series

DATASET_TOPICS = (T.SLAM_ODOM, T.IMU, T.WHEEL_SPEEDS, T.STEERING, T.COMMAND)
"""Topics :func:`load_dataset` requires by default: what the real car records."""
OPTIONAL_TOPICS = (T.GT_STATE,)
"""Topics loaded when present (simulator runs only) and skipped otherwise."""
ANGLE_FIELDS = frozenset({"psi"})
"""Ground-truth fields unwrapped before interpolation."""

_NS = 1_000_000_000
_NPZ_FORMAT = "festgp_logdataset/1"


def _by_name(path, topic, i, msg, attr: str, wanted: Sequence[str], cache: dict):
    names = tuple(msg.name)
    idx = cache.get(names)
    if idx is None:
        pos = {n: k for k, n in enumerate(names)}
        missing = [n for n in wanted if n not in pos]
        if missing:
            raise LogFileError(
                path, f"message {i} has joints {list(names)}, lacks {missing}", field=topic
            )
        idx = cache[names] = np.array([pos[n] for n in wanted], dtype=np.intp)
    arr = np.asarray(getattr(msg, attr), dtype=np.float64)
    if arr.shape[0] != len(names):
        raise LogFileError(
            path,
            f"message {i} has {len(names)} names but {arr.shape[0]} {attr} values",
            field=topic,
        )
    return arr[idx]


def _decode(path: Path, topic: str, msgs: list[tuple[int, Any]]) -> Series:
    n = len(msgs)
    log_ns = np.fromiter((lt for lt, _ in msgs), dtype=np.int64, count=n)
    stamp_ns = np.fromiter(
        (int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec) for _, m in msgs),
        dtype=np.int64,
        count=n,
    )
    cache: dict = {}
    if topic == T.SLAM_ODOM:
        names: tuple[str, ...] = ("x", "y", "yaw", "vx", "vy", "r")
        raw = np.array(
            [
                (
                    p.position.x,
                    p.position.y,
                    p.orientation.x,
                    p.orientation.y,
                    p.orientation.z,
                    p.orientation.w,
                    tw.linear.x,
                    tw.linear.y,
                    tw.angular.z,
                )
                for _, m in msgs
                for p, tw in [(m.pose.pose, m.twist.twist)]
            ],
            dtype=np.float64,
        ).reshape(n, 9)
        yaw = quaternion_to_yaw(raw[:, 2], raw[:, 3], raw[:, 4], raw[:, 5])
        values = np.column_stack([raw[:, 0], raw[:, 1], yaw, raw[:, 6:9]])
    elif topic == T.IMU:
        names = ("r", "ax", "ay")
        values = np.array(
            [
                (m.angular_velocity.z, m.linear_acceleration.x, m.linear_acceleration.y)
                for _, m in msgs
            ],
            dtype=np.float64,
        ).reshape(n, 3)
    elif topic in (T.WHEEL_SPEEDS, T.STEERING, T.COMMAND):
        attr, names = {
            T.WHEEL_SPEEDS: ("velocity", T.WHEEL_NAMES),
            T.STEERING: ("position", T.STEERING_JOINTS),
            T.COMMAND: ("position", T.COMMAND_FIELDS),
        }[topic]
        values = np.array(
            [_by_name(path, topic, i, m, attr, names, cache) for i, (_, m) in enumerate(msgs)],
            dtype=np.float64,
        ).reshape(n, len(names))
    elif topic == T.GT_STATE:
        names = tuple(msgs[0][1].name) if msgs else T.GT_STATE_FIELDS
        missing = [f for f in T.GT_STATE_FIELDS if f not in names]
        if missing:
            raise LogFileError(path, f"state lacks fields {missing} (has {list(names)})", topic)
        rows = [
            _by_name(path, topic, i, m, "position", names, cache) for i, (_, m) in enumerate(msgs)
        ]
        values = np.array(rows, dtype=np.float64).reshape(n, len(names))
    else:  # pragma: no cover - guarded by load_dataset
        raise ValueError(f"no decoder for topic {topic}")
    return Series(stamp_ns, log_ns, values, names)


@dataclass
class LogDataset:
    """One run, time-aligned. N rows on a uniform grid; see the module doc for the semantics.

    Per-topic dicts (``channel_valid``, ``age``, ``dropped``, ``counts``, ``gap_s``) are keyed by
    topic name. Arrays of topics that were not loaded are None.
    """

    path: str
    rate_hz: float
    align: str
    t: np.ndarray
    """(N,) grid time, s (the bag's clock: simulated time for simulator runs)."""
    stamp_ns: np.ndarray
    """(N,) the same grid in integer ns."""
    topics: tuple[str, ...]
    """The topics loaded."""
    valid: np.ndarray
    """(N,) bool: every loaded topic is within its gap threshold."""
    channel_valid: dict[str, np.ndarray]
    age: dict[str, np.ndarray]
    """(N,) s: t minus the time (stamp or log time, per ``align``) of the sample held."""
    dropped: dict[str, int]
    """Samples dropped for NaN/inf values, per topic."""
    counts: dict[str, int]
    """Messages read, per topic (before dropping)."""
    gap_s: dict[str, float]
    """Gap threshold used, per topic (s)."""
    meta: dict = field(default_factory=dict)
    """``festgp_run.json`` of the bag ({} if it has none)."""
    slam_xy: np.ndarray | None = None
    """(N, 2) SLAM position in map, m."""
    slam_yaw: np.ndarray | None = None
    """(N,) SLAM yaw, rad, in [-pi, pi]."""
    slam_v: np.ndarray | None = None
    """(N, 3) SLAM body velocity (vx m/s, vy m/s, r rad/s)."""
    imu_r: np.ndarray | None = None
    """(N,) IMU yaw rate, rad/s."""
    imu_a: np.ndarray | None = None
    """(N, 2) IMU (ax, ay), m/s^2."""
    wheel_omega: np.ndarray | None = None
    """(N, 4) wheel speeds (fl, fr, rl, rr), rad/s."""
    rack_m: np.ndarray | None = None
    """(N,) rack travel, m."""
    steer_rad: np.ndarray | None = None
    """(N,) bicycle steering angle derived from the rack, rad."""
    cmd: np.ndarray | None = None
    """(N, 4) commands in ``cmd_fields`` order (m/s^2, rad/s, rad, m)."""
    cmd_fields: tuple[str, ...] = T.COMMAND_FIELDS
    gt_state: np.ndarray | None = None
    """(N, k) ground-truth state, linearly interpolated, columns ``gt_fields``."""
    gt_fields: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()
    """Optional channels of the log map that the log lacks (their arrays are None or NaN)."""
    sources: dict[str, str] = field(default_factory=dict)
    """Channel -> ``topic field [unit]`` it was read from (empty: festgp's own layout)."""
    logmap: LogMap | None = None
    """The log map it was read through (None: festgp's own layout); a re-read at another rate
    (:func:`festgp.logs.smoother.smooth_log`) uses it too."""

    ARRAYS = (
        "slam_xy",
        "slam_yaw",
        "slam_v",
        "imu_r",
        "imu_a",
        "wheel_omega",
        "rack_m",
        "steer_rad",
        "cmd",
        "gt_state",
    )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def fresh(self, topic: str) -> np.ndarray:
        """(N,) bool: a new sample of ``topic`` arrived within the last grid period (its age is
        below ``1 / rate_hz``), i.e. the row holds a measurement, not a repeat."""
        return np.asarray(self.age[topic], float) < 1.0 / self.rate_hz - 1e-9

    def gt(self, name: str) -> np.ndarray:
        """One ground-truth column by field name."""
        if self.gt_state is None:
            raise KeyError(f"{self.path}: no ground truth loaded")
        return self.gt_state[:, self.gt_fields.index(name)]

    def to_npz(self, path: str | Path) -> Path:
        """Save as a compressed ``.npz`` (no pickles); :meth:`from_npz` reads it back."""
        path = Path(path)
        arrays = {"t": self.t, "stamp_ns": self.stamp_ns, "valid": self.valid}
        arrays["channel_valid"] = np.stack([self.channel_valid[k] for k in self.topics], axis=1)
        arrays["age"] = np.stack([self.age[k] for k in self.topics], axis=1)
        for name in self.ARRAYS:
            value = getattr(self, name)
            if value is not None:
                arrays[name] = value
        info = {
            "format": _NPZ_FORMAT,
            "path": self.path,
            "rate_hz": self.rate_hz,
            "align": self.align,
            "topics": list(self.topics),
            "dropped": self.dropped,
            "counts": self.counts,
            "gap_s": self.gap_s,
            "meta": self.meta,
            "cmd_fields": list(self.cmd_fields),
            "gt_fields": list(self.gt_fields),
            "missing": list(self.missing),
            "sources": self.sources,
        }
        arrays["info_json"] = np.array(json.dumps(info))
        np.savez_compressed(path, **arrays)
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def from_npz(cls, path: str | Path) -> LogDataset:
        """Load what :meth:`to_npz` saved."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                info = json.loads(str(z["info_json"]))
                if info.get("format") != _NPZ_FORMAT:
                    raise ValueError(f"format {info.get('format')!r} is not {_NPZ_FORMAT}")
                topics = tuple(info["topics"])
                cv, age = z["channel_valid"], z["age"]
                arrays = {k: z[k] for k in cls.ARRAYS if k in z.files}
                return cls(
                    path=info["path"],
                    rate_hz=float(info["rate_hz"]),
                    align=info["align"],
                    t=z["t"],
                    stamp_ns=z["stamp_ns"],
                    topics=topics,
                    valid=z["valid"],
                    channel_valid={k: cv[:, i] for i, k in enumerate(topics)},
                    age={k: age[:, i] for i, k in enumerate(topics)},
                    dropped=info["dropped"],
                    counts=info["counts"],
                    gap_s=info["gap_s"],
                    meta=info["meta"],
                    cmd_fields=tuple(info["cmd_fields"]),
                    gt_fields=tuple(info["gt_fields"]),
                    missing=tuple(info.get("missing", ())),
                    sources=dict(info.get("sources", {})),
                    **arrays,
                )
        except (OSError, KeyError, ValueError) as exc:
            raise LogFileError(path, f"not a festgp dataset npz: {exc}") from exc


def _gap_threshold_s(topic: str, key: np.ndarray, max_gap_s, gap_factor: float) -> float:
    if isinstance(max_gap_s, Mapping):
        if topic in max_gap_s:
            return float(max_gap_s[topic])
    elif max_gap_s is not None:
        return float(max_gap_s)
    d = np.diff(np.unique(key))
    return math.inf if d.size == 0 else gap_factor * float(np.median(d)) / _NS


def _legacy_topics(path: Path, topics, optional, verify: bool) -> list[str]:
    """The topics of festgp's own layout to load, checked for presence and type."""
    if verify:
        verify_bag(path)
    present = bag_topics(path)
    for topic in topics:
        if topic not in present or present[topic].count == 0:
            have = ", ".join(sorted(present)) or "none"
            raise LogFileError(
                path, f"required topic {topic} is missing (bag has: {have})", field=topic
            )
    extra = (t for t in optional if t in present and present[t].count > 0)
    load = list(dict.fromkeys([*topics, *extra]))
    for topic in load:
        want = T.TOPICS[topic].msgtype
        if present[topic].msgtype != want:
            raise LogFileError(
                path, f"topic has type {present[topic].msgtype}, expected {want}", field=topic
            )
    return load


def load_dataset(
    path: str | Path,
    rate_hz: float = 20.0,
    topics: Sequence[str] = DATASET_TOPICS,
    *,
    optional: Sequence[str] = OPTIONAL_TOPICS,
    align: str = "stamp",
    gap_factor: float = 3.0,
    max_gap_s: float | Mapping[str, float] | None = None,
    min_rows: int = 10,
    verify: bool = True,
    logmap: LogMap | None = None,
) -> LogDataset:
    """Read a bag into a :class:`LogDataset` on a uniform ``rate_hz`` grid.

    Args:
        path: rosbag2 folder (as :class:`~festgp.logs.bag.BagRecorder` writes it).
        rate_hz: grid rate.
        topics: required topics (subset of ``DATASET_TOPICS + OPTIONAL_TOPICS``).
        optional: topics loaded only when the bag has them.
        align: ``"stamp"`` (hold by header.stamp, default) or ``"log_time"`` (by arrival time).
        gap_factor: gap threshold as a multiple of each topic's median sample period.
        max_gap_s: explicit gap threshold (s), one for all or per topic name (overrides factor).
        min_rows: fewer grid rows than this is an error.
        verify: check the bag files against the checksums in ``festgp_run.json`` first.
        logmap: where the channels are (:mod:`festgp.logs.logmap`), for a log festgp did not
            write (:func:`festgp.logs.readers.read_series`: ROS 1 and 2 bags, CSV, Parquet);
            None: festgp's own layout. With a map, ``topics`` and ``optional`` are the map's.

    Raises:
        LogFileError: missing/corrupt bag, missing or mistyped topic, malformed message,
            no overlap or too few rows.
    """
    path = Path(path)
    known = DATASET_TOPICS + OPTIONAL_TOPICS
    unknown = [t for t in (*topics, *optional) if t not in known]
    if unknown:
        raise ValueError(f"load_dataset cannot decode topics {unknown}; known: {list(known)}")
    if align not in ("stamp", "log_time"):
        raise ValueError(f"align must be 'stamp' or 'log_time', got {align!r}")
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")

    mapped = None
    if logmap is not None:
        mapped = read_series(path, logmap, verify=verify)
        load = list(mapped.series)
    else:
        load = _legacy_topics(path, topics, optional, verify)
        msgs = read_messages(path, load, verify=False)
    series: dict[str, Series] = {}
    dropped: dict[str, int] = {}
    counts: dict[str, int] = {}
    keys: dict[str, np.ndarray] = {}
    for topic in load:
        s = mapped.series[topic] if mapped else _decode(path, topic, msgs.get(topic, []))
        counts[topic] = int(s.values.shape[0])
        finite = np.isfinite(s.values).all(axis=1)
        dropped[topic] = int((~finite).sum())
        s = Series(s.stamp_ns[finite], s.log_ns[finite], s.values[finite], s.names)
        key = s.stamp_ns if (align == "stamp" or topic in OPTIONAL_TOPICS) else s.log_ns
        order = np.argsort(key, kind="stable")
        s = Series(s.stamp_ns[order], s.log_ns[order], s.values[order], s.names)
        keys[topic] = key[order]
        if s.values.shape[0] == 0:
            raise LogFileError(
                path, f"no finite samples ({dropped[topic]} dropped for NaN)", field=topic
            )
        series[topic] = s

    first = {k: int(v[0]) for k, v in keys.items()}
    last = {k: int(v[-1]) for k, v in keys.items()}
    t_start_topic = max(first, key=first.get)
    t_end_topic = min(last, key=last.get)
    start, end = first[t_start_topic], last[t_end_topic]
    step = round(_NS / rate_hz)
    g0 = -(-start // step) * step
    n = 0 if end < g0 else (end - g0) // step + 1
    if n < min_rows:
        raise LogFileError(
            path,
            f"only {n} rows at {rate_hz:g} Hz (min_rows={min_rows}): topics overlap from "
            f"{start / _NS:.3f} s ({t_start_topic} starts last) to {end / _NS:.3f} s "
            f"({t_end_topic} ends first)",
            field=t_end_topic if n else t_start_topic,
        )
    grid = g0 + step * np.arange(n, dtype=np.int64)

    channel_valid: dict[str, np.ndarray] = {}
    age: dict[str, np.ndarray] = {}
    gap_s: dict[str, float] = {}
    held: dict[str, np.ndarray] = {}
    for topic, s in series.items():
        key = keys[topic]
        thr = _gap_threshold_s(topic, key, max_gap_s, gap_factor)
        gap_s[topic] = thr
        i0 = np.searchsorted(key, grid, side="right") - 1
        age[topic] = (grid - key[i0]) / _NS
        if topic == T.GT_STATE:
            i1 = np.minimum(i0 + 1, key.size - 1)
            channel_valid[topic] = (key[i1] - key[i0]) / _NS <= thr
            held[topic] = _interp(grid, key, s.values, s.names)
        else:
            channel_valid[topic] = age[topic] <= thr
            held[topic] = s.values[i0]
    valid = np.logical_and.reduce([channel_valid[k] for k in load])

    ds = LogDataset(
        path=str(path),
        rate_hz=float(rate_hz),
        align=align,
        t=grid / _NS,
        stamp_ns=grid,
        topics=tuple(load),
        valid=valid,
        channel_valid=channel_valid,
        age=age,
        dropped=dropped,
        counts=counts,
        gap_s=gap_s,
        meta=read_run_metadata(path) if (mapped is None or path.is_dir()) else {},
        logmap=logmap,
    )
    if mapped is not None:
        _fill_mapped(ds, held, series, mapped, logmap)
        return ds
    if T.SLAM_ODOM in held:
        v = held[T.SLAM_ODOM]
        ds.slam_xy, ds.slam_yaw, ds.slam_v = v[:, 0:2], v[:, 2], v[:, 3:6]
    if T.IMU in held:
        ds.imu_r, ds.imu_a = held[T.IMU][:, 0], held[T.IMU][:, 1:3]
    if T.WHEEL_SPEEDS in held:
        ds.wheel_omega = held[T.WHEEL_SPEEDS]
    if T.STEERING in held:
        ds.rack_m, ds.steer_rad = held[T.STEERING][:, 0], held[T.STEERING][:, 1]
    if T.COMMAND in held:
        ds.cmd = held[T.COMMAND]
    if T.GT_STATE in held:
        ds.gt_state, ds.gt_fields = held[T.GT_STATE], series[T.GT_STATE].names
    return ds


def _columns(held, series, topic: str, wanted: Sequence[str]) -> np.ndarray | None:
    """Columns ``wanted`` of a held topic (NaN where the log lacks one); None: none present."""
    if topic not in held:
        return None
    names = series[topic].names
    if not any(w in names for w in wanted):
        return None
    v = held[topic]
    return np.column_stack(
        [v[:, names.index(w)] if w in names else np.full(v.shape[0], math.nan) for w in wanted]
    )


def _fill_mapped(ds: LogDataset, held, series, mapped, logmap: LogMap) -> None:
    """The arrays of a log read through a log map; a bicycle angle from the rack if need be."""
    slam = _columns(held, series, T.SLAM_ODOM, ("x", "y", "yaw", "vx", "vy", "r"))
    ds.slam_xy, ds.slam_yaw, ds.slam_v = slam[:, 0:2], slam[:, 2], slam[:, 3:6]
    imu = _columns(held, series, T.IMU, ("r", "ax", "ay"))
    ds.imu_r = imu[:, 0]
    ds.imu_a = _columns(held, series, T.IMU, ("ax", "ay"))
    ds.wheel_omega = _columns(held, series, T.WHEEL_SPEEDS, T.WHEEL_NAMES)
    rack = _columns(held, series, T.STEERING, ("rack",))
    angle = _columns(held, series, T.STEERING, ("angle",))
    ds.rack_m = None if rack is None else rack[:, 0]
    if angle is not None:
        ds.steer_rad = angle[:, 0]
    elif rack is not None:
        from festgp.physics.params import DEFAULT_CAR_FILE, load_car  # lazy: JAX physics

        car = load_car(logmap.car or DEFAULT_CAR_FILE)
        ch = car.params.chassis
        ds.steer_rad = np.asarray(
            car.ackermann.bicycle_angle(ds.rack_m, ch.track_width_m, ch.wheelbase_m), float
        )
        ds.sources["steering.angle"] = f"from steering.rack by the Ackermann table of {car.source}"
    if T.COMMAND in held:
        names = series[T.COMMAND].names
        ds.cmd, ds.cmd_fields = held[T.COMMAND], names
    if T.GT_STATE in held:
        ds.gt_state, ds.gt_fields = held[T.GT_STATE], series[T.GT_STATE].names
    ds.missing = mapped.missing
    ds.sources = {**mapped.sources, **ds.sources}


def _interp(grid: np.ndarray, key: np.ndarray, values: np.ndarray, names) -> np.ndarray:
    """Linear interpolation of every column at ``grid`` (ns), angle columns unwrapped first."""
    base = key[0]
    x = (key - base) / _NS
    xq = (grid - base) / _NS
    out = np.empty((grid.size, values.shape[1]))
    for j, name in enumerate(names):
        col = values[:, j]
        if name in ANGLE_FIELDS:
            wrapped = bool(np.all(np.abs(col) <= math.pi))
            y = np.interp(xq, x, np.unwrap(col))
            out[:, j] = (y + math.pi) % (2 * math.pi) - math.pi if wrapped else y
        else:
            out[:, j] = np.interp(xq, x, col)
    return out
