"""A vehicle model from outside festgp, in plain numpy: the example plant of ``docs/plants.md``.

A dynamic single-track (bicycle) model (Rajamani, *Vehicle Dynamics and Control*, 2nd ed., 2012,
sec. 2.3), FS-like mass, lengths and inertia of its own, with

* one magic formula per axle, F_y = D F_z sin(C atan(B a - E (B a - atan(B a)))) (Pacejka, *Tyre
  and Vehicle Dynamics*, 3rd ed., 2012, eq. 4.49), its own B/C/D/E, on static axle loads (no
  load transfer, no aero);
* a friction ellipse per axle: the lateral peak is sqrt((D F_z)^2 - F_x^2);
* a drive/brake force that follows m a_cmd by a first-order lag, split front/rear by the static
  loads, limited by the motor power and the axles' grip;
* a first-order steering lag on the bicycle angle, clipped to ``max_steer_rad``;
* below ``blend_low_mps`` .. ``blend_high_mps`` a smooth change to kinematic steering (v_y, r
  relax to the kinematic values), as slip angles are singular at standstill.

RK4 at ``dt_s``. It implements :class:`festgp.sim.plant.Plant`: ``car`` is the festgp car the
sensors read through (its Ackermann table maps the bicycle angle to the rack and back, its
wheel radius turns speeds into wheel speeds); the dynamics use only :class:`SingleTrackParams`.
``qss_params`` states the plant's grip for the QSS lap, ``max_steer_rad`` its steering range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from festgp.physics.params import Car, VehicleParams
from festgp.physics.tyre import SimplePacejka
from festgp.sim.config import PlantConfig, Sensors
from festgp.sim.plant import StepOutput

G = 9.81


@dataclass(frozen=True)
class AxleTyre:
    """Magic-formula coefficients of one axle: B (1/rad), C, D (peak friction), E."""

    b: float
    c: float
    d: float
    e: float

    def lateral_force(self, alpha: float, fz: float, peak: float) -> float:
        """F_y (N) at slip angle ``alpha`` (rad) with the peak force ``peak`` (N, <= D F_z)."""
        ba = self.b * alpha
        return peak * math.sin(self.c * math.atan(ba - self.e * (ba - math.atan(ba))))


@dataclass(frozen=True)
class SingleTrackParams:
    """The plant's own numbers (SI units); FS-like, deliberately not the FEST18 file's."""

    mass_kg: float = 240.0
    yaw_inertia_kgm2: float = 95.0
    lf_m: float = 0.80
    lr_m: float = 0.75
    front: AxleTyre = AxleTyre(b=12.0, c=1.5, d=1.1, e=0.3)
    rear: AxleTyre = AxleTyre(b=13.0, c=1.5, d=1.1, e=0.3)
    max_power_w: float = 80e3
    max_drive_force_n: float = 4000.0
    drive_time_constant_s: float = 0.05
    steer_time_constant_s: float = 0.08
    max_steer_rad: float = 0.45
    blend_low_mps: float = 2.0
    blend_high_mps: float = 4.0
    kinematic_time_constant_s: float = 0.05
    min_slip_speed_mps: float = 1.0

    @property
    def wheelbase_m(self) -> float:
        return self.lf_m + self.lr_m

    def axle_loads(self) -> tuple[float, float]:
        """Static front and rear axle loads (N)."""
        w = self.mass_kg * G / self.wheelbase_m
        return w * self.lr_m, w * self.lf_m


# state layout: X, Y, psi, v_x, v_y, r, delta (real bicycle angle), F_x (drive/brake force)
NX = 8


class SingleTrackPlant:
    """The stateful plant the festgp runner drives (module docstring)."""

    def __init__(
        self,
        car: Car,
        sensors: Sensors | None = None,
        params: SingleTrackParams | None = None,
        dt_s: float = 0.001,
    ):
        self.car = car
        self.config = PlantConfig(sensors=sensors or Sensors())
        self.params = params or SingleTrackParams()
        self.dt_s = float(dt_s)
        self.max_steer_rad = self.params.max_steer_rad
        ch = car.params.chassis
        self._delta_nodes, self._rack_nodes = car.ackermann.inverse_nodes(
            float(ch.track_width_m), float(ch.wheelbase_m)
        )
        self._wheel_radius = float(ch.wheel_radius_m)
        self._half_track = 0.5 * float(ch.track_width_m)
        self._fz = self.params.axle_loads()
        self.state: list[float] | None = None
        self.time_s = 0.0

    @property
    def qss_params(self) -> VehicleParams:
        """This plant's grip as festgp vehicle parameters: its mass and geometry, its tyres as
        :class:`SimplePacejka` (mu = D), no aero, its power and drive-force limits."""
        p, base = self.params, self.car.params
        limits = base.limits
        gear_ratio = p.max_drive_force_n * float(base.chassis.wheel_radius_m)
        gear_ratio /= limits.motor_count * limits.motor_torque_nm
        return dataclasses.replace(
            base,
            chassis=dataclasses.replace(
                base.chassis,
                mass_kg=p.mass_kg,
                yaw_inertia_kgm2=p.yaw_inertia_kgm2,
                lf_m=p.lf_m,
                lr_m=p.lr_m,
            ),
            aero=dataclasses.replace(base.aero, downforce_area_m2=0.0, drag_area_m2=0.0),
            tyre_front=SimplePacejka(b=p.front.b, c=p.front.c, mu=p.front.d, e=p.front.e),
            tyre_rear=SimplePacejka(b=p.rear.b, c=p.rear.c, mu=p.rear.d, e=p.rear.e),
            limits=dataclasses.replace(
                limits,
                max_steer_rad=p.max_steer_rad,
                max_power_w=p.max_power_w,
                gear_ratio=gear_ratio,
            ),
            name="single-track example",
        )

    def rack_target(self, delta_cmd: float) -> float:
        """The rack travel (m) of a bicycle angle through the car's nominal Ackermann table."""
        return float(np.interp(delta_cmd, self._delta_nodes, self._rack_nodes))

    def reset(self, x_m=0.0, y_m=0.0, yaw_rad=0.0, speed_mps=0.0, time_s=0.0) -> None:
        self.state = [x_m, y_m, yaw_rad, speed_mps, 0.0, 0.0, 0.0, 0.0]
        self.time_s = float(time_s)

    def _derivatives(self, x, a_cmd: float, delta_cmd: float):
        """(dx/dt, (a_x, a_y, alpha_f, alpha_r)) at state ``x`` under the held command."""
        p = self.params
        _, _, psi, vx, vy, r, delta, fx = x
        fz_f, fz_r = self._fz
        v = max(vx, p.min_slip_speed_mps)
        # drive/brake force: first-order lag towards m a_cmd within the power and grip limits
        grip = p.front.d * fz_f + p.rear.d * fz_r
        f_target = min(p.mass_kg * a_cmd, p.max_drive_force_n, p.max_power_w / v, grip)
        f_target = max(f_target, -grip)
        dfx = (f_target - fx) / p.drive_time_constant_s
        fxf, fxr = fx * fz_f / (fz_f + fz_r), fx * fz_r / (fz_f + fz_r)
        # lateral forces on the friction ellipse of each axle
        alpha_f = delta - math.atan2(vy + p.lf_m * r, v)
        alpha_r = -math.atan2(vy - p.lr_m * r, v)
        peak_f = math.sqrt(max((p.front.d * fz_f) ** 2 - fxf**2, (0.05 * p.front.d * fz_f) ** 2))
        peak_r = math.sqrt(max((p.rear.d * fz_r) ** 2 - fxr**2, (0.05 * p.rear.d * fz_r) ** 2))
        fyf = p.front.lateral_force(alpha_f, fz_f, peak_f)
        fyr = p.rear.lateral_force(alpha_r, fz_r, peak_r)
        cos_d, sin_d = math.cos(delta), math.sin(delta)
        lat_f = fxf * sin_d + fyf * cos_d
        dvx = (fxf * cos_d - fyf * sin_d + fxr) / p.mass_kg + vy * r
        dvy = (lat_f + fyr) / p.mass_kg - vx * r
        dr = (p.lf_m * lat_f - p.lr_m * fyr) / p.yaw_inertia_kgm2
        # kinematic steering at low speed: v_y and r relax to the kinematic values
        w = min(max((vx - p.blend_low_mps) / (p.blend_high_mps - p.blend_low_mps), 0.0), 1.0)
        w = w * w * (3.0 - 2.0 * w)
        if w < 1.0:
            r_kin = vx * math.tan(delta) / p.wheelbase_m
            tau = p.kinematic_time_constant_s
            dvx = w * dvx + (1.0 - w) * fx / p.mass_kg
            dvy = w * dvy + (1.0 - w) * (p.lr_m * r_kin - vy) / tau
            dr = w * dr + (1.0 - w) * (r_kin - r) / tau
        ddelta = (delta_cmd - delta) / p.steer_time_constant_s
        cos_p, sin_p = math.cos(psi), math.sin(psi)
        dx = (vx * cos_p - vy * sin_p, vx * sin_p + vy * cos_p, r, dvx, dvy, dr, ddelta, dfx)
        return dx, (dvx - vy * r, dvy + vx * r, alpha_f, alpha_r)

    def advance(self, a_cmd: float, delta_cmd: float, duration_s: float) -> StepOutput:
        """Hold ``(a_cmd m/s^2, delta_cmd rad)`` for ``duration_s``; per-step ground truth."""
        if self.state is None:
            raise RuntimeError("call reset() before advance()")
        n = round(duration_s / self.dt_s)
        if n < 1 or not (math.isfinite(a_cmd) and math.isfinite(delta_cmd)):
            raise ValueError(f"bad command {a_cmd!r}, {delta_cmd!r} for {duration_s!r} s")
        u = (float(a_cmd), float(np.clip(delta_cmd, -self.max_steer_rad, self.max_steer_rad)))
        h = self.dt_s
        t, body = np.empty(n), np.empty((n, 6))
        accel, slip = np.empty((n, 2)), np.empty((n, 4))
        delta, rack = np.empty(n), np.empty(n)
        x = self.state
        k1, _ = self._derivatives(x, *u)
        for i in range(n):
            k2, _ = self._derivatives(_ahead(x, k1, 0.5 * h), *u)
            k3, _ = self._derivatives(_ahead(x, k2, 0.5 * h), *u)
            k4, _ = self._derivatives(_ahead(x, k3, h), *u)
            x = [
                a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
            ]
            x[3] = max(x[3], 0.0)  # no reversing: braking ends at standstill
            k1, (ax, ay, alpha_f, alpha_r) = self._derivatives(x, *u)  # also the next k1
            self.time_s += h
            t[i] = self.time_s
            body[i] = x[:6]
            accel[i] = ax, ay
            slip[i] = alpha_f, alpha_f, alpha_r, alpha_r
            delta[i] = x[6]
        self.state = x
        rack[:] = np.interp(delta, self._delta_nodes, self._rack_nodes)
        return StepOutput(
            time_s=t,
            body=body,
            accel=accel,
            delta_rad=delta,
            rack_m=rack,
            wheel_omega_radps=self._wheel_speeds(body, delta),
            slip_rad=slip,
            fz_n=np.tile(np.repeat(np.asarray(self._fz) / 2.0, 2), (n, 1)),
            mu_scale=np.ones((n, 4)),
        )

    def _wheel_speeds(self, body, delta):
        """FL FR RL RR wheel speeds (rad/s), rolling without slip along each wheel."""
        vx, vy, r = body[:, 3], body[:, 4], body[:, 5]
        side = self._half_track * r  # the wheels' offset from the centre line
        front = vx * np.cos(delta) + (vy + self.params.lf_m * r) * np.sin(delta)
        omega = np.stack([front - side, front + side, vx - side, vx + side], axis=1)
        return omega / self._wheel_radius


def _ahead(x, dx, h: float) -> list[float]:
    """x + h dx, element by element (plain floats: faster than numpy at this size)."""
    return [a + h * b for a, b in zip(x, dx, strict=True)]


def make(config: PlantConfig, car: Car) -> SingleTrackPlant:
    """The festgp plant factory: ``festgp sim --plant tests.plants.single_track:make``.

    Takes the sensors and the step from ``config`` and the car the sensors read through."""
    return SingleTrackPlant(car, sensors=config.sensors, dt_s=config.dt_s)
