"""Reading the car's ROS 2 messages without importing ROS.

The functions take any object with the fields of the standard message (an rclpy message on the
car, a rosbags message in bag replay), so the node and the replay read inputs the same way. The
topics and their layout are the run-log table, :mod:`festgp.logs.topics`.
"""

from __future__ import annotations

import math

import numpy as np

from festgp.logs import topics as T
from festgp.logs.bag import quaternion_to_yaw

_NS = 1_000_000_000


def stamp_s(msg) -> float:
    """``header.stamp`` in seconds."""
    st = msg.header.stamp
    return int(st.sec) + int(st.nanosec) * 1e-9


def odometry_values(msg) -> tuple[float, ...]:
    """(stamp, x, y, yaw, vx, vy, r) of a nav_msgs/Odometry; vy is NaN when the twist
    covariance marks it unobserved (variance >= :data:`topics.UNOBSERVED_VARIANCE`), so the
    loop uses its own lateral-velocity filter."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    tw = msg.twist.twist
    yaw = float(quaternion_to_yaw(q.x, q.y, q.z, q.w))
    cov = np.asarray(msg.twist.covariance, dtype=float)
    vy = float(tw.linear.y)
    if cov.size == 36 and cov[7] >= T.UNOBSERVED_VARIANCE:
        vy = math.nan
    return stamp_s(msg), float(p.x), float(p.y), yaw, float(tw.linear.x), vy, float(tw.angular.z)


def imu_values(msg) -> tuple[float, float, float, float]:
    """(stamp, yaw rate, ax, ay) of a sensor_msgs/Imu (body frame, rad/s, m/s^2)."""
    a = msg.linear_acceleration
    return stamp_s(msg), float(msg.angular_velocity.z), float(a.x), float(a.y)


def joint_value(msg, name: str, field: str = "position") -> float:
    """One named element of a sensor_msgs/JointState (NaN when absent)."""
    names = list(msg.name)
    values = list(getattr(msg, field))
    if name not in names or names.index(name) >= len(values):
        return math.nan
    return float(values[names.index(name)])


def steering_angle(msg) -> tuple[float, float]:
    """(stamp, measured bicycle steering angle) from ``/vehicle/steering``."""
    return stamp_s(msg), joint_value(msg, T.STEERING_JOINTS[1])


def path_points(msg) -> np.ndarray:
    """(N, 2) positions of a nav_msgs/Path."""
    pts = [(float(ps.pose.position.x), float(ps.pose.position.y)) for ps in msg.poses]
    return np.asarray(pts, dtype=float).reshape(-1, 2)
