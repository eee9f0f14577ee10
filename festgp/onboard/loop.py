"""The car's control loop without ROS: input guards, the state estimate, the controller step and
a safe command whenever something is wrong.

The ROS node (:mod:`festgp.ros.controller_node`) feeds messages in and sends what :meth:`tick`
returns; bag replay (:mod:`festgp.onboard.replay`) does the same from a rosbag2 file. Times are
seconds on the node's clock (``now_s``) and message stamps (time of validity, ``stamp_s``).

Every input is checked before it is used, and a rejected input never stops the loop:

- non-finite odometry / IMU / steering values -> dropped (counted);
- a stamp older than the last accepted one (time jumping backwards) -> dropped; if
  ``timeline_reset_count`` messages in a row continue on the new timeline (a restarted simulator
  or bag), the loop resets and follows it;
- a stamp in the future (more than ``future_tolerance_s``) -> dropped;
- a pose older than ``pose_timeout_s`` at a tick -> safe command;
- a path with fewer than ``min_path_points`` usable points or non-finite values -> rejected, the
  previous path is kept; no path at all, the car past the end of an open path or farther than
  ``max_path_distance_m`` from it -> safe command.

The safe command brakes at ``safe_decel_mps2`` (zero once stopped) and holds the steering (zero
steering rate). :class:`TickOutput` says which it was and why; ``new_fault`` is true on the first
tick of a fault episode, so a caller logs one message per episode, not one per tick.
"""

from __future__ import annotations

import enum
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from festgp.control.base import Command, Controller, Planner, StateEstimate
from festgp.onboard.lateral_kf import LateralKFConfig, LateralVelocityKF
from festgp.onboard.schedule import Trigger
from festgp.physics.params import Car
from festgp.track.geometry import Track


@dataclass(frozen=True)
class LoopConfig:
    """Guards and fallbacks of the loop (seconds, m, m/s^2). The controller node's parameters
    of the same names (``lateral_kf.<name>`` for the filter) take these defaults."""

    rate_hz: float = 20.0
    pose_timeout_s: float = 0.35
    future_tolerance_s: float = 0.05
    timeline_reset_count: int = 5
    safe_decel_mps2: float = 4.0
    min_path_points: int = 4
    path_half_width_m: float = 1.5
    path_closed_gap_m: float = 3.0
    max_path_distance_m: float = 5.0
    path_end_margin_m: float = 0.5
    use_odometry_velocity: bool = True
    """False: v_y from the lateral-velocity Kalman filter (thesis 4.5) instead of the twist."""
    trigger: Literal["pose", "fresher", "timer"] = "pose"
    """What starts a tick (:class:`festgp.onboard.schedule.Trigger`): ``pose``, ``fresher``
    (pose or IMU), ``timer`` (fixed rate)."""
    tick_grace: float = 0.25
    """Periods the fallback tick waits for a pose expected just after it."""
    tick_min_gap: float = 0.5
    """Periods after a tick within which a pose does not start another."""
    imu_fresh_s: float = 0.05
    """An IMU sample older than this at a tick: the yaw rate comes with the pose instead."""
    steering_feedback_timeout_s: float = 0.1
    """The CAN feedback's steering angle is used while this fresh; the topic's otherwise."""
    lateral_kf: LateralKFConfig = field(default_factory=LateralKFConfig)

    def __post_init__(self):
        checks = {
            "rate_hz": self.rate_hz > 0,
            "pose_timeout_s": self.pose_timeout_s > 0,
            "safe_decel_mps2": self.safe_decel_mps2 > 0,
            "min_path_points": self.min_path_points >= 2,
            "path_half_width_m": self.path_half_width_m > 0,
            "trigger": self.trigger in {t.value for t in Trigger},
            "tick_grace": 0.0 <= self.tick_grace < 1.0,
            "tick_min_gap": 0.0 <= self.tick_min_gap <= 1.0,
            "imu_fresh_s": self.imu_fresh_s > 0,
            "steering_feedback_timeout_s": self.steering_feedback_timeout_s > 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid loop settings: {', '.join(bad)}")


class TickMode(enum.StrEnum):
    """What a tick sends."""

    DRIVE = "drive"  # the controller's command
    SAFE = "safe"  # brake and hold the steering
    IDLE = "idle"  # not active: nothing to send


@dataclass(frozen=True)
class TickOutput:
    """What one tick decided: its :class:`TickMode`, the command, and the fault if any."""

    mode: TickMode
    accel_mps2: float
    steer_rate_radps: float
    delta_cmd_rad: float
    target_speed_mps: float
    fault: str | None = None
    new_fault: bool = False
    info: dict = field(default_factory=dict)
    plan_xy: np.ndarray | None = None
    solve_ms: float = 0.0


@dataclass
class _Pose:
    stamp_s: float
    x: float
    y: float
    yaw: float
    vx: float
    vy: float
    r: float


class ControlLoop:
    """See the module docstring. ``controller`` is any :class:`Controller` (the MPC on the car);
    ``track`` the known track (second-lap mode) or None to wait for a path message."""

    def __init__(
        self,
        controller: Controller,
        car: Car,
        config: LoopConfig | None = None,
        track: Track | None = None,
    ):
        self.controller = controller
        self._planner = isinstance(controller, Planner)  # publishes its plan (once: not per tick)
        self.car = car
        self.config = config or LoopConfig()
        self.kf = LateralVelocityKF(car.params, self.config.lateral_kf)
        self.events: Counter = Counter()
        self.active = False
        self.track: Track | None = None
        self._path_key: bytes | None = None
        self.last_path_error: str | None = None
        self._reset_inputs()
        if track is not None:
            self.set_track(track)

    # ------------------------------------------------------------------ state
    def _reset_inputs(self) -> None:
        self.pose: _Pose | None = None
        self.imu: tuple[float, float, float, float] | None = None  # stamp, r, ax, ay
        self.delta_meas: float | None = None
        self._steer_can_s: float | None = None  # node time of the last CAN steering angle
        self.delta_cmd = 0.0
        self._last_stamp: dict[str, float] = {}
        self._jump: dict[str, tuple[float, int]] = {}
        self._fault: str | None = None
        self.kf.reset()

    def set_track(self, track: Track) -> None:
        """Drive ``track`` from now on (resets the controller; the jit caches stay warm)."""
        self.track = track
        self.controller.reset(track)

    def activate(self) -> None:
        """Allow commands; the steering integrator starts from the measured angle."""
        self.active = True
        self.delta_cmd = self.delta_meas if self.delta_meas is not None else 0.0
        if self.track is not None:
            self.controller.reset(self.track)

    def deactivate(self) -> None:
        self.active = False

    # ------------------------------------------------------------------ inputs
    def _fresh(self, topic: str, stamp_s: float, now_s: float, values) -> bool:
        """Common checks of one message; True when it is to be used."""
        if not (math.isfinite(stamp_s) and all(math.isfinite(float(v)) for v in values)):
            self.events[f"rejected {topic}: non-finite"] += 1
            return False
        if stamp_s > now_s + self.config.future_tolerance_s:
            self.events[f"rejected {topic}: stamp in the future"] += 1
            return False
        last = self._last_stamp.get(topic)
        if last is not None and stamp_s < last:
            # A backwards jump: follow the new timeline only once it has held for a while.
            prev, count = self._jump.get(topic, (-math.inf, 0))
            count = count + 1 if stamp_s >= prev else 1
            self._jump[topic] = (stamp_s, count)
            if count < self.config.timeline_reset_count:
                self.events[f"rejected {topic}: time jumped backwards"] += 1
                return False
            self.events["timeline reset"] += 1
            track, active = self.track, self.active
            self._reset_inputs()
            if track is not None:
                self.controller.reset(track)
            self.active = active
        self._jump.pop(topic, None)
        self._last_stamp[topic] = stamp_s
        return True

    def odometry(self, now_s, stamp_s, x_m, y_m, yaw_rad, vx_mps, vy_mps, r_radps) -> bool:
        """A pose + body twist (vy may be NaN when the estimator gives none: the filter's is
        used)."""
        vy_given = math.isfinite(float(vy_mps))
        vy_check = vy_mps if vy_given else 0.0
        if not self._fresh(
            "odometry", stamp_s, now_s, (x_m, y_m, yaw_rad, vx_mps, vy_check, r_radps)
        ):
            return False
        r_now = self.imu[1] if self.imu is not None else r_radps
        delta = self.delta_meas if self.delta_meas is not None else self.delta_cmd
        vy_kf = self.kf.update(stamp_s, x_m, y_m, yaw_rad, vx_mps, r_now, delta)
        use_twist = self.config.use_odometry_velocity and vy_given
        vy = float(vy_mps) if use_twist else vy_kf
        self.pose = _Pose(stamp_s, x_m, y_m, yaw_rad, vx_mps, vy, r_radps)
        self.events["odometry"] += 1
        return True

    def imu_sample(self, now_s, stamp_s, yaw_rate_radps, ax_mps2=0.0, ay_mps2=0.0) -> bool:
        if not self._fresh("imu", stamp_s, now_s, (yaw_rate_radps, ax_mps2, ay_mps2)):
            return False
        self.imu = (stamp_s, float(yaw_rate_radps), float(ax_mps2), float(ay_mps2))
        return True

    def steering(self, now_s, stamp_s, bicycle_angle_rad, source: str = "topic") -> bool:
        """Measured bicycle steering angle (rack feedback through the Ackermann table), from
        the CAN feedback frame (``source="can"``) or the steering topic; the topic's is used
        only while no CAN angle came for ``steering_feedback_timeout_s``."""
        topic = "steering" if source == "topic" else f"steering {source}"
        if not self._fresh(topic, stamp_s, now_s, (bicycle_angle_rad,)):
            return False
        if source == "topic":
            last_can = self._steer_can_s
            if last_can is not None and now_s - last_can <= self.config.steering_feedback_timeout_s:
                return False  # the CAN feedback is fresher and preferred
        else:
            self._steer_can_s = now_s
        self.delta_meas = float(bicycle_angle_rad)
        self.events[f"steering from {source}"] += 1
        return True

    def path(self, xy) -> bool:
        """A centre line (N, 2) in the world frame; closed when its ends meet."""
        try:
            pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        except (TypeError, ValueError):
            self.events["rejected path: malformed"] += 1
            return False
        if not np.all(np.isfinite(pts)):
            self.events["rejected path: non-finite"] += 1
            return False
        keep = np.ones(len(pts), bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-3
        pts = pts[keep]
        if len(pts) < self.config.min_path_points:
            self.events["rejected path: too few points"] += 1
            return False
        key = pts.round(3).tobytes()
        if key == self._path_key:
            return True
        closed = bool(np.linalg.norm(pts[0] - pts[-1]) < self.config.path_closed_gap_m)
        if closed and np.linalg.norm(pts[0] - pts[-1]) < 1e-3:
            pts = pts[:-1]
        try:
            hw = self.config.path_half_width_m
            track = Track.from_centre("path", pts, hw, hw, closed)
        except Exception as exc:  # a path the track checks refuse (self-crossing, too short)
            self.events["rejected path: invalid"] += 1
            self.last_path_error = str(exc)
            return False
        self._path_key = key
        self.events["path"] += 1
        self.set_track(track)
        return True

    # ------------------------------------------------------------------ the tick
    def estimate(self, now_s: float) -> StateEstimate | None:
        p = self.pose
        if p is None:
            return None
        r, ax, ay = p.r, 0.0, 0.0
        imu_fresh = self.imu is not None and now_s - self.imu[0] <= self.config.imu_fresh_s
        if imu_fresh:
            _, r, ax, ay = self.imu
        delta_meas = self.delta_meas if self.delta_meas is not None else self.delta_cmd
        return StateEstimate(
            time_s=now_s,
            pose_time_s=p.stamp_s,
            x_m=p.x,
            y_m=p.y,
            yaw_rad=p.yaw,
            vx_mps=p.vx,
            vy_mps=p.vy,
            yaw_rate_radps=r,
            delta_meas_rad=delta_meas,
            delta_cmd_rad=self.delta_cmd,
            ax_mps2=ax,
            ay_mps2=ay,
            yaw_rate_fresh=imu_fresh,  # v_x comes with the odometry pose
        )

    def _why_not_drive(self, now_s: float) -> str | None:
        if self.track is None:
            return "no valid path"
        if self.pose is None:
            return "no odometry yet"
        age = now_s - self.pose.stamp_s
        if age > self.config.pose_timeout_s:
            return f"stale odometry ({age * 1e3:.0f} ms old)"
        s, e, _ = self.track.project(np.array([self.pose.x, self.pose.y]))
        if abs(e) > self.config.max_path_distance_m:
            return f"car {abs(e):.1f} m from the path"
        if not self.track.closed and s >= self.track.length - self.config.path_end_margin_m:
            return "path behind the car"
        return None

    def _safe(self, reason: str) -> TickOutput:
        kind = _fault_kind(reason)
        new = self._fault is None or kind != _fault_kind(self._fault)
        self._fault = reason
        self.events[f"safe: {kind}"] += 1
        vx = self.pose.vx if self.pose is not None else 0.0
        moving = math.isfinite(vx) and vx > 0.1
        a = -self.config.safe_decel_mps2 if moving else 0.0
        return TickOutput(TickMode.SAFE, a, 0.0, self.delta_cmd, 0.0, fault=reason, new_fault=new)

    def tick(self, now_s: float) -> TickOutput:
        """One control period: the controller's command, or a safe one (see the module doc)."""
        if not self.active:
            return TickOutput(TickMode.IDLE, 0.0, 0.0, self.delta_cmd, 0.0)
        self.events["ticks"] += 1
        reason = self._why_not_drive(now_s)
        if reason is not None:
            return self._safe(reason)
        est = self.estimate(now_s)
        try:
            cmd: Command = self.controller.step(est)
        except Exception as exc:  # the controller must never take the loop down
            self.events["controller exception"] += 1
            return self._safe(f"controller error: {type(exc).__name__}: {exc}")
        a, rate = float(cmd.accel_mps2), float(cmd.steer_rate_radps)
        if not (math.isfinite(a) and math.isfinite(rate)):
            return self._safe("controller returned a non-finite command")
        limits = self.car.params.limits
        rate = float(np.clip(rate, -limits.max_steer_rate_radps, limits.max_steer_rate_radps))
        period = 1.0 / self.config.rate_hz
        self.delta_cmd = float(
            np.clip(self.delta_cmd + rate * period, -limits.max_steer_rad, limits.max_steer_rad)
        )
        new = self._fault is not None
        recovered = self._fault
        self._fault = None
        info = dict(cmd.info)
        if new:
            info["recovered_from"] = recovered
        plan = self.controller.plan_z if self._planner else None
        plan_xy = None if plan is None else np.asarray(plan)[:, :2].copy()
        v_target = max(est.vx_mps + a * period, 0.0)
        if plan is not None and len(plan) > 1:
            v_target = max(float(np.asarray(plan)[1, 3]), 0.0)
        if info.get("fallback"):
            self.events["controller fallback"] += 1
        self.events["drive"] += 1
        return TickOutput(
            TickMode.DRIVE,
            a,
            rate,
            self.delta_cmd,
            v_target,
            fault=None,
            new_fault=new,
            info=info,
            plan_xy=plan_xy,
            solve_ms=float(info.get("solve_ms", 0.0)),
        )

    def prepare(self) -> float:
        """After a drive tick's command is sent: let the controller prepare its next step (the
        RTI preparation phase of the MPC, :meth:`festgp.mpc.controller.MPCController.prepare`).
        Returns the milliseconds it took (0 when inactive or after a fault)."""
        if not self.active or self._fault is not None:
            return 0.0
        t0 = time.perf_counter()
        try:
            self.controller.prepare()
        except Exception:  # the next tick then runs unprepared; never take the loop down
            self.events["prepare exception"] += 1
            return 0.0
        return (time.perf_counter() - t0) * 1e3

    def statistics(self) -> dict:
        out = {"events": dict(sorted(self.events.items()))}
        stats = self.controller.statistics()
        if stats:
            out["controller"] = stats
        return out


def _fault_kind(reason: str) -> str:
    """The reason without its numbers: ``stale odometry (412 ms old)`` -> ``stale odometry``."""
    return (
        reason.split(" (")[0].split(": ")[0]
        if reason.startswith("controller error")
        else (reason.split(" (")[0])
    )
