"""The parametric active-set homotopy of festgp.mpc.sensitivity on small random QPs: carried
from one right-hand side of its parameter rows to another, it ends at the QP's solution there,
through active-set changes of both kinds (rows that become binding and rows released)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from festgp.mpc.sensitivity import KKTSensitivity

piqp = pytest.importorskip("piqp")
N_VAR, N_EQ, N_PAR, N_INEQ = 14, 5, 3, 12


def _qp(seed):
    rng = np.random.default_rng(seed)
    l_factor = rng.normal(size=(N_VAR, N_VAR))
    p = l_factor @ l_factor.T / N_VAR + 0.1 * np.eye(N_VAR)
    c = rng.normal(size=N_VAR)
    a = rng.normal(size=(N_EQ, N_VAR)) * (rng.random((N_EQ, N_VAR)) < 0.5)
    a[np.arange(N_EQ), np.arange(N_EQ)] = 1.0  # full row rank
    g = rng.normal(size=(N_INEQ, N_VAR)) * (rng.random((N_INEQ, N_VAR)) < 0.4)
    g[np.arange(N_INEQ), rng.integers(0, N_VAR, N_INEQ)] += 1.0
    h_l = np.where(rng.random(N_INEQ) < 0.3, -np.inf, -rng.random(N_INEQ))
    h_u = rng.random(N_INEQ)
    x_l, x_u = np.full(N_VAR, -np.inf), np.full(N_VAR, np.inf)
    bounded = np.arange(N_VAR - 6, N_VAR)
    x_l[bounded], x_u[bounded] = -0.5, 0.5
    b = rng.normal(size=N_EQ) * 0.3
    return p, c, a, b, g, h_l, h_u, x_l, x_u, bounded


def _solve(p, c, a, b, g, h_l, h_u, x_l, x_u):
    s = piqp.SparseSolver()
    s.settings.verbose = False
    s.settings.eps_abs = s.settings.eps_rel = 1e-10
    s.settings.eps_duality_gap_abs = s.settings.eps_duality_gap_rel = 1e-10
    s.settings.max_iter = 200
    mats = sp.csc_matrix(np.triu(p)), sp.csc_matrix(a), sp.csc_matrix(g)
    s.setup(mats[0], c, mats[1], b, mats[2], h_l, h_u, x_l, x_u)
    assert s.solve() == piqp.Status.PIQP_SOLVED
    return s.result, mats


@pytest.mark.parametrize("seed", range(12))
def test_homotopy_reaches_the_qp_solution_for_a_new_parameter(seed):
    p, c, a, b, g, h_l, h_u, x_l, x_u, bounded = _qp(seed)
    res0, (p_mat, a_mat, g_mat) = _solve(p, c, a, b, g, h_l, h_u, x_l, x_u)
    sens = KKTSensitivity(p_mat, a_mat, g_mat, (0, N_PAR), bounded)
    assert sens.factor(p_mat.data, a_mat.data, g_mat.data, h_l, h_u, x_l, x_u, res0)
    d_b = np.random.default_rng(100 + seed).normal(size=N_PAR) * 0.6
    x, worst, changes, exact = sens.corrected(d_b, 1e-9, 1e-9, 60)
    b1 = b.copy()
    b1[:N_PAR] += d_b
    res1, _ = _solve(p, c, a, b1, g, h_l, h_u, x_l, x_u)
    assert exact and worst <= 1e-9 and changes <= 20
    np.testing.assert_allclose(x, res1.x, atol=1e-8)


def test_the_seeds_exercise_both_kinds_of_change():
    """Over the seeds above the active set changes both ways: rows become binding and working
    rows are released (seed 1 releases a row from one bound that then binds at the other)."""
    kinds = set()
    for seed in range(12):
        p, c, a, b, g, h_l, h_u, x_l, x_u, bounded = _qp(seed)
        res0, (p_mat, a_mat, g_mat) = _solve(p, c, a, b, g, h_l, h_u, x_l, x_u)
        sens = KKTSensitivity(p_mat, a_mat, g_mat, (0, N_PAR), bounded)
        sens.factor(p_mat.data, a_mat.data, g_mat.data, h_l, h_u, x_l, x_u, res0)
        d_b = np.random.default_rng(100 + seed).normal(size=N_PAR) * 0.6
        x, *_ = sens.corrected(d_b, 1e-9, 1e-9, 60)
        active0 = sens._active
        mx = sens._m @ x
        lo = np.concatenate([h_l, x_l[bounded]])
        hi = np.concatenate([h_u, x_u[bounded]])
        active1 = (np.abs(mx - lo) < 1e-7) | (np.abs(mx - hi) < 1e-7)
        if np.any(active1 & ~active0):
            kinds.add("binding")
        if np.any(active0 & ~active1):
            kinds.add("released")
    assert kinds == {"binding", "released"}


def test_a_bound_outside_the_pattern_is_not_factorised():
    p, c, a, b, g, h_l, h_u, x_l, x_u, bounded = _qp(0)
    res0, (p_mat, a_mat, g_mat) = _solve(p, c, a, b, g, h_l, h_u, x_l, x_u)
    sens = KKTSensitivity(p_mat, a_mat, g_mat, (0, N_PAR), bounded[1:])
    assert not sens.factor(p_mat.data, a_mat.data, g_mat.data, h_l, h_u, x_l, x_u, res0)
    assert sens.corrected(np.zeros(N_PAR), 1e-9, 1e-9, 10)[0] is None


def test_compiled_solves_match_dense_linear_algebra():
    """The homotopy's kernels: the LDL' back-substitution (QDLDL's factors of a quasi-definite
    matrix) and the small dense solve, which falls back to least squares when singular."""
    import qdldl

    from festgp.mpc.homotopy import _small_solve, ldl_solve

    rng = np.random.default_rng(3)
    h = rng.normal(size=(6, 6))
    a = rng.normal(size=(3, 6))
    kkt = np.block([[h @ h.T + np.eye(6), a.T], [a, -1e-3 * np.eye(3)]])
    low, diag, perm = qdldl.Solver(sp.triu(sp.csc_matrix(kkt), format="csc"), upper=True).factors()
    low = sp.csc_matrix(low)
    b = rng.normal(size=9)
    x = ldl_solve(
        low.indptr.astype(np.int64), low.indices.astype(np.int64), low.data, 1.0 / diag,
        np.asarray(perm, dtype=np.int64), b,
    )  # fmt: skip
    np.testing.assert_allclose(x, np.linalg.solve(kkt, b), rtol=1e-10, atol=1e-12)
    m = rng.normal(size=(4, 4))
    np.testing.assert_allclose(_small_solve(m, b[:4]), np.linalg.solve(m, b[:4]), rtol=1e-10)
    singular = np.array([[1.0, 2.0], [2.0, 4.0]])
    np.testing.assert_allclose(
        _small_solve(singular, np.array([1.0, 2.0])), np.linalg.lstsq(singular, [1.0, 2.0])[0]
    )
