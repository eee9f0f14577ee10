"""Lateral-velocity Kalman filter (thesis 4.5).

No ground-speed sensor works on FEST18: v_y from differences of SLAM positions is noisy, v_y from
integrating the model drifts. The filter fuses both (a scalar extended Kalman filter):

  predict  v_y <- v_y + dt * f_vy(v_x, v_y, r, delta)   (the dynamic bicycle's v_y', eq. 13, with
           the measured v_x, IMU yaw rate and rack angle, in explicit substeps of at most
          ``substep_s`` because
           v_y' is stiff; P <- F P F + (q dt)^2, F the chained substep Jacobians)
  update   z = body-frame lateral component of (p_k - p_{k-1}) / (t_k - t_{k-1}), rotated with the
           mean yaw of the two poses; R = 2 sigma_pos^2 / dt^2 (two independent position errors).

It runs in pose time (each SLAM pose is one predict + update step), so its estimate belongs to
the pose's stamp, as the rest of the state estimate does; the controller predicts over the delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from festgp.physics.dynamic import dynamic_bicycle
from festgp.physics.ops import NUMPY
from festgp.physics.params import VehicleParams


@dataclass(frozen=True)
class LateralKFConfig:
    """Noise settings: ``position_noise_m`` of SLAM (1 sigma), ``process_noise_mps2`` the model's
    error in v_y' (1 sigma, m/s^2), ``max_step_s`` the longest pose gap still fused."""

    position_noise_m: float = 0.03
    process_noise_mps2: float = 1.0
    initial_std_mps: float = 0.5
    max_step_s: float = 0.5
    substep_s: float = 0.005
    max_abs_vy_mps: float = 8.0


class LateralVelocityKF:
    """Scalar EKF for v_y (see the module docstring); ``update`` returns the new estimate."""

    def __init__(self, params: VehicleParams, config: LateralKFConfig | None = None):
        self.params = params
        self.config = config or LateralKFConfig()
        self.reset()

    def reset(self) -> None:
        self.vy_mps = 0.0
        self.var = self.config.initial_std_mps**2
        self._last: tuple[float, float, float, float] | None = None  # t, x, y, yaw

    def _vy_dot(self, vx, vy, r, delta) -> float:
        x = np.array([0.0, 0.0, 0.0, vx, vy, r, delta])
        return float(dynamic_bicycle(x, np.zeros(2), self.params, NUMPY)[4])

    def update(self, stamp_s, x_m, y_m, yaw_rad, vx_mps, yaw_rate_radps, delta_rad) -> float:
        """Fuse one pose (stamp, position, yaw) with the measured v_x, yaw rate and steering."""
        c = self.config
        last = self._last
        self._last = (stamp_s, x_m, y_m, yaw_rad)
        if last is None:
            return self.vy_mps
        dt = stamp_s - last[0]
        if not (0.0 < dt <= c.max_step_s):  # a gap or a repeated stamp: restart from here
            self.var = c.initial_std_mps**2
            return self.vy_mps
        vx = max(float(vx_mps), 0.0)
        # v_y' is stiff (eigenvalue about -(C_f + C_r) / (m v_x), tens of 1/s): explicit steps of
        # at most substep_s, with the Jacobian of the whole prediction chained through them.
        n = max(math.ceil(dt / c.substep_s), 1)
        h = dt / n
        vy_pred, jac, eps = self.vy_mps, 1.0, 1e-4
        for _ in range(n):
            f0 = self._vy_dot(vx, vy_pred, yaw_rate_radps, delta_rad)
            dfdvy = (self._vy_dot(vx, vy_pred + eps, yaw_rate_radps, delta_rad) - f0) / eps
            vy_pred += h * f0
            jac *= 1.0 + h * dfdvy
        var_pred = jac * self.var * jac + (c.process_noise_mps2 * dt) ** 2
        yaw_mid = last[3] + 0.5 * math.remainder(yaw_rad - last[3], 2.0 * math.pi)
        vxw, vyw = (x_m - last[1]) / dt, (y_m - last[2]) / dt
        z = -math.sin(yaw_mid) * vxw + math.cos(yaw_mid) * vyw
        r_meas = 2.0 * c.position_noise_m**2 / dt**2
        gain = var_pred / (var_pred + r_meas)
        vy = vy_pred + gain * (z - vy_pred)
        self.var = (1.0 - gain) * var_pred
        if not math.isfinite(vy):
            self.reset()
            return 0.0
        self.vy_mps = float(np.clip(vy, -c.max_abs_vy_mps, c.max_abs_vy_mps))
        return self.vy_mps
