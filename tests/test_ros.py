"""The ROS 2 layer on a real graph (rclpy in this process, DDS on loopback): the simulator bridge
and the controller node drive a lap over python-can's virtual bus, and bad inputs give safe
commands on the bus."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 Jazzy (rclpy) is not installed")
can = pytest.importorskip("can")

from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from festgp.can.codec import COMMAND_MESSAGE, Mode, decode, load_dbc  # noqa: E402
from festgp.logs import topics as T  # noqa: E402
from festgp.ros import convert as C  # noqa: E402
from festgp.ros.controller_node import LATCHED, PATH_TOPIC, ControllerNode  # noqa: E402


@pytest.fixture(scope="module")
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def spin(executor, seconds: float, until=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.005)
        if until is not None and until():
            return


def command_frames(bus) -> list:
    """Decoded FESTGP_Command frames waiting on ``bus``."""
    db = load_dbc()
    cmd_id = db.get_message_by_name(COMMAND_MESSAGE).frame_id
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        if msg.arbitration_id == cmd_id:
            out.append(decode(msg, db).value)
    return out


@pytest.mark.slow
@pytest.mark.serial  # real-time deadlines: alone on the machine
def test_sim_bridge_and_mpc_node_drive_a_lap_over_can(ctx):
    from festgp.ros.sim_bridge import SimBridgeNode

    channel = "festgp_test_lap"
    listener = can.Bus(interface="virtual", channel=channel)
    sim = SimBridgeNode(context=ctx, parameter_overrides=[Parameter("can_channel", value=channel)])
    node = ControllerNode(
        context=ctx,
        parameter_overrides=[
            Parameter("can_channel", value=channel),
            Parameter("track", value=""),  # take the centre line from the bridge's path topic
        ],
    )
    chosen = []
    try:
        node.trigger_configure()
        assert node.loop is not None, "configure failed"
        tick = node.loop.tick

        def recording_tick(now):
            out = tick(now)
            chosen.append(out)
            return out

        node.loop.tick = recording_tick
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(sim)
        ex.add_node(node)
        spin(ex, 5.0, until=lambda: node.loop.track is not None)
        assert node.loop.track is not None and node.loop.track.closed  # the latched path arrived
        node.trigger_activate()
        spin(ex, 90.0, until=lambda: sim.laps_completed >= 1)
        summary = sim.metrics.summary()
        assert sim.laps_completed >= 1, (sim.sim_t, summary, node.loop.statistics())
        # Alone this lap is clean (0 cones); real time on 2 shared cores (the whole suite) may
        # cost a deadline or two, so allow a cone, never leaving the track.
        assert summary["cones_hit"] <= 2 and summary["track_limit_violations"] <= 2, summary
        assert sim.max_abs_e_m < 1.75  # inside the 3.5 m wide track
        assert sim.frames["received"] > 0.9 * len(chosen) and sim.frames["rejected"] == 0
        drive = [o for o in chosen if o.mode == "drive"]
        assert len(drive) > 0.95 * len(chosen)
        # The command frames on the bus are the MPC's decisions, in order, to the DBC resolution;
        # under load a decision may be held by the rate limit and merged into the next one.
        frames = [f for f in command_frames(listener) if f.mode == Mode.DRIVE]
        merged = node.output.stats["merged"]
        assert len(drive) - merged - 2 <= len(frames) <= len(drive) and len(frames) > 100
        got = np.array([(f.accel_mps2, f.rack_m, f.steer_rate_radps) for f in frames])
        rack = [node.output.rack_map.rack_m(o.delta_cmd_rad) for o in drive]
        want = np.array(
            [(o.accel_mps2, r, o.steer_rate_radps) for o, r in zip(drive, rack, strict=True)]
        )
        tol = np.array([0.0051, 1.0e-5, 0.00051])
        k = 0
        for row in got:  # each frame is the next decision that matches it
            while k < len(want) and np.any(np.abs(want[k] - row) > tol):
                k += 1
            assert k < len(want), f"frame {row} is no decision of the MPC"
            k += 1
        assert np.ptp(want[:, 0]) > 5.0 and np.ptp(want[:, 1]) > 0.01  # a real, varied drive
        # the RTI preparation ran after every drive tick's frame, and the ticks used it
        events = node.loop.controller.statistics()["events"]
        assert len(node.prepare_ms) > 100 and "prepare exception" not in node.loop.events
        assert events.get("prepared_steps", 0) > 0.9 * len(drive)
        ex.shutdown()
    finally:
        node.destroy_node()
        sim.destroy_node()
        listener.shutdown()


class FlakyBus(can.BusABC):
    """A virtual bus that fails while ``broken`` is set (a bus that goes away)."""

    broken = False

    def __init__(self, channel):
        super().__init__(channel=channel)
        self.inner = can.Bus(interface="virtual", channel=channel)

    def send(self, msg, timeout=None):
        if FlakyBus.broken:
            raise can.CanOperationError("bus went away")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


@pytest.fixture(scope="module")
def guarded(ctx):
    """A pure-pursuit controller node (cheap to build: the guards are what is tested) on a
    straight path, a publisher node playing the car, and a listener on the bus."""
    channel = "festgp_test_guards"
    node = ControllerNode(
        context=ctx,
        bus_factory=lambda cfg, filters: FlakyBus(cfg.channel),
        parameter_overrides=[
            Parameter("can_channel", value=channel),
            Parameter("controller", value="pure-pursuit"),
            Parameter("pose_timeout_s", value=0.3),
        ],
    )
    node.trigger_configure()
    car = rclpy.create_node("fake_car", context=ctx)
    pubs = {
        "odom": car.create_publisher(Odometry, T.SLAM_ODOM, rclpy.qos.qos_profile_sensor_data),
        "path": car.create_publisher(Path, PATH_TOPIC, LATCHED),
    }
    listener = can.Bus(interface="virtual", channel=channel)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(car)
    x = np.linspace(0.0, 80.0, 81)
    pubs["path"].publish(C.path_msg(np.c_[x, np.zeros_like(x)], C.time_msg(0.0)))
    spin(ex, 3.0, until=lambda: node.loop.track is not None)
    node.trigger_activate()
    state = {"node": node, "pubs": pubs, "ex": ex, "bus": listener, "x": 5.0}
    yield state
    ex.shutdown()
    node.destroy_node()
    car.destroy_node()
    listener.shutdown()


def drive(g, seconds: float, *, x=None, dt_stamp=-0.1, **fields):
    """Publish odometry at 20 Hz for ``seconds`` (stamp = now + dt_stamp), return the frames."""
    node, pub, ex = g["node"], g["pubs"]["odom"], g["ex"]
    command_frames(g["bus"])  # drop what came before
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        g["x"] += 0.25
        vals = {
            "x": g["x"] if x is None else x,
            "y": 0.0,
            "yaw": 0.0,
            "vx": 5.0,
            "vy": 0.0,
            "r": 0.0,
        }
        vals.update(fields)
        now = node.now_s()
        pub.publish(C.odometry_msg(C.time_msg(now + dt_stamp), *vals.values()))
        spin(ex, 0.05)
    return command_frames(g["bus"])


def finite(frames) -> bool:
    return all(
        math.isfinite(v)
        for f in frames
        for v in (f.accel_mps2, f.speed_mps, f.rack_m, f.steer_rate_radps)
    )


def modes(frames) -> set:
    return {Mode(f.mode) for f in frames}


def test_good_odometry_drives(guarded):
    frames = drive(guarded, 0.6)
    assert frames and Mode.DRIVE in modes(frames) and finite(frames)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_odometry_gives_safe_stop_then_recovers(guarded, bad):
    drive(guarded, 0.3)
    frames = drive(guarded, 0.8, vx=bad)
    assert frames and finite(frames)
    assert modes(frames[-5:]) == {Mode.SAFE_STOP}
    assert guarded["node"].loop.events["rejected odometry: non-finite"] > 0
    assert Mode.DRIVE in modes(drive(guarded, 0.6)[-5:])


def test_stale_odometry_gives_safe_stop_then_recovers(guarded):
    drive(guarded, 0.3)
    frames = drive(guarded, 0.8, dt_stamp=-1.0)  # every pose is 1 s old on arrival
    assert frames and modes(frames[-5:]) == {Mode.SAFE_STOP}
    assert all(f.accel_mps2 < 0 and f.steer_rate_radps == 0.0 for f in frames[-5:])
    assert Mode.DRIVE in modes(drive(guarded, 0.6)[-5:])


def test_time_jumping_backwards_is_rejected(guarded):
    drive(guarded, 0.3)
    node = guarded["node"]
    before = node.loop.events["rejected odometry: time jumped backwards"]
    pub, ex = guarded["pubs"]["odom"], guarded["ex"]
    now = node.now_s()
    pub.publish(C.odometry_msg(C.time_msg(now - 30.0), guarded["x"], 0.0, 0.0, 5.0, 0.0, 0.0))
    spin(ex, 0.1)
    assert node.loop.events["rejected odometry: time jumped backwards"] == before + 1
    assert Mode.DRIVE in modes(drive(guarded, 0.5)[-3:])


def test_empty_and_one_point_paths_are_rejected_and_the_old_one_kept(guarded):
    node, pub, ex = guarded["node"], guarded["pubs"]["path"], guarded["ex"]
    track = node.loop.track
    for pts in (np.zeros((0, 2)), np.array([[3.0, 0.0]])):
        pub.publish(C.path_msg(pts, C.time_msg(node.now_s())))
        spin(ex, 0.3)
    assert node.loop.track is track
    assert node.loop.events["rejected path: too few points"] >= 2
    assert Mode.DRIVE in modes(drive(guarded, 0.5)[-3:])


def test_path_behind_the_car_gives_safe_stop(guarded):
    frames = drive(guarded, 0.6, x=95.0)  # past the end of the 80 m path
    assert frames and modes(frames[-5:]) == {Mode.SAFE_STOP}
    assert guarded["node"].loop.events["safe: path behind the car"] > 0
    guarded["x"] = 5.0
    assert Mode.DRIVE in modes(drive(guarded, 0.6)[-3:])


def test_bus_that_goes_away_is_survived_and_recovered(guarded):
    node = guarded["node"]
    drive(guarded, 0.3)
    FlakyBus.broken = True
    try:
        drive(guarded, 0.6)
        errors = node.output.stats["send_errors"]
        assert errors > 0
        assert node.loop.events["drive"] > 0  # the loop kept running
    finally:
        FlakyBus.broken = False
    frames = drive(guarded, 1.0)
    assert node.output.stats["reconnects"] >= 1
    assert frames and Mode.DRIVE in modes(frames[-3:]) and finite(frames)


def test_poses_start_the_ticks(guarded):
    node = guarded["node"]
    before = node.triggers["pose"]
    frames = drive(guarded, 0.6)
    assert Mode.DRIVE in modes(frames)
    assert node.triggers["pose"] - before >= 6  # 20 Hz poses: each one ticks, not the timer
    assert len(node.compute_ms) > 0 and len(node.latency_ms) > 0


def test_steering_comes_from_the_can_feedback_frame(guarded):
    from festgp.can.codec import FeedbackFrame, encode_feedback

    node, bus = guarded["node"], guarded["bus"]
    drive(guarded, 0.2)
    rack = 0.01
    for k in range(3):  # a fresh frame before each tick
        bus.send(encode_feedback(FeedbackFrame(rack, (0.0,) * 4), k).message)
        drive(guarded, 0.05)
    want = node.output.rack_map.delta_rad(rack)
    assert node.loop.delta_meas == pytest.approx(want, abs=1e-4)
    assert node.loop.events["steering from can"] >= 1


def test_the_plan_messages_are_updated_in_place():
    xy = np.c_[np.linspace(0.0, 10.0, 11), np.linspace(0.0, 5.0, 11) ** 2 / 5.0]
    msgs = C.PlanMessages()
    path, markers = msgs.update(xy, 1.0)
    path2, markers2 = msgs.update(xy[::-1] + 1.0, 2.5)
    assert path2 is path and markers2 is markers  # no new message for a plan of the same length
    fresh = C.path_msg(xy[::-1] + 1.0, C.time_msg(2.5))
    for a, b in zip(path2.poses, fresh.poses, strict=True):
        assert (a.pose.position.x, a.pose.position.y) == (b.pose.position.x, b.pose.position.y)
        assert a.pose.orientation.z == pytest.approx(b.pose.orientation.z, abs=1e-12)
        assert a.pose.orientation.w == pytest.approx(b.pose.orientation.w, abs=1e-12)
    assert (path2.header.stamp.sec, path2.header.stamp.nanosec) == (2, 500_000_000)
    assert [(p.x, p.y) for p in markers2.markers[0].points] == [tuple(r) for r in xy[::-1] + 1.0]
    assert msgs.update(xy[:5], 3.0)[0] is not path  # another length: built anew


def test_cleanup_destroys_the_publishers_and_subscriptions(ctx):
    node = ControllerNode(
        "festgp_cleanup_test",
        context=ctx,
        parameter_overrides=[
            Parameter("can_channel", value="festgp_test_cleanup"),
            Parameter("controller", value="pure-pursuit"),
        ],
    )
    try:
        topics = {T.COMMAND, T.DIAGNOSTICS, "/control/plan", "/control/markers"}
        node.trigger_configure()
        assert topics <= {p.topic_name for p in node.publishers}
        assert node.feedback is not None
        node.trigger_cleanup()
        assert not topics & {p.topic_name for p in node.publishers}
        assert not {s.topic_name for s in node.subscriptions} & {T.SLAM_ODOM, T.IMU}
        assert node.output is None and node.feedback is None
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        ("trigger", "sometimes", r"trigger.*must be one of \['pose', 'fresher', 'timer'\]"),
        ("plan_rate_hz", 0.0, "plan_rate_hz.*must be positive"),
    ],
)
def test_a_bad_tick_parameter_is_one_clear_error(ctx, name, value, match):
    from festgp.ros.controller_node import NodeParameterError

    node = ControllerNode(
        "festgp_bad_parameter", context=ctx, parameter_overrides=[Parameter(name, value=value)]
    )
    try:
        with pytest.raises(NodeParameterError, match=match):
            node.configs()
    finally:
        node.destroy_node()
