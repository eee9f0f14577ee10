"""The CasADi + IPOPT reference solver (festgp.mpc.ipopt) and SQP-RTI iterated to convergence.

Problems on festgp-trackdrive with a 20-stage horizon (the default 50 ms steps), initial guess
along the centre line at constant speed (as the controller's first step): a straight at 10 m/s,
a start 1.2 m off the centre line (outside the allowed band: the track constraint must bind) and
a corner approached faster than the friction ellipse allows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("casadi")
pytest.importorskip("osqp")

from festgp.mpc.config import load_mpc_config
from festgp.mpc.ipopt import IpoptSolver
from festgp.mpc.problem import (
    H_NAMES,
    IA,
    IDD,
    IDELTA,
    IS,
    IVS,
    IX,
    IY,
    NW,
    NZ,
    OCP,
)
from festgp.mpc.reference import stage_parameters
from festgp.mpc.rti import RTISolver

N = 20
FEAS_TOL = 1e-6  # dynamics defect, stage constraints, boxes (IPOPT relaxes bounds by ~1e-8)
# Converged RTI vs IPOPT: inputs a (m/s^2) and ddelta (rad/s) to 1e-3, positions to 1e-2 m.
INPUT_TOL, POSITION_TOL = 1e-3, 1e-2
CASES = {
    # name: (s0 m, v0 m/s, target speed m/s, lateral offset of the start m)
    "straight": (0.0, 10.0, 10.0, 0.0),
    "offset_start": (0.0, 10.0, 10.0, 1.2),
    "corner": (38.0, 12.0, 14.0, 0.0),
}
ACTIVE = {"offset_start": ("track_left", "track_right"), "corner": H_NAMES}


@pytest.fixture(scope="module")
def ocp(params):
    # Tight OSQP tolerances and no time limit, so that the SQP can converge. Adaptive rho is off
    # (interval beyond the iteration cap): OSQP keeps the rho it adapted to between solves, and
    # over many SQP iterations it ran away to its maximum (1e6), where capped QP iterates have a
    # tiny primal residual and a tiny step -- a false SQP fixed point up to 1e-2 m/s^2 away from
    # the NLP's solution (see the report of issue 4).
    cfg = load_mpc_config().replace(
        horizon={"steps": N},
        solver={
            "osqp_eps_abs": 1e-8,
            "osqp_eps_rel": 1e-8,
            "osqp_max_iter": 20000,
            "osqp_rho": 0.1,
            "osqp_adaptive_rho_interval": 10**9,
            "piqp_eps_abs": 1e-9,
            "piqp_eps_rel": 1e-9,
            "piqp_eps_gap": 1e-9,
            "piqp_max_iter": 200,
            "time_budget_ms": 1e5,
            "max_residual": 1e-6,
        },
    )
    return OCP.build(cfg, params)


@pytest.fixture(scope="module")
def ipopt(ocp, params):
    return IpoptSolver(ocp, params)


@pytest.fixture(scope="module")
def rti(ocp, params):
    return RTISolver(ocp, params)


@pytest.fixture(scope="module")
def rti_osqp(ocp, params):
    cfg = ocp.config.replace(solver={"qp_solver": "osqp", "feedback": "qp"})
    return RTISolver(OCP.build(cfg, params), params)


def make_problem(ocp, track, s0, v0, v_target, offset):
    """(z_guess, w_guess, P, x0): centre-line guess at v0, the car shifted left by ``offset``."""
    n = ocp.n
    s_abs = s0 + v0 * ocp.dt * np.arange(n + 1)
    smp = track.interpolate(s_abs)
    origin = np.array(smp.xy[0], dtype=float)
    z = np.zeros((n + 1, NZ))
    z[:, [IX, IY]] = np.asarray(smp.xy) - origin
    z[:, 2] = smp.psi
    z[:, 3] = v0
    z[:, IS] = s_abs - s0
    psi0 = float(smp.psi[0])
    z[:, [IX, IY]] += offset * np.array([-np.sin(psi0), np.cos(psi0)])
    w = np.zeros((n, NW))
    w[:, IVS] = v0
    pstage = stage_parameters(track, s_abs[1:], np.full(n, v_target), origin_xy=origin, s_origin=s0)
    return z, w, pstage, z[0].copy()


@pytest.fixture(scope="module")
def checker(ocp, params):
    """Jitted JAX evaluation of the NLP's constraints (independent of the CasADi build)."""

    @jax.jit
    def evaluate(z, w, pstage):
        f = jax.vmap(lambda zk, wk: ocp.dynamics(zk, wk, params))(z[:-1], w)
        h = jax.vmap(lambda zk, wk, pk: ocp.constraints(zk, wk, pk, params))(z[1:], w, pstage)
        return f - z[1:], h

    def violations(z, w, pstage, x0, a_prev):
        defect, h = (np.asarray(v) for v in evaluate(jnp.asarray(z), jnp.asarray(w), pstage))
        da = np.diff(np.concatenate([[a_prev], w[:, IA]]))
        return {
            "x0": np.max(np.abs(z[0] - x0)),
            "dynamics": np.max(np.abs(defect)),
            "stage": np.max(np.maximum(ocp.h_lower - h, h - ocp.h_upper)),
            "jerk": np.max(np.abs(da)) - ocp.jerk_step_mps2,
            "w_box": np.max(np.maximum(ocp.w_lower - w, w - ocp.w_upper)),
            "steer": np.max(np.abs(z[1:, IDELTA])) - ocp.steer_max_rad,
        }, h

    return violations


@pytest.fixture(scope="module")
def solved(ocp, track, ipopt, rti, rti_osqp, params):
    """Per case: the problem, IPOPT's solution (cold) and 60 RTI iterations from the same guess
    (PIQP QPs), plus the same with OSQP QPs."""
    out, osqp_out = {}, {}
    for name, case in CASES.items():
        z, w, pstage, x0 = make_problem(ocp, track, *case)
        ipopt.reset()
        ref = ipopt.solve(z, w, pstage, x0, 0.0, params)
        sqp = {}
        for label, solver in (("piqp", rti), ("osqp", rti_osqp)):
            solver.reset()
            sqp[label] = solver.solve(z, w, pstage, x0, 0.0, params, iterations=60, tol=1e-9)
        out[name] = (z, w, pstage, x0, ref, sqp["piqp"])
        osqp_out[name] = sqp["osqp"]
    out["osqp"] = osqp_out
    return out


@pytest.mark.parametrize("qp_solver", ["piqp", "osqp"])
@pytest.mark.parametrize("case", list(CASES))
def test_rti_iterated_to_convergence_matches_ipopt(case, qp_solver, solved, checker, ocp):
    _, _, pstage, x0, ref, sqp = solved[case]
    if qp_solver == "osqp":
        sqp = solved["osqp"][case]
    assert ref.ok, ref.status
    assert ref.status == "Solve_Succeeded"
    assert sqp.ok, sqp.status
    assert ref.prim_res <= FEAS_TOL
    assert np.all(ref.w >= ocp.w_lower) and np.all(ref.w <= ocp.w_upper)  # original bounds
    for label, res in (("ipopt", ref), ("rti", sqp)):
        viol, _ = checker(res.z, res.w, pstage, x0, 0.0)
        bad = {k: v for k, v in viol.items() if not v <= FEAS_TOL}
        assert not bad, f"{label} violates {bad}"
    # Converged SQP and IPOPT agree: |a|, |ddelta| to 1e-3, positions to 1e-2 m.
    dw = np.abs(sqp.w - ref.w).max(axis=0)
    assert dw[IA] <= INPUT_TOL, dw
    assert dw[IDD] <= INPUT_TOL, dw
    assert np.abs(sqp.z[:, [IX, IY]] - ref.z[:, [IX, IY]]).max() <= POSITION_TOL
    assert abs(sqp.cost - ref.cost) <= 1e-3 + 1e-5 * abs(ref.cost)


@pytest.mark.parametrize("case", list(ACTIVE))
def test_constrained_cases_have_active_constraints(case, solved, checker, ocp):
    _, _, pstage, x0, ref, _ = solved[case]
    _, h = checker(ref.z, ref.w, pstage, x0, 0.0)
    on_bound = (np.abs(h - ocp.h_upper) <= 1e-6) | (np.abs(h - ocp.h_lower) <= 1e-6)
    names = {H_NAMES[j] for j in np.nonzero(on_bound.any(axis=0))[0]}
    assert names & set(ACTIVE[case]), f"no constraint of {ACTIVE[case]} active; active: {names}"
    if case == "offset_start":
        assert ref.w[0, 3] > 0.1  # the track slack of stage 1 is in use (start outside the band)


def test_ipopt_warm_start_from_its_solution_takes_few_iterations(solved, ipopt, params):
    z, w, pstage, x0, _, _ = solved["corner"]
    ipopt.reset()
    cold = ipopt.solve(z, w, pstage, x0, 0.0, params)
    assert cold.ok and ipopt.has_duals
    warm = ipopt.solve(cold.z, cold.w, pstage, x0, 0.0, params)
    assert warm.ok, warm.status
    assert warm.qp_iterations <= 3 < cold.qp_iterations
    # IPOPT's tol (1e-8 on the scaled KKT error) leaves ~1e-5 in weakly curved directions
    assert np.abs(warm.w - cold.w).max() <= 1e-4


def test_shift_duals_moves_stage_blocks_and_reset_forgets(solved, ipopt, params):
    z, w, pstage, x0, _, _ = solved["straight"]
    ipopt.reset()
    assert ipopt.solve(z, w, pstage, x0, 0.0, params).ok
    lam_g, lam_x = ipopt._lam_g.copy(), ipopt._lam_x.copy()
    ipopt.shift_duals()
    a, b = ipopt.rows["stage"]
    before, after = lam_g[a:b].reshape(N, -1), ipopt._lam_g[a:b].reshape(N, -1)
    np.testing.assert_array_equal(after[:-1], before[1:])
    np.testing.assert_array_equal(after[-1], before[-1])
    np.testing.assert_array_equal(ipopt._lam_g[:NZ], lam_g[:NZ])  # x0 rows stay
    wx_b, wx_a = lam_x[ipopt.nzv :].reshape(N, NW), ipopt._lam_x[ipopt.nzv :].reshape(N, NW)
    np.testing.assert_array_equal(wx_a[:-1], wx_b[1:])
    ipopt.reset()
    assert not ipopt.has_duals


def test_non_finite_x0_is_refused_without_garbage(solved, ipopt, params):
    z, w, pstage, x0, _, _ = solved["straight"]
    ipopt.reset()
    assert ipopt.solve(z, w, pstage, x0, 0.0, params).ok
    bad = x0.copy()
    bad[3] = np.nan
    res = ipopt.solve(z, w, pstage, bad, 0.0, params)
    assert not res.ok
    assert res.status == "non-finite input"
    assert np.all(np.isfinite(res.z)) and np.all(np.isfinite(res.w))
    assert not ipopt.has_duals  # a refused solve leaves no multipliers to warm-start from


def test_other_vehicle_parameters_are_refused(solved, ipopt, params):
    z, w, pstage, x0, _, _ = solved["straight"]
    other = jax.tree_util.tree_map(lambda v: v * 1.01, params)
    with pytest.raises(ValueError, match="other vehicle parameters"):
        ipopt.solve(z, w, pstage, x0, 0.0, other)


def test_jit_without_a_c_compiler_is_a_clear_error(ocp, params, monkeypatch):
    import festgp.mpc.ipopt as mod

    monkeypatch.setattr(mod.shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match="C compiler"):
        IpoptSolver(ocp, params, jit=True)
