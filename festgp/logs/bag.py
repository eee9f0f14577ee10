"""Record a run as a rosbag2 (mcap) bag on standard ROS 2 Jazzy messages, and read it back.

:class:`BagRecorder` writes the topics of :mod:`festgp.logs.topics` with the pure-Python
``rosbags`` library (no ROS installation, no ``rclpy``). Times are seconds of (simulated) time,
stored as integer nanoseconds: ``header.stamp`` is when the value is valid, the bag's log time is
when it arrived (they differ for ``/slam/odom``, see :data:`~festgp.logs.topics.SLAM_LATENCY_S`).

Durability: an mcap file is readable only once its summary and footer are written, and rosbag2
needs ``metadata.yaml``; both are written by :meth:`BagRecorder.close`, which ``__exit__`` calls
whether or not the body raised (exceptions, ``KeyboardInterrupt`` included, and SIGTERM where the
process turns it into one: :func:`festgp.outputs.install_interrupt_handlers`, as the CLI does)
and which also runs at interpreter exit for a recorder nobody closed; a second signal during it
waits until the bag is final (:func:`festgp.outputs.deferred_signals`). A process killed
outright (SIGKILL, power loss) cannot finalise; ``festgp_run.json`` then still says
``"status": "recording"``.

Run metadata (seed, track, controller, plant YAML text, ...) goes to ``festgp_run.json`` in the
bag folder, beside ``metadata.yaml``; ROS tools ignore it. It is written when the bag opens and
rewritten on close with the status (``complete`` or ``aborted`` and the error), message counts
and the size and SHA-256 of each bag file, which readers check (:func:`verify_bag`).
"""

from __future__ import annotations

import atexit
import datetime as _dt
import hashlib
import json
import math
import shutil
import struct
import threading
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from festgp.errors import LogFileError
from festgp.logs import topics as T
from festgp.outputs import deferred_signals, describe

try:
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
except ImportError as exc:  # pragma: no cover - rosbags is a core dependency
    raise ImportError(
        "festgp.logs needs the pure-Python 'rosbags' package: reinstall festgp (pip install -e .)"
    ) from exc

RUN_JSON = "festgp_run.json"
"""Name of the run-metadata file inside the bag folder."""
RUN_JSON_FORMAT = "festgp_run/1"
BAG_FILES = ("metadata.yaml", "*.mcap", "*.db3", RUN_JSON, "*.tmp")
"""Glob patterns of what a bag folder holds (:func:`festgp.outputs.check_output`'s ``known``)."""

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_NS = 1_000_000_000

DIAG_LEVELS = {"ok": 0, "warn": 1, "error": 2, "stale": 3}

SLAM_STD = {"pos_std": 0.05, "yaw_std": 0.01, "vel_std": 0.1, "yaw_rate_std": 0.02}
"""Default standard deviations written into ``/slam/odom`` covariances (m, rad, m/s, rad/s)."""
IMU_STD = {"gyro_std": 0.005, "accel_std": 0.05}
"""Default standard deviations written into ``/imu/data`` covariances (rad/s, m/s^2)."""


def typestore():
    """The ROS 2 Jazzy typestore used for every message (shared, built once)."""
    return _TYPESTORE


def _m(name: str):
    return _TYPESTORE.types[name]


def to_ns(t_s: float, what: str = "time") -> int:
    """Seconds -> integer nanoseconds (rounded); rejects non-finite and negative times."""
    t = float(t_s)
    if not math.isfinite(t) or t < 0.0:
        raise ValueError(f"{what} must be a finite time >= 0 s, got {t_s!r}")
    return round(t * _NS)


def _stamp(ns: int):
    return _m("builtin_interfaces/msg/Time")(sec=ns // _NS, nanosec=ns % _NS)


def _header(ns: int, frame: str):
    return _m("std_msgs/msg/Header")(stamp=_stamp(ns), frame_id=frame)


def stamp_ns(msg) -> int:
    """``header.stamp`` of a message as integer nanoseconds."""
    st = msg.header.stamp
    return int(st.sec) * _NS + int(st.nanosec)


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about +z."""
    h = 0.5 * float(yaw)
    return 0.0, 0.0, math.sin(h), math.cos(h)


def quaternion_to_yaw(x, y, z, w):
    """Yaw (rad, in [-pi, pi]) of a quaternion; works elementwise on arrays."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _diag6(d: Sequence[float]) -> np.ndarray:
    c = np.zeros(36)
    c[::7] = d
    return c


class _CdrLayout:
    """The CDR bytes of one message layout whose only varying parts are its ``header.stamp``
    and some float64 fields: a template and the byte offsets of those parts, found by
    serialising a probe message with distinct sentinel values (so any message the ``build``
    function makes is written exactly as ``serialize_cdr`` would write it).

    ``build(ns, values)`` makes the message for a stamp (ns) and ``n_values`` float64 values.
    """

    _SEC, _NSEC = 0x5EC0_1D5A, 0x1D_C0DE  # probe stamp: sec, nanosec
    _MAX_SEC = 2**31 - 1

    def __init__(self, build, n_values: int):
        probe = 1234.5 + np.arange(n_values) * 0.0078125 + 1.0e-3 / 3.0
        msg = build(self._SEC * _NS + self._NSEC, probe)
        raw = bytes(_TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
        self.msgtype = msg.__msgtype__
        self.template = raw
        self.sec = self._find(raw, self._SEC.to_bytes(4, "little"))
        self.nsec = self._find(raw, self._NSEC.to_bytes(4, "little"))
        offs = [self._find(raw, np.float64(v).tobytes()) for v in probe]
        self.runs: list[tuple[int, int, int]] = []  # (byte offset, first value, count)
        for j, o in enumerate(offs):
            last = self.runs[-1] if self.runs else None
            if last is not None and last[0] + 8 * last[2] == o and last[1] + last[2] == j:
                self.runs[-1] = (last[0], last[1], last[2] + 1)
            else:
                self.runs.append((o, j, 1))
        self._packs = [(struct.Struct(f"<{k}d").pack_into, o, j, k) for o, j, k in self.runs]

    @staticmethod
    def _find(raw: bytes, needle: bytes) -> int:
        at = raw.find(needle)
        if at < 0 or raw.find(needle, at + 1) >= 0:
            raise RuntimeError(f"CDR layout probe {needle.hex()} not found exactly once")
        return at

    def serialize(self, ns: list[int], values: list[list[float]]) -> list[bytes]:
        """One serialised message per stamp (ns) and row of values (Python numbers: a few
        messages a call, where struct packing beats numpy's per-call cost)."""
        template, packs = self.template, self._packs
        out = []
        for stamp, row in zip(ns, values, strict=True):
            sec = stamp // _NS
            if sec > self._MAX_SEC:
                raise ValueError("stamp beyond the int32 seconds of builtin_interfaces/Time")
            buf = bytearray(template)
            _I32.pack_into(buf, self.sec, sec)
            _U32.pack_into(buf, self.nsec, stamp % _NS)
            for pack, o, j, k in packs:
                pack(buf, o, *row[j : j + k])
            out.append(bytes(buf))
        return out


_I32, _U32 = struct.Struct("<i"), struct.Struct("<I")
_RECORD_HEAD = struct.Struct("<BQHIQQ")
"""An mcap message record's head: op 0x05, record length, channel id, sequence, log and publish
time (ns)."""


_MCAP_CHUNK_BYTES = 2**20
"""rosbags' mcap writer closes a chunk once it holds more than this."""


def _append_mcap(writer, conn, log_ns: list[int], blobs: list[bytes]) -> bool:
    """Append N message records (mcap op 0x05) to the open chunk of a rosbags mcap writer in
    one write, with the bookkeeping its ``write`` does per message (chunk index, channel
    statistics, time spans, counts). False (nothing written) for any other writer or
    compression: the caller then writes message by message."""
    storage = getattr(writer, "storage", None)
    ok = (
        type(storage).__name__ == "McapWriter"
        and getattr(writer, "compression_mode", None) is not None
        and writer.compression_mode.name == "NONE"
        and all(hasattr(storage, a) for a in ("chunk", "channel_stats", "close_chunk"))
        and all(hasattr(writer, a) for a in ("counts", "min_timestamp", "max_timestamp"))
    )
    if not ok:
        return False
    chunk, cid = storage.chunk, conn.id
    at = chunk.bio.tell()
    parts, index = [], chunk.msgs[cid]
    for ts, blob in zip(log_ns, blobs, strict=True):
        parts.append(_RECORD_HEAD.pack(0x05, 22 + len(blob), cid, 0, ts, ts))
        parts.append(blob)
        index.append((ts, at))
        at += 31 + len(blob)
    lo, hi = min(log_ns), max(log_ns)
    storage.message_start_time = min(lo, storage.message_start_time)
    storage.message_end_time = max(hi, storage.message_end_time)
    storage.channel_stats[cid] += len(blobs)
    chunk.message_start_time = min(lo, chunk.message_start_time)
    chunk.message_end_time = max(hi, chunk.message_end_time)
    chunk.bio.write(b"".join(parts))
    if chunk.bio.tell() > _MCAP_CHUNK_BYTES:
        storage.close_chunk()
    writer.counts[cid] += len(blobs)
    writer.min_timestamp = min(lo, writer.min_timestamp)
    writer.max_timestamp = max(hi, writer.max_timestamp)
    return True


def _times_ns(t, what: str) -> list[int]:
    """Seconds -> integer nanoseconds as :func:`to_ns`, for a sequence of times."""
    return [to_ns(v, what) for v in np.asarray(t, dtype=np.float64).reshape(-1).tolist()]


def _jsonable(value: Any, where: str) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, str | bool | int | float) or value is None:
        return value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise TypeError(f"run metadata {where} = {value!r} is not JSON-serialisable")


def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=True) + "\n", encoding="utf8")
    tmp.replace(path)


def _file_digests_one(f: Path) -> dict:
    h = hashlib.sha256()
    with f.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return {"bytes": f.stat().st_size, "sha256": h.hexdigest()}


def _file_digests(folder: Path) -> dict[str, dict]:
    """Size and SHA-256 of every bag file in ``folder`` (not the run json itself)."""
    return {
        f.name: _file_digests_one(f)
        for f in sorted(folder.iterdir())
        if f.is_file() and f.name != RUN_JSON and not f.name.endswith(".tmp")
    }


def _looks_like_bag(path: Path) -> bool:
    names = {p.name for p in path.iterdir()}
    return (
        not names
        or "metadata.yaml" in names
        or RUN_JSON in names
        or any(n.endswith((".mcap", ".db3")) for n in names)
    )


class BagRecorder:
    """Write one run as a rosbag2 folder (mcap storage, rosbag2 format version 9).

    Use as a context manager (``with BagRecorder(path, metadata={...}) as rec: ...``) or call
    :meth:`close` yourself; the bag is opened at construction. Each recording method takes the
    ``header.stamp`` time ``t`` in seconds and an optional ``log_time_s`` (arrival time, default
    ``t``); :meth:`slam_odom` takes both explicitly. Values are written as given (NaN included:
    readers decide what to drop); times must be finite and >= 0.

    Args:
        path: bag folder to create (rosbag2 layout: ``<path>/<name>.mcap`` + ``metadata.yaml``).
        extra_state_fields: names of simulator extras appended to the ground-truth state
            (e.g. per-wheel slip); :meth:`ground_truth` must then pass ``extras``.
        metadata: JSON-serialisable run description (seed, track, controller, plant YAML text),
            stored under ``"run"`` in ``festgp_run.json``.
        overwrite: replace an existing bag folder. Without it an existing path is an error; even
            with it, a non-empty folder that holds no bag is never deleted.

    Raises:
        LogFileError: the path exists (and not ``overwrite``), or the bag cannot be created.
        ValueError, TypeError: bad field names or non-JSON metadata (before anything is created).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        extra_state_fields: Iterable[str] = (),
        metadata: Mapping[str, Any] | None = None,
        overwrite: bool = False,
    ):
        self.path = Path(path)
        extras = tuple(str(f) for f in extra_state_fields)
        clash = set(extras) & set(T.GT_STATE_FIELDS)
        if clash or len(set(extras)) != len(extras) or any(not f for f in extras):
            raise ValueError(
                f"extra_state_fields {extras!r} must be unique, non-empty and not reuse the "
                f"state names {T.GT_STATE_FIELDS!r}"
            )
        self.extra_state_fields = extras
        self.gt_fields = T.GT_STATE_FIELDS + extras
        self._run = _jsonable(dict(metadata or {}), "metadata")
        self._lock = threading.Lock()
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        self._writer = None
        self._files: dict[str, dict] = {}
        self._layouts: dict[str, _CdrLayout] = {}
        self.closed = False

        self._prepare_folder(overwrite)
        writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        try:
            writer.open()
        except Exception as exc:
            raise LogFileError(self.path, f"cannot create the bag: {exc}") from exc
        self._writer = writer
        self._write_run_json("recording", None)
        atexit.register(self._close_at_exit)

    # ---- lifecycle -------------------------------------------------------------------------

    def _prepare_folder(self, overwrite: bool) -> None:
        p = self.path
        if not (p.exists() or p.is_symlink()):
            return
        if not overwrite:
            raise LogFileError(
                p, "already exists; refusing to overwrite a run log (pass overwrite=True)"
            )
        if not p.is_dir() or p.is_symlink():
            raise LogFileError(p, "exists and is not a bag folder; not deleting it")
        if not _looks_like_bag(p):
            raise LogFileError(
                p, "is a non-empty folder without a bag in it; not deleting it (overwrite=True)"
            )
        shutil.rmtree(p)

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close(error=exc)
        return False

    def _close_at_exit(self) -> None:
        self.close(error=RuntimeError("recorder not closed before interpreter exit"))

    def close(self, error: BaseException | None = None) -> None:
        """Finalise the bag (mcap summary, ``metadata.yaml``, ``festgp_run.json``). Idempotent.

        ``error``: the exception that ended the run, if any; recorded as ``"status": "aborted"``.
        """
        with deferred_signals(), self._lock:
            if self.closed:
                return
            self.closed = True
            atexit.unregister(self._close_at_exit)
            writer, self._writer = self._writer, None
            try:
                writer.close()
            except Exception as exc:
                self._write_run_json("failed", exc)
                raise LogFileError(self.path, f"could not finalise the bag: {exc}") from exc
            self._files = _file_digests(self.path)
            self._write_run_json("complete" if error is None else "aborted", error)

    def _write_run_json(self, status: str, error: BaseException | None) -> None:
        span = None
        if self._t_min is not None:
            span = [self._t_min / _NS, self._t_max / _NS]
        doc = {
            "format": RUN_JSON_FORMAT,
            "recorder": {
                "status": status,
                "error": None if error is None else describe(error),
                "created_utc": self._created,
                "storage": "mcap",
                "typestore": "ros2_jazzy",
                "gt_state_fields": list(self.gt_fields),
                "message_counts": dict(sorted(self.counts.items())),
                "log_time_span_s": span,
                "files": self._files,
            },
            "run": self._run,
        }
        try:
            _write_json_atomic(self.path / RUN_JSON, doc)
        except OSError as exc:
            raise LogFileError(self.path / RUN_JSON, f"cannot write run metadata: {exc}") from exc

    # ---- writing ---------------------------------------------------------------------------

    def _connection(self, topic: str, msgtype: str):
        """The writer's connection of ``topic`` (added on its first message); the caller holds
        the lock."""
        if self.closed:
            raise RuntimeError(f"{self.path}: bag is closed; cannot record {topic}")
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=_TYPESTORE)
            self._conns[topic] = conn
            self.counts[topic] = 0
        return conn

    def _write(self, topic: str, msg, log_ns: int) -> None:
        data = _TYPESTORE.serialize_cdr(msg, msg.__msgtype__)
        with self._lock:
            conn = self._connection(topic, msg.__msgtype__)
            self._writer.write(conn, log_ns, data)
            self.counts[topic] += 1
            self._t_min = log_ns if self._t_min is None else min(self._t_min, log_ns)
            self._t_max = log_ns if self._t_max is None else max(self._t_max, log_ns)

    def _joint_state(self, ns: int, frame: str, names, position=(), velocity=()):
        return _m("sensor_msgs/msg/JointState")(
            header=_header(ns, frame),
            name=list(names),
            position=np.asarray(position, dtype=np.float64),
            velocity=np.asarray(velocity, dtype=np.float64),
            effort=np.zeros(0, dtype=np.float64),
        )

    def _odometry(self, ns: int, x, y, yaw, vx, vy, r, pose_cov, twist_cov):
        _, _, qz, qw = yaw_to_quaternion(yaw)
        return self._odometry_q(ns, x, y, qz, qw, vx, vy, r, pose_cov, twist_cov)

    def _odometry_q(self, ns: int, x, y, qz, qw, vx, vy, r, pose_cov, twist_cov):
        g = "geometry_msgs/msg/"
        qx = qy = 0.0
        pose = _m(g + "Pose")(
            position=_m(g + "Point")(x=float(x), y=float(y), z=0.0),
            orientation=_m(g + "Quaternion")(x=qx, y=qy, z=float(qz), w=float(qw)),
        )
        twist = _m(g + "Twist")(
            linear=_m(g + "Vector3")(x=float(vx), y=float(vy), z=0.0),
            angular=_m(g + "Vector3")(x=0.0, y=0.0, z=float(r)),
        )
        return _m("nav_msgs/msg/Odometry")(
            header=_header(ns, T.MAP_FRAME),
            child_frame_id=T.BASE_FRAME,
            pose=_m(g + "PoseWithCovariance")(pose=pose, covariance=pose_cov),
            twist=_m(g + "TwistWithCovariance")(twist=twist, covariance=twist_cov),
        )

    def _times(self, t: float, log_time_s: float | None) -> tuple[int, int]:
        ns = to_ns(t, "stamp")
        return ns, ns if log_time_s is None else to_ns(log_time_s, "log_time_s")

    def slam_odom(
        self,
        stamp_s: float,
        log_time_s: float,
        x: float,
        y: float,
        yaw: float,
        vx: float,
        vy: float,
        r: float,
        *,
        pos_std: float = SLAM_STD["pos_std"],
        yaw_std: float = SLAM_STD["yaw_std"],
        vel_std: float = SLAM_STD["vel_std"],
        yaw_rate_std: float = SLAM_STD["yaw_rate_std"],
    ) -> None:
        """``/slam/odom``: pose valid at ``stamp_s``, arriving at ``log_time_s`` (s).

        Position (m) and yaw (rad) in ``map``; vx, vy (m/s), r (rad/s) in ``base_link``.
        The standard deviations fill the covariance diagonals (z, roll, pitch: unobserved).
        """
        ns, log_ns = to_ns(stamp_s, "stamp_s"), to_ns(log_time_s, "log_time_s")
        _, _, qz, qw = yaw_to_quaternion(yaw)
        stds = (pos_std, yaw_std, vel_std, yaw_rate_std)
        self._write(T.SLAM_ODOM, self._slam_msg(ns, x, y, qz, qw, vx, vy, r, *stds), log_ns)

    def _slam_msg(self, ns, x, y, qz, qw, vx, vy, r, pos_std, yaw_std, vel_std, yaw_rate_std):
        u = T.UNOBSERVED_VARIANCE
        pose_cov = _diag6([pos_std**2, pos_std**2, u, u, u, yaw_std**2])
        twist_cov = _diag6([vel_std**2, vel_std**2, u, u, u, yaw_rate_std**2])
        return self._odometry_q(ns, x, y, qz, qw, vx, vy, r, pose_cov, twist_cov)

    def imu(
        self,
        t: float,
        yaw_rate: float,
        ax: float,
        ay: float,
        *,
        az: float = T.GRAVITY_MPS2,
        gyro_std: float = IMU_STD["gyro_std"],
        accel_std: float = IMU_STD["accel_std"],
        log_time_s: float | None = None,
    ) -> None:
        """``/imu/data``: yaw rate (rad/s) and body accelerations (m/s^2); no orientation."""
        ns, log_ns = self._times(t, log_time_s)
        self._write(T.IMU, self._imu_msg(ns, yaw_rate, ax, ay, az, gyro_std, accel_std), log_ns)

    def _imu_msg(self, ns, yaw_rate, ax, ay, az, gyro_std, accel_std):
        g = "geometry_msgs/msg/"
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        return _m("sensor_msgs/msg/Imu")(
            header=_header(ns, T.IMU_FRAME),
            orientation=_m(g + "Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation,
            angular_velocity=_m(g + "Vector3")(x=0.0, y=0.0, z=float(yaw_rate)),
            angular_velocity_covariance=np.diag([gyro_std**2] * 3).ravel(),
            linear_acceleration=_m(g + "Vector3")(x=float(ax), y=float(ay), z=float(az)),
            linear_acceleration_covariance=np.diag([accel_std**2] * 3).ravel(),
        )

    def wheel_speeds(
        self, t: float, omegas4: Sequence[float], *, log_time_s: float | None = None
    ) -> None:
        """``/vehicle/wheel_speeds``: four wheel speeds (rad/s) in order fl, fr, rl, rr."""
        w = np.asarray(omegas4, dtype=np.float64).ravel()
        if w.shape != (4,):
            raise ValueError(f"wheel_speeds needs 4 values (fl, fr, rl, rr), got {w.shape}")
        ns, log_ns = self._times(t, log_time_s)
        msg = self._joint_state(ns, T.BASE_FRAME, T.WHEEL_NAMES, velocity=w)
        self._write(T.WHEEL_SPEEDS, msg, log_ns)

    def steering(
        self,
        t: float,
        rack_m: float,
        bicycle_angle_rad: float,
        *,
        log_time_s: float | None = None,
    ) -> None:
        """``/vehicle/steering``: rack travel (m) and the bicycle angle derived from it (rad)."""
        ns, log_ns = self._times(t, log_time_s)
        pos = [float(rack_m), float(bicycle_angle_rad)]
        msg = self._joint_state(ns, T.BASE_FRAME, T.STEERING_JOINTS, position=pos)
        self._write(T.STEERING, msg, log_ns)

    def command(
        self,
        t: float,
        a: float,
        ddelta: float,
        delta_target: float,
        rack_cmd: float,
        *,
        log_time_s: float | None = None,
    ) -> None:
        """``/control/command``: a (m/s^2), steering rate (rad/s), angle target (rad), rack (m)."""
        ns, log_ns = self._times(t, log_time_s)
        pos = np.array([[float(a), float(ddelta), float(delta_target), float(rack_cmd)]])

        def build(ns_, v):
            return self._joint_state(ns_, T.BASE_FRAME, T.COMMAND_FIELDS, position=v)

        layout = self._layout("command", build, 4)  # the bytes serialize_cdr writes, faster
        self._write_many(T.COMMAND, layout, [log_ns], [ns], pos)

    def ground_truth(
        self,
        t: float,
        state_vector: Sequence[float],
        extras: Mapping[str, float] | Sequence[float] | None = None,
        *,
        log_time_s: float | None = None,
    ) -> None:
        """``/ground_truth/state`` (state + extras by name) and ``/ground_truth/odom``.

        ``state_vector`` = (X, Y, psi, vx, vy, r, delta) as in the dynamic bicycle; ``extras``
        gives every ``extra_state_fields`` value, as a mapping by name or a sequence in order.
        """
        x = np.asarray(state_vector, dtype=np.float64).ravel()
        if x.shape != (len(T.GT_STATE_FIELDS),):
            raise ValueError(
                f"ground_truth state needs {len(T.GT_STATE_FIELDS)} values "
                f"{T.GT_STATE_FIELDS}, got shape {x.shape}"
            )
        names = self.extra_state_fields
        if extras is None:
            if names:
                raise ValueError(f"ground_truth needs extras for {names!r}")
            extras = ()
        if isinstance(extras, Mapping):
            if set(extras) != set(names):
                raise ValueError(
                    f"ground_truth extras {sorted(extras)!r} do not match the declared "
                    f"extra_state_fields {list(names)!r}"
                )
            ex = np.array([float(extras[n]) for n in names], dtype=np.float64)
        else:
            ex = np.asarray(extras, dtype=np.float64).ravel()
            if ex.shape != (len(names),):
                raise ValueError(f"ground_truth extras need {len(names)} values {names!r}")
        ns, log_ns = self._times(t, log_time_s)
        js = self._joint_state(ns, T.MAP_FRAME, self.gt_fields, position=np.concatenate([x, ex]))
        self._write(T.GT_STATE, js, log_ns)
        zero = np.zeros(36)
        odom = self._odometry(ns, x[0], x[1], x[2], x[3], x[4], x[5], zero, zero)
        self._write(T.GT_ODOM, odom, log_ns)

    # ---- batches: many messages of one topic in one call ------------------------------------

    def _layout(self, key: str, build, n_values: int) -> _CdrLayout:
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = _CdrLayout(build, n_values)
        return layout

    def _write_many(self, topic: str, layout: _CdrLayout, log_ns, ns, values) -> None:
        """Write one message per row of ``values`` (stamps ``ns``, log times ``log_ns``), in
        order, serialised from the layout's template."""
        if len(log_ns) == 0:
            return
        blobs = layout.serialize(ns, np.asarray(values, dtype=np.float64).tolist())
        with self._lock:
            conn = self._connection(topic, layout.msgtype)
            if not _append_mcap(self._writer, conn, log_ns, blobs):
                write = self._writer.write
                for log_t, blob in zip(log_ns, blobs, strict=True):
                    write(conn, log_t, blob)
            self.counts[topic] += len(log_ns)
            lo, hi = min(log_ns), max(log_ns)
            self._t_min = lo if self._t_min is None else min(self._t_min, lo)
            self._t_max = hi if self._t_max is None else max(self._t_max, hi)

    def _batch_times(self, t, log_time_s, n: int) -> tuple[list[int], list[int]]:
        ns = _times_ns(t, "stamp")
        if len(ns) != n:
            raise ValueError(f"{n} value rows need {n} stamps, got {len(ns)}")
        log_ns = ns if log_time_s is None else _times_ns(log_time_s, "log_time_s")
        if len(log_ns) != n:
            raise ValueError(f"{n} value rows need {n} log times, got {len(log_ns)}")
        return ns, log_ns

    def ground_truth_batch(self, t, states, extras=None, *, log_time_s=None) -> None:
        """:meth:`ground_truth` for N rows at once: ``t`` (N,), ``states`` (N, 7), ``extras``
        (N, len(extra_state_fields)) in the declared order; the same messages, in row order."""
        x = np.asarray(states, dtype=np.float64)
        n_state, names = len(T.GT_STATE_FIELDS), self.extra_state_fields
        if x.ndim != 2 or x.shape[1] != n_state:
            raise ValueError(f"ground_truth_batch states need shape (N, {n_state}), got {x.shape}")
        n = len(x)
        if extras is None:
            if names:
                raise ValueError(f"ground_truth_batch needs extras for {names!r}")
            extras = np.zeros((n, 0))
        ex = np.asarray(extras, dtype=np.float64).reshape(n, -1)
        if ex.shape[1] != len(names):
            raise ValueError(f"ground_truth_batch extras need {len(names)} columns {names!r}")
        ns, log_ns = self._batch_times(t, log_time_s, n)
        fields = self.gt_fields

        def state_msg(ns_, v):
            return self._joint_state(ns_, T.MAP_FRAME, fields, position=v)

        zero = np.zeros(36)

        def odom_msg(ns_, v):
            return self._odometry_q(ns_, *v, zero, zero)

        js = self._layout("gt_state", state_msg, len(fields))
        self._write_many(T.GT_STATE, js, log_ns, ns, np.concatenate([x, ex], axis=1))
        quat = [yaw_to_quaternion(yaw)[2:] for yaw in x[:, 2].tolist()]
        odom = np.column_stack([x[:, :2], np.array(quat).reshape(n, 2), x[:, 3:6]])
        self._write_many(T.GT_ODOM, self._layout("gt_odom", odom_msg, 7), log_ns, ns, odom)

    def imu_batch(
        self, t, yaw_rate, ax, ay, *, az: float = T.GRAVITY_MPS2, log_time_s=None, **std
    ) -> None:
        """:meth:`imu` for N samples at once, in order (``std``: as :data:`IMU_STD`)."""
        vals = np.column_stack([yaw_rate, ax, ay]).astype(np.float64)
        ns, log_ns = self._batch_times(t, log_time_s, len(vals))
        std = {**IMU_STD, **std}

        def build(ns_, v):
            return self._imu_msg(ns_, *v, az, std["gyro_std"], std["accel_std"])

        key = f"imu {az!r} {sorted(std.items())!r}"
        self._write_many(T.IMU, self._layout(key, build, 3), log_ns, ns, vals)

    def wheel_speeds_batch(self, t, omegas, *, log_time_s=None) -> None:
        """:meth:`wheel_speeds` for N samples at once: ``omegas`` (N, 4) fl, fr, rl, rr."""
        w = np.asarray(omegas, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 4:
            raise ValueError(f"wheel_speeds_batch needs (N, 4) wheel speeds, got {w.shape}")
        ns, log_ns = self._batch_times(t, log_time_s, len(w))

        def build(ns_, v):
            return self._joint_state(ns_, T.BASE_FRAME, T.WHEEL_NAMES, velocity=v)

        self._write_many(T.WHEEL_SPEEDS, self._layout("wheels", build, 4), log_ns, ns, w)

    def steering_batch(self, t, rack_m, bicycle_angle_rad, *, log_time_s=None) -> None:
        """:meth:`steering` for N samples at once."""
        vals = np.column_stack([rack_m, bicycle_angle_rad]).astype(np.float64)
        ns, log_ns = self._batch_times(t, log_time_s, len(vals))

        def build(ns_, v):
            return self._joint_state(ns_, T.BASE_FRAME, T.STEERING_JOINTS, position=v)

        self._write_many(T.STEERING, self._layout("steering", build, 2), log_ns, ns, vals)

    def slam_odom_batch(self, stamp_s, log_time_s, poses, **std) -> None:
        """:meth:`slam_odom` for N samples at once: ``poses`` (N, 6) of x, y, yaw, vx, vy, r
        (``std``: as :data:`SLAM_STD`)."""
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 6:
            raise ValueError(f"slam_odom_batch needs (N, 6) poses, got {p.shape}")
        ns, log_ns = self._batch_times(stamp_s, log_time_s, len(p))
        std = {**SLAM_STD, **std}

        def build(ns_, v):
            return self._slam_msg(ns_, *v, **std)

        quat = [yaw_to_quaternion(yaw)[2:] for yaw in p[:, 2].tolist()]
        vals = np.column_stack([p[:, :2], np.array(quat).reshape(len(p), 2), p[:, 3:6]])
        key = f"slam {sorted(std.items())!r}"
        self._write_many(T.SLAM_ODOM, self._layout(key, build, 7), log_ns, ns, vals)

    def diagnostics(
        self,
        t: float,
        values: Mapping[str, Any],
        *,
        level: int | str = 0,
        message: str = "",
        name: str = "festgp/controller",
        hardware_id: str = "fest18",
        log_time_s: float | None = None,
    ) -> None:
        """``/control/diagnostics``: one DiagnosticStatus with ``values`` as key/value strings.

        Floats are written with ``repr`` (exact round trip); ``level`` is 0-3 or
        ok/warn/error/stale.
        """
        if isinstance(level, str):
            if level.lower() not in DIAG_LEVELS:
                raise ValueError(f"diagnostics level {level!r} not in {list(DIAG_LEVELS)}")
            level = DIAG_LEVELS[level.lower()]
        if int(level) not in DIAG_LEVELS.values():
            raise ValueError(f"diagnostics level {level!r} not in 0..3")
        ns, log_ns = self._times(t, log_time_s)
        kv = _m("diagnostic_msgs/msg/KeyValue")
        items = [
            kv(key=str(k), value=repr(float(v)) if isinstance(v, float | np.floating) else str(v))
            for k, v in values.items()
        ]
        status = _m("diagnostic_msgs/msg/DiagnosticStatus")(
            level=int(level), name=name, message=message, hardware_id=hardware_id, values=items
        )
        msg = _m("diagnostic_msgs/msg/DiagnosticArray")(
            header=_header(ns, T.BASE_FRAME), status=[status]
        )
        self._write(T.DIAGNOSTICS, msg, log_ns)


# ---- reading ---------------------------------------------------------------------------------


class BagTopic(NamedTuple):
    """A topic in a bag: message type and message count."""

    msgtype: str
    count: int


def _check_folder(p: Path) -> None:
    if not p.exists():
        raise LogFileError(p, "no such bag (folder or .mcap file)")
    if p.is_dir() and not (p / "metadata.yaml").exists():
        status = ""
        run = p / RUN_JSON
        if run.exists():
            status = " (festgp_run.json says: "
            status += str(_read_json(run).get("recorder", {}).get("status")) + ")"
        raise LogFileError(p, f"no metadata.yaml: not a rosbag2 folder or never finalised{status}")


def open_reader(path: str | Path) -> Reader:
    """An opened ``rosbags`` Reader on a bag folder, errors as :class:`LogFileError`."""
    p = Path(path)
    _check_folder(p)
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:
        raise LogFileError(p, f"unreadable or corrupt bag: {type(exc).__name__}: {exc}") from exc
    return reader


def bag_topics(path: str | Path) -> dict[str, BagTopic]:
    """Topics in a bag with their message type and count (from the bag's index)."""
    reader = open_reader(path)
    try:
        return {
            name: BagTopic(info.msgtype or "", int(info.msgcount))
            for name, info in reader.topics.items()
        }
    finally:
        reader.close()


def iter_raw(path: str | Path, topics: Iterable[str] | None = None):
    """Yield ``(topic, log_time_ns, message)`` in log-time order; errors as LogFileError."""
    p = Path(path)
    reader = open_reader(p)
    try:
        conns = reader.connections
        if topics is not None:
            wanted = set(topics)
            conns = [c for c in conns if c.topic in wanted]
            if not conns:
                return
        topic = None
        try:
            for conn, log_ns, raw in reader.messages(connections=conns):
                topic = conn.topic
                yield topic, int(log_ns), _TYPESTORE.deserialize_cdr(raw, conn.msgtype)
        except LogFileError:
            raise
        except Exception as exc:
            where = f" on {topic}" if topic else ""
            raise LogFileError(
                p, f"corrupt bag: cannot read messages{where}: {type(exc).__name__}: {exc}", topic
            ) from exc
    finally:
        reader.close()


def verify_bag(path: str | Path) -> bool:
    """Check the bag files against the sizes and SHA-256 sums ``festgp_run.json`` recorded.

    Returns False when there is nothing to check (no run json, e.g. a bag from the car, or one
    never finalised) and True when every file matches; raises :class:`LogFileError` otherwise.
    The mcap format's own chunk CRCs are not written by rosbags, so without this a flipped byte
    inside a message payload would decode silently as a wrong value.
    """
    p = Path(path)
    _check_folder(p)
    if not p.is_dir():
        return False
    files = read_run_metadata(p).get("recorder", {}).get("files") or {}
    for name, want in files.items():
        f = p / name
        if not f.is_file():
            raise LogFileError(p, f"bag file {name} listed in {RUN_JSON} is missing")
        got = _file_digests_one(f)
        if got != want:
            raise LogFileError(
                p,
                f"corrupt bag: {name} does not match the size/SHA-256 recorded in {RUN_JSON} "
                f"({got['bytes']} vs {want.get('bytes')} bytes): the bag was damaged or changed "
                "after it was recorded; record it again or use an intact copy",
            )
    return bool(files)


def read_messages(
    path: str | Path, topics: Iterable[str] | None = None, *, verify: bool = True
) -> dict[str, list[tuple[int, Any]]]:
    """Every message of a bag, by topic: ``{topic: [(log_time_ns, msg), ...]}`` in log-time order.

    Messages are ``rosbags`` dataclasses of the ROS 2 Jazzy types. ``topics`` limits the topics
    read; ``verify`` first checks the files against the checksums in ``festgp_run.json``
    (:func:`verify_bag`). Raises :class:`LogFileError` on a missing, unfinalised or corrupt bag.
    """
    if verify:
        verify_bag(path)
    out: dict[str, list[tuple[int, Any]]] = {}
    for topic, log_ns, msg in iter_raw(path, topics):
        out.setdefault(topic, []).append((log_ns, msg))
    return out


def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf8"))
    except (OSError, ValueError) as exc:
        raise LogFileError(path, f"unreadable run metadata: {exc}") from exc
    if not isinstance(doc, dict):
        raise LogFileError(path, "run metadata is not a JSON object")
    return doc


def recorder_status(path: str | Path) -> tuple[str | None, str | None]:
    """``(status, error)`` the recorder left in ``festgp_run.json`` (``complete``, ``aborted``
    with the error that ended the run, ``recording`` if never finalised); ``(None, None)`` for a
    bag without one."""
    rec = read_run_metadata(path).get("recorder") or {}
    return rec.get("status"), rec.get("error")


def read_run_metadata(path: str | Path) -> dict:
    """The bag's ``festgp_run.json`` (``{}`` for a bag without one, e.g. from the real car)."""
    p = Path(path)
    run = (p if p.is_dir() else p.parent) / RUN_JSON
    return _read_json(run) if run.exists() else {}
