"""Quasi-steady-state speed profile and lap time against closed-form and ODE references."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from festgp.track import (
    QSSCar,
    Track,
    builtin_track,
    cornering_speed_limit,
    lap_time,
    speed_profile,
)
from festgp.track.qss import G


def circle(radius):
    th = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
    pts = radius * np.column_stack([np.cos(th), np.sin(th)])
    return Track.from_centre("circle", pts, 1.5, 1.5, closed=True)


def straight(length):
    x = np.linspace(0.0, length, 21)
    return Track.from_centre("straight", np.column_stack([x, 0 * x]), 1.5, 1.5, closed=False)


@pytest.mark.parametrize("radius", [9.125, 20.0, 50.0])
def test_circle_without_aero_is_sqrt_mu_g_r(radius):
    car = QSSCar(mass_kg=255.0, mu=1.5, v_max_mps=100.0)
    t = circle(radius)
    _, v = speed_profile(t, car)
    v_ref = np.sqrt(car.mu * G * radius)
    assert np.allclose(v, v_ref, rtol=5e-3)
    assert lap_time(t, car) == pytest.approx(2 * np.pi * radius / v_ref, rel=5e-3)


def test_downforce_raises_corner_speed_to_the_closed_form():
    radius = 20.0
    base = QSSCar(mass_kg=255.0, mu=1.5, v_max_mps=100.0)
    aero = QSSCar(mass_kg=255.0, mu=1.5, downforce_area_m2=3.0, v_max_mps=100.0)
    t = circle(radius)
    v0, v1 = speed_profile(t, base)[1], speed_profile(t, aero)[1]
    q = 0.5 * aero.air_density_kgpm3 * aero.downforce_area_m2
    v_ref = np.sqrt(aero.mu * aero.mass_kg * G / (aero.mass_kg / radius - aero.mu * q))
    assert np.all(v1 > v0 * 1.05)
    assert np.allclose(v1, v_ref, rtol=5e-3)
    assert lap_time(t, aero) < lap_time(t, base)


def test_unbounded_cornering_is_capped_by_v_max():
    car = QSSCar(mass_kg=200.0, mu=2.0, downforce_area_m2=5.0, v_max_mps=30.0)
    # mu * 0.5 rho ClA = 6 >= m |kappa| = 4: downforce grows faster than the centripetal need
    assert cornering_speed_limit([1.0 / 50.0], car)[0] == 30.0
    assert cornering_speed_limit([0.0, 1.0], car)[0] == 30.0


def test_straight_acceleration_follows_power_and_drag():
    car = QSSCar(
        mass_kg=255.0,
        mu=1.6,
        drag_area_m2=1.3,
        max_power_w=80e3,
        max_drive_force_n=3000.0,
        v_max_mps=200.0,
    )
    t = straight(600.0)
    s, v = speed_profile(t, car)

    def rhs(_, y):  # m v dv/ds = min(F_max, grip, P / v) - D(v)
        vv = max(y[0], 1e-6)
        drive = min(car.max_drive_force_n, car.mu * car.mass_kg * G, car.max_power_w / vv)
        return [(drive - 0.5 * 1.2 * car.drag_area_m2 * vv**2) / (car.mass_kg * vv)]

    ref = solve_ivp(rhs, (1.0, s[-1]), [np.sqrt(2 * 3000.0 / 255.0)], dense_output=True, rtol=1e-8)
    mask = s > 5.0
    assert np.allclose(v[mask], ref.sol(s[mask])[0], rtol=5e-3)
    v_term = (car.max_power_w / (0.5 * 1.2 * car.drag_area_m2)) ** (1 / 3)  # P = D v
    assert v[-1] < v_term and v[-1] > 0.97 * v_term
    assert v[0] == 0.0


def test_braking_to_a_stop_within_the_decel_limit():
    car = QSSCar(mass_kg=255.0, mu=1.6, max_brake_decel_mps2=10.0, v_max_mps=25.0)
    t = straight(200.0)
    s, v = speed_profile(t, car, v_start=25.0, v_end=0.0)
    assert v[-1] == 0.0 and v[0] == pytest.approx(25.0)
    brake = s > s[-1] - 25.0**2 / (2 * 10.0) + 1.0
    assert np.allclose(v[brake], np.sqrt(2 * 10.0 * (s[-1] - s[brake])), rtol=1e-3, atol=1e-6)


def test_closed_track_profile_wraps_and_respects_limits():
    t = builtin_track("festgp-trackdrive")
    car = QSSCar(mass_kg=255.0, mu=1.6, downforce_area_m2=3.0, drag_area_m2=1.3)
    s, v = speed_profile(t, car)
    assert s.shape == v.shape == (t.n,)
    assert np.all(v <= cornering_speed_limit(t.kappa, car) + 1e-9)
    dv2 = np.diff(np.append(v, v[0]) ** 2) / t.spacing  # 2 a, across the s = 0 seam too
    a_max = (car.grip_n(car.v_max_mps) + car.drag_n(car.v_max_mps)) / car.mass_kg  # braking
    assert np.all(np.abs(dv2) <= 2 * a_max * 1.01)
    lt = lap_time(t, car)
    assert t.length / car.v_max_mps < lt < t.length / 5.0


def test_bad_car_parameters_raise():
    with pytest.raises(ValueError, match="mass_kg"):
        QSSCar(mass_kg=0.0, mu=1.5)
    with pytest.raises(ValueError, match="drag_area_m2"):
        QSSCar(mass_kg=200.0, mu=1.5, drag_area_m2=-1.0)


def test_a_low_grip_stretch_is_slower_and_braked_for():
    """mu scaled by 0.5 on the second half of a circle: there the speed is sqrt(0.5) x the full
    limit sqrt(mu g R), the middle of the first half runs at the full limit, and the car brakes
    before the low-grip half and accelerates after it."""
    car = QSSCar(mass_kg=255.0, mu=1.5, v_max_mps=100.0, max_brake_decel_mps2=8.0)
    t = circle(20.0)
    scale = np.where(np.arange(t.n) >= t.n // 2, 0.5, 1.0)
    _, v = speed_profile(t, car, mu_scale=scale)
    v_full = np.sqrt(car.mu * G * 20.0)
    assert np.allclose(v[t.n // 2 + 5 : -5], np.sqrt(0.5) * v_full, rtol=5e-3)
    assert np.allclose(v[40 : t.n // 2 - 40], v_full, rtol=5e-3)
    # the high-grip half brakes down to the low-grip limit before it and drives away after it
    assert v[t.n // 2 - 1] < 0.9 * v_full and v[0] < 0.9 * v_full
    _, v1 = speed_profile(t, car, mu_scale=np.ones(t.n))
    assert np.allclose(v1, speed_profile(t, car)[1])


def test_a_malformed_grip_scale_is_refused():
    t = circle(20.0)
    car = QSSCar(mass_kg=255.0, mu=1.5)
    with pytest.raises(ValueError, match="mu_scale"):
        speed_profile(t, car, mu_scale=np.ones(t.n - 1))
    with pytest.raises(ValueError, match="mu_scale"):
        speed_profile(t, car, mu_scale=np.full(t.n, np.nan))


def test_gg_ellipse_scales_the_brake_and_drive_limits_by_the_lateral_share():
    """a_x <= a_x,max sqrt(1 - (a_y / a_y,max)^2): 8 m/s^2 of brakes at 60 % of the grip used
    laterally leave 6.4 m/s^2 on the ellipse; the circle leaves min(8, 0.8 mu g) = 8."""
    from festgp.track.qss import _accel, _decel

    kw = dict(mass_kg=200.0, mu=1.5, max_brake_decel_mps2=8.0, max_drive_force_n=200.0 * 5.0)
    v = 10.0
    k = 0.6 * 1.5 * G / v**2  # lateral acceleration = 0.6 mu g
    circle_car, brake_car = QSSCar(**kw), QSSCar(**kw, gg_ellipse="brake")
    both_car = QSSCar(**kw, gg_ellipse="brake-drive")
    assert _decel(circle_car, v, k, 1.0) == pytest.approx(8.0)
    assert _decel(brake_car, v, k, 1.0) == pytest.approx(6.4)
    assert _accel(brake_car, v, k, 1.0) == pytest.approx(5.0)  # drive stays on the circle
    assert _accel(both_car, v, k, 1.0) == pytest.approx(4.0)
    assert _decel(brake_car, v, 0.0, 1.0) == pytest.approx(8.0)  # straight: the full limit
    with pytest.raises(ValueError, match="gg_ellipse"):
        QSSCar(**kw, gg_ellipse="yes")


def test_gg_ellipse_brakes_earlier_into_a_corner():
    """Braking into a corner, the ellipse's profile lies at or under the circle's and is slower;
    far up the straight both run at the same speed."""
    track = builtin_track("festgp-trackdrive")
    kw = dict(mass_kg=250.0, mu=1.4, max_brake_decel_mps2=10.0, max_drive_force_n=250.0 * 8.0)
    _, v_circle = speed_profile(track, QSSCar(**kw))
    _, v_ellipse = speed_profile(track, QSSCar(**kw, gg_ellipse="brake"))
    assert np.all(v_ellipse <= v_circle + 0.01)  # the midpoint rule's step error
    assert np.max(v_circle - v_ellipse) > 0.1
    assert np.mean(np.isclose(v_ellipse, v_circle)) > 0.3
    assert lap_time(track, QSSCar(**kw, gg_ellipse="brake")) > lap_time(track, QSSCar(**kw))
