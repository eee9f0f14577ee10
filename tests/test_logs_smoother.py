"""The offline SLAM + IMU velocity smoother (festgp.logs.smoother) on a known trajectory."""

import numpy as np
import pytest

from festgp.errors import FestgpError
from festgp.logs.smoother import SmootherConfig, smooth_body_velocity

RATE_HZ = 100.0
BIAS = np.array([0.05, -0.08])  # accelerometer biases, m/s^2


def _run(seed=0, n=3000, slam_every=10):
    """A weaving, accelerating run: exact body velocity v(t), yaw rate r(t); IMU a = v' - Omega v
    + bias + noise at 100 Hz, SLAM v + 0.05 m/s noise at 10 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ
    vx = 10.0 + 3.0 * np.sin(0.3 * t)
    vy = 0.4 * np.sin(1.1 * t) + 0.2 * np.sin(2.3 * t + 1.0)
    r = 0.8 * np.sin(0.7 * t)
    dvx = 0.9 * np.cos(0.3 * t)
    dvy = 0.44 * np.cos(1.1 * t) + 0.46 * np.cos(2.3 * t + 1.0)
    # body-frame kinematics: v_x' = a_x + r v_y, v_y' = a_y - r v_x
    a = np.column_stack([dvx - r * vy, dvy + r * vx]) + BIAS + rng.normal(0, 0.15, (n, 2))
    fresh = np.arange(n) % slam_every == 0
    held = (np.arange(n) // slam_every) * slam_every
    slam = np.column_stack([vx, vy])[held] + rng.normal(0, 0.05, (n, 2))[held]
    imu_r = r + rng.normal(0, 0.005, n)
    return t, np.column_stack([vx, vy]), slam, fresh, a, imu_r


def test_smoother_beats_raw_slam_and_finds_the_bias():
    t, v, slam, fresh, a, r = _run()
    s = smooth_body_velocity(t, slam, fresh, a, r)
    body = slice(200, -200)  # away from the ends, where only one side's data exists
    err = s.v[body] - v[body]
    raw = slam[fresh] - v[fresh]
    rmse, rmse_raw = np.sqrt(np.mean(err**2, axis=0)), np.sqrt(np.mean(raw**2, axis=0))
    assert np.all(rmse < 0.4 * rmse_raw), (rmse, rmse_raw)
    assert np.all(np.abs(s.bias[len(t) // 2] - BIAS) < 0.03)
    # the posterior standard deviation is the right size (within a factor of two)
    assert np.all(0.5 < np.median(s.std[body], axis=0) / rmse) and np.all(
        np.median(s.std[body], axis=0) / rmse < 2.0
    )
    assert s.n_updates == fresh.sum() and s.n_imu_missing == 0


def test_stamped_samples_are_moved_by_their_age():
    """SLAM delivered 30 ms after its stamp: given the ages, the estimate is not shifted."""
    t, v, _, fresh, a, r = _run(seed=1)
    lag = 3  # rows
    held_at = np.maximum((np.arange(len(t)) // 10) * 10 - lag, 0)  # row each sample is valid at
    slam = v[held_at] + np.random.default_rng(2).normal(0, 0.05, (len(t), 2))[held_at]
    age = (np.arange(len(t)) - held_at) / RATE_HZ
    cfg = SmootherConfig()
    with_age = smooth_body_velocity(t, slam, fresh, a, r, age, cfg)
    without = smooth_body_velocity(t, slam, fresh, a, r, None, cfg)
    body = slice(200, -200)
    e_age = np.sqrt(np.mean((with_age.v[body] - v[body]) ** 2))
    e_none = np.sqrt(np.mean((without.v[body] - v[body]) ** 2))
    assert e_age < 0.8 * e_none


def test_missing_samples_and_bad_input():
    t, v, slam, fresh, a, r = _run(seed=3, n=1500)
    a = a.copy()
    a[700:720] = np.nan  # an IMU dropout: predicted blind, counted
    slam = slam.copy()
    slam[400:500] = np.nan  # a SLAM dropout: no update
    s = smooth_body_velocity(t, slam, fresh, a, r)
    assert s.n_imu_missing == 20 and np.all(np.isfinite(s.v))
    assert np.sqrt(np.mean((s.v[100:-100] - v[100:-100]) ** 2)) < 0.05
    with pytest.raises(FestgpError, match="no finite SLAM"):
        smooth_body_velocity(t, np.full_like(slam, np.nan), fresh, a, r)
    with pytest.raises(FestgpError, match="aligned rows"):
        smooth_body_velocity(t[:-1], slam, fresh, a, r)
    with pytest.raises(FestgpError, match="increasing"):
        smooth_body_velocity(t[::-1], slam, fresh, a, r)
    with pytest.raises(ValueError, match="velocity_noise_mps"):
        SmootherConfig(velocity_noise_mps=0.0)
