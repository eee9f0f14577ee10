"""Building the standard ROS 2 messages festgp publishes (plan, markers, diagnostics, the
simulator's sensor topics). Reading the inputs is ROS-free: :mod:`festgp.onboard.messages`."""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import Imu, JointState
from visualization_msgs.msg import Marker, MarkerArray

from festgp.logs import topics as T
from festgp.logs.bag import yaw_to_quaternion


def time_msg(t_s: float) -> Time:
    ns = max(round(float(t_s) * 1e9), 0)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def set_time(stamp: Time, t_s: float) -> Time:
    """``stamp`` (a message's Time field) set to ``t_s`` in place."""
    ns = max(round(float(t_s) * 1e9), 0)
    stamp.sec, stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
    return stamp


class PlanMessages:
    """The plan's Path and MarkerArray, built once and updated in place (a new plan of the same
    length allocates no message)."""

    def __init__(self, frame: str = T.MAP_FRAME):
        self.frame = frame
        self.path: Path | None = None
        self.markers: MarkerArray | None = None

    def update(self, xy, t_s: float) -> tuple[Path, MarkerArray]:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self.path is None or len(self.path.poses) != len(xy):
            stamp = time_msg(t_s)
            self.path = path_msg(xy, stamp, self.frame)
            self.markers = plan_markers(xy, stamp, self.frame)
            return self.path, self.markers
        set_time(self.path.header.stamp, t_s)
        marker = self.markers.markers[0]
        set_time(marker.header.stamp, t_s)
        d = np.diff(xy, axis=0)
        yaw = np.arctan2(d[:, 1], d[:, 0])
        yaw = np.append(yaw, yaw[-1] if len(yaw) else 0.0)
        half = 0.5 * yaw
        qz, qw = np.sin(half).tolist(), np.cos(half).tolist()
        xs, ys = xy[:, 0].tolist(), xy[:, 1].tolist()
        for i, (ps, pt) in enumerate(zip(self.path.poses, marker.points, strict=True)):
            ps.header.stamp = self.path.header.stamp
            pos, o = ps.pose.position, ps.pose.orientation
            pos.x, pos.y = xs[i], ys[i]
            o.z, o.w = qz[i], qw[i]
            pt.x, pt.y = xs[i], ys[i]
        return self.path, self.markers


def path_msg(xy, stamp: Time, frame: str = T.MAP_FRAME) -> Path:
    """nav_msgs/Path through (N, 2) points, headings along the polyline."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    msg = Path()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    yaw = np.append(yaw, yaw[-1] if len(yaw) else 0.0)[: len(xy)]
    for (x, y), h in zip(xy, yaw, strict=True):
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        qx, qy, qz, qw = yaw_to_quaternion(float(h))
        o = ps.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        msg.poses.append(ps)
    return msg


def plan_markers(xy, stamp: Time, frame: str = T.MAP_FRAME, safe: bool = False) -> MarkerArray:
    """The predicted trajectory as a line strip (green when driving, red in a safe stop)."""
    m = Marker()
    m.header.stamp, m.header.frame_id = stamp, frame
    m.ns, m.id, m.type, m.action = "festgp_plan", 0, Marker.LINE_STRIP, Marker.ADD
    m.scale.x = 0.15
    m.color.a, m.color.r, m.color.g = 1.0, (1.0 if safe else 0.1), (0.2 if safe else 0.9)
    m.pose.orientation.w = 1.0
    for x, y in np.asarray(xy, dtype=float).reshape(-1, 2):
        m.points.append(Point(x=float(x), y=float(y), z=0.05))
    out = MarkerArray()
    out.markers.append(m)
    return out


def diagnostics_msg(stamp: Time, name: str, level: int, message: str, values: dict):
    """diagnostic_msgs/DiagnosticArray with one status (0 OK, 1 WARN, 2 ERROR, 3 STALE)."""
    st = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="festgp")
    for k, v in values.items():
        if isinstance(v, float):
            v = f"{v:.6g}" if math.isfinite(v) else str(v)
        st.values.append(KeyValue(key=str(k), value=str(v)))
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status.append(st)
    return arr


def joint_state(stamp: Time, names, position, frame: str = T.BASE_FRAME) -> JointState:
    msg = JointState()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    return msg


def odometry_msg(stamp: Time, x, y, yaw, vx, vy, r, frame: str = T.MAP_FRAME) -> Odometry:
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.child_frame_id = T.BASE_FRAME
    p = msg.pose.pose
    p.position.x, p.position.y = float(x), float(y)
    qx, qy, qz, qw = yaw_to_quaternion(float(yaw))
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.angular.z = float(vx), float(vy), float(r)
    return msg


def imu_msg(stamp: Time, yaw_rate, ax, ay) -> Imu:
    msg = Imu()
    msg.header.stamp, msg.header.frame_id = stamp, T.IMU_FRAME
    msg.orientation_covariance[0] = -1.0  # no orientation estimate (REP 145)
    msg.angular_velocity.z = float(yaw_rate)
    msg.linear_acceleration.x, msg.linear_acceleration.y = float(ax), float(ay)
    msg.linear_acceleration.z = T.GRAVITY_MPS2
    return msg
