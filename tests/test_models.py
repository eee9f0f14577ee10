"""Vehicle models tested against vehicle dynamics: steady-state cornering, low-speed kinematic
limit, symmetry, straight-line running, discretisation (thesis 4.6), gradients, back ends."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from festgp.physics.dynamic import (
    IR,
    IVX,
    IVY,
    dynamic_bicycle,
    slip_angles,
    understeer_gradient,
)
from festgp.physics.integrators import discretize, rollout
from festgp.physics.kinematic import kinematic_bicycle
from festgp.physics.ops import JAX, NUMPY, casadi_ops


def _pure_dynamic(params):
    """The same car with the low-speed kinematic blend switched off."""
    s = dataclasses.replace(params.settings, blend_speed_low_mps=-2.0, blend_speed_high_mps=-1.0)
    return dataclasses.replace(params, settings=s)


@pytest.fixture(scope="module")
def steady_state():
    """Newton solve of v_y' = r' = 0 at fixed v_x, delta and a = 0 (jitted once)."""

    def residual(z, vx, delta, params):
        x = jnp.array([0.0, 0.0, 0.0, vx, z[0], z[1], delta])
        return dynamic_bicycle(x, jnp.zeros(2), params)[jnp.array([IVY, IR])]

    @jax.jit
    def solve(vx, delta, params):
        def newton(_, z):
            j = jax.jacfwd(residual)(z, vx, delta, params)
            return z - jnp.linalg.solve(j, residual(z, vx, delta, params))

        z = jnp.array([0.0, vx * delta / params.chassis.wheelbase_m])
        return jax.lax.fori_loop(0, 30, newton, z)  # one compiled Newton step, not 30 unrolled

    return solve


@pytest.mark.parametrize("vx", [6.0, 10.0, 15.0, 20.0, 25.0])
def test_steady_state_yaw_rate_matches_linear_theory(params, steady_state, vx):
    """r = v_x delta / (L + K v_x^2) with K from the parameters (Gillespie eq. 6-15), small slip."""
    delta = np.deg2rad(0.3)
    vy, r = steady_state(vx, delta, params)
    k = float(understeer_gradient(vx, params))
    r_theory = vx * delta / (params.chassis.wheelbase_m + k * vx**2)
    assert float(r) == pytest.approx(r_theory, rel=0.02)
    # Understeer/oversteer shows as the sign of K: with a more grippy rear the car understeers.
    assert np.isfinite(float(vy))


def test_understeer_gradient_sign_follows_axle_stiffness(params, steady_state):
    vx, delta = 15.0, np.deg2rad(0.3)
    weak_front = dataclasses.replace(
        params, tyre_front=dataclasses.replace(params.tyre_front, pky1=0.7 * params.tyre_front.pky1)
    )
    k_base = float(understeer_gradient(vx, params))
    assert float(understeer_gradient(vx, weak_front)) > k_base + 8e-4  # clearly more understeer
    _, r_weak = steady_state(vx, delta, weak_front)
    _, r_base = steady_state(vx, delta, params)
    assert float(r_weak) < float(r_base)  # understeer: less yaw rate for the same steer
    k = float(understeer_gradient(vx, weak_front))
    r_theory = vx * delta / (params.chassis.wheelbase_m + k * vx**2)
    assert float(r_weak) == pytest.approx(r_theory, rel=0.02)


@pytest.mark.parametrize("delta", [0.1, 0.3])
def test_low_speed_dynamic_matches_kinematic(params, delta):
    """At 2 m/s the pure dynamic model (no blend) drives the kinematic model's path.

    Path curvature r / |v| at steady state equals the kinematic cos(beta) tan(delta) / L
    (thesis 4.7: at low speed the models coincide).
    """
    dt, n = 0.002, 2500  # 5 s
    us = jnp.zeros((n, 2)).at[:250, 1].set(delta / 0.5)  # steer in 0.5 s, then hold
    dyn = rollout(
        discretize(dynamic_bicycle, "rk4", dt),
        jnp.array([0, 0, 0, 2.0, 0, 0, 0]),
        us,
        _pure_dynamic(params),
    )
    kin = rollout(
        discretize(kinematic_bicycle, "rk4", dt), jnp.array([0, 0, 0, 2.0, 0]), us, params
    )
    speed = float(jnp.hypot(dyn[-1, IVX], dyn[-1, IVY]))
    beta = np.arctan(params.chassis.lr_m * np.tan(delta) / params.chassis.wheelbase_m)
    curvature_kin = np.cos(beta) * np.tan(delta) / params.chassis.wheelbase_m
    assert float(dyn[-1, IR]) / speed == pytest.approx(curvature_kin, rel=0.005)
    if delta <= 0.1:
        err = np.linalg.norm(np.asarray(dyn[:, :2] - kin[:, :2]), axis=1)
        assert err.max() < 0.02  # m after 10 m


def test_blended_model_is_kinematic_at_walking_speed(params):
    """Below the blend speed the state stays on the kinematic manifold
    v_y = v_x l_r tan(delta) / L, r = v_x tan(delta) / L, and the path curvature is kinematic."""
    dt, n = 0.01, 400
    us = jnp.zeros((n, 2)).at[:50, 1].set(0.4).at[:, 0].set(0.3)
    dyn = rollout(
        discretize(dynamic_bicycle, "rk4", dt), jnp.array([0, 0, 0, 1.0, 0, 0, 0]), us, params
    )
    assert float(dyn[-1, IVX]) < params.settings.blend_speed_low_mps
    wb, lr = params.chassis.wheelbase_m, params.chassis.lr_m
    tan_d = jnp.tan(dyn[:, 6])
    np.testing.assert_allclose(dyn[:, IR], dyn[:, IVX] * tan_d / wb, atol=1e-9)
    np.testing.assert_allclose(dyn[:, IVY], dyn[:, IVX] * lr * tan_d / wb, atol=1e-9)
    kin = rollout(
        discretize(kinematic_bicycle, "rk4", dt), jnp.array([0, 0, 0, 1.0, 0]), us, params
    )
    beta = np.arctan(lr * np.tan(0.2) / wb)
    kappa_kin = float(kin[-1, 3] * np.cos(beta) * np.tan(0.2) / wb) / float(kin[-1, 3])
    kappa_dyn = float(dyn[-1, IR] / jnp.hypot(dyn[-1, IVX], dyn[-1, IVY]))
    assert kappa_dyn == pytest.approx(kappa_kin, rel=1e-6)


def test_straight_line_with_zero_steering(params, dyn_rk4_50ms):
    x0 = jnp.array([0.0, 0.0, 0.0, 12.0, 0.0, 0.0, 0.0])
    us = jnp.zeros((40, 2)).at[:, 0].set(1.5)
    xs = jax.jit(rollout, static_argnums=0)(dyn_rk4_50ms, x0, us, params)
    np.testing.assert_allclose(xs[:, 1:3], 0.0, atol=1e-12)  # Y, psi
    np.testing.assert_allclose(xs[:, IVY : IR + 1], 0.0, atol=1e-12)  # v_y, r
    t = np.arange(41) * 0.05
    np.testing.assert_allclose(xs[:, 0], 12.0 * t + 0.75 * t**2, rtol=1e-9)
    np.testing.assert_allclose(xs[:, IVX], 12.0 + 1.5 * t, rtol=1e-12)


def test_mirror_symmetry(params, dyn_rk4_50ms):
    x0 = jnp.array([0.0, 0.0, 0.0, 14.0, 0.0, 0.0, 0.0])
    us = jnp.stack([jnp.linspace(1.0, -2.0, 40), 0.4 * jnp.sin(jnp.arange(40) / 5.0)], axis=1)
    mirror = jnp.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0, -1.0])
    left = rollout(dyn_rk4_50ms, x0, us, params)
    right = rollout(dyn_rk4_50ms, x0, us * jnp.array([1.0, -1.0]), params)
    np.testing.assert_allclose(right, left * mirror, atol=1e-10)
    assert float(jnp.max(jnp.abs(left[:, IR]))) > 0.3  # the manoeuvre is not trivial


def test_euler_oscillates_at_50ms_and_rk4_does_not(params):
    """Thesis 4.6: explicit Euler at dt = 50 ms makes the yaw rate jump between extremes."""
    x0 = jnp.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    us = jnp.zeros((40, 2)).at[:2, 1].set(0.5)  # steer 0.05 rad in 0.1 s, then hold
    fine = rollout(discretize(dynamic_bicycle, "rk4", 0.001), x0, jnp.repeat(us, 50, 0), params)

    def sign_changes(xs):
        d = np.diff(np.asarray(xs[5:, IR]))
        return int(np.sum(np.sign(d[1:]) != np.sign(d[:-1])))

    euler = rollout(discretize(dynamic_bicycle, "euler", 0.05), x0, us, params)
    rk4 = rollout(discretize(dynamic_bicycle, "rk4", 0.05), x0, us, params)
    assert sign_changes(euler) > 20
    assert sign_changes(rk4) <= 1
    assert float(rk4[-1, IR]) == pytest.approx(float(fine[-1, IR]), rel=0.01)
    assert float(jnp.max(jnp.abs(euler[:, IR] - fine[::50, IR]))) > 0.1  # rad/s swings


@pytest.mark.parametrize("vx", [2.0, 5.0, 8.0, 15.0, 28.0])
def test_rk4_with_substeps_is_accurate_at_mpc_step(params, dyn_rk4_50ms, vx):
    """The MPC's discretisation (RK4, 50 ms, 4 substeps) follows a 1 ms reference over 2 s."""
    x0 = jnp.array([0.0, 0.0, 0.0, vx, 0.0, 0.0, 0.0])
    us = jnp.zeros((40, 2)).at[:4, 1].set(0.25 * 8.0 / max(vx, 8.0))
    coarse = rollout(dyn_rk4_50ms, x0, us, params)
    fine = rollout(discretize(dynamic_bicycle, "rk4", 0.001), x0, jnp.repeat(us, 50, 0), params)
    np.testing.assert_allclose(
        coarse[:, IR], fine[::50, IR], atol=0.01 * float(fine[-1, IR]) + 1e-3
    )
    assert np.max(np.linalg.norm(coarse[:, :2] - fine[::50, :2], axis=1)) < 0.05


def test_finite_at_standstill_and_gradients_through_40_steps(params, dyn_rk4_50ms):
    x0 = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    us = jnp.stack([jnp.full(40, 3.0), jnp.full(40, 0.2)], axis=1)

    def loss(p, x0, us):
        xs = rollout(dyn_rk4_50ms, x0, us, p)
        return jnp.sum(xs[-1, :2] ** 2) + jnp.sum(xs[:, IR] ** 2)

    value, (gp, gx, gu) = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))(params, x0, us)
    assert np.isfinite(float(value))
    for leaf in jax.tree_util.tree_leaves((gp, gx, gu)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert abs(float(gp.chassis.lr_m)) > 0.0 and abs(float(gp.tyre_rear.pky1)) > 0.0
    alpha_f, alpha_r = slip_angles(x0, params)
    assert np.isfinite(float(alpha_f)) and np.isfinite(float(alpha_r))


def test_jit_and_vmap_agree_with_eager(params, dyn_rk4_50ms):
    key = jax.random.PRNGKey(0)
    xs = jnp.zeros((64, 7)) + jax.random.uniform(key, (64, 7), minval=-1.0, maxval=1.0)
    xs = xs.at[:, IVX].set(jnp.linspace(0.0, 25.0, 64))
    us = jax.random.uniform(key, (64, 2), minval=-1.0, maxval=1.0)
    batched = jax.vmap(dyn_rk4_50ms, in_axes=(0, 0, None))(xs, us, params)
    eager = jnp.stack(
        [
            discretize(dynamic_bicycle, "rk4", 0.05, 4)(x, u, params)
            for x, u in zip(xs[:5], us[:5], strict=True)
        ]
    )
    np.testing.assert_allclose(batched[:5], eager, rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(np.asarray(batched)))


def test_casadi_backend_evaluates_the_same_model(params):
    import casadi as ca

    ops = casadi_ops()
    step = discretize(dynamic_bicycle, "rk4", 0.05, 4)
    x, u = ca.SX.sym("x", 7), ca.SX.sym("u", 2)
    f = ca.Function("step", [x, u], [step(x, u, params, ops)])
    for vx in (0.5, 4.0, 12.0, 25.0):
        x0 = np.array([1.0, -2.0, 0.3, vx, 0.2, 0.4, 0.1])
        u0 = np.array([0.7, -0.3])
        want = np.asarray(step(jnp.asarray(x0), jnp.asarray(u0), params))
        np.testing.assert_allclose(np.asarray(f(x0, u0)).ravel(), want, rtol=1e-10, atol=1e-10)


def test_ops_vector_members_agree_across_back_ends():
    """column, asarray, dot, quad_form, sumsqr, index_add and repeat give the same numbers with
    JAX, NumPy and CasADi; JAX traces the repeated body once, CasADi unrolls it."""
    import casadi as ca

    v = np.array([0.5, -1.5, 2.0])
    b = np.array([0.3, 0.7, -0.2])
    w = np.array([[2.0, 0.1, 0.0], [0.1, 1.0, 0.3], [0.0, 0.3, 3.0]])
    want = {
        "column": v[1],
        "dot": v @ b,
        "quad": v @ w @ v,
        "sumsqr": v @ v,
        "index_add": np.array([0.5, -1.0, 1.75]),
        "repeat": 0.5**3 * v + 3.0 * (0.5**2 + 0.5 + 1.0),
    }
    sym = ca.SX.sym("v", 3)
    for ops in (JAX, NUMPY, casadi_ops()):
        calls = []

        def body(x, ops=ops, calls=calls):
            calls.append(1)
            return 0.5 * x + 3.0

        x = sym if ops.name == "casadi" else jnp.asarray(v) if ops is JAX else v
        exprs = {
            "column": ops.column(x, 1),
            "dot": ops.dot(x, ops.asarray(jnp.asarray(b))),
            "quad": ops.quad_form(x, ops.asarray(jnp.asarray(w))),
            "sumsqr": ops.sumsqr(x),
            "index_add": ops.index_add(x, (1, 2), ops.stack([0.5, -0.25])),
            "repeat": ops.repeat(body, 3, x),
        }
        if ops.name == "casadi":
            fn = ca.Function("f", [sym], list(exprs.values()))
            got = dict(zip(exprs, (np.asarray(r).ravel() for r in fn(v)), strict=True))
        else:
            got = {k: np.asarray(e) for k, e in exprs.items()}
        for k, value in want.items():
            np.testing.assert_allclose(got[k].ravel(), np.ravel(value), rtol=1e-14, err_msg=k)
        assert len(calls) == (1 if ops is JAX else 3), ops.name
    batch = np.arange(6.0).reshape(2, 3)
    assert JAX.column(jnp.asarray(batch), 2).tolist() == NUMPY.column(batch, 2).tolist() == [2, 5]
    assert len(JAX.repeat(lambda x: [*x, 1], 1, [])) == 1  # n = 1: one plain call, no loop
