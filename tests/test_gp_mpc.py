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
    # calibration.gp_mode: the steering offset estimated on top of the GP
    assert res.summary["controller_stats"]["steering_calibration"]["mode"] == "online"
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


# ---- longitudinal residual (GP output dvx) ------------------------------------------------------

DT_LOG = 0.05
VX_OUTPUTS = ("dvx", "dvy", "dr")


def _traction_deficit(params, u, x):
    """The plant's v_x' short of the model's: traction lost when speeding up, more in a turn."""
    return -(0.3 + 1.5 * x[5] ** 2) * jax.numpy.maximum(u[0], 0.0)


def _traction_log(params, seed: int, n: int = 500):
    """(t, states, inputs) of the dynamic bicycle with a traction deficit it does not model:
    speed held near 11 m/s by a throttle feedback, random smooth throttle and steering."""
    from festgp.physics.integrators import rk4_step

    def truth(x, u, p, ops):
        return dynamic_bicycle(x, u, p, ops).at[3].add(_traction_deficit(p, u, x))

    step = jax.jit(lambda x, u: rk4_step(truth, x, u, params, DT_LOG))
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 2.0, 4)
    ph = rng.uniform(0.0, 2 * np.pi, 4)
    t = np.arange(n) * DT_LOG
    x = np.zeros((n, 7))
    u = np.zeros((n, 2))
    x[0, 3] = 11.0
    for k in range(n - 1):
        s = t[k]
        a = 2.0 * np.sin(w[0] * s + ph[0]) + np.sin(w[1] * s + ph[1]) + 0.8 * (11.0 - x[k, 3])
        ddelta = 0.25 * np.cos(w[2] * s + ph[2]) + 0.15 * np.cos(w[3] * s + ph[3]) - 2 * x[k, 6]
        u[k] = np.clip(a, -4.0, 4.0), ddelta
        x[k + 1] = np.asarray(step(jax.numpy.asarray(x[k]), jax.numpy.asarray(u[k])))
    u[-1] = u[-2]
    return t, x, u


def _vx_rmse_1s(model_params, x, u):
    """RMSE of v_x 1 s ahead: the model rolled out from every 5th row under the logged inputs."""
    from festgp.physics.integrators import discretize, rollout

    step = discretize(augmented(dynamic_bicycle), "rk4", DT_LOG)
    h = round(1.0 / DT_LOG)
    starts = np.arange(0, len(x) - h, 5)
    us = np.stack([u[s : s + h] for s in starts])
    run = jax.jit(jax.vmap(lambda x0, uu: rollout(step, x0, uu, model_params)[-1]))
    end = np.asarray(run(jax.numpy.asarray(x[starts]), jax.numpy.asarray(us)))
    return float(np.sqrt(np.mean((end[:, 3] - x[starts + h, 3]) ** 2)))


def test_a_gp_with_a_vx_output_learns_a_traction_deficit(params, tmp_path):
    """Logs of a plant that loses traction when speeding up: a GP with outputs (dvx, dvy, dr)
    corrects the v_x row (and only the rows it names) and lowers the 1 s v_x prediction error
    on a held-out log; a GP with the default (dvy, dr) outputs cannot."""
    from festgp.gp import DEFAULT_FEATURES, FeatureSet, load_gp, residual_targets, save_gp
    from festgp.gp.predictor import residual_from_state
    from festgp.mpc.learned import gp_rows

    cfg = TrainConfig(n_inducing=20, steps=150, eval_every=50, learning_rate=0.05, seed=0)
    t, x, u = _traction_log(params, seed=0)
    gps = {}
    for outputs in (DEFAULT_FEATURES.outputs, VX_OUTPUTS):
        fs = FeatureSet(outputs=outputs)
        f, y, dropped = residual_targets(t, x, u, params, feature_set=fs)
        assert dropped == 0 and y.shape == (len(t) - 1, len(outputs))
        gps[outputs] = train_gp(f, y, features=fs, config=cfg).predictor
    with_vx = load_gp(save_gp(tmp_path / "gp.npz", gps[VX_OUTPUTS]))  # its file keeps dvx
    assert with_vx.features == FeatureSet(outputs=VX_OUTPUTS)
    assert gp_rows(with_vx) == (3, 4, 5) and gp_rows(gps[DEFAULT_FEATURES.outputs]) == (4, 5)

    # the mean lands on the rows the outputs name
    x0, u0 = np.array([0.0, 0.0, 0.0, 11.0, 0.1, 0.3, 0.05]), np.array([2.0, 0.0])
    both = np.asarray(augmented(dynamic_bicycle)(x0, u0, LearnedParams(params, with_vx)))
    diff = both - np.asarray(dynamic_bicycle(x0, u0, params))
    np.testing.assert_allclose(diff[[3, 4, 5]], residual_from_state(with_vx, x0, u0)[0], atol=1e-9)
    np.testing.assert_allclose(diff[[0, 1, 2, 6]], 0.0, atol=1e-12)
    assert diff[3] < -0.3  # it learned the deficit: less v_x' than the model when accelerating

    _, xt, ut = _traction_log(params, seed=1)  # held out
    physics = _vx_rmse_1s(params, xt, ut)
    lateral_only = _vx_rmse_1s(LearnedParams(params, gps[DEFAULT_FEATURES.outputs]), xt, ut)
    longitudinal = _vx_rmse_1s(LearnedParams(params, with_vx), xt, ut)
    assert physics > 0.05  # the deficit is visible at 1 s
    assert lateral_only > 0.8 * physics
    assert longitudinal < 0.5 * physics, (physics, lateral_only, longitudinal)


def test_the_propagator_puts_a_vx_outputs_variance_on_v_x(gp_controller, params):
    """A GP with outputs (dvx, dvy, dr) whose dvx mean is zero: the same plan's propagated
    uncertainty is its (dvy, dr) part's plus what the v_x variance adds, never less, and more
    once the heading turns the v_x error across the path."""
    from festgp.gp import FeatureSet
    from festgp.gp.features import Normalization
    from festgp.gp.kernel import SEKernel
    from festgp.gp.sgpr import SGPRParams

    rng = np.random.default_rng(3)
    x = np.column_stack(
        [rng.uniform(8, 12, 200), *(rng.normal(0, s, 200) for s in (0.3, 0.6, 0.08, 2.0))]
    )
    y = np.column_stack([0.5 * np.tanh(x[:, 4]), residual(x)]) + rng.normal(0, 0.3, (200, 3))
    cfg = TrainConfig(n_inducing=12, steps=60, eval_every=30, seed=0)
    gp3 = train_gp(x, y, features=FeatureSet(outputs=VX_OUTPUTS), config=cfg).predictor
    gp3 = type(gp3)(
        params=gp3.params, alpha=gp3.alpha.at[0].set(0.0), w=gp3.w,
        norm=Normalization(gp3.norm.x_mean, gp3.norm.x_std, gp3.norm.y_mean.at[0].set(0.0),
                           gp3.norm.y_std),
        jitter=gp3.jitter, features=gp3.features, method=gp3.method,
    )  # fmt: skip
    prm, nm = gp3.params, gp3.norm
    gp2 = type(gp3)(
        params=SGPRParams(
            kernel=SEKernel(prm.kernel.log_lengthscales[1:], prm.kernel.log_signal_var[1:]),
            log_noise_var=prm.log_noise_var[1:], inducing=prm.inducing[1:],
        ),
        alpha=gp3.alpha[1:], w=gp3.w[1:],
        norm=Normalization(nm.x_mean, nm.x_std, nm.y_mean[1:], nm.y_std[1:]),
        jitter=gp3.jitter[1:], features=FeatureSet(), method=gp3.method,
    )  # fmt: skip
    z, w = _plan(10.0)
    run = gp_controller.propagate
    two = [np.asarray(a) for a in run(z, w, LearnedParams(params, gp2))]
    three = [np.asarray(a) for a in run(z, w, LearnedParams(params, gp3))]
    for a, b in zip(two, three, strict=True):
        assert np.all(np.isfinite(b)) and np.all(b >= a - 1e-12)
    assert three[0][-1] > 1.01 * two[0][-1]  # e_c: the v_x error, turned by the heading


def test_gp_controllers_take_the_calibration_of_calibration_gp_mode(params, gp):
    """calibration.gp_mode is the GP controllers' calibration (online by default); the physics
    MPC keeps calibration.mode."""
    from festgp.mpc.config import MPCConfigError
    from festgp.mpc.controller import MPCController

    assert MPCController(params, gp=gp).calibration.statistics()["mode"] == "online"
    off = MPCController(params, gp=gp, calibration={"gp_mode": "off"})
    assert off.config.calibration.mode == "off"
    assert off.calibration.statistics()["mode"] == "off"
    physics = MPCController(params, calibration={"gp_mode": "off"})
    assert physics.calibration.statistics()["mode"] == "online"
    with pytest.raises(MPCConfigError, match=r"calibration\.gp_mode"):
        MPCController(params, gp=gp, calibration={"gp_mode": "auto"})
