"""The simulated FEST18: a double-track vehicle richer than the controller's bicycle model.

What it adds to :mod:`festgp.physics.dynamic` (each switchable in :mod:`festgp.sim.config`):
four wheels at +-track/2 with left/right angles from the Ackermann table; per-wheel loads with
longitudinal and lateral load transfer (quasi-static, from the previous step's accelerations,
lateral split by roll stiffness) and aerodynamic downforce; per-wheel magic-formula tyres with
combined slip by the friction ellipse F_y = F_y0 sqrt(1 - (F_x / mu F_z)^2); drag; an ECU that
turns the acceleration command into a force with drag feed-forward, motor torque and 80 kW power
limits and a first-order lag; torque vectoring as an extra yaw moment growing with steering; a
steering actuator with dead time, first-order lag and rate limit acting on the rack; a steering
calibration error (real wheel angle = gain * table angle + offset); friction patches.

Command (held over a control period): ``(a_cmd m/s^2, delta_cmd rad)``, the commanded bicycle
angle, which the car's steering controller turns into a rack target through the nominal table.

The tyre laws, static/aero axle loads, the low-speed kinematic blend and the steering table are
the physics core's own functions: with every effect off the plant *is* the dynamic bicycle.
State per 1 ms step, integrated by RK4 (body, rack, drivetrain force) with the delay line and
load-transfer accelerations updated once per step; a whole control period is one jitted scan.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from festgp.physics.dynamic import floor_tyre_load, kinematic_velocity_derivatives
from festgp.physics.ops import JAX
from festgp.physics.params import Car, SteeringCalibration, load_car
from festgp.physics.tyre import scaled_friction
from festgp.sim.config import PlantConfig

# Body state indices (same order as the bicycle model's first six states).
IX, IY, IPSI, IVX, IVY, IR = range(6)


class PlantState(NamedTuple):
    """Plant state; a PyTree of arrays."""

    body: jax.Array  # (6,) X, Y, psi, v_x, v_y, r
    rack_m: jax.Array  # () actual rack travel
    force_n: jax.Array  # () drivetrain + brake force, after the lag
    delay: jax.Array  # (n_delay,) rack targets in flight (dead time), oldest first
    accel: jax.Array  # (2,) body a_x, a_y of the last step (for load transfer)
    time_s: jax.Array  # ()


class StepOutput(NamedTuple):
    """What one 1 ms step exposes to sensors and metrics (ground truth)."""

    time_s: jax.Array
    body: jax.Array  # (6,)
    accel: jax.Array  # (2,) a_x, a_y body frame
    delta_rad: jax.Array  # real bicycle steering angle (after calibration error)
    rack_m: jax.Array
    wheel_omega_radps: jax.Array  # (4,) FL FR RL RR
    slip_rad: jax.Array  # (4,)
    fz_n: jax.Array  # (4,)
    mu_scale: jax.Array  # (4,)


class Plant(Protocol):
    """What the closed-loop runner drives. Other vehicle models implement the same members.

    ``car`` gives the parameters and Ackermann table the sensors read through; ``config`` needs
    only its ``sensors`` section (:class:`festgp.sim.config.Sensors`); ``advance`` returns a
    :class:`StepOutput` with one row per internal step (any fixed ``dt_s``).
    """

    dt_s: float
    car: Car
    config: PlantConfig

    def rack_target(self, delta_cmd: float) -> float:
        """The rack travel (m) the car's steering controller aims at for a bicycle angle."""
        ...

    def reset(self, x_m: float, y_m: float, yaw_rad: float, speed_mps: float) -> None: ...

    def advance(self, a_cmd: float, delta_cmd: float, duration_s: float) -> StepOutput:
        """Hold the command for ``duration_s``; returns per-step ground truth (leading axis)."""
        ...


class PatchField(NamedTuple):
    """Friction patches as discs along the centre line: (P, 4) rows of x, y, radius, scale."""

    discs: jax.Array

    def scale_at(self, xy):
        """Friction scale at points (..., 2): the lowest patch covering each point, else 1."""
        if self.discs.shape[0] == 0:
            return jnp.ones(xy.shape[:-1])
        d = jnp.linalg.norm(xy[..., None, :] - self.discs[:, :2], axis=-1)
        inside = jax.nn.sigmoid((self.discs[:, 2] - d) / 0.25)  # 0.25 m soft edge
        return jnp.min(1.0 - (1.0 - self.discs[:, 3]) * inside, axis=-1)


def patches_from_track(track, patches) -> PatchField:
    """Discs every 1 m along the centre line over each patch's arc-length range."""
    rows = []
    for p in patches:
        for s in np.arange(p.s_start_m, p.s_end_m + 1e-9, 1.0):
            c = np.asarray(track.interpolate(s).xy)
            rows.append([c[0], c[1], p.half_width_m, p.mu_scale])
    return PatchField(jnp.asarray(np.array(rows, dtype=float).reshape(-1, 4)))


class DoubleTrackPlant:
    """The FEST18 plant (see the module docstring); implements :class:`Plant`."""

    def __init__(
        self, config: PlantConfig, car: Car | None = None, patches: PatchField | None = None
    ):
        self.config = config
        self.car = car or load_car(config.car_path())
        self.dt_s = config.dt_s
        self.patches = patches or PatchField(jnp.zeros((0, 4)))
        fx = config.effects
        act = fx.steering_actuator
        n = round(act.dead_time_s / self.dt_s) if act.enabled else 0
        self.n_delay = max(n, 1)  # a one-slot line with zero dead time is just a pass-through
        self._has_dead_time = n > 0
        p = self.car.params
        table = self.car.ackermann
        track, wb = p.chassis.track_width_m, p.chassis.wheelbase_m
        self._rack_from_delta = jax.jit(table.rack_from_bicycle(track, wb))
        # Wheel-angle rate limit (rad/s) -> rack travel rate (m/s) at the table's centre slope.
        slope = float(jax.grad(lambda r: table.bicycle_angle(r, track, wb))(0.0))
        self._rack_rate_max = act.rate_limit_radps / slope
        # Kinematic blend uses the physics core's derivatives with an identity calibration:
        # the plant applies its own (true) calibration error to the wheel angles.
        self._kin_params = dataclasses.replace(p, steering=SteeringCalibration())
        self._advance = jax.jit(self._advance_impl, static_argnums=(3,))
        self.state: PlantState | None = None

    # --- geometry -------------------------------------------------------------------------
    def _wheel_angles(self, rack):
        """Real (left, right) front wheel angles and the real bicycle angle (rad)."""
        p, fx = self.car.params, self.config.effects
        table = self.car.ackermann
        track, wb = p.chassis.track_width_m, p.chassis.wheelbase_m
        delta_bic = table.bicycle_angle(rack, track, wb)
        if fx.ackermann_geometry:
            left, right = table.wheel_angles(rack)
        else:
            left = right = delta_bic
        cal = fx.steering_calibration
        if cal.enabled:
            off = jnp.deg2rad(cal.offset_deg)
            left, right = cal.gain * left + off, cal.gain * right + off
            delta_bic = cal.gain * delta_bic + off
        return left, right, delta_bic

    def _wheel_positions(self):
        ch = self.car.params.chassis
        half = 0.5 * ch.track_width_m if self.config.effects.double_track else 0.0
        x = jnp.array([ch.lf_m, ch.lf_m, -ch.lr_m, -ch.lr_m])
        y = jnp.array([half, -half, half, -half])
        return x, y

    # --- forces ----------------------------------------------------------------------------
    def wheel_loads(self, vx, accel):
        """Per-wheel vertical loads (N), FL FR RL RR."""
        p, fx = self.car.params, self.config.effects
        ch, ae = p.chassis, p.aero
        g = p.settings.gravity_mps2
        wb = ch.wheelbase_m
        front = ch.mass_kg * g * ch.lr_m / wb
        rear = ch.mass_kg * g * ch.lf_m / wb
        if fx.aero:
            down = ae.downforce_area_m2 * ae.dynamic_pressure(vx)
            front = front + down * ae.cop_front_fraction
            rear = rear + down * (1.0 - ae.cop_front_fraction)
        if fx.longitudinal_load_transfer:
            dz = ch.mass_kg * accel[0] * ch.cog_height_m / wb
            front, rear = front - dz, rear + dz
        fz = jnp.stack([front, front, rear, rear]) * 0.5
        if fx.lateral_load_transfer:
            dz = ch.mass_kg * accel[1] * ch.cog_height_m / ch.track_width_m
            kf = fx.roll_stiffness_front_fraction
            # a_y > 0 (left turn): load moves to the right (outer) wheels.
            fz = fz + jnp.stack([-kf, kf, -(1 - kf), 1 - kf]) * dz
        return fz

    def _force_request(self, a_cmd, vx):
        """ECU: m a (+ drag feed-forward), limited by motor torque, power and brakes (N)."""
        p, fx = self.car.params, self.config.effects
        ch, li = p.chassis, p.limits
        force = ch.mass_kg * a_cmd
        if fx.aero:
            force = force + p.aero.drag_area_m2 * p.aero.dynamic_pressure(vx)
        dt = fx.drivetrain
        if dt.enabled:
            torque_limit = li.motor_count * li.motor_torque_nm * li.gear_ratio / ch.wheel_radius_m
            power_limit = li.max_power_w / jnp.maximum(vx, 1.0)
            drive_max = jnp.minimum(torque_limit, power_limit)
            force = jnp.clip(force, -ch.mass_kg * dt.max_brake_decel_mps2, drive_max)
        return force

    def _derivatives(self, body, rack, force, rack_target, a_cmd, accel):
        p, fx = self.car.params, self.config.effects
        ch, st = p.chassis, p.settings
        vx, vy, r = body[IVX], body[IVY], body[IR]
        # Steering actuator: first-order lag with a rate limit on the rack.
        act = fx.steering_actuator
        if act.enabled and act.time_constant_s > 0:
            rack_dot = jnp.clip(
                (rack_target - rack) / act.time_constant_s,
                -self._rack_rate_max,
                self._rack_rate_max,
            )
        else:
            rack_dot = jnp.zeros(())
        # Drivetrain lag.
        request = self._force_request(a_cmd, vx)
        tau = fx.drivetrain.time_constant_s if fx.drivetrain.enabled else 0.0
        force_dot = (request - force) / tau if tau > 0 else jnp.zeros(())
        applied = force if tau > 0 else request
        if fx.drivetrain.enabled:  # the inverters hold the power limit at every instant
            applied = jnp.minimum(applied, p.limits.max_power_w / jnp.maximum(vx, 1.0))

        (left, right, delta), (dleft, dright, ddelta) = jax.jvp(
            self._wheel_angles, (rack,), (rack_dot,)
        )
        del dleft, dright
        steer = jnp.stack([left, right, 0.0, 0.0])
        wx, wy = self._wheel_positions()
        fz = floor_tyre_load(self.wheel_loads(vx, accel), JAX)
        # Per-wheel velocity in the body frame, then slip angle (smooth v_x floor as the model).
        vxw = JAX.softplus_max(vx - r * wy, st.min_speed_mps, 10.0)
        vyw = vy + r * wx
        alpha = steer - jnp.arctan2(vyw, vxw)
        # Longitudinal force per wheel: 4WD drive split equally, braking by the brake balance.
        bf = fx.drivetrain.brake_front_fraction
        brake_split = jnp.array([bf, bf, 1 - bf, 1 - bf]) * 0.5
        fxw = jnp.where(applied >= 0.0, 0.25 * applied, applied * brake_split)
        # Friction: patches under each wheel.
        psi = body[IPSI]
        c, s = jnp.cos(psi), jnp.sin(psi)
        world = body[None, :2] + jnp.stack([c * wx - s * wy, s * wx + c * wy], axis=1)
        mu = self.patches.scale_at(world)
        tyres = (p.tyre_front, p.tyre_front, p.tyre_rear, p.tyre_rear)
        cs, sn = jnp.cos(steer), jnp.sin(steer)
        fy0 = jnp.stack(
            [scaled_friction(t, mu[i]).lateral_force(alpha[i], fz[i]) for i, t in enumerate(tyres)]
        )
        if fx.combined_slip:
            peak = jnp.stack(
                [scaled_friction(t, mu[i]).peak_factor(fz[i]) for i, t in enumerate(tyres)]
            )
            fxw = jnp.clip(fxw, -0.98 * peak, 0.98 * peak)
            fyw = fy0 * jnp.sqrt(jnp.maximum(1.0 - (fxw / peak) ** 2, 1e-6))
        else:
            fyw = fy0
        fxb = fxw * cs - fyw * sn
        fyb = fxw * sn + fyw * cs
        drag = p.aero.drag_area_m2 * p.aero.dynamic_pressure(vx) if fx.aero else 0.0
        fx_total = jnp.sum(fxb) - drag
        # Net drive/brake acceleration along the body (no tyre side forces): the kinematic 'a'.
        a_drive = (jnp.sum(fxw * cs) - drag) / ch.mass_kg
        moment = jnp.sum(wx * fyb - wy * fxb)
        tv = fx.torque_vectoring
        if tv.enabled:
            moment = moment + tv.gain_nm_per_rad * delta * jnp.clip(vx / tv.speed_full_mps, 0, 1)
        dvx = fx_total / ch.mass_kg + vy * r
        dvy = jnp.sum(fyb) / ch.mass_kg - vx * r
        dr = moment / ch.yaw_inertia_kgm2
        # Low-speed blend with the physics core's kinematic derivatives (same switch-over).
        x7 = jnp.concatenate([body, delta[None]])
        u2 = jnp.stack([a_drive, ddelta])
        kin = kinematic_velocity_derivatives(x7, u2, self._kin_params)
        w = JAX.smoothstep(vx, st.blend_speed_low_mps, st.blend_speed_high_mps)
        dvx, dvy, dr = (w * d + (1 - w) * k for d, k in zip((dvx, dvy, dr), kin, strict=True))
        body_dot = jnp.stack([vx * c - vy * s, vx * s + vy * c, r, dvx, dvy, dr])
        omega = (vxw * jnp.cos(steer) + vyw * jnp.sin(steer)) / ch.wheel_radius_m
        aux = (delta, omega, alpha, fz, mu, jnp.stack([dvx - vy * r, dvy + vx * r]))
        return body_dot, rack_dot, force_dot, aux

    def steady_derivatives(self, v_x, v_y, r, rack_m, force_n):
        """(dv_x, dv_y, dr) of the car held at (v_x m/s, v_y m/s, r rad/s) with a fixed rack
        (m) and drivetrain force (N), its loads those of the steady accelerations
        a_x = -v_y r, a_y = v_x r (body frame, m/s^2); zero at a steady-state cornering point
        (:mod:`festgp.sim.limits`). Pure JAX, differentiable; no friction patches."""
        body = jnp.stack([0.0, 0.0, 0.0, v_x, v_y, r])
        accel = jnp.stack([-v_y * r, v_x * r])
        p = self.car.params
        drag = (
            p.aero.drag_area_m2 * p.aero.dynamic_pressure(v_x) if self.config.effects.aero else 0.0
        )
        a_cmd = (force_n - drag) / p.chassis.mass_kg  # the command whose request is force_n
        saved, self.patches = self.patches, PatchField(jnp.zeros((0, 4)))
        try:
            body_dot, _, _, _ = self._derivatives(body, rack_m, force_n, rack_m, a_cmd, accel)
        finally:
            self.patches = saved
        return body_dot[IVX:]

    def _step(self, state: PlantState, command):
        a_cmd, rack_cmd = command
        h = self.dt_s
        act = self.config.effects.steering_actuator
        if self._has_dead_time:
            target = state.delay[0]
            delay = jnp.concatenate([state.delay[1:], rack_cmd[None]])
        else:
            target, delay = rack_cmd, state.delay
        if not (act.enabled and act.time_constant_s > 0):
            rack0 = target  # ideal actuator: the rack follows its target at once
        else:
            rack0 = state.rack_m
        drive_lag = self.config.effects.drivetrain.enabled and (
            self.config.effects.drivetrain.time_constant_s > 0
        )

        def f(z):
            b, rk, fo = z[:6], z[6], z[7]
            bd, rd, fd, _ = self._derivatives(b, rk, fo, target, a_cmd, state.accel)
            return jnp.concatenate([bd, rd[None], jnp.atleast_1d(fd)])

        z = jnp.concatenate([state.body, rack0[None], state.force_n[None]])
        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        force = z[7] if drive_lag else self._force_request(a_cmd, z[IVX])
        _, _, _, aux = self._derivatives(z[:6], z[6], force, target, a_cmd, state.accel)
        delta, omega, alpha, fz, mu, accel = aux
        new = PlantState(z[:6], z[6], force, delay, accel, state.time_s + h)
        out = StepOutput(new.time_s, new.body, accel, delta, new.rack_m, omega, alpha, fz, mu)
        return new, out

    def _advance_impl(self, state, a_cmd, rack_cmd, n_steps: int):
        cmd = (jnp.asarray(a_cmd, float), jnp.asarray(rack_cmd, float))
        return jax.lax.scan(lambda s, _: self._step(s, cmd), state, None, length=n_steps)

    # --- public API ---------------------------------------------------------------------------
    def reset(self, x_m=0.0, y_m=0.0, yaw_rad=0.0, speed_mps=0.0, time_s=0.0) -> None:
        body = jnp.array([x_m, y_m, yaw_rad, speed_mps, 0.0, 0.0], dtype=float)
        self.state = PlantState(
            body=body,
            rack_m=jnp.zeros(()),
            force_n=jnp.zeros(()),
            delay=jnp.zeros(self.n_delay),
            accel=jnp.zeros(2),
            time_s=jnp.asarray(float(time_s)),
        )

    def rack_target(self, delta_cmd):
        """Nominal steering map: commanded bicycle angle -> rack target (what the car does)."""
        return float(self._rack_from_delta(delta_cmd))

    def advance(self, a_cmd: float, delta_cmd: float, duration_s: float) -> StepOutput:
        if self.state is None:
            raise RuntimeError("call reset() before advance()")
        n = round(duration_s / self.dt_s)
        if n < 1 or not np.isfinite(a_cmd) or not np.isfinite(delta_cmd):
            raise ValueError(
                f"bad command or duration: a={a_cmd}, delta={delta_cmd}, {duration_s}s"
            )
        self.state, out = self._advance(self.state, a_cmd, self._rack_from_delta(delta_cmd), n)
        return out
