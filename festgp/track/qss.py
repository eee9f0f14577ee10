"""Quasi-steady-state (QSS) lap-time reference: the classic forward-backward speed profile.

Point-mass car on a friction circle whose radius grows with downforce, with a power limit, a
drive-force limit and aerodynamic drag (e.g. Brayshaw & Harrison 2005, Proc. IMechE D 219;
Völkl 2013 for the forward-backward passes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from festgp.physics.params import drag_force_n
from festgp.track.geometry import Track

G = 9.81
"""Gravitational acceleration (m/s^2)."""
GG_ELLIPSE = ("off", "brake", "brake-drive")


@dataclass(frozen=True)
class QSSCar:
    """Point-mass car parameters for the QSS reference (SI units).

    ``max_brake_decel_mps2`` = inf means braking is limited by grip only; likewise
    ``max_drive_force_n`` = inf leaves traction to grip and power.

    ``gg_ellipse``: which finite longitudinal limits (``"brake"``, ``"brake-drive"``) are the
    semi-axes of a g-g ellipse whose lateral semi-axis is the grip,
    a_x <= a_x,max sqrt(1 - (a_y / a_y,max)^2), as quasi-steady lap simulations of cars whose
    brakes or motors, not the tyres, limit straight-line acceleration do (e.g. Brayshaw &
    Harrison 2005). ``"off"``: the friction circle, only clipped at those limits, so a car
    cornering near its grip may still brake at nearly the limit.
    """

    mass_kg: float
    mu: float
    downforce_area_m2: float = 0.0
    drag_area_m2: float = 0.0
    air_density_kgpm3: float = 1.2
    max_power_w: float = 80e3
    max_drive_force_n: float = math.inf
    max_brake_decel_mps2: float = math.inf
    v_max_mps: float = 30.6
    gg_ellipse: str = "off"

    def __post_init__(self):
        for name in ("mass_kg", "mu", "air_density_kgpm3", "max_power_w", "v_max_mps"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"QSSCar.{name} must be positive, got {getattr(self, name)}")
        for name in ("downforce_area_m2", "drag_area_m2"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"QSSCar.{name} must be non-negative, got {getattr(self, name)}")
        if self.gg_ellipse not in GG_ELLIPSE:
            raise ValueError(f"QSSCar.gg_ellipse must be one of {GG_ELLIPSE}: {self.gg_ellipse!r}")
        for name in ("max_drive_force_n", "max_brake_decel_mps2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"QSSCar.{name} must be positive, got {getattr(self, name)}")

    def grip_n(self, v: float) -> float:
        """Friction-circle radius mu (m g + 0.5 rho ClA v^2) (N)."""
        q = 0.5 * self.air_density_kgpm3 * v * v
        return self.mu * (self.mass_kg * G + q * self.downforce_area_m2)

    def drag_n(self, v: float) -> float:
        """Aerodynamic drag 0.5 rho CdA v^2 (N)."""
        return drag_force_n(self.drag_area_m2, self.air_density_kgpm3, v)


def cornering_speed_limit(kappa, car: QSSCar, mu_scale=1.0) -> np.ndarray:
    """Steady-cornering speed from m v^2 |kappa| = mu (m g + 0.5 rho ClA v^2), capped at v_max.

    v^2 = mu m g / (m |kappa| - mu 0.5 rho ClA); unbounded (so v_max) when the denominator <= 0.
    ``mu_scale`` (scalar or one per curvature) scales the car's mu locally (a grip map).
    """
    k = np.abs(np.asarray(kappa, dtype=float))
    mu = car.mu * np.asarray(mu_scale, dtype=float)
    denom = car.mass_kg * k - mu * 0.5 * car.air_density_kgpm3 * car.downforce_area_m2
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(denom > 0.0, np.sqrt(mu * car.mass_kg * G / np.maximum(denom, 1e-300)), np.inf)
    return np.minimum(v, car.v_max_mps)


def _long_force(car: QSSCar, v: float, k: float, m: float, limit_n: float, ellipse: bool) -> float:
    """Longitudinal force left cornering at v on k (mu scaled by m), at most ``limit_n``.

    Friction circle: min(limit, sqrt(F_grip^2 - F_y^2)). ``ellipse`` (and a finite limit): the
    limit scaled by the share sqrt(1 - (F_y / F_grip)^2) that cornering leaves.
    """
    total = m * car.grip_n(v)
    lateral = car.mass_kg * v * v * k
    share = math.sqrt(max(1.0 - (lateral / total) ** 2, 0.0)) if total > 0.0 else 0.0
    if ellipse and math.isfinite(limit_n):
        return share * min(limit_n, total)
    return min(limit_n, share * total)


def _accel(car: QSSCar, v: float, k: float, m: float) -> float:
    """Forward acceleration: min(drive force, P / v, grip left) minus drag, over mass."""
    power_force = car.max_power_w / v if v > 1e-9 else math.inf
    ellipse = car.gg_ellipse == "brake-drive"
    drive = min(power_force, _long_force(car, v, k, m, car.max_drive_force_n, ellipse))
    return (drive - car.drag_n(v)) / car.mass_kg


def _decel(car: QSSCar, v: float, k: float, m: float) -> float:
    """Braking deceleration: min(brake limit, grip left) plus drag, over mass."""
    limit = car.mass_kg * car.max_brake_decel_mps2
    brake = _long_force(car, v, k, m, limit, car.gg_ellipse != "off")
    return (brake + car.drag_n(v)) / car.mass_kg


def _pass(car, v_lim, kappa, mu_scale, ds, v0, rate) -> np.ndarray:
    """One pass in the order given: integrates d(v^2)/ds = 2 rate(v, k, m) (midpoint rule)."""
    v = np.empty(len(v_lim))
    v[0] = min(v0, v_lim[0])
    for i in range(len(v_lim) - 1):
        k_mid = 0.5 * (kappa[i] + kappa[i + 1])
        m_mid = 0.5 * (mu_scale[i] + mu_scale[i + 1])
        w = v[i] * v[i]
        w_mid = max(w + rate(car, v[i], kappa[i], mu_scale[i]) * ds, 0.0)
        w_next = max(w + 2.0 * rate(car, math.sqrt(w_mid), k_mid, m_mid) * ds, 0.0)
        v[i + 1] = min(math.sqrt(w_next), v_lim[i + 1])
    return v


def speed_profile(
    track: Track,
    car: QSSCar,
    v_start: float = 0.0,
    v_end: float | None = None,
    mu_scale=None,
) -> tuple[np.ndarray, np.ndarray]:
    """QSS speed v(s) at the track samples: min of the cornering limit, forward and backward passes.

    Forward: accelerate with what the friction circle leaves, the drive and power limits, less
    drag. Backward: brake likewise (drag helps). Closed tracks start both passes at the slowest
    cornering point (where the QSS speed equals the limit) and run a full lap; open tracks start
    at ``v_start`` and end at ``v_end`` (None: free). ``mu_scale``: (n,) factors on the car's mu
    at the track samples (a grip map; None: 1 everywhere), so the car also brakes before a
    low-grip stretch.
    """
    kappa = np.abs(track.kappa)
    m = np.ones(track.n) if mu_scale is None else np.asarray(mu_scale, dtype=float)
    if m.shape != (track.n,) or not np.all(np.isfinite(m) & (m > 0.0)):
        raise ValueError(f"mu_scale must hold {track.n} positive finite factors")
    v_lim = cornering_speed_limit(kappa, car, m)
    ds = track.spacing
    if track.closed:
        i0 = int(np.argmin(v_lim))
        order = np.append(np.roll(np.arange(track.n), -i0), i0)
        fwd = _pass(car, v_lim[order], kappa[order], m[order], ds, v_lim[i0], _accel)
        back = order[::-1]
        bwd = _pass(car, v_lim[back], kappa[back], m[back], ds, v_lim[i0], _decel)[::-1]
        v = np.empty(track.n)
        v[order[:-1]] = np.minimum(fwd, bwd)[:-1]
    else:
        fwd = _pass(car, v_lim, kappa, m, ds, v_start, _accel)
        v_final = v_lim[-1] if v_end is None else v_end
        bwd = _pass(car, v_lim[::-1], kappa[::-1], m[::-1], ds, v_final, _decel)[::-1]
        v = np.minimum(fwd, bwd)
    return np.array(track.s), v


def lap_time(track: Track, car: QSSCar, v_start: float = 0.0, v_end: float | None = None) -> float:
    """Time (s) to cover the track at the QSS speed profile (:func:`profile_lap_time`)."""
    return profile_lap_time(track, speed_profile(track, car, v_start, v_end)[1])


def profile_lap_time(track: Track, v) -> float:
    """Time (s) to cover the track at speeds ``v`` at its samples: sum of 2 ds / (v_i + v_i+1)
    (a closed track back to its first sample); inf where the car would stand still."""
    v = np.asarray(v, dtype=float)
    if track.closed:
        v = np.append(v, v[0])
    v_sum = v[:-1] + v[1:]
    if np.any(v_sum <= 0.0):
        return math.inf
    return float(np.sum(2.0 * track.spacing / v_sum))
