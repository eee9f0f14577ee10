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

    def _write(self, topic: str, msg, log_ns: int) -> None:
        data = _TYPESTORE.serialize_cdr(msg, msg.__msgtype__)
        with self._lock:
            if self.closed:
                raise RuntimeError(f"{self.path}: bag is closed; cannot record {topic}")
            conn = self._conns.get(topic)
            if conn is None:
                conn = self._writer.add_connection(topic, msg.__msgtype__, typestore=_TYPESTORE)
                self._conns[topic] = conn
                self.counts[topic] = 0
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
        g = "geometry_msgs/msg/"
        qx, qy, qz, qw = yaw_to_quaternion(yaw)
        pose = _m(g + "Pose")(
            position=_m(g + "Point")(x=float(x), y=float(y), z=0.0),
            orientation=_m(g + "Quaternion")(x=qx, y=qy, z=qz, w=qw),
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
        pos_std: float = 0.05,
        yaw_std: float = 0.01,
        vel_std: float = 0.1,
        yaw_rate_std: float = 0.02,
    ) -> None:
        """``/slam/odom``: pose valid at ``stamp_s``, arriving at ``log_time_s`` (s).

        Position (m) and yaw (rad) in ``map``; vx, vy (m/s), r (rad/s) in ``base_link``.
        The standard deviations fill the covariance diagonals (z, roll, pitch: unobserved).
        """
        ns, log_ns = to_ns(stamp_s, "stamp_s"), to_ns(log_time_s, "log_time_s")
        u = T.UNOBSERVED_VARIANCE
        pose_cov = _diag6([pos_std**2, pos_std**2, u, u, u, yaw_std**2])
        twist_cov = _diag6([vel_std**2, vel_std**2, u, u, u, yaw_rate_std**2])
        msg = self._odometry(ns, x, y, yaw, vx, vy, r, pose_cov, twist_cov)
        self._write(T.SLAM_ODOM, msg, log_ns)

    def imu(
        self,
        t: float,
        yaw_rate: float,
        ax: float,
        ay: float,
        *,
        az: float = T.GRAVITY_MPS2,
        gyro_std: float = 0.005,
        accel_std: float = 0.05,
        log_time_s: float | None = None,
    ) -> None:
        """``/imu/data``: yaw rate (rad/s) and body accelerations (m/s^2); no orientation."""
        ns, log_ns = self._times(t, log_time_s)
        g = "geometry_msgs/msg/"
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        msg = _m("sensor_msgs/msg/Imu")(
            header=_header(ns, T.IMU_FRAME),
            orientation=_m(g + "Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation,
            angular_velocity=_m(g + "Vector3")(x=0.0, y=0.0, z=float(yaw_rate)),
            angular_velocity_covariance=np.diag([gyro_std**2] * 3).ravel(),
            linear_acceleration=_m(g + "Vector3")(x=float(ax), y=float(ay), z=float(az)),
            linear_acceleration_covariance=np.diag([accel_std**2] * 3).ravel(),
        )
        self._write(T.IMU, msg, log_ns)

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
        pos = [float(a), float(ddelta), float(delta_target), float(rack_cmd)]
        msg = self._joint_state(ns, T.BASE_FRAME, T.COMMAND_FIELDS, position=pos)
        self._write(T.COMMAND, msg, log_ns)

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
