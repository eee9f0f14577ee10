"""Baseline controllers (pure pursuit, Stanley) and the QSS speed target, without the simulator.

The closed-loop checks use a kinematic bicycle of their own (thesis 4.2), stepped at the
controllers' 20 Hz with 5 Euler substeps, integrating the commands as the runner does:
v += a dt, delta += ddelta dt.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from festgp.control.base import Command, StateEstimate
from festgp.control.baselines import (
    BASELINES,
    lookahead_point,
    pure_pursuit_curvature,
    stanley_angle,
)
from festgp.control.speed import (
    SpeedTarget,
    qss_car_from_params,
    speed_command,
    static_tyre_loads,
)
from festgp.physics.tyre import LinearTyre
from festgp.track.builtin import acceleration, festgp_trackdrive
from festgp.track.geometry import Track
from festgp.track.qss import cornering_speed_limit


@pytest.fixture(scope="module")
def trackdrive():
    return festgp_trackdrive()


@pytest.fixture(scope="module")
def straight():
    return acceleration()


def mirror(track: Track) -> Track:
    """The track reflected in the x axis: y -> -y, heading and curvature negated, widths swapped."""
    c = track.centre * np.array([1.0, -1.0])
    return Track(
        name=f"{track.name}-mirrored",
        centre=c,
        width_left=track.width_right,
        width_right=track.width_left,
        closed=track.closed,
        start_pose=(track.start_pose[0], -track.start_pose[1], -track.start_pose[2]),
        s=track.s,
        psi=-track.psi,
        kappa=-track.kappa,
        length=track.length,
    )


def estimate(x, y, yaw, v=8.0, delta=0.0, t=0.0, vy=0.0, r=0.0) -> StateEstimate:
    return StateEstimate(t, t, x, y, yaw, v, vy, r, delta, delta)


def drive(ctrl, track, params, t_max=90.0, substeps=5):
    """Kinematic-bicycle lap from the start pose; returns a dict of the logged run."""
    ch = params.chassis
    wheelbase, lr = float(ch.wheelbase_m), float(ch.lr_m)
    dt = 1.0 / ctrl.rate_hz
    h = dt / substeps
    ctrl.reset(track)
    x, y, psi = track.start_pose
    v = delta = t = dist = 0.0
    s_prev = None
    log = {"xy": [], "delta": [], "rate": [], "v": [], "info": []}
    while t < t_max and dist < track.length:
        est = estimate(x, y, psi, v, delta, t, r=v * math.tan(delta) / wheelbase)
        cmd = ctrl.step(est)
        for _ in range(substeps):
            beta = math.atan(lr * math.tan(delta) / wheelbase)
            x += h * v * math.cos(psi + beta)
            y += h * v * math.sin(psi + beta)
            psi += h * v * math.cos(beta) * math.tan(delta) / wheelbase
            v = max(v + h * cmd.accel_mps2, 0.0)
            delta += h * cmd.steer_rate_radps
        t += dt
        s, _, _ = track.project(np.array([x, y]), s_guess=s_prev)
        if s_prev is not None:
            dist += (s - s_prev + 0.5 * track.length) % track.length - 0.5 * track.length
        s_prev = s
        for key, val in (("xy", (x, y)), ("delta", delta), ("rate", cmd.steer_rate_radps)):
            log[key].append(val)
        log["v"].append(v)
        log["info"].append(cmd.info)
    log = {k: (v if k == "info" else np.array(v)) for k, v in log.items()}
    log.update(time_s=t, distance_m=dist)
    return log


# --------------------------------------------------------------------------------- QSS car
def test_qss_car_from_params(params):
    car = qss_car_from_params(params)
    fz_f, fz_r = static_tyre_loads(params)
    assert fz_f + fz_r == pytest.approx(0.5 * params.chassis.mass_kg * 9.81)
    assert fz_f > fz_r  # 55 % on the front axle
    expect_mu = min(float(params.tyre_front.friction(fz_f)), float(params.tyre_rear.friction(fz_r)))
    assert car.mu == pytest.approx(expect_mu)
    assert car.mu == pytest.approx(2.93 * 0.6)  # PDY1 * LMUY, PDY2 = 0
    lim = params.limits
    drive = lim.motor_count * lim.motor_torque_nm * lim.gear_ratio / params.chassis.wheel_radius_m
    assert car.max_drive_force_n == pytest.approx(drive)
    assert car.v_max_mps == pytest.approx(lim.top_speed_mps)
    assert car.max_power_w == pytest.approx(lim.max_power_w)
    assert car.downforce_area_m2 == pytest.approx(params.aero.downforce_area_m2)
    assert car.drag_area_m2 == pytest.approx(params.aero.drag_area_m2)
    assert car.mass_kg == pytest.approx(params.chassis.mass_kg)
    assert math.isinf(car.max_brake_decel_mps2)  # grip-limited braking
    assert qss_car_from_params(params, mu=1.2).mu == 1.2


def test_qss_car_linear_tyre_needs_mu(params):
    lin = LinearTyre(cornering_stiffness_n_per_rad=30e3)
    p = dataclasses.replace(params, tyre_front=lin, tyre_rear=lin)
    with pytest.raises(ValueError, match="mu"):
        qss_car_from_params(p)
    assert qss_car_from_params(p, mu=1.5).mu == 1.5


# --------------------------------------------------------------------------------- speed target
def test_speed_target_corners_slower_and_scales_with_caution(trackdrive, params):
    car = qss_car_from_params(params)
    st7 = SpeedTarget.build(trackdrive, car, caution=0.7)
    st5 = SpeedTarget.build(trackdrive, car, caution=0.5)
    i_tight = int(np.argmax(np.abs(trackdrive.kappa)))
    s_tight = trackdrive.s[i_tight]
    v_corner = st7.profile(s_tight)
    assert v_corner <= 0.7 * cornering_speed_limit(trackdrive.kappa[i_tight], car) + 1e-9
    assert v_corner < 0.75 * st7.v_ref.max()
    assert st7.profile(0.0) > v_corner  # s = 0 is mid longest straight
    np.testing.assert_allclose(st5.v_ref, st7.v_ref * 5.0 / 7.0, rtol=1e-12)
    capped = SpeedTarget.build(trackdrive, car, caution=0.7, v_max_mps=8.0)
    assert capped.v_ref.max() == pytest.approx(8.0)
    with pytest.raises(ValueError):
        SpeedTarget.build(trackdrive, car, caution=1.5)


def test_speed_target_preview_brakes_early(trackdrive, params):
    st = SpeedTarget.build(trackdrive, qss_car_from_params(params), caution=0.7)
    s = trackdrive.s
    for si in s[::25]:
        assert st.target(si, 12.0) <= st.profile(si) + 1e-12
    # where the profile drops most between 1 m and 7 m ahead (approach to a corner):
    s_b = s[int(np.argmax(st.profile(s + 1.0) - st.profile(s + 7.0)))]
    assert st.target(s_b, 12.0) <= st.profile(s_b + 7.0) + 1e-12  # reach 1 m + 12 m/s * 0.5 s
    assert st.target(s_b, 12.0) < st.target(s_b, 0.0) - 0.5
    assert st.target(trackdrive.length + 3.0, 5.0) == pytest.approx(st.target(3.0, 5.0))


def test_speed_command_p_controller():
    assert speed_command(10.0, 8.0, 2.0, -10.0, 6.0) == pytest.approx(4.0)
    assert speed_command(20.0, 0.0, 2.0, -10.0, 6.0) == 6.0
    assert speed_command(0.0, 20.0, 2.0, -10.0, 6.0) == -10.0


# --------------------------------------------------------------------------------- geometry
def test_lookahead_point_and_laws(straight):
    s0, _, _ = straight.project(np.array([20.0, 0.0]))
    pt, s_la = lookahead_point(straight, (20.0, 0.0), s0, 5.0)
    np.testing.assert_allclose(pt, [25.0, 0.0], atol=1e-9)
    assert s_la == pytest.approx(s0 + 5.0)
    s0, _, _ = straight.project(np.array([20.0, 3.0]))
    pt, _ = lookahead_point(straight, (20.0, 3.0), s0, 5.0)
    np.testing.assert_allclose(pt, [24.0, 0.0], atol=1e-6)  # |(4, -3)| = l_d (eq 15)
    assert pure_pursuit_curvature([4.0, 3.0]) == pytest.approx(2.0 * 0.6 / 5.0)  # 2 sin(a)/l_d
    assert stanley_angle(0.0, 1.0, 5.0, 2.5, 1.0, 1.0) == pytest.approx(-math.atan(2.5 / 6.0))
    assert stanley_angle(0.1, 0.0, 5.0, 2.5, 1.0, 1.0) == pytest.approx(0.1)


# --------------------------------------------------------------------------------- controllers
def test_registry(params):
    assert set(BASELINES) == {"pure-pursuit", "stanley"}
    for name, cls in BASELINES.items():
        ctrl = cls(params)
        assert ctrl.name == name
        assert ctrl.rate_hz == 20.0
        with pytest.raises(RuntimeError, match="reset"):
            ctrl.step(estimate(0.0, 0.0, 0.0))


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_straight_gives_zero_steering(name, params, straight):
    ctrl = BASELINES[name](params)
    ctrl.reset(straight)
    cmd = ctrl.step(estimate(20.0, 0.0, 0.0, v=8.0))
    assert abs(cmd.steer_rate_radps) < 1e-9
    assert abs(cmd.info["delta_target_rad"]) < 1e-9
    assert cmd.accel_mps2 > 0.0  # below the straight's target speed


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_offset_or_yaw_left_steers_right(name, params, straight):
    ctrl = BASELINES[name](params)
    ctrl.reset(straight)
    left = ctrl.step(estimate(20.0, 0.5, 0.0))
    assert left.info["e_lat_m"] == pytest.approx(0.5)
    assert left.info["delta_target_rad"] < 0.0 and left.steer_rate_radps < 0.0
    right = ctrl.step(estimate(20.0, -0.5, 0.0))
    assert right.info["delta_target_rad"] > 0.0 and right.steer_rate_radps > 0.0
    yawed = ctrl.step(estimate(20.0, 0.0, 0.2))
    assert yawed.info["delta_target_rad"] < 0.0
    far = ctrl.step(estimate(20.0, 1.5, 0.0))  # saturates at the limits
    assert far.info["delta_target_rad"] >= -params.limits.max_steer_rad - 1e-12
    assert far.steer_rate_radps == pytest.approx(-params.limits.max_steer_rate_radps)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_mirror_symmetry(name, params, trackdrive):
    mirrored = mirror(trackdrive)
    ctrl, ctrl_m = BASELINES[name](params), BASELINES[name](params)
    ctrl.reset(trackdrive)
    ctrl_m.reset(mirrored)
    rng = np.random.default_rng(3)
    for s in np.linspace(0.0, trackdrive.length, 12, endpoint=False):
        smp = trackdrive.interpolate(s)
        e, dyaw = rng.uniform(-1.0, 1.0), rng.uniform(-0.2, 0.2)
        x, y = smp.xy + e * np.array([-np.sin(smp.psi), np.cos(smp.psi)])
        yaw, v, delta = float(smp.psi) + dyaw, rng.uniform(2.0, 14.0), rng.uniform(-0.3, 0.3)
        ctrl.s_guess = ctrl_m.s_guess = None
        a = ctrl.step(estimate(x, y, yaw, v, delta))
        b = ctrl_m.step(estimate(x, -y, -yaw, v, -delta))
        assert b.accel_mps2 == pytest.approx(a.accel_mps2, abs=1e-9)
        assert b.steer_rate_radps == pytest.approx(-a.steer_rate_radps, abs=1e-9)
        assert b.info["e_lat_m"] == pytest.approx(-a.info["e_lat_m"], abs=1e-9)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_pose_jump_reprojects(name, params, trackdrive):
    ctrl = BASELINES[name](params)
    ctrl.reset(trackdrive)
    ctrl.step(estimate(*trackdrive.start_pose))
    far = trackdrive.interpolate(0.5 * trackdrive.length)
    cmd = ctrl.step(estimate(*far.xy, float(far.psi)))
    assert abs(cmd.info["e_lat_m"]) < 1.0
    assert abs(ctrl.s_guess - 0.5 * trackdrive.length) < 2.0


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_non_finite_estimate_gives_safe_command(name, params, trackdrive):
    ctrl = BASELINES[name](params)
    ctrl.reset(trackdrive)
    x, y, yaw = trackdrive.start_pose
    for bad in (
        estimate(math.nan, y, yaw),
        estimate(x, y, math.inf),
        estimate(x, y, yaw, v=math.nan),
        estimate(x, y, yaw, delta=math.nan),
    ):
        cmd = ctrl.step(bad)
        assert isinstance(cmd, Command)
        assert math.isfinite(cmd.accel_mps2) and cmd.accel_mps2 < 0.0
        assert cmd.steer_rate_radps == 0.0
        assert "fault" in cmd.info
    ok = ctrl.step(estimate(x, y, yaw))
    assert "fault" not in ok.info and math.isfinite(ok.steer_rate_radps)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_full_lap_within_track(name, params, trackdrive):
    ctrl = BASELINES[name](params)
    run = drive(ctrl, trackdrive, params)
    assert run["distance_m"] >= trackdrive.length, f"lap not finished in {run['time_s']:.1f} s"
    half_car = 0.5 * params.chassis.track_width_m
    inside = trackdrive.inside(run["xy"], margin=half_car)
    assert np.all(inside), f"left the track (car body) at step {int(np.argmin(inside))}"
    lim = params.limits
    assert np.all(np.abs(run["rate"]) <= lim.max_steer_rate_radps + 1e-12)
    assert np.all(np.abs(run["delta"]) <= lim.max_steer_rad + 1e-9)
    assert run["v"].mean() > 6.0  # not crawling
    assert all(np.isfinite(list(i.values())).all() for i in run["info"])
    assert not any("fault" in i for i in run["info"])
