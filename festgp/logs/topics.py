"""The run-log topic table: every topic a FEST18 run records, in one place.

Each topic is a standard ROS 2 Jazzy message type (no custom or ``ackermann_msgs`` types), so a
bag recorded by the simulator is what the real car's stack would record and any ROS 2 tool
(``ros2 bag``, Foxglove, PlotJuggler) opens it. All values are SI: m, rad, s, m/s, rad/s, m/s^2.

Timing: ``header.stamp`` is the time the value is *valid* (measurement time of a sensor sample,
the time a command was issued, the simulation time of a ground-truth state); the bag's log time
is the time the message *arrived* at the recorder. They are equal except for ``/slam/odom``,
which arrives :data:`SLAM_LATENCY_S` after its stamp, as on the car.

Named-vector topics (wheel speeds, steering, command, ground-truth state) are
``sensor_msgs/msg/JointState``: it has a header (so a stamp) and names every element, so a reader
looks values up by name and new elements never shift old ones. ``std_msgs/msg/Float64MultiArray``
is not used: it has no header (no measurement stamp) and its layout labels name array
dimensions, not elements.

This module imports nothing from ROS or rosbags; :func:`markdown_table` renders the table for
``docs/logs.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

SLAM_ODOM = "/slam/odom"
IMU = "/imu/data"
WHEEL_SPEEDS = "/vehicle/wheel_speeds"
STEERING = "/vehicle/steering"
COMMAND = "/control/command"
GT_ODOM = "/ground_truth/odom"
GT_STATE = "/ground_truth/state"
DIAGNOSTICS = "/control/diagnostics"

MAP_FRAME = "map"
"""World (track) frame of SLAM and ground-truth poses: x, y horizontal, z up; yaw CCW from +x."""
BASE_FRAME = "base_link"
"""Body frame at the centre of gravity: x forward, y left, z up (ISO 8855 / REP 103)."""
IMU_FRAME = "imu_link"
"""IMU frame; mounted aligned with ``base_link`` (identity rotation) on FEST18."""

SLAM_LATENCY_S = 0.1
"""Nominal SLAM latency (s): a pose stamped t is logged (arrives) at t + SLAM_LATENCY_S."""

WHEEL_NAMES = ("fl", "fr", "rl", "rr")
"""JointState names on ``/vehicle/wheel_speeds``: front-left, front-right, rear-left, rear-right."""
STEERING_JOINTS = ("rack", "bicycle_angle")
"""JointState names on ``/vehicle/steering`` (positions: m, rad)."""
COMMAND_FIELDS = ("acceleration", "steering_rate", "steering_angle", "rack")
"""JointState names on ``/control/command`` (positions: m/s^2, rad/s, rad, m)."""
GT_STATE_FIELDS = ("X", "Y", "psi", "vx", "vy", "r", "delta")
"""First JointState names on ``/ground_truth/state``: the dynamic bicycle's state, same order as
:data:`festgp.physics.state.STATE_NAMES`; simulator extras follow."""

UNOBSERVED_VARIANCE = 1.0e6
"""Covariance diagonal for what a planar estimate does not observe (z, roll, pitch)."""
GRAVITY_MPS2 = 9.80665
"""Standard gravity: what a level IMU's z accelerometer reads at rest (specific force, +z up)."""


@dataclass(frozen=True)
class Field:
    """One recorded quantity: where it is in the message, its unit and meaning."""

    path: str
    unit: str
    meaning: str


@dataclass(frozen=True)
class TopicSpec:
    """One row of the topic table. ``rate_hz`` is nominal: readers measure the actual rate."""

    name: str
    msgtype: str
    rate_hz: float
    frame_id: str
    meaning: str
    fields: tuple[Field, ...]
    role: str
    """``measurement``, ``command``, ``evaluation`` (simulator only) or ``diagnostics``."""
    child_frame_id: str = ""
    latency_s: float = 0.0
    """Nominal log time minus header.stamp."""


TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec(
            SLAM_ODOM,
            "nav_msgs/msg/Odometry",
            10.0,
            MAP_FRAME,
            "SLAM pose in the map and body-frame velocity; stamp = time the pose is valid",
            (
                Field("pose.pose.position.x, .y", "m", "CoG position in map"),
                Field("pose.pose.orientation", "quaternion", "yaw about +z (roll = pitch = 0)"),
                Field("twist.twist.linear.x, .y", "m/s", "vx, vy in base_link"),
                Field("twist.twist.angular.z", "rad/s", "yaw rate r"),
                Field(
                    "pose.covariance, twist.covariance",
                    "m^2, rad^2, (m/s)^2, (rad/s)^2",
                    "6x6 row-major (x, y, z, roll, pitch, yaw) diagonal; "
                    f"z/roll/pitch = {UNOBSERVED_VARIANCE:g} (not estimated)",
                ),
            ),
            "measurement",
            child_frame_id=BASE_FRAME,
            latency_s=SLAM_LATENCY_S,
        ),
        TopicSpec(
            IMU,
            "sensor_msgs/msg/Imu",
            100.0,
            IMU_FRAME,
            "gyro yaw rate and accelerometer; no orientation estimate",
            (
                Field("angular_velocity.z", "rad/s", "yaw rate"),
                Field("linear_acceleration.x, .y", "m/s^2", "ax, ay (specific force, body frame)"),
                Field("linear_acceleration.z", "m/s^2", f"+{GRAVITY_MPS2} (gravity reaction)"),
                Field("orientation_covariance[0]", "-", "-1: orientation not provided"),
                Field("*_covariance", "(rad/s)^2, (m/s^2)^2", "diagonal: sensor noise variance"),
            ),
            "measurement",
        ),
        TopicSpec(
            WHEEL_SPEEDS,
            "sensor_msgs/msg/JointState",
            100.0,
            BASE_FRAME,
            "wheel angular speeds from the hall sensors",
            (
                Field("name", "-", "[" + ", ".join(WHEEL_NAMES) + "]"),
                Field("velocity", "rad/s", "wheel spin rate, positive rolling forward"),
            ),
            "measurement",
        ),
        TopicSpec(
            STEERING,
            "sensor_msgs/msg/JointState",
            100.0,
            BASE_FRAME,
            "steering rack potentiometer and the bicycle angle derived from it",
            (
                Field("name", "-", "[" + ", ".join(STEERING_JOINTS) + "]"),
                Field("position[rack]", "m", "rack travel, positive steers left"),
                Field(
                    "position[bicycle_angle]",
                    "rad",
                    "bicycle angle from the rack via the Ackermann table (derived, not measured)",
                ),
            ),
            "measurement",
        ),
        TopicSpec(
            COMMAND,
            "sensor_msgs/msg/JointState",
            20.0,
            BASE_FRAME,
            "controller outputs as sent; stamp = time the command was issued",
            (
                Field("name", "-", "[" + ", ".join(COMMAND_FIELDS) + "]"),
                Field("position[acceleration]", "m/s^2", "longitudinal acceleration command a"),
                Field("position[steering_rate]", "rad/s", "bicycle steering rate ddelta"),
                Field("position[steering_angle]", "rad", "bicycle steering angle target"),
                Field("position[rack]", "m", "rack position command (inverse Ackermann map)"),
            ),
            "command",
        ),
        TopicSpec(
            GT_ODOM,
            "nav_msgs/msg/Odometry",
            100.0,
            MAP_FRAME,
            "simulator true pose and body-frame velocity (evaluation only); covariance zero",
            (
                Field("pose.pose.position.x, .y", "m", "X, Y"),
                Field("pose.pose.orientation", "quaternion", "psi"),
                Field("twist.twist.linear.x, .y / angular.z", "m/s, rad/s", "vx, vy / r"),
            ),
            "evaluation",
            child_frame_id=BASE_FRAME,
        ),
        TopicSpec(
            GT_STATE,
            "sensor_msgs/msg/JointState",
            100.0,
            MAP_FRAME,
            "simulator true state vector and extras (evaluation only)",
            (
                Field("name", "-", "[" + ", ".join(GT_STATE_FIELDS) + ", <extras>]"),
                Field("position", "m, m, rad, m/s, m/s, rad/s, rad, <extras>", "values by name"),
            ),
            "evaluation",
        ),
        TopicSpec(
            DIAGNOSTICS,
            "diagnostic_msgs/msg/DiagnosticArray",
            20.0,
            BASE_FRAME,
            "controller health: one DiagnosticStatus per solve",
            (
                Field("status[0].level", "-", "0 OK, 1 WARN, 2 ERROR, 3 STALE"),
                Field("status[0].values", "str", "key/value pairs, e.g. solve_time_s, status"),
            ),
            "diagnostics",
        ),
    )
}
"""The topic table, by topic name."""


def markdown_table() -> str:
    """The topic table as Markdown (the one in ``docs/logs.md``)."""
    head = "| topic | type | rate (Hz) | frame | latency | role | meaning |\n"
    head += "| --- | --- | --- | --- | --- | --- | --- |\n"
    rows = []
    for s in TOPICS.values():
        frame = s.frame_id + (f" -> {s.child_frame_id}" if s.child_frame_id else "")
        lat = f"{s.latency_s * 1e3:g} ms" if s.latency_s else "0"
        rows.append(
            f"| `{s.name}` | `{s.msgtype}` | {s.rate_hz:g} | {frame} | {lat} | {s.role} "
            f"| {s.meaning} |"
        )
    return head + "\n".join(rows) + "\n"


def markdown_fields() -> str:
    """Per-topic field lists (path, unit, meaning) as Markdown."""
    out = []
    for s in TOPICS.values():
        out.append(f"### `{s.name}` ({s.msgtype})\n")
        out.append("| field | unit | meaning |\n| --- | --- | --- |")
        out.extend(f"| `{f.path}` | {f.unit} | {f.meaning} |" for f in s.fields)
        out.append("")
    return "\n".join(out)
