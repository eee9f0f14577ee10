"""Sensor models and the state estimate the controllers see.

From the plant's ground truth (1 ms steps) the :class:`SensorSuite` samples, at each sensor's
rate, with noise, bias and latency set in :class:`festgp.sim.config.Sensors`:

- SLAM pose + body velocity (10 Hz, valid at the sample time, delivered ``latency_s`` later;
  thesis 2.2 / 5.2.9: about 100 ms);
- IMU yaw rate and body accelerations (100 Hz, constant bias + white noise);
- wheel speeds (rad/s) of the four wheels;
- the rack potentiometer, read through the *nominal* Ackermann table (thesis 4.1): the controller
  sees the angle the table claims, not the real one when the calibration is off.

Every measurement is a :class:`Measurement` with its stamp (time of validity) and arrival time.
:class:`Estimator` keeps the latest of each and forms the :class:`StateEstimate` (no prediction:
the controller sees the late pose as it is; compensating the delay is the controller's job).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from festgp.control.base import StateEstimate
from festgp.physics.params import Car
from festgp.sim.config import Sensors
from festgp.sim.plant import StepOutput


@dataclass(frozen=True)
class Measurement:
    """One sensor sample: ``kind`` in {slam, imu, wheels, rack}; values in SI units."""

    kind: str
    stamp_s: float
    arrival_s: float
    values: tuple[float, ...]


class SensorSuite:
    """Samples the ground truth at the sensors' rates; deterministic for a given seed."""

    def __init__(self, config: Sensors, car: Car, seed: int = 0):
        self.config = config
        self.car = car
        self.rng = np.random.default_rng(seed)
        c = config
        self.imu_bias = np.array(
            [c.imu.yaw_rate_bias_radps, c.imu.accel_bias_mps2, -c.imu.accel_bias_mps2]
        )
        self._next = {k: 0.0 for k in ("slam", "imu", "wheels", "rack")}
        ch = car.params.chassis
        # The nominal rack -> bicycle-angle map, tabulated once (plain numpy in the loop).
        rack = np.linspace(-car.ackermann.max_rack_m, car.ackermann.max_rack_m, 2401)
        delta = np.asarray(car.ackermann.bicycle_angle(rack, ch.track_width_m, ch.wheelbase_m))
        self._bicycle = lambda r: float(np.interp(r, rack, delta))

    def _rates(self):
        c = self.config
        return {
            "slam": (c.slam.enabled, c.slam.rate_hz),
            "imu": (c.imu.enabled, c.imu.rate_hz),
            "wheels": (c.wheel_speeds.enabled, c.wheel_speeds.rate_hz),
            "rack": (c.rack.enabled, c.rack.rate_hz),
        }

    def sample(self, out: StepOutput) -> list[Measurement]:
        """All measurements due within the period covered by ``out`` (leading axis = steps)."""
        out = StepOutput(*(np.asarray(a) for a in out))
        t, body = out.time_s, out.body
        result: list[Measurement] = []
        for kind, (enabled, rate) in self._rates().items():
            if not enabled:
                continue
            period = 1.0 / rate
            while self._next[kind] <= t[-1] + 1e-9:
                ts = self._next[kind]
                i = int(np.clip(np.searchsorted(t, ts - 1e-9), 0, len(t) - 1))
                result.append(self._measure(kind, float(t[i]), i, body, out))
                self._next[kind] = ts + period
        result.sort(key=lambda m: m.arrival_s)
        return result

    def _measure(self, kind: str, ts: float, i: int, body, out: StepOutput) -> Measurement:
        c, rng = self.config, self.rng
        if kind == "slam":
            s = c.slam
            x, y, psi, vx, vy, r = body[i]
            pos = np.array([x, y]) + rng.normal(0.0, s.position_noise_m, 2)
            yaw = psi + rng.normal(0.0, math.radians(s.yaw_noise_deg))
            vel = np.array([vx, vy, r]) + rng.normal(0.0, s.velocity_noise_mps, 3) * [1, 1, 0.1]
            return Measurement("slam", ts, ts + s.latency_s, (*pos, yaw, *vel))
        if kind == "imu":
            s = c.imu
            r = body[i, 5]
            ax, ay = out.accel[i]
            noise = rng.normal(0.0, 1.0, 3) * [
                s.yaw_rate_noise_radps,
                s.accel_noise_mps2,
                s.accel_noise_mps2,
            ]
            vals = np.array([r, ax, ay]) + self.imu_bias + noise
            return Measurement("imu", ts, ts, tuple(vals))
        if kind == "wheels":
            omega = out.wheel_omega_radps[i] + rng.normal(0.0, c.wheel_speeds.noise_radps, 4)
            return Measurement("wheels", ts, ts, tuple(omega))
        rack = float(out.rack_m[i]) + rng.normal(0.0, c.rack.noise_m)
        return Measurement("rack", ts, ts, (rack, self._bicycle(rack)))


class Estimator:
    """Latest-sample state estimate from the measurements delivered so far."""

    def __init__(self, car: Car):
        self.car = car
        self.latest: dict[str, Measurement] = {}

    def update(self, m: Measurement) -> None:
        self.latest[m.kind] = m

    def estimate(self, time_s: float, delta_cmd_rad: float) -> StateEstimate | None:
        """None until a pose has arrived."""
        slam = self.latest.get("slam")
        if slam is None:
            return None
        x, y, yaw, vx, vy, r = slam.values
        imu = self.latest.get("imu")
        ax = ay = 0.0
        if imu is not None:
            r, ax, ay = imu.values
        wheels = self.latest.get("wheels")
        if wheels is not None:  # wheel odometry: mean of the rear wheels (no steer angle)
            vx = (
                0.5 * (wheels.values[2] + wheels.values[3]) * self.car.params.chassis.wheel_radius_m
            )
        rack = self.latest.get("rack")
        delta_meas = rack.values[1] if rack is not None else delta_cmd_rad
        return StateEstimate(
            time_s=time_s,
            pose_time_s=slam.stamp_s,
            x_m=x,
            y_m=y,
            yaw_rad=yaw,
            vx_mps=vx,
            vy_mps=vy,
            yaw_rate_radps=r,
            delta_meas_rad=delta_meas,
            delta_cmd_rad=delta_cmd_rad,
            ax_mps2=ax,
            ay_mps2=ay,
            vx_fresh=wheels is not None,
            yaw_rate_fresh=imu is not None,
        )
