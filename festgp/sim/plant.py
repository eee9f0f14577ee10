"""The simulated FEST18: a double-track vehicle richer than the controller's bicycle model.

What it adds to :mod:`festgp.physics.dynamic` (each switchable in :mod:`festgp.sim.config`):
four wheels at +-track/2 with left/right angles from the Ackermann table; per-wheel loads with
longitudinal and lateral load transfer (quasi-static, from the previous step's accelerations,
lateral split by roll stiffness) and aerodynamic downforce; per-wheel magic-formula tyres with
combined slip by the friction ellipse F_y = F_y0 sqrt(1 - (F_x / mu F_z)^2); drag; an ECU that
turns the acceleration command into a force with drag feed-forward, motor torque and power
limits and a first-order lag; torque vectoring as an extra yaw moment growing with steering; a
steering actuator with dead time, first-order lag and rate limit acting on the rack; a steering
calibration error (real wheel angle = gain * table angle + offset); friction patches.

Command (held over a control period): ``(a_cmd m/s^2, delta_cmd rad)``, the commanded bicycle
angle, which the car's steering controller turns into a rack target through the nominal table.

The tyre laws, the static/aero/longitudinal axle loads, the drag, the low-speed kinematic blend,
the steering table and the RK4 step are the physics core's own functions: with every effect off
the plant *is* the dynamic bicycle. State per step (``dt_s``), integrated by RK4 (body, rack,
drivetrain force) with the delay line and load-transfer accelerations updated once per step.

Plant protocol
--------------
In the shape of brax (Freeman et al., "Brax - a differentiable physics engine for large scale
rigid body simulation", NeurIPS 2021): the model is a frozen PyTree :class:`PlantSystem` and pure
functions of it,

* ``init(system, pose, speed_mps) -> PlantState``
* ``step(system, state, command) -> (PlantState, StepOutput)``, ``command = (a_cmd, delta_cmd)``
* ``advance(system, state, command, n_steps) -> (PlantState, StepOutput)``: the ``lax.scan`` of
  ``n_steps`` steps, each :class:`StepOutput` field with a leading axis of ``n_steps``.

The system's numbers (car parameters, effect magnitudes, friction patches, ``dt_s``) are traced
leaves; its :class:`PlantFlags` (which effects are on, the delay-line length) and its array
shapes are static. ``step`` and ``advance`` are jitted once per static configuration, so a second
plant with other numbers reuses the compiled code.

The closed-loop runner drives the stateful :class:`Plant` view of it (``dt_s``, ``car``,
``config`` with its ``sensors`` section, ``rack_target``, ``reset``, ``advance``), which
:class:`DoubleTrackPlant` gives over the pure functions; another vehicle model implements the
same members.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from festgp.physics.dynamic import axle_loads, floor_tyre_load, kinematic_velocity_derivatives
from festgp.physics.integrators import rk4_step
from festgp.physics.ops import JAX
from festgp.physics.params import Car, SteeringCalibration, VehicleParams, load_car
from festgp.physics.state import IPSI, IR, IVX, IVY, NBODY
from festgp.physics.steering import bicycle_angle
from festgp.physics.tyre import scaled_friction
from festgp.pytree import pytree_dataclass, static
from festgp.sim.config import PlantConfig


class PlantState(NamedTuple):
    """Plant state; a PyTree of arrays."""

    body: jax.Array  # (6,) X, Y, psi, v_x, v_y, r
    rack_m: jax.Array  # () actual rack travel
    force_n: jax.Array  # () drivetrain + brake force, after the lag
    delay: jax.Array  # (n_delay,) rack targets in flight (dead time), oldest first
    accel: jax.Array  # (2,) body a_x, a_y of the last step (for load transfer)
    time_s: jax.Array  # ()


class StepOutput(NamedTuple):
    """What one step exposes to sensors and metrics (ground truth)."""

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


NO_PATCHES = PatchField(np.zeros((0, 4)))


def patches_from_track(track, patches) -> PatchField:
    """Discs every 1 m along the centre line over each patch's arc-length range."""
    rows = []
    for p in patches:
        for s in np.arange(p.s_start_m, p.s_end_m + 1e-9, 1.0):
            c = np.asarray(track.interpolate(s).xy)
            rows.append([c[0], c[1], p.half_width_m, p.mu_scale])
    return PatchField(jnp.asarray(np.array(rows, dtype=float).reshape(-1, 4)))


# --- the system -------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlantFlags:
    """The static part of a plant: which effects are on and the delay-line length."""

    double_track: bool
    ackermann_geometry: bool
    lateral_load_transfer: bool
    longitudinal_load_transfer: bool
    combined_slip: bool
    aero: bool
    drivetrain: bool
    drive_lag: bool  # drivetrain on with a time constant > 0
    torque_vectoring: bool
    actuator_lag: bool  # steering actuator on with a time constant > 0
    dead_time: bool  # steering actuator on with a dead time of at least one step
    steering_calibration: bool
    n_delay: int  # slots of the dead-time line (one when there is none: a pass-through)


@pytree_dataclass
class PlantSystem:
    """Everything the plant's dynamics read: numbers as leaves, :class:`PlantFlags` static.

    ``table_*`` is the Ackermann table over the full travel (rack m, left and right wheel rad),
    ``inverse_*`` the nominal map bicycle angle (rad) -> rack target (m) the car's steering
    controller uses (:meth:`festgp.physics.steering.AckermannTable.inverse_nodes`).
    """

    params: VehicleParams
    dt_s: float
    table_rack_m: jax.Array
    table_left_rad: jax.Array
    table_right_rad: jax.Array
    inverse_delta_rad: jax.Array
    inverse_rack_m: jax.Array
    rack_rate_max_mps: float
    steer_time_constant_s: float
    calibration_offset_rad: float
    calibration_gain: float
    drive_time_constant_s: float
    max_brake_decel_mps2: float
    brake_front_fraction: float
    roll_stiffness_front_fraction: float
    tv_gain_nm_per_rad: float
    tv_speed_full_mps: float
    patches: PatchField
    flags: PlantFlags = static()


def build_system(config: PlantConfig, car: Car, patches: PatchField | None = None) -> PlantSystem:
    """The :class:`PlantSystem` of a plant config, its car and friction patches (every leaf a
    float64 array, so that plants of one configuration share their compiled functions)."""
    fx = config.effects
    act, cal, dt, tv = (
        fx.steering_actuator,
        fx.steering_calibration,
        fx.drivetrain,
        fx.torque_vectoring,
    )
    n = round(act.dead_time_s / config.dt_s) if act.enabled else 0
    flags = PlantFlags(
        double_track=fx.double_track,
        ackermann_geometry=fx.ackermann_geometry,
        lateral_load_transfer=fx.lateral_load_transfer,
        longitudinal_load_transfer=fx.longitudinal_load_transfer,
        combined_slip=fx.combined_slip,
        aero=fx.aero,
        drivetrain=dt.enabled,
        drive_lag=dt.enabled and dt.time_constant_s > 0,
        torque_vectoring=tv.enabled,
        actuator_lag=act.enabled and act.time_constant_s > 0,
        dead_time=n > 0,
        steering_calibration=cal.enabled,
        n_delay=max(n, 1),
    )
    p, table = car.params, car.ackermann
    track, wb = p.chassis.track_width_m, p.chassis.wheelbase_m
    rack, left, right = table.mirrored()
    inv_delta, inv_rack = table.inverse_nodes(track, wb)
    # Wheel-angle rate limit (rad/s) -> rack travel rate (m/s) at the table's centre slope.
    slope = float(jax.grad(lambda r: table.bicycle_angle(r, track, wb))(0.0))
    system = PlantSystem(
        params=dataclasses.replace(  # the whole road's grip (friction patches multiply on top)
            p,
            tyre_front=scaled_friction(p.tyre_front, fx.road_friction_scale),
            tyre_rear=scaled_friction(p.tyre_rear, fx.road_friction_scale),
        ),
        dt_s=config.dt_s,
        table_rack_m=rack,
        table_left_rad=left,
        table_right_rad=right,
        inverse_delta_rad=inv_delta,
        inverse_rack_m=inv_rack,
        rack_rate_max_mps=act.rate_limit_radps / slope,
        steer_time_constant_s=act.time_constant_s,
        calibration_offset_rad=float(np.deg2rad(cal.offset_deg)),
        calibration_gain=cal.gain,
        drive_time_constant_s=dt.time_constant_s,
        max_brake_decel_mps2=dt.max_brake_decel_mps2,
        brake_front_fraction=dt.brake_front_fraction,
        roll_stiffness_front_fraction=fx.roll_stiffness_front_fraction,
        tv_gain_nm_per_rad=tv.gain_nm_per_rad,
        tv_speed_full_mps=tv.speed_full_mps,
        patches=patches if patches is not None else NO_PATCHES,
        flags=flags,
    )
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=float), system)


# --- the dynamics (pure functions of the system) -------------------------------------------------


def rack_target(system: PlantSystem, delta_cmd):
    """Nominal steering map: commanded bicycle angle (rad) -> rack target (m)."""
    return jnp.interp(delta_cmd, system.inverse_delta_rad, system.inverse_rack_m)


def wheel_angles(system: PlantSystem, rack):
    """Real (left, right) front wheel angles and the real bicycle angle (rad) at a rack (m)."""
    ch, fl = system.params.chassis, system.flags
    left = jnp.interp(rack, system.table_rack_m, system.table_left_rad)
    right = jnp.interp(rack, system.table_rack_m, system.table_right_rad)
    delta_bic = bicycle_angle(left, right, ch.track_width_m, ch.wheelbase_m)
    if not fl.ackermann_geometry:
        left = right = delta_bic
    if fl.steering_calibration:
        gain, off = system.calibration_gain, system.calibration_offset_rad
        left, right = gain * left + off, gain * right + off
        delta_bic = gain * delta_bic + off
    return left, right, delta_bic


def wheel_positions(system: PlantSystem):
    """Body-frame (x, y) of the wheels FL FR RL RR (m); on the centre line without track."""
    ch = system.params.chassis
    half = 0.5 * ch.track_width_m if system.flags.double_track else 0.0
    x = jnp.stack(jnp.broadcast_arrays(ch.lf_m, ch.lf_m, -ch.lr_m, -ch.lr_m))
    y = jnp.stack(jnp.broadcast_arrays(half, -half, half, -half))
    return x, y


def wheel_loads(system: PlantSystem, vx, accel):
    """Per-wheel vertical loads (N), FL FR RL RR: the axle loads of
    :func:`festgp.physics.dynamic.axle_loads` (static, downforce, longitudinal transfer from
    a_x) split in halves, plus the lateral transfer m a_y h / track split by roll stiffness."""
    ch, fl = system.params.chassis, system.flags
    front, rear = axle_loads(
        vx,
        accel[0],
        system.params,
        downforce=fl.aero,
        longitudinal_transfer=fl.longitudinal_load_transfer,
    )
    fz = jnp.stack([front, front, rear, rear]) * 0.5
    if fl.lateral_load_transfer:
        dz = ch.mass_kg * accel[1] * ch.cog_height_m / ch.track_width_m
        kf = system.roll_stiffness_front_fraction
        # a_y > 0 (left turn): load moves to the right (outer) wheels.
        fz = fz + jnp.stack([-kf, kf, -(1 - kf), 1 - kf]) * dz
    return fz


def _drag(system: PlantSystem, vx):
    return system.params.aero.drag_n(vx) if system.flags.aero else 0.0


def power_limit_n(system: PlantSystem, vx):
    """The largest drive force the motors' power allows at ``vx``: P / max(v_x, 1 m/s) (N)."""
    return system.params.limits.max_power_w / jnp.maximum(vx, 1.0)


def force_request(system: PlantSystem, a_cmd, vx):
    """ECU: m a (+ drag feed-forward), limited by motor torque, power and brakes (N)."""
    p, fl = system.params, system.flags
    ch, li = p.chassis, p.limits
    force = ch.mass_kg * a_cmd + _drag(system, vx)
    if fl.drivetrain:
        torque_limit = li.motor_count * li.motor_torque_nm * li.gear_ratio / ch.wheel_radius_m
        drive_max = jnp.minimum(torque_limit, power_limit_n(system, vx))
        force = jnp.clip(force, -ch.mass_kg * system.max_brake_decel_mps2, drive_max)
    return force


def derivatives(system: PlantSystem, body, rack, force, target, a_cmd, accel):
    """Time derivatives of (body, rack, drivetrain force) and what the step reports
    (real bicycle angle, wheel speeds, slip angles, loads, friction scales, accelerations)."""
    p, fl = system.params, system.flags
    ch, st = p.chassis, p.settings
    vx, vy, r = body[IVX], body[IVY], body[IR]
    # Steering actuator: first-order lag with a rate limit on the rack.
    if fl.actuator_lag:
        rate = system.rack_rate_max_mps
        rack_dot = jnp.clip((target - rack) / system.steer_time_constant_s, -rate, rate)
    else:
        rack_dot = jnp.zeros(())
    # Drivetrain lag: the force follows the request; the inverters hold the power limit at every
    # instant, also while the lagging force is above the limit at the present speed.
    request = force_request(system, a_cmd, vx)
    if fl.drive_lag:
        force_dot = (request - force) / system.drive_time_constant_s
        applied = jnp.minimum(force, power_limit_n(system, vx))
    else:
        force_dot = jnp.zeros(())
        applied = request  # within the power limit already

    (left, right, delta), (_, _, ddelta) = jax.jvp(
        lambda rk: wheel_angles(system, rk), (rack,), (rack_dot,)
    )
    steer = jnp.stack([left, right, 0.0, 0.0])
    wx, wy = wheel_positions(system)
    fz = floor_tyre_load(wheel_loads(system, vx, accel), JAX)
    # Per-wheel velocity in the body frame, then slip angle (smooth v_x floor as the model).
    vxw = JAX.softplus_max(vx - r * wy, st.min_speed_mps, 10.0)
    vyw = vy + r * wx
    alpha = steer - jnp.arctan2(vyw, vxw)
    # Longitudinal force per wheel: 4WD drive split equally, braking by the brake balance.
    bf = system.brake_front_fraction
    brake_split = jnp.stack([bf, bf, 1 - bf, 1 - bf]) * 0.5
    fxw = jnp.where(applied >= 0.0, 0.25 * applied, applied * brake_split)
    # Friction: patches under each wheel.
    psi = body[IPSI]
    c, s = jnp.cos(psi), jnp.sin(psi)
    world = body[None, :2] + jnp.stack([c * wx - s * wy, s * wx + c * wy], axis=1)
    mu = system.patches.scale_at(world)
    tyres = (p.tyre_front, p.tyre_front, p.tyre_rear, p.tyre_rear)
    cs, sn = jnp.cos(steer), jnp.sin(steer)
    fy0 = jnp.stack(
        [scaled_friction(t, mu[i]).lateral_force(alpha[i], fz[i]) for i, t in enumerate(tyres)]
    )
    if fl.combined_slip:
        peak = jnp.stack(
            [scaled_friction(t, mu[i]).peak_factor(fz[i]) for i, t in enumerate(tyres)]
        )
        fxw = jnp.clip(fxw, -0.98 * peak, 0.98 * peak)
        fyw = fy0 * jnp.sqrt(jnp.maximum(1.0 - (fxw / peak) ** 2, 1e-6))
    else:
        fyw = fy0
    fxb = fxw * cs - fyw * sn
    fyb = fxw * sn + fyw * cs
    drag = _drag(system, vx)
    fx_total = jnp.sum(fxb) - drag
    # Net drive/brake acceleration along the body (no tyre side forces): the kinematic 'a'.
    a_drive = (jnp.sum(fxw * cs) - drag) / ch.mass_kg
    moment = jnp.sum(wx * fyb - wy * fxb)
    if fl.torque_vectoring:
        speed_share = jnp.clip(vx / system.tv_speed_full_mps, 0, 1)
        moment = moment + system.tv_gain_nm_per_rad * delta * speed_share
    dvx = fx_total / ch.mass_kg + vy * r
    dvy = jnp.sum(fyb) / ch.mass_kg - vx * r
    dr = moment / ch.yaw_inertia_kgm2
    # Low-speed blend with the physics core's kinematic derivatives (same switch-over); with an
    # identity calibration: the plant applies its own (true) calibration error to the wheels.
    kin_params = dataclasses.replace(p, steering=SteeringCalibration())
    x7 = jnp.concatenate([body, delta[None]])
    u2 = jnp.stack([a_drive, ddelta])
    kin = kinematic_velocity_derivatives(x7, u2, kin_params)
    w = JAX.smoothstep(vx, st.blend_speed_low_mps, st.blend_speed_high_mps)
    dvx, dvy, dr = (w * d + (1 - w) * k for d, k in zip((dvx, dvy, dr), kin, strict=True))
    body_dot = jnp.stack([vx * c - vy * s, vx * s + vy * c, r, dvx, dvy, dr])
    omega = (vxw * jnp.cos(steer) + vyw * jnp.sin(steer)) / ch.wheel_radius_m
    aux = (delta, omega, alpha, fz, mu, jnp.stack([dvx - vy * r, dvy + vx * r]))
    return body_dot, rack_dot, force_dot, aux


def _flow(z, u, system: PlantSystem, ops=JAX):
    """d/dt of z = (body, rack, force) under u = (rack target, a_cmd, last accelerations)."""
    del ops
    target, a_cmd, accel = u
    bd, rd, fd, _ = derivatives(system, z[:NBODY], z[NBODY], z[NBODY + 1], target, a_cmd, accel)
    return jnp.concatenate([bd, rd[None], jnp.atleast_1d(fd)])


def steady_derivatives(system: PlantSystem, v_x, v_y, r, rack_m, force_n):
    """(dv_x, dv_y, dr) of the car held at (v_x m/s, v_y m/s, r rad/s) with a fixed rack (m)
    and drivetrain force (N), its loads those of the steady accelerations a_x = -v_y r,
    a_y = v_x r (body frame, m/s^2); zero at a steady-state cornering point
    (:mod:`festgp.sim.limits`). Pure JAX, differentiable; no friction patches."""
    system = dataclasses.replace(system, patches=NO_PATCHES)
    body = jnp.stack([0.0, 0.0, 0.0, v_x, v_y, r])
    accel = jnp.stack([-v_y * r, v_x * r])
    a_cmd = (force_n - _drag(system, v_x)) / system.params.chassis.mass_kg  # requests force_n
    body_dot, _, _, _ = derivatives(system, body, rack_m, force_n, rack_m, a_cmd, accel)
    return body_dot[IVX:]


def init(system: PlantSystem, pose, speed_mps=0.0, time_s=0.0) -> PlantState:
    """The car at ``pose`` (x m, y m, yaw rad) rolling straight at ``speed_mps``, at rest in
    every other respect (rack centred, no force, empty delay line)."""
    x_m, y_m, yaw_rad = pose
    return PlantState(
        body=jnp.array([x_m, y_m, yaw_rad, speed_mps, 0.0, 0.0], dtype=float),
        rack_m=jnp.zeros(()),
        force_n=jnp.zeros(()),
        delay=jnp.zeros(system.flags.n_delay),
        accel=jnp.zeros(2),
        time_s=jnp.asarray(float(time_s)),
    )


def _step_rack(system: PlantSystem, state: PlantState, a_cmd, rack_cmd):
    """One step with the rack target already looked up (held over a whole advance)."""
    fl = system.flags
    h = system.dt_s
    if fl.dead_time:
        target = state.delay[0]
        delay = jnp.concatenate([state.delay[1:], rack_cmd[None]])
    else:
        target, delay = rack_cmd, state.delay
    rack0 = state.rack_m if fl.actuator_lag else target  # ideal: the rack follows at once
    u = (target, a_cmd, state.accel)
    z = jnp.concatenate([state.body, rack0[None], state.force_n[None]])
    z = rk4_step(_flow, z, u, system, h)
    body, rack = z[:NBODY], z[NBODY]
    force = z[NBODY + 1] if fl.drive_lag else force_request(system, a_cmd, z[IVX])
    _, _, _, aux = derivatives(system, body, rack, force, target, a_cmd, state.accel)
    delta, omega, alpha, fz, mu, accel = aux
    new = PlantState(body, rack, force, delay, accel, state.time_s + h)
    out = StepOutput(new.time_s, new.body, accel, delta, new.rack_m, omega, alpha, fz, mu)
    return new, out


def _command(command):
    a_cmd, delta_cmd = command
    return jnp.asarray(a_cmd, float), jnp.asarray(delta_cmd, float)


@jax.jit
def step(system: PlantSystem, state: PlantState, command):
    """One step of ``dt_s`` under ``command = (a_cmd m/s^2, delta_cmd rad)``."""
    a_cmd, delta_cmd = _command(command)
    return _step_rack(system, state, a_cmd, rack_target(system, delta_cmd))


@partial(jax.jit, static_argnames="n_steps")
def advance(system: PlantSystem, state: PlantState, command, n_steps: int):
    """``n_steps`` steps holding ``command`` (a ``lax.scan``); outputs stacked per step."""
    a_cmd, delta_cmd = _command(command)
    rack_cmd = rack_target(system, delta_cmd)
    return jax.lax.scan(
        lambda s, _: _step_rack(system, s, a_cmd, rack_cmd), state, None, length=n_steps
    )


# --- the stateful adapter ---------------------------------------------------------------------


class DoubleTrackPlant:
    """The FEST18 plant (see the module docstring); implements :class:`Plant` by holding a
    :class:`PlantSystem` and the current :class:`PlantState`."""

    def __init__(
        self, config: PlantConfig, car: Car | None = None, patches: PatchField | None = None
    ):
        self.config = config
        self.car = car or load_car(config.car_path())
        self.dt_s = config.dt_s
        self.patches = patches or NO_PATCHES
        self.system = build_system(config, self.car, self.patches)
        self.state: PlantState | None = None
        self._inverse_nodes = (  # rack_target's nodes on the host
            np.asarray(self.system.inverse_delta_rad),
            np.asarray(self.system.inverse_rack_m),
        )

    @property
    def qss_params(self) -> VehicleParams | None:
        """The parameters of the grip the plant's road gives (the car's tyres scaled by
        ``effects.road_friction_scale``) for its own QSS lap, when that differs from the car
        file's; None otherwise (:func:`festgp.factory.plant_grip`)."""
        scale = self.config.effects.road_friction_scale
        if scale == 1.0:
            return None
        p = self.car.params
        return dataclasses.replace(
            p,
            tyre_front=scaled_friction(p.tyre_front, scale),
            tyre_rear=scaled_friction(p.tyre_rear, scale),
        )

    @property
    def n_delay(self) -> int:
        """Slots of the steering dead-time line."""
        return self.system.flags.n_delay

    def wheel_loads(self, vx, accel):
        """Per-wheel vertical loads (N), FL FR RL RR (:func:`wheel_loads`)."""
        return wheel_loads(self.system, vx, accel)

    def steady_derivatives(self, v_x, v_y, r, rack_m, force_n):
        """:func:`steady_derivatives` of this plant."""
        return steady_derivatives(self.system, v_x, v_y, r, rack_m, force_n)

    def reset(self, x_m=0.0, y_m=0.0, yaw_rad=0.0, speed_mps=0.0, time_s=0.0) -> None:
        self.state = init(self.system, (x_m, y_m, yaw_rad), speed_mps, time_s)

    def rack_target(self, delta_cmd):
        """Nominal steering map: commanded bicycle angle -> rack target (what the car does);
        :func:`rack_target` on the host (numpy's interpolation of the same nodes)."""
        return float(np.interp(delta_cmd, *self._inverse_nodes))

    def advance(self, a_cmd: float, delta_cmd: float, duration_s: float) -> StepOutput:
        if self.state is None:
            raise RuntimeError("call reset() before advance()")
        n = round(duration_s / self.dt_s)
        if n < 1 or not np.isfinite(a_cmd) or not np.isfinite(delta_cmd):
            raise ValueError(
                f"bad command or duration: a={a_cmd}, delta={delta_cmd}, {duration_s}s"
            )
        self.state, out = advance(self.system, self.state, (a_cmd, delta_cmd), n)
        return out
