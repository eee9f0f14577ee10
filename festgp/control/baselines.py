"""Geometric baseline controllers: pure pursuit and Stanley (thesis section 5, eqs 15-19).

Conventions (festgp): the pose in :class:`StateEstimate` is the centre of gravity; positive
steering turns left; the lateral error is positive to the LEFT of the centre line, so a car left
of the line steers right (negative). Pure pursuit works about the rear axle (the kinematic
bicycle's rear axle drives an arc of curvature tan(delta) / L, which makes delta = atan(k L)
exact); Stanley about the front axle (as in Hoffmann et al. 2007).

Both turn their steering-angle target into the steering-rate command the runner integrates:
ddelta = clip((delta_target - delta_cmd) rate_hz, +-max_steer_rate), i.e. reach the target within
one control period if the rate limit allows. The known steering calibration
(``params.steering``: real = gain cmd + offset) is inverted, and the commanded angle is clipped
to +-max_steer. Speed comes from :class:`festgp.control.speed.SpeedTarget`, looked up at the
reference point's arc length.

``Command.info``: ``s_m`` and ``e_lat_m`` (projection of the reference point: rear axle for pure
pursuit, front axle for Stanley), ``v_target_mps``, ``delta_target_rad`` (commanded angle wanted),
plus ``lookahead_m``, ``s_lookahead_m``, ``alpha_rad``, ``curvature_1pm`` (pure pursuit) or
``psi_e_rad`` (Stanley). A non-finite estimate gives full braking (``a_min``), zero steering rate
and ``info["fault"]``.
"""

from __future__ import annotations

import math

import numpy as np

from festgp.control.base import Command, StateEstimate
from festgp.control.speed import SpeedSettings, SpeedTarget, qss_car_from_params
from festgp.physics.params import VehicleParams
from festgp.track.geometry import Track

REPROJECT_MARGIN_M = 2.0
"""A windowed projection farther than (widest half-width + this) from the line is redone
globally (the s guess was stale, e.g. after a pose jump)."""


# --------------------------------------------------------------------------------- geometry
def axle_point(x: float, y: float, yaw: float, offset_m: float) -> np.ndarray:
    """Point ``offset_m`` ahead of (x, y) along the heading (negative: behind)."""
    return np.array([x + offset_m * math.cos(yaw), y + offset_m * math.sin(yaw)])


def to_car_frame(points, origin, yaw: float) -> np.ndarray:
    """World points (..., 2) in the frame at ``origin`` with x along ``yaw``, y to the left."""
    rel = np.asarray(points, dtype=float) - np.asarray(origin, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], -1)


def lookahead_distance(v: float, l_min: float, gain_s: float, l_max: float) -> float:
    """Speed-dependent look-ahead l_d = clip(l_min + gain v, l_min, l_max) (thesis 5, eq 18)."""
    return float(np.clip(l_min + gain_s * max(v, 0.0), l_min, l_max))


def lookahead_point(track: Track, xy, s0: float, l_d: float) -> tuple[np.ndarray, float]:
    """Centre-line point ahead of arc length ``s0`` at distance ``l_d`` from ``xy`` (eq 15).

    The first crossing of the l_d circle going forward from ``s0``; when ``xy`` is already more
    than l_d from the line (or no crossing within 3 l_d), the point at s0 + l_d. Returns the point
    and its arc length.
    """
    step = 0.5 * track.spacing
    s = s0 + np.arange(0.0, 3.0 * l_d + step, step)
    pts = track.interpolate(s).xy
    d = np.hypot(*(pts - np.asarray(xy, dtype=float)).T)
    hit = np.flatnonzero(d >= l_d)
    if d[0] < l_d and len(hit):
        i = int(hit[0])
        t = (l_d - d[i - 1]) / max(d[i] - d[i - 1], 1e-12)
        s_la = float(s[i - 1] + t * (s[i] - s[i - 1]))
    else:
        s_la = float(s0 + l_d)
    return np.asarray(track.interpolate(s_la).xy, dtype=float), s_la


def pure_pursuit_curvature(target_local) -> float:
    """Arc curvature through a car-frame point: k = 2 sin(alpha) / l_d = 2 y / l_d^2 (eq 17)."""
    x, y = float(target_local[0]), float(target_local[1])
    return 2.0 * y / max(x * x + y * y, 1e-9)


def pure_pursuit_angle(
    track: Track, rear_xy, yaw: float, s_rear: float, l_d: float, wheelbase_m: float
) -> tuple[float, dict]:
    """Pure pursuit about the rear axle at ``rear_xy`` (projected at ``s_rear``) with look-ahead
    ``l_d``: delta = atan(k L) (eqs 15-18), and its ``info`` (look-ahead, its arc length, the
    bearing alpha, the curvature k)."""
    target, s_la = lookahead_point(track, rear_xy, s_rear, l_d)
    local = to_car_frame(target, rear_xy, yaw)
    k = pure_pursuit_curvature(local)
    info = {
        "lookahead_m": l_d,
        "s_lookahead_m": s_la,
        "alpha_rad": float(math.atan2(local[1], local[0])),
        "curvature_1pm": k,
    }
    return math.atan(k * wheelbase_m), info


def stanley_angle(
    psi_e: float, e_lat: float, v: float, gain: float, softening_mps: float, heading_gain: float
) -> float:
    """Stanley law (eq 19) in festgp signs: delta = k_psi psi_e - atan(k e / (v + v_soft)).

    ``psi_e`` = path heading - car heading (positive: path turns left of the car); ``e_lat`` is
    positive to the left of the path, hence the minus (a car left of the line steers right).
    """
    return heading_gain * psi_e - math.atan(gain * e_lat / (max(v, 0.0) + softening_mps))


# --------------------------------------------------------------------------------- shared part
def _finite(est: StateEstimate) -> bool:
    vals = (est.x_m, est.y_m, est.yaw_rad, est.vx_mps, est.delta_cmd_rad)
    return all(math.isfinite(float(v)) for v in vals)


class _GeometricController:
    """Projection bookkeeping, speed target, steering-rate conversion and fault handling."""

    name = "geometric"
    ref_offset_m = 0.0  # reference point ahead of the CoG (m); set per controller

    def __init__(
        self,
        params: VehicleParams,
        *,
        caution: float,
        rate_hz: float,
        v_max_mps: float | None,
        mu: float | None,
        speed: SpeedSettings | None,
    ):
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.params = params
        self.rate_hz = float(rate_hz)
        self.caution = float(caution)
        self.v_max_mps = float(params.limits.top_speed_mps if v_max_mps is None else v_max_mps)
        self.speed_settings = speed or SpeedSettings()
        self.qss_car = qss_car_from_params(params, mu)
        self.max_steer_rad = float(params.limits.max_steer_rad)
        self.max_steer_rate_radps = float(params.limits.max_steer_rate_radps)
        self.wheelbase_m = float(params.chassis.wheelbase_m)
        self.track: Track | None = None
        self.speed: SpeedTarget | None = None
        self.s_guess: float | None = None

    def reset(self, track: Track) -> None:
        """Build the speed target for ``track`` and forget the last projection."""
        self.track = track
        self.speed = SpeedTarget.build(
            track,
            self.qss_car,
            caution=self.caution,
            v_max_mps=self.v_max_mps,
            settings=self.speed_settings,
        )
        self.s_guess = None
        self._wide = float(max(np.max(track.width_left), np.max(track.width_right)))

    def prepare(self) -> None:
        """Nothing to do ahead of the next step: a geometric law solves no problem."""

    def statistics(self) -> dict:
        """None kept (the commands' ``info`` carries everything per step)."""
        return {}

    def _project(self, xy) -> tuple[float, float]:
        """(s, e_lat) of ``xy``, windowed around the last projection when there is one."""
        track = self.track
        s, e, _ = track.project(xy, s_guess=self.s_guess)
        if self.s_guess is not None and abs(e) > self._wide + REPROJECT_MARGIN_M:
            s_full, e_full, _ = track.project(xy)
            if abs(e_full) < abs(e):
                s, e = s_full, e_full
        self.s_guess = s
        return s, e

    def _command_angle(self, delta_wheel: float) -> float:
        """Commanded angle for a wanted real angle (inverse calibration), within +-max_steer."""
        cal = self.params.steering
        gain = float(cal.gain)
        delta = (delta_wheel - float(cal.offset_rad)) / gain if gain != 0.0 else delta_wheel
        return float(np.clip(delta, -self.max_steer_rad, self.max_steer_rad))

    def _steer_rate(self, delta_target: float, delta_cmd: float) -> float:
        rate = (delta_target - delta_cmd) * self.rate_hz
        return float(np.clip(rate, -self.max_steer_rate_radps, self.max_steer_rate_radps))

    def _fault(self, reason: str) -> Command:
        a = self.speed_settings.a_min_mps2
        return Command(a, 0.0, {"fault": reason, "v_target_mps": 0.0})

    def _steer(self, est: StateEstimate, ref_xy, s: float, e: float, v: float):
        """Wanted real steering angle and controller-specific info; see subclasses."""
        raise NotImplementedError

    def step(self, est: StateEstimate) -> Command:
        """One control decision (finite by construction; a faulty estimate brakes straight)."""
        if self.track is None:
            raise RuntimeError(f"{type(self).__name__}.reset(track) must be called before step()")
        if not _finite(est):
            return self._fault("non-finite state estimate")
        v = float(est.vx_mps)
        ref = axle_point(est.x_m, est.y_m, est.yaw_rad, self.ref_offset_m)
        s, e = self._project(ref)
        delta_wheel, info = self._steer(est, ref, s, e, v)
        delta_target = self._command_angle(delta_wheel)
        v_target = self.speed.target(s, v)
        a = self.speed.accel(v_target, v)
        ddelta = self._steer_rate(delta_target, float(est.delta_cmd_rad))
        if not (math.isfinite(a) and math.isfinite(ddelta)):
            self.s_guess = None
            return self._fault("non-finite command")
        info = {
            "s_m": s,
            "e_lat_m": e,
            "v_target_mps": v_target,
            "delta_target_rad": delta_target,
            **info,
        }
        return Command(a, ddelta, info)


# --------------------------------------------------------------------------------- controllers
class PurePursuit(_GeometricController):
    """Pure pursuit about the rear axle (thesis 5, eqs 15-18).

    Look-ahead l_d = clip(lookahead_min + gain v, lookahead_min, lookahead_max); the look-ahead
    point is the centre-line point at distance l_d from the rear axle, ahead of its projection;
    alpha is its bearing from the heading, k = 2 sin(alpha) / l_d and delta = atan(k L).
    """

    name = "pure-pursuit"

    def __init__(
        self,
        params: VehicleParams,
        *,
        lookahead_min_m: float = 3.0,
        lookahead_gain_s: float = 0.6,
        lookahead_max_m: float = 15.0,
        caution: float = 0.5,
        rate_hz: float = 20.0,
        v_max_mps: float | None = None,
        mu: float | None = None,
        speed: SpeedSettings | None = None,
    ):
        super().__init__(
            params, caution=caution, rate_hz=rate_hz, v_max_mps=v_max_mps, mu=mu, speed=speed
        )
        if not 0.0 < lookahead_min_m <= lookahead_max_m:
            raise ValueError("need 0 < lookahead_min_m <= lookahead_max_m")
        self.lookahead_min_m = float(lookahead_min_m)
        self.lookahead_gain_s = float(lookahead_gain_s)
        self.lookahead_max_m = float(lookahead_max_m)
        self.ref_offset_m = -float(params.chassis.lr_m)

    def _steer(self, est, ref_xy, s, e, v):
        l_d = lookahead_distance(
            v, self.lookahead_min_m, self.lookahead_gain_s, self.lookahead_max_m
        )
        return pure_pursuit_angle(self.track, ref_xy, est.yaw_rad, s, l_d, self.wheelbase_m)


class Stanley(_GeometricController):
    """Stanley about the front axle (thesis 5, eq 19): delta = psi_e + atan(k e / (v + v_soft)).

    e is the front axle's cross-track error and psi_e the heading error to the path tangent at
    its projection; festgp signs as in :func:`stanley_angle`.
    """

    name = "stanley"

    def __init__(
        self,
        params: VehicleParams,
        *,
        gain: float = 2.5,
        softening_mps: float = 1.0,
        heading_gain: float = 1.0,
        caution: float = 0.7,
        rate_hz: float = 20.0,
        v_max_mps: float | None = None,
        mu: float | None = None,
        speed: SpeedSettings | None = None,
    ):
        super().__init__(
            params, caution=caution, rate_hz=rate_hz, v_max_mps=v_max_mps, mu=mu, speed=speed
        )
        if not (gain >= 0.0 and softening_mps > 0.0):
            raise ValueError("need gain >= 0 and softening_mps > 0")
        self.gain = float(gain)
        self.softening_mps = float(softening_mps)
        self.heading_gain = float(heading_gain)
        self.ref_offset_m = float(params.chassis.lf_m)

    def _steer(self, est, ref_xy, s, e, v):
        psi_e = -float(self.track.heading_error(est.yaw_rad, s))
        delta = stanley_angle(psi_e, e, v, self.gain, self.softening_mps, self.heading_gain)
        return delta, {"psi_e_rad": psi_e}


BASELINES = {"pure-pursuit": PurePursuit, "stanley": Stanley}
"""Baseline controllers by name."""
