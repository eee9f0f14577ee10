"""The real-time MPC: problem and QP consistency, delay compensation, fallbacks, closed loop.

The solver is compiled once per problem (cached in festgp.mpc.rti), so the controllers built here
share one compilation. Closed-loop runs are short (a lap or a few seconds).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from festgp.control.base import StateEstimate
from festgp.mpc.config import MPCConfigError, load_mpc_config
from festgp.mpc.controller import MPCController
from festgp.mpc.delay import CommandBuffer, DelayPredictor
from festgp.mpc.problem import IVS, NW, NZ, OCP
from festgp.mpc.qp import stage_linearization
from festgp.mpc.reference import stage_parameters
from festgp.mpc.rti import RTIResult, RTISolver
from festgp.physics.dynamic import dynamic_bicycle
from festgp.physics.integrators import discretize
from festgp.physics.linear import linear_bicycle
from festgp.sim.config import load_plant_config
from festgp.sim.plant import DoubleTrackPlant
from festgp.sim.runner import run_closed_loop
from festgp.track import load_track


@pytest.fixture(scope="module")
def cfg():
    return load_mpc_config()


@pytest.fixture(scope="module")
def ocp(cfg, params):
    return OCP.build(cfg, params)


@pytest.fixture(scope="module")
def solver(ocp, params):
    return RTISolver(ocp, params)


def _guess(ocp, track, s0=40.0, v=8.0, noise=0.0, seed=0):
    n = ocp.n
    s_abs = s0 + v * ocp.dt * np.arange(n + 1)
    smp = track.interpolate(s_abs)
    origin = np.asarray(smp.xy[0])
    rng = np.random.default_rng(seed)
    z = np.zeros((n + 1, NZ))
    z[:, 0:2] = smp.xy - origin
    z[:, 2] = smp.psi
    z[:, 3] = v
    z[:, 7] = s_abs - s0
    z[:, 4:7] += rng.normal(0, noise * 0.05, (n + 1, 3))
    w = np.zeros((n, NW))
    w[:, IVS] = v
    p = stage_parameters(track, s_abs[1:], np.full(n, 12.0), origin_xy=origin, s_origin=s0)
    return z, w, p


# ------------------------------------------------------------------ configuration
def test_config_rejects_unknown_keys_and_bad_choices(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("cost: {kind: tracking, contuor_weight: 1.0}\n")
    with pytest.raises(MPCConfigError, match="contuor_weight"):
        load_mpc_config(bad)
    bad.write_text("delay: {mode: sometimes}\n")
    with pytest.raises(MPCConfigError, match=r"delay\.mode"):
        load_mpc_config(bad)
    bad.write_text("horizon: {steps: 1}\n")
    with pytest.raises(MPCConfigError, match=r"horizon\.steps"):
        load_mpc_config(bad)


def test_default_config_is_the_thesis_horizon(cfg):
    assert (cfg.horizon.steps, cfg.horizon.dt_s) == (40, 0.05)
    assert cfg.constraints.lateral_max == 1.5 and cfg.constraints.lateral_limit == "vy"


# ------------------------------------------------------------------ model and QP consistency
def test_rk4_with_two_substeps_follows_a_fine_reference(params):
    """The MPC's 2-substep RK4 at 50 ms against 1 ms RK4 over 1 s: within 2 % of the yaw rate."""
    coarse = jax.jit(discretize(dynamic_bicycle, "rk4", 0.05, 2))
    fine = jax.jit(discretize(dynamic_bicycle, "rk4", 0.001, 1))
    for v in (2.0, 4.0, 6.0, 12.0, 25.0):
        x = jnp.array([0.0, 0.0, 0.0, v, 0.0, 0.0, 0.08])
        u = jnp.array([0.0, 0.0])
        xc, xf = x, x
        for _ in range(20):
            xc = coarse(xc, u, params)
        for _ in range(1000):
            xf = fine(xf, u, params)
        assert abs(float(xc[5] - xf[5])) <= 0.02 * abs(float(xf[5])) + 1e-3, v


def test_reduced_tangent_model_jacobian_is_exact(ocp, params):
    rng = np.random.default_rng(1)
    lo_z, hi_z = [-5, -5, -3, 0.5, -1, -1, -0.3, -5], [5, 5, 3, 25, 1, 1, 0.3, 5]
    z = rng.uniform(lo_z, hi_z, (6, NZ))
    z1 = rng.uniform(lo_z, hi_z, (6, NZ))
    w = rng.uniform([-5, -1, 0, 0, 0, 0, 0], [5, 1, 20, 1, 1, 1, 1], (6, NW))
    p = rng.uniform([-5, -5, -3, -0.1, -5, 1, 1, 5, 100], [5, 5, 3, 0.1, 5, 2, 2, 15, 200], (6, 9))
    _, a, b, *_ = jax.jit(stage_linearization(ocp, params))(z, w, z1, p)
    full = jax.jit(jax.vmap(jax.jacfwd(lambda zz, ww: ocp.dynamics(zz, ww, params), (0, 1))))
    for k, (full_a, full_b) in enumerate(zip(*full(z, w), strict=True)):
        np.testing.assert_allclose(a[k], full_a, atol=1e-12)
        np.testing.assert_allclose(b[k], full_b[:, :3], atol=1e-12)
        assert np.all(np.asarray(full_b[:, 3:]) == 0.0)


def test_assembled_qp_is_the_linearised_nlp(ocp, params, track, solver):
    """q.d and A.d predict the first-order change of the NLP cost, constraints and dynamics."""
    z, w, p = _guess(ocp, track, noise=1.0)
    w[:, 0] = np.linspace(-2, 2, ocp.n)
    w[:, 3:] = 0.1
    px, q, ax, lo, _, _ = solver.assemble(z, w, p, z[0], 0.0, params)
    st = solver.structure
    a_mat = st.a_pattern.copy()
    a_mat.data = np.asarray(ax)

    def nlp(zz, ww):
        stage = jax.vmap(lambda z1, w1, p1: ocp.stage_cost(z1, w1, p1, params))
        cons = jax.vmap(lambda z1, w1, p1: ocp.constraints(z1, w1, p1, params))
        dyn = jax.vmap(lambda z0, w0: ocp.dynamics(z0, w0, params))
        return (
            float(jnp.sum(stage(zz[1:], ww, p))),
            np.asarray(cons(zz[1:], ww, p)),
            np.asarray(dyn(zz[:-1], ww) - zz[1:]),
        )

    c0, h0, d0 = nlp(z, w)
    eps = 1e-6
    d = np.random.default_rng(2).normal(0, 1, st.n_var) * eps
    dz, dw = st.split(d)
    c1, h1, d1 = nlp(z + dz, w + dw)
    ad = a_mat @ d
    a, b = st.rows["stage"]
    assert abs((c1 - c0) - float(np.asarray(q) @ d)) < 1e-3 * abs(c1 - c0) + 1e-10
    np.testing.assert_allclose(ad[a:b], (h1 - h0).ravel(), atol=1e-2 * eps * 100)
    a, b = st.rows["dynamics"]
    np.testing.assert_allclose(ad[a:b], -(d1 - d0).ravel(), atol=1e-3 * eps * 100)
    np.testing.assert_allclose(np.asarray(lo)[a:b], d0.ravel(), atol=1e-12)
    p_mat = st.p_pattern.copy()
    p_mat.data = np.asarray(px)
    assert sp.tril(p_mat, -1).nnz == 0  # OSQP takes the upper triangle


def test_rti_converges_and_respects_bounds(cfg, params, track):
    tight = {"time_budget_ms": 1e5, "osqp_eps_abs": 1e-6, "osqp_eps_rel": 1e-6}
    ocp = OCP.build(cfg.replace(solver={**tight, "osqp_max_iter": 5000}), params)
    solver = RTISolver(ocp, params)
    z, w, p = _guess(ocp, track)
    res = solver.solve(z, w, p, z[0], 0.0, params, iterations=30, tol=1e-4)
    assert res.ok, res.status
    assert res.step_norm < 1e-2
    assert np.all(res.w >= ocp.w_lower - 1e-9) and np.all(res.w <= ocp.w_upper + 1e-9)
    assert np.all(np.abs(res.z[1:, 6]) <= ocp.steer_max_rad + 1e-3)
    jerk = np.diff(np.concatenate([[0.0], res.w[:, 0]]))
    assert np.all(np.abs(jerk) <= ocp.jerk_step_mps2 + 1e-2)
    # the car accelerates towards the 12 m/s target and stays inside the (soft) track limits
    assert res.z[-1, 3] > 10.0
    h = np.array([ocp.constraints(res.z[k + 1], res.w[k], p[k], params) for k in range(ocp.n)])
    assert np.all(h >= ocp.h_lower - 1e-2) and np.all(h <= ocp.h_upper + 1e-2)
    assert np.max(res.w[:, 3:]) < 0.05  # slacks (almost) unused


def test_piqp_and_osqp_solve_the_same_qp(ocp, params, track, solver):
    """Both QP backends on one assembled QP (active bounds: a start outside a 0.3 m band) agree
    to their tolerances."""
    from festgp.mpc.qp_backends import OSQPBackend, PIQPBackend

    z, w, p = _guess(ocp, track, noise=1.0)
    p[:, 5:7] = ocp.config.constraints.track_margin_m + 0.3
    x0 = z[0].copy()
    x0[0:2] += 0.8 * np.array([-np.sin(z[0, 2]), np.cos(z[0, 2])])  # starts 0.5 m outside
    px, q, ax, lo, hi, _ = (np.asarray(v) for v in solver.assemble(z, w, p, x0, 0.0, params))
    tight = ocp.config.solver
    tight = dataclasses.replace(
        tight, osqp_eps_abs=1e-7, osqp_eps_rel=1e-7, osqp_max_iter=50000, piqp_eps_abs=1e-8,
        piqp_eps_rel=1e-8, piqp_eps_gap=1e-8, piqp_max_iter=100,
    )  # fmt: skip
    a = PIQPBackend(solver.structure, tight, 1.0).solve(px, q, ax, lo, hi, 1.0, None)
    b = OSQPBackend(solver.structure, tight, 10.0).solve(px, q, ax, lo, hi, 10.0, None)
    assert a.status == "solved" and b.status == "solved", (a.status, b.status)
    assert a.iterations < 40  # an interior-point method: tens of iterations, not hundreds
    np.testing.assert_allclose(a.x, b.x, atol=2e-3)
    a_mat = solver.structure.a_pattern.copy()
    a_mat.data = ax
    act = a_mat @ a.x
    assert np.all(act >= lo - 1e-6) and np.all(act <= hi + 1e-6)  # PIQP's split rows all hold
    _, dw = solver.structure.split(a.x)
    assert np.max((w + dw)[:, 3]) > 1e-3  # the tight track is active (its slack is used)


def test_power_limit_is_soft_with_the_friction_slack(ocp, params):
    """6 m/s^2 at 70 m/s (the speed of a diverged plan's tail) needs more than the 80 kW: the
    power row is violated without slack and satisfied by the friction/power slack (as a hard row
    it made such QPs infeasible)."""
    from festgp.mpc.problem import H_NAMES, ISIG_F, PFRIC

    z = np.zeros(NZ)
    z[3] = 70.0
    w = np.zeros(NW)
    w[0] = 6.0
    p = np.zeros(12)
    p[PFRIC] = 1.0
    row = H_NAMES.index("power")
    h0 = float(ocp.constraints(z, w, p, params)[row])
    assert h0 > ocp.h_upper[row]
    w[ISIG_F] = h0 + 0.1
    assert float(ocp.constraints(z, w, p, params)[row]) <= ocp.h_upper[row]


def test_speed_over_target_caps_the_speed_softly(cfg, params):
    """constraints.speed_over_target_mps: the speed row binds at v_target + 0.5 m/s (slack: the
    stop slack); off (0), only the top speed does."""
    from festgp.mpc.problem import H_NAMES, ISIG_S, PFRIC, PSEND, PV

    def build(over):
        c = dataclasses.replace(cfg.constraints, speed_over_target_mps=over)
        return OCP.build(dataclasses.replace(cfg, constraints=c), params)

    capped, ocp = build(0.5), build(0.0)
    row = H_NAMES.index("speed_max")
    z, w, p = np.zeros(NZ), np.zeros(NW), np.zeros(12)
    p[PFRIC], p[PV], p[PSEND] = 1.0, 10.0, 1.0e4

    def h(problem, v, slack=0.0):
        z[3], w[ISIG_S] = v, slack
        return float(problem.constraints(z, w, p, params)[row]) - problem.h_upper[row]

    assert h(capped, 10.4) < 0.0 < h(capped, 10.6)
    assert h(capped, 10.6, slack=0.2) <= 0.0
    assert h(ocp, 10.6) < 0.0 and h(ocp, ocp.v_max_mps + 0.1) > 0.0
    with pytest.raises(MPCConfigError, match="speed_over_target_mps"):
        MPCController(params, constraints={"speed_over_target_mps": -1.0})


def test_outer_track_margin_covers_the_off_tracking_corner(ocp, params):
    """In a corner of radius R the outer front corner (l ahead, h out) lies
    sqrt((R + h)^2 + l^2) - (R + h) outside the CoG's circle: the outer (right in a left turn)
    track row is tighter by that, within 2 mm for R >= 4 m; the inner row and straights are not."""
    from festgp.mpc.problem import H_NAMES, PFRIC, PKAPPA, PWL, PWR
    from festgp.sim.metrics import Footprint

    c = ocp.config.constraints
    l, h = c.footprint_front_m, c.footprint_half_width_m
    fp = Footprint()  # the defaults are the footprint the simulator counts cones with
    assert l == pytest.approx(0.5 * fp.length_m + fp.offset_m) and h == 0.5 * fp.width_m
    right, left = H_NAMES.index("track_right"), H_NAMES.index("track_left")
    z, w = np.zeros(NZ), np.zeros(NW)
    p = np.zeros(12)
    p[PWL] = p[PWR] = 1.75
    p[PFRIC] = 1.0

    def rows(kappa):
        p[PKAPPA] = kappa
        hv = np.asarray(ocp.constraints(z, w, p, params))
        return float(hv[right]), float(hv[left])

    straight = rows(0.0)
    for radius in (4.0, 5.35, 20.0):
        exact = math.hypot(radius + h, l) - (radius + h)
        r_row, l_row = rows(1.0 / radius)  # left turn: the right side is outside
        assert straight[0] - r_row == pytest.approx(exact, abs=2e-3)
        assert l_row == pytest.approx(straight[1])
        r_row, l_row = rows(-1.0 / radius)  # mirrored
        assert l_row - straight[1] == pytest.approx(exact, abs=2e-3)
        assert r_row == pytest.approx(straight[0])


def test_assembler_refuses_other_vehicle_parameters(ocp, params, track, solver):
    z, w, p = _guess(ocp, track)
    other = jax.tree_util.tree_map(lambda v: v * 1.01, params)
    with pytest.raises(ValueError, match="other vehicle parameters"):
        solver.assemble(z, w, p, z[0], 0.0, other)


def test_with_the_vehicle_an_argument_the_assembler_takes_other_values_not_structures(
    params, track
):
    """solver.vehicle_argument: vehicle values are arguments of the compiled assembly (a fitted
    car, another grip); parameters of another structure are refused."""
    import dataclasses

    from festgp.physics.tyre import LinearTyre

    cfg = load_mpc_config().replace(solver={"vehicle_argument": True})
    ocp = OCP.build(cfg, params)
    solver = RTISolver(ocp, params)
    z, w, p = _guess(ocp, track)
    other = jax.tree_util.tree_map(lambda v: v * 1.01, params)
    base = solver.assemble(z, w, p, z[0], 0.0, params)
    moved = solver.assemble(z, w, p, z[0], 0.0, other)
    pairs = zip(base[:5], moved[:5], strict=True)  # (Px, q, Ax, l, u): the other vehicle's QP
    assert any(not np.allclose(np.asarray(a), np.asarray(b)) for a, b in pairs)
    linear = dataclasses.replace(params, tyre_front=LinearTyre(50000.0))
    with pytest.raises(ValueError, match="another structure"):
        solver.assemble(z, w, p, z[0], 0.0, linear)


# ------------------------------------------------------------------ delay compensation
def test_command_buffer_returns_the_command_in_force():
    buf = CommandBuffer()
    buf.clear(0.1)
    buf.push(1.0, 2.0, 0.2)
    buf.push(1.05, -1.0, 0.3)
    a, d = buf.at([0.9, 1.0, 1.02, 1.2])
    np.testing.assert_allclose(a, [0.0, 2.0, 2.0, -1.0])
    np.testing.assert_allclose(d, [0.1, 0.2, 0.2, 0.3])


def test_delay_predictor_integrates_the_sent_commands(params):
    pred = DelayPredictor(params, 0.01)
    buf = CommandBuffer()
    buf.clear(0.0)
    buf.push(0.0, 2.0, 0.0)
    x = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    out, horizon = pred.predict(x, pose_time_s=0.0, time_s=0.1, actuation_s=0.15, buffer=buf)
    assert horizon == pytest.approx(0.25)
    assert out[0] == pytest.approx(10.0 * 0.25 + 0.5 * 2.0 * 0.25**2, rel=1e-3)  # straight line
    same, h0 = pred.predict(x, 0.1, 0.1, 0.0, buf)
    assert h0 == 0.0 and np.allclose(same, x)
    # beyond the first compiled scan length (16 steps): 0.55 s is 55 steps
    far, h2 = pred.predict(x, pose_time_s=0.0, time_s=0.4, actuation_s=0.15, buffer=buf)
    assert h2 == pytest.approx(0.55)
    assert far[0] == pytest.approx(10.0 * 0.55 + 0.5 * 2.0 * 0.55**2, rel=1e-3)


def test_fresh_velocities_replace_the_prediction_at_the_estimate_time(params):
    """A wheel-speed v_x measured at time_s already holds the acceleration since the pose: the
    prediction takes it there and integrates only the actuation time onto it."""
    pred = DelayPredictor(params, 0.01)
    buf = CommandBuffer()
    buf.clear(0.0)
    buf.push(0.0, 2.0, 0.0)
    x = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0])  # pose (and its v_x) at t = 0
    fresh = {3: 10.2, 5: 0.0}  # v_x measured at t = 0.1: 10 + 2 x 0.1
    out, horizon = pred.predict(x, 0.0, 0.1, 0.15, buf, fresh=fresh)
    assert horizon == pytest.approx(0.25)
    assert out[3] == pytest.approx(10.2 + 2.0 * 0.15, rel=1e-4)
    assert out[0] == pytest.approx(10.0 * 0.25 + 0.5 * 2.0 * 0.25**2, rel=1e-3)
    held, _ = pred.predict(x, 0.0, 0.1, 0.15, buf, fresh={3: 10.0})
    assert held[3] == pytest.approx(10.0 + 2.0 * 0.15, rel=1e-4)  # nothing added twice
    # no actuation time, and the pose's age fills the scan exactly: taken at its end
    now, h = pred.predict(x, 0.0, 0.08, 0.0, buf, fresh={3: 10.2})
    assert h == pytest.approx(0.08) and now[3] == 10.2
    assert now[0] == pytest.approx(10.0 * 0.08 + 0.5 * 2.0 * 0.08**2, rel=1e-3)


def test_target_speed_brakes_and_drives_within_the_acceleration_bounds(params, track):
    """The target speed asks for no more than accel_min/accel_max (drag aside): the plain QSS
    profile brakes on grip alone, far harder than the MPC may."""
    c = MPCController(params, constraints={"accel_min_mps2": -8.0, "accel_max_mps2": 5.0})
    c.reset(track)
    v = c.speed.v_ref / c.speed.caution
    a = np.diff(v**2) / (2.0 * track.spacing)
    ch, aero = params.chassis, params.aero
    drag = float(aero.drag_area_m2 * aero.dynamic_pressure(v.max()) / ch.mass_kg)  # helps braking
    assert a.min() >= -8.0 - drag - 1e-6 and a.max() <= 5.0 + 1e-6
    assert a.min() < -7.0  # the bound is used, not only respected


# ------------------------------------------------------------------ fallbacks
def _estimate(track, t=1.0, v=6.0, **kw):
    x, y, yaw = track.start_pose
    base = dict(
        time_s=t,
        pose_time_s=t - 0.1,
        x_m=x,
        y_m=y,
        yaw_rad=yaw,
        vx_mps=v,
        vy_mps=0.0,
        yaw_rate_radps=0.0,
        delta_meas_rad=0.0,
        delta_cmd_rad=0.0,
    )
    base.update(kw)
    return StateEstimate(**base)


@pytest.fixture(scope="module")
def controller(params, track):
    c = MPCController(params)
    c.reset(track)
    return c


def _in_bounds(c, cmd):
    lo, hi = c.ocp.w_lower, c.ocp.w_upper
    return (
        math.isfinite(cmd.accel_mps2)
        and math.isfinite(cmd.steer_rate_radps)
        and lo[0] <= cmd.accel_mps2 <= hi[0]
        and lo[1] <= cmd.steer_rate_radps <= hi[1]
    )


def test_fallbacks_shift_then_brake_and_are_counted(controller, track, monkeypatch):
    c = controller
    c.reset(track)
    cmd = c.step(_estimate(track, 1.0))
    assert "fault" not in cmd.info and _in_bounds(c, cmd)
    planned = c.plan_w[1].copy()

    def fail(*args, **kwargs):
        z = np.full((c.ocp.n + 1, NZ), np.nan)
        return RTIResult(False, z, np.full((c.ocp.n, NW), np.nan), "injected", 0, 1, 0, 0, 0, 0)

    monkeypatch.setattr(c.solver, "solve", fail)
    cmds = [c.step(_estimate(track, 1.05 + 0.05 * i)) for i in range(8)]
    assert all(_in_bounds(c, k) for k in cmds)
    assert cmds[0].info["fallback"] == 1.0
    assert cmds[0].accel_mps2 == pytest.approx(planned[0])  # the shifted plan's next command
    n_shift = c.config.solver.max_shift_fallbacks
    assert [k.info["fallback"] for k in cmds] == [1.0] * n_shift + [2.0] * (8 - n_shift)
    assert cmds[-1].accel_mps2 == -c.config.solver.brake_decel_mps2
    stats = c.statistics()["events"]
    assert stats["failed: injected"] == 8
    assert stats["fallback_shift"] == n_shift and stats["fallback_brake"] == 8 - n_shift


def test_a_diverged_plan_is_started_over(controller, track):
    c = controller
    c.reset(track)
    assert "fault" not in c.step(_estimate(track, 1.0)).info
    c.plan_z[25:, 4] = 12.0  # the tail slid off (v_y 12 m/s), as seen at FSG launches
    cmd = c.step(_estimate(track, 1.05))
    ev = c.statistics()["events"]
    assert ev["plan_reset"] == 1 and "fault" not in cmd.info and _in_bounds(c, cmd)
    assert np.max(np.abs(c.plan_z[:, 4])) < 3.0
    assert c.step(_estimate(track, 1.1)).info["sqp_iterations"] == 1  # real-time, not the start


def test_a_prepared_step_decides_as_an_unprepared_one(params, track):
    """The RTI preparation (QP assembled before the estimate arrives) changes where the work is
    done, not the decision: the same commands as without it, to the QP tolerance."""
    runs = {}
    for prepare in (True, False):
        # no wall-clock budget: on a loaded machine a step cut short by it decides differently
        c = MPCController(params, solver={"time_budget_ms": 1e5})
        c.reset(track)
        cmds = []
        for i in range(6):
            cmds.append(c.step(_estimate(track, 1.0 + 0.05 * i, v=6.0 + 0.2 * i)))
            if prepare:
                c.prepare()
        runs[prepare] = (np.array([[k.accel_mps2, k.steer_rate_radps] for k in cmds]), c)
    (with_prep, c_prep), (without, c_plain) = runs[True], runs[False]
    assert c_prep.statistics()["events"]["prepared_steps"] == 5
    assert "prepared_steps" not in c_plain.statistics()["events"]
    np.testing.assert_allclose(with_prep, without, atol=2e-3)
    assert np.ptp(with_prep[:, 0]) > 0.0  # the commands do change over the steps


def test_nan_and_stale_estimates_are_rejected(controller, track):
    c = controller
    c.reset(track)
    c.step(_estimate(track, 1.0))
    bad = c.step(_estimate(track, 1.05, x_m=float("nan")))
    stale = c.step(_estimate(track, 1.1, pose_time_s=0.0))
    for cmd in (bad, stale):
        assert "fault" in cmd.info and _in_bounds(c, cmd)
    assert c.statistics()["events"]["rejected_input"] == 2


def test_time_overrun_falls_back(params, track):
    c = MPCController(params, solver={"time_budget_ms": 1e-3, "first_time_budget_ms": 1e-3})
    c.reset(track)
    cmds = [c.step(_estimate(track, 1.0 + 0.05 * i)) for i in range(3)]
    assert all(_in_bounds(c, k) and "fault" in k.info for k in cmds)
    assert c.statistics()["events"]["failed: time budget exceeded"] == 3


# ------------------------------------------------------------------ closed loop
def _plant(name):
    from festgp.physics.params import load_car

    cfg = load_plant_config(name)
    return DoubleTrackPlant(cfg, load_car(cfg.car_path()))


@pytest.fixture(scope="module")
def real_plant():
    return _plant("fest18_real")


def test_mpc_completes_a_lap_on_the_realistic_plant(params, track, real_plant):
    c = MPCController(params)
    res = run_closed_loop(track, c, real_plant, laps=1, max_time_s=60.0)
    s = res.summary
    assert s["aborted"] is None and s["laps_completed"] == 1
    assert s["max_abs_lateral_error_m"] < 1.5  # half-width 1.75 m
    events = s["controller_stats"]["events"]
    assert events.get("fallback_brake", 0) == 0
    assert s["lap_times_s"][0] < 30.0  # pure pursuit needs 42.5 s here (make demo)
    # the plant's steering map is 0.4 deg off (fest18_real): estimated online within the lap
    cal = s["controller_stats"]["steering_calibration"]
    assert cal["mode"] == "online" and cal["samples"] >= 15
    assert cal["offset_deg"] == pytest.approx(0.4, abs=0.15)
    # the runner let the MPC prepare every next step (timed apart from the step)
    assert events["prepared_steps"] > 0.9 * events["steps"] and s["prepare_time_ms"]["median"] > 0


def test_a_standing_start_keeps_its_plan(params, shared_tracks, real_plant):
    """The first 3 s from rest on FSG: the plan is never started over and every prepared step
    is carried to the estimate by the advanced step. The first guess runs at the speeds the car
    can reach (from rest at accel_max up to the target speed); a guess at 1 m/s stayed metres
    short of the car, its QPs left the track in their tail, and the launch plan was started
    over 7 times (each a QP solved in the step)."""
    fsg = load_track(shared_tracks / "fssim" / "FSG.yaml")
    # The decisions, not the machine's speed: a loaded machine that ran a preparation over the
    # wall-clock budget would skip that advanced step.
    c = MPCController(params, solver={"time_budget_ms": 1e5})
    res = run_closed_loop(fsg, c, real_plant, laps=1, max_time_s=3.0)
    events = res.summary["controller_stats"]["events"]
    assert events["steps"] >= 55
    assert events.get("plan_reset", 0) == 0
    assert events.get("status: advanced step", 0) == events["prepared_steps"] == events["steps"] - 1
    z, w = c._initial_guess(np.zeros(7), 0.0, launch=True)  # at rest
    v = z[1:, 3]
    a_max = c.config.constraints.accel_max_mps2
    assert np.all(np.diff(v) <= a_max * c.ocp.dt + 1e-9) and v[-1] > 10.0
    assert np.all(v <= np.maximum(c.speed.profile(z[1:, 7]), 1.0) + 1e-9)
    np.testing.assert_allclose(np.diff(z[:, 7]), c.ocp.dt * w[:, IVS])  # spaced by its speed


def test_delay_compensation_reduces_tracking_error(params, track, real_plant):
    """Same plant (150 ms steering dead time, 100 ms SLAM latency), 15 s of driving."""
    errs = {}
    for mode in ("predict", "none"):
        c = MPCController(params, delay={"mode": mode})
        res = run_closed_loop(track, c, real_plant, laps=1, max_time_s=15.0)
        errs[mode] = float(np.sqrt(np.mean(res.e_lat**2)))
    assert errs["predict"] < 0.8 * errs["none"], errs


def test_mapping_lap_stops_before_the_path_ends(params):
    """Acceleration run with only 15 m of path known: v^2 / 2b stays within the known path,
    and the car comes to rest before the end of the track without leaving it."""
    track = load_track("acceleration")
    plant = _plant("ideal")
    c = MPCController(params, mapping={"enabled": True, "target_speed_mps": 20.0})
    res = run_closed_loop(track, c, plant, laps=1, max_time_s=40.0)
    v = res.body[:, 3]
    assert v.max() < math.sqrt(2 * c.config.constraints.stop_decel_mps2 * 15.0) + 1.0
    s_end, _, _ = track.project(res.body[-1, :2])
    assert v[-1] < 0.5 and s_end < track.length
    assert np.max(np.abs(res.e_lat)) < 1.0


def test_linear_mpc_baseline_drives_on_the_same_machinery(params, track):
    c = MPCController(params, model="linear")
    assert c.name == "linear-mpc"
    plant = _plant("ideal")
    res = run_closed_loop(track, c, plant, laps=1, max_time_s=12.0)
    assert res.summary["aborted"] in (None, "time limit 12 s")
    assert np.max(np.abs(res.e_lat)) < 1.5


def test_linear_model_matches_the_dynamic_model_at_small_slip(params):
    x = jnp.array([0.0, 0.0, 0.1, 12.0, 0.02, 0.05, 0.01])
    u = jnp.array([0.0, 0.0])
    lin = np.asarray(linear_bicycle(x, u, params))
    dyn = np.asarray(dynamic_bicycle(x, u, params))
    np.testing.assert_allclose(lin[4:6], dyn[4:6], rtol=0.1, atol=0.05)


def test_racing_line_path_is_followed_within_the_real_track(params, track):
    """reference.path racing-line: the MPC's path is the track's minimum-curvature line (the
    track bounds it plans against stay the cones'), its target profile is faster than the
    centre line's, and a step from the start gives a finite command in bounds."""
    from festgp.track.qss import profile_lap_time

    c = MPCController(params, reference={"path": "racing-line", "racing_line_margin_m": 1.5})
    c.reset(track)
    assert c.track is not track and "racing line" in c.track.name
    centre = MPCController(params, reference={"path": "centre"})
    centre.reset(track)
    assert centre.track is track
    lap_line = profile_lap_time(c.track, c.speed.v_ref)
    assert lap_line < 0.97 * profile_lap_time(track, centre.speed.v_ref)
    cmd = c.step(_estimate(track))
    assert _in_bounds(c, cmd)
    with pytest.raises(MPCConfigError, match=r"reference\.path"):
        MPCController(params, reference={"path": "apex"})


def test_actuator_lag_counts_as_dead_time(params, track):
    """delay.actuator_time_constant_s adds to the dead time the prediction covers: from a pose
    0.1 s old, the plan starts 0.1 + 0.15 + tau after it (FSG: without the 50 ms lag in the
    prediction the car ran 1.2 m wide of a racing line at corner exits)."""
    horizons = {}
    for tau in (0.0, 0.05):
        c = MPCController(params, delay={"actuation_s": 0.15, "actuator_time_constant_s": tau})
        assert c.config.delay.steering_delay_s == pytest.approx(0.15 + tau)
        c.reset(track)
        cmd = c.step(_estimate(track, t=1.0))
        assert _in_bounds(c, cmd)
        horizons[tau] = cmd.info["predicted_s"]
    assert horizons[0.0] == pytest.approx(0.25, abs=0.011)
    assert horizons[0.05] == pytest.approx(0.30, abs=0.011)
    with pytest.raises(MPCConfigError, match="actuator_time_constant_s"):
        MPCController(params, delay={"actuator_time_constant_s": -0.01})


def test_no_racing_line_falls_back_to_the_centre_line(params):
    """A layout without a racing line (skidpad) keeps the centre line, with a warning and the
    reason in the statistics, instead of failing the controller's reset."""
    c = MPCController(params, reference={"path": "racing-line"})
    with pytest.warns(UserWarning, match="no racing line"):
        c.reset(load_track("skidpad"))
    assert c.track.name == load_track("skidpad").name
    assert "no racing line" in c.statistics()["path"]
