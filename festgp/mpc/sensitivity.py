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
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

# -e on the equality and working-row diagonal (quasi-definite, as OSQP's KKT). Unrefined it moves
# the solution by about e x the multipliers (6e-4 on an MPC plan at 1e-9), and a tinier e loses
# as much to rounding (2e-4 at 1e-12 on a 14-variable QP); REFINE_STEPS of iterative refinement
# step against the unregularised system removes the bias (6e-4 -> 2e-7 on that plan).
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
        import qdldl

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
        self._solver = None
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
        except (ValueError, RuntimeError):
            self._solver = None
            return False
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
        self._x, self._mx, self._lo, self._hi = x, mx, lo, hi
        self._active, self._upper = active, upper
        self._lam = np.where(active, lam, 0.0)
        self._fixed = lo == hi  # equality rows are never released
        self.factorised = True
        return True

    # Bordering columns, by kind: "hold" a row outside W0 at a bound, (m_r; 0; e_r) with -1 on
    # the bordered diagonal (its multiplier, decoupled in K0, then equals the bordering
    # variable); "release" a row of W0, e_r (its multiplier pinned at zero, its row freed);
    # "hold0" a released row of W0 at its other bound, (m_r; 0; 0) (its multiplier is the
    # bordering variable).
    def _entries(self, kind: str, r: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, values) of the bordering column ``kind`` of row ``r``."""
        lo, hi = self._m.indptr[r], self._m.indptr[r + 1]
        lam = np.array([self.n + self.m + r])
        if kind == "release":
            return lam, np.ones(1)
        if kind == "hold0":
            return self._m.indices[lo:hi], self._m.data[lo:hi]
        return np.append(self._m.indices[lo:hi], lam), np.append(self._m.data[lo:hi], 1.0)

    def _refine(self, rhs, v, c, u, d, schur, target, zeta) -> np.ndarray:
        """The primal step of the bordered system (columns ``c``, K0^-1 of them ``u``, their
        bordered diagonal ``d``, Schur complement ``schur``; solution ``v``, ``zeta``) with K0's
        regularisation taken out by iterative refinement (``REFINE_STEPS``), as OSQP refines its
        quasi-definite KKT solves: a small regularisation biases the solution by about e x the
        multipliers, a tinier one loses it to rounding."""
        for _ in range(REFINE_STEPS):
            r_v = rhs - self._full @ v
            if zeta is None:
                v = v + self._solver.solve(r_v)
                continue
            r_v -= c @ zeta
            r_t = target - c.T @ v - d * zeta
            y = self._solver.solve(r_v)
            dz = np.linalg.solve(schur, c.T @ y - r_t)
            v = v + y - u @ dz
            zeta = zeta + dz
        return v[: self.n]

    def corrected(self, d_x0: np.ndarray, tol: float, release_tol: float, max_changes: int):
        """The QP's solution for the x0 change ``d_x0`` (module docstring): follows the
        homotopy, changing the working set at most ``max_changes`` times. A free row counts
        as violated beyond ``tol`` (row units), a working row's multiplier as of the wrong
        sign beyond ``release_tol``. Returns (x, the worst violation of the QP's rows and
        bounds at x, active-set changes made, whether x is the QP's solution); x is None when
        nothing is factorised."""
        if not self.factorised:
            return None, math.inf, 0, False
        n, lam0, rows = self.n, self.n + self.m, self.rows
        rhs = self._rhs_c.copy()
        rhs[n + self.x0_rows] += d_x0
        v0 = self._solver.solve(rhs)
        lo, hi = self._lo, self._hi
        lo_t, hi_t = lo - tol, hi + tol
        # (M x, multipliers) at this working set's end before bordering, and per column
        mxl_v0 = np.concatenate([self._mx + self._m @ v0[:n], self._lam + v0[lam0:]])
        cap = max_changes + 1
        # The bordering columns (row, hold?): K0^-1 of each (u), (M u_x, u_lambda), and their
        # Schur complement (module docstring; a hold column's diagonal is offset by its -1).
        u_all = np.empty((len(v0), cap), order="F")
        c_all = np.empty((len(v0), cap), order="F")  # the columns themselves
        d_all = np.empty(cap)  # their bordered diagonal
        e_all = np.empty((2 * rows, cap), order="F")
        schur = np.empty((cap, cap), order="F")
        c_v0, target = np.empty(cap), np.empty(cap)
        cols: list = []  # (row, kind)
        hold0 = np.zeros(cap, dtype=bool)  # columns whose bordering variable is a multiplier
        hold0_row = np.zeros(cap, dtype=np.int64)
        free = ~self._active  # rows outside the working set
        movable = self._active & ~self._fixed  # working rows that may be released
        sign = np.where(self._upper, 1.0, -1.0)  # multiplier sign of a working row's side
        held = np.zeros(rows, dtype=bool)  # rows working through a hold or hold0 column
        mxl_c = np.concatenate([self._mx, self._lam])  # the homotopy's current point
        changes = 0

        def add(r: int, kind: str, t: float) -> None:
            k = len(cols)
            idx, val = self._entries(kind, r)
            c_all[:, k] = 0.0
            c_all[idx, k] = val
            u = self._solver.solve(c_all[:, k])
            u_all[:, k], d_all[k] = u, -1.0 if kind == "hold" else 0.0
            e_all[:rows, k] = self._m @ u[:n]
            e_all[rows:, k] = u[lam0:]
            row = val @ u_all[idx, : k + 1]  # c_r' u_j, j <= k
            schur[k, : k + 1] = row
            schur[: k + 1, k] = row
            schur[k, k] -= d_all[k]
            c_v0[k], target[k] = val @ v0[idx], t
            hold0[k], hold0_row[k] = kind == "hold0", r
            cols.append((r, kind))

        def remove(r: int, kind: str) -> None:
            i, last = cols.index((r, kind)), len(cols) - 1
            if i != last:  # the last column takes its place
                u_all[:, i], e_all[:, i] = u_all[:, last], e_all[:, last]
                c_all[:, i], d_all[i] = c_all[:, last], d_all[last]
                c_v0[i], target[i] = c_v0[last], target[last]
                hold0[i], hold0_row[i] = hold0[last], hold0_row[last]
                schur[i, :last] = schur[last, :last]
                schur[:last, i] = schur[:last, last]
                schur[i, i] = schur[last, last]
                cols[i] = cols[last]
            cols.pop()

        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            while True:
                k = len(cols)
                if k:
                    *_, zeta, info = lapack.dgesv(schur[:k, :k], c_v0[:k] - target[:k])
                    if info != 0:
                        s_k = schur[:k, :k]
                        zeta = np.linalg.lstsq(s_k, c_v0[:k] - target[:k], rcond=1e-12)[0]
                    mxl_e = mxl_v0 - e_all[:, :k] @ zeta
                    if hold0[:k].any():
                        mxl_e[rows + hold0_row[:k][hold0[:k]]] = zeta[hold0[:k]]
                else:
                    zeta, mxl_e = None, mxl_v0
                mx_e, lam_e = mxl_e[:rows], mxl_e[rows:]
                ip = np.nonzero(free & ((mx_e < lo_t) | (mx_e > hi_t)))[0]
                idl = np.nonzero(movable & (sign * lam_e < -release_tol))[0]
                settled = len(ip) == 0 and len(idl) == 0
                if settled or changes >= max_changes:
                    if not settled:
                        dx = v0[:n] if zeta is None else v0[:n] - u_all[:n, :k] @ zeta
                    else:
                        v = v0 if zeta is None else v0 - u_all[:, :k] @ zeta
                        dx = self._refine(
                            rhs, v, c_all[:, :k], u_all[:, :k], d_all[:k], schur[:k, :k],
                            target[:k], zeta,
                        )  # fmt: skip
                        mx_e = self._mx + self._m @ dx
                    viol = np.maximum(np.maximum(lo - mx_e, mx_e - hi), 0.0)
                    worst = float(np.max(viol[free], initial=0.0))
                    ok = settled and math.isfinite(worst) and bool(np.isfinite(dx).all())
                    return self._x + dx, worst, changes, ok
                # ratio test from the current point to this working set's end: the first row
                # to reach its bound (primal) or multiplier to reach zero (dual), both as
                # num / den with den > 0 (a row already past it: 0)
                up_p = mx_e[ip] > hi[ip]
                s_p = np.where(up_p, 1.0, -1.0)
                num_p = s_p * (np.where(up_p, hi[ip], lo[ip]) - mxl_c[ip])
                den_p = s_p * (mx_e[ip] - mxl_c[ip])
                s_d = sign[idl]
                lam_c = mxl_c[rows + idl]
                num = np.concatenate([num_p, s_d * lam_c])
                den = np.concatenate([den_p, s_d * (lam_c - lam_e[idl])])
                tau = np.maximum(num, 0.0) / np.maximum(den, 1e-300)
                j = int(np.argmin(tau))
                t = min(float(tau[j]), 1.0)
                if not math.isfinite(t):
                    return self._x + v0[:n], math.inf, changes, False
                mxl_c += t * (mxl_e - mxl_c)
                changes += 1
                if j < len(ip):  # a free row becomes binding at the bound it crosses
                    r, up = int(ip[j]), bool(up_p[j])
                    t_r = (hi[r] if up else lo[r]) - self._mx[r]
                    if not self._active[r]:
                        add(r, "hold", t_r)
                        held[r] = True
                    elif up == self._upper[r]:
                        remove(r, "release")  # back into W0: its K0 row holds that bound
                    else:  # released from one bound, binding at the other
                        add(r, "hold0", t_r)
                        held[r] = True
                    free[r], movable[r] = False, not self._fixed[r]
                    sign[r] = 1.0 if up else -1.0
                else:  # a working row's multiplier reaches zero: it leaves the working set
                    r = int(idl[j - len(ip)])
                    if held[r]:
                        held[r] = False
                        remove(r, "hold" if not self._active[r] else "hold0")
                    else:
                        add(r, "release", -self._lam[r])
                    free[r], movable[r] = True, False
                mxl_c[rows + r] = 0.0
