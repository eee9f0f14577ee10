"""The plant's steady-state cornering limit, and the lap-time ceiling it sets on a path.

The QSS reference (:mod:`festgp.track.qss`) is a point mass on a friction circle of radius
mu (m g + F_down), mu the tyres' friction at their *static* loads. The plant
(:class:`festgp.sim.plant.DoubleTrackPlant`) cannot corner that hard: lateral load transfer
unloads the inner wheels, and a load-sensitive tyre (mu falling with F_z) gives less on the
pair than twice its force at the mean load; downforce raises the loads (lower mu); the drive
force that holds the speed against drag takes its share of the friction ellipse.

A steady cornering point at speed v and lateral acceleration a_y is a zero of the plant's own
derivatives (:func:`~festgp.sim.plant.steady_derivatives`): with r = a_y / v,
unknowns (v_y, drive force, rack), equations dv_x = dv_y = dr = 0 (Milliken and Milliken, *Race
Car Vehicle Dynamics*, 1995, ch. 5: the steady-state "g-g" limit). The limit a_y,max(v) is where
that family of points ends (the fold), found by continuation in a_y from straight running with
Newton's method, the step halved on each failure down to ``tol_mps2``.

The ceiling lap is then the QSS profile on the same path with the tyres' mu scaled, at every
sample, by the plant's grip fraction f(v) = a_y,max(v) / (mu (g + F_down / m)) at the speed the
profile has there (a fixed point: a few passes). It is the
fastest a controller that follows the path could lap in the quasi-steady sense; it ignores the
transients (steering rate limit, dead time), so real laps are slower, and a line off the path
(the minimum-curvature line is not the minimum-time line) could be slightly faster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import root

from festgp.control.speed import SpeedTarget
from festgp.sim.plant import steady_derivatives
from festgp.track.qss import QSSCar, profile_lap_time


@dataclass(frozen=True)
class CorneringPoint:
    """A steady-state cornering point of the plant (SI units: m/s, m/s^2, N, m, rad/s)."""

    speed_mps: float
    lat_accel_mps2: float
    vy_mps: float
    force_n: float
    rack_m: float

    @property
    def yaw_rate_radps(self) -> float:
        return self.lat_accel_mps2 / self.speed_mps


def _residual(z, v, ay, system):
    """The plant's (dv_x, dv_y, dr) at speed v, lateral acceleration a_y, z = (v_y, force,
    rack)."""
    vy, force, rack = z[0], z[1], z[2]
    return steady_derivatives(system, v, vy, ay / v, rack, force)


# Jitted once per plant configuration (the system's static part), shared by every solver.
_residual_jit = jax.jit(_residual)
_jacobian_jit = jax.jit(jax.jacfwd(_residual))


class SteadyStateSolver:
    """Steady cornering points of one plant (a :class:`~festgp.sim.plant.DoubleTrackPlant`:
    its pure derivatives over its ``system``, and their Jacobian)."""

    def __init__(self, plant):
        self.plant = plant
        system = plant.system
        self._f = lambda z, v, ay: _residual_jit(z, v, ay, system)
        self._jac = lambda z, v, ay: _jacobian_jit(z, v, ay, system)
        self.max_rack_m = float(plant.car.ackermann.max_rack_m)

    def solve(self, speed_mps: float, lat_accel_mps2: float, guess=None) -> CorneringPoint | None:
        """The point at (v, a_y) reached by Newton from ``guess`` (v_y, force, rack), or None
        where it does not converge to |residual| < 1e-8 or the rack leaves its travel."""
        v, ay = float(speed_mps), float(lat_accel_mps2)
        z0 = np.array([0.0, 0.0, 0.0] if guess is None else guess, dtype=float)
        sol = root(
            lambda z: np.asarray(self._f(jnp.asarray(z), v, ay)),
            z0,
            jac=lambda z: np.asarray(self._jac(jnp.asarray(z), v, ay)),
            method="hybr",
        )
        if not (sol.success and np.all(np.isfinite(sol.x)) and np.max(np.abs(sol.fun)) < 1e-8):
            return None
        vy, force, rack = (float(x) for x in sol.x)
        if abs(rack) > self.max_rack_m:
            return None
        return CorneringPoint(v, ay, vy, force, rack)

    def limit(self, speed_mps: float, tol_mps2: float = 0.01, first_step_mps2: float = 1.0):
        """The largest steady lateral acceleration at ``speed_mps`` (a left turn for a_y > 0;
        a negative ``first_step_mps2`` searches right turns): continuation in a_y."""
        if not (speed_mps > 0 and tol_mps2 > 0 and first_step_mps2 != 0):
            raise ValueError("limit needs speed_mps > 0, tol_mps2 > 0, first_step_mps2 != 0")
        last = self.solve(speed_mps, 0.0)
        if last is None:
            raise RuntimeError(f"no straight-running steady state at {speed_mps} m/s")
        step = float(first_step_mps2)
        while abs(step) >= tol_mps2:
            guess = (last.vy_mps, last.force_n, last.rack_m)
            nxt = self.solve(speed_mps, last.lat_accel_mps2 + step, guess)
            if nxt is None:
                step *= 0.5
            else:
                last = nxt
        return last


def lateral_limits(plant, speeds_mps, tol_mps2: float = 0.01) -> list[CorneringPoint]:
    """:meth:`SteadyStateSolver.limit` at each speed (left turns)."""
    solver = SteadyStateSolver(plant)
    return [solver.limit(float(v), tol_mps2) for v in speeds_mps]


def grip_fraction(points, car: QSSCar) -> np.ndarray:
    """f(v) = a_y,max(v) / (grip_n(v) / m): the share of the QSS car's friction circle the
    plant reaches in steady cornering."""
    return np.array([p.lat_accel_mps2 * car.mass_kg / car.grip_n(p.speed_mps) for p in points])


def ceiling_profile(
    track,
    car: QSSCar,
    speeds_mps,
    fractions,
    *,
    v_max_mps: float = math.inf,
    iterations: int = 30,
    tol_mps: float = 1e-3,
) -> tuple[np.ndarray, float]:
    """QSS speed profile (m/s at the track samples) and lap time (s) of ``car`` on ``track``
    with mu scaled by f(v) (linear in v between ``speeds_mps``, held beyond), iterated until
    the profile moves less than ``tol_mps``."""
    speeds = np.asarray(speeds_mps, dtype=float)
    frac = np.asarray(fractions, dtype=float)
    if speeds.shape != frac.shape or speeds.ndim != 1 or np.any(np.diff(speeds) <= 0):
        raise ValueError("speeds_mps must increase and match fractions")
    if not np.all((frac > 0) & np.isfinite(frac)):
        raise ValueError("grip fractions must be positive and finite")
    scale = np.full(track.n, float(np.max(frac)))
    v = None
    for _ in range(iterations):
        target = SpeedTarget.build(track, car, caution=1.0, v_max_mps=v_max_mps, mu_scale=scale)
        v_new = target.v_ref
        if v is not None and np.max(np.abs(v_new - v)) < tol_mps:
            v = v_new
            break
        v = v_new
        scale = np.interp(v, speeds, frac)
    return v, profile_lap_time(track, v)
