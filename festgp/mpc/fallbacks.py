"""What the MPC does when it cannot trust an estimate or a solve: refuse the input, drop a plan
that left the model's range, fly the shifted previous plan, or brake in lane.

A failed step (estimate refused, QP failed, infeasible, over its time budget, non-finite) takes
the shifted previous plan's first command at most ``solver.max_shift_fallbacks`` times in a row
(:class:`FallbackPolicy`); after that, or without a plan, the car brakes at
``brake_decel_mps2`` steering by pure pursuit on the path (:func:`brake_command`).
"""

from __future__ import annotations

import math

import numpy as np

from festgp.control.base import StateEstimate
from festgp.control.baselines import axle_point, lookahead_distance, pure_pursuit_angle
from festgp.mpc.problem import IVX, IVY
from festgp.mpc.status import Fallback, Fault
from festgp.track.geometry import Track

BRAKE_LOOKAHEAD_MIN_M = 3.0
BRAKE_LOOKAHEAD_GAIN_S = 0.3
"""Pure-pursuit look-ahead of the brake fallback: l_d = 3 m + 0.3 s v_x."""

STANDSTILL_MPS = 0.1
"""At or below this speed the brake fallback holds the car (zero acceleration)."""


def estimate_fault(est: StateEstimate, max_pose_age_s: float) -> str | None:
    """Why ``est`` cannot be used (a :class:`Fault`, with the pose's age), or None."""
    fresh = math.isfinite(est.time_s) and math.isfinite(est.pose_time_s)
    if not (np.all(np.isfinite(est.as_array())) and fresh):
        return Fault.NONFINITE_ESTIMATE
    age = est.time_s - est.pose_time_s
    if age > max_pose_age_s or age < -1e-6:
        return Fault.STALE_POSE.detail(f"{age * 1e3:.0f} ms old")
    return None


def plan_sane(
    z: np.ndarray, w: np.ndarray, lateral_max: float, v_max_mps: float, max_slack: float
) -> bool:
    """The plan stays inside the model's range: |v_y| <= 3 x ``lateral_max``, 0 <= v_x <= 1.2
    ``v_max_mps`` (to 0.5 m/s), slacks <= ``max_slack``. A plan beyond it (e.g. v_y of 12 m/s
    after braking into the kinematic blend) linearises the next QP into nonsense."""
    vy_ok = np.max(np.abs(z[:, IVY])) <= 3.0 * lateral_max
    vx_ok = np.min(z[:, IVX]) >= -0.5 and np.max(z[:, IVX]) <= 1.2 * v_max_mps
    return bool(vy_ok and vx_ok and np.max(w[:, 3:]) <= max_slack)


def brake_command(
    est: StateEstimate,
    track: Track,
    lr_m: float,
    wheelbase_m: float,
    rate_hz: float,
    brake_decel_mps2: float,
) -> tuple[float, float]:
    """(acceleration, steering rate) of controlled braking in lane: ``-brake_decel_mps2`` (0 at
    standstill), steering towards the pure-pursuit angle on ``track`` within one period (no
    steering change when the pose is not finite)."""
    a = -brake_decel_mps2
    rate = 0.0
    vals = (est.x_m, est.y_m, est.yaw_rad, est.vx_mps, est.delta_cmd_rad)
    if all(math.isfinite(float(v)) for v in vals):
        rear = axle_point(est.x_m, est.y_m, est.yaw_rad, -lr_m)
        s, _, _ = track.project(rear)
        l_d = lookahead_distance(
            est.vx_mps, BRAKE_LOOKAHEAD_MIN_M, BRAKE_LOOKAHEAD_GAIN_S, math.inf
        )
        delta, _ = pure_pursuit_angle(track, rear, est.yaw_rad, s, l_d, wheelbase_m)
        rate = (delta - est.delta_cmd_rad) * rate_hz
    if est.vx_mps is not None and math.isfinite(est.vx_mps) and est.vx_mps <= STANDSTILL_MPS:
        a = 0.0
    return a, rate


class FallbackPolicy:
    """Which fallback a failed step gets: the shifted plan while there is one and fewer than
    ``max_shift`` failures came in a row, else braking."""

    def __init__(self, max_shift: int):
        self.max_shift = int(max_shift)
        self.streak = 0

    def succeeded(self) -> None:
        self.streak = 0

    def failed(self, have_plan: bool) -> Fallback:
        self.streak += 1
        if not have_plan or self.streak > self.max_shift:
            return Fallback.BRAKE
        return Fallback.SHIFT
