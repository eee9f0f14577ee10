"""The plant's steady-state cornering limit and the lap-time ceiling (festgp.sim.limits)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from festgp.control.speed import SpeedTarget, qss_car_from_params
from festgp.sim.config import ideal, load_plant_config
from festgp.sim.limits import SteadyStateSolver, ceiling_profile, grip_fraction
from festgp.sim.plant import DoubleTrackPlant


@pytest.fixture(scope="module")
def real_solver(car):
    return SteadyStateSolver(DoubleTrackPlant(load_plant_config("fest18_real"), car))


def test_ideal_plant_reaches_the_qss_friction_circle(car, params):
    """Every effect off, the plant is the dynamic bicycle on static axle loads: in steady
    cornering F_yf = m a_y l_r / L = mu_f F_zf at the limit, so a_y,max = min(mu_f, mu_r) g,
    the QSS car's friction circle (aero off)."""
    solver = SteadyStateSolver(DoubleTrackPlant(ideal(), car))
    qss = qss_car_from_params(params)
    qss = dataclasses.replace(qss, downforce_area_m2=0.0)
    points = [solver.limit(v) for v in (12.0, 18.0)]
    np.testing.assert_allclose(grip_fraction(points, qss), 1.0, atol=0.01)


def test_load_transfer_and_downforce_cost_grip_in_the_real_plant(real_solver, params):
    qss = qss_car_from_params(params)
    points = [real_solver.limit(v) for v in (10.0, 20.0)]
    frac = grip_fraction(points, qss)
    assert np.all(frac < 0.95) and np.all(frac > 0.7)
    assert frac[1] < frac[0] - 0.01  # more downforce, more load, lower mu of a sensitive tyre
    right = real_solver.limit(15.0, first_step_mps2=-1.0)
    left = real_solver.limit(15.0)
    # The calibration offset (0.4 deg) moves the rack, not the grip: symmetric within 1 %.
    assert right.lat_accel_mps2 < 0 < left.lat_accel_mps2
    assert abs(left.lat_accel_mps2 + right.lat_accel_mps2) < 0.01 * left.lat_accel_mps2


def test_steady_point_holds_in_the_time_domain(real_solver):
    """Started on a steady point at 80 % of the limit, rack and drive force held, the plant
    stays there (and the residual is zero there)."""
    plant = real_solver.plant
    limit = real_solver.limit(15.0)
    p = real_solver.solve(15.0, 0.8 * limit.lat_accel_mps2, (0.0, 500.0, 0.5 * limit.rack_m))
    assert p is not None
    res = plant.steady_derivatives(15.0, p.vy_mps, p.yaw_rate_radps, p.rack_m, p.force_n)
    assert float(jnp.max(jnp.abs(res))) < 1e-7
    plant.reset(speed_mps=15.0)
    plant.state = plant.state._replace(
        body=jnp.array([0.0, 0.0, 0.0, 15.0, p.vy_mps, p.yaw_rate_radps]),
        rack_m=jnp.asarray(p.rack_m),
        force_n=jnp.asarray(p.force_n),
        delay=jnp.full(plant.n_delay, p.rack_m),
        accel=jnp.array([-p.vy_mps * p.yaw_rate_radps, p.lat_accel_mps2]),
    )
    ch = plant.car.params.chassis
    delta_cmd = float(plant.car.ackermann.bicycle_angle(p.rack_m, ch.track_width_m, ch.wheelbase_m))
    drag = plant.car.params.aero.drag_area_m2 * plant.car.params.aero.dynamic_pressure(15.0)
    out = plant.advance((p.force_n - drag) / ch.mass_kg, delta_cmd, 1.0)
    end = np.asarray(out.body)[-1]
    assert abs(end[3] - 15.0) < 0.05
    assert abs(end[5] - p.yaw_rate_radps) < 0.01
    assert abs(float(out.accel[-1, 1]) - p.lat_accel_mps2) < 0.1


def test_ceiling_profile_with_a_constant_fraction_is_the_cautious_profile(track, params):
    car = qss_car_from_params(params, max_brake_decel_mps2=10.0, max_drive_accel_mps2=8.0)
    speeds = np.array([5.0, 15.0, 25.0])
    v, t = ceiling_profile(track, car, speeds, np.full(3, 0.81), v_max_mps=24.0)
    ref = SpeedTarget.build(
        track, dataclasses.replace(car, mu=0.81 * car.mu), v_max_mps=24.0, caution=1.0
    )
    np.testing.assert_allclose(v, ref.v_ref, rtol=1e-9)
    # A fraction falling with speed is slower than its largest value and faster than its least.
    _, t_var = ceiling_profile(track, car, speeds, np.array([0.9, 0.85, 0.8]), v_max_mps=24.0)
    _, t_hi = ceiling_profile(track, car, speeds, np.full(3, 0.9), v_max_mps=24.0)
    _, t_lo = ceiling_profile(track, car, speeds, np.full(3, 0.8), v_max_mps=24.0)
    assert t_hi < t_var < t_lo and t_lo > t


@pytest.mark.parametrize(
    ("speeds", "fractions"), [([5.0, 5.0], [0.9, 0.9]), ([5.0, 10.0], [0.9, 0.0]), ([5.0], [1, 1])]
)
def test_ceiling_profile_rejects_bad_tables(track, params, speeds, fractions):
    with pytest.raises(ValueError):
        ceiling_profile(track, qss_car_from_params(params), speeds, fractions)


def test_limit_rejects_bad_arguments(real_solver):
    with pytest.raises(ValueError):
        real_solver.limit(0.0)


@pytest.mark.parametrize("rules", ["default", "centre"])
def test_lap_bounds_order_ceiling_and_targets(rules):
    """festgp.ablation.bounds: the ceiling (caution 1 on the plant's grip) is faster than any
    caution's target, and a higher caution's target is faster; the table shows them."""
    from festgp.ablation.bounds import lap_bounds, markdown
    from festgp.sim.config import load_plant_config as plant_config

    car_file = plant_config("fest18_real").car_path()
    rows = {"a": 0.7, "b": 0.9}
    if rules == "default":  # a tighter line: a faster ceiling and target at the same caution
        rows["tight"] = (0.9, 0.9)
    b = lap_bounds(["festgp-trackdrive"], "fest18_real", car_file, rows, rules)
    t = b["tracks"]["festgp-trackdrive"]
    assert t["ceiling"]["a"] == t["ceiling"]["b"]  # same path
    assert 0.9 < t["ceiling"]["b"] < t["targets"]["b"] < t["targets"]["a"] < 1.6
    if rules == "default":
        assert (
            t["ceiling"]["tight"] < t["ceiling"]["b"] and t["targets"]["tight"] < t["targets"]["b"]
        )
    assert 0.8 < min(b["grip_fraction"].values()) < max(b["grip_fraction"].values()) < 0.95
    md = markdown(b, {"a": {"festgp-trackdrive": 1.3}})
    assert f"| a | {t['ceiling']['a']:.3f} / {t['targets']['a']:.3f} / 1.300 |" in md
    assert f"| b | {t['ceiling']['b']:.3f} / {t['targets']['b']:.3f} / - |" in md
