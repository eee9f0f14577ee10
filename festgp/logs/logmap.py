"""The log map: where each channel the dataset needs lives in a log, in which unit and frame.

A log map is a YAML file (format ``festgp_logmap/1``)::

    format: festgp_logmap/1
    msg_dir: msgs            # optional: folder of .msg files for non-standard message types
    car: vehicle.yaml        # optional: the car whose Ackermann table turns a rack into an angle
    time_column: time_s      # CSV / Parquet logs: the time column (default: t, time, ...)
    time_unit: s             # its unit: s, ms, us or ns
    channels:
      slam.vx: {topic: /state/odom, field: twist.twist.linear.x, unit: km/h}
      steering.angle: {topic: /steer, field: "position[bicycle_angle]", unit: deg, frame: frd}
      wheels.fl: {topic: /wheels, field: "velocity[fl]", unit: rpm, optional: true}
    ground_truth: {topic: /ground_truth/state, optional: true}

Each channel entry holds ``topic`` (a CSV or Parquet log is the one topic :data:`TABLE_TOPIC`),
``field`` (a dotted path into the message; ``[i]`` indexes an array, ``[name]`` the element of
that name in the message's ``name`` list, as in ``sensor_msgs/JointState``; a column of a table),
``unit`` (:data:`UNITS`; ``quaternion`` for an orientation whose yaw is taken), ``scale`` and
``offset`` (SI value = sign * unit factor * (scale * raw + offset)), ``frame`` (``flu``: x
forward, y left, z up, REP 103, the default; ``frd``: y right, z down, which flips the sign of
every lateral, yaw and steering channel), ``time`` (``auto``: ``header.stamp`` where the message
has a header, else the log time; ``header.stamp``; ``log_time``) and ``optional``.

The channels and the dataset columns they fill are :data:`CHANNELS`; :func:`default_map` is
festgp's own layout (:mod:`festgp.logs.topics`). :func:`load_logmap` checks every key: an unknown
key, channel or unit, a unit of the wrong quantity and a missing required channel are one
:class:`~festgp.errors.LogMapError` naming the map file and the entry.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

from festgp.errors import LogMapError
from festgp.logs import topics as T
from festgp.yamlconfig import read_yaml

FORMAT = "festgp_logmap/1"
TABLE_TOPIC = "table"
"""The one topic of a CSV or Parquet log: its columns are the fields."""
TIME_SOURCES = ("auto", "header.stamp", "log_time")
FRAMES = ("flu", "frd")
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
TIME_COLUMNS = ("t", "time", "time_s", "timestamp", "stamp")
"""Names taken as a table's time column when the map names none."""

UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "km": 1e3},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0, "mrad": 1e-3},
    "speed": {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704},
    "rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rpm": 2.0 * math.pi / 60.0},
    "acceleration": {"m/s^2": 1.0, "g": T.GRAVITY_MPS2},
}
"""Unit -> factor to SI, by quantity; an orientation also takes ``quaternion`` (yaw taken)."""
QUATERNION = "quaternion"


@dataclass(frozen=True)
class ChannelSpec:
    """One dataset channel: its group (the dataset topic it fills), quantity, need and sign."""

    group: str
    quantity: str
    required: bool
    lateral: bool
    """Changes sign between the ``flu`` and ``frd`` frames."""
    meaning: str


GROUPS: dict[str, str] = {
    "slam": T.SLAM_ODOM,
    "imu": T.IMU,
    "wheels": T.WHEEL_SPEEDS,
    "steering": T.STEERING,
    "command": T.COMMAND,
}
"""Channel group -> the dataset topic key it fills (:class:`~festgp.logs.LogDataset` dicts)."""


def _channels() -> dict[str, ChannelSpec]:
    c = ChannelSpec
    out = {
        "slam.x": c("slam", "length", True, False, "position x in the map frame"),
        "slam.y": c("slam", "length", True, True, "position y in the map frame"),
        "slam.yaw": c("slam", "orientation", True, True, "yaw about +z, from +x"),
        "slam.vx": c("slam", "speed", True, False, "body longitudinal velocity"),
        "slam.vy": c("slam", "speed", True, True, "body lateral velocity"),
        "slam.r": c("slam", "rate", False, True, "yaw rate of the state estimate"),
        "imu.r": c("imu", "rate", True, True, "gyro yaw rate"),
        "imu.ax": c("imu", "acceleration", False, False, "longitudinal specific force"),
        "imu.ay": c("imu", "acceleration", False, True, "lateral specific force"),
    }
    for w in T.WHEEL_NAMES:
        out[f"wheels.{w}"] = c("wheels", "rate", False, False, f"wheel spin rate, {w}")
    out["steering.rack"] = c("steering", "length", False, True, "rack travel")
    out["steering.angle"] = c("steering", "angle", False, True, "bicycle steering angle")
    meaning = {
        "acceleration": ("acceleration", True, False, "longitudinal acceleration command"),
        "steering_rate": ("rate", False, True, "bicycle steering rate command"),
        "steering_angle": ("angle", False, True, "bicycle steering angle command"),
        "rack": ("length", False, True, "rack position command"),
    }
    for name in T.COMMAND_FIELDS:
        q, req, lat, text = meaning[name]
        out[f"command.{name}"] = c("command", q, req, lat, text)
    return out


CHANNELS: dict[str, ChannelSpec] = _channels()
"""Every channel, in dataset column order within each group."""
REQUIRED = tuple(k for k, s in CHANNELS.items() if s.required)
ENTRY_KEYS = ("topic", "field", "unit", "scale", "offset", "frame", "time", "optional")
TOP_KEYS = ("format", "msg_dir", "car", "time_column", "time_unit", "channels", "ground_truth")


@dataclass(frozen=True)
class ChannelMap:
    """Where one channel is: topic, field path, unit, scale, offset, frame, time source."""

    topic: str
    field: str
    unit: str
    scale: float = 1.0
    offset: float = 0.0
    frame: str = "flu"
    time: str = "auto"
    optional: bool = False

    def factor(self, spec: ChannelSpec) -> float:
        """Unit factor times the frame sign (quaternions: the sign alone)."""
        sign = -1.0 if (self.frame == "frd" and spec.lateral) else 1.0
        if self.unit == QUATERNION:
            return sign
        return sign * _unit_factor(spec.quantity, self.unit)


@dataclass(frozen=True)
class LogMap:
    """A parsed log map (module docstring). ``channels``: the mapped channels by name."""

    channels: Mapping[str, ChannelMap]
    ground_truth: str | None = T.GT_STATE
    ground_truth_optional: bool = True
    msg_dir: Path | None = None
    car: Path | None = None
    time_column: str | None = None
    time_unit: str = "s"
    source: str = "<default>"

    def topics(self) -> tuple[str, ...]:
        """Every topic the map reads (channels, then ground truth)."""
        names = [c.topic for c in self.channels.values()]
        if self.ground_truth:
            names.append(self.ground_truth)
        return tuple(dict.fromkeys(names))

    def where(self, name: str) -> str:
        """``channels.<name>``: how errors name an entry."""
        return "ground_truth" if name == "ground_truth" else f"channels.{name}"

    def describe(self, name: str) -> str:
        """``topic field [unit]`` of a mapped channel (provenance)."""
        c = self.channels[name]
        extra = "".join(
            [
                f" x{c.scale:g}" if c.scale != 1.0 else "",
                f" {c.offset:+g}" if c.offset != 0.0 else "",
                " frd" if c.frame != "flu" else "",
            ]
        )
        return f"{c.topic} {c.field} [{c.unit}{extra}]"


_NOUNS = {
    "length": "a length",
    "angle": "an angle",
    "orientation": "an orientation",
    "speed": "a speed",
    "rate": "an angular rate",
    "acceleration": "an acceleration",
}


def _unit_factor(quantity: str, unit: str) -> float:
    if quantity == "orientation":
        return UNITS["angle"][unit]
    return UNITS[quantity][unit]


def units_for(quantity: str) -> tuple[str, ...]:
    """The units a channel of ``quantity`` accepts."""
    if quantity == "orientation":
        return (QUATERNION, *UNITS["angle"])
    return tuple(UNITS[quantity])


def _quantity_of(unit: str) -> str | None:
    if unit == QUATERNION:
        return "orientation"
    return next((q for q, table in UNITS.items() if unit in table), None)


def markdown_channels() -> str:
    """The channel table as Markdown (the one in ``docs/logs.md``)."""
    d = default_map()
    rows = [
        "| channel | quantity: units | need | flips in frd | meaning | festgp's own layout |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in CHANNELS.items():
        c = d.channels[name]
        need = "required" if s.required else "optional"
        units = ", ".join(units_for(s.quantity))
        rows.append(
            f"| `{name}` | {s.quantity}: {units} | {need} | {'yes' if s.lateral else 'no'} "
            f"| {s.meaning} | `{c.topic}` `{c.field}` |"
        )
    return "\n".join(rows) + "\n"


ODOMETRY_FIELDS = {
    "slam.x": "pose.pose.position.x",
    "slam.y": "pose.pose.position.y",
    "slam.yaw": "pose.pose.orientation",
    "slam.vx": "twist.twist.linear.x",
    "slam.vy": "twist.twist.linear.y",
    "slam.r": "twist.twist.angular.z",
}
"""The SLAM channels' fields in a ``nav_msgs/Odometry`` message."""


def default_map() -> LogMap:
    """festgp's own layout (:mod:`festgp.logs.topics`): the map of every bag it records."""
    fields: dict[str, tuple[str, str]] = {k: (T.SLAM_ODOM, v) for k, v in ODOMETRY_FIELDS.items()}
    fields["imu.r"] = (T.IMU, "angular_velocity.z")
    fields["imu.ax"] = (T.IMU, "linear_acceleration.x")
    fields["imu.ay"] = (T.IMU, "linear_acceleration.y")
    for w in T.WHEEL_NAMES:
        fields[f"wheels.{w}"] = (T.WHEEL_SPEEDS, f"velocity[{w}]")
    rack, angle = T.STEERING_JOINTS
    fields["steering.rack"] = (T.STEERING, f"position[{rack}]")
    fields["steering.angle"] = (T.STEERING, f"position[{angle}]")
    for name in T.COMMAND_FIELDS:
        fields[f"command.{name}"] = (T.COMMAND, f"position[{name}]")
    channels = {}
    for name, spec in CHANNELS.items():
        topic, path = fields[name]
        unit = QUATERNION if spec.quantity == "orientation" else units_for(spec.quantity)[0]
        channels[name] = ChannelMap(topic, path, unit, optional=not spec.required)
    return LogMap(channels=channels)


def to_dict(m: LogMap) -> dict:
    """The map as the YAML mapping :func:`load_logmap` reads (defaults left out)."""
    base = ChannelMap("", "", "")
    out: dict = {"format": FORMAT}
    if m.msg_dir is not None:
        out["msg_dir"] = str(m.msg_dir)
    if m.car is not None:
        out["car"] = str(m.car)
    if m.time_column is not None:
        out["time_column"] = m.time_column
    if m.time_unit != "s":
        out["time_unit"] = m.time_unit
    chans = {}
    for name, c in m.channels.items():
        entry = {"topic": c.topic, "field": c.field, "unit": c.unit}
        for key in ("scale", "offset", "frame", "time"):
            if getattr(c, key) != getattr(base, key):
                entry[key] = getattr(c, key)
        if c.optional:
            entry["optional"] = True
        chans[name] = entry
    out["channels"] = chans
    if m.ground_truth:
        out["ground_truth"] = {"topic": m.ground_truth, "optional": m.ground_truth_optional}
    return out


def to_yaml(m: LogMap) -> str:
    """The map as YAML text (one line per channel)."""
    doc = to_dict(m)
    head = {k: v for k, v in doc.items() if k not in ("channels", "ground_truth")}
    text = yaml.safe_dump(head, sort_keys=False)
    text += "channels:\n"
    for name, entry in doc["channels"].items():
        text += f"  {name}: " + yaml.safe_dump(entry, default_flow_style=True, sort_keys=False)
    if "ground_truth" in doc:
        text += "ground_truth: " + yaml.safe_dump(
            doc["ground_truth"], default_flow_style=True, sort_keys=False
        )
    return text


def _text(path: Path, where: str, value, what: str = "a string") -> str:
    if not isinstance(value, str) or not value:
        raise LogMapError(path, f"expected {what}, got {value!r}", where)
    return value


def _number(path: Path, where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise LogMapError(path, f"expected a finite number, got {value!r}", where)
    return float(value)


def _flag(path: Path, where: str, value) -> bool:
    if not isinstance(value, bool):
        raise LogMapError(path, f"expected true or false, got {value!r}", where)
    return value


def _entry(path: Path, name: str, raw) -> ChannelMap:
    where = f"channels.{name}"
    spec = CHANNELS[name]
    if not isinstance(raw, Mapping):
        raise LogMapError(path, f"expected a mapping with keys {list(ENTRY_KEYS)}", where)
    unknown = [k for k in raw if k not in ENTRY_KEYS]
    if unknown:
        raise LogMapError(
            path, f"unknown key {unknown[0]!r}; expected one of {list(ENTRY_KEYS)}", where
        )
    for key in ("topic", "field", "unit"):
        if key not in raw:
            raise LogMapError(path, f"missing key {key!r}", where)
    unit = _text(path, f"{where}.unit", raw["unit"])
    allowed = units_for(spec.quantity)
    if unit not in allowed:
        q = _quantity_of(unit)
        what = f"a unit of {q}" if q else "an unknown unit"
        raise LogMapError(
            path,
            f"cannot convert {unit!r} ({what}) to {_NOUNS[spec.quantity]}; "
            f"expected one of {list(allowed)}",
            f"{where}.unit",
        )
    out = ChannelMap(
        topic=_text(path, f"{where}.topic", raw["topic"]),
        field=_text(path, f"{where}.field", raw["field"]),
        unit=unit,
        scale=_number(path, f"{where}.scale", raw.get("scale", 1.0)),
        offset=_number(path, f"{where}.offset", raw.get("offset", 0.0)),
        frame=raw.get("frame", "flu"),
        time=raw.get("time", "auto"),
        optional=_flag(path, f"{where}.optional", raw.get("optional", not spec.required)),
    )
    if out.scale == 0.0:
        raise LogMapError(path, "scale must not be 0", f"{where}.scale")
    if out.frame not in FRAMES:
        raise LogMapError(path, f"unknown frame {out.frame!r}; expected one of {FRAMES}", where)
    if out.time not in TIME_SOURCES:
        raise LogMapError(path, f"unknown time {out.time!r}; expected one of {TIME_SOURCES}", where)
    if out.optional and spec.required:
        raise LogMapError(path, "is required by the dataset; it cannot be optional", where)
    if out.unit == QUATERNION and (out.scale != 1.0 or out.offset != 0.0):
        raise LogMapError(path, "a quaternion takes no scale or offset", where)
    return out


def parse_logmap(raw, path: str | Path = "<map>") -> LogMap:
    """A :class:`LogMap` from the mapping of a map file (relative paths: to its folder)."""
    path = Path(path)
    if not isinstance(raw, Mapping):
        raise LogMapError(path, "expected a mapping at the top level")
    unknown = [k for k in raw if k not in TOP_KEYS]
    if unknown:
        raise LogMapError(path, f"unknown key; expected one of {list(TOP_KEYS)}", str(unknown[0]))
    if raw.get("format", FORMAT) != FORMAT:
        raise LogMapError(path, f"format {raw['format']!r} is not {FORMAT!r}", "format")
    chans = raw.get("channels")
    if not isinstance(chans, Mapping):
        raise LogMapError(path, "expected a mapping of channel entries", "channels")
    bad = [k for k in chans if k not in CHANNELS]
    if bad:
        raise LogMapError(
            path, f"unknown channel; expected one of {list(CHANNELS)}", f"channels.{bad[0]}"
        )
    missing = [k for k in REQUIRED if chans.get(k) is None]
    if missing:
        raise LogMapError(
            path,
            f"required channel missing (required: {', '.join(REQUIRED)})",
            f"channels.{missing[0]}",
        )
    entries = {k: _entry(path, k, chans[k]) for k in CHANNELS if chans.get(k) is not None}
    gt = raw.get("ground_truth")
    gt_topic, gt_optional = None, True
    if gt is not None:
        if not isinstance(gt, Mapping) or set(gt) - {"topic", "optional"} or "topic" not in gt:
            raise LogMapError(path, "expected {topic: ..., optional: true|false}", "ground_truth")
        gt_topic = _text(path, "ground_truth.topic", gt["topic"])
        gt_optional = _flag(path, "ground_truth.optional", gt.get("optional", True))
    unit = raw.get("time_unit", "s")
    if unit not in TIME_UNITS:
        raise LogMapError(
            path, f"unknown time unit; expected one of {list(TIME_UNITS)}", "time_unit"
        )
    column = raw.get("time_column")
    if column is not None:
        _text(path, "time_column", column)
    folder = path.parent

    def rel(key: str) -> Path | None:
        if raw.get(key) is None:
            return None
        p = Path(_text(path, key, raw[key], "a path"))
        return p if p.is_absolute() else folder / p

    msg_dir = rel("msg_dir")
    if msg_dir is not None and not msg_dir.is_dir():
        raise LogMapError(path, f"no such folder of .msg files: {msg_dir}", "msg_dir")
    car = rel("car")
    if car is not None and not car.is_file():
        raise LogMapError(path, f"no such vehicle YAML: {car}", "car")
    return LogMap(
        channels=entries,
        ground_truth=gt_topic,
        ground_truth_optional=gt_optional,
        msg_dir=msg_dir,
        car=car,
        time_column=column,
        time_unit=unit,
        source=str(path),
    )


def load_logmap(path: str | Path) -> LogMap:
    """Read and check a log map YAML file (module docstring)."""
    path = Path(path)
    return parse_logmap(read_yaml(path, LogMapError), path)


__all__ = [
    "CHANNELS",
    "FORMAT",
    "GROUPS",
    "REQUIRED",
    "TABLE_TOPIC",
    "UNITS",
    "ChannelMap",
    "ChannelSpec",
    "LogMap",
    "default_map",
    "load_logmap",
    "parse_logmap",
    "to_yaml",
]
