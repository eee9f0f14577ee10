"""Speed target for the baseline controllers: a cautious QSS speed profile and a P-controller.

The target is the quasi-steady-state speed profile of :mod:`festgp.track.qss` scaled by a caution
factor and capped, looked up with a preview: the minimum of the profile over
[s, s + preview_m + v * preview_time_s]. The profile already brakes ahead of corners (its backward
pass); the preview makes up for the P-controller's lag, which on a speed ramp of slope a is
a / k_v, so preview_time_s = 1 / k_v cancels it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from festgp.physics.params import GRAVITY_MPS2, VehicleParams
from festgp.physics.tyre import finite_friction
from festgp.track.geometry import Track
from festgp.track.qss import QSSCar, lap_time, speed_profile


def _tyre_mu(tyre, fz_n: float) -> float | None:
    """Friction coefficient of a tyre law at load ``fz_n``; None when the law has none."""
    return finite_friction(tyre, fz_n)


def static_tyre_loads(params: VehicleParams) -> tuple[float, float]:
    """Static vertical load per tyre (N), front and rear: m g l_r / (2 L), m g l_f / (2 L)."""
    ch = params.chassis
    weight = float(ch.mass_kg) * GRAVITY_MPS2
    wheelbase = float(ch.wheelbase_m)
    return weight * float(ch.lr_m) / (2.0 * wheelbase), weight * float(ch.lf_m) / (2.0 * wheelbase)


def qss_car_from_params(
    params: VehicleParams,
    mu: float | None = None,
    max_brake_decel_mps2: float = math.inf,
    max_drive_accel_mps2: float = math.inf,
) -> QSSCar:
    """The QSS point-mass car of a vehicle.

    Road mu: ``mu`` if given, else the lower of the front and rear tyre friction at their static
    per-tyre loads (MF 5.2: mu_y(F_z) with LMUY; simple magic formula: its ``mu``; a linear tyre
    has none, so ``mu`` is required). Drive force limit: motor_count * motor torque * gear ratio /
    wheel radius, and at most m ``max_drive_accel_mps2`` (m/s^2). Braking is grip-limited
    (friction circle incl. downforce, drag helps) unless ``max_brake_decel_mps2`` (m/s^2) is
    finite.
    """
    if mu is None:
        fz_f, fz_r = static_tyre_loads(params)
        mus = [_tyre_mu(params.tyre_front, fz_f), _tyre_mu(params.tyre_rear, fz_r)]
        if any(m is None for m in mus):
            raise ValueError("tyre law has no friction coefficient: pass mu explicitly")
        mu = min(mus)
    lim, ch, aero = params.limits, params.chassis, params.aero
    drive = lim.motor_count * lim.motor_torque_nm * lim.gear_ratio / float(ch.wheel_radius_m)
    drive = min(drive, float(ch.mass_kg) * max_drive_accel_mps2)
    return QSSCar(
        mass_kg=float(ch.mass_kg),
        mu=float(mu),
        downforce_area_m2=float(aero.downforce_area_m2),
        drag_area_m2=float(aero.drag_area_m2),
        air_density_kgpm3=float(aero.air_density_kgpm3),
        max_power_w=float(lim.max_power_w),
        max_drive_force_n=float(drive),
        max_brake_decel_mps2=float(max_brake_decel_mps2),
        v_max_mps=float(lim.top_speed_mps),
    )


def speed_command(
    v_target: float, v: float, k_v_per_s: float, a_min_mps2: float, a_max_mps2: float
) -> float:
    """Longitudinal P-controller a = clip(k_v (v_target - v), a_min, a_max) (m/s^2)."""
    return float(np.clip(k_v_per_s * (v_target - v), a_min_mps2, a_max_mps2))


@dataclass(frozen=True)
class SpeedSettings:
    """Tuning of the speed target and the longitudinal P-controller (SI units)."""

    preview_time_s: float = 0.5
    preview_m: float = 1.0
    k_v_per_s: float = 2.0
    a_min_mps2: float = -10.0
    a_max_mps2: float = 6.0
    stop_at_end: bool = True
    """Open tracks: the profile brakes to a stop at the end of the centre line."""

    def __post_init__(self):
        if not (self.preview_time_s >= 0.0 and self.preview_m >= 0.0 and self.k_v_per_s > 0.0):
            raise ValueError("preview times/distances must be >= 0 and k_v > 0")
        if not self.a_min_mps2 < 0.0 < self.a_max_mps2:
            raise ValueError("need a_min < 0 < a_max")


@dataclass(frozen=True, eq=False)
class SpeedTarget:
    """Cautious QSS speed profile of one track: v_ref(s) = min(caution v_QSS(s), v_max).

    Build with :meth:`build`; :meth:`target` looks it up with the preview, :meth:`accel` is the
    P-controller.
    """

    track: Track
    s: np.ndarray
    v_ref: np.ndarray
    caution: float
    v_max_mps: float
    settings: SpeedSettings

    @classmethod
    def build(
        cls,
        track: Track,
        car: QSSCar,
        *,
        caution: float = 0.7,
        v_max_mps: float = math.inf,
        settings: SpeedSettings | None = None,
        mu_scale=None,
    ) -> SpeedTarget:
        """Profile from :func:`festgp.track.qss.speed_profile`; open tracks start free (no
        standing start in the profile, so the car can pull away) and end at rest when
        ``settings.stop_at_end``. ``mu_scale``: the car's mu scaled per track sample (a grip
        map; see ``speed_profile``)."""
        if not 0.0 < caution <= 1.0:
            raise ValueError(f"caution must lie in (0, 1], got {caution}")
        if not v_max_mps > 0.0:
            raise ValueError(f"v_max_mps must be positive, got {v_max_mps}")
        settings = settings or SpeedSettings()
        if track.closed:
            s, v = speed_profile(track, car, mu_scale=mu_scale)
        else:
            v_end = 0.0 if settings.stop_at_end else None
            s, v = speed_profile(track, car, v_start=car.v_max_mps, v_end=v_end, mu_scale=mu_scale)
        v_ref = np.minimum(caution * v, v_max_mps)
        v_ref.setflags(write=False)
        return cls(track, s, v_ref, float(caution), float(v_max_mps), settings)

    def profile(self, s) -> np.ndarray:
        """v_ref at arc length(s) ``s`` (linear interpolation; closed tracks wrap)."""
        s = np.asarray(s, dtype=float)
        xp, fp = self.s, self.v_ref
        if self.track.closed:
            xp, fp = np.append(xp, self.track.length), np.append(fp, fp[0])
            s = np.mod(s, self.track.length)
        return np.interp(s, xp, fp)

    def target(self, s: float, v: float) -> float:
        """min of v_ref over [s, s + preview_m + max(v, 0) preview_time_s] (m/s)."""
        st = self.settings
        reach = st.preview_m + max(float(v), 0.0) * st.preview_time_s
        n = max(2, math.ceil(reach / (0.5 * self.track.spacing)) + 1)
        return float(np.min(self.profile(float(s) + np.linspace(0.0, reach, n))))

    def accel(self, v_target: float, v: float) -> float:
        """Acceleration command from :func:`speed_command` with these settings (m/s^2)."""
        st = self.settings
        return speed_command(v_target, v, st.k_v_per_s, st.a_min_mps2, st.a_max_mps2)


def qss_reference(track, params) -> float:
    """Quasi-steady-state minimum lap time (s) of the car on the track (flying lap)."""
    return float(lap_time(track, qss_car_from_params(params)))
