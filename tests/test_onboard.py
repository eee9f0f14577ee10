"""The car's ROS-free control loop: input guards, safe commands, the lateral-velocity filter,
and open-loop bag replay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from festgp.control.base import Command
from festgp.onboard.lateral_kf import LateralKFConfig, LateralVelocityKF
from festgp.onboard.loop import ControlLoop, LoopConfig
from festgp.track import Track


class FakeController:
    """Returns a fixed command; ``mode`` switches it to raising or to NaN."""

    name, rate_hz = "fake", 20.0

    def __init__(self):
        self.mode = "ok"
        self.resets = 0
        self.steps = []

    def reset(self, track):
        self.resets += 1

    def prepare(self):
        pass

    def statistics(self):
        return {"steps": len(self.steps)}

    def step(self, est):
        self.steps.append(est)
        if self.mode == "raise":
            raise RuntimeError("solver exploded")
        if self.mode == "nan":
            return Command(math.nan, 0.1)
        return Command(1.0, 0.2, {"solve_ms": 1.5})


@pytest.fixture
def straight():
    x = np.linspace(0.0, 100.0, 101)
    return Track.from_centre("straight", np.c_[x, np.zeros_like(x)], 2.0, 2.0, closed=False)


@pytest.fixture
def loop(car, straight):
    lp = ControlLoop(FakeController(), car, LoopConfig(), track=straight)
    lp.activate()
    return lp


def odom(lp, now, stamp=None, x=10.0, vx=5.0, **kw):
    vals = {"x_m": x, "y_m": 0.0, "yaw_rad": 0.0, "vx_mps": vx, "vy_mps": 0.0, "r_radps": 0.0}
    vals.update(kw)
    return lp.odometry(now, now - 0.1 if stamp is None else stamp, **vals)


def test_drives_on_good_input_and_integrates_the_steering(loop):
    assert odom(loop, 1.0)
    out = loop.tick(1.0)
    assert out.mode == "drive" and out.fault is None
    assert out.accel_mps2 == 1.0 and out.steer_rate_radps == 0.2
    assert out.delta_cmd_rad == pytest.approx(0.2 / 20.0)
    est = loop.controller.steps[-1]
    assert est.pose_time_s == pytest.approx(0.9) and est.time_s == 1.0


def test_inactive_loop_sends_nothing(loop):
    loop.deactivate()
    odom(loop, 1.0)
    assert loop.tick(1.0).mode == "idle"
    assert loop.controller.steps == []


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_odometry_is_dropped_and_never_reaches_the_output(loop, bad):
    assert not odom(loop, 1.0, x=bad)
    assert not odom(loop, 1.0, vx=bad)
    out = loop.tick(1.0)
    assert out.mode == "safe" and out.fault == "no odometry yet"
    assert all(math.isfinite(v) for v in (out.accel_mps2, out.steer_rate_radps, out.delta_cmd_rad))
    assert loop.events["rejected odometry: non-finite"] == 2
    assert odom(loop, 1.05)  # good data return -> driving again
    assert loop.tick(1.05).mode == "drive"


def test_stale_pose_gives_one_fault_episode_then_recovers(loop):
    odom(loop, 1.0)
    assert loop.tick(1.0).mode == "drive"
    outs = [loop.tick(t) for t in (1.5, 1.55, 1.6)]  # pose 0.6 s+ old
    assert [o.mode for o in outs] == ["safe"] * 3
    assert outs[0].fault.startswith("stale odometry")
    assert [o.new_fault for o in outs] == [True, False, False]
    assert outs[0].accel_mps2 == -loop.config.safe_decel_mps2 and outs[0].steer_rate_radps == 0.0
    odom(loop, 1.7)
    back = loop.tick(1.7)
    assert back.mode == "drive" and back.new_fault
    assert back.info["recovered_from"].startswith("stale odometry")


def test_safe_stop_does_not_reverse_a_stopped_car(loop):
    odom(loop, 1.0, vx=0.0)
    assert loop.tick(2.0).accel_mps2 == 0.0


def test_time_jumping_backwards_is_rejected_then_a_new_timeline_is_followed(loop):
    assert odom(loop, 10.0)
    resets = loop.controller.resets
    assert not odom(loop, 10.05, stamp=5.0)
    assert loop.events["rejected odometry: time jumped backwards"] == 1
    assert loop.tick(10.05).mode == "drive"  # the pose from before the jump is still fresh
    for k in range(1, loop.config.timeline_reset_count):
        odom(loop, 10.05 + 0.05 * k, stamp=5.0 + 0.05 * k)
    assert loop.events["timeline reset"] == 1
    assert loop.controller.resets == resets + 1
    assert loop.pose.stamp_s == pytest.approx(5.0 + 0.05 * (loop.config.timeline_reset_count - 1))


def test_stamp_in_the_future_is_rejected(loop):
    assert not odom(loop, 1.0, stamp=2.0)
    assert loop.events["rejected odometry: stamp in the future"] == 1


@pytest.mark.parametrize("points", [np.zeros((0, 2)), [[1.0, 2.0]], [[0, 0], [0, 0], [0, 0]]])
def test_empty_or_one_point_path_is_rejected_and_the_old_path_kept(loop, points):
    old = loop.track
    assert not loop.path(points)
    assert loop.track is old
    assert loop.events["rejected path: too few points"] == 1


def test_no_path_at_all_means_safe(car):
    lp = ControlLoop(FakeController(), car)
    lp.activate()
    odom(lp, 1.0)
    assert not lp.path([[0.0, 0.0], [math.nan, 1.0], [2.0, 2.0], [3.0, 3.0]])
    out = lp.tick(1.0)
    assert out.mode == "safe" and out.fault == "no valid path"


def test_path_behind_the_car_and_far_from_the_car_are_safe(loop):
    odom(loop, 1.0, x=100.2)
    assert loop.tick(1.0).fault == "path behind the car"
    odom(loop, 1.05, x=50.0, y_m=7.0)
    assert loop.tick(1.05).fault.startswith("car 7.0 m from the path")


def test_new_path_message_replaces_the_track_and_resets_the_controller(loop):
    resets = loop.controller.resets
    x = np.linspace(0, 60, 61)
    assert loop.path(np.c_[x, 0.1 * x])
    assert loop.track.name == "path" and not loop.track.closed
    assert loop.controller.resets == resets + 1
    assert loop.path(np.c_[x, 0.1 * x])  # the same path again: no reset
    assert loop.controller.resets == resets + 1


@pytest.mark.parametrize("mode", ["raise", "nan"])
def test_a_failing_controller_gives_a_safe_command(loop, mode):
    odom(loop, 1.0)
    loop.controller.mode = mode
    out = loop.tick(1.0)
    assert out.mode == "safe" and out.steer_rate_radps == 0.0
    assert math.isfinite(out.accel_mps2)
    loop.controller.mode = "ok"
    odom(loop, 1.05)
    assert loop.tick(1.05).mode == "drive"


def test_lateral_kf_beats_raw_pose_differences(params, dyn_rk4_50ms):
    """Steady cornering with the dynamic model; SLAM positions at 10 Hz with 3 cm noise."""
    rng = np.random.default_rng(3)
    step = dyn_rk4_50ms
    x = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.06])
    truth = []
    for _ in range(200):  # 10 s at 50 ms; every other sample is a pose
        x = np.asarray(step(x, np.zeros(2), params))
        truth.append(x)
    truth = np.asarray(truth)[::2]
    kf = LateralVelocityKF(params, LateralKFConfig(position_noise_m=0.03))
    est, raw = [], []
    prev = None
    for k, s in enumerate(truth):
        t = 0.1 * k
        xy = s[:2] + rng.normal(0.0, 0.03, 2)
        yaw = s[2] + rng.normal(0.0, 0.005)
        est.append(kf.update(t, xy[0], xy[1], yaw, s[3], s[5], s[6]))
        if prev is not None:
            d = (xy - prev[0]) / 0.1
            ym = 0.5 * (yaw + prev[1])
            raw.append(-math.sin(ym) * d[0] + math.cos(ym) * d[1])
        prev = (xy, yaw)
    vy = truth[:, 4]
    assert abs(vy[-1]) > 0.1  # the corner has a real lateral velocity
    err_kf = np.sqrt(np.mean((np.asarray(est[20:]) - vy[20:]) ** 2))
    err_raw = np.sqrt(np.mean((np.asarray(raw[19:]) - vy[20:]) ** 2))
    assert err_kf < 0.5 * err_raw
    assert err_kf < 0.1


def test_loop_uses_the_filter_when_the_twist_has_no_vy(car, straight):
    lp = ControlLoop(FakeController(), car, LoopConfig(), track=straight)
    lp.activate()
    for k in range(5):
        t = 1.0 + 0.1 * k
        odom(lp, t, stamp=t - 0.1, x=10.0 + 0.5 * k, vy_mps=math.nan)
    assert lp.events["odometry"] == 5
    assert lp.tick(1.45).mode == "drive"
    assert abs(lp.controller.steps[-1].vy_mps) < 0.3  # straight driving: about zero


@pytest.fixture(scope="module")
def pp_bag(tmp_path_factory):
    from festgp.session import simulate

    out = tmp_path_factory.mktemp("pp_run")
    simulate("festgp-trackdrive", "pure-pursuit", laps=1, out=out, show_progress=False)
    return out / "bag"


def test_bag_replay_reproduces_the_recorded_controller_and_writes_a_bag(
    pp_bag, car, track, tmp_path
):
    from festgp.control.baselines import PurePursuit
    from festgp.logs import read_messages
    from festgp.logs import topics as T
    from festgp.onboard.replay import replay_bag

    lp = ControlLoop(PurePursuit(car.params), car, track=track)
    out = tmp_path / "replayed"
    s = replay_bag(lp, pp_bag, out, rack_of=lambda d: 0.0)
    assert s["ticks"]["drive"] > 0.98 * sum(s["ticks"].values()) > 500
    # Same controller, same inputs: the replayed decisions follow the recorded ones (the car's
    # estimator took v_x from the wheels, the loop from the twist, hence not bit-identical).
    vs = s["vs_recorded"]
    assert vs["accel_abs_diff_mps2"]["median"] < 0.5
    assert vs["steer_rate_abs_diff_radps"]["median"] < 0.02
    msgs = read_messages(out, [T.COMMAND, T.DIAGNOSTICS, T.SLAM_ODOM])
    assert len(msgs[T.COMMAND]) == sum(s["ticks"].values())
    assert len(msgs[T.DIAGNOSTICS]) == len(msgs[T.COMMAND]) and len(msgs[T.SLAM_ODOM]) > 100


def test_bag_replay_of_a_missing_bag_is_a_clear_error(car, track, tmp_path):
    from festgp.errors import LogFileError
    from festgp.onboard.replay import replay_bag

    with pytest.raises(LogFileError):
        replay_bag(ControlLoop(FakeController(), car, track=track), tmp_path / "nope")


def _run_schedule(sched, poses, until_s, imu_hz=None):
    """Play pose arrivals (and an IMU stream) into ``sched`` with its fallback deadline; the
    tick times and what started each."""
    events = [(t, "pose") for t in poses]
    if imu_hz:
        events += [(k / imu_hz, "imu") for k in range(int((until_s + 0.1) * imu_hz))]
    events.sort()
    ticks, t, i = [], 0.0, 0
    while t < until_s:
        deadline = sched.deadline_s(t)
        nxt = events[i][0] if i < len(events) else math.inf
        if deadline is not None and deadline < nxt - 1e-6:  # a tie: the measurement
            t = deadline
            if not sched.due(t):  # moved on: it waits for a pose about to come
                continue
            kind = "timer"
        else:
            t, kind = events[i]
            i += 1
            tick = sched.on_pose(t) if kind == "pose" else sched.on_imu(t)
            if not tick:
                continue
        sched.ticked(t)
        ticks.append((t, kind))
    return ticks


def test_ticks_lock_onto_the_poses_with_the_deadline_in_between():
    from festgp.onboard.schedule import TickScheduler

    rng = np.random.default_rng(0)
    poses = 0.1 * np.arange(1, 40) + 0.003 + rng.uniform(-0.004, 0.004, 39)  # 10 Hz, jitter
    ticks = _run_schedule(TickScheduler(0.05, "pose"), list(poses), 4.0)
    times = np.array([t for t, _ in ticks])
    pose_ticks = [t for t, k in ticks if k == "pose"]
    assert len(pose_ticks) == len(poses)  # every pose ticks at once
    later = times[(times > 0.5) & (times < poses[-1] + 1e-9)]  # the last gap waits for a pose
    gaps = np.diff(later)
    assert np.all(gaps > 0.04) and np.all(gaps < 0.06)  # locked: one tick per period
    kinds = [k for t, k in ticks if 0.5 < t <= poses[-1]]
    assert kinds.count("timer") >= len(kinds) // 2 - 1  # the deadline between the poses


def test_the_deadline_ticks_every_period_when_the_poses_stop():
    from festgp.onboard.schedule import TickScheduler

    sched = TickScheduler(0.05, "pose")
    ticks = _run_schedule(sched, [0.1, 0.2, 0.3], 1.0)
    late = [t for t, k in ticks if t > 0.45]
    assert all(k == "timer" for t, k in ticks if t > 0.45)
    np.testing.assert_allclose(np.diff(late), 0.05, atol=1e-9)


def test_timer_trigger_ignores_poses_and_fresher_ticks_on_the_imu():
    from festgp.onboard.schedule import TickScheduler

    timer = TickScheduler(0.05, "timer")
    assert not timer.on_pose(0.1) and not timer.on_imu(0.1)
    fresher = TickScheduler(0.05, "fresher")
    ticks = _run_schedule(fresher, [], 1.0, imu_hz=100.0)
    assert {k for _, k in ticks} == {"imu"}  # the IMU comes before every deadline
    assert np.all(np.diff([t for t, _ in ticks]) >= 0.05 - 1e-9)
    with pytest.raises(ValueError):
        TickScheduler(0.05, "sometimes")


def test_steering_from_can_is_preferred_and_the_topic_is_the_fallback(loop):
    assert loop.steering(1.0, 1.0, 0.05, source="can")
    assert not loop.steering(1.01, 1.01, 0.2)  # the topic while the CAN angle is fresh
    assert loop.delta_meas == 0.05
    assert loop.steering(1.2, 1.2, 0.2)  # no CAN frame for 0.2 s: the topic's angle
    assert loop.delta_meas == 0.2
    assert loop.events["steering from can"] == 1 and loop.events["steering from topic"] == 1


def test_a_stale_imu_gives_the_poses_yaw_rate_not_a_fresh_one(loop):
    loop.imu_sample(1.0, 1.0, 0.3)
    odom(loop, 1.02, r_radps=0.1)
    loop.tick(1.02)
    est = loop.controller.steps[-1]
    assert est.yaw_rate_radps == 0.3 and est.yaw_rate_fresh
    odom(loop, 1.2, r_radps=0.1)
    loop.tick(1.2)  # the IMU sample is 0.2 s old
    est = loop.controller.steps[-1]
    assert est.yaw_rate_radps == 0.1 and not est.yaw_rate_fresh


def test_a_late_fallback_waits_for_the_pose_that_is_about_to_come():
    from festgp.onboard.schedule import TickScheduler

    sched = TickScheduler(0.05, "pose")  # grace 12.5 ms, min gap 25 ms
    for t in (0.0, 0.1):  # 10 Hz poses, each ticks
        assert sched.on_pose(t)
        sched.ticked(t)
    assert sched.due(0.15)  # on time: the tick between the poses
    assert not sched.due(0.185)  # late (busy executor), the next pose is 15 ms away: wait
    assert sched.wait_s(0.185) == pytest.approx(0.2 + 0.0125 - 0.185)
    assert sched.due(0.2126)  # the pose did not come: the fallback ticks after all
    assert sched.on_pose(0.2)  # it came: the pose ticks
