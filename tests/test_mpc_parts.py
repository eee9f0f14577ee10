"""The small modules the MPC controller composes: progress, warm start, fallbacks, the delay's
command choice, the calibration's send path and the status names (no solver involved)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from festgp.control.base import StateEstimate
from festgp.mpc.calibration import SteeringOffsetEstimator
from festgp.mpc.config import Calibration, Delay
from festgp.mpc.delay import plan_command
from festgp.mpc.fallbacks import (
    FallbackPolicy,
    brake_command,
    estimate_fault,
    plan_sane,
)
from festgp.mpc.problem import IA, IDD, IDELTA, IPSI, IS, IVS, IVX, IVY, IX, IY, NW, NZ
from festgp.mpc.progress import project_progress
from festgp.mpc.status import Event, Fallback, Fault
from festgp.mpc.warm_start import shift_plan, unwrap_to


def _estimate(track, s: float, lateral_m: float = 0.0, vx: float = 10.0, **kw) -> StateEstimate:
    smp = track.interpolate(s)
    psi = float(np.asarray(smp.psi).reshape(-1)[0])
    xy = np.asarray(smp.xy, dtype=float).reshape(2)
    xy = xy + lateral_m * np.array([-math.sin(psi), math.cos(psi)])
    fields = dict(
        time_s=1.0,
        pose_time_s=0.9,
        x_m=float(xy[0]),
        y_m=float(xy[1]),
        yaw_rad=psi,
        vx_mps=vx,
        vy_mps=0.0,
        yaw_rate_radps=0.0,
        delta_meas_rad=0.0,
        delta_cmd_rad=0.0,
    )
    fields.update(kw)
    return StateEstimate(**fields)


def test_progress_is_continuous_over_laps(track):
    assert track.closed
    xy = np.asarray(track.interpolate(0.3).xy, dtype=float).reshape(2)
    assert project_progress(track, xy, None) == pytest.approx(0.3, abs=0.05)
    # just past the line on the third lap, coming from the end of the second
    s = project_progress(track, xy, 2.0 * track.length - 0.5)
    assert s == pytest.approx(2.0 * track.length + 0.3, abs=0.05)
    xy_end = np.asarray(track.interpolate(track.length - 1.0).xy, dtype=float).reshape(2)
    # a metre behind the line, seen just after it: back on the lap before, not a lap ahead
    assert project_progress(track, xy_end, track.length + 0.2) == pytest.approx(
        track.length - 1.0, abs=0.05
    )


def test_unwrap_to_takes_the_nearest_turn():
    assert unwrap_to(0.1, 4.0 * math.pi) == pytest.approx(0.1 + 4.0 * math.pi)
    assert unwrap_to(3.0, -3.0) == pytest.approx(3.0 - 2.0 * math.pi)
    assert unwrap_to(0.5, 0.4) == 0.5


def test_the_shifted_plan_drops_a_stage_and_extrapolates_the_last():
    n, dt = 6, 0.05
    z = np.zeros((n + 1, NZ))
    z[:, IVX] = 10.0
    z[:, IX] = 10.0 * dt * np.arange(n + 1)
    z[:, IS] = z[:, IX]
    z[:, IPSI] = 0.5 * math.pi  # heading +y at the end: X stays, Y grows
    w = np.zeros((n, NW))
    w[:, IVS] = 10.0
    w[:, IA] = np.arange(n)
    z0, w0 = z.copy(), w.copy()
    zs, ws = shift_plan(z, w, dt)
    np.testing.assert_array_equal(zs[:-1], z[1:])
    np.testing.assert_array_equal(ws[:-1], w[1:])
    assert ws[-1, IA] == w[-1, IA]
    assert zs[-1, IX] == pytest.approx(z[-1, IX], abs=1e-12)
    assert zs[-1, IY] == pytest.approx(z[-1, IY] + dt * 10.0)
    assert zs[-1, IS] == pytest.approx(z[-1, IS] + dt * 10.0)
    np.testing.assert_array_equal(z, z0)  # the plan itself is left as it was
    np.testing.assert_array_equal(w, w0)


def test_a_shift_by_part_of_a_stage_moves_the_plan_by_that_time():
    n, dt, f, v = 6, 0.05, 0.4, 10.0  # 50 Hz on 50 ms stages: 0.4 of a stage per step
    t = dt * np.arange(n + 1)
    z = np.zeros((n + 1, NZ))
    z[:, IVX] = v
    z[:, IX], z[:, IS] = v * t, v * t  # heading +x at constant speed
    w = np.zeros((n, NW))
    w[:, IVS] = v
    w[:, IA] = np.arange(n)
    zs, ws = shift_plan(z, w, dt, f)
    np.testing.assert_allclose(zs[:, IX], v * (t + f * dt), atol=1e-12)  # last one extrapolated
    np.testing.assert_allclose(zs[:, IS], v * (t + f * dt), atol=1e-12)
    np.testing.assert_allclose(ws[:-1, IA], np.arange(n - 1) + f)  # each new stage's share
    assert ws[-1, IA] == w[-1, IA]
    whole = shift_plan(z, w, dt)  # fraction 1: the one-stage shift, bit for bit
    for a, b in zip(shift_plan(z, w, dt, 1.0), whole, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="fraction"):
        shift_plan(z, w, dt, 0.0)


def test_an_estimate_is_refused_when_not_finite_or_stale(track):
    ok = _estimate(track, 10.0)
    assert estimate_fault(ok, 0.5) is None
    nan = dataclasses.replace(ok, vy_mps=math.nan)
    assert estimate_fault(nan, 0.5) == "non-finite state estimate"
    assert estimate_fault(dataclasses.replace(ok, pose_time_s=math.nan), 0.5) is (
        Fault.NONFINITE_ESTIMATE
    )
    stale = dataclasses.replace(ok, pose_time_s=0.4)
    assert estimate_fault(stale, 0.5) == "stale pose (600 ms old)"
    future = dataclasses.replace(ok, pose_time_s=1.01)
    assert estimate_fault(future, 0.5).startswith(Fault.STALE_POSE)


def test_a_plan_outside_the_models_range_is_not_sane():
    z, w = np.zeros((11, NZ)), np.zeros((10, NW))
    z[:, IVX] = 10.0
    assert plan_sane(z, w, lateral_max=1.0, v_max_mps=20.0, max_slack=0.5)
    for col, value in ((IVY, 3.5), (IVX, -1.0), (IVX, 25.0)):
        bad = z.copy()
        bad[5:, col] = value
        assert not plan_sane(bad, w, lateral_max=1.0, v_max_mps=20.0, max_slack=0.5)
    slack = w.copy()
    slack[3, 4] = 0.6
    assert not plan_sane(z, slack, lateral_max=1.0, v_max_mps=20.0, max_slack=0.5)


def test_the_fallback_policy_shifts_a_few_times_then_brakes():
    policy = FallbackPolicy(max_shift=2)
    assert [policy.failed(True) for _ in range(3)] == [Fallback.SHIFT] * 2 + [Fallback.BRAKE]
    policy.succeeded()
    assert policy.failed(True) is Fallback.SHIFT
    assert policy.failed(False) is Fallback.BRAKE  # no plan to shift
    assert (Fallback.SHIFT.level, Fallback.BRAKE.level) == (1.0, 2.0)
    assert Event(Fallback.BRAKE.value) is Event.FALLBACK_BRAKE
    assert str(Event.FALLBACK_SHIFT) == "fallback_shift" and Event.failed("x") == "failed: x"


def test_the_brake_fallback_brakes_and_steers_back_to_the_path(params, track):
    ch = params.chassis
    args = (float(ch.lr_m), float(ch.wheelbase_m), 20.0, 6.0)
    s = 5.0
    if abs(float(np.asarray(track.interpolate(s).kappa).reshape(-1)[0])) > 0.02:
        pytest.skip("the start of this layout is not straight")
    a, rate = brake_command(_estimate(track, s, lateral_m=1.0), track, *args)
    assert a == -6.0 and rate < 0.0  # left of the path: steer right
    a, rate = brake_command(_estimate(track, s, lateral_m=-1.0), track, *args)
    assert rate > 0.0
    a, _ = brake_command(_estimate(track, s, vx=0.05), track, *args)
    assert a == 0.0  # standing: hold
    a, rate = brake_command(_estimate(track, s, x_m=math.nan), track, *args)
    assert a == -6.0 and rate == 0.0


def test_the_command_is_the_plans_first_or_nth():
    n = 8
    z, w = np.zeros((n + 1, NZ)), np.zeros((n, NW))
    w[:, IA] = np.arange(n)
    w[:, IDD] = -np.arange(n)
    z[:, IDELTA] = 0.01 * np.arange(n + 1)
    assert plan_command(z, w, 0.0, Delay(mode="predict"), 20.0) == (0.0, 0.0)
    a, rate = plan_command(z, w, 0.01, Delay(mode="nth-command", command_index=3), 20.0)
    assert a == 3.0 and rate == pytest.approx((0.04 - 0.01) * 20.0)


def test_the_calibration_sends_the_angle_that_turns_the_wheels_as_the_model(params):
    fixed = SteeringOffsetEstimator(
        params, Calibration(mode="fixed", gain=0.95, offset_deg=0.4), 0.2
    )
    rate, delta_model = fixed.send(1.0, 0.0, 0.02, 0.0, 20.0, 0.4, (-1.0, 1.0))
    assert delta_model == pytest.approx(0.02, abs=1e-12)  # reached within one period
    g, b = fixed.active
    wheels = 0.02 * float(params.steering.gain) + float(params.steering.offset_rad)
    assert g * (rate / 20.0) + b == pytest.approx(wheels, abs=1e-9)  # the model's wheel angle
    assert fixed.sent[-1] == (1.0, pytest.approx(rate / 20.0))
    limited, _ = fixed.send(1.05, 0.0, 0.3, 0.0, 20.0, 0.4, (-1.0, 1.0))
    assert limited == 1.0  # the rate bound holds
    off = SteeringOffsetEstimator(params, Calibration(mode="off"), 0.2)
    assert off.send(1.0, 0.3, 0.02, 0.5, 20.0, 0.4, (-1.0, 1.0)) == (0.3, 0.02)
    est = StateEstimate(1.0, 0.9, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.01)
    assert off.observe(est) is est
    assert fixed.observe(est).delta_cmd_rad == pytest.approx(fixed.to_model(0.01))
