"""Sensitivity of the RTI QP's solution to the initial state, for the advanced-step feedback.

The QP of :mod:`festgp.mpc.qp` depends on the new state estimate x0 only through its first
equality rows (``dz_0 = x0 - z_bar_0``), so it can be solved in the preparation phase for the
predicted x0 (the shifted plan's first state) and corrected when the estimate arrives: the
advanced-step NMPC of Zavala and Biegler ("The advanced-step NMPC controller: optimality,
stability and robustness", Automatica 45, 2009), with the parametric sensitivity of an
interior-point solution (Fiacco, "Sensitivity analysis for nonlinear programming using penalty
methods", Math. Programming 10, 1976). At PIQP's solution (x, y, z, s) the perturbed optimality
conditions of ``min 1/2 x'Px + c'x  s.t.  Ax = b, h_l <= Gx <= h_u, x_l <= x <= x_u``, with the
complementarity products z s held at their barrier values, give

    [ P + G' D G + D_b   A' ] [ dx ]   [ 0  ]
    [ A                  0  ] [ dy ] = [ db ],   D = z_l / s_l + z_u / s_u  (per row),

D_b likewise for the variable bounds; db is non-zero in the x0 rows only. Active rows carry large
weights (held), inactive ones vanishing ones. The step is exact for the QP while the active set
does not change; :meth:`KKTSensitivity.corrected` detects and corrects a change (a refactorisation
there counts as a new factorisation, so a prepared step is used once). The KKT matrix keeps one
sparsity pattern, so it is refilled by index maps (one ``bincount``) and refactorised with QDLDL
(Stellato et al., the LDL' of OSQP) without a new symbolic analysis.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

KKT_REG = 1e-9  # -reg I on the equality block (quasi-definite, as OSQP's KKT)
MIN_SLACK = 1e-12
MAX_HELD = 24  # rows held through the Schur complement (one back-substitution each)


def _positions(mat: sp.csc_matrix, rows, cols) -> np.ndarray:
    """Index into ``mat.data`` of each (row, col) entry (``mat``: CSC, sorted, containing them)."""
    col_of = np.repeat(np.arange(mat.shape[1]), np.diff(mat.indptr))
    keys = col_of.astype(np.int64) * mat.shape[0] + mat.indices
    want = np.asarray(cols, np.int64) * mat.shape[0] + np.asarray(rows, np.int64)
    pos = np.searchsorted(keys, want)
    if np.any(pos >= len(keys)) or np.any(keys[np.minimum(pos, len(keys) - 1)] != want):
        raise AssertionError("entry outside the KKT pattern")
    return pos


class KKTSensitivity:
    """d(solution)/d(x0 rows) of the PIQP-split QP (module docstring), refactorised per QP.

    ``p_pattern``: upper triangle of P (CSC, the data order of ``px``); ``a_eq``, ``g``: the
    equality and inequality matrices (CSC, sorted: their data order is the caller's);
    ``x0_rows``: the rows of ``a_eq`` that hold x0.
    """

    def __init__(self, p_pattern: sp.csc_matrix, a_eq: sp.csc_matrix, g: sp.csc_matrix, x0_rows):
        import qdldl

        self._qdldl = qdldl
        n, m = p_pattern.shape[0], a_eq.shape[0]
        self.n, self.m = n, m
        self.x0_rows = np.arange(*x0_rows) if isinstance(x0_rows, tuple) else np.asarray(x0_rows)
        p_coo = sp.csc_matrix(p_pattern).tocoo()  # storage order: the order of px
        if np.any(p_coo.row > p_coo.col):
            raise ValueError("p_pattern must be the upper triangle of P")
        # Each row of G with its columns and the index of each entry in g's (CSC) data.
        tagged = sp.csc_matrix((np.arange(1.0, g.nnz + 1), g.indices, g.indptr), g.shape)
        by_row = tagged.tocsr()
        by_row.sort_indices()
        pi, pj, pa, pb, prow = [], [], [], [], []
        for r in range(g.shape[0]):  # pairs i <= j of a row's entries: (i, j) of G' D G
            lo, hi = by_row.indptr[r], by_row.indptr[r + 1]
            cols, idx = by_row.indices[lo:hi], by_row.data[lo:hi].astype(np.int64) - 1
            a, b = np.triu_indices(len(cols))
            pi.append(cols[a])
            pj.append(cols[b])
            pa.append(idx[a])
            pb.append(idx[b])
            prow.append(np.full(len(a), r))
        pi, pj = np.concatenate(pi), np.concatenate(pj)
        self._pa, self._pb = np.concatenate(pa), np.concatenate(pb)
        self._prow = np.concatenate(prow)
        a_coo = a_eq.tocoo()
        # The pattern of the upper-triangular KKT matrix.
        rows = np.concatenate([p_coo.row, pi, np.arange(n), a_coo.col, n + np.arange(m)])
        cols = np.concatenate([p_coo.col, pj, np.arange(n), n + a_coo.row, n + np.arange(m)])
        pattern = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(n + m, n + m))
        pattern.sum_duplicates()
        pattern.sort_indices()
        self._kkt = pattern
        self._pos_p = _positions(pattern, p_coo.row, p_coo.col)
        self._pos_gg = _positions(pattern, pi, pj)
        self._pos_diag = _positions(pattern, np.arange(n), np.arange(n))
        # A_eq's entries in its CSC data order (the caller's), at (col, n + row).
        a_rows = np.repeat(np.arange(a_eq.shape[1]), np.diff(a_eq.indptr))
        self._pos_a = _positions(pattern, a_rows, n + a_eq.indices)
        self._pos_reg = _positions(pattern, n + np.arange(m), n + np.arange(m))
        self._pos = np.concatenate(
            [self._pos_p, self._pos_gg, self._pos_diag, self._pos_a, self._pos_reg]
        )
        self._reg = np.full(m, -KKT_REG)
        self._solver = None
        self._rhs = np.zeros(n + m)
        self.version = 0  # counts factorisations: a step is only valid for its own

    @staticmethod
    def _weights(z, s, bound) -> np.ndarray:
        """z / s of the finite bounds (0 for an infinite bound: that row has no barrier)."""
        z, s = np.asarray(z), np.asarray(s)
        return np.where(np.isfinite(bound), z / np.maximum(s, MIN_SLACK), 0.0)

    def factor(self, px, a_eq_data, g_data, h_l, h_u, x_l, x_u, result) -> bool:
        """Refill and factorise the KKT matrix at PIQP's ``result``; False if not finite."""
        self._data = (np.asarray(px), np.asarray(a_eq_data), np.asarray(g_data))
        bounds_l, bounds_u = np.concatenate([h_l, x_l]), np.concatenate([h_u, x_u])
        self._zl = np.concatenate([result.z_l, result.z_bl])
        self._zu = np.concatenate([result.z_u, result.z_bu])
        self._wl = self._weights(self._zl, np.concatenate([result.s_l, result.s_bl]), bounds_l)
        self._wu = self._weights(self._zu, np.concatenate([result.s_u, result.s_bu]), bounds_u)
        return self._refactor(np.zeros(len(self._wl), dtype=bool))

    def _refactor(self, released: np.ndarray) -> bool:
        """Factorise with the barrier weights of the ``released`` rows (of G, then the bounds)
        set to zero."""
        px, a_data, g_data = self._data
        w = np.where(released, 0.0, self._wl + self._wu)
        ng = len(w) - self.n
        gg = g_data[self._pa] * g_data[self._pb] * w[:ng][self._prow]
        vals = np.concatenate([px, gg, w[ng:], a_data, self._reg])
        self.version += 1
        if not np.all(np.isfinite(vals)):
            self._solver = None
            return False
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
        return True

    def step(self, d_x0: np.ndarray, force=None) -> np.ndarray:
        """dx for a change ``d_x0`` of the x0 rows' right-hand side (after :meth:`factor`);
        ``force``: the stationarity residual the step must cancel (n,), e.g. the multipliers
        of released rows, which drop to zero."""
        rhs = self._rhs
        rhs[:] = 0.0
        rhs[self.n + self.x0_rows] = d_x0
        if force is not None:
            rhs[: self.n] = force
        return self._solver.solve(rhs)[: self.n]

    def corrected(self, x_ref, d_x0, check, tol: float, release_tol: float, max_rounds: int):
        """The QP's solution for the x0 change ``d_x0``, from the solution ``x_ref`` it was
        factorised at: the sensitivity step, then up to ``max_rounds`` active-set corrections.
        A correction holds every row of ``check = (M, lo, hi)`` (the QP's inequality rows and
        variable bounds) violated by more than ``tol`` at its bound, through the Schur
        complement of the factorised KKT system (as sIPOPT does for active-set changes:
        Pirnay, Lopez-Negrete and Biegler, "Optimal sensitivity based on IPOPT", Math. Prog.
        Comp. 4, 2012), and releases every active row whose multiplier the step drives below
        ``-release_tol`` (its barrier weight dropped: one refactorisation). Returns (x, the
        worst violation left (inf when more than ``MAX_HELD`` rows change), rounds used,
        whether x is the QP's solution to those tolerances)."""
        m_rows, lo, hi = check
        released = np.zeros(m_rows.shape[0], dtype=bool)
        held: dict[int, bool] = {}  # row -> held at its upper bound (else its lower one)
        mx_ref = m_rows @ x_ref
        base = self.step(d_x0)
        dx, nu = base, np.zeros(0)
        rounds = 0
        while True:
            dmx = m_rows @ dx
            mx = mx_ref + dmx
            viol = np.maximum(np.maximum(lo - mx, mx - hi), 0.0)
            worst = float(viol.max())
            if not math.isfinite(worst):
                return x_ref + dx, math.inf, rounds, False
            # linearised complementarity: z_l' = z_l - (z_l/s_l) d(Mx), z_u' = z_u + (z_u/s_u) d(Mx)
            z_l = np.where(released, 0.0, self._zl - self._wl * dmx)
            z_u = np.where(released, 0.0, self._zu + self._wu * dmx)
            if held:
                idx = np.fromiter(held, dtype=np.int64, count=len(held))
                upper = np.fromiter(held.values(), dtype=bool, count=len(held))
                z_u[idx[upper]] += nu[upper]  # a held row's multiplier: nu >= 0 at an upper bound
                z_l[idx[~upper]] -= nu[~upper]
            release = (z_l < -release_tol) | (z_u < -release_tol)
            accurate = worst <= tol and not release.any()
            if accurate or rounds == max_rounds:
                break
            violated = np.nonzero(viol > tol)[0]
            if len(violated) + len(held) > MAX_HELD:  # a new active set, not a correction
                worst = math.inf
                break
            rounds += 1
            changed = False
            for r in np.nonzero(release)[0]:  # a held row leaves the held set; an active row
                if held.pop(int(r), None) is None and not released[r]:  # loses its weight
                    released[r] = changed = True
            for r in violated:
                held[int(r)] = bool(mx[r] > hi[r])
            if changed:
                if not self._refactor(released):
                    return x_ref + dx, math.inf, rounds, False
                # the released rows' multipliers drop to zero: their force moves to the rhs
                z_net = np.where(released, self._zu - self._zl, 0.0)
                base = self.step(d_x0, m_rows.T @ z_net)
            if held:
                idx = np.fromiter(held, dtype=np.int64, count=len(held))
                upper = np.fromiter(held.values(), dtype=bool, count=len(held))
                rows = m_rows[idx]
                target = np.where(upper, hi[idx], lo[idx]) - mx_ref[idx]
                dx, nu = self._with_rows(base, rows, target)
            else:
                dx, nu = base, np.zeros(0)
        return x_ref + dx, worst, rounds, accurate

    def _with_rows(self, base, rows: sp.csr_matrix, t) -> np.ndarray:
        """The step ``base`` with ``rows @ dx = t`` added as equalities (Schur complement),
        and their multipliers."""
        n = self.n
        cols = rows.toarray()
        u = np.empty((n, len(t)))
        rhs = self._rhs
        for j in range(len(t)):  # one back-substitution per held row (tens of microseconds)
            rhs[:] = 0.0
            rhs[:n] = cols[j]
            u[:, j] = self._solver.solve(rhs)[:n]
        schur = cols @ u
        nu = np.linalg.lstsq(schur, cols @ base - t, rcond=1e-10)[0]
        return base - u @ nu, nu

    @staticmethod
    def inequalities(g, h_l, h_u, x_l, x_u) -> tuple:
        """``(M, lo, hi)``: the rows of G and the variable bounds as one row set (CSR)."""
        m_rows = sp.vstack([g, sp.eye(g.shape[1], format="csr")], format="csr")
        return m_rows, np.concatenate([h_l, x_l]), np.concatenate([h_u, x_u])
