"""Log maps and readers: logs festgp did not write (other topics, types, units, ROS 1, CSV)
read into the same arrays as festgp's own bag; the map's checks; ``festgp logs``."""

from __future__ import annotations

import csv
import importlib.util
import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from test_logs import DOCS, EXTRAS, synthetic_run

from festgp.errors import LogFileError, LogMapError
from festgp.logs import BagRecorder, load_dataset, read_messages
from festgp.logs import topics as T
from festgp.logs.arrays import read_logs
from festgp.logs.inspect import FIT_NEEDS, check_log, inspect_log
from festgp.logs.logmap import (
    CHANNELS,
    default_map,
    load_logmap,
    parse_logmap,
    to_yaml,
)
from festgp.logs.readers import read_series

RATE = 20.0
MSGS = {
    "ackermann_msgs/msg/AckermannDrive": (
        "float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\n"
        "float32 acceleration\nfloat32 jerk\n"
    ),
    "ackermann_msgs/msg/AckermannDriveStamped": (
        "std_msgs/Header header\nackermann_msgs/AckermannDrive drive\n"
    ),
    "fsteam_msgs/msg/CarState": (
        "std_msgs/Header header\nfloat64 x\nfloat64 y\nfloat64 yaw_deg\nfloat64 vx_kmh\n"
        "float64 vy_kmh\nfloat64 yaw_rate_degps\n"
    ),
}
"""Hand-written definitions of the remapped copy's non-standard types."""
WHEELS = ("rr", "rl", "fr", "fl")  # another order than festgp's
RPM = 60.0 / (2.0 * math.pi)
REMAP_YAML = """\
format: festgp_logmap/1
msg_dir: msgs
channels:
  slam.x: {topic: /estimation/state, field: x, unit: m}
  slam.y: {topic: /estimation/state, field: y, unit: m}
  slam.yaw: {topic: /estimation/state, field: yaw_deg, unit: deg}
  slam.vx: {topic: /estimation/state, field: vx_kmh, unit: km/h}
  slam.vy: {topic: /estimation/state, field: vy_kmh, unit: km/h}
  slam.r: {topic: /estimation/state, field: yaw_rate_degps, unit: deg/s}
  imu.r: {topic: /sensors/imu, field: angular_velocity.z, unit: rad/s, frame: frd}
  imu.ax: {topic: /sensors/imu, field: linear_acceleration.x, unit: m/s^2, frame: frd}
  imu.ay: {topic: /sensors/imu, field: linear_acceleration.y, unit: m/s^2, frame: frd}
  wheels.fl: {topic: /can/wheels, field: "velocity[fl]", unit: rpm}
  wheels.fr: {topic: /can/wheels, field: "velocity[fr]", unit: rpm}
  wheels.rl: {topic: /can/wheels, field: "velocity[rl]", unit: rpm}
  wheels.rr: {topic: /can/wheels, field: "velocity[rr]", unit: rpm}
  steering.rack: {topic: /can/steering, field: "position[rack_mm]", unit: mm, optional: true}
  steering.angle: {topic: /can/steering, field: "position[steer]", unit: deg, scale: 0.1}
  command.acceleration: {topic: /cmd, field: drive.acceleration, unit: m/s^2}
  command.steering_rate: {topic: /cmd, field: drive.steering_angle_velocity, unit: rad/s}
  command.steering_angle: {topic: /cmd, field: drive.steering_angle, unit: rad}
ground_truth: {topic: /sim/truth}
"""


# ---- the logs --------------------------------------------------------------------------------


def write_definitions(d):
    """The team's message definitions (``d/msgs``) and its log map (``d/remap.yaml``) in ``d``."""
    for name, text in MSGS.items():
        pkg, _, typ = name.split("/")
        f = d / "msgs" / pkg / "msg" / f"{typ}.msg"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    (d / "remap.yaml").write_text(REMAP_YAML)
    return d


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return write_definitions(tmp_path_factory.mktemp("logmap"))


@pytest.fixture(scope="module")
def original(folder):
    """festgp's own layout: test_logs' synthetic run (NaN samples, a steering gap, SLAM late)."""
    path = folder / "original"
    meta = {"seed": 7, "track": "skidpad", "controller": "mpc"}
    with BagRecorder(path, extra_state_fields=EXTRAS, metadata=meta) as rec:
        synthetic_run(rec)
    return path


def _store(ros1: bool):
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _remapped_messages(original, store, ros1: bool):
    """(topic, msgtype, log_ns, message) of the remapped copy: other topics and types, degrees,
    km/h, rpm, mm, an frd IMU and ackermann_msgs commands."""
    m = store.types

    def header(h):
        stamp = m["builtin_interfaces/msg/Time"](sec=h.stamp.sec, nanosec=h.stamp.nanosec)
        extra = {"seq": 0} if ros1 else {}
        return m["std_msgs/msg/Header"](stamp=stamp, frame_id=h.frame_id, **extra)

    def vec(x, y, z):
        return m["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def joints(h, names, position=(), velocity=()):
        return m["sensor_msgs/msg/JointState"](
            header=header(h),
            name=list(names),
            position=np.asarray(position, float),
            velocity=np.asarray(velocity, float),
            effort=np.zeros(0),
        )

    out = []
    for topic, msgs in read_messages(original).items():
        for log_ns, msg in msgs:
            if topic == T.SLAM_ODOM:
                p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
                yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
                new = m["fsteam_msgs/msg/CarState"](
                    header=header(msg.header),
                    x=p.x,
                    y=p.y,
                    yaw_deg=math.degrees(yaw),
                    vx_kmh=tw.linear.x * 3.6,
                    vy_kmh=tw.linear.y * 3.6,
                    yaw_rate_degps=math.degrees(tw.angular.z),
                )
                out.append(("/estimation/state", "fsteam_msgs/msg/CarState", log_ns, new))
            elif topic == T.IMU:
                w, a = msg.angular_velocity, msg.linear_acceleration
                new = m["sensor_msgs/msg/Imu"](
                    header=header(msg.header),
                    orientation=m["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.array([-1.0] + [0.0] * 8),
                    angular_velocity=vec(-w.x, w.y, -w.z),  # frd: y right, z down
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=vec(a.x, -a.y, -a.z),
                    linear_acceleration_covariance=np.zeros(9),
                )
                out.append(("/sensors/imu", "sensor_msgs/msg/Imu", log_ns, new))
            elif topic == T.WHEEL_SPEEDS:
                by = dict(zip(msg.name, msg.velocity, strict=True))
                rpm = [by[w] * RPM for w in WHEELS]
                new = joints(msg.header, WHEELS, velocity=rpm)
                out.append(("/can/wheels", "sensor_msgs/msg/JointState", log_ns, new))
            elif topic == T.STEERING:
                rack, angle = msg.position
                pos = [10.0 * math.degrees(angle), rack * 1e3]  # steer in 0.1 deg counts
                new = joints(msg.header, ("steer", "rack_mm"), position=pos)
                out.append(("/can/steering", "sensor_msgs/msg/JointState", log_ns, new))
            elif topic == T.COMMAND:
                a, ddelta, delta, _ = msg.position
                drive = m["ackermann_msgs/msg/AckermannDrive"](
                    steering_angle=delta,
                    steering_angle_velocity=ddelta,
                    speed=0.0,
                    acceleration=a,
                    jerk=0.0,
                )
                typ = "ackermann_msgs/msg/AckermannDriveStamped"
                out.append(("/cmd", typ, log_ns, m[typ](header=header(msg.header), drive=drive)))
            elif topic == T.GT_STATE:
                new = joints(msg.header, msg.name, position=msg.position)
                out.append(("/sim/truth", "sensor_msgs/msg/JointState", log_ns, new))
    return sorted(out, key=lambda row: row[2])


def write_remapped(original, path):
    """A ROS 2 copy (sqlite3 storage) of ``original`` under the remapped layout, written with
    rosbags, at ``path``."""
    store = _store(ros1=False)
    conns = {}
    with Writer2(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        for topic, typ, log_ns, msg in _remapped_messages(original, store, ros1=False):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            w.write(conns[topic], log_ns, store.serialize_cdr(msg, typ))
    return path


@pytest.fixture(scope="module")
def remapped(folder, original):
    return write_remapped(original, folder / "remapped")


@pytest.fixture(scope="module")
def bare(folder, original):
    """The ROS 2 copy again, mcap storage, without the message definitions in the bag: only
    the map's msg_dir knows the custom types."""
    path = folder / "bare"
    store = _store(ros1=False)
    conns = {}
    with Writer2(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, typ, log_ns, msg in _remapped_messages(original, store, ros1=False):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, msgdef="", rihs01="RIHS01_00")
            w.write(conns[topic], log_ns, store.serialize_cdr(msg, typ))
    return path


@pytest.fixture(scope="module")
def ros1(folder, original):
    """The same remapped copy as a ROS 1 bag."""
    path = folder / "remapped.bag"
    store = _store(ros1=True)
    conns = {}
    with Writer1(path) as w:
        for topic, typ, log_ns, msg in _remapped_messages(original, store, ros1=True):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            w.write(conns[topic], log_ns, store.serialize_ros1(msg, typ))
    return path


CSV_COLUMNS = {  # column: (dataset array, column index or None, factor)
    "x": ("slam_xy", 0, 1.0),
    "y": ("slam_xy", 1, 1.0),
    "yaw_deg": ("slam_yaw", None, 180.0 / math.pi),
    "vx_kmh": ("slam_v", 0, 3.6),
    "vy": ("slam_v", 1, 1.0),
    "yaw_rate": ("imu_r", None, 1.0),
    "ax": ("imu_a", 0, 1.0),
    "ay": ("imu_a", 1, 1.0),
    "delta_deg": ("steer_rad", None, 180.0 / math.pi),
    "rack_mm": ("rack_m", None, 1e3),
    "a_cmd": ("cmd", 0, 1.0),
    "ddelta_cmd": ("cmd", 1, 1.0),
    "delta_cmd": ("cmd", 2, 1.0),
}


@pytest.fixture(scope="module")
def csv_log(folder, original):
    """A data-logger export of the same run: every channel at 100 Hz, held, on one time column."""
    ds = load_dataset(original, 100.0)
    path = folder / "logger.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_ms", *CSV_COLUMNS, "driver"])
        for i, t in enumerate(ds.t):
            row = [repr(float(t) * 1e3)]
            for arr, j, f in CSV_COLUMNS.values():
                a = getattr(ds, arr)
                row.append(repr(float((a[i] if j is None else a[i, j]) * f)))
            w.writerow([*row, "alice"])
    return path


def _assert_same_arrays(a, b, atol: float) -> None:
    for field in ("t", "v", "steer_rad", "accel_mps2", "xy", "psi", "steer_rate_radps"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape, field
        np.testing.assert_allclose(y, x, rtol=0, atol=atol, err_msg=field)
    for field in ("lap", "valid"):
        np.testing.assert_array_equal(getattr(b, field), getattr(a, field), err_msg=field)
    for field in ("age_s", "pose_age_s", "steer_true_rad"):
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), atol=atol, err_msg=field)


# ---- the default map is festgp's layout --------------------------------------------------------


def test_default_map_reads_festgp_bags_bit_for_bit(original):
    legacy = load_dataset(original, RATE)
    mapped = load_dataset(original, RATE, logmap=default_map())
    for name in (*legacy.ARRAYS, "t", "valid"):
        x, y = getattr(legacy, name), getattr(mapped, name)
        assert x is not None and x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), name
    assert mapped.cmd_fields == legacy.cmd_fields and mapped.gt_fields == legacy.gt_fields
    for key in ("age", "channel_valid"):
        a, b = getattr(legacy, key), getattr(mapped, key)
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), key
    assert (mapped.counts, mapped.dropped, mapped.gap_s) == (
        legacy.counts,
        legacy.dropped,
        legacy.gap_s,
    )
    assert mapped.missing == () and set(mapped.sources) == set(CHANNELS)


def test_channel_table_matches_docs():
    from festgp.logs.logmap import markdown_channels

    assert markdown_channels() in DOCS.read_text()


def test_default_map_yaml_round_trips(tmp_path):
    path = tmp_path / "default.yaml"
    path.write_text(to_yaml(default_map()))
    loaded = load_logmap(path)
    assert dict(loaded.channels) == dict(default_map().channels)
    assert loaded.ground_truth == T.GT_STATE


def test_inspect_proposes_the_default_map_for_festgp_bags(original):
    res = inspect_log(original)
    assert res.is_default and res.unrecognised == ()
    assert dict(res.proposed.channels) == dict(default_map().channels)
    by = {s.topic: s for s in res.topics}
    assert set(by) == set(T.TOPICS)
    assert by[T.IMU].rate_hz == pytest.approx(100.0) and by[T.SLAM_ODOM].rate_hz == pytest.approx(
        10.0
    )
    assert by[T.STEERING].gaps == 1 and by[T.STEERING].max_gap_s == pytest.approx(0.3)
    assert by[T.IMU].duration_s == pytest.approx(2.99)


# ---- other layouts -----------------------------------------------------------------------------


def test_remapped_ros2_copy_gives_the_same_fit_input(original, remapped, folder):
    logmap = load_logmap(folder / "remap.yaml")
    (a,) = read_logs([original], 50.0)
    (b,) = read_logs([remapped], 50.0, logmap=logmap)
    _assert_same_arrays(a, b, atol=1e-6)
    ds = load_dataset(remapped, RATE, logmap=logmap)
    np.testing.assert_allclose(ds.wheel_omega, load_dataset(original, RATE).wheel_omega, atol=1e-9)
    assert ds.missing == ("command.rack",)
    assert ds.sources["slam.vx"] == "/estimation/state vx_kmh [km/h]"
    assert ds.sources["imu.r"] == "/sensors/imu angular_velocity.z [rad/s frd]"


def test_the_smoother_re_reads_a_remapped_log_through_its_map(original, remapped, folder):
    """smooth_log re-reads the log at the IMU rate: through the map the dataset was read with,
    so a team's log is smoothed on the same grid as festgp's own."""
    from festgp.logs.smoother import smooth_log

    logmap = load_logmap(folder / "remap.yaml")
    ds_a, ds_b = load_dataset(original, 20.0), load_dataset(remapped, 20.0, logmap=logmap)
    assert ds_b.logmap is logmap
    (va, sa), (vb, sb) = smooth_log(ds_a), smooth_log(ds_b)
    np.testing.assert_allclose(vb, va, atol=1e-5)
    np.testing.assert_allclose(sb, sa, atol=1e-5)


def test_bag_without_definitions_reads_through_the_msg_dir(original, bare, folder):
    logmap = load_logmap(folder / "remap.yaml")
    (a,) = read_logs([original], 50.0)
    (b,) = read_logs([bare], 50.0, logmap=logmap)
    _assert_same_arrays(a, b, atol=1e-6)


def test_ros1_copy_gives_the_same_fit_input(original, ros1, folder):
    logmap = load_logmap(folder / "remap.yaml")
    (a,) = read_logs([original], 50.0)
    (b,) = read_logs([ros1], 50.0, logmap=logmap)
    _assert_same_arrays(a, b, atol=1e-6)


def test_csv_export_within_one_percent(original, csv_log):
    proposed = inspect_log(csv_log).proposed
    assert (proposed.time_column, proposed.time_unit) == ("time_ms", "ms")
    assert proposed.channels["slam.yaw"].unit == "deg"
    assert proposed.channels["slam.vx"].unit == "km/h"
    assert proposed.channels["steering.rack"].unit == "mm"
    (a,) = read_logs([original], RATE)
    (b,) = read_logs([csv_log], RATE, logmap=proposed)
    common = np.intersect1d(np.round(a.t, 6), np.round(b.t, 6))
    ia, ib = np.searchsorted(np.round(a.t, 6), common), np.searchsorted(np.round(b.t, 6), common)
    assert common.size > 0.9 * a.t.size
    ok = a.valid[ia] & b.valid[ib]
    for field in ("v", "steer_rad", "accel_mps2", "xy", "psi", "steer_rate_radps"):
        x, y = getattr(a, field)[ia][ok], getattr(b, field)[ib][ok]
        scale = np.max(np.abs(x), axis=0)
        assert np.all(np.abs(y - x) <= 0.01 * scale), field


def test_rack_only_gives_the_angle_through_the_ackermann_table(original, car):
    m = default_map()
    channels = {k: v for k, v in m.channels.items() if k != "steering.angle"}
    ds = load_dataset(original, RATE, logmap=type(m)(channels=channels))
    ch = car.params.chassis
    want = np.asarray(car.ackermann.bicycle_angle(ds.rack_m, ch.track_width_m, ch.wheelbase_m))
    np.testing.assert_array_equal(ds.steer_rad, want)
    assert ds.steer_rad[ds.rack_m > 1e-3].min() > 0.0
    assert "Ackermann" in ds.sources["steering.angle"]
    assert "steering.angle" in ds.missing


# ---- missing channels and bad maps ----------------------------------------------------------


def test_missing_optional_channels_run_and_are_reported(original):
    m = default_map()
    drop = {"wheels.fl", "wheels.fr", "wheels.rl", "wheels.rr", "steering.rack", "steering.angle"}
    small = type(m)(channels={k: v for k, v in m.channels.items() if k not in drop})
    ds = load_dataset(original, RATE, logmap=small)
    assert ds.wheel_omega is None and ds.steer_rad is None
    assert set(ds.missing) == drop
    (log,) = read_logs([original], RATE, logmap=small, steering="command")
    assert np.isfinite(log.steer_rad).all()
    with pytest.raises(LogFileError, match="steering='measured' needs"):
        read_logs([original], RATE, logmap=small)
    report = check_log(original, small)
    assert "yaw_inertia" not in report.identifiable()
    assert report.parameters["steering_gain"].startswith("not identifiable: no steering.angle")
    assert report.uses["validate"] == "yes"
    assert set(report.missing) == drop


def test_check_reports_present_channels_and_identifiable_parameters(remapped, folder):
    from festgp.sysid.params import PARAMETERS

    assert set(FIT_NEEDS) == set(PARAMETERS)
    report = check_log(remapped, load_logmap(folder / "remap.yaml"))
    assert report.present["command.acceleration"] == "/cmd drive.acceleration [m/s^2]"
    assert report.missing == ("command.rack",)
    assert report.rows > 10 and report.error is None
    for name in PARAMETERS:  # the synthetic run turns one way and stays below the grip limit
        assert not report.parameters[name].startswith("not identifiable"), name
    assert report.parameters["tyre_peak_front"].startswith("weakly identifiable")
    assert "steering_offset" in report.table()


def test_inspect_recognises_ackermann_commands(remapped, folder):
    res = inspect_log(remapped, folder / "msgs")
    cmd = res.proposed.channels["command.acceleration"]
    assert (cmd.topic, cmd.field) == ("/cmd", "drive.acceleration")
    assert res.proposed.channels["imu.r"].topic == "/sensors/imu"
    assert res.proposed.ground_truth == "/sim/truth"
    assert "slam.vx" in res.unrecognised  # a custom state message: mapped by hand
    assert not res.is_default


def _map(tmp_path, text: str):
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return path


def _replace(line_from: str, line_to: str) -> str:
    assert line_from in REMAP_YAML
    return REMAP_YAML.replace(line_from, line_to).replace("msg_dir: msgs", "msg_dir: ../msgs")


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (
            ("  slam.vx: {topic: /estimation/state, field: vx_kmh, unit: km/h}\n", ""),
            r"field 'channels\.slam\.vx': required channel missing",
        ),
        (
            ("unit: km/h}", "unit: deg}"),
            r"'channels\.slam\.vx\.unit': cannot convert 'deg' \(a unit of angle\) to a speed",
        ),
        (("unit: km/h}", "unit: furlong/fortnight}"), r"cannot convert .* \(an unknown unit\)"),
        (
            ("field: vx_kmh,", "field: vx_kmh, units: km/h,"),
            r"'channels\.slam\.vx': unknown key 'units'",
        ),
        (("wheels.fl:", "wheels.front_left:"), r"'channels\.wheels\.front_left': unknown channel"),
        (
            (
                "command.acceleration: {topic: /cmd,",
                "command.acceleration: {topic: /cmd, optional: true,",
            ),
            r"'channels\.command\.acceleration': is required by the dataset",
        ),
        (("frame: frd}", "frame: ned}"), r"unknown frame 'ned'"),
    ],
)
def test_bad_maps_name_the_entry(folder, edit, pattern):
    sub = folder / "bad"
    sub.mkdir(exist_ok=True)
    with pytest.raises(LogMapError, match=pattern):
        load_logmap(_map(sub, _replace(*edit)))


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (
            (
                "topic: /sensors/imu, field: angular_velocity.z",
                "topic: /imu, field: angular_velocity.z",
            ),
            r"field 'channels\.imu\.r': topic '/imu' of the map .* is not in the log \(log has: ",
        ),
        (
            ("field: angular_velocity.z", "field: angular_velocity.q"),
            r"field 'channels\.imu\.r': field 'angular_velocity\.q': geometry_msgs/msg/Vector3 has "
            r"no 'q' \(has \['x', 'y', 'z'\]\)",
        ),
        (
            ('"velocity[fl]"', '"velocity[front_left]"'),
            r"'channels\.wheels\.fl': field 'velocity\[front_left\]': message 0 has names "
            r"\['rr', 'rl', 'fr', 'fl'\], lacks 'front_left'",
        ),
        (
            ("msg_dir: msgs\n", ""),
            r"'channels\.slam\.x': message type fsteam_msgs/msg/CarState of /estimation/state is "
            r"unknown: put its \.msg files in the map's msg_dir",
        ),
    ],
)
def test_map_against_the_log_names_the_entry(folder, bare, edit, pattern):
    sub = folder / "bad"
    sub.mkdir(exist_ok=True)
    logmap = load_logmap(_map(sub, _replace(*edit)))
    with pytest.raises(LogMapError, match=pattern):
        read_series(bare, logmap)


def test_parquet_without_pyarrow_or_pandas_is_one_clear_error(tmp_path):
    if any(importlib.util.find_spec(m) for m in ("pyarrow", "pandas")):
        pytest.skip("pyarrow or pandas is installed")
    path = tmp_path / "log.parquet"
    path.write_bytes(b"PAR1")
    with pytest.raises(LogFileError, match="reading Parquet needs pyarrow or pandas"):
        read_series(path, default_map())


def test_bad_map_text(tmp_path):
    with pytest.raises(LogMapError, match=r"m\.yaml: field 'colour': unknown key"):
        parse_logmap({"colour": 1, "channels": {}}, tmp_path / "m.yaml")
    with pytest.raises(LogMapError, match=r"field 'msg_dir': no such folder"):
        parse_logmap({**default_map_dict(), "msg_dir": "nope"}, tmp_path / "m.yaml")


def default_map_dict():
    from festgp.logs.logmap import to_dict

    return to_dict(default_map())


# ---- command line ------------------------------------------------------------------------------


def test_cli_inspect_writes_a_map_that_check_reads(original, tmp_path, run_cli):
    out = tmp_path / "proposed.yaml"
    code, text, err = run_cli(["logs", "inspect", str(original), "--out", str(out)])
    assert code == 0, err
    assert "proposed map: festgp's own layout" in text and "/slam/odom" in text
    assert dict(load_logmap(out).channels) == dict(default_map().channels)
    code, text, err = run_cli(["logs", "check", str(original), "--map", str(out)])
    assert code == 0, err
    assert "yaw_inertia" in text and "command.acceleration" in text
