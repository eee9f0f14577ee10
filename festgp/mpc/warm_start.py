"""The MPC's linearisation point: the previous plan shifted by one control period (a stage, or
the fraction of one at a rate above the stage rate; real-time iteration, Diehl, Bock and
Schloeder 2005, sec. 3), or a plan along the path when there is none.

Plans are (z, w) with z (N+1, NZ) states in the absolute frame (X, Y world, s unwrapped) and
w (N, NW) inputs (:mod:`festgp.mpc.problem`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from festgp.mpc.problem import IA, IDELTA, IPSI, IR, IS, IVS, IVX, IVY, IX, IY, NW, NZ, OCP
from festgp.track.geometry import Track

TWO_PI = 2.0 * math.pi


def unwrap_to(angle: float, reference: float) -> float:
    """``angle`` plus the multiple of 2 pi that brings it nearest to ``reference``."""
    return angle + TWO_PI * round((reference - angle) / TWO_PI)


def path_plan(
    ocp: OCP,
    track: Track,
    x0: np.ndarray,
    s0: float,
    accel_max_mps2: float,
    v_target: Callable[[np.ndarray], np.ndarray],
    launch: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """A plan along ``track`` from the state ``x0`` at progress ``s0``, at the car's speed (at
    least 1 m/s). ``launch`` (the run's first plan): at the speeds the car can reach instead,
    from its speed at ``accel_max_mps2`` up to ``v_target(s)``; a plan at 1 m/s stays metres
    short of where a launching car will be, and the QP linearised there leaves the track in its
    tail. A plan started over while driving keeps the car's speed (a sliding car given the
    target's speeds leaves the track)."""
    n, dt = ocp.n, ocp.dt
    v = np.full(n + 1, max(float(x0[IVX]), 1.0))
    s = s0 + dt * np.arange(n + 1) * v[0]
    if launch:  # the run's first plan only: N scalar steps
        for k in range(n):
            s[k + 1] = s[k] + dt * v[k]
            v_tgt = float(v_target(np.array([s[k + 1]]))[0])
            v[k + 1] = max(min(v[k] + accel_max_mps2 * dt, v_tgt), 1.0)
    if not track.closed:
        s = np.minimum(s, track.length)
    smp = track.interpolate(s)
    z = np.zeros((n + 1, NZ))
    z[:, IX : IY + 1] = np.asarray(smp.xy).reshape(-1, 2)
    z[:, IPSI] = np.asarray(smp.psi) + TWO_PI * round((x0[IPSI] - smp.psi[0]) / TWO_PI)
    z[:, IVX] = v
    z[:, IDELTA] = x0[IDELTA]
    z[:, IS] = s
    z[0, :7] = x0
    w = np.zeros((n, NW))
    w[:, IVS] = v[:-1]
    w[:, IA] = np.clip(np.diff(v) / dt, ocp.w_lower[IA], ocp.w_upper[IA])
    return z, w


def shift_plan(
    z: np.ndarray, w: np.ndarray, dt: float, fraction: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """The plan shifted by ``fraction`` of a stage (the control period over the stage length,
    at most one). One stage: the new last state extrapolated over ``dt`` at the old last
    state's velocities, the new last input repeated. A fraction f < 1 (a control rate above
    the stage rate): the states linearly interpolated at t_k + f dt along the plan (the last
    one extrapolated as above over f dt), the inputs (held over a stage) blended by the part of
    the new stage each covers."""
    if fraction >= 1.0:
        return _shift_stage(z, w, dt)
    f = float(fraction)
    if not f > 0.0:
        raise ValueError(f"shift_plan: fraction must be in (0, 1], got {fraction}")
    znext, wnext = _shift_stage(z, w, f * dt)
    zs = z.copy()
    zs[:-1] = (1.0 - f) * z[:-1] + f * z[1:]
    zs[-1] = znext[-1]
    ws = (1.0 - f) * w + f * wnext
    return zs, ws


def _shift_stage(z: np.ndarray, w: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    zs = np.vstack([z[1:], z[-1:]])
    last = zs[-1]
    c, s = math.cos(last[IPSI]), math.sin(last[IPSI])
    last[IX] += dt * (last[IVX] * c - last[IVY] * s)
    last[IY] += dt * (last[IVX] * s + last[IVY] * c)
    last[IPSI] += dt * last[IR]
    last[IS] += dt * w[-1, IVS]
    ws = np.vstack([w[1:], w[-1:]])
    return zs, ws
