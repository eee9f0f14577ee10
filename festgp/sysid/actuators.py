"""Actuator delays from logs: a first-order-plus-dead-time fit of a measurement to its command.

Model (the FOPDT model of process control; Seborg, Edgar and Mellichamp, *Process Dynamics and
Control*, 5.1-5.3): y(t) = g x(t) + b with tau x'(t) = u(t - d) - x(t), u the command held from
the time it was issued. Steering: u the commanded bicycle angle, y the angle the rack
potentiometer measures (both through the nominal Ackermann table); where no rack is logged, the
yaw response: u = v_x delta_cmd / (L + K v_x^2) (the steady-state yaw rate of the linear bicycle,
K the understeer gradient) and y the IMU yaw rate, so the lag then includes the car's own yaw lag.
Drivetrain: u = a_cmd + F_drag / m (the force the ECU requests, per unit mass), y = a_x + F_drag /
m + a_y (l_r / L) sin(delta) (the IMU's a_x plus drag and the front side force's share along the
body x axis, the steady-state front axle share of m a_y: the tyres' drive force).

Least squares in output error: for every (d, tau) the command is shifted and filtered exactly on a
fine grid (step ``fine_dt_s``; the filter's exact discretisation), sampled at the times the
measurements were taken (their ages), and g, b are fitted linearly; the loss is the residual sum of
squares. A grid over d and log tau, then a local (Nelder-Mead) refinement. Uncertainty: the
curvature of the loss, from a quadratic fitted to it around the optimum,
cov = 2 s^2 H^-1 with s^2 = RSS / (N_eff - 4), N_eff = N (1 - rho) / (1 + rho) for residuals of
lag-one autocorrelation rho. A parameter whose standard deviation exceeds ``max_sigma_s``, an
indefinite curvature, or a command that hardly moves leaves the prior in place, "not identified";
the standard deviation reported is at least ``min_sigma_s``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.signal import lfilter

from festgp.physics.dynamic import understeer_gradient
from festgp.physics.params import VehicleParams
from festgp.sysid.channels import LimitChannels
from festgp.sysid.identification import Estimate, prior_estimate


@dataclass(frozen=True)
class ActuatorOptions:
    """Search ranges and identifiability thresholds of the FOPDT fits (SI units)."""

    max_dead_time_s: float = 0.5
    dead_time_step_s: float = 0.02
    time_constant_range_s: tuple[float, float] = (0.002, 0.5)
    time_constants: int = 12
    fine_dt_s: float = 0.001
    max_sigma_s: float = 0.02
    """A dead time or time constant less certain than this is not identified."""
    min_sigma_s: float = 0.002
    """Floor on the reported standard deviation: the timing of the logged stamps and the FOPDT
    model's own error (a rate limit, a table), which the residuals do not show."""
    min_command_std: float = 1e-3
    """Command variation (its unit: rad, m/s^2) below which the logs do not excite the actuator."""
    min_speed_mps: float = 5.0
    """Yaw-response fit: rows slower than this are left out (kinematic, no tyre lag)."""
    max_duration_s: float = 120.0
    """Log time used at most (the first runs of usable rows up to it): the fit's cost."""


@dataclass(frozen=True)
class Series:
    """One contiguous command/measurement pair: command values from ``u_t`` (issue times, s),
    measurements ``y`` taken at ``y_t`` (s), weight 0 where a row is not to count."""

    u_t: np.ndarray
    u: np.ndarray
    y_t: np.ndarray
    y: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class FopdtFit:
    """The fitted dead time and time constant (s) with their standard deviations, the gain and
    offset, the loss and whether the fit excites the actuator (``reason`` empty) or not."""

    dead_time_s: float
    time_constant_s: float
    sigma_dead_time_s: float
    sigma_time_constant_s: float
    gain: float
    offset: float
    rss: float
    n: int
    reason: str = ""


def _sample_times(ch: LimitChannels, age) -> np.ndarray:
    return ch.t if age is None else ch.t - np.nan_to_num(np.asarray(age, float))


def _series(ch: LimitChannels, u, y, y_age, keep) -> Series:
    return Series(
        _sample_times(ch, ch.cmd_age_s), np.asarray(u, float), _sample_times(ch, y_age),
        np.asarray(y, float), keep.astype(float),
    )  # fmt: skip


def fopdt_response(s: Series, d: float, tau: float, fine_dt: float) -> np.ndarray:
    """Unit-gain FOPDT response (dead time ``d``, time constant ``tau``, s) to the held command,
    at the measurement times: exact for the held input on a grid of ``fine_dt`` (s)."""
    t0 = min(s.u_t[0], s.y_t[0]) - d
    grid = np.arange(t0, s.y_t[-1] + fine_dt, fine_dt)
    idx = np.clip(np.searchsorted(s.u_t, grid - d, side="right") - 1, 0, len(s.u) - 1)
    x = s.u[idx]
    a = math.exp(-fine_dt / max(tau, 1e-9))
    y, _ = lfilter([1.0 - a], [1.0, -a], x, zi=[a * x[0]])
    return np.interp(s.y_t, grid, y)


def _rss(series: Sequence[Series], d: float, tau: float, fine_dt: float, fit_gain: bool):
    """(RSS, gain, offset, residuals per series) with g, b by linear least squares."""
    cols = [fopdt_response(s, d, tau, fine_dt) for s in series]
    w = np.concatenate([s.weight for s in series])
    yhat, y = np.concatenate(cols), np.concatenate([s.y for s in series])
    if fit_gain:
        a = np.column_stack([yhat, np.ones_like(yhat)]) * w[:, None]
        (g, b), *_ = np.linalg.lstsq(a, y * w, rcond=None)
    else:
        g, b = 1.0, 0.0
    res = (g * yhat + b - y) * w
    return float(res @ res), float(g), float(b), res


def _curvature_cov(f, theta, steps):
    """Covariance factor H^-1 from a quadratic fitted to f on a 5 x 5 grid around theta."""
    pts, vals = [], []
    for i in (-2, -1, 0, 1, 2):
        for j in (-2, -1, 0, 1, 2):
            p = theta + np.array([i * steps[0], j * steps[1]])
            pts.append(p - theta)
            vals.append(f(p))
    x = np.asarray(pts)
    a = np.column_stack(
        [np.ones(len(x)), x[:, 0], x[:, 1], x[:, 0] ** 2, x[:, 0] * x[:, 1], x[:, 1] ** 2]
    )
    c, *_ = np.linalg.lstsq(a, np.asarray(vals), rcond=None)
    h = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    if not (np.all(np.isfinite(h)) and np.all(np.linalg.eigvalsh(h) > 0)):
        return None
    return np.linalg.inv(h)


def fit_fopdt(
    series: Sequence[Series], options: ActuatorOptions | None = None, *, fit_gain: bool = True
) -> FopdtFit:
    """Least-squares dead time and time constant of ``series`` (module docstring)."""
    o = options or ActuatorOptions()
    kept, total = [], 0.0
    for s in series:
        if len(s.u) > 1 and s.weight.sum() > 4 and total < o.max_duration_s:
            kept.append(s)
            total += float(s.y_t[-1] - s.y_t[0])
    series = kept
    n = int(sum(s.weight.sum() for s in series))
    if not series or n < 20:
        return FopdtFit(0, 0, math.inf, math.inf, 1, 0, math.nan, n, "too few samples")
    spread = float(np.sqrt(np.mean([np.var(s.u) for s in series])))
    if spread < o.min_command_std:
        return FopdtFit(0, 0, math.inf, math.inf, 1, 0, math.nan, n, "the command hardly moved")
    dts = np.arange(0.0, o.max_dead_time_s + 1e-9, o.dead_time_step_s)
    lo, hi = o.time_constant_range_s
    taus = np.geomspace(lo, hi, o.time_constants)
    grid = np.array([[_rss(series, d, t, o.fine_dt_s, fit_gain)[0] for t in taus] for d in dts])
    i, j = np.unravel_index(np.argmin(grid), grid.shape)

    def loss(p):
        d = float(np.clip(p[0], 0.0, o.max_dead_time_s))
        tau = float(np.exp(np.clip(p[1], math.log(lo), math.log(hi))))
        return _rss(series, d, tau, o.fine_dt_s, fit_gain)[0]

    start = np.array([dts[i], math.log(taus[j])])
    opt = minimize(
        loss,
        start,
        method="Nelder-Mead",
        options={"xatol": 2e-4, "fatol": 1e-12, "initial_simplex": _simplex(start)},
    )
    d, log_tau = float(np.clip(opt.x[0], 0.0, o.max_dead_time_s)), float(opt.x[1])
    log_tau = float(np.clip(log_tau, math.log(lo), math.log(hi)))
    tau = math.exp(log_tau)
    rss, g, b, res = _rss(series, d, tau, o.fine_dt_s, fit_gain)
    rho = float(np.corrcoef(res[:-1], res[1:])[0, 1]) if len(res) > 2 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    n_eff = max(n * (1.0 - rho) / (1.0 + rho), 5.0)
    s2 = rss / max(n_eff - 4.0, 1.0)
    # Curvature steps: a few fine-grid steps in d, about 10 % in tau (the loss is quantised at
    # the fine grid step in d).
    cov = _curvature_cov(loss, np.array([d, log_tau]), (5 * o.fine_dt_s, 0.1))
    if cov is None:
        return FopdtFit(d, tau, math.inf, math.inf, g, b, rss, n, "flat or indefinite loss")
    sig = np.sqrt(np.maximum(np.diag(2.0 * s2 * cov), 0.0))
    return FopdtFit(d, tau, float(sig[0]), float(tau * sig[1]), g, b, rss, n)


def _simplex(start):
    return np.stack([start, start + np.array([0.01, 0.0]), start + np.array([0.0, 0.2])])


def _estimates(fit: FopdtFit, prefix: str, priors, method: str, o: ActuatorOptions):
    """Dead time and time constant :class:`Estimate` of a fit (the prior where not identified)."""
    out = []
    values = (
        ("dead_time", fit.dead_time_s, fit.sigma_dead_time_s),
        ("time_constant", fit.time_constant_s, fit.sigma_time_constant_s),
    )
    for (what, value, sigma), (p_value, p_sigma) in zip(values, priors, strict=True):
        name = f"{prefix}_{what}"
        if fit.reason:
            out.append(prior_estimate(name, p_value, p_sigma, fit.reason, method))
        elif not sigma <= o.max_sigma_s:
            why = f"uncertain: sigma {sigma * 1e3:.3g} ms > {o.max_sigma_s * 1e3:g} ms"
            out.append(prior_estimate(name, p_value, p_sigma, why, method))
        else:
            out.append(Estimate(name, value, max(sigma, o.min_sigma_s), True, "", method))
    return out


def _contiguous(keep: np.ndarray):
    """(start, stop) of the runs of True in ``keep``."""
    k = np.concatenate([[False], keep, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(k))
    return list(zip(edges[::2], edges[1::2], strict=True))


def _split(ch: LimitChannels, u, y, y_age, keep) -> list[Series]:
    """The log cut into runs of usable rows (a run shorter than 1 s is dropped)."""
    out = []
    for a, b in _contiguous(keep):
        if (b - a) / ch.rate_hz < 1.0:
            continue
        sl = slice(a, b)
        part = _series(ch, u[sl], y[sl], None if y_age is None else y_age[sl], keep[sl])
        out.append(part)
    return out


def identify_steering(
    logs: Sequence[LimitChannels],
    params: VehicleParams,
    prior_dead_time_s: float,
    prior_time_constant_s: float,
    *,
    prior_sigma_s: float = 0.05,
    options: ActuatorOptions | None = None,
) -> list[Estimate]:
    """Steering dead time and time constant: the rack against the command, or, where no log has
    a rack, the yaw response (module docstring)."""
    o = options or ActuatorOptions()
    priors = ((prior_dead_time_s, prior_sigma_s), (prior_time_constant_s, prior_sigma_s))
    rack = [lg for lg in logs if lg.steer_meas_rad is not None]
    series = []
    if rack:
        method = "FOPDT fit, measured rack vs command"
        for lg in rack:
            series += _split(lg, lg.steer_cmd_rad, lg.steer_meas_rad, lg.steer_age_s, lg.mask())
        fit = fit_fopdt(series, o)
    else:
        method = "FOPDT fit, yaw response vs command (no rack logged; lag includes the car's)"
        for lg in logs:
            vx = lg.v[:, 0]
            k = np.asarray(understeer_gradient(np.maximum(vx, 1.0), params))
            wb = float(params.chassis.wheelbase_m)
            u = vx * params.steering.apply(lg.steer_cmd_rad) / (wb + k * vx**2)
            keep = lg.mask() & (vx >= o.min_speed_mps)
            series += _split(lg, u, lg.v[:, 2], lg.imu_age_s, keep)
        fit = fit_fopdt(series, o)
    return _estimates(fit, "steering", priors, method, o)


def identify_drivetrain(
    logs: Sequence[LimitChannels],
    params: VehicleParams,
    prior_dead_time_s: float = 0.0,
    prior_time_constant_s: float = 0.05,
    *,
    prior_sigma_s: float = 0.05,
    options: ActuatorOptions | None = None,
) -> list[Estimate]:
    """Drivetrain dead time and time constant: the tyres' force (IMU a_x plus drag) against the
    ECU's request (command plus drag feed-forward), per unit mass."""
    o = options or ActuatorOptions()
    priors = ((prior_dead_time_s, prior_sigma_s), (prior_time_constant_s, prior_sigma_s))
    series = []
    for lg in logs:
        drag = np.asarray(params.aero.drag_n(lg.v[:, 0])) / float(params.chassis.mass_kg)
        u = lg.accel_cmd_mps2 + drag
        y = lg.accel_meas_mps2[:, 0] + drag
        if lg.steer_meas_rad is not None:  # the front tyres' side force along the body x axis
            share = float(params.chassis.lr_m / params.chassis.wheelbase_m)
            delta = params.steering.apply(lg.steer_meas_rad)
            y = y + share * lg.accel_meas_mps2[:, 1] * np.sin(delta)
        series += _split(lg, u, y, lg.imu_age_s, lg.mask())
    fit = fit_fopdt(series, o)
    return _estimates(fit, "drivetrain", priors, "FOPDT fit, IMU a_x + drag vs request", o)
