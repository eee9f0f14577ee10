"""Readers for logs festgp did not write: any topic layout, ROS 1 bags, custom types, tables.

:func:`open_log` opens a ROS 2 bag (rosbag2 folder, mcap or sqlite3 storage, or a bare ``.mcap``
/ ``.db3`` file), a ROS 1 ``.bag`` (both through ``rosbags``), a CSV file or a Parquet file
(through ``pyarrow`` or ``pandas``, whichever is installed). Message types outside the ROS 2
Jazzy / ROS 1 Noetic standard sets are registered from the ``.msg`` files of the map's
``msg_dir`` (``<msg_dir>/<package>/msg/<Type>.msg``; ``rosbags.typesys.get_types_from_msg``) or
from the definitions the bag carries. A table is the one topic
:data:`~festgp.logs.logmap.TABLE_TOPIC`: its columns are the fields, its time column the stamp.

:func:`read_series` reads the channels of a :class:`~festgp.logs.logmap.LogMap` into one
:class:`Series` per channel group (the dataset topics of :data:`~festgp.logs.logmap.GROUPS`), in
SI units and the ``flu`` frame: what :func:`festgp.logs.load_dataset` aligns. A group's samples
are those of the topic of its first mapped channel; a channel on another topic is held
(latest sample by time at or before) at those samples.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from festgp.errors import LogFileError, LogMapError
from festgp.logs import logmap as M
from festgp.logs import topics as T
from festgp.logs.bag import BagTopic, quaternion_to_yaw, verify_bag

try:
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
except ImportError as exc:  # pragma: no cover - rosbags is a core dependency
    raise ImportError("festgp.logs needs the pure-Python 'rosbags' package") from exc

_NS = 1_000_000_000
TABLE_SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}


@dataclass
class Series:
    """One topic's samples: stamp and log time (ns), values (n, k) with column ``names``."""

    stamp_ns: np.ndarray
    log_ns: np.ndarray
    values: np.ndarray
    names: tuple[str, ...]


def log_kind(path: str | Path) -> str:
    """``rosbag2``, ``rosbag1``, ``csv`` or ``parquet`` by the path's form."""
    p = Path(path)
    if p.is_dir() or p.suffix in (".mcap", ".db3"):
        return "rosbag2"
    if p.suffix == ".bag":
        return "rosbag1"
    if p.suffix.lower() in TABLE_SUFFIXES:
        return TABLE_SUFFIXES[p.suffix.lower()]
    raise LogFileError(
        p, "unknown log format: expected a rosbag2 folder, .mcap, .db3, .bag, .csv or .parquet"
    )


def _msg_types(msg_dir: Path | None) -> dict:
    """Types of the ``.msg`` files under ``msg_dir`` (``<package>/msg/<Type>.msg``)."""
    types: dict = {}
    if msg_dir is None:
        return types
    for f in sorted(Path(msg_dir).rglob("*.msg")):
        pkg = f.parent.parent.name if f.parent.name == "msg" else f.parent.name
        name = f"{pkg}/msg/{f.stem}"
        try:
            types.update(get_types_from_msg(f.read_text(encoding="utf8"), name))
        except Exception as exc:
            raise LogMapError(f, f"bad message definition {name}: {exc}", "msg_dir") from None
    return types


def _read_table(path: Path, kind: str) -> dict[str, np.ndarray]:
    if kind == "csv":
        try:
            with path.open(newline="", encoding="utf8") as fh:
                rows = list(csv.reader(fh))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise LogFileError(path, f"unreadable CSV: {exc}") from None
        if len(rows) < 2:
            raise LogFileError(path, "CSV has no header row and data rows")
        head = [h.strip() for h in rows[0]]
        body = [r for r in rows[1:] if r]
        out: dict[str, np.ndarray] = {}
        for j, name in enumerate(head):
            col = [r[j] if j < len(r) else "" for r in body]
            try:
                out[name] = np.array([float(v) if v.strip() else math.nan for v in col])
            except ValueError:
                continue  # a text column: not a channel
        return out
    try:
        import pyarrow.parquet as pq  # lazy: optional dependency
    except ImportError:
        pq = None
    if pq is not None:
        table = pq.read_table(path)
        return {n: np.asarray(table[n].to_numpy(), dtype=float) for n in table.column_names}
    try:
        import pandas as pd  # lazy: optional dependency
    except ImportError:
        raise LogFileError(
            path, "reading Parquet needs pyarrow or pandas: pip install pyarrow (or export CSV)"
        ) from None
    frame = pd.read_parquet(path)
    return {str(n): np.asarray(frame[n], dtype=float) for n in frame.columns}


class LogSource:
    """An opened log: its topics, and its messages (bags) or columns (tables)."""

    def __init__(self, path: str | Path, msg_dir: Path | None = None):
        self.path = Path(path)
        if not self.path.exists():
            raise LogFileError(self.path, "no such log (bag folder, .mcap, .db3, .bag, .csv)")
        self.kind = log_kind(self.path)
        self.table: dict[str, np.ndarray] | None = None
        self._reader = None
        if self.kind in ("csv", "parquet"):
            self.table = _read_table(self.path, self.kind)
            n = len(next(iter(self.table.values()), ()))
            self.topics = {M.TABLE_TOPIC: BagTopic(self.kind, n)}
            return
        if (
            self.kind == "rosbag2"
            and self.path.is_dir()
            and not (self.path / "metadata.yaml").exists()
        ):
            raise LogFileError(
                self.path, "no metadata.yaml: not a rosbag2 folder or never finalised"
            )
        try:
            reader = Reader2(self.path) if self.kind == "rosbag2" else Reader1(self.path)
            reader.open()
        except Exception as exc:
            raise LogFileError(self.path, f"unreadable or corrupt bag: {exc}") from None
        self._reader = reader
        store = get_typestore(Stores.ROS2_JAZZY if self.kind == "rosbag2" else Stores.ROS1_NOETIC)
        types = _msg_types(msg_dir)
        for conn in reader.connections:
            have = conn.msgtype in store.types or conn.msgtype in types
            if not have and conn.msgdef.format == MessageDefinitionFormat.MSG and conn.msgdef.data:
                try:
                    types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
                except Exception:  # a definition rosbags cannot parse: the type stays unknown
                    pass
        if types:
            try:
                store.register({k: v for k, v in types.items() if k not in store.types})
            except Exception as exc:
                raise LogMapError(self.path, f"cannot register message types: {exc}") from None
        self.store = store
        counts: dict[str, list] = {}
        for conn in reader.connections:
            entry = counts.setdefault(conn.topic, [conn.msgtype, 0])
            entry[1] += int(conn.msgcount)
        self.topics = {k: BagTopic(t, n) for k, (t, n) in counts.items()}

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> LogSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def known_type(self, msgtype: str) -> bool:
        return self.table is None and msgtype in self.store.types

    def raw_times(self, topics: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Log times (ns) per topic of a bag, without decoding ({} for a table)."""
        if self.table is not None:
            return {}
        wanted = None if topics is None else set(topics)
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        out: dict[str, list[int]] = {}
        if conns:
            for conn, log_ns, _ in self._reader.messages(connections=conns):
                out.setdefault(conn.topic, []).append(int(log_ns))
        return {k: np.asarray(v, dtype=np.int64) for k, v in out.items()}

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, Any]]:
        """``(topic, log_time_ns, message)`` of ``topics`` in log-time order."""
        wanted = set(topics)
        conns = [c for c in self._reader.connections if c.topic in wanted]
        if not conns:
            return
        deser = (
            self.store.deserialize_cdr if self.kind == "rosbag2" else self.store.deserialize_ros1
        )
        topic = None
        try:
            for conn, log_ns, raw in self._reader.messages(connections=conns):
                topic = conn.topic
                yield topic, int(log_ns), deser(raw, conn.msgtype)
        except Exception as exc:
            where = f" on {topic}" if topic else ""
            raise LogFileError(
                self.path, f"corrupt bag: cannot read messages{where}: {exc}", topic
            ) from None


def open_log(path: str | Path, msg_dir: Path | None = None) -> LogSource:
    """An opened :class:`LogSource` (use it as a context manager)."""
    return LogSource(path, msg_dir)


# ---- field paths -----------------------------------------------------------------------------


def parse_field(text: str) -> tuple[tuple[str, str | int | None], ...]:
    """``"a.b[c].d"`` -> ``(("a", None), ("b", "c"), ("d", None))``; ``[3]`` is an int index."""
    steps = []
    for part in text.split("."):
        name, key = part, None
        if "[" in part:
            if not part.endswith("]") or part.count("[") != 1:
                raise ValueError(f"bad field path segment {part!r}")
            name, k = part[:-1].split("[")
            key = int(k) if k.lstrip("-").isdigit() else k
        if not name:
            raise ValueError(f"empty name in field path {text!r}")
        steps.append((name, key))
    return tuple(steps)


@dataclass
class _Accessor:
    """Reads one field path from messages; ``[name]`` keys are looked up in ``name`` lists."""

    entry: str
    path: Path
    field_text: str
    steps: tuple
    cache: dict = field(default_factory=dict)

    def __call__(self, msg, i: int):
        obj = msg
        for name, key in self.steps:
            parent = obj
            try:
                obj = getattr(obj, name)
            except AttributeError:
                have = [k for k in getattr(parent, "__dataclass_fields__", {}) if k[0] != "_"]
                typ = getattr(parent, "__msgtype__", type(parent).__name__)
                raise LogMapError(
                    self.path,
                    f"field {self.field_text!r}: {typ} has no {name!r} (has {have})",
                    self.entry,
                ) from None
            if key is None:
                continue
            if isinstance(key, str):
                names = tuple(getattr(parent, "name", ()) or ())
                idx = self.cache.get((name, names))
                if idx is None:
                    if key not in names:
                        raise LogMapError(
                            self.path,
                            f"field {self.field_text!r}: message {i} has names {list(names)}, "
                            f"lacks {key!r}",
                            self.entry,
                        )
                    idx = self.cache[(name, names)] = names.index(key)
                key_i = idx
            else:
                key_i = key
            try:
                obj = obj[key_i]
            except (IndexError, TypeError):
                raise LogMapError(
                    self.path,
                    f"field {self.field_text!r}: message {i} has no element {key!r} in {name!r}",
                    self.entry,
                ) from None
        return obj


def _has_header(msg) -> bool:
    return hasattr(msg, "header") and hasattr(msg.header, "stamp")


def _stamps(msgs: Sequence[tuple[int, Any]], time: str, path: Path, entry: str) -> np.ndarray:
    n = len(msgs)
    log_ns = np.fromiter((lt for lt, _ in msgs), dtype=np.int64, count=n)
    use_header = time == "header.stamp" or (time == "auto" and n and _has_header(msgs[0][1]))
    if not use_header:
        return log_ns
    if n and not _has_header(msgs[0][1]):
        raise LogMapError(path, "time 'header.stamp': the message has no header", entry)
    return np.fromiter(
        (int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec) for _, m in msgs),
        dtype=np.int64,
        count=n,
    )


def _values(msgs, acc: _Accessor, unit: str) -> np.ndarray:
    """Raw values of one field (a quaternion becomes its yaw)."""
    n = len(msgs)
    if unit == M.QUATERNION:
        try:
            q = np.array(
                [(o.x, o.y, o.z, o.w) for o in (acc(m, i) for i, (_, m) in enumerate(msgs))],
                dtype=np.float64,
            ).reshape(n, 4)
        except AttributeError:
            raise LogMapError(
                acc.path, f"field {acc.field_text!r} is not a quaternion (x, y, z, w)", acc.entry
            ) from None
        return quaternion_to_yaw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    try:
        return np.fromiter(
            (float(acc(m, i)) for i, (_, m) in enumerate(msgs)), dtype=np.float64, count=n
        )
    except LogMapError:
        raise
    except (TypeError, ValueError):
        raise LogMapError(
            acc.path, f"field {acc.field_text!r} is not a number", acc.entry
        ) from None


def _to_si(raw: np.ndarray, c: M.ChannelMap, spec: M.ChannelSpec) -> np.ndarray:
    v = raw
    if c.scale != 1.0:
        v = v * c.scale
    if c.offset != 0.0:
        v = v + c.offset
    f = c.factor(spec)
    return v if f == 1.0 else v * f


def _hold(key: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Latest value at or before each of ``at`` (NaN before the first)."""
    order = np.argsort(key, kind="stable")
    key, values = key[order], values[order]
    i = np.searchsorted(key, at, side="right") - 1
    out = values[np.maximum(i, 0)].astype(float)
    out[i < 0] = math.nan
    return out


@dataclass
class MappedLog:
    """What :func:`read_series` read: one :class:`Series` per dataset topic key."""

    series: dict[str, Series]
    missing: tuple[str, ...]
    """Optional channels the map or the log lacks."""
    sources: dict[str, str]
    """Channel -> where it came from (``topic field [unit]``)."""


def _check_topic(src: LogSource, m: M.LogMap, name: str, topic: str, optional: bool) -> bool:
    """The topic is in the log with a known type; False for an absent optional one."""
    where = m.where(name)
    info = src.topics.get(topic)
    if info is None or info.count == 0:
        if optional:
            return False
        have = ", ".join(sorted(src.topics)) or "none"
        raise LogMapError(
            src.path,
            f"topic {topic!r} of the map {m.source} is not in the log (log has: {have})",
            where,
        )
    if src.table is None and not src.known_type(info.msgtype):
        raise LogMapError(
            src.path,
            f"message type {info.msgtype} of {topic} is unknown: put its .msg files in the "
            f"map's msg_dir (<msg_dir>/<package>/msg/<Type>.msg)",
            where,
        )
    return True


def _table_time(src: LogSource, m: M.LogMap) -> np.ndarray:
    table = src.table
    column = m.time_column or next((c for c in M.TIME_COLUMNS if c in table), None)
    if column is None or column not in table:
        raise LogMapError(
            src.path,
            f"no time column {column or '(none of ' + ', '.join(M.TIME_COLUMNS) + ')'}; "
            f"columns: {list(table)}",
            "time_column",
        )
    t = table[column] * M.TIME_UNITS[m.time_unit]
    if not np.all(np.isfinite(t)):
        raise LogFileError(src.path, f"time column {column!r} has empty or non-finite values")
    return np.round(t * _NS).astype(np.int64)


def read_series(path: str | Path, logmap: M.LogMap, *, verify: bool = True) -> MappedLog:
    """The channels of ``logmap`` from the log at ``path`` (module docstring), SI, ``flu``.

    Raises:
        LogMapError: a required channel's topic or field is not in the log, a type is unknown.
        LogFileError: a missing, unreadable or corrupt log.
    """
    path = Path(path)
    if verify and log_kind(path) == "rosbag2" and path.is_dir():
        verify_bag(path)
    missing: list[str] = [
        k for k, s in M.CHANNELS.items() if not s.required and k not in logmap.channels
    ]
    with open_log(path, logmap.msg_dir) as src:
        present: dict[str, M.ChannelMap] = {}
        for name, c in logmap.channels.items():
            if _check_topic(src, logmap, name, c.topic, c.optional):
                present[name] = c
            else:
                missing.append(name)
        gt = logmap.ground_truth
        if gt and not _check_topic(src, logmap, "ground_truth", gt, logmap.ground_truth_optional):
            gt = None
        columns: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        gt_series = None
        if src.table is not None:
            stamp = _table_time(src, logmap)
            for name, c in present.items():
                if c.field not in src.table:
                    if c.optional:
                        missing.append(name)
                        continue
                    raise LogMapError(
                        path,
                        f"no column {c.field!r} (columns: {list(src.table)})",
                        logmap.where(name),
                    )
                raw = np.asarray(src.table[c.field], dtype=np.float64)
                columns[name] = (stamp, stamp, _to_si(raw, c, M.CHANNELS[name]))
        else:
            topics = {c.topic for c in present.values()} | ({gt} if gt else set())
            msgs: dict[str, list] = {}
            for topic, log_ns, msg in src.messages(topics):
                msgs.setdefault(topic, []).append((log_ns, msg))
            for name, c in present.items():
                where = logmap.where(name)
                try:
                    acc = _Accessor(where, path, c.field, parse_field(c.field))
                except ValueError as exc:
                    raise LogMapError(logmap.source, str(exc), f"{where}.field") from None
                ms = msgs.get(c.topic, [])
                log_ns = np.fromiter((lt for lt, _ in ms), dtype=np.int64, count=len(ms))
                stamp = _stamps(ms, c.time, path, where)
                columns[name] = (
                    stamp,
                    log_ns,
                    _to_si(_values(ms, acc, c.unit), c, M.CHANNELS[name]),
                )
            if gt:
                gt_series = _ground_truth(path, msgs.get(gt, []))
    series: dict[str, Series] = {}
    for group, key in M.GROUPS.items():
        names = [k for k, s in M.CHANNELS.items() if s.group == group and k in columns]
        if not names:
            continue
        first = names[0]
        stamp, log_ns, _ = columns[first]
        cols = []
        for name in names:
            s, _, v = columns[name]
            cols.append(v if np.array_equal(s, stamp) else _hold(s, v, stamp))
        values = np.column_stack(cols) if cols else np.zeros((stamp.size, 0))
        series[key] = Series(stamp, log_ns, values, tuple(n.split(".", 1)[1] for n in names))
    if gt_series is not None:
        series[T.GT_STATE] = gt_series
    sources = {k: logmap.describe(k) for k in columns}
    return MappedLog(series, tuple(dict.fromkeys(missing)), sources)


def _ground_truth(path: Path, msgs) -> Series:
    n = len(msgs)
    if not n:
        return Series(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 7)), ())
    names = tuple(msgs[0][1].name)
    lack = [f for f in T.GT_STATE_FIELDS if f not in names]
    if lack:
        raise LogMapError(path, f"state lacks fields {lack} (has {list(names)})", "ground_truth")
    log_ns = np.fromiter((lt for lt, _ in msgs), dtype=np.int64, count=n)
    stamp = _stamps(msgs, "auto", path, "ground_truth")
    values = np.array([np.asarray(m.position, dtype=np.float64) for _, m in msgs])
    if values.ndim != 2 or values.shape[1] != len(names):
        raise LogMapError(path, "ground-truth messages change their names", "ground_truth")
    return Series(stamp, log_ns, values, names)
