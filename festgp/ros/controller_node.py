"""The car's controller node (rclpy lifecycle node) over :class:`festgp.onboard.loop.ControlLoop`.

Topics (standard messages only; the layout is the run-log table, :mod:`festgp.logs.topics`):

======================== =============================== ===========================================
in  ``/slam/odom``        nav_msgs/Odometry               pose (map) + body twist; v_y unobserved
                                                          (covariance >= 1e6) -> the lateral KF
in  ``/imu/data``         sensor_msgs/Imu                 yaw rate, accelerations
in  ``/vehicle/steering`` sensor_msgs/JointState          ``bicycle_angle`` (rad) from the rack
in  ``/planning/centerline`` nav_msgs/Path (latched)      centre line, when no ``track`` is set
out ``/control/plan``     nav_msgs/Path                   the MPC's predicted trajectory
out ``/control/markers``  visualization_msgs/MarkerArray  the plan as a line strip
out ``/control/command``  sensor_msgs/JointState          acceleration, steering_rate,
                                                          steering_angle, rack (as the bag table)
out ``/control/diagnostics`` diagnostic_msgs/DiagnosticArray solve time, mode, fault, fallbacks
======================== =============================== ===========================================

Inputs use the sensor-data QoS (best effort, depth 5); the path is reliable + transient local.
Commands leave on CAN (:mod:`festgp.can`) at ``rate_hz`` (20 Hz). A tick runs when a pose arrives
(``trigger``: ``pose``; ``fresher``: pose or IMU; ``timer``: a fixed-rate timer), and on a
deadline timer in between and when the poses stop (:class:`festgp.onboard.schedule.TickScheduler`).
The measured steering angle comes from the CAN feedback frame (``steering_from_can``), the
``/vehicle/steering`` topic while no frame comes. In a tick the CAN frame goes out first, then the
command topic, the CAN feedback (the next tick's steering angle) and the MPC's preparation of its
next step; plan, markers and diagnostics follow at ``plan_rate_hz`` / ``diagnostics_rate_hz``
(a new fault at once), in messages built once and updated in place.

Lifecycle: ``configure`` loads the car, builds the MPC and compiles it (seconds, before the car may
move) and opens the bus; ``activate`` lets commands out; ``deactivate`` sends safe-stop frames;
``cleanup``/``shutdown`` close the bus and destroy the subscriptions, timer and publishers
(lifecycle publishers: silent while inactive). With ``autostart`` the node configures and activates
itself (the CLI's default).
"""

from __future__ import annotations

import time
from collections import Counter, deque

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Imu, JointState
from visualization_msgs.msg import MarkerArray

from festgp.can.bus import CanConfig
from festgp.can.feedback import FeedbackReader
from festgp.can.output import CommandSender, DriveCommand
from festgp.errors import InputFileError
from festgp.factory import GP_CONTROLLERS, MPC_CONTROLLERS, make_controller
from festgp.logs import topics as T
from festgp.mpc.config import Delay
from festgp.onboard import messages as M
from festgp.onboard.loop import ControlLoop, LoopConfig, TickMode
from festgp.onboard.schedule import TickScheduler
from festgp.physics.params import DEFAULT_CAR_FILE, load_car
from festgp.ros import convert as C
from festgp.track import load_track
from festgp.yamlconfig import build_flat, flat_defaults

PATH_TOPIC = "/planning/centerline"
PLAN_TOPIC = "/control/plan"
MARKER_TOPIC = "/control/markers"

NODE_PARAMETERS = {
    "car_file": "",
    "track": "",
    "controller": "mpc",
    "gp_file": "",
    "mpc_config": "default",
    "delay_mode": Delay.mode,
    "autostart": False,
    "steering_from_can": True,
    "plan_rate_hz": 10.0,
    "diagnostics_rate_hz": 10.0,
}
"""The node's own parameters and their defaults."""
CAN_PREFIX = "can_"
CAN_DERIVED = ("send_rate_hz", "safe_stop_decel_mps2", "watch_state")
""":class:`CanConfig` fields that are no parameters: the frame cap is twice the control rate,
the safe-stop deceleration the loop's ``safe_decel_mps2`` (one value for the loop and the CAN
output), and the watchdog always watches the state (its default)."""
LOOP_PARAMETERS = flat_defaults(LoopConfig)
""":class:`LoopConfig`'s fields by their names (``lateral_kf.<name>`` for the Kalman filter)."""
CAN_PARAMETERS = flat_defaults(CanConfig, CAN_PREFIX, skip=CAN_DERIVED)
""":class:`CanConfig`'s fields as ``can_<name>`` (but :data:`CAN_DERIVED`)."""
PARAMETERS = {**NODE_PARAMETERS, **LOOP_PARAMETERS, **CAN_PARAMETERS}
"""ROS parameters and their defaults (a ``--params-file`` YAML may set any of them); the loop's
and the CAN output's defaults are their dataclasses', read from them here."""


class NodeParameterError(InputFileError):
    """A ROS parameter of the node has a wrong type or an impossible value."""


LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


class ControllerNode(LifecycleNode):
    """See the module docstring. ``bus_factory(config, can_filters) -> can.BusABC`` replaces
    ``can.Bus`` for the output and the feedback reader (tests: a bus that fails)."""

    PROFILE_PARTS = ("feedback", "step", "frame", "command", "prepare", "plan", "diagnostics")
    """The parts of a tick timed in :attr:`profile_ms` (ms per tick that ran the part)."""

    def __init__(self, name: str = "festgp_controller", *, bus_factory=None, **kwargs):
        super().__init__(name, **kwargs)
        for key, value in PARAMETERS.items():
            self.declare_parameter(key, value)
        self.loop: ControlLoop | None = None
        self.output: CommandSender | None = None
        self.feedback: FeedbackReader | None = None
        self.schedule: TickScheduler | None = None
        self._bus_factory = bus_factory
        self._timer = None
        self._subs = []
        self._pubs = []
        # Timing of the last 100k ticks: tick (compute, without the preparation), compute ->
        # CAN frame, odometry arrival -> the first CAN frame sent after it, tick spacing, and
        # the tick's parts.
        n = 100_000
        self.tick_ms: deque[float] = deque(maxlen=n)
        self.prepare_ms: deque[float] = deque(maxlen=n)
        self.compute_ms: deque[float] = deque(maxlen=n)
        self.latency_ms: deque[float] = deque(maxlen=n)
        self.period_ms: deque[float] = deque(maxlen=n)
        self.profile_ms = {part: deque(maxlen=n) for part in self.PROFILE_PARTS}
        self.triggers: Counter = Counter()  # what started the ticks
        self._odom_arrival: float | None = None
        self._last_tick: float | None = None
        self._ticks = 0
        self.last_output = None

    def p(self, name: str):
        return self.get_parameter(name).value

    def configs(self) -> tuple[LoopConfig, CanConfig]:
        """The loop's and the CAN output's settings from the parameters, checked as a YAML file
        is (:func:`festgp.yamlconfig.build_flat`; :class:`NodeParameterError` naming the
        parameter)."""
        source = f"ROS parameters of {self.get_fully_qualified_name()}"
        loop = build_flat(
            LoopConfig, {k: self.p(k) for k in LOOP_PARAMETERS}, source, NodeParameterError
        )
        can_values = {k.removeprefix(CAN_PREFIX): self.p(k) for k in CAN_PARAMETERS}
        can_values["send_rate_hz"] = 2.0 * loop.rate_hz
        can_values["safe_stop_decel_mps2"] = loop.safe_decel_mps2
        can = build_flat(CanConfig, can_values, source, NodeParameterError, where=CAN_PREFIX)
        for key in ("plan_rate_hz", "diagnostics_rate_hz"):
            if not float(self.p(key)) > 0:
                raise NodeParameterError(source, "must be positive", key)
        return loop, can

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._build()
        except Exception as exc:  # a bad parameter or file: refuse to configure, say why
            self.get_logger().error(f"configure failed: {type(exc).__name__}: {exc}")
            self._teardown()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def _build(self) -> None:
        t0 = time.perf_counter()
        car = load_car(self.p("car_file") or DEFAULT_CAR_FILE)
        rate = float(self.p("rate_hz"))
        cfg, can_cfg = self.configs()
        ctrl = self._controller(car, rate)
        track = load_track(self.p("track")) if self.p("track") else None
        self.loop = ControlLoop(ctrl, car, cfg, track=track)
        self.schedule = TickScheduler(1.0 / rate, cfg.trigger, cfg.tick_grace, cfg.tick_min_gap)
        self.output = CommandSender(can_cfg, car, bus_factory=self._bus_factory)
        if self.p("steering_from_can"):
            self.feedback = FeedbackReader(can_cfg, car, bus_factory=self._bus_factory)
        self._every = {
            key: max(round(rate / float(self.p(f"{key}_rate_hz"))), 1)
            for key in ("plan", "diagnostics")
        }
        sensor = qos_profile_sensor_data
        self._subs = [
            self.create_subscription(Odometry, T.SLAM_ODOM, self._on_odom, sensor),
            self.create_subscription(Imu, T.IMU, self._on_imu, sensor),
            self.create_subscription(JointState, T.STEERING, self._on_steering, sensor),
            self.create_subscription(Path, PATH_TOPIC, self._on_path, LATCHED),
        ]
        pub = self.create_lifecycle_publisher
        self.pub_plan = pub(Path, PLAN_TOPIC, 5)
        self.pub_markers = pub(MarkerArray, MARKER_TOPIC, 5)
        self.pub_command = pub(JointState, T.COMMAND, 10)
        self.pub_diag = pub(DiagnosticArray, T.DIAGNOSTICS, 10)
        self._pubs = [self.pub_plan, self.pub_markers, self.pub_command, self.pub_diag]
        self._command_msg = C.joint_state(C.time_msg(0.0), T.COMMAND_FIELDS, (0.0,) * 4)
        self._plan_msgs = C.PlanMessages()
        self._timer = self.create_timer(1.0 / rate, self._on_timer)
        self.get_logger().info(
            f"configured {ctrl.name} at {rate:g} Hz, tick on {cfg.trigger}, in "
            f"{time.perf_counter() - t0:.1f} s "
            f"(track: {track.name if track else 'from ' + PATH_TOPIC})"
        )

    def _controller(self, car, rate: float):
        """The ``controller`` parameter's controller (festgp.factory); the MPC family gets the
        node's MPC parameters, the GP ones (gp-mpc-online adapts off the timer) ``gp_file``."""
        kind = self.p("controller")
        options = {}
        if kind in MPC_CONTROLLERS:
            mpc = {"config": self.p("mpc_config"), "delay": {"mode": self.p("delay_mode")}}
            options = {**mpc, "rate_hz": rate}
        if kind in GP_CONTROLLERS:
            if not self.p("gp_file"):
                raise ValueError(f"controller {kind!r} needs the gp_file parameter")
            options["gp"] = self.p("gp_file")
        return make_controller(kind, car.params, **options)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.loop.activate()
        self.schedule.reset()
        self.get_logger().info("active: commands enabled")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.loop.deactivate()
        if self.output is not None:
            self.output.safe_stop(self.now_s(), "deactivated")
        self.get_logger().info("inactive: safe stop sent")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.output is not None and self.loop is not None and self.loop.active:
            self.output.safe_stop(self.now_s(), "shutdown")
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self):
        self._teardown()
        return super().destroy_node()

    def _teardown(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        for pub in self._pubs:
            self.destroy_lifecycle_publisher(pub)
        self._pubs = []
        if self.output is not None:
            self.output.close()
            self.output = None
        if self.feedback is not None:
            self.feedback.close()
            self.feedback = None

    # ------------------------------------------------------------------ inputs
    def _on_odom(self, msg) -> None:
        if self.loop is None:
            return
        now = self.now_s()
        arrival = time.perf_counter()
        if not self.loop.odometry(now, *M.odometry_values(msg)):
            return
        self.output.mark_state(now)
        if self._odom_arrival is None:
            self._odom_arrival = arrival
        if self.schedule.on_pose(now):
            self._tick(now, arrival, "pose")
        else:
            self._arm_timer(now)  # the expected next pose moved the deadline

    def _on_imu(self, msg) -> None:
        if self.loop is None:
            return
        now = self.now_s()
        t0 = time.perf_counter()
        if self.loop.imu_sample(now, *M.imu_values(msg)) and self.schedule.on_imu(now):
            self._tick(now, t0, "imu")

    def _on_steering(self, msg) -> None:
        if self.loop is not None:
            self.loop.steering(self.now_s(), *M.steering_angle(msg))

    def _on_path(self, msg) -> None:
        if self.loop is None:
            return
        if not self.loop.path(M.path_points(msg)):
            why = self.loop.last_path_error or "too few or non-finite points"
            self.get_logger().warning(f"path rejected ({len(msg.poses)} poses): {why}")

    # ------------------------------------------------------------------ the tick
    def _on_timer(self) -> None:
        t0 = time.perf_counter()
        now = self.now_s()
        if not self.schedule.event_driven or self.schedule.due(now):
            self._tick(now, t0, "timer")
        else:
            self._arm_timer(now)

    def _arm_timer(self, now: float) -> None:
        """Event-driven: the timer fires at the scheduler's fallback deadline."""
        if self._timer is None or not self.schedule.event_driven:
            return
        self._timer.timer_period_ns = int(self.schedule.wait_s(now) * 1e9)
        self._timer.reset()

    def _tick(self, now: float, t0: float, trigger: str) -> None:
        """One control tick started at ``t0`` (perf_counter): CAN frame first, the rest after."""
        if self._last_tick is not None:
            self.period_ms.append((t0 - self._last_tick) * 1e3)
        self._last_tick = t0
        self.schedule.ticked(now)
        self._arm_timer(now)
        prof = self.profile_ms
        out = self.loop.tick(now)
        self.last_output = out
        t2 = time.perf_counter()
        if out.mode == TickMode.IDLE:
            self._poll_feedback(now)
            return
        self.triggers[trigger] += 1
        prof["step"].append((t2 - t0) * 1e3)
        if out.mode == TickMode.DRIVE:
            cmd = DriveCommand(
                out.accel_mps2, out.target_speed_mps, out.delta_cmd_rad, out.steer_rate_radps
            )
            self.output.send(cmd, now)
        else:
            self.output.safe_stop(now, out.fault or "safe")
        t3 = time.perf_counter()
        prof["frame"].append((t3 - t2) * 1e3)
        self.compute_ms.append((t3 - t0) * 1e3)
        if self._odom_arrival is not None:
            self.latency_ms.append((t3 - self._odom_arrival) * 1e3)
            self._odom_arrival = None
        self.output.tick(now)
        self.output.send_status(
            now, out.solve_ms * 1e-3, self.loop.events.get("controller fallback", 0)
        )
        if out.new_fault and out.fault:
            self.get_logger().warning(f"safe stop: {out.fault}")
        elif out.new_fault:
            self.get_logger().info(f"driving again (was: {out.info.get('recovered_from')})")
        msg = self._command_msg
        C.set_time(msg.header.stamp, now)
        rack = self.output.rack_map.rack_m(out.delta_cmd_rad)
        msg.position = [out.accel_mps2, out.steer_rate_radps, out.delta_cmd_rad, float(rack)]
        self.pub_command.publish(msg)
        t4 = time.perf_counter()
        prof["command"].append((t4 - t3) * 1e3)
        if self._poll_feedback(now):  # off the critical path: the next tick's steering angle
            t5 = time.perf_counter()
            prof["feedback"].append((t5 - t4) * 1e3)
            t4 = t5
        if out.mode == TickMode.DRIVE:
            # RTI preparation of the next tick, after the command is out (not in tick_ms)
            self.prepare_ms.append(self.loop.prepare())
        t5 = time.perf_counter()
        prof["prepare"].append((t5 - t4) * 1e3)
        self._ticks += 1
        if out.plan_xy is not None and out.mode == TickMode.DRIVE:
            if self._ticks % self._every["plan"] == 0:
                path, markers = self._plan_msgs.update(out.plan_xy, now)
                self.pub_plan.publish(path)
                self.pub_markers.publish(markers)
                prof["plan"].append((time.perf_counter() - t5) * 1e3)
        t6 = time.perf_counter()
        if out.new_fault or self._ticks % self._every["diagnostics"] == 0:
            self._publish_diagnostics(out, now, (t4 - t0))
            prof["diagnostics"].append((time.perf_counter() - t6) * 1e3)
        self.tick_ms.append((time.perf_counter() - t0 - (t5 - t4)) * 1e3)

    def _poll_feedback(self, now: float) -> bool:
        """The CAN feedback frames waiting: the newest steering angle into the loop. False
        without a reader."""
        if self.feedback is None:
            return False
        fb = self.feedback.poll(now)
        if fb is not None:
            self.loop.steering(now, fb.time_s, fb.steer_rad, source="can")
        return True

    def _publish_diagnostics(self, out, now: float, tick_s: float) -> None:
        level = (
            0
            if out.mode == TickMode.DRIVE and not out.info.get("fallback")
            else (2 if out.mode == TickMode.SAFE else 1)
        )
        values = {
            "mode": out.mode,
            "fault": out.fault or "",
            "solve_time_s": out.solve_ms * 1e-3,
            "tick_time_s": tick_s,
            "fallbacks": self.loop.events.get("controller fallback", 0),
            "safe_ticks": sum(v for k, v in self.loop.events.items() if k.startswith("safe:")),
        }
        for key in ("gp_std_ec_m", "gp_std_vy_mps", "gp_std_r_radps", "gp_friction_factor_min"):
            if key in out.info:
                values[key] = float(out.info[key])
        values.update(self.output.stats)
        stamp = C.time_msg(now)
        self.pub_diag.publish(
            C.diagnostics_msg(stamp, "festgp controller", level, out.fault or "ok", values)
        )
