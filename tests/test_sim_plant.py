"""The simulator plant: reduces to the bicycle model, load transfer, delay, limits, errors."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from festgp.physics.dynamic import dynamic_bicycle
from festgp.physics.integrators import discretize, rollout
from festgp.sim.config import (
    Effects,
    PlantConfigError,
    SteeringActuator,
    ideal,
    load_plant_config,
)
from festgp.sim.plant import DoubleTrackPlant, PatchField, advance, init, step


@pytest.fixture(scope="module")
def ideal_plant(car):
    return DoubleTrackPlant(ideal(), car)


@pytest.fixture(scope="module")
def real_plant(car):
    return DoubleTrackPlant(load_plant_config("fest18_real"), car)


def _bicycle_params(params):
    """The controller model with what the ideal plant switches off (aero, load transfer)."""
    aero = dataclasses.replace(params.aero, downforce_area_m2=0.0, drag_area_m2=0.0)
    st = dataclasses.replace(params.settings, longitudinal_load_transfer=False)
    return dataclasses.replace(params, aero=aero, settings=st)


@pytest.mark.parametrize(
    ("v0", "a", "delta"), [(12.0, 0.0, 0.06), (3.5, 0.0, 0.2), (8.0, 2.0, 0.0)]
)
def test_all_effects_off_reproduces_the_dynamic_bicycle(ideal_plant, params, v0, a, delta):
    ideal_plant.reset(speed_mps=v0)
    out = ideal_plant.advance(a, delta, 2.0)
    n = out.body.shape[0]
    x0 = jnp.array([0.0, 0.0, 0.0, v0, 0.0, 0.0, delta])
    us = jnp.tile(jnp.array([a, 0.0]), (n, 1))
    ref = rollout(
        discretize(dynamic_bicycle, "rk4", ideal_plant.dt_s), x0, us, _bicycle_params(params)
    )
    np.testing.assert_allclose(out.body, ref[1:, :6], rtol=1e-7, atol=1e-7)
    assert float(jnp.max(jnp.abs(out.body[:, 5]))) > 0.1 or delta == 0.0  # real manoeuvre


def test_static_load_transfer_matches_hand_calculation(real_plant, params):
    ch = params.chassis
    m, g, h, wb, d = ch.mass_kg, 9.81, ch.cog_height_m, ch.wheelbase_m, ch.track_width_m
    still = np.asarray(real_plant.wheel_loads(0.0, jnp.zeros(2)))
    np.testing.assert_allclose(still.sum(), m * g)
    np.testing.assert_allclose(still[:2].sum() / (m * g), 0.55)  # 55 % front
    ax, ay = 5.0, 10.0
    loaded = np.asarray(real_plant.wheel_loads(0.0, jnp.array([ax, ay])))
    np.testing.assert_allclose(loaded.sum(), m * g)  # transfer moves load, adds none
    long = m * ax * h / wb  # 233 N from the front axle to the rear
    lat = m * ay * h / d  # 595 N from the left (inner) wheels to the right (outer)
    np.testing.assert_allclose(loaded[2:].sum() - still[2:].sum(), long, rtol=1e-12)
    np.testing.assert_allclose(loaded[[1, 3]].sum() - still[[1, 3]].sum(), lat, rtol=1e-12)
    kf = real_plant.config.effects.roll_stiffness_front_fraction
    np.testing.assert_allclose(loaded[1] - loaded[0], 2 * kf * lat, rtol=1e-12)
    np.testing.assert_allclose(loaded[3] - loaded[2], 2 * (1 - kf) * lat, rtol=1e-12)
    # Aero adds downforce 0.5 rho C_L A v^2 at 20 m/s, half on each axle.
    fast = np.asarray(real_plant.wheel_loads(20.0, jnp.zeros(2)))
    np.testing.assert_allclose(fast.sum() - m * g, 0.5 * 1.2 * 3.0 * 400.0)


def test_left_turn_loads_the_outer_wheels(real_plant):
    real_plant.reset(speed_mps=12.0)
    out = real_plant.advance(0.0, 0.08, 2.0)
    fz = np.asarray(out.fz_n[-1])
    assert float(out.accel[-1, 1]) > 3.0  # a real left turn
    assert fz[1] > fz[0] + 100 and fz[3] > fz[2] + 100


def test_steering_dead_time_is_150ms(car):
    cfg = load_plant_config("fest18_real")
    act = SteeringActuator(enabled=True, dead_time_s=0.150, time_constant_s=0.0)
    eff = dataclasses.replace(cfg.effects, steering_actuator=act)
    plant = DoubleTrackPlant(dataclasses.replace(cfg, effects=eff), car)
    plant.reset(speed_mps=5.0)
    out = plant.advance(0.0, 0.1, 0.3)
    t = np.asarray(out.time_s)
    rack = np.asarray(out.rack_m)
    assert np.all(rack[t < 0.150 - 1e-9] == 0.0)
    assert np.all(rack[t > 0.150 + 1e-9] > 0.005)
    assert float(plant.rack_target(0.1)) == pytest.approx(rack[-1])


def test_actuator_lag_rate_limit_and_calibration(real_plant):
    cfg = real_plant.config.effects
    real_plant.reset(speed_mps=8.0)
    out = real_plant.advance(0.0, 0.2, 1.0)
    t, delta = np.asarray(out.time_s), np.asarray(out.delta_rad)
    offset = np.deg2rad(cfg.steering_calibration.offset_deg)
    assert delta[t < 0.149].max() == pytest.approx(offset)  # only the calibration offset
    rate = np.diff(delta) / real_plant.dt_s
    assert rate.max() < 1.15 * cfg.steering_actuator.rate_limit_radps  # rate-limited
    # Settled: real angle = gain * commanded + offset (the biased map).
    assert delta[-1] == pytest.approx(cfg.steering_calibration.gain * 0.2 + offset, rel=2e-3)


def test_power_and_torque_limits(real_plant, params):
    real_plant.reset(speed_mps=15.0)
    out = real_plant.advance(20.0, 0.0, 3.0)
    vx = np.asarray(out.body[:, 3])
    ax = np.asarray(out.accel[:, 0])
    drag = 0.5 * 1.2 * params.aero.drag_area_m2 * vx**2
    power = (params.chassis.mass_kg * ax + drag) * vx
    assert power[200:].max() < params.limits.max_power_w * 1.01
    assert power[200:].max() > params.limits.max_power_w * 0.95  # the limit is what binds


def test_friction_patch_lowers_grip(car):
    patches = PatchField(jnp.array([[0.0, 0.0, 5.0, 0.5]]))
    assert float(patches.scale_at(jnp.array([0.0, 0.0]))) == pytest.approx(0.5, abs=1e-6)
    assert float(patches.scale_at(jnp.array([20.0, 0.0]))) == pytest.approx(1.0, abs=1e-6)
    cfg = ideal()
    low = DoubleTrackPlant(cfg, car, patches=PatchField(jnp.array([[0.0, 0.0, 1e3, 0.5]])))
    high = DoubleTrackPlant(cfg, car)
    for p in (low, high):
        p.reset(speed_mps=12.0)
    a_low = np.asarray(low.advance(0.0, 0.15, 1.5).accel[-1, 1])
    a_high = np.asarray(high.advance(0.0, 0.15, 1.5).accel[-1, 1])
    mu_road = float(car.params.tyre_front.friction(600.0))
    assert a_low < 0.5 * mu_road * 9.81 * 1.03  # at the halved friction limit
    assert a_high > 1.3 * a_low


def test_plant_config_errors(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("effects:\n  aero: true\n  lateral_loadtransfer: true\n")
    with pytest.raises(PlantConfigError, match=r"effects\.lateral_loadtransfer.*unknown"):
        load_plant_config(bad)
    bad.write_text("effects:\n  steering_actuator: {dead_time_s: fast}\n")
    with pytest.raises(PlantConfigError, match=r"dead_time_s.*number"):
        load_plant_config(bad)
    bad.write_text("car: nowhere.yaml\n")
    with pytest.raises(PlantConfigError, match="car"):
        load_plant_config(bad)
    assert Effects().aero is True


def test_bad_command_is_rejected(ideal_plant):
    ideal_plant.reset(speed_mps=5.0)
    with pytest.raises(ValueError, match="bad command"):
        ideal_plant.advance(float("nan"), 0.0, 0.05)


def test_pure_step_and_advance_agree_with_the_adapter(real_plant):
    """advance is the scan of step; the stateful adapter is the pure functions on its system."""
    system = real_plant.system
    start = init(system, (1.0, 2.0, 0.3), 8.0)
    assert start.delay.shape == (real_plant.n_delay,)
    end, out = advance(system, start, (1.5, 0.1), 30)
    state = start
    for _ in range(30):
        state, last = step(system, state, (1.5, 0.1))
    assert out.body.shape == (30, 6) and float(out.time_s[-1]) == pytest.approx(0.03)
    np.testing.assert_allclose(last.body, out.body[-1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(state.force_n, end.force_n, rtol=1e-12)
    np.testing.assert_allclose(state.delay, end.delay, rtol=1e-12)
    real_plant.reset(1.0, 2.0, 0.3, 8.0)
    np.testing.assert_array_equal(real_plant.advance(1.5, 0.1, 0.03).body, out.body)
    np.testing.assert_array_equal(real_plant.state.body, end.body)
    assert float(out.body[-1, 3]) > 8.005  # it accelerates


def test_a_plant_with_other_numbers_reuses_the_compiled_step(car):
    """The system's numbers are traced: other car, effect magnitudes and patches (same count)
    run on the code compiled for the first plant; another effect switch compiles anew."""
    cfg = load_plant_config("fest18_real")
    fx = cfg.effects
    other = dataclasses.replace(
        fx,
        roll_stiffness_front_fraction=0.6,
        drivetrain=dataclasses.replace(fx.drivetrain, time_constant_s=0.03),
        torque_vectoring=dataclasses.replace(fx.torque_vectoring, gain_nm_per_rad=400.0),
        steering_actuator=dataclasses.replace(fx.steering_actuator, time_constant_s=0.08),
        steering_calibration=dataclasses.replace(fx.steering_calibration, offset_deg=-0.5),
    )
    chassis = dataclasses.replace(car.params.chassis, mass_kg=300.0, yaw_inertia_kgm2=130.0)
    heavier = dataclasses.replace(car, params=dataclasses.replace(car.params, chassis=chassis))
    patch = PatchField(jnp.array([[0.0, 0.0, 5.0, 0.5]]))
    first = DoubleTrackPlant(cfg, car, patch)
    second = DoubleTrackPlant(
        dataclasses.replace(cfg, effects=other), heavier, PatchField(jnp.array([[9.0, 0, 3, 0.8]]))
    )
    no_aero_cfg = dataclasses.replace(cfg, effects=dataclasses.replace(fx, aero=False))
    no_aero = DoubleTrackPlant(no_aero_cfg, car, patch)
    sizes, outs = [], []
    for plant in (first, second, no_aero):
        plant.reset(speed_mps=10.0)
        outs.append(plant.advance(1.0, 0.1, 0.037))  # a step count no other test uses
        sizes.append(advance._cache_size())
    assert sizes[1] == sizes[0]  # no new compilation for other numbers
    assert sizes[2] == sizes[1] + 1  # a static switch is a new configuration
    assert float(jnp.max(jnp.abs(outs[0].body - outs[1].body))) > 1e-4  # the numbers count


def test_a_plant_on_a_low_grip_road_states_its_own_qss_grip():
    """road_friction_scale: the plant's QSS parameters carry the road's grip (its lap is slower
    by about 1/sqrt(scale) where it corners), the nominal plant states none."""
    from festgp.control.speed import qss_reference
    from festgp.factory import make_plant, plant_grip
    from festgp.sim.config import load_plant_config
    from festgp.track import load_track

    track = load_track("festgp-trackdrive")
    nominal = make_plant("fest18_real", track)
    assert nominal.qss_params is None
    assert plant_grip(nominal) == (nominal.car.params, False)
    cfg = load_plant_config("fest18_real")
    low = make_plant(
        dataclasses.replace(cfg, effects=dataclasses.replace(cfg.effects, road_friction_scale=0.7)),
        track,
    )
    grip, stated = plant_grip(low)
    assert stated
    fz = 700.0
    mu = lambda p: float(p.tyre_front.peak_factor(fz))  # noqa: E731
    assert mu(grip) == pytest.approx(0.7 * mu(nominal.car.params), rel=1e-9)
    t_nom = qss_reference(track, nominal.car.params)
    t_low = qss_reference(track, grip)
    assert t_nom < t_low < t_nom / np.sqrt(0.7) * 1.02


def test_the_host_rack_target_is_the_jitted_steering_map():
    """DoubleTrackPlant.rack_target (numpy, for the bag) equals rack_target (JAX, inside the
    plant's step) over the steering range and beyond it (clamped)."""
    import jax

    from festgp.factory import make_plant
    from festgp.sim.plant import rack_target

    plant = make_plant("fest18_real")
    for d in np.linspace(-0.6, 0.6, 121):
        host = plant.rack_target(float(d))
        dev = float(jax.jit(rack_target)(plant.system, d))
        assert host == pytest.approx(dev, rel=1e-12, abs=1e-15)
