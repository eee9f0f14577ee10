"""The simulator as a ROS 2 node: the car for the controller node, over loopback and CAN.

The plant (:func:`festgp.factory.make_plant`) and its sensors
(:class:`festgp.sim.sensors.SensorSuite`) run in real time on a wall timer, ``step_s`` of physics
per callback (catching up when a callback was late). Each measurement is published when it
*arrives* (SLAM its latency after its stamp, as on the car) with its *validity* time as the stamp,
on the run-log topics (:mod:`festgp.logs.topics`): ``/slam/odom``, ``/imu/data``,
``/vehicle/steering``, ``/vehicle/wheel_speeds``, and ``/ground_truth/odom``. The centre line goes
out once on ``/planning/centerline`` (latched) unless ``publish_path`` is false. Each rack sample
also goes out on CAN as the car's ``FEST18_Feedback`` frame (with the last wheel speeds) unless
``send_feedback`` is false.

Commands come from CAN (``FESTGP_Command`` frames on ``can_interface``/``can_channel``), as the
car's ECU gets them: acceleration and rack position, decoded and checked (checksum, ranges).
With no valid frame for ``command_timeout_s`` the simulated ECU brakes at 4 m/s^2 and holds the
rack, as a car's own watchdog would. Sim time starts at the first timer callback (when the
executor spins); if the process falls more than 0.25 s behind real time, the world pauses (the
clock is re-anchored, counted in ``pauses``) instead of fast-forwarding. Laps, cones and
track-limit violations are counted as in the offline runner (:attr:`metrics`) and published as
diagnostics on ``/sim/status``.
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, JointState

from festgp.can.bus import CanConfig, ManagedBus
from festgp.can.codec import (
    COMMAND_MESSAGE,
    CanFrameError,
    FeedbackFrame,
    Mode,
    decode,
    encode_feedback,
    load_dbc,
)
from festgp.can.rack import RackMap
from festgp.factory import make_plant
from festgp.logs import topics as T
from festgp.ros import convert as C
from festgp.ros.controller_node import LATCHED, PATH_TOPIC
from festgp.sim.metrics import RunMetrics
from festgp.sim.sensors import SensorSuite
from festgp.track import load_track

STATUS_TOPIC = "/sim/status"
ECU_BRAKE_MPS2 = 4.0
MAX_LAG_S = 0.25

BRIDGE_PARAMETERS = {
    "track": "festgp-trackdrive",
    "plant": "fest18_real",
    "seed": 0,
    "step_s": 0.01,
    "can_interface": CanConfig.interface,  # the defaults of the node's CAN output
    "can_channel": CanConfig.channel,
    "command_timeout_s": 0.5,
    "publish_path": True,
    "send_feedback": True,
}


class SimBridgeNode(Node):
    """See the module docstring. ``bus_factory`` is passed to the CAN bus (tests)."""

    def __init__(self, name: str = "festgp_sim", *, bus_factory=None, **kwargs):
        super().__init__(name, **kwargs)
        for key, value in BRIDGE_PARAMETERS.items():
            self.declare_parameter(key, value)
        p = lambda k: self.get_parameter(k).value  # noqa: E731
        self.track = load_track(p("track"))
        self.plant = make_plant(p("plant"), self.track)
        car = self.plant.car
        self.sensors = SensorSuite(self.plant.config.sensors, car, seed=int(p("seed")))
        self.metrics = RunMetrics(self.track)
        self.rack_map = RackMap.from_car(car)
        self.step_s = float(p("step_s"))
        self.command_timeout_s = float(p("command_timeout_s"))
        x0, y0, yaw0 = self.track.start_pose
        self.plant.reset(x0, y0, yaw0, 0.0)
        self.plant.advance(0.0, 0.0, self.step_s)  # compile the step now, not in the first tick
        self.plant.reset(x0, y0, yaw0, 0.0)
        self.sim_t = 0.0
        self.pending = []
        self.command = (0.0, 0.0)  # a (m/s^2), bicycle angle (rad)
        self.last_command_s = -math.inf
        self.frames = {"received": 0, "rejected": 0, "safe_stop": 0}
        self.body = np.array([x0, y0, yaw0, 0.0, 0.0, 0.0])
        self.max_abs_e_m = 0.0
        self.dbc = load_dbc()
        self._command_id = self.dbc.get_message_by_name(COMMAND_MESSAGE).frame_id
        self.send_feedback = bool(p("send_feedback"))
        self._feedback_counter = 0
        self._wheels = (0.0, 0.0, 0.0, 0.0)  # the last wheel speeds (rad/s) for the frame
        self.bus = ManagedBus(
            CanConfig(interface=p("can_interface"), channel=p("can_channel")),
            name="sim CAN",
            bus_factory=bus_factory,
        )
        sensor = qos_profile_sensor_data
        self.pub = {
            "slam": self.create_publisher(Odometry, T.SLAM_ODOM, sensor),
            "imu": self.create_publisher(Imu, T.IMU, sensor),
            "rack": self.create_publisher(JointState, T.STEERING, sensor),
            "wheels": self.create_publisher(JointState, T.WHEEL_SPEEDS, sensor),
            "gt": self.create_publisher(Odometry, T.GT_ODOM, 10),
            "status": self.create_publisher(DiagnosticArray, STATUS_TOPIC, 10),
        }
        self.pub_path = self.create_publisher(Path, PATH_TOPIC, LATCHED)
        self.t_origin: float | None = None  # wall time of sim time 0, set by the first tick
        self.pauses = 0
        if p("publish_path"):
            c = np.asarray(self.track.centre)
            pts = np.vstack([c, c[:1]]) if self.track.closed else c
            self.pub_path.publish(C.path_msg(pts, C.time_msg(self.now_s())))
        self.timer = self.create_timer(self.step_s, self._on_timer)
        self._status_every = max(round(0.5 / self.step_s), 1)
        self._ticks = 0

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    @property
    def laps_completed(self) -> int:
        return self.metrics.laps.laps_completed

    # ------------------------------------------------------------------ CAN in
    def _read_commands(self, now_s: float) -> None:
        for msg in self.bus.receive(now_s):
            if msg.arbitration_id != self._command_id:
                continue
            try:
                frame = decode(msg, self.dbc)
            except CanFrameError:
                self.frames["rejected"] += 1
                continue
            cmd = frame.value
            self.frames["received"] += 1
            delta = self.rack_map.delta_rad(cmd.rack_m)
            if cmd.mode == Mode.DRIVE:
                self.command = (cmd.accel_mps2, delta)
            else:  # safe stop / off: brake (never accelerate), hold the rack
                self.frames["safe_stop"] += 1
                self.command = (
                    min(cmd.accel_mps2, 0.0) if cmd.mode == Mode.SAFE_STOP else 0.0,
                    delta,
                )
            self.last_command_s = now_s

    # ------------------------------------------------------------------ physics
    def _on_timer(self) -> None:
        now = self.now_s()
        if self.t_origin is None:
            self.t_origin = now - self.sim_t
        if now - self.t_origin - self.sim_t > MAX_LAG_S:
            # The process was busy (a controller compiling, a debugger): pause the world rather
            # than fast-forward it, and say so once per pause.
            self.pauses += 1
            self.get_logger().warning(
                f"simulation paused {now - self.t_origin - self.sim_t:.2f} s (process busy)"
            )
            self.t_origin = now - self.sim_t
        self._read_commands(now)
        target = now - self.t_origin
        for _ in range(5):  # catch up at most 5 steps per callback
            if self.sim_t + 0.5 * self.step_s > target:
                break
            self._advance(now)
        self._publish_due()
        self._ticks += 1
        if self._ticks % self._status_every == 0:
            self._publish_status()

    def _advance(self, now_s: float) -> None:
        a, delta = self.command
        if now_s - self.last_command_s > self.command_timeout_s:
            a = -ECU_BRAKE_MPS2 if self.body[3] > 0.1 else 0.0
        if self.body[3] < 0.05 and a < 0.0:
            a = 0.0
        out = self.plant.advance(float(a), float(delta), self.step_s)
        out = type(out)(*(np.asarray(v) for v in out))
        self.pending.extend(self.sensors.sample(out))
        self.metrics.update(out.time_s, out.body, out.slip_rad, self.plant.dt_s)
        self.body = np.asarray(out.body[-1])
        self.sim_t = float(out.time_s[-1])
        _, e, _ = self.track.project(self.body[:2])
        self.max_abs_e_m = max(self.max_abs_e_m, abs(float(e)))

    def _publish_due(self) -> None:
        due = [m for m in self.pending if m.arrival_s <= self.sim_t + 1e-9]
        self.pending = [m for m in self.pending if m.arrival_s > self.sim_t + 1e-9]
        for m in due:
            stamp = C.time_msg(self.t_origin + m.stamp_s)
            v = m.values
            if m.kind == "slam":
                self.pub["slam"].publish(C.odometry_msg(stamp, *v))
            elif m.kind == "imu":
                self.pub["imu"].publish(C.imu_msg(stamp, *v))
            elif m.kind == "rack":
                self.pub["rack"].publish(C.joint_state(stamp, T.STEERING_JOINTS, v))
                if self.send_feedback:
                    self._send_feedback(float(v[0]))
            elif m.kind == "wheels":
                self.pub["wheels"].publish(C.joint_state(stamp, T.WHEEL_NAMES, v))
                self._wheels = tuple(float(w) for w in v)
        b = self.body
        self.pub["gt"].publish(C.odometry_msg(C.time_msg(self.t_origin + self.sim_t), *b))

    def _send_feedback(self, rack_m: float) -> None:
        """The car's ``FEST18_Feedback`` frame: the rack sample and the last wheel speeds."""
        try:
            encoded = encode_feedback(
                FeedbackFrame(rack_m, self._wheels), self._feedback_counter, self.dbc
            )
        except CanFrameError:
            self.frames["feedback_unencodable"] = self.frames.get("feedback_unencodable", 0) + 1
            return
        self._feedback_counter = (self._feedback_counter + 1) % 16
        if self.bus.send(encoded.message, self.now_s()):
            self.frames["feedback_sent"] = self.frames.get("feedback_sent", 0) + 1

    def _publish_status(self) -> None:
        s = self.metrics.summary()
        values = {
            "sim_time_s": self.sim_t,
            "pauses": self.pauses,
            "laps_completed": self.laps_completed,
            "lap_times_s": s.get("lap_times_s"),
            "cones_hit": s.get("cones_hit"),
            "track_limit_violations": s.get("track_limit_violations"),
            "max_abs_lateral_error_m": self.max_abs_e_m,
            **self.frames,
            **self.bus.stats,
        }
        stamp = C.time_msg(self.t_origin + self.sim_t)
        self.pub["status"].publish(
            C.diagnostics_msg(stamp, "festgp simulator", 0, "running", values)
        )

    def destroy_node(self):
        self.bus.close()
        return super().destroy_node()
