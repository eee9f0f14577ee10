"""Offline body-velocity smoother: SLAM velocity fused with the IMU over a whole log (RTS).

Learning from logs differences consecutive velocity samples. Raw SLAM velocities are noisy and
arrive at a low rate, and that noise sits in both a GP's targets and its v_y input. Offline the
whole log is known, so a fixed-interval smoother can use every sample before and after each row,
and it gives a velocity on every grid row instead of every SLAM sample.

Model: the planar kinematics of a rigid body in body axes, no vehicle model (so the smoothed
velocities hold nothing of the physics a fit or a GP is later compared with)::

    v_x' = a_x + r v_y - b_x,   v_y' = a_y - r v_x - b_y,   b_x' = b_y' = 0 (+ a slow walk)

with a_x, a_y, r the IMU's body accelerations and yaw rate (inputs, held over each grid step) and
b the accelerometer biases (states). Over a step dt with r held the transition is exact:
v(t+dt) = R(-r dt) v(t) + S(r, dt) (a - b), with R the rotation by -r dt and
S = int_0^dt R(-r s) ds. Measurements: SLAM (v_x, v_y) on the rows where a fresh sample arrived,
moved from its stamp to the row time by its age with the IMU rates.

Kalman filter forward, Rauch-Tung-Striebel smoother backward (Rauch, Tung and Striebel,
AIAA J. 3(8), 1965; Sarkka, *Bayesian Filtering and Smoothing*, 2013, eqs. 4.20-4.21, 8.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from festgp.errors import FestgpError
from festgp.logs import topics as T
from festgp.logs.dataset import load_dataset


@dataclass(frozen=True)
class SmootherConfig:
    """Noise model (1 sigma). ``velocity_noise_mps``: SLAM body velocity; ``accel_noise_mps2``:
    one accelerometer sample (held over a grid step); ``yaw_rate_noise_radps``: one gyro sample;
    ``bias_walk_mps2_per_sqrt_s``: drift of the accelerometer bias; ``initial_*``: prior of the
    first row. Defaults: the FEST18 sensor set (``data/plants/fest18_real.yaml``)."""

    velocity_noise_mps: float = 0.05
    accel_noise_mps2: float = 0.15
    yaw_rate_noise_radps: float = 0.005
    bias_walk_mps2_per_sqrt_s: float = 0.002
    initial_velocity_std_mps: float = 1.0
    initial_bias_std_mps2: float = 0.5

    def __post_init__(self):
        for name, v in vars(self).items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"SmootherConfig.{name} must be finite and > 0, got {v}")


@dataclass(frozen=True)
class SmoothedVelocity:
    """Smoothed body velocity per grid row: ``v`` (N, 2) v_x, v_y (m/s), ``std`` (N, 2) their
    posterior standard deviation, ``bias`` (N, 2) the accelerometer biases (m/s^2), and how many
    SLAM samples were fused (``n_updates``) and how many grid steps had no usable IMU sample
    (``n_imu_missing``: predicted with zero acceleration and a wide process noise)."""

    v: np.ndarray
    std: np.ndarray
    bias: np.ndarray
    n_updates: int
    n_imu_missing: int


def _rotation_terms(r, dt):
    """cos, sin of r dt and the two entries of S = int_0^dt R(-r s) ds (both smooth at r = 0):
    S = [[c1, s1], [-s1, c1]] with c1 = sin(r dt) / r and s1 = (1 - cos(r dt)) / r."""
    th = r * dt
    c1 = dt * np.sinc(th / np.pi)
    s1 = dt * 0.5 * th * np.sinc(th / (2 * np.pi)) ** 2
    return np.cos(th), np.sin(th), c1, s1


def smooth_body_velocity(
    t_s,
    slam_v,
    fresh,
    imu_a,
    imu_r,
    age_s=None,
    config: SmootherConfig | None = None,
) -> SmoothedVelocity:
    """Fixed-interval smoothing of (v_x, v_y) on a grid (module docstring).

    ``t_s`` (N,) increasing grid times; ``slam_v`` (N, >=2) SLAM v_x, v_y held on the grid;
    ``fresh`` (N,) bool, rows where a new SLAM sample arrived; ``imu_a`` (N, 2) IMU a_x, a_y and
    ``imu_r`` (N,) yaw rate held on the grid; ``age_s`` (N,) the SLAM sample's age at each row
    (default 0). Non-finite samples are skipped (no update / a blind prediction).

    Raises:
        FestgpError: mismatched shapes, non-increasing times or no finite SLAM sample.
    """
    cfg = config or SmootherConfig()
    t = np.asarray(t_s, float)
    z_all = np.asarray(slam_v, float)[:, :2]
    a_all, r_all = np.asarray(imu_a, float)[:, :2], np.asarray(imu_r, float)
    fresh = np.asarray(fresh, bool)
    n = len(t)
    age = np.zeros(n) if age_s is None else np.nan_to_num(np.asarray(age_s, float))
    if not (len(z_all) == len(a_all) == len(r_all) == len(fresh) == len(age) == n) or n < 2:
        raise FestgpError(
            f"smoother needs >= 2 aligned rows: t {n}, slam {len(z_all)}, imu_a {len(a_all)}, "
            f"imu_r {len(r_all)}, fresh {len(fresh)}, age {len(age)}"
        )
    dts = np.diff(t)
    if not np.all(dts > 0):
        raise FestgpError("smoother needs strictly increasing grid times")
    use = fresh & np.all(np.isfinite(z_all), axis=1)
    if not use.any():
        raise FestgpError("smoother: the log has no finite SLAM velocity sample")

    imu_ok = np.all(np.isfinite(a_all), axis=1) & np.isfinite(r_all)
    a_in, r_in = np.where(imu_ok[:, None], a_all, 0.0), np.where(imu_ok, r_all, 0.0)
    # Measurements moved from their stamp to the row time: z + age (a - r x z) (bias neglected).
    zr = np.column_stack([z_all[:, 1], -z_all[:, 0]])  # (v_y, -v_x): the rotation rate term
    z_row = z_all + age[:, None] * (a_in + r_in[:, None] * zr)

    # Transition matrices of every step at once (inputs of row k held over [t_k, t_k+1]).
    cth, sth, c1, s1 = _rotation_terms(r_in[:-1], dts)
    F = np.zeros((n - 1, 4, 4))
    F[:, 0, 0], F[:, 0, 1], F[:, 1, 0], F[:, 1, 1] = cth, sth, -sth, cth
    F[:, 0, 2], F[:, 0, 3], F[:, 1, 2], F[:, 1, 3] = -c1, -s1, s1, -c1
    F[:, 2, 2] = F[:, 3, 3] = 1.0
    ax, ay = a_in[:-1, 0], a_in[:-1, 1]
    b = np.zeros((n - 1, 4))
    b[:, 0], b[:, 1] = c1 * ax + s1 * ay, -s1 * ax + c1 * ay
    speed = np.hypot(*np.nan_to_num(z_all[:-1]).T)
    q_v = (cfg.accel_noise_mps2 * dts) ** 2 + (cfg.yaw_rate_noise_radps * speed * dts) ** 2
    q_v = np.where(imu_ok[:-1], q_v, (10.0 * dts) ** 2)  # no IMU: a blind, wide prediction
    q_b = cfg.bias_walk_mps2_per_sqrt_s**2 * dts
    R = cfg.velocity_noise_mps**2 * np.eye(2)
    H = np.eye(2, 4)

    xf, Pf = np.zeros((n, 4)), np.zeros((n, 4, 4))
    xp, Pp = np.zeros((n, 4)), np.zeros((n, 4, 4))
    x = np.zeros(4)
    x[:2] = z_row[np.argmax(use)]
    P = np.diag([cfg.initial_velocity_std_mps**2] * 2 + [cfg.initial_bias_std_mps2**2] * 2)
    for k in range(n):
        if k > 0:
            x = F[k - 1] @ x + b[k - 1]
            P = F[k - 1] @ P @ F[k - 1].T
            P[0, 0] += q_v[k - 1]
            P[1, 1] += q_v[k - 1]
            P[2, 2] += q_b[k - 1]
            P[3, 3] += q_b[k - 1]
        xp[k], Pp[k] = x, P
        if use[k]:
            S = P[:2, :2] + R
            K = np.linalg.solve(S, P[:2, :]).T  # P H' S^-1 (S symmetric)
            x = x + K @ (z_row[k] - x[:2])
            P = P - K @ H @ P
            P = 0.5 * (P + P.T)
        xf[k], Pf[k] = x, P
    xs, Ps = xf.copy(), Pf.copy()
    for k in range(n - 2, -1, -1):
        G = np.linalg.solve(Pp[k + 1], F[k] @ Pf[k]).T  # Pf F' Pp^-1 (Pp symmetric)
        xs[k] = xf[k] + G @ (xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + G @ (Ps[k + 1] - Pp[k + 1]) @ G.T
    std = np.sqrt(np.maximum(np.stack([Ps[:, 0, 0], Ps[:, 1, 1]], axis=1), 0.0))
    return SmoothedVelocity(
        v=xs[:, :2],
        std=std,
        bias=xs[:, 2:],
        n_updates=int(use.sum()),
        n_imu_missing=int((~imu_ok).sum()),
    )


def smooth_dataset(ds, config: SmootherConfig | None = None) -> SmoothedVelocity:
    """:func:`smooth_body_velocity` on a :class:`~festgp.logs.LogDataset` (needs ``/slam/odom``
    and ``/imu/data``): fresh SLAM rows are those whose sample is younger than one grid period."""
    if ds.slam_v is None or ds.imu_a is None or ds.imu_r is None:
        raise FestgpError(f"{ds.path}: smoothing needs {T.SLAM_ODOM} and {T.IMU}")
    age = np.asarray(ds.age[T.SLAM_ODOM], float)
    fresh = ds.fresh(T.SLAM_ODOM)
    return smooth_body_velocity(ds.t, ds.slam_v, fresh, ds.imu_a, ds.imu_r, age, config)


def smooth_log(
    ds, rate_hz: float = 100.0, config: SmootherConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed (v_x, v_y) (N, 2) and their standard deviation (N, 2) on the grid of
    :class:`~festgp.logs.LogDataset` ``ds``.

    The smoother runs at ``rate_hz`` (default the IMU's rate: accelerations held over coarser
    steps add error): the log at ``ds.path`` is re-read at that rate (through the log map it was
    read with) and the result interpolated onto ``ds.t``. A dataset already at
    ``rate_hz`` or above, or one not read from a bag, is smoothed on its own grid."""
    src = ds
    path = str(getattr(ds, "path", ""))
    if ds.rate_hz < rate_hz and path and not path.endswith(".npz"):
        try:
            src = load_dataset(path, rate_hz, logmap=getattr(ds, "logmap", None))
        except (OSError, FestgpError):  # not a bag any more: smooth the grid we have
            src = ds
    s = smooth_dataset(src, config)
    if src is ds:
        return s.v, s.std
    interp = [np.interp(ds.t, src.t, s.v[:, i]) for i in range(2)]
    std = [np.interp(ds.t, src.t, s.std[:, i]) for i in range(2)]
    return np.column_stack(interp), np.column_stack(std)
