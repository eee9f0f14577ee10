"""The advanced-step feedback: the QP solved ahead for the predicted state, carried to the new
estimate by a parametric active-set homotopy (festgp.mpc.sensitivity), and solved again when
that needs more active-set changes than allowed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from festgp.mpc.config import MPCConfigError, load_mpc_config
from festgp.mpc.problem import IA, IDD, NW, NZ, OCP
from festgp.mpc.qp_backends import PIQPBackend
from festgp.mpc.reference import stage_parameters
from festgp.mpc.rti import RTISolver

TIGHT = {
    "feedback": "advanced-step",
    "piqp_eps_abs": 1e-9,
    "piqp_eps_rel": 1e-9,
    "piqp_eps_gap": 1e-9,
    "piqp_max_iter": 100,
    "time_budget_ms": 1e5,
    "advanced_step_tolerance": 1e-7,
    "advanced_step_release_tolerance": 1e-7,
}


@pytest.fixture(scope="module")
def setup(params, track):
    cfg = load_mpc_config().replace(solver=TIGHT)
    ocp = OCP.build(cfg, params)
    solver = RTISolver(ocp, params)
    n, v, s0 = ocp.n, 9.0, 60.0
    s_abs = s0 + v * ocp.dt * np.arange(n + 1)
    smp = track.interpolate(s_abs)
    origin = np.asarray(smp.xy[0])
    z = np.zeros((n + 1, NZ))
    z[:, 0:2] = smp.xy - origin
    z[:, 2] = smp.psi
    z[:, 3] = v
    z[:, 7] = s_abs - s0
    w = np.zeros((n, NW))
    w[:, 2] = v
    p = stage_parameters(track, s_abs[1:], np.full(n, 12.0), origin_xy=origin, s_origin=s0)
    p[:, 5:7] = ocp.config.constraints.track_margin_m + 0.3  # a 0.6 m band
    return ocp, solver, z, w, p


def _reference(ocp, solver, z, w, p, x0, params):
    """The QP for the actual x0, solved from scratch: the plan it gives."""
    px, q, ax, lo, hi, _ = (np.asarray(v) for v in solver.assemble(z, w, p, x0, 0.0, params))
    res = PIQPBackend(solver.structure, ocp.config.solver, 1.0).solve(px, q, ax, lo, hi, 1.0, None)
    assert res.status == "solved"
    _, dw = solver.structure.split(res.x)
    return np.clip(w + dw, ocp.w_lower, ocp.w_upper)


def test_sensitivity_step_is_the_qp_solution_for_the_new_state(setup, params):
    ocp, solver, z, w, p = setup
    prepared = solver.prepare(z, w, p, 0.0, params)
    assert prepared.advanced is not None
    _, dw_pred = solver.structure.split(prepared.advanced.x)
    w_pred = w + dw_pred
    x0 = z[0] + np.array([0.03, -0.04, 0.01, 0.15, 0.03, -0.02, 0.0, 0.02])
    res = solver.solve(z, w, p, x0, 0.0, params, prepared=prepared)
    assert res.ok and res.status == "advanced step", res.status
    assert res.stats["advanced_step_violation"] <= 1e-6
    ref = _reference(ocp, solver, z, w, p, x0, params)
    err = np.abs(res.w[0, [IA, IDD]] - ref[0, [IA, IDD]])
    uncorrected = np.abs(w_pred[0, [IA, IDD]] - ref[0, [IA, IDD]])
    assert np.all(err < 1e-4), err  # exact while the active set stays
    assert np.max(uncorrected) > 100 * np.max(err)  # and the correction matters
    np.testing.assert_allclose(res.w, ref, atol=1e-3)  # the whole plan, slacks included
    # an active row to keep: the acceleration rate binds at the first stage (a_prev = 0)
    assert w_pred[0, IA] == pytest.approx(ocp.jerk_step_mps2, abs=1e-6)
    assert res.w[0, IA] == pytest.approx(ocp.jerk_step_mps2, abs=1e-6)


@pytest.mark.parametrize("dv", [1.0, 3.0])
def test_active_set_changes_reach_the_qp_solution(setup, params, dv):
    """The car 1 or 3 m/s faster than planned: the acceleration-rate row of the first stage is
    released (and at 3 m/s further rows change), and the plan is the QP's solution for the new
    state (the first acceleration goes from +4 to +2.7 or -3.5 m/s^2)."""
    ocp, solver, z, w, p = setup
    prepared = solver.prepare(z, w, p, 0.0, params)
    x0 = z[0].copy()
    x0[3] += dv
    res = solver.solve(z, w, p, x0, 0.0, params, prepared=prepared)
    assert res.status == "advanced step" and res.stats["advanced_step_changes"] >= 1
    ref = _reference(ocp, solver, z, w, p, x0, params)
    # 1e-3: at 3 m/s the cost is nearly flat along the first accelerations (the two plans'
    # QP costs agree to 1e-9 while a_0 differs by 2e-4 m/s^2)
    np.testing.assert_allclose(res.w, ref, atol=1e-3)
    assert ref[0, IA] < ocp.jerk_step_mps2 - 1.0  # the active set did change


def _one_metre_left(z):
    x0 = z[0].copy()
    x0[0:2] += 1.0 * np.array([-np.sin(z[0, 2]), np.cos(z[0, 2])])
    return x0


def test_the_homotopy_follows_a_new_active_set(setup, params):
    """1 m to the left in a 0.6 m band: many rows change (track rows and slacks along the
    horizon), and the homotopy still ends at the QP's solution."""
    ocp, solver, z, w, p = setup
    prepared = solver.prepare(z, w, p, 0.0, params)
    x0 = _one_metre_left(z)
    res = solver.solve(z, w, p, x0, 0.0, params, prepared=prepared)
    assert res.status == "advanced step", res.status
    assert res.stats["advanced_step_changes"] >= 3
    np.testing.assert_allclose(res.w, _reference(ocp, solver, z, w, p, x0, params), atol=1e-4)


def test_too_many_changes_are_left_to_the_qp(setup, params):
    """With at most 2 active-set changes allowed the same case is not settled: the QP is
    solved, and the plan is its solution."""
    ocp, _, z, w, p = setup
    cfg = ocp.config.replace(solver={"advanced_step_max_changes": 2})
    solver = RTISolver(OCP.build(cfg, params), params)
    prepared = solver.prepare(z, w, p, 0.0, params)
    x0 = _one_metre_left(z)
    res = solver.solve(z, w, p, x0, 0.0, params, prepared=prepared)
    assert res.stats["advanced_step_changes"] == 2
    assert res.stats["advanced_step_violation"] > 1e-3
    assert res.stats.get("advanced_step_rejected") and res.status == "solved"
    np.testing.assert_allclose(res.w, _reference(ocp, solver, z, w, p, x0, params), atol=1e-4)


def test_a_stale_advanced_step_is_not_used(setup, params):
    """A preparation replaced by a later one has lost its factorisation: the QP is solved."""
    _, solver, z, w, p = setup
    old = solver.prepare(z, w, p, 0.0, params)
    solver.prepare(z, w, p + 0.0, 0.0, params)
    res = solver.solve(z, w, p, z[0], 0.0, params, prepared=old)
    assert res.status == "solved" and res.stats.get("advanced_step_rejected")


def test_advanced_step_needs_piqp_and_the_preparation():
    cfg = load_mpc_config()
    for bad in ({"qp_solver": "osqp"}, {"prepare": False}):
        with pytest.raises(MPCConfigError, match=r"solver\.feedback.*needs qp_solver: piqp"):
            cfg.replace(solver={"feedback": "advanced-step", **bad})
    assert dataclasses.replace(cfg.solver, feedback="qp", qp_solver="osqp").qp_solver == "osqp"
