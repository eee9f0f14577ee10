"""The RTI QP re-solved for a new initial state by a parametric active-set homotopy, for the
advanced-step feedback.

The QP of :mod:`festgp.mpc.qp` depends on the new state estimate x0 only through its first
equality rows (``dz_0 = x0 - z_bar_0``), so it can be solved in the preparation phase for the
predicted x0 (the shifted plan's first state) and corrected when the estimate arrives: the
advanced-step NMPC of Zavala and Biegler ("The advanced-step NMPC controller: optimality,
stability and robustness", Automatica 45, 2009). The correction here is exact for the QP: the
parametric active-set homotopy of qpOASES (Ferreau, Bock and Diehl, "An online active set
strategy to overcome the limitations of explicit MPC", IJRNC 18, 2008; Best, "An algorithm for
the solution of the parametric quadratic programming problem", 1996) from the prepared x0 to
the new one, with each active-set change made by bordering one factorised KKT matrix (the Schur
complement method of Bartlett and Biegler, "QPSchur: a dual, active-set, Schur-complement method
for large-scale and structured convex quadratic programming", Optim. Eng. 7, 2006).

The QP is ``min 1/2 x'Px + c'x  s.t.  Ax = b, lo <= Mx <= hi``, M the inequality rows G and the
variable bounds (identity rows). At the prepared solution x* (PIQP's), the rows whose barrier
ratio z/s exceeds 1 form the working set W0, and

    K0 = [ P   A'    M'   ]      rows of M outside W0: zero entries, -1 on the diagonal
         [ A   -e    0    ]      (their multiplier decoupled at 0); rows in W0: their entries,
         [ M   0    -e|-1 ]      -e on the diagonal (e a small regularisation)

is factorised once per preparation (QDLDL, the LDL' of OSQP (Stellato et al.), on a pattern
fixed at set-up, so without a new symbolic analysis). Holding a free row i at a bound borders K0
with the column (m_i; 0; e_i); releasing a row j of W0 borders it with the unit vector of its
multiplier, pinned at zero (QPSchur's deletion); a released row that binds at its other bound
gets (m_j; 0; 0). Each change costs one back-substitution and a small dense solve; the homotopy
moves to the first row that becomes binding or multiplier that changes sign, changes the working
set there, and continues until the new x0 is reached. The final solve is refined against the
unregularised system (iterative refinement, as OSQP does with its quasi-definite KKT matrix).
The homotopy's loop runs compiled (:mod:`festgp.mpc.homotopy`) on QDLDL's factors of K0.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp

from festgp.mpc.homotopy import homotopy, workspace

# -e on the equality and working-row diagonal (quasi-definite, as OSQP's KKT). Unrefined it moves
# the solution by about e x the multipliers, and a tinier e loses as much to rounding;
# REFINE_STEPS steps of iterative refinement against the unregularised system remove the bias.
KKT_REG = 1e-9
REFINE_STEPS = 1
MIN_SLACK = 1e-12


def _positions(mat: sp.csc_matrix, rows, cols) -> np.ndarray:
    """Index into ``mat.data`` of each (row, col) entry (``mat``: CSC, sorted, containing them)."""
    col_of = np.repeat(np.arange(mat.shape[1]), np.diff(mat.indptr))
    keys = col_of.astype(np.int64) * mat.shape[0] + mat.indices
    want = np.asarray(cols, np.int64) * mat.shape[0] + np.asarray(rows, np.int64)
    pos = np.searchsorted(keys, want)
    if np.any(pos >= len(keys)) or np.any(keys[np.minimum(pos, len(keys) - 1)] != want):
        raise AssertionError("entry outside the KKT pattern")
    return pos


def _coo_of_csc(mat: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of each entry of a CSC matrix, in its data order."""
    return mat.indices.copy(), np.repeat(np.arange(mat.shape[1]), np.diff(mat.indptr))


class KKTSensitivity:
    """The prepared QP's solution carried to a new x0 (module docstring).

    ``p_pattern``: upper triangle of P (CSC, the data order of ``px``); ``a_eq``, ``g``: the
    equality and inequality matrices (CSC, sorted: their data order is the caller's);
    ``x0_rows``: the rows of ``a_eq`` that hold x0; ``bounded``: the variables that may have
    finite bounds (a QP with another finite bound is not factorised).
    """

    def __init__(self, p_pattern, a_eq: sp.csc_matrix, g: sp.csc_matrix, x0_rows, bounded):
        import qdldl  # lazy: optional dependency (extra "mpc")

        self._qdldl = qdldl
        n, m, mg = p_pattern.shape[0], a_eq.shape[0], g.shape[0]
        self.bounded = np.unique(np.asarray(bounded, dtype=np.int64))
        nb = len(self.bounded)
        self.n, self.m, self.mg = n, m, mg
        self.rows = mg + nb  # rows of M: G, then one per bounded variable
        self.x0_rows = np.arange(*x0_rows) if isinstance(x0_rows, tuple) else np.asarray(x0_rows)
        p_coo = sp.csc_matrix(p_pattern).tocoo()  # storage order: the order of px
        if np.any(p_coo.row > p_coo.col):
            raise ValueError("p_pattern must be the upper triangle of P")
        a_r, a_c = _coo_of_csc(a_eq)
        g_r, g_c = _coo_of_csc(g)
        self._g_row = g_r
        lam0 = n + m  # first multiplier of M's rows
        idx, rows_m = np.arange(n), np.arange(self.rows)
        rows = np.concatenate(
            [p_coo.row, idx, a_c, g_c, self.bounded, n + np.arange(m), lam0 + rows_m]
        )
        cols = np.concatenate(
            [
                p_coo.col,
                idx,
                n + a_r,
                lam0 + g_r,
                lam0 + mg + np.arange(nb),
                n + np.arange(m),
                lam0 + rows_m,
            ]
        )
        size = n + m + self.rows
        pattern = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(size, size))
        pattern.sum_duplicates()
        pattern.sort_indices()
        self._kkt = pattern
        self._pos = _positions(pattern, rows, cols)
        # both triangles (CSR) for the refinement's residuals; data refilled from the upper one
        tag = sp.csc_matrix((np.arange(1.0, pattern.nnz + 1), pattern.indices, pattern.indptr))
        full = (tag + sp.triu(tag, 1, format="csc").T).tocsr()
        full.sort_indices()
        self._full, self._full_map = full, full.data.astype(np.int64) - 1
        as_csc = sp.csc_matrix((full.data, full.indices, full.indptr), shape=full.shape)  # A' = A
        self._full_diag = _positions(as_csc, np.arange(size), np.arange(size))
        # M = [G; I_bounded] by rows, for the ratio test's products
        m_r = np.concatenate([g_r, mg + np.arange(nb)])
        m_c = np.concatenate([g_c, self.bounded])
        order = np.lexsort((m_c, m_r))
        self._m_order = order
        self._m = sp.csr_matrix((np.ones(len(order)), (m_r[order], m_c[order])), (self.rows, n))
        self._m.sort_indices()
        if self._m.nnz != len(order):
            raise AssertionError("duplicate entries in G")
        self._unbounded = np.setdiff1d(idx, self.bounded)
        # index arrays as the compiled loop takes them (int64, contiguous), set once
        self._m_indptr = self._m.indptr.astype(np.int64)
        self._m_indices = self._m.indices.astype(np.int64)
        self._full_indptr = full.indptr.astype(np.int64)
        self._full_indices = full.indices.astype(np.int64)
        self._x0_idx = (n + self.x0_rows).astype(np.int64)  # their multipliers' KKT rows
        self._solver = None
        self._work = None  # the homotopy's work arrays, kept between calls
        self.factorised = False

    def factor(self, px, a_eq_data, g_data, h_l, h_u, x_l, x_u, result) -> bool:
        """Classify the rows of PIQP's ``result`` (the solved QP with these data), and factorise
        K0 (module docstring); False if that is not possible."""
        self.factorised = False
        n, m, b = self.n, self.m, self.bounded
        x_l, x_u = np.asarray(x_l), np.asarray(x_u)
        u = self._unbounded
        if np.any(np.isfinite(x_l[u])) or np.any(np.isfinite(x_u[u])):
            return False  # a bound outside the pattern
        lo, hi = np.concatenate([h_l, x_l[b]]), np.concatenate([h_u, x_u[b]])
        z_l = np.concatenate([result.z_l, np.asarray(result.z_bl)[b]])
        z_u = np.concatenate([result.z_u, np.asarray(result.z_bu)[b]])
        s_l = np.maximum(np.concatenate([result.s_l, np.asarray(result.s_bl)[b]]), MIN_SLACK)
        s_u = np.maximum(np.concatenate([result.s_u, np.asarray(result.s_bu)[b]]), MIN_SLACK)
        fin_l, fin_u = np.isfinite(lo), np.isfinite(hi)
        w_l = np.where(fin_l, z_l / s_l, 0.0)
        w_u = np.where(fin_u, z_u / s_u, 0.0)
        active = (w_l > 1.0) | (w_u > 1.0)
        upper = w_u >= w_l  # the side an active row sits at
        x = np.array(result.x, dtype=float)
        lam = np.where(fin_u, z_u, 0.0) - np.where(fin_l, z_l, 0.0)
        g_vals = np.asarray(g_data, dtype=float)
        if not all(np.all(np.isfinite(v)) for v in (px, a_eq_data, g_vals, x, lam)):
            return False
        self._m.data = np.concatenate([g_vals, np.ones(len(b))])[self._m_order]
        mx = self._m @ x
        bound = np.where(upper, hi, lo)
        act_g = active[: self.mg]
        vals = np.concatenate(
            [
                np.asarray(px, dtype=float),
                np.zeros(n),
                np.asarray(a_eq_data, dtype=float),
                np.where(act_g[self._g_row], g_vals, 0.0),
                active[self.mg :].astype(float),
                np.full(m, -KKT_REG),
                np.where(active, -KKT_REG, -1.0),
            ]
        )
        kkt = self._kkt
        kkt.data = np.bincount(self._pos, weights=vals, minlength=kkt.nnz)
        try:
            if self._solver is None:
                self._solver = self._qdldl.Solver(kkt, upper=True)
            else:
                self._solver.update(kkt, upper=True)
            low, diag, perm = self._solver.factors()  # K0 = P (I + L) D (I + L)' P'
        except (ValueError, RuntimeError):
            self._solver = None
            return False
        low = sp.csc_matrix(low)
        with np.errstate(divide="ignore"):
            dinv = 1.0 / np.asarray(diag, dtype=np.float64)
        if not np.all(np.isfinite(dinv)):
            return False  # a zero pivot: K0 is singular
        self._factors = (
            low.indptr.astype(np.int64),
            low.indices.astype(np.int64),
            np.ascontiguousarray(low.data, dtype=np.float64),
            dinv,
            np.asarray(perm, dtype=np.int64),
        )
        # The constant right-hand side: the working rows exactly at their bounds, and the force
        # of the free rows' (small, interior-point) multipliers, which K0 sets to zero.
        rhs = np.zeros(kkt.shape[0])
        rhs[:n] = self._m.T @ np.where(active, 0.0, lam)
        rhs[n + m :] = np.where(active, bound - mx, 0.0)
        self._rhs_c = rhs
        # the unregularised matrix, whole (both triangles), for the refinement's residuals
        reg = np.concatenate([np.zeros(n), np.full(m, KKT_REG), np.where(active, KKT_REG, 0.0)])
        self._full.data = kkt.data[self._full_map]
        self._full.data[self._full_diag] += reg
        self._x, self._mx = x, np.ascontiguousarray(mx, dtype=np.float64)
        self._lo, self._hi = (np.ascontiguousarray(v, dtype=np.float64) for v in (lo, hi))
        self._active, self._upper = active, upper
        self._lam = np.where(active, lam, 0.0)
        self._fixed = lo == hi  # equality rows are never released
        self.factorised = True
        return True

    def corrected(self, d_x0: np.ndarray, tol: float, release_tol: float, max_changes: int):
        """The QP's solution for the x0 change ``d_x0`` (module docstring): follows the
        homotopy, changing the working set at most ``max_changes`` times. A free row counts
        as violated beyond ``tol`` (row units), a working row's multiplier as of the wrong
        sign beyond ``release_tol``. Returns (x, the worst violation of the QP's rows and
        bounds at x, active-set changes made, whether x is the QP's solution); x is None when
        nothing is factorised. The loop runs compiled (:func:`festgp.mpc.homotopy.homotopy`)."""
        if not self.factorised:
            return None, math.inf, 0, False
        d_x0 = np.ascontiguousarray(d_x0, dtype=np.float64)
        if d_x0.shape != self._x0_idx.shape:
            raise ValueError(f"d_x0 has shape {d_x0.shape}, expected {self._x0_idx.shape}")
        lp, li, lx, dinv, perm = self._factors
        m = self._m
        cap = int(max_changes) + 1
        if self._work is None or self._work[0].shape[0] < cap:
            self._work = workspace(cap, len(self._rhs_c), self.rows)
        dx, worst, changes, ok = homotopy(
            lp, li, lx, dinv, perm,
            self._m_indptr, self._m_indices, m.data,
            self._full_indptr, self._full_indices, self._full.data,
            self._rhs_c, self._x0_idx, d_x0,
            self._mx, self._lam, self._lo, self._hi, self._active, self._upper, self._fixed,
            self.n, self.m, float(tol), float(release_tol), int(max_changes), REFINE_STEPS,
            *self._work,
        )  # fmt: skip
        return self._x + dx, float(worst), int(changes), bool(ok)


def warm_up() -> None:
    """Compile (or load from numba's cache) the homotopy loop now, on a one-variable QP, so
    that the first control step does not (compiling takes seconds; loading from numba's cache
    is quicker)."""
    one = sp.csc_matrix(np.ones((1, 1)))
    sens = KKTSensitivity(one, one, one, (0, 1), np.zeros(0, dtype=np.int64))
    res = SimpleNamespace(
        x=np.zeros(1), z_l=np.zeros(1), z_u=np.zeros(1), s_l=np.ones(1), s_u=np.ones(1),
        z_bl=np.zeros(1), z_bu=np.zeros(1), s_bl=np.ones(1), s_bu=np.ones(1),
    )  # fmt: skip
    inf = np.full(1, np.inf)
    if not sens.factor(one.data, one.data, one.data, -inf, np.ones(1), -inf, inf, res):
        raise AssertionError("warm-up QP not factorised")
    sens.corrected(np.full(1, 2.0), 1e-9, 1e-9, 2)  # x = 2 crosses x <= 1: one change
