"""What a log holds and what festgp can learn from it (``festgp logs inspect`` / ``check``).

:func:`inspect_log`: per topic the type, message count, rate, duration and time gaps (a gap is a
step between log times over :data:`GAP_FACTOR` times the topic's median period), and a
:class:`~festgp.logs.logmap.LogMap` proposed for the channels it recognises: festgp's own layout
(:func:`~festgp.logs.logmap.default_map`) where a topic has festgp's name, type and element
names; otherwise by message type (``nav_msgs/Odometry``, ``sensor_msgs/Imu``,
``ackermann_msgs/AckermannDrive[Stamped]``, ``sensor_msgs/JointState`` by element names) and, in
tables, by column name (unit suffixes such as ``_deg``, ``_kmh``, ``_rpm`` give the unit).

:func:`check_log`: which channels of a map the log has, the dataset's excitation (speed, steering
and lateral acceleration ranges, both turn directions) and, from them, which fit parameters
(:data:`FIT_NEEDS`) are identifiable and what the GP training and the validation can use. The
excitation thresholds (:data:`EXCITATION`) are rules of thumb, not guarantees.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from festgp.errors import LogFileError
from festgp.logs import logmap as M
from festgp.logs import topics as T
from festgp.logs.dataset import load_dataset
from festgp.logs.readers import LogSource, open_log

GAP_FACTOR = 3.0
EXCITATION = {
    "min_speed_mps": 3.0,
    "steer_range_rad": math.radians(2.0),
    "lat_accel_mps2": 2.0,
    "limit_lat_accel_mps2": 10.0,
}
"""Rules of thumb for :func:`check_log`: speed driven, steering range, lateral acceleration for
the cornering stiffnesses and near the grip limit for the tyre peaks."""
STEERING = ("steering.angle|steering.rack",)
MOTION = ("slam.vx", "slam.vy", "imu.r", "command.acceleration")
FIT_NEEDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "yaw_inertia": ((*MOTION, *STEERING), ("speed", "steer_range")),
    "cornering_stiffness_front": ((*MOTION, *STEERING), ("speed", "lat_accel")),
    "cornering_stiffness_rear": ((*MOTION, *STEERING), ("speed", "lat_accel")),
    "tyre_peak_front": ((*MOTION, *STEERING), ("speed", "limit")),
    "tyre_peak_rear": ((*MOTION, *STEERING), ("speed", "limit")),
    "steering_offset": ((*MOTION, *STEERING), ("speed", "both_turns")),
    "steering_gain": ((*MOTION, *STEERING), ("speed", "steer_range")),
}
"""Fit parameter (:data:`festgp.sysid.params.PARAMETERS`) -> (channels, excitation) it needs;
``a|b``: either channel."""
USES = {
    "gp train (reference slam)": (*MOTION, *STEERING),
    "gp train / fit (reference smoothed)": (*MOTION, *STEERING, "imu.ax", "imu.ay"),
    "validate": (*MOTION, "command.steering_angle"),
    "reference ground_truth": ("ground_truth",),
}
"""What else reads the log, and the channels it needs."""


@dataclass(frozen=True)
class TopicStats:
    """One topic of a log: type, count, median rate, duration, gaps (log time)."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float
    duration_s: float
    max_gap_s: float
    gaps: int


@dataclass
class Inspection:
    """:func:`inspect_log`: the topics, the proposed map and what it did not recognise."""

    path: str
    kind: str
    topics: list[TopicStats]
    proposed: M.LogMap
    unrecognised: tuple[str, ...]
    is_default: bool

    def table(self) -> str:
        head = f"{self.path} ({self.kind})\n"
        rows = [
            f"  {s.topic:32s} {s.msgtype:42s} {s.count:7d} msgs {s.rate_hz:8.2f} Hz "
            f"{s.duration_s:8.2f} s  max gap {s.max_gap_s:.3f} s ({s.gaps} gaps)"
            for s in self.topics
        ]
        tail = [
            "proposed map: festgp's own layout"
            if self.is_default
            else f"proposed map: {len(self.proposed.channels)} channels recognised"
        ]
        if self.unrecognised:
            tail.append("not recognised (fill in by hand): " + ", ".join(self.unrecognised))
        return head + "\n".join(rows + tail)


def _stats(topic: str, msgtype: str, times_ns: np.ndarray) -> TopicStats:
    t = np.sort(np.asarray(times_ns, dtype=np.int64)) / 1e9
    n = int(t.size)
    if n < 2:
        return TopicStats(topic, msgtype, n, 0.0, 0.0, 0.0, 0)
    d = np.diff(t)
    med = float(np.median(d))
    rate = 1.0 / med if med > 0 else math.inf
    gaps = int(np.count_nonzero(d > GAP_FACTOR * med)) if med > 0 else 0
    return TopicStats(topic, msgtype, n, rate, float(t[-1] - t[0]), float(d.max()), gaps)


def _first(src: LogSource, topic: str):
    for _, _, msg in src.messages([topic]):
        return msg
    return None


def _names(msg) -> tuple[str, ...]:
    return tuple(getattr(msg, "name", ()) or ())


_IMU = {
    "imu.r": "angular_velocity.z",
    "imu.ax": "linear_acceleration.x",
    "imu.ay": "linear_acceleration.y",
}
_ACKERMANN = {
    "command.acceleration": "acceleration",
    "command.steering_angle": "steering_angle",
    "command.steering_rate": "steering_angle_velocity",
}
_JOINTS = {
    "wheels": {f"wheels.{w}": ("velocity", w) for w in T.WHEEL_NAMES},
    "steering": {
        "steering.rack": ("position", "rack"),
        "steering.angle": ("position", "bicycle_angle"),
    },
    "command": {f"command.{n}": ("position", n) for n in T.COMMAND_FIELDS},
}
_COLUMNS = {
    "slam.x": ("x", "pos_x", "position_x"),
    "slam.y": ("y", "pos_y", "position_y"),
    "slam.yaw": ("yaw", "psi", "heading"),
    "slam.vx": ("vx", "v_x", "speed_x"),
    "slam.vy": ("vy", "v_y", "speed_y"),
    "slam.r": ("slam_r",),
    "imu.r": ("r", "yaw_rate", "gyro_z", "imu_r"),
    "imu.ax": ("ax", "a_x", "acc_x"),
    "imu.ay": ("ay", "a_y", "acc_y"),
    "wheels.fl": ("omega_fl", "wheel_fl", "w_fl"),
    "wheels.fr": ("omega_fr", "wheel_fr", "w_fr"),
    "wheels.rl": ("omega_rl", "wheel_rl", "w_rl"),
    "wheels.rr": ("omega_rr", "wheel_rr", "w_rr"),
    "steering.rack": ("rack",),
    "steering.angle": ("delta", "steer", "steering_angle", "bicycle_angle"),
    "command.acceleration": ("a_cmd", "accel_cmd", "acceleration", "accel"),
    "command.steering_rate": ("ddelta_cmd", "steering_rate", "steer_rate_cmd"),
    "command.steering_angle": ("delta_cmd", "steer_cmd", "steering_angle_cmd"),
    "command.rack": ("rack_cmd",),
}
_SUFFIX_UNITS = {
    "deg": "deg",
    "rad": "rad",
    "kmh": "km/h",
    "mps": "m/s",
    "degps": "deg/s",
    "radps": "rad/s",
    "rpm": "rpm",
    "mm": "mm",
    "m": "m",
    "mps2": "m/s^2",
    "g": "g",
}


def _si_unit(name: str) -> str:
    q = M.CHANNELS[name].quantity
    return M.QUATERNION if q == "orientation" else M.units_for(q)[0]


def _entry(name: str, topic: str, path: str, unit: str | None = None) -> M.ChannelMap:
    spec = M.CHANNELS[name]
    return M.ChannelMap(topic, path, unit or _si_unit(name), optional=not spec.required)


def _propose_table(columns) -> dict[str, M.ChannelMap]:
    out: dict[str, M.ChannelMap] = {}
    for name, aliases in _COLUMNS.items():
        allowed = M.units_for(M.CHANNELS[name].quantity)
        for col in columns:
            base, suffix = col.lower(), None
            for a in aliases:
                if base == a:
                    break
                if base.startswith(a + "_") and base[len(a) + 1 :] in _SUFFIX_UNITS:
                    suffix = base[len(a) + 1 :]
                    break
            else:
                continue
            unit = _SUFFIX_UNITS.get(suffix) if suffix else None
            if unit is not None and unit not in allowed:
                continue
            if unit is None and name == "slam.yaw":
                unit = "rad"
            out[name] = _entry(name, M.TABLE_TOPIC, col, unit)
            break
    return out


def _propose_bag(src: LogSource) -> dict[str, M.ChannelMap]:
    out: dict[str, M.ChannelMap] = {}
    default = M.default_map()
    firsts: dict[str, object] = {}

    def first(topic):
        if topic not in firsts:
            firsts[topic] = _first(src, topic)
        return firsts[topic]

    # festgp's own layout: the default topic, type and (for JointState) element names
    for name, c in default.channels.items():
        info = src.topics.get(c.topic)
        if info is None or info.msgtype != T.TOPICS[c.topic].msgtype:
            continue
        key = c.field.rsplit("[", 1)[1][:-1] if c.field.endswith("]") else None
        if key is not None and key not in _names(first(c.topic)):
            continue
        out[name] = c
    truth = re.compile(r"truth|ground|/gt\b|sim", re.I)
    for topic, info in sorted(src.topics.items()):
        t = info.msgtype
        if t == "nav_msgs/msg/Odometry" and not truth.search(topic):
            for name, path in M.ODOMETRY_FIELDS.items():
                out.setdefault(name, _entry(name, topic, path))
        elif t == "sensor_msgs/msg/Imu":
            for name, path in _IMU.items():
                out.setdefault(name, _entry(name, topic, path))
        elif t in ("ackermann_msgs/msg/AckermannDriveStamped", "ackermann_msgs/msg/AckermannDrive"):
            prefix = "drive." if t.endswith("Stamped") else ""
            for name, path in _ACKERMANN.items():
                out.setdefault(name, _entry(name, topic, prefix + path))
        elif t == "sensor_msgs/msg/JointState" and not truth.search(topic):
            names = _names(first(topic))
            for group in _JOINTS.values():
                for name, (attr, key) in group.items():
                    if key in names:
                        out.setdefault(name, _entry(name, topic, f"{attr}[{key}]"))
    return {k: out[k] for k in M.CHANNELS if k in out}


def _ground_truth(src: LogSource) -> str | None:
    if T.GT_STATE in src.topics:
        return T.GT_STATE
    for topic, info in sorted(src.topics.items()):
        if info.msgtype == "sensor_msgs/msg/JointState":
            names = _names(_first(src, topic))
            if all(f in names for f in T.GT_STATE_FIELDS):
                return topic
    return None


def _time_column(table) -> tuple[str | None, str]:
    """The time column of a table and its unit (by a suffix ``_s``, ``_ms``, ``_us``, ``_ns``)."""
    for col in table:
        m = re.fullmatch(r"(t|time|timestamp|stamp)(?:_(s|ms|us|ns))?", col.lower())
        if m:
            return col, m.group(2) or "s"
    return None, "s"


def inspect_log(path: str | Path, msg_dir: Path | None = None) -> Inspection:
    """Topics, rates, durations, gaps and a proposed map (module docstring)."""
    path = Path(path)
    with open_log(path, msg_dir) as src:
        unit = "s"
        if src.table is not None:
            col, unit = _time_column(src.table)
            scale = 1e9 * M.TIME_UNITS[unit]
            times = np.round(src.table[col] * scale) if col else np.zeros(0)
            stats = [_stats(M.TABLE_TOPIC, src.kind, times)]
            channels = _propose_table([c for c in src.table if c != col])
            gt = None
        else:
            col = None
            times = src.raw_times()
            stats = [
                _stats(topic, info.msgtype, times.get(topic, np.zeros(0)))
                for topic, info in sorted(src.topics.items())
            ]
            channels = _propose_bag(src)
            gt = _ground_truth(src)
        kind = src.kind
    proposed = M.LogMap(
        channels=channels,
        ground_truth=gt,
        msg_dir=msg_dir,
        time_column=col,
        time_unit=unit,
        source=str(path),
    )
    unrecognised = tuple(k for k in M.CHANNELS if k not in channels)
    default = M.default_map()
    is_default = channels == dict(default.channels) and gt == default.ground_truth
    return Inspection(str(path), kind, stats, proposed, unrecognised, is_default)


# ---- check -----------------------------------------------------------------------------------


@dataclass
class Check:
    """:func:`check_log`: channels present, excitation, what festgp can learn and what not."""

    path: str
    present: dict[str, str]
    """Channel -> where it was read from."""
    missing: tuple[str, ...]
    excitation: dict[str, float] = field(default_factory=dict)
    parameters: dict[str, str] = field(default_factory=dict)
    """Fit parameter -> ``identifiable`` or why not."""
    uses: dict[str, str] = field(default_factory=dict)
    rows: int = 0
    duration_s: float = 0.0
    error: str | None = None

    def identifiable(self) -> tuple[str, ...]:
        return tuple(k for k, v in self.parameters.items() if v == "identifiable")

    def table(self) -> str:
        lines = [f"{self.path}: {self.rows} rows, {self.duration_s:.1f} s"]
        if self.error:
            lines.append(f"  cannot read the dataset: {self.error}")
        lines.append("channels:")
        lines += [f"  {k:24s} {v}" for k, v in self.present.items()]
        if self.missing:
            lines.append("missing: " + ", ".join(self.missing))
        if self.excitation:
            lines.append(
                "excitation: " + ", ".join(f"{k} {v:.3g}" for k, v in self.excitation.items())
            )
        lines.append("fit parameters:")
        lines += [f"  {k:28s} {v}" for k, v in self.parameters.items()]
        lines.append("other uses:")
        lines += [f"  {k:36s} {v}" for k, v in self.uses.items()]
        return "\n".join(lines)


def _has(channel: str, present) -> bool:
    return any(c in present for c in channel.split("|"))


def _excitation(ds) -> dict[str, float]:
    ok = np.asarray(ds.valid, bool)
    vx, r = ds.slam_v[ok, 0], ds.imu_r[ok]
    moving = vx > EXCITATION["min_speed_mps"]
    out = {"max_speed_mps": float(np.max(vx)) if vx.size else 0.0}
    if ds.steer_rad is not None:
        steer = ds.steer_rad[ok][moving]
        out["steer_range_rad"] = float(np.ptp(steer)) if steer.size else 0.0
    lat = np.abs(vx * r)[moving]
    out["max_lat_accel_mps2"] = float(lat.max()) if lat.size else 0.0
    rm = r[moving]
    out["left_right_turns"] = float(min(np.sum(rm > 0.05), np.sum(rm < -0.05)))
    return out


def _excited(need: str, ex: dict[str, float]) -> str | None:
    """None when the excitation ``need`` is there, else why not."""
    if need == "speed":
        if ex.get("max_speed_mps", 0.0) <= EXCITATION["min_speed_mps"]:
            return f"never faster than {EXCITATION['min_speed_mps']:g} m/s"
    elif need == "steer_range":
        got = ex.get("steer_range_rad", 0.0)
        if got < EXCITATION["steer_range_rad"]:
            return f"steering range {math.degrees(got):.2g} deg < 2 deg"
    elif need == "lat_accel":
        if ex.get("max_lat_accel_mps2", 0.0) < EXCITATION["lat_accel_mps2"]:
            return f"lateral acceleration below {EXCITATION['lat_accel_mps2']:g} m/s^2"
    elif need == "limit":
        if ex.get("max_lat_accel_mps2", 0.0) < EXCITATION["limit_lat_accel_mps2"]:
            return (
                f"never near the grip limit (|v_x r| < {EXCITATION['limit_lat_accel_mps2']:g} "
                "m/s^2)"
            )
    elif need == "both_turns" and ex.get("left_right_turns", 0.0) < 1:
        return "turns one way only"
    return None


def check_log(path: str | Path, logmap: M.LogMap, rate_hz: float = 20.0) -> Check:
    """Channels, excitation and what festgp can learn from the log (module docstring).

    Raises:
        LogMapError: a required channel's topic or field is not in the log.
    """
    path = Path(path)
    ds = None
    error = None
    try:
        ds = load_dataset(path, rate_hz, logmap=logmap)
    except LogFileError as exc:
        if isinstance(exc, M.LogMapError):
            raise
        error = str(exc)
    if ds is not None:
        present = dict(ds.sources)
        missing = ds.missing
        if ds.gt_state is not None:
            present["ground_truth"] = logmap.ground_truth or ""
        ex = _excitation(ds)
        rows, dur = len(ds), float(ds.t[-1] - ds.t[0])
    else:
        present, missing, ex, rows, dur = {}, tuple(logmap.channels), {}, 0, 0.0
    params = {}
    for name, (channels, needs) in FIT_NEEDS.items():
        lack = [c for c in channels if not _has(c, present)]
        if lack:
            params[name] = "not identifiable: no " + ", ".join(lack)
            continue
        why = [w for w in (_excited(n, ex) for n in needs) if w]
        params[name] = "identifiable" if not why else "weakly identifiable: " + "; ".join(why)
    uses = {}
    for name, channels in USES.items():
        lack = [c for c in channels if not _has(c, present)]
        uses[name] = "yes" if not lack else "no: needs " + ", ".join(lack)
    return Check(str(path), present, tuple(missing), ex, params, uses, rows, dur, error)
