"""Synthetic identification data from the dynamic bicycle, with known parameters.

:func:`excitation_logs` drives the project's dynamic model (RK4, ``rk4_substeps`` steps per grid
period) with known parameters through steering chirps (0.2 -> 3 Hz by default, amplitude limited
to about 7 m/s^2 of lateral acceleration) at several speeds, with a longitudinal dither and a
speed hold, and logs what the car would measure: the velocity states and the steering angle
before the calibration map, plus white noise. Steering content up to a few Hz is what separates
I_z and the cornering stiffnesses from the steering gain (FEST18 is nearly neutral-steer, so the
steady-state yaw gain v / L hardly depends on them); the fit ramps the measured steering between
grid samples, so the grid should be about 50 Hz (the ramp shrinks a sine by (omega dt)^2 / 12).

:func:`limit_logs` drives the same model near its friction limit, behind a steering actuator
with dead time and lag and a lagging drivetrain (:class:`LimitTruth`): the logs the limit and
actuator identification (:func:`festgp.sysid.fit.identify_limits`) recovers them from.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from festgp.logs.arrays import LogArrays
from festgp.physics.dynamic import axle_loads, dynamic_bicycle
from festgp.physics.integrators import discretize
from festgp.physics.params import VehicleParams
from festgp.physics.state import IDELTA, IR, IVX
from festgp.physics.tyre import scaled_friction
from festgp.sysid.channels import LimitChannels
from festgp.sysid.params import get_value, set_value

TRUE_SCALES = {
    "yaw_inertia": 1.15,
    "cornering_stiffness_front": 0.90,
    "cornering_stiffness_rear": 1.08,
}
"""The perturbation the tests and the benchmark identify (ratios to the nominal values)."""
TRUE_STEERING = {"offset_rad": math.radians(0.5), "gain": 0.95}


def perturbed(nominal: VehicleParams, scales=TRUE_SCALES, steering=TRUE_STEERING):
    """``nominal`` with positive parameters scaled by ``scales`` and the steering map set."""
    params = nominal
    for name, s in scales.items():
        params = set_value(params, name, float(get_value(nominal, name)) * s)
    return dataclasses.replace(params, steering=dataclasses.replace(params.steering, **steering))


def _simulate_lap(params, v0, amp, sign, lap_s, rate_hz, substeps, chirp_hz):
    """True states (n, 7) at the grid rows and the acceleration inputs (n,) of one lap."""
    n, dt = round(lap_s * rate_hz), 1.0 / rate_hz
    h = dt / substeps
    step = discretize(dynamic_bicycle, "rk4", h, 1)
    t = np.arange(n * substeps + 1) * h
    f0, f1 = chirp_hz
    phase = 2.0 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t**2 / lap_s)
    shape = np.diff(np.sin(phase) * np.minimum(t / 1.0, 1.0)) / h  # 1 s fade-in
    ddelta = sign * amp * jnp.asarray(shape.reshape(n, substeps))
    dither = jnp.asarray(0.8 * np.sin(2.0 * np.pi * 0.3 * t[:-1:substeps]))

    def row(x, inp):
        dd, a_dither = inp
        a = a_dither + 1.0 * (v0 - x[IVX])  # speed hold around v0 (the logged input)

        def sub(i, xx):
            return step(xx, jnp.stack([a, dd[i]]), params)

        return jax.lax.fori_loop(0, substeps, sub, x), (x, a)

    x0 = jnp.zeros(7).at[IVX].set(v0)
    _, (xs, accel) = jax.lax.scan(row, x0, (ddelta, dither))
    return xs, accel


def excitation_logs(
    params: VehicleParams,
    *,
    n_logs: int = 2,
    laps_per_log: int = 3,
    lap_s: float = 10.0,
    rate_hz: float = 50.0,
    speeds_mps: Sequence[float] = (7.0, 10.0, 13.0, 16.0),
    noise: Sequence[float] = (0.05, 0.02, 0.005),
    steer_noise_rad: float = 3e-4,
    max_lateral_accel_mps2: float = 7.0,
    rk4_substeps: int = 5,
    chirp_hz: tuple[float, float] = (0.2, 3.0),
    seed: int = 0,
) -> list[LogArrays]:
    """Noisy logs of the dynamic model with ``params`` (see the module docstring).

    Lap k of the whole set runs at ``speeds_mps[k % len]``; laps follow each other in a log (the
    state restarts, so the fit's lap-change rule drops windows across them).
    """
    rng = np.random.default_rng(seed)
    sim = jax.jit(_simulate_lap, static_argnums=(4, 5, 6, 7))
    wb = float(params.chassis.wheelbase_m)
    logs, k = [], 0
    for i in range(n_logs):
        parts = []
        for lap in range(laps_per_log):
            v0 = float(speeds_mps[k % len(speeds_mps)])
            amp = min(0.06, max_lateral_accel_mps2 * wb / v0**2)
            sign = 1.0 if k % 2 == 0 else -1.0
            xs, accel = map(
                np.asarray, sim(params, v0, amp, sign, lap_s, rate_hz, rk4_substeps, chirp_hz)
            )
            parts.append((xs, accel, np.full(len(accel), lap)))
            k += 1
        xs = np.concatenate([p[0] for p in parts])
        v = xs[:, IVX : IR + 1] + rng.normal(0.0, 1.0, (len(xs), 3)) * np.asarray(noise)
        logs.append(
            LogArrays(
                name=f"synthetic_{i}",
                rate_hz=rate_hz,
                t=np.arange(len(xs)) / rate_hz,
                v=v,
                steer_rad=xs[:, IDELTA] + rng.normal(0.0, steer_noise_rad, len(xs)),
                accel_mps2=np.concatenate([p[1] for p in parts]),
                lap=np.concatenate([p[2] for p in parts]),
            )
        )
    return logs


# ------------------------------------------------------------------ logs near the limit
@dataclass(frozen=True)
class LimitTruth:
    """What :func:`limit_logs` drives: a road of ``friction_scale`` x the tyres' grip, the
    steering actuator's dead time and lag, the drivetrain's lag (s)."""

    friction_scale: float = 0.7
    steer_dead_time_s: float = 0.2
    steer_time_constant_s: float = 0.05
    drive_time_constant_s: float = 0.08


def _limit_run(params, truth, steer_cmd, dither, v0, h, per_tick, ticks):
    """States and measurements of one run: the dynamic bicycle behind a first-order-plus-
    dead-time steering actuator (the commands ``steer_cmd`` (ticks,) held per control tick) and
    a first-order drivetrain under a speed hold plus ``dither`` (ticks,) m/s^2."""
    n_dead = round(truth.steer_dead_time_s / (h * per_tick))
    cmd = jnp.asarray(steer_cmd)
    delayed = jnp.concatenate([jnp.zeros(n_dead), cmd])[:ticks]
    a_steer = jnp.exp(-h / truth.steer_time_constant_s)
    a_drive = jnp.exp(-h / truth.drive_time_constant_s)
    step = discretize(dynamic_bicycle, "rk4", h, 1)

    def tick(carry, inp):
        x, force = carry
        target, dither = inp
        a_cmd = 1.5 * (v0 - x[IVX]) + dither

        def sub(_, c):
            xx, ff = c
            d_next = a_steer * xx[IDELTA] + (1.0 - a_steer) * target
            xn = step(xx, jnp.stack([ff, (d_next - xx[IDELTA]) / h]), params)
            return xn.at[IDELTA].set(d_next), a_drive * ff + (1.0 - a_drive) * a_cmd

        dx = dynamic_bicycle(x, jnp.stack([force, 0.0]), params)
        acc = jnp.stack([dx[IVX] - x[IVX + 1] * x[IR], dx[IVX + 1] + x[IVX] * x[IR]])
        out = (x[IVX : IR + 1], x[IDELTA], acc, a_cmd)
        return jax.lax.fori_loop(0, per_tick, sub, (x, force)), out

    x0 = jnp.zeros(7).at[IVX].set(v0)
    _, outs = jax.lax.scan(tick, (x0, jnp.zeros(())), (delayed, jnp.asarray(dither)))
    return outs


def limit_logs(
    params: VehicleParams,
    truth: LimitTruth = LimitTruth(),
    *,
    n_logs: int = 2,
    lap_s: float = 20.0,
    laps_per_log: int = 2,
    rate_hz: float = 50.0,
    speed_mps: float = 12.0,
    peak_lateral_fraction: float = 1.25,
    step_rad: float = 0.015,
    accel_step_mps2: float = 1.5,
    noise: Sequence[float] = (0.05, 0.02, 0.005),
    steer_noise_rad: float = 3e-4,
    accel_noise_mps2: float = 0.15,
    seed: int = 0,
):
    """Logs of ramp-steer laps to ``peak_lateral_fraction`` of the road's friction limit
    mu (m g + F_down) / m in steering (the neutral-steer angle L a_y / v^2, so about 1.25 reaches
    the peak), left and right in turn, with random steering steps of ``step_rad`` on top (what
    separates the dead time from the lag) and random acceleration steps of ``accel_step_mps2``
    under a speed hold, as :class:`~festgp.sysid.channels.LimitChannels`.

    The car is the dynamic bicycle with ``params`` on a road of ``truth.friction_scale``; the
    rack measures the actuator's angle, the IMU the body accelerations; white noise on every
    channel. A small ``peak_lateral_fraction`` gives laps far below the limit.
    """
    rng = np.random.default_rng(seed)
    road = dataclasses.replace(
        params,
        tyre_front=scaled_friction(params.tyre_front, truth.friction_scale),
        tyre_rear=scaled_friction(params.tyre_rear, truth.friction_scale),
    )
    h, per_tick = 1.0 / (rate_hz * 10), 10
    ticks = round(lap_s * rate_hz)
    fz = sum(axle_loads(speed_mps, 0.0, params))
    mu = float(road.tyre_front.friction(0.25 * fz))
    ay_max = mu * float(fz) / float(params.chassis.mass_kg)
    wb = float(params.chassis.wheelbase_m)
    peak = peak_lateral_fraction * ay_max * wb / speed_mps**2
    run = jax.jit(_limit_run, static_argnums=(1, 5, 6, 7))
    logs, k = [], 0
    for i in range(n_logs):
        parts = []
        for lap in range(laps_per_log):
            s = np.arange(ticks) / ticks
            ramp = np.where(s < 0.5, s / 0.5, (1.0 - s) / 0.5) * peak * (1 if k % 2 == 0 else -1)
            hold = rng.integers(int(0.3 * rate_hz), int(0.8 * rate_hz), ticks)
            steps = np.repeat(rng.choice([-1.0, 1.0], ticks) * step_rad, hold)[:ticks]
            cmd = ramp + steps
            hold = rng.integers(int(0.3 * rate_hz), int(0.8 * rate_hz), ticks)
            dither = np.repeat(rng.choice([-1.0, 1.0], ticks) * accel_step_mps2, hold)[:ticks]
            v, delta, acc, a_cmd = map(
                np.asarray, run(road, truth, cmd, dither, speed_mps, h, per_tick, ticks)
            )
            parts.append((v, delta, acc, a_cmd, cmd, np.full(ticks, lap)))
            k += 1
        v, delta, acc, a_cmd, cmd, laps = (np.concatenate(p) for p in zip(*parts, strict=True))
        n = len(v)
        logs.append(
            LimitChannels(
                name=f"synthetic_limit_{i}",
                rate_hz=rate_hz,
                t=np.arange(n) / rate_hz,
                v=v + rng.normal(0.0, 1.0, (n, 3)) * np.asarray(noise),
                steer_cmd_rad=cmd,
                accel_cmd_mps2=a_cmd,
                accel_meas_mps2=acc + rng.normal(0.0, accel_noise_mps2, (n, 2)),
                lap=laps,
                steer_meas_rad=delta + rng.normal(0.0, steer_noise_rad, n),
            )
        )
    return logs
