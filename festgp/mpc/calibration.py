"""Steering calibration between the MPC's model and the rack: estimated online, applied to the
command.

The wheels turn delta_real = g delta_sent + b for a sent angle delta_sent (the thesis's map was
never validated, 4.1; the fest18_real plant sets b and g, ``data/plants/fest18_real.yaml``). A
model that does not know (g, b) steers a little wrong everywhere: the MPC then runs off its path
on every straight and wide in every corner of one hand. This layer keeps the MPC's model as it
is and translates its steering angle into the angle to send,
delta_sent = (g_m delta_model + b_m - b) / g with (g_m, b_m) the model's own calibration, and
back for the angle last sent.

Online, (g, b) come from recursive least squares on the steady-state yaw rate of the linear
bicycle, r = v_x delta_real / (L + K v_x^2) (Gillespie eq. 6-15; K:
:func:`festgp.physics.dynamic.understeer_gradient`), with delta_real the sent angle one
steering delay earlier: y = r, phi = G(v_x) [delta_sent, 1], theta = [g, b]. A sample counts only
where that relation holds: speed above ``min_speed_mps``, lateral acceleration below
``max_lateral_accel_mps2`` (linear tyres) and the sent angle steady over ``steady_window_s``
before it reached the wheels. Exponential forgetting (Ljung, *System Identification*, 11.2)
follows slow changes. Each update is a 2 x 2 rank-one step.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import deque

import numpy as np

from festgp.control.base import StateEstimate
from festgp.mpc.config import Calibration
from festgp.mpc.learned import vehicle_of
from festgp.physics.dynamic import understeer_gradient


class SteeringOffsetEstimator:
    """Maps the model's steering angle to the angle sent and back; estimates (g, b) online.

    ``params``: the MPC's vehicle (its own calibration and understeer gradient); ``delay_s``:
    how long a sent angle takes to reach the wheels (dead time plus the actuator's lag).
    """

    def __init__(self, params, cfg: Calibration, delay_s: float):
        self.cfg = cfg
        vehicle = vehicle_of(params)
        self.model_gain = float(vehicle.steering.gain)
        self.model_offset = float(vehicle.steering.offset_rad)
        self.wheelbase_m = float(vehicle.chassis.wheelbase_m)
        self._vehicle = vehicle
        self.delay_s = float(delay_s)
        # the prior (g, b): as configured, or the model's own steering map
        self.prior = (
            self.model_gain if cfg.gain is None else float(cfg.gain),
            self.model_offset if cfg.offset_deg is None else math.radians(cfg.offset_deg),
        )
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self.theta = np.array(self.prior)
        self.cov = np.diag([c.prior_gain_std**2, math.radians(c.prior_offset_std_deg) ** 2])
        self.samples = 0
        self.sent: deque = deque()  # (t, delta_sent) over the last delay + window

    # ------------------------------------------------------------------ mapping
    @property
    def active(self) -> tuple[float, float]:
        """(g, b) in use: the estimate once ``min_samples`` samples are in, else the prior."""
        c = self.cfg
        if c.mode == "off":
            return 1.0, 0.0
        if c.mode == "online" and self.samples < c.min_samples:
            return self.prior
        g, b = self.theta
        lim = math.radians(c.max_offset_deg)
        return float(np.clip(g, c.gain_min, c.gain_max)), float(np.clip(b, -lim, lim))

    def to_model(self, delta_sent_rad: float) -> float:
        """The model's angle that turns the wheels as ``delta_sent_rad`` does."""
        if self.cfg.mode == "off":
            return delta_sent_rad
        g, b = self.active
        return (g * delta_sent_rad + b - self.model_offset) / self.model_gain

    def to_sent(self, delta_model_rad: float) -> float:
        """The angle to send so that the wheels turn as the model's ``delta_model_rad``."""
        if self.cfg.mode == "off":
            return delta_model_rad
        g, b = self.active
        return (self.model_gain * delta_model_rad + self.model_offset - b) / g

    def observe(self, est: StateEstimate) -> StateEstimate:
        """Take one estimate: an RLS step on its yaw rate if fresh (:meth:`update`), and the
        estimate with its commanded angle as the model's (:meth:`to_model`)."""
        if self.cfg.mode == "off":
            return est
        if est.yaw_rate_fresh:
            self.update(est.time_s, est.vx_mps, est.yaw_rate_radps)
        return dataclasses.replace(est, delta_cmd_rad=self.to_model(est.delta_cmd_rad))

    def send(
        self,
        t_s: float,
        rate: float,
        delta_model_next: float,
        delta_sent: float,
        rate_hz: float,
        steer_max_rad: float,
        rate_bounds: tuple[float, float],
    ) -> tuple[float, float]:
        """The steering rate to send at ``t_s`` so that the wheels turn as the model's
        ``delta_model_next`` one period (``1 / rate_hz``) on, from the angle last sent
        ``delta_sent`` (non-finite: 0), within +-``steer_max_rad`` and ``rate_bounds``; records
        the angle sent (:meth:`record`). Returns that rate and the model's angle it gives; with
        the calibration off, the model's ``rate`` and ``delta_model_next`` as they are."""
        if self.cfg.mode == "off":
            return rate, delta_model_next
        sent = delta_sent if math.isfinite(delta_sent) else 0.0
        target = float(np.clip(self.to_sent(delta_model_next), -steer_max_rad, steer_max_rad))
        rate = float(np.clip((target - sent) * rate_hz, *rate_bounds))
        sent_next = sent + rate / rate_hz
        self.record(t_s, sent_next)
        return rate, self.to_model(sent_next)

    # ------------------------------------------------------------------ estimation
    V_GRID_MPS = np.linspace(0.0, 40.0, 81)

    @functools.cached_property
    def _k_grid(self) -> np.ndarray:
        """K(v_x) on V_GRID_MPS, built on first use (only online estimation needs it)."""
        return np.asarray(understeer_gradient(self.V_GRID_MPS, self._vehicle), dtype=float)

    def warm_up(self) -> None:
        """Build K(v_x) now if online estimation will need it (JAX calls that must not fall
        into a control step)."""
        if self.cfg.mode == "online":
            _ = self._k_grid

    def yaw_gain(self, vx_mps: float) -> float:
        """Steady-state yaw rate per wheel angle, v_x / (L + K v_x^2) (1/s)."""
        k = float(np.interp(vx_mps, self.V_GRID_MPS, self._k_grid))
        return vx_mps / (self.wheelbase_m + k * vx_mps * vx_mps)

    def record(self, t_s: float, delta_sent_rad: float) -> None:
        """The angle sent at ``t_s`` (call once per command)."""
        if math.isfinite(t_s) and math.isfinite(delta_sent_rad):
            self.sent.append((float(t_s), float(delta_sent_rad)))
            keep = self.delay_s + self.cfg.steady_window_s + 0.2  # one older sample stays
            while len(self.sent) > 2 and self.sent[1][0] < t_s - keep:
                self.sent.popleft()

    def _steady_wheel_angle(self, t_s: float) -> float | None:
        """The sent angle at the wheels at ``t_s`` if it was steady over the window, else None."""
        if len(self.sent) < 2:
            return None
        t_at = t_s - self.delay_s
        t_from = t_at - self.cfg.steady_window_s
        if self.sent[0][0] > t_from:
            return None
        vals = [d for t, d in self.sent if t_from - 1e-9 <= t <= t_at + 1e-9]
        if len(vals) < 2 or max(vals) - min(vals) > self.cfg.steady_tolerance_rad:
            return None
        return float(vals[-1])  # the latest sent by t - delay: the one at the wheels

    def update(self, t_s: float, vx_mps: float, yaw_rate_radps: float) -> bool:
        """One RLS step from a yaw-rate measurement at ``t_s``; True if the sample was used."""
        c = self.cfg
        if c.mode != "online":
            return False
        if not all(math.isfinite(v) for v in (t_s, vx_mps, yaw_rate_radps)):
            return False
        if vx_mps < c.min_speed_mps or abs(vx_mps * yaw_rate_radps) > c.max_lateral_accel_mps2:
            return False
        delta = self._steady_wheel_angle(t_s)
        if delta is None:
            return False
        yaw_gain = self.yaw_gain(vx_mps)
        phi = yaw_gain * np.array([delta if c.estimate_gain else 0.0, 1.0])
        if not c.estimate_gain:  # the gain is the prior's: r - G g delta is the offset's
            yaw_rate_radps -= yaw_gain * self.theta[0] * delta
        prior = c.prior_gain_std**2 + math.radians(c.prior_offset_std_deg) ** 2
        # forget only while the covariance is below the prior's (an unexcited direction, the
        # gain on a straight, must not grow without bound)
        p = self.cov / c.forgetting if np.trace(self.cov) < prior else self.cov
        s = float(phi @ p @ phi) + c.yaw_rate_std_radps**2
        gain = p @ phi / s
        resid = yaw_rate_radps - float(phi @ self.theta)
        self.theta = self.theta + gain * resid
        self.cov = p - np.outer(gain, phi @ p)
        self.samples += 1
        return True

    def statistics(self) -> dict:
        g, b = self.active
        return {
            "mode": self.cfg.mode,
            "gain": g,
            "offset_deg": math.degrees(b),
            "samples": self.samples,
            "gain_std": float(math.sqrt(max(self.cov[0, 0], 0.0))),
            "offset_std_deg": float(math.degrees(math.sqrt(max(self.cov[1, 1], 0.0)))),
        }
