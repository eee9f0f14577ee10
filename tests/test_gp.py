"""Sparse GP residual (festgp.gp): recovery of a known function, uncertainty away from the data,
numerical safety, file round trip and checks, Jacobians, CasADi evaluation, online dictionary.

Every training here uses the same array shapes (400 rows, 24 inducing points, chunks of 50
steps), so the jitted training step compiles once for the whole file.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from festgp.gp import (
    DEFAULT_FEATURES,
    FeatureSet,
    GPError,
    SEKernel,
    SGPRParams,
    TrainConfig,
    build_predictor,
    load_gp,
    mean_and_jacobian,
    mean_var_and_jacobians,
    predict,
    read_metadata,
    residual_from_state,
    residual_targets,
    save_gp,
    train_gp,
)
from festgp.gp.inducing import greedy_variance_indices, kmeans_inducing
from festgp.gp.io import FORMAT_VERSION
from festgp.gp.kernel import JITTER_LADDER, safe_cholesky
from festgp.gp.online import (
    OnlineConfig,
    empty_dictionary,
    observe,
    seed_dictionary,
    update,
)
from festgp.gp.sgpr import bounds as _bounds

N_ROWS, N_NAN = 400, 5
bounds = jax.jit(_bounds, static_argnames=("method",))
CONFIG = TrainConfig(n_inducing=24, steps=300, eval_every=50, learning_rate=0.03, seed=0)
LOW = np.array([3.0, -1.0, -1.5, -0.3, -5.0])  # vx m/s, vy m/s, r rad/s, delta rad, a m/s^2
HIGH = np.array([15.0, 1.0, 1.5, 0.3, 5.0])


def sample(rng, n):
    """Features (vx, vy, r, delta, a) uniform over the training box."""
    return LOW + (HIGH - LOW) * rng.uniform(size=(n, 5))


def residual(x):
    """The known residual: d(vy)/dt (m/s^2) and d(r)/dt (rad/s^2); 'a' is irrelevant."""
    vx, vy, r, delta = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    return np.column_stack(
        [0.5 * np.sin(r) * vx + 0.3 * vy, -0.8 * np.tanh(2.0 * vy) + 0.2 * delta * vx]
    )


def friction_drop(x):
    """The residual after a friction drop at high yaw rate: lateral acceleration lost there."""
    y = residual(x)
    t = np.clip((x[:, 2] - 0.3) / 0.4, 0.0, 1.0)
    y[:, 0] -= 1.5 * t * t * (3.0 - 2.0 * t)
    return y


def lap(n=300):
    """One smooth 'lap' through the feature space (3 high-yaw-rate corners)."""
    s = np.arange(n) / n
    w = 2.0 * np.pi * 3.0 * s
    return np.column_stack(
        [
            9.0 + 5.0 * np.sin(2.0 * np.pi * s),
            0.6 * np.sin(w + 0.5),
            1.2 * np.sin(w),
            0.2 * np.sin(w),
            3.0 * np.cos(2.0 * np.pi * s),
        ]
    )


@pytest.fixture(scope="session")
def data():
    rng = np.random.default_rng(0)
    x = sample(rng, N_ROWS + N_NAN)
    y = residual(x) + 0.05 * rng.standard_normal((len(x), 2))
    x[:N_NAN, 1] = np.nan  # bad rows: dropped and counted
    x_test = sample(rng, 64)
    return x, y, x_test


@pytest.fixture(scope="session")
def trained(data):
    x, y, _ = data
    calls = []
    result = train_gp(
        x,
        y,
        DEFAULT_FEATURES,
        CONFIG,
        progress=lambda step, total, loss: calls.append((step, total, loss)),
        provenance={"logs": ["synthetic"]},
    )
    return result, calls


@pytest.fixture(scope="session")
def pred(trained):
    return trained[0].predictor


def test_recovers_known_residual(data, trained):
    _, _, x_test = data
    result, calls = trained
    truth = residual(x_test)
    mean, var = predict(result.predictor, jnp.asarray(x_test))
    rmse = np.sqrt(np.mean((np.asarray(mean) - truth) ** 2, axis=0))
    const_rmse = np.std(truth, axis=0)  # the best constant-mean model
    assert np.all(rmse < 0.05 * const_rmse), (rmse, const_rmse)
    assert np.all(rmse < 0.1)  # m/s^2 and rad/s^2, noise std 0.05
    assert np.all(np.isfinite(np.asarray(var))) and np.all(np.asarray(var) > 0)
    # the irrelevant input 'a' gets a long lengthscale for both outputs
    ell = np.exp(np.asarray(result.predictor.params.kernel.log_lengthscales))
    assert np.all(ell[:, 4] > ell[:, 2].min())
    assert result.n_dropped == N_NAN and result.n_train + result.n_val == N_ROWS
    loss = result.history["loss"].sum(axis=1)
    assert loss[-1] < loss[0] - 1.0
    assert [c[0] for c in calls] == [50, 100, 150, 200, 250, 300] and calls[-1][1] == 300
    assert np.isclose(calls[-1][2], loss[-1])


def test_early_stopping_keeps_the_best_parameters(data):
    """Validation targets that are pure noise never improve: training stops after `patience`
    evaluations and returns the initial (best) hyperparameters."""
    x, y, _ = data
    x, y = x[N_NAN:], y[N_NAN:]
    rng = np.random.default_rng(1)
    cfg = TrainConfig(
        n_inducing=24, steps=400, eval_every=50, learning_rate=0.03, patience=1, val_fraction=0.0
    )
    result = train_gp(
        x[:320], y[:320], config=cfg, x_val=x[320:], y_val=3.0 * rng.standard_normal((80, 2))
    )
    assert result.stopped_early and result.steps_run == 50
    assert np.allclose(np.asarray(result.params.kernel.log_lengthscales), 0.0)
    assert result.history["val_nlpd"].shape == (1, 2)


def test_variance_grows_away_from_data(data, pred):
    _, _, x_test = data
    near = jnp.asarray(x_test[:8])
    far = jnp.asarray(x_test[:8] + 20.0 * (HIGH - LOW))  # far outside the box in every feature
    _, var_near = predict(pred, near)
    mean_far, var_far = predict(pred, far)
    prior = np.exp(np.asarray(pred.params.kernel.log_signal_var)) * np.asarray(pred.norm.y_std) ** 2
    assert np.all(np.asarray(var_far) > 20.0 * np.asarray(var_near))
    assert np.allclose(np.asarray(var_far), prior[None, :], rtol=1e-3)
    assert np.allclose(np.asarray(mean_far), np.asarray(pred.norm.y_mean)[None, :], atol=1e-3)
    # variance grows monotonically along a ray leaving the data
    ray = np.repeat(x_test[:1], 8, axis=0)
    ray[:, 0] = 15.0 + np.linspace(0.0, 70.0, 8)
    _, var_ray = predict(pred, jnp.asarray(ray))
    assert np.all(np.diff(np.asarray(var_ray)[:, 0]) > -1e-9)


def test_safe_cholesky_escalates_jitter():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    eig = np.array([2.0, 1.0, 0.5, 0.2, 0.1, -5e-4])  # indefinite by 5e-4 (round-off gone bad)
    k = jnp.asarray(q @ np.diag(eig) @ q.T)
    safe = jax.jit(safe_cholesky)
    chol, jitter = safe(k, 1.0)
    assert float(jitter) == pytest.approx(1e-3)
    assert np.allclose(np.asarray(chol @ chol.T), np.asarray(k) + 1e-3 * np.eye(6), atol=1e-12)
    _, jitter_ok = safe(jnp.eye(6), 1.0)
    assert float(jitter_ok) == JITTER_LADDER[0]
    chol_bad, jitter_bad = safe(-jnp.eye(6), 1.0)  # beyond repair: NaN, reported
    assert float(jitter_bad) == JITTER_LADDER[-1] and not np.all(np.isfinite(chol_bad))


def test_blocked_cholesky_and_triangular_inverse():
    """The block-recursive factorisation (M above the LAPACK leaf size) matches NumPy."""
    from festgp.gp.linalg import LEAF, cholesky, tri_inv

    rng = np.random.default_rng(9)
    n = 2 * LEAF + 3
    a = rng.standard_normal((n, n))
    k = a @ a.T + 0.1 * np.eye(n)
    chol = np.asarray(jax.jit(cholesky)(jnp.asarray(k)))
    assert np.allclose(chol, np.linalg.cholesky(k), atol=1e-10)
    inv = np.asarray(jax.jit(tri_inv)(jnp.asarray(chol)))
    assert np.allclose(inv @ chol, np.eye(n), atol=1e-10) and np.allclose(np.triu(inv, 1), 0.0)
    assert not np.all(np.isfinite(np.asarray(jax.jit(cholesky)(-jnp.asarray(k)))))


def test_numerically_safe_with_duplicates_and_tiny_lengthscale(data):
    """Every input repeated 4 times, inducing points duplicated, lengthscale 1e-4 or 1e4."""
    _, _, x_test = data
    rng = np.random.default_rng(2)
    base = sample(rng, N_ROWS // 4)
    x = np.repeat(base, 4, axis=0)
    y = residual(x)
    cfg = TrainConfig(
        n_inducing=24, steps=50, eval_every=50, learning_rate=0.03, init_lengthscale=1e-4
    )
    result = train_gp(x, y, config=cfg)
    mean, var = predict(result.predictor, jnp.asarray(x_test))
    assert np.all(np.isfinite(np.asarray(mean))) and np.all(np.isfinite(np.asarray(var)))
    assert np.all(np.isfinite(result.history["loss"])) and result.n_skipped_steps == 0
    assert set(np.asarray(result.predictor.jitter).tolist()) <= set(JITTER_LADDER)

    d = x.shape[1]
    xn = (x - x.mean(0)) / x.std(0)
    yn = (y - y.mean(0)) / y.std(0)
    z = np.repeat(xn[:3], 8, axis=0)  # 24 inducing points, 3 distinct
    for log_ell in (np.log(1e-4), np.log(1e4)):
        params = SGPRParams(
            kernel=SEKernel(jnp.full((2, d), log_ell), jnp.zeros(2)),
            log_noise_var=jnp.full(2, np.log(1e-8)),
            inducing=jnp.asarray(np.stack([z, z])),
        )
        p = build_predictor(params, result.predictor.norm, DEFAULT_FEATURES, xn, yn)
        m, v = predict(p, jnp.asarray(x_test))
        assert np.all(np.isfinite(np.asarray(m))) and np.all(np.asarray(v) > 0)
        assert np.all(np.asarray(p.jitter) >= JITTER_LADDER[0])


def _exact_log_ml(x, y, ell, sf2, sn2):
    d2 = np.sum(((x[:, None, :] - x[None, :, :]) / ell) ** 2, axis=-1)
    k = sf2 * np.exp(-0.5 * d2) + sn2 * np.eye(len(x))
    sign, logdet = np.linalg.slogdet(k)
    assert sign > 0
    return -0.5 * (y @ np.linalg.solve(k, y) + logdet + len(x) * np.log(2.0 * np.pi))


def test_bounds_against_the_exact_gp():
    """With Z = X both VFE and FITC equal the exact log marginal likelihood (R&W eq. 2.30);
    with fewer inducing points the VFE value stays below it (it is a lower bound)."""
    rng = np.random.default_rng(4)
    x = rng.standard_normal((12, 2))
    y = np.sin(x[:, 0]) + 0.1 * rng.standard_normal(12)
    ell, sf2, sn2 = np.array([0.8, 1.3]), 1.5, 0.05
    exact = _exact_log_ml(x, y, ell, sf2, sn2)

    def params(z):
        return SGPRParams(
            kernel=SEKernel(jnp.asarray(np.log(ell))[None], jnp.asarray([np.log(sf2)])),
            log_noise_var=jnp.asarray([np.log(sn2 - 1e-6)]),  # + NOISE_FLOOR = sn2
            inducing=jnp.asarray(z)[None],
        )

    xs, ys, ones = jnp.asarray(x), jnp.asarray(y)[:, None], jnp.ones(12)
    for method in ("vfe", "fitc"):
        value = float(bounds(params(x), xs, ys, ones, method)[0])
        assert value == pytest.approx(exact, abs=1e-3)
    z = x[np.arange(12) % 4]  # 4 distinct inducing inputs (same shape: no recompilation)
    sparse = float(bounds(params(z), xs, ys, ones, "vfe")[0])
    assert sparse < exact


def test_save_load_round_trip(tmp_path, data, trained, pred):
    _, _, x_test = data
    path = save_gp(tmp_path / "gp.npz", pred, trained[0].metadata())
    loaded = load_gp(path, expected=DEFAULT_FEATURES)
    m0, v0 = predict(pred, jnp.asarray(x_test))
    m1, v1 = predict(loaded, jnp.asarray(x_test))
    assert np.array_equal(np.asarray(m0), np.asarray(m1))
    assert np.array_equal(np.asarray(v0), np.asarray(v1))
    meta = read_metadata(path)
    assert meta["logs"] == ["synthetic"] and meta["rows"]["dropped_nonfinite"] == N_NAN
    assert meta["feature_names"] == list(DEFAULT_FEATURES.names)
    assert set(meta["hyperparameters"]) == {"dvy", "dr"} and meta["format_version"] == 1
    assert meta["training"]["date"] and meta["n_inducing"] == 24


def test_load_rejects_other_feature_set_or_version(tmp_path, pred):
    path = save_gp(tmp_path / "gp.npz", pred)
    with pytest.raises(GPError, match=r"version '1'; expected .*version '2'"):
        load_gp(path, expected=FeatureSet(version="2"))
    with pytest.raises(GPError, match=r"expected features \('vx', 'vy', 'r'\)"):
        load_gp(path, expected=FeatureSet(names=("vx", "vy", "r")))
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays["metadata"]))
    meta["format_version"] = FORMAT_VERSION + 1
    arrays["metadata"] = np.asarray(json.dumps(meta))
    other = tmp_path / "future.npz"
    np.savez(other, **arrays)
    with pytest.raises(GPError, match=rf"format version {FORMAT_VERSION + 1}.*reads version 1"):
        load_gp(other)
    with pytest.raises(GPError, match="not found"):
        load_gp(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(GPError, match="not a festgp GP file"):
        load_gp(tmp_path / "junk.npz")


def test_too_few_rows_is_a_clear_error():
    rng = np.random.default_rng(5)
    x = sample(rng, 30)
    x[:25, 0] = np.nan
    with pytest.raises(GPError, match=r"5 remain .* of 30 \(25 dropped as non-finite\)"):
        train_gp(x, residual(np.nan_to_num(x)), config=TrainConfig(min_rows=20))


def test_jacobians_match_finite_differences(data, pred):
    _, _, x_test = data
    x = jnp.asarray(x_test[:64])
    mean, var, jm, jv = mean_var_and_jacobians(pred, x)
    m_only, jm_only = mean_and_jacobian(pred, x)
    assert np.allclose(np.asarray(m_only), np.asarray(mean), atol=1e-12)
    m_ref, v_ref = predict(pred, x)
    assert np.allclose(np.asarray(mean), np.asarray(m_ref), atol=1e-12)
    assert np.allclose(np.asarray(var), np.asarray(v_ref), atol=1e-12)
    assert np.allclose(np.asarray(jm_only), np.asarray(jm), atol=1e-12)
    assert jm.shape == (64, 2, 5) and jv.shape == (64, 2, 5)
    fd_m, fd_v = np.zeros((64, 2, 5)), np.zeros((64, 2, 5))
    for d in range(5):
        h = 3e-4 * (HIGH[d] - LOW[d])  # larger steps lose to s_f^2 - k W k round-off
        step = jnp.zeros(5).at[d].set(h)
        mp, vp = predict(pred, x + step)
        mm, vm = predict(pred, x - step)
        fd_m[:, :, d] = (np.asarray(mp) - np.asarray(mm)) / (2 * h)
        fd_v[:, :, d] = (np.asarray(vp) - np.asarray(vm)) / (2 * h)
    scale_m = np.abs(fd_m).max() + 1e-12
    scale_v = np.abs(fd_v).max() + 1e-12
    assert np.max(np.abs(np.asarray(jm) - fd_m)) < 1e-5 * scale_m
    assert np.max(np.abs(np.asarray(jv) - fd_v)) < 1e-4 * scale_v


def test_predictor_in_jitted_model_and_casadi(data, pred):
    """The predictor is a PyTree argument of a jitted function of the vehicle state, and the
    same function evaluated with CasADi gives the same numbers."""
    casadi = pytest.importorskip("casadi")
    from festgp.physics.ops import casadi_ops

    x_state = jnp.array([0.0, 0.0, 0.1, 10.0, 0.2, 0.5, 0.05])  # X Y psi vx vy r delta
    u = jnp.array([1.0, 0.1])  # a, ddelta

    @jax.jit
    def corrected(p, xs, us):
        return residual_from_state(p, xs, us)[0]

    m = corrected(pred, x_state, u)
    feats = jnp.tile(jnp.array([10.0, 0.2, 0.5, 0.05, 1.0]), (64, 1))  # vx vy r delta a
    m_ref, v_ref = (a[0] for a in predict(pred, feats))
    assert np.allclose(np.asarray(m), np.asarray(m_ref), atol=1e-12)
    grad = jax.grad(lambda xs: jnp.sum(corrected(pred, xs, u)))(x_state)
    assert np.all(np.isfinite(np.asarray(grad))) and np.all(np.asarray(grad)[:3] == 0.0)

    ops = casadi_ops()
    xs, us = casadi.SX.sym("x", 7), casadi.SX.sym("u", 2)
    fn = casadi.Function("gp", [xs, us], list(residual_from_state(pred, xs, us, ops=ops)))
    cm, cv = fn(np.asarray(x_state), np.asarray(u))
    assert np.allclose(np.asarray(cm).ravel(), np.asarray(m_ref), rtol=1e-10, atol=1e-12)
    # the variance s_f^2 - k W k cancels to ~1e-4 s_f^2 near data: agreement to ~1e-9 relative
    assert np.allclose(np.asarray(cv).ravel(), np.asarray(v_ref), rtol=1e-7, atol=1e-14)


def test_features_from_state_layout():
    x = np.arange(7.0)[None] + 10.0  # X Y psi vx vy r delta = 10..16
    u = np.array([[20.0, 21.0]])  # a, ddelta
    from festgp.physics.ops import NUMPY

    f = FeatureSet(names=("vx", "vy", "r", "delta", "a", "ddelta")).from_state(x, u, NUMPY)
    assert f.tolist() == [[13.0, 14.0, 15.0, 16.0, 20.0, 21.0]]
    assert DEFAULT_FEATURES.output_state_indices == (4, 5)
    assert FeatureSet(outputs=("dvx", "dvy", "dr")).output_state_indices == (3, 4, 5)
    with pytest.raises(GPError, match="unknown GP features"):
        FeatureSet(names=("vx", "speed"))
    with pytest.raises(GPError, match=r"unknown GP outputs \['dpsi'\]"):
        FeatureSet(outputs=("dvx", "dpsi"))


def _linear_model(x, u, params, ops):
    """A stable linear toy model in the dynamic-bicycle layout (params unused)."""
    del params
    return ops.stack(
        [
            x[3],
            x[4],
            x[5],
            -0.5 * x[3] + u[0],
            -2.0 * x[4] - 0.5 * x[5] + 3.0 * x[6],
            -1.0 * x[4] - 3.0 * x[5] + 5.0 * x[6],
            u[1],
        ]
    )


def test_residual_targets_recover_a_missing_acceleration():
    """The log comes from the model plus constant accelerations (-0.3 m/s^2 on vx', 0.7 m/s^2 on
    vy', -0.4 rad/s^2 on r'); the targets recover those their outputs name; a time gap and a NaN
    row are dropped and counted."""
    from festgp.physics.integrators import rk4_step
    from festgp.physics.ops import NUMPY

    extra = np.array([0.0, 0.0, 0.0, -0.3, 0.7, -0.4, 0.0])

    def truth(x, u, params, ops):
        return _linear_model(x, u, params, ops) + extra

    n, dt = 60, 0.02
    t = np.arange(n) * dt
    t[30:] += 0.5  # a gap in the log between rows 29 and 30
    u = np.column_stack([np.sin(t), 0.2 * np.cos(3 * t)])
    x = np.zeros((n, 7))
    x[0, 3] = 8.0
    for k in range(n - 1):
        x[k + 1] = rk4_step(truth, x[k], u[k], None, t[k + 1] - t[k], NUMPY)
    x[45, 4] = np.nan
    feats, y, dropped = residual_targets(t, x, u, None, model=_linear_model)
    assert dropped == 3  # the gap, and both pairs touching row 45
    assert feats.shape == (n - 1 - 3, 5) and y.shape == (n - 1 - 3, 2)
    assert np.allclose(y, [0.7, -0.4], atol=0.02)
    with_vx = FeatureSet(outputs=("dvx", "dvy", "dr"))
    _, y, _ = residual_targets(t, x, u, None, feature_set=with_vx, model=_linear_model)
    assert np.allclose(y, [-0.3, 0.7, -0.4], atol=0.02)


def test_inducing_initialisation():
    rng = np.random.default_rng(6)
    x = rng.standard_normal((200, 3))
    a, b = kmeans_inducing(x, 20, seed=1), kmeans_inducing(x, 20, seed=1)
    assert a.shape == (20, 3) and np.array_equal(a, b)
    dup = np.repeat(rng.standard_normal((5, 3)), 10, axis=0)
    idx = greedy_variance_indices(dup, 20, SEKernel.init(3))
    assert len(idx) == 5 and len({tuple(r) for r in dup[idx]}) == 5


@pytest.fixture(scope="session")
def stream():
    """A lap after the friction drop, with measurement noise."""
    x = lap()
    return x, friction_drop(x) + 0.05 * np.random.default_rng(7).standard_normal((len(x), 2))


def test_online_dictionary_respects_capacity(data, pred, stream):
    x, y, _ = data
    xs, ys = stream
    cfg = OnlineConfig(capacity=40)
    dic = seed_dictionary(pred, x, y, cfg)
    assert dic.size == 20 and dic.counts["added"] == 0
    for start in range(0, len(xs), 60):  # a lap in five pieces
        dic = observe(dic, pred, xs[start : start + 60], ys[start : start + 60])
        assert dic.size <= 40
    assert dic.size == 40 and dic.counts["replaced"] > 0 and dic.counts["seen"] == len(xs)
    with pytest.raises(GPError, match="empty"):
        update(empty_dictionary(pred), pred)


def test_online_rejects_an_injected_outlier(pred):
    xs = lap()
    ys = residual(xs) + 0.05 * np.random.default_rng(8).standard_normal((len(xs), 2))
    ys[150, 0] += 25.0  # one glitch (m/s^2)
    xs[200, 2] = np.nan  # and a non-finite row
    dic = observe(empty_dictionary(pred), pred, xs, ys)
    assert dic.counts["flagged"] == 1 and dic.counts["rejected"] == 1
    assert dic.counts["confirmed"] == 0 and dic.counts["nonfinite"] == 1
    px, py = dic.points(pred)
    assert not np.any(np.all(np.isclose(px, xs[150]), axis=1))
    assert np.all(np.abs(py[:, 0]) < 15.0)


def test_online_update_adapts_after_a_friction_drop(data, pred, stream):
    x, y, _ = data
    xs, ys = stream
    region = xs[:, 2] > 0.5  # the corners where the grip dropped
    dic = seed_dictionary(pred, x, y)  # capacity 300, half seeded from the training rows
    dic = observe(dic, pred, xs, ys)  # one lap
    adapted = update(dic, pred)
    truth = friction_drop(xs)
    before = np.asarray(predict(pred, jnp.asarray(xs))[0]) - truth
    after = np.asarray(predict(adapted, jnp.asarray(xs))[0]) - truth
    rmse_before = np.sqrt(np.mean(before[region, 0] ** 2))
    rmse_after = np.sqrt(np.mean(after[region, 0] ** 2))
    assert rmse_after < 0.3 * rmse_before, (rmse_before, rmse_after)
    assert np.sqrt(np.mean(after[~region] ** 2)) < 0.3  # the rest stays usable
    assert dic.counts["confirmed"] > 10 and dic.size <= 300
    assert np.array_equal(np.asarray(adapted.params.inducing), np.asarray(pred.params.inducing))
