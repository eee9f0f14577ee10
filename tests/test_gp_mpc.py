"""GP-MPC: physics + GP mean in the MPC model, variance propagation and constraint tightening."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from festgp.gp import TrainConfig, train_gp
from festgp.mpc.learned import LearnedParams, augmented
from festgp.physics.dynamic import dynamic_bicycle


def residual(x):
    """A known 'model error': lateral-velocity and yaw-rate derivative corrections."""
    vx, vy, r, delta = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    return np.column_stack([0.8 * np.sin(2.0 * r) - 0.3 * vy, 1.5 * delta * vx / 10.0])


@pytest.fixture(scope="module")
def gp():
    """Trained only on v_x in [8, 12] m/s, so faster states are away from the data."""
    rng = np.random.default_rng(0)
    n = 400
    x = np.column_stack(
        [
            rng.uniform(8.0, 12.0, n),
            rng.normal(0.0, 0.3, n),
            rng.normal(0.0, 0.6, n),
            rng.normal(0.0, 0.08, n),
            rng.normal(0.0, 2.0, n),
        ]
    )
    y = residual(x) + rng.normal(0.0, 0.05, (n, 2))
    cfg = TrainConfig(n_inducing=24, steps=200, eval_every=50, learning_rate=0.03, seed=0)
    return train_gp(x, y, config=cfg).predictor


@pytest.fixture(scope="module")
def gp_controller(params, gp, track):
    from festgp.mpc.controller import MPCController

    ctrl = MPCController(params, gp=gp, horizon={"steps": 20})
    ctrl.reset(track)
    return ctrl


def test_augmented_model_adds_the_gp_mean_on_vy_and_r_only(params, gp):
    from festgp.gp.predictor import residual_from_state

    x = np.array([1.0, 2.0, 0.3, 10.0, 0.2, 0.4, 0.05])
    u = np.array([1.0, 0.1])
    f = jax.jit(augmented(dynamic_bicycle))
    phys = np.asarray(dynamic_bicycle(x, u, params))
    both = np.asarray(f(x, u, LearnedParams(params, gp)))
    mean, _ = residual_from_state(gp, x, u)
    diff = both - phys
    np.testing.assert_allclose(diff[[4, 5]], np.asarray(mean), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(diff[[0, 1, 2, 3, 6]], 0.0, atol=1e-12)  # jit vs eager round-off
    assert np.abs(np.asarray(mean)).max() > 0.05  # the GP is not a zero correction
    np.testing.assert_allclose(np.asarray(f(x, u, params)), phys, rtol=1e-12)  # physics only


def _plan(v, n=20):
    z = np.zeros((n + 1, 8))
    z[:, 3] = v
    z[:, 0] = v * 0.05 * np.arange(n + 1)
    z[:, 5] = 0.3
    z[:, 6] = 0.03
    w = np.zeros((n, 7))
    w[:, 2] = v
    return z, w


def test_variance_grows_along_the_horizon_and_away_from_the_data(gp_controller):
    ctrl = gp_controller
    near = [np.asarray(a) for a in ctrl.propagate(*_plan(10.0), ctrl.model_params)]
    far = [np.asarray(a) for a in ctrl.propagate(*_plan(22.0), ctrl.model_params)]
    std_ec, std_vy, std_r = near
    assert std_ec[0] >= 0 and std_ec[-1] > 5 * std_ec[0] + 1e-6  # uncertainty accumulates
    assert np.all(np.diff(std_ec) >= -1e-9)
    assert far[1][-1] > 2.0 * std_vy[-1] and far[2][-1] > 2.0 * std_r[-1]


def test_tightening_is_bounded_and_slows_where_unsure(gp_controller, params):
    from festgp.mpc.uncertainty import road_mu_g, tightening

    cfg = gp_controller.config.uncertainty
    lat_max = gp_controller.config.constraints.lateral_max
    n = 20
    small = tightening(
        np.full(n, 0.01), np.full(n, 0.01), np.full(n, 0.01), 10.0, cfg, lat_max, road_mu_g(params)
    )
    big = tightening(
        np.full(n, 5.0), np.full(n, 5.0), np.full(n, 5.0), 10.0, cfg, lat_max, road_mu_g(params)
    )
    assert np.all(small[0] < 0.05) and np.all(small[2] > 0.95)
    assert np.all(big[0] == cfg.max_margin_m)
    assert np.all(big[1] == cfg.max_lateral_fraction * lat_max)
    assert np.all(big[2] == cfg.min_friction_factor)


def test_gp_mpc_drives_and_reports_its_uncertainty(gp_controller, params, track):
    from festgp.factory import make_plant
    from festgp.sim.runner import run_closed_loop

    plant = make_plant("ideal", track)
    res = run_closed_loop(track, gp_controller, plant, laps=1, max_time_s=6.0)
    assert res.summary["aborted"] is None or res.summary["aborted"].startswith("time limit")
    assert np.all(np.isfinite(res.accel_cmd)) and res.body[-1, 3] > 5.0  # it got going
    infos = [i for i in res.info if "gp_std_ec_m" in i]
    assert len(infos) > 50
    # the GP learned the steering calibration error with the rest: no calibration layer on top
    assert res.summary["controller_stats"]["steering_calibration"]["mode"] == "off"
    assert all(
        0.0 <= i["gp_std_ec_m"] < 5.0 and 0.5 <= i["gp_friction_factor_min"] <= 1.0 for i in infos
    )
    assert gp_controller.name == "gp-mpc"


def test_set_gp_swaps_the_model_without_recompiling(gp_controller, gp, track):
    ctrl = gp_controller
    ctrl.reset(track)
    before = ctrl.solver.assemble._cache_size()
    shifted = type(gp)(
        params=gp.params, alpha=gp.alpha * 0.5, w=gp.w, norm=gp.norm, jitter=gp.jitter,
        features=gp.features, method=gp.method,
    )  # fmt: skip
    z, w = _plan(10.0)
    a = np.asarray(ctrl.propagate(z, w, ctrl.model_params)[0])
    prop_before = ctrl.propagate._cache_size()
    ctrl.set_gp(shifted)
    from festgp.mpc.learned import LearnedParams

    assert isinstance(ctrl.model_params, LearnedParams) and ctrl.model_params.gp is shifted
    p = np.zeros((20, 12))
    p[:, 11] = 1.0
    ctrl.solver.assemble(z, w, p, z[0], 0.0, ctrl.model_params)
    assert ctrl.solver.assemble._cache_size() == before
    b = np.asarray(ctrl.propagate(z, w, ctrl.model_params)[0])
    assert ctrl.propagate._cache_size() == prop_before
    assert not np.allclose(a, b, rtol=1e-6)  # the new GP (its mean enters A_k) is the one used


def test_ipopt_backend_refuses_a_gp(params, gp):
    from festgp.mpc.controller import MPCController

    with pytest.raises(ValueError, match="physics-only"):
        MPCController(params, gp=gp, backend="ipopt")
