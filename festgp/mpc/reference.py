"""Stage parameters p_1..p_N from a track (known track) or its first metres (mapping lap), and
the path, target-speed car and target speeds the MPC's reference is built from
(:func:`controller_path`, :func:`target_car`, :func:`speed_target`: the controller and
festgp.ablation.bounds share them).

The path is sampled at the progress guesses s_bar_k of the shifted previous plan (thesis 5.2.4:
the MPC gets path points for its horizon). Past the end of what is known (an open track's end, or
the mapping horizon) the path continues straight along its last heading, and ``s_end`` tells the
stop constraint where the known path ends. Positions and arc lengths are relative to an origin
(the car), which keeps the QP well scaled.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from festgp.control.speed import SpeedTarget, qss_car_from_params
from festgp.errors import TrackFileError
from festgp.mpc.problem import (
    NP,
    PFRIC,
    PKAPPA,
    PLATRED,
    PMARGIN,
    PPSI,
    PS,
    PSEND,
    PV,
    PWL,
    PWR,
    PX,
    PY,
)
from festgp.track.geometry import Track
from festgp.track.qss import QSSCar
from festgp.track.raceline import racing_line

UNLIMITED_M = 1.0e4
"""s_end - s of a path that does not end within reach (a known closed track)."""


def controller_path(track: Track, config) -> tuple[Track, str]:
    """The path an MPC with ``config`` (:class:`festgp.mpc.config.MPCConfig`) follows on a known
    ``track`` and a note saying which: with ``reference.path: racing-line`` (and no mapping lap)
    the minimum-curvature line at the configured margins, else (or where no line can be shaped,
    with a warning) the centre line."""
    ref = config.reference
    if ref.path != "racing-line" or config.mapping.enabled:
        return track, "centre line"
    try:
        line = racing_line(track, ref.racing_line_margin_m, ref.racing_line_outside_margin_m)
    except (ValueError, RuntimeError, TrackFileError) as exc:
        note = f"centre line (no racing line: {exc})"
        warnings.warn(f"MPC follows the {note}", stacklevel=3)
        return track, note
    return line, "racing line"


def target_car(params, config) -> QSSCar:
    """The QSS car of the MPC's target speed: ``params``' grip times ``reference.grip_caution``,
    braking and driving within ``constraints.accel_min_mps2`` / ``accel_max_mps2`` (on grip alone
    the profile would brake and drive harder than the bounds allow, and the MPC would come into
    the corners too fast), on the configured g-g ellipse."""
    c = config.constraints
    car = qss_car_from_params(
        params, max_brake_decel_mps2=-c.accel_min_mps2, max_drive_accel_mps2=c.accel_max_mps2
    )
    return dataclasses.replace(
        car, mu=car.mu * config.reference.grip_caution, gg_ellipse=config.reference.gg_ellipse
    )


def speed_target(track: Track, car: QSSCar, config, v_max_mps: float, grip=None) -> SpeedTarget:
    """The MPC's target-speed profile on ``track`` for the QSS ``car`` (:func:`target_car`) at
    ``reference.speed_caution`` of ``config``, on the road of a grip map if given
    (:class:`festgp.mpc.grip.GripMap`: mu scaled by its factor along the track)."""
    mu_scale = None if grip is None else grip.factor(track.s)
    return SpeedTarget.build(
        track,
        car,
        caution=config.reference.speed_caution,
        v_max_mps=v_max_mps,
        mu_scale=mu_scale,
    )


def target_speeds(speed: SpeedTarget, config, s_abs) -> np.ndarray:
    """Target speed at the absolute arc lengths ``s_abs``: the profile ``speed``, or on a
    mapping lap (``config.mapping``) its constant target speed."""
    if config.mapping.enabled:
        return np.full(len(s_abs), config.mapping.target_speed_mps)
    return speed.profile(s_abs)


def known_path_end(track: Track, s_car: float, mapping_horizon_m: float | None) -> float:
    """Absolute arc length where the path the car knows ends (inf: it does not end)."""
    end = np.inf if track.closed else float(track.length)
    if mapping_horizon_m is not None:
        end = min(end, s_car + mapping_horizon_m)
    return end


def stage_parameters(
    track: Track,
    s_abs,
    v_target,
    *,
    origin_xy,
    s_origin: float,
    s_end_abs: float = np.inf,
) -> np.ndarray:
    """(N, NP) array of p_k at the absolute arc lengths ``s_abs`` (:mod:`festgp.mpc.problem`)."""
    s_abs = np.asarray(s_abs, dtype=float)
    s_known = np.minimum(s_abs, s_end_abs) if np.isfinite(s_end_abs) else s_abs
    smp = track.interpolate(s_known)
    beyond = s_abs - s_known
    xy = np.asarray(smp.xy, dtype=float).reshape(-1, 2) - np.asarray(origin_xy, dtype=float)
    psi = np.asarray(smp.psi, dtype=float).reshape(-1)
    p = np.empty((len(s_abs), NP))
    p[:, PX] = xy[:, 0] + beyond * np.cos(psi)
    p[:, PY] = xy[:, 1] + beyond * np.sin(psi)
    p[:, PPSI] = psi
    p[:, PKAPPA] = np.where(beyond > 0.0, 0.0, np.asarray(smp.kappa).reshape(-1))
    p[:, PS] = s_abs - s_origin
    p[:, PWL] = np.asarray(smp.width_left).reshape(-1)
    p[:, PWR] = np.asarray(smp.width_right).reshape(-1)
    p[:, PV] = v_target
    p[:, PSEND] = (s_end_abs - s_origin) if np.isfinite(s_end_abs) else UNLIMITED_M
    p[:, PMARGIN] = 0.0  # no tightening unless festgp.mpc.uncertainty sets it
    p[:, PLATRED] = 0.0
    p[:, PFRIC] = 1.0
    return p
