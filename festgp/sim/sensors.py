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


_SLAM_VELOCITY_NOISE = np.array([1.0, 1.0, 0.1])
"""SLAM velocity noise per component, in units of ``velocity_noise_mps`` (v_x, v_y, r)."""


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
        self._rack_table, self._delta_table = rack, delta

    def _rates(self):
        c = self.config
        return {
            "slam": (c.slam.enabled, c.slam.rate_hz),
            "imu": (c.imu.enabled, c.imu.rate_hz),
            "wheels": (c.wheel_speeds.enabled, c.wheel_speeds.rate_hz),
            "rack": (c.rack.enabled, c.rack.rate_hz),
        }

    def sample(self, out: StepOutput) -> list[Measurement]:
        """All measurements due within the period covered by ``out`` (leading axis = steps).

        Each sensor's samples of the period are drawn in one batch; the noise comes from the
        one generator in the order sensor by sensor, sample by sample (as drawn one at a time).
        """
        out = StepOutput(*(np.asarray(a) for a in out))
        t = out.time_s
        due = t[-1] + 1e-9
        result: list[Measurement] = []
        for kind, (enabled, rate) in self._rates().items():
            if not enabled:
                continue
            period = 1.0 / rate
            times = []
            ts = self._next[kind]
            while ts <= due:
                times.append(ts)
                ts = ts + period
            self._next[kind] = ts
            if times:
                i = np.minimum(np.searchsorted(t, np.asarray(times) - 1e-9), len(t) - 1)
                result.extend(self._measure(kind, t[i].tolist(), i, out))
        result.sort(key=lambda m: m.arrival_s)
        return result

    def _measure(self, kind: str, stamps: list, i: np.ndarray, out: StepOutput):
        """The measurements of ``kind`` at steps ``i`` (stamps ``stamps``), noise drawn in one
        call per sensor."""
        c, rng, k = self.config, self.rng, len(stamps)
        if kind == "slam":
            s = c.slam
            z = rng.standard_normal((k, 6))  # per sample: position (2), yaw, velocity (3)
            body = out.body[i]
            pos = body[:, 0:2] + s.position_noise_m * z[:, 0:2]
            yaw = body[:, 2] + math.radians(s.yaw_noise_deg) * z[:, 2]
            vel = body[:, 3:6] + (s.velocity_noise_mps * z[:, 3:6]) * _SLAM_VELOCITY_NOISE
            vals = np.column_stack([pos, yaw, vel])
            return [
                Measurement("slam", ts, ts + s.latency_s, tuple(v))
                for ts, v in zip(stamps, vals, strict=True)
            ]
        if kind == "imu":
            s = c.imu
            noise = rng.standard_normal((k, 3)) * [
                s.yaw_rate_noise_radps,
                s.accel_noise_mps2,
                s.accel_noise_mps2,
            ]
            vals = np.column_stack([out.body[i, 5], out.accel[i]]) + self.imu_bias + noise
            return [
                Measurement("imu", ts, ts, tuple(v)) for ts, v in zip(stamps, vals, strict=True)
            ]
        if kind == "wheels":
            omega = out.wheel_omega_radps[i] + c.wheel_speeds.noise_radps * rng.standard_normal(
                (k, 4)
            )
            return [
                Measurement("wheels", ts, ts, tuple(v)) for ts, v in zip(stamps, omega, strict=True)
            ]
        rack = out.rack_m[i] + c.rack.noise_m * rng.standard_normal(k)
        delta = np.interp(rack, self._rack_table, self._delta_table)
        return [
            Measurement("rack", ts, ts, (r, d))
            for ts, r, d in zip(stamps, rack.tolist(), delta.tolist(), strict=True)
        ]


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
