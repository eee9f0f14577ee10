"""Run logs: rosbag2 (mcap) round trip, dataset alignment, durability and error handling."""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from festgp.errors import InputFileError, LogFileError
from festgp.logs import (
    DATASET_TOPICS,
    BagRecorder,
    LogDataset,
    bag_topics,
    load_dataset,
    read_messages,
    read_run_metadata,
    verify_bag,
)
from festgp.logs import topics as T
from festgp.logs.bag import stamp_ns

DOCS = Path(__file__).resolve().parents[1] / "docs" / "logs.md"
NS = 1_000_000_000
DURATION = 3.0
SLAM_OFFSET = 0.02  # SLAM stamps at 0.02 + 0.1 j: off the 20 Hz grid, to make the hold visible
GT_OFFSET = 0.005  # ground truth at 0.005 + 0.01 k: grid times fall between samples
IMU_NAN = (150, 151)  # IMU samples with NaN (t = 1.50, 1.51)
WHEEL_NAN = (40,)
STEER_GAP = range(201, 230)  # steering samples 2.01 .. 2.29 never recorded
EXTRAS = ("slip_fl", "slip_rr")


def psi_true(t):
    """Yaw that crosses +pi at t = 0.28 s (wrapped to [-pi, pi))."""
    return (3.0 + 0.5 * np.asarray(t) + math.pi) % (2 * math.pi) - math.pi


def synthetic_run(rec: BagRecorder) -> dict[str, list]:
    """A few seconds at the real rates; each sample's values encode its own time or index."""
    sent: dict[str, list] = {k: [] for k in T.TOPICS}
    n100 = round(DURATION * 100)
    for k in range(n100):
        t = k / 100
        imu = (0.001 * k, 0.01 * k, -0.02 * k)
        if k in IMU_NAN:
            imu = (math.nan, 0.0, 0.0)
        rec.imu(t, *imu)
        sent[T.IMU].append((t, t, imu))
        w = [10.0 + k, 20.0 + k, 30.0 + k, 40.0 + k]
        if k in WHEEL_NAN:
            w[2] = math.nan
        rec.wheel_speeds(t, w)
        sent[T.WHEEL_SPEEDS].append((t, t, tuple(w)))
        if k not in STEER_GAP:
            rec.steering(t, 1e-4 * k, 1e-3 * k)
            sent[T.STEERING].append((t, t, (1e-4 * k, 1e-3 * k)))
        tg = GT_OFFSET + t
        x = (5.0 * tg, -1.0 * tg, float(psi_true(tg)), 5.0, 0.1, 0.5, 0.01 * k)
        ex = {"slip_fl": 0.001 * k, "slip_rr": -0.002 * k}
        rec.ground_truth(tg, x, ex)
        sent[T.GT_STATE].append((tg, tg, (*x, ex["slip_fl"], ex["slip_rr"])))
        sent[T.GT_ODOM].append((tg, tg, x))
        if k % 5 == 0:
            i = k // 5
            cmd = (0.1 * i, -0.01 * i, 0.02 * i, 0.001 * i)
            rec.command(t, *cmd)
            sent[T.COMMAND].append((t, t, cmd))
            diag = {"solve_time_s": 0.001 * (i + 1), "status": "solved", "iterations": i}
            rec.diagnostics(t, diag, level="ok" if i % 7 else "warn")
            sent[T.DIAGNOSTICS].append((t, t, diag))
        if k % 10 == 0:
            j = k // 10
            ts = SLAM_OFFSET + j / 10
            slam = (100.0 + j, 200.0 + j, 0.1 * j - 1.0, 5.0 + j, 0.01 * j, 0.02 * j)
            rec.slam_odom(ts, ts + T.SLAM_LATENCY_S, *slam, pos_std=0.05, yaw_std=0.01)
            sent[T.SLAM_ODOM].append((ts, ts + T.SLAM_LATENCY_S, slam))
    return sent


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "run_000"
    meta = {"seed": 7, "track": "skidpad", "controller": "mpc", "plant_yaml": "mass_kg: 190.0\n"}
    with BagRecorder(path, extra_state_fields=EXTRAS, metadata=meta) as rec:
        sent = synthetic_run(rec)
    return path, sent


@pytest.fixture(scope="module")
def ds(run):
    return load_dataset(run[0], rate_hz=20.0)


def _ns(t: float) -> int:
    return round(t * NS)


# ---- bag round trip --------------------------------------------------------------------------


def test_bag_layout_and_topics(run):
    path, sent = run
    assert (path / "metadata.yaml").is_file() and (path / f"{path.name}.mcap").is_file()
    topics = bag_topics(path)
    assert set(topics) == set(T.TOPICS)
    for name, spec in T.TOPICS.items():
        assert topics[name].msgtype == spec.msgtype
        assert topics[name].count == len(sent[name]), name
    meta = read_run_metadata(path)
    assert meta["run"]["seed"] == 7 and meta["run"]["plant_yaml"] == "mass_kg: 190.0\n"
    assert meta["recorder"]["status"] == "complete"
    assert meta["recorder"]["gt_state_fields"] == [*T.GT_STATE_FIELDS, *EXTRAS]
    assert meta["recorder"]["message_counts"] == {k: len(v) for k, v in sent.items()}
    assert verify_bag(path) is True


def test_every_message_round_trips(run):
    path, sent = run
    got = read_messages(path)
    assert {k: len(v) for k, v in got.items()} == {k: len(v) for k, v in sent.items()}
    for topic, rows in sent.items():
        msgs = got[topic]
        assert [lt for lt, _ in msgs] == sorted(lt for lt, _ in msgs)  # log-time order
        assert [stamp_ns(m) for _, m in msgs] == [_ns(s) for s, _, _ in rows], topic
        assert [lt for lt, _ in msgs] == [_ns(lt) for _, lt, _ in rows], topic

    def vals(topic, fn):
        return np.array([fn(m) for _, m in got[topic]], dtype=float)

    def want(topic):
        return np.array([v for _, _, v in sent[topic]], dtype=float)

    imu = vals(
        T.IMU,
        lambda m: (m.angular_velocity.z, m.linear_acceleration.x, m.linear_acceleration.y),
    )
    np.testing.assert_array_equal(imu, want(T.IMU))  # NaN == NaN here
    m0 = got[T.IMU][0][1]
    assert m0.orientation_covariance[0] == -1.0 and m0.header.frame_id == T.IMU_FRAME
    assert m0.linear_acceleration.z == T.GRAVITY_MPS2

    wheels = vals(T.WHEEL_SPEEDS, lambda m: m.velocity)
    np.testing.assert_array_equal(wheels, want(T.WHEEL_SPEEDS))
    assert list(got[T.WHEEL_SPEEDS][0][1].name) == list(T.WHEEL_NAMES)
    np.testing.assert_array_equal(vals(T.STEERING, lambda m: m.position), want(T.STEERING))
    np.testing.assert_array_equal(vals(T.COMMAND, lambda m: m.position), want(T.COMMAND))
    assert list(got[T.COMMAND][0][1].name) == list(T.COMMAND_FIELDS)
    np.testing.assert_array_equal(vals(T.GT_STATE, lambda m: m.position), want(T.GT_STATE))
    assert list(got[T.GT_STATE][0][1].name) == [*T.GT_STATE_FIELDS, *EXTRAS]

    def odom(m):
        q = m.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))
        tw = m.twist.twist
        p = m.pose.pose.position
        return p.x, p.y, yaw, tw.linear.x, tw.linear.y, tw.angular.z

    np.testing.assert_allclose(vals(T.SLAM_ODOM, odom), want(T.SLAM_ODOM), rtol=0, atol=1e-12)
    np.testing.assert_allclose(vals(T.GT_ODOM, odom), want(T.GT_ODOM)[:, :6], rtol=0, atol=1e-12)
    slam = got[T.SLAM_ODOM][3][1]
    assert (slam.header.frame_id, slam.child_frame_id) == (T.MAP_FRAME, T.BASE_FRAME)
    cov = slam.pose.covariance.reshape(6, 6)
    np.testing.assert_allclose(np.diag(cov), [0.05**2, 0.05**2, 1e6, 1e6, 1e6, 0.01**2])
    assert np.count_nonzero(cov - np.diag(np.diag(cov))) == 0

    diag = got[T.DIAGNOSTICS]
    for (_, _, want_kv), (_, m) in zip(sent[T.DIAGNOSTICS], diag, strict=True):
        kv = {v.key: v.value for v in m.status[0].values}
        assert float(kv["solve_time_s"]) == want_kv["solve_time_s"]  # repr: exact
        assert kv["status"] == "solved" and int(kv["iterations"]) == want_kv["iterations"]
    assert [m.status[0].level for _, m in diag[:8]] == [1, 0, 0, 0, 0, 0, 0, 1]


def test_slam_latency_is_visible_in_the_bag(run):
    msgs = read_messages(run[0], [T.SLAM_ODOM])[T.SLAM_ODOM]
    lat = {lt - stamp_ns(m) for lt, m in msgs}
    assert lat == {_ns(T.SLAM_LATENCY_S)}


# ---- dataset ---------------------------------------------------------------------------------


def test_dataset_grid_and_shapes(ds):
    # Span: SLAM starts last (first stamp 0.02 -> grid 0.05) and ends first (last stamp 2.92).
    assert ds.t[0] == pytest.approx(0.05) and ds.t[-1] == pytest.approx(2.90)
    n = 58
    assert len(ds) == n and np.all(np.diff(ds.stamp_ns) == NS // 20)
    assert ds.slam_xy.shape == (n, 2) and ds.slam_yaw.shape == (n,) and ds.slam_v.shape == (n, 3)
    assert ds.imu_r.shape == (n,) and ds.imu_a.shape == (n, 2)
    assert ds.wheel_omega.shape == (n, 4) and ds.rack_m.shape == ds.steer_rad.shape == (n,)
    assert ds.cmd.shape == (n, 4) and ds.cmd_fields == T.COMMAND_FIELDS
    assert ds.gt_state.shape == (n, 9) and ds.gt_fields == (*T.GT_STATE_FIELDS, *EXTRAS)
    assert ds.meta["run"]["track"] == "skidpad"
    assert ds.topics == (*DATASET_TOPICS, T.GT_STATE)
    for name in LogDataset.ARRAYS:
        assert np.isfinite(getattr(ds, name)).all(), name


def test_zero_order_hold_by_stamp_hand_computed(ds):
    i = int(np.flatnonzero(np.isclose(ds.t, 0.50))[0])
    # SLAM stamps 0.02, 0.12, ..., 0.42, 0.52: at t = 0.50 the latest stamp <= t is 0.42 (j = 4),
    # although that pose only arrived at 0.52 (log time). No look-ahead to 0.52.
    np.testing.assert_array_equal(ds.slam_xy[i], [104.0, 204.0])
    assert ds.slam_yaw[i] == pytest.approx(0.1 * 4 - 1.0, abs=1e-12)
    np.testing.assert_allclose(ds.slam_v[i], [9.0, 0.04, 0.08], atol=1e-12)
    assert ds.age[T.SLAM_ODOM][i] == pytest.approx(0.08)
    # Commands at 0.05 i: at t = 0.50 the sample stamped exactly 0.50 (i = 10) is held (<=).
    np.testing.assert_allclose(ds.cmd[i], [1.0, -0.1, 0.2, 0.01], atol=1e-12)
    # 100 Hz channels: sample k = 50.
    assert ds.imu_r[i] == pytest.approx(0.050) and ds.wheel_omega[i, 0] == 60.0
    assert ds.rack_m[i] == pytest.approx(50e-4) and ds.steer_rad[i] == pytest.approx(0.050)


def test_hold_never_looks_ahead(ds, run):
    """For every row and channel the held sample is the latest one stamped <= t."""
    sent = run[1]
    for topic, got in [(T.SLAM_ODOM, ds.slam_xy[:, 0]), (T.COMMAND, ds.cmd[:, 0])]:
        stamps = np.array([s for s, _, _ in sent[topic]])
        first = np.array([v[0] for _, _, v in sent[topic]])
        idx = np.searchsorted(stamps, ds.t + 1e-12, side="right") - 1
        np.testing.assert_array_equal(got, first[idx])
        assert np.all(stamps[idx] <= ds.t + 1e-12) and np.all(ds.age[topic] >= 0)


def test_log_time_alignment_sees_latency(run):
    d = load_dataset(run[0], align="log_time")
    i = int(np.flatnonzero(np.isclose(d.t, 0.50))[0])
    # By arrival: logged 0.12, 0.22, ..., 0.42 (stamp 0.32, j = 3) at t = 0.50.
    np.testing.assert_array_equal(d.slam_xy[i], [103.0, 203.0])
    assert d.t[0] == pytest.approx(0.15)  # the first pose arrives at 0.12


def test_ground_truth_is_interpolated_across_the_wrap(ds):
    # Samples at 0.005 + 0.01 k, grid on 0.05: exact linear interpolation of X, Y.
    np.testing.assert_allclose(ds.gt("X"), 5.0 * ds.t, atol=1e-12)
    np.testing.assert_allclose(ds.gt("Y"), -ds.t, atol=1e-12)
    np.testing.assert_allclose(ds.gt("delta"), (ds.t - GT_OFFSET), atol=1e-12)
    np.testing.assert_allclose(ds.gt("slip_rr"), -0.2 * (ds.t - GT_OFFSET), atol=1e-12)
    # psi crosses +pi at t = 0.283 between samples; unwrapping keeps it exact.
    err = (ds.gt("psi") - psi_true(ds.t) + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(err, 0.0, atol=1e-12)
    assert np.all(np.abs(ds.gt("psi")) <= math.pi)


def test_nan_samples_dropped_with_count(ds):
    assert ds.dropped[T.IMU] == len(IMU_NAN)
    assert ds.dropped[T.WHEEL_SPEEDS] == len(WHEEL_NAN)
    assert ds.dropped[T.SLAM_ODOM] == ds.dropped[T.COMMAND] == 0
    assert ds.counts[T.IMU] == 300
    # t = 1.50: IMU samples 150 and 151 are NaN, so sample 149 is held.
    i = int(np.flatnonzero(np.isclose(ds.t, 1.50))[0])
    assert ds.imu_r[i] == pytest.approx(0.149) and ds.age[T.IMU][i] == pytest.approx(0.01)
    assert ds.valid[i]  # a 10 ms hold is within the 30 ms gap threshold


def test_gap_becomes_invalid_mask(ds):
    assert ds.gap_s[T.STEERING] == pytest.approx(0.03)
    bad = ds.t[~ds.channel_valid[T.STEERING]]
    np.testing.assert_allclose(bad, [2.05, 2.10, 2.15, 2.20, 2.25])
    np.testing.assert_array_equal(ds.valid, np.logical_and.reduce(list(ds.channel_valid.values())))
    assert (~ds.valid).sum() == 5
    i = int(np.flatnonzero(np.isclose(ds.t, 2.20))[0])
    assert ds.rack_m[i] == pytest.approx(200e-4)  # still held from 2.00, but flagged


def test_npz_round_trip(ds, tmp_path):
    out = ds.to_npz(tmp_path / "run.npz")
    back = LogDataset.from_npz(out)
    assert len(back) == len(ds) and back.gt_fields == ds.gt_fields and back.meta == ds.meta
    for name in ("t", "stamp_ns", "valid", *LogDataset.ARRAYS):
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    for topic in ds.topics:
        np.testing.assert_array_equal(back.channel_valid[topic], ds.channel_valid[topic])
    assert back.dropped == ds.dropped
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(LogFileError, match=r"bad\.npz"):
        LogDataset.from_npz(tmp_path / "bad.npz")


# ---- durability ------------------------------------------------------------------------------


def test_body_that_raises_still_leaves_a_readable_bag(tmp_path):
    path = tmp_path / "crashed"
    with pytest.raises(ZeroDivisionError), BagRecorder(path, metadata={"seed": 1}) as rec:
        for k in range(25):
            rec.imu(k / 100, 0.1 * k, 0.0, 0.0)
            rec.command(k / 100, 1.0, 0.0, 0.0, 0.0)
        _ = 1 / 0
    got = read_messages(path)
    assert len(got[T.IMU]) == 25 and len(got[T.COMMAND]) == 25
    assert got[T.IMU][-1][1].angular_velocity.z == pytest.approx(2.4)
    rj = read_run_metadata(path)["recorder"]
    assert rj["status"] == "aborted" and rj["error"].startswith("ZeroDivisionError")
    with pytest.raises(RuntimeError, match="closed"):
        rec.imu(1.0, 0.0, 0.0, 0.0)


def test_keyboard_interrupt_and_explicit_close(tmp_path):
    path = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt), BagRecorder(path) as rec:
        rec.steering(0.0, 0.001, 0.01)
        raise KeyboardInterrupt
    assert bag_topics(path) == {T.STEERING: (T.TOPICS[T.STEERING].msgtype, 1)}
    rec2 = BagRecorder(tmp_path / "explicit")
    rec2.wheel_speeds(0.5, [1, 2, 3, 4])
    assert read_run_metadata(tmp_path / "explicit")["recorder"]["status"] == "recording"
    rec2.close()
    rec2.close()  # idempotent
    assert bag_topics(tmp_path / "explicit")[T.WHEEL_SPEEDS].count == 1


def test_existing_folder_is_not_overwritten(tmp_path):
    path = tmp_path / "bag"
    with BagRecorder(path) as rec:
        rec.imu(0.0, 1.0, 0.0, 0.0)
    with pytest.raises(LogFileError, match="already exists"):
        BagRecorder(path)
    assert bag_topics(path)[T.IMU].count == 1  # untouched
    with BagRecorder(path, overwrite=True) as rec:
        rec.imu(0.0, 2.0, 0.0, 0.0)
        rec.imu(0.01, 2.0, 0.0, 0.0)
    assert bag_topics(path)[T.IMU].count == 2
    precious = tmp_path / "notes"
    precious.mkdir()
    (precious / "thesis.tex").write_text("x")
    with pytest.raises(LogFileError, match="not deleting"):
        BagRecorder(precious, overwrite=True)
    assert (precious / "thesis.tex").exists()


def test_bad_arguments_rejected_before_anything_is_written(tmp_path):
    with pytest.raises(TypeError, match="metadata"):
        BagRecorder(tmp_path / "a", metadata={"f": object()})
    with pytest.raises(ValueError, match="extra_state_fields"):
        BagRecorder(tmp_path / "b", extra_state_fields=("psi",))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with BagRecorder(tmp_path / "c", extra_state_fields=("slip",)) as rec:
        with pytest.raises(ValueError, match="extras"):
            rec.ground_truth(0.0, np.zeros(7))
        with pytest.raises(ValueError, match="4 values"):
            rec.wheel_speeds(0.0, [1, 2, 3])
        with pytest.raises(ValueError, match=">= 0"):
            rec.imu(-0.1, 0.0, 0.0, 0.0)
        with pytest.raises(ValueError, match="finite"):
            rec.imu(math.nan, 0.0, 0.0, 0.0)


def _raw_by_topic(path) -> dict[str, list[tuple[int, bytes]]]:
    from festgp.logs.bag import open_reader

    reader = open_reader(path)
    try:
        out: dict[str, list[tuple[int, bytes]]] = {}
        for conn, log_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((int(log_ns), bytes(raw)))
        return out
    finally:
        reader.close()


def test_batches_write_the_same_messages_as_one_at_a_time(tmp_path):
    """Each ``*_batch`` method writes, byte for byte, the messages (and log times) that the
    one-message method writes row by row, NaN, -0.0 and a yaw across +-pi included."""
    rng = np.random.default_rng(3)
    n = 7
    t = 12.5 + 0.01 * np.arange(n) + 1e-4 / 3
    arrive = t + 0.1
    states = rng.normal(0.0, 3.0, (n, 7))
    states[:, 2] = [3.1, -3.1, math.pi, -0.0, 0.5, -2.0, 1e-9]
    states[3, 4] = math.nan
    extras = rng.normal(0.0, 1.0, (n, 2))
    vals = rng.normal(0.0, 2.0, (n, 6))
    vals[1, 0] = -0.0
    one, many = tmp_path / "one", tmp_path / "many"
    with BagRecorder(one, extra_state_fields=EXTRAS) as rec:
        for i in range(n):
            rec.ground_truth(t[i], states[i], extras[i])
            rec.imu(t[i], *vals[i, :3], log_time_s=arrive[i])
            rec.wheel_speeds(t[i], vals[i, :4])
            rec.steering(t[i], vals[i, 4], vals[i, 5], log_time_s=arrive[i])
            rec.slam_odom(t[i], arrive[i], *vals[i])
            rec.slam_odom(t[i], arrive[i], *vals[i], pos_std=0.5)
            with rec._lock:  # the command as serialize_cdr writes it (command() uses a layout)
                pos = [float(v) for v in vals[i, :4]]
                msg = rec._joint_state(round(t[i] * NS), T.BASE_FRAME, T.COMMAND_FIELDS, pos)
            rec._write(T.COMMAND, msg, round(t[i] * NS))
    with BagRecorder(many, extra_state_fields=EXTRAS) as rec:
        rec.ground_truth_batch(t, states, extras)
        rec.imu_batch(t, vals[:, 0], vals[:, 1], vals[:, 2], log_time_s=arrive)
        rec.wheel_speeds_batch(t, vals[:, :4])
        rec.steering_batch(t, vals[:, 4], vals[:, 5], log_time_s=arrive)
        for i in range(n):  # alternating settings: each keeps its own layout
            rec.slam_odom_batch(t[i : i + 1], arrive[i : i + 1], vals[i : i + 1])
            rec.slam_odom_batch(t[i : i + 1], arrive[i : i + 1], vals[i : i + 1], pos_std=0.5)
        for i in range(n):
            rec.command(t[i], *vals[i, :4])
        rec.imu_batch([], [], [], [])  # nothing to write: no connection, no count
    a, b = _raw_by_topic(one), _raw_by_topic(many)
    assert set(a) == set(b) and len(a) == 7
    for topic in a:
        assert a[topic] == b[topic], topic
    counts = read_run_metadata(many)["recorder"]["message_counts"]
    assert counts == {k: len(v) for k, v in a.items()}


def test_batches_fill_and_close_mcap_chunks_like_single_messages(tmp_path):
    """Enough batched messages for several 1 MiB chunks, interleaved over two topics: read
    back in log-time order exactly as written one at a time."""
    n = 3000
    t = 0.001 * np.arange(n * 10).reshape(10, n)
    w = np.arange(n * 40, dtype=float).reshape(10, n, 4)
    one, many = tmp_path / "one", tmp_path / "many"
    with BagRecorder(one) as rec:
        for b in range(10):
            for i in range(n):
                rec.wheel_speeds(t[b, i], w[b, i])
            for i in range(n):
                rec.imu(t[b, i], w[b, i, 0], w[b, i, 1], w[b, i, 2])
    with BagRecorder(many) as rec:
        for b in range(10):
            rec.wheel_speeds_batch(t[b], w[b])
            rec.imu_batch(t[b], w[b, :, 0], w[b, :, 1], w[b, :, 2])
    assert (many / "many.mcap").stat().st_size > 3 * 2**20
    assert _raw_by_topic(one) == _raw_by_topic(many)
    assert bag_topics(one) == bag_topics(many)
    assert verify_bag(many)


def test_batch_arguments_are_checked(tmp_path):
    with BagRecorder(tmp_path / "b", extra_state_fields=("slip",)) as rec:
        with pytest.raises(ValueError, match="extras"):
            rec.ground_truth_batch([0.0], np.zeros((1, 7)))
        with pytest.raises(ValueError, match=r"\(N, 7\)"):
            rec.ground_truth_batch([0.0], np.zeros((1, 6)), np.zeros((1, 1)))
        with pytest.raises(ValueError, match="stamps"):
            rec.steering_batch([0.0], [0.0, 1.0], [0.0, 1.0])
        with pytest.raises(ValueError, match=">= 0"):
            rec.imu_batch([0.1, -0.1], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
        with pytest.raises(ValueError, match="finite"):
            rec.wheel_speeds_batch([math.nan], np.zeros((1, 4)))
    assert bag_topics(tmp_path / "b") == {}


# ---- errors ----------------------------------------------------------------------------------


def _copy(run, tmp_path, name):
    dst = tmp_path / name
    shutil.copytree(run[0], dst)
    return dst, dst / f"{run[0].name}.mcap"


def test_missing_folder(tmp_path):
    with pytest.raises(LogFileError, match="no such bag") as e:
        load_dataset(tmp_path / "nope")
    assert isinstance(e.value, InputFileError) and e.value.path == tmp_path / "nope"


def test_unfinalised_folder(run, tmp_path):
    dst, _ = _copy(run, tmp_path, "unfinalised")
    (dst / "metadata.yaml").unlink()
    with pytest.raises(LogFileError, match=r"never finalised.*complete"):
        read_messages(dst)


def test_truncated_mcap(run, tmp_path):
    dst, mcap = _copy(run, tmp_path, "truncated")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFileError, match=r"truncated.*SHA-256"):
        load_dataset(dst)
    with pytest.raises(LogFileError, match=r"truncated.*corrupt.*end magic"):
        load_dataset(dst, verify=False)  # the mcap reader itself sees the missing footer


def test_garbled_mcap(run, tmp_path):
    dst, mcap = _copy(run, tmp_path, "garbled")
    data = bytearray(mcap.read_bytes())
    rng = np.random.default_rng(0)
    a, b = len(data) // 4, 3 * len(data) // 4
    data[a:b] = rng.integers(0, 256, b - a, dtype=np.uint8).tobytes()
    mcap.write_bytes(bytes(data))
    with pytest.raises(LogFileError, match=r"garbled.*corrupt"):
        load_dataset(dst, verify=False)
    # One flipped payload byte decodes silently as a wrong value; the checksum catches it.
    dst2, mcap2 = _copy(run, tmp_path, "flipped")
    data = bytearray(mcap2.read_bytes())
    data[len(data) // 2] ^= 0x40
    mcap2.write_bytes(bytes(data))
    with pytest.raises(LogFileError, match="SHA-256"):
        load_dataset(dst2)
    with pytest.raises(LogFileError, match="SHA-256"):
        read_messages(dst2)


def test_garbled_metadata_yaml(run, tmp_path):
    dst, _ = _copy(run, tmp_path, "badyaml")
    (dst / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(LogFileError, match=r"badyaml.*YAML"):
        bag_topics(dst)


def test_missing_topic_is_named(tmp_path):
    path = tmp_path / "nosteer"
    with BagRecorder(path) as rec:
        for k in range(100):
            t = k / 100
            rec.imu(t, 0.0, 0.0, 0.0)
            rec.wheel_speeds(t, [0, 0, 0, 0])
            rec.command(t, 0, 0, 0, 0)
            rec.slam_odom(t, t + 0.1, 0, 0, 0, 0, 0, 0)
    with pytest.raises(LogFileError, match="/vehicle/steering") as e:
        load_dataset(path)
    assert e.value.field == T.STEERING and str(path) in str(e.value)
    # Without it in the required list, the rest loads (no ground truth: optional).
    d = load_dataset(path, topics=(T.SLAM_ODOM, T.IMU, T.WHEEL_SPEEDS, T.COMMAND))
    assert d.rack_m is None and d.gt_state is None and len(d) == 20


def test_too_few_rows_and_all_nan(tmp_path):
    path = tmp_path / "short"
    with BagRecorder(path) as rec:
        for k in range(5):
            t = k / 100
            rec.imu(t, math.nan, 0.0, 0.0)
            rec.command(t, 0, 0, 0, 0)
    with pytest.raises(LogFileError, match="only 1 rows"):
        load_dataset(path, topics=(T.COMMAND,))
    with pytest.raises(LogFileError, match="no finite samples") as e:
        load_dataset(path, topics=(T.IMU, T.COMMAND))
    assert e.value.field == T.IMU


def test_wrong_type_on_a_topic(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / "wrongtype"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection(T.IMU, "std_msgs/msg/String", typestore=ts)
        w.write(c, 0, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="x"), c.msgtype))
    with pytest.raises(LogFileError, match="expected sensor_msgs/msg/Imu") as e:
        load_dataset(path, topics=(T.IMU,))
    assert e.value.field == T.IMU
    assert read_run_metadata(path) == {} and verify_bag(path) is False


# ---- table and docs --------------------------------------------------------------------------


def test_topic_table_matches_model_and_docs():
    from festgp.physics.state import STATE_NAMES

    assert T.GT_STATE_FIELDS == STATE_NAMES
    text = DOCS.read_text()
    assert T.markdown_table() in text, "docs/logs.md topic table is stale: paste markdown_table()"
    for spec in T.TOPICS.values():
        assert spec.name in text and spec.msgtype in text
    for name in LogDataset.ARRAYS:
        assert f"`{name}`" in text, name
    json.dumps({k: v.rate_hz for k, v in T.TOPICS.items()})


def test_core_library_imports_no_ros():
    """Only festgp.ros may import rclpy (checked in a fresh interpreter: the test session itself
    has rclpy loaded by the ROS tests)."""
    import subprocess

    code = (
        "import sys\n"
        "import festgp.logs, festgp.sysid.fit, festgp.mpc.controller, festgp.mpc.adapt\n"
        "import festgp.gp, festgp.onboard.loop, festgp.onboard.replay, festgp.can\n"
        "import festgp.session, festgp.ablation, festgp.sweep, festgp.cli\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rclpy_msgs'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
