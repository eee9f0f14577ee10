"""Synthetic identification data from the dynamic bicycle, with known parameters.

:func:`excitation_logs` drives the project's dynamic model (RK4, ``rk4_substeps`` steps per grid
period) with known parameters through steering chirps (0.2 -> 3 Hz by default, amplitude limited
to about 7 m/s^2 of lateral acceleration) at several speeds, with a longitudinal dither and a
speed hold, and logs what the car would measure: the velocity states and the steering angle
before the calibration map, plus white noise. Steering content up to a few Hz is what separates
I_z and the cornering stiffnesses from the steering gain (FEST18 is nearly neutral-steer, so the
steady-state yaw gain v / L hardly depends on them); the fit ramps the measured steering between
grid samples, so the grid should be about 50 Hz (the ramp shrinks a sine by (omega dt)^2 / 12).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from festgp.logs.arrays import LogArrays
from festgp.physics.dynamic import dynamic_bicycle
from festgp.physics.integrators import discretize
from festgp.physics.params import VehicleParams
from festgp.physics.state import IDELTA, IR, IVX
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
