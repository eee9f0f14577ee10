"""The controller interface of the closed-loop runner and of the onboard control loop.

A controller sees what the car's software sees: a :class:`StateEstimate` assembled from the
sensors (late SLAM pose, IMU yaw rate, wheel-speed/estimator velocity, the rack potentiometer
through the nominal Ackermann table), never the plant's true state. It returns a
:class:`Command` of longitudinal acceleration and steering rate, the MPC's inputs (thesis 5.2.3);
the runner integrates the steering rate into the commanded bicycle angle that goes to the car.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class StateEstimate:
    """What the controller knows at ``time_s`` (SI units, world frame for the pose).

    ``pose_time_s`` is the time the pose was valid (``time_s - pose_time_s`` is its age, about
    the SLAM latency); ``delta_cmd_rad`` is the steering angle last commanded; ``delta_meas_rad``
    the measured one (rack potentiometer through the nominal table). ``vx_fresh`` /
    ``yaw_rate_fresh``: that value was measured at ``time_s`` (within a sensor period: wheel
    speeds, IMU), not with the pose (SLAM odometry), so a delay prediction must not add the
    pose's age onto it.
    """

    time_s: float
    pose_time_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    delta_meas_rad: float
    delta_cmd_rad: float
    ax_mps2: float = 0.0
    ay_mps2: float = 0.0
    vx_fresh: bool = False
    yaw_rate_fresh: bool = False

    def as_array(self) -> np.ndarray:
        """[X, Y, psi, v_x, v_y, r, delta] in the dynamic bicycle's state order."""
        return np.array(
            [
                self.x_m,
                self.y_m,
                self.yaw_rad,
                self.vx_mps,
                self.vy_mps,
                self.yaw_rate_radps,
                self.delta_cmd_rad,
            ]
        )


@dataclass(frozen=True)
class Command:
    """Acceleration (m/s^2) and steering rate (rad/s); ``info`` carries solver statistics."""

    accel_mps2: float
    steer_rate_radps: float
    info: dict = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """Anything the runner (festgp.sim.runner) and the car's loop (festgp.onboard.loop) can
    drive, built by name in festgp.factory. Per control period: :meth:`step` on the estimate,
    the command goes out, then :meth:`prepare` (outside the step's latency)."""

    name: str
    rate_hz: float

    def reset(self, track) -> None:
        """Called once before a run with the track the car will drive."""
        ...

    def step(self, est: StateEstimate) -> Command:
        """One control decision; must return finite values."""
        ...

    def prepare(self) -> None:
        """Work for the next step done after this step's command is out (the MPC's RTI
        preparation phase); may do nothing."""
        ...

    def statistics(self) -> dict:
        """Counts and timings of the run so far (JSON-able; empty when there are none)."""
        ...


@runtime_checkable
class Planner(Protocol):
    """A controller that keeps the trajectory it planned (the MPC): ``plan_z``, one row per
    stage of its horizon, [X, Y, psi, v_x, ...] in the world frame; None without a plan."""

    plan_z: np.ndarray | None
