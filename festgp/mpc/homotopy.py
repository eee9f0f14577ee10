"""The inner loop of the advanced step's active-set homotopy (:mod:`festgp.mpc.sensitivity`),
compiled with numba.

The loop makes one active-set change per pass: a back-substitution with the factorised K0, a
small dense solve with the Schur complement of the bordering columns, and a ratio test over
every row. In NumPy a pass is dozens of small array calls whose interpreter overhead exceeds
their arithmetic; compiled, only the arithmetic is left.

Conventions (as :class:`festgp.mpc.sensitivity.KKTSensitivity`): the KKT vector is
``[x (n); equality multipliers (m); multipliers of M's rows (rows)]``; K0 = P (I + L) D (I + L)' P'
from QDLDL (``L`` strictly lower, CSC; ``perm``: P[perm[i], i] = 1); M = [G; I_bounded] by rows
(CSR); ``full`` the unregularised KKT matrix, both triangles (CSR), for the refinement.
Column kinds: 0 "hold" (a free row held at a bound), 1 "release" (a working row's multiplier
pinned at zero), 2 "hold0" (a released working row held at its other bound).
"""

from __future__ import annotations

import numpy as np
from numba import njit

HOLD, RELEASE, HOLD0 = 0, 1, 2


@njit(cache=True)
def ldl_solve(lp, li, lx, dinv, perm, b):
    """K0^-1 b from the factors: P (I + L) D (I + L)' P' x = b."""
    size = b.shape[0]
    y = np.empty(size)
    for i in range(size):
        y[i] = b[perm[i]]
    for j in range(size):
        yj = y[j]
        if yj != 0.0:
            for k in range(lp[j], lp[j + 1]):
                y[li[k]] -= lx[k] * yj
    for i in range(size):
        y[i] *= dinv[i]
    for j in range(size - 1, -1, -1):
        acc = y[j]
        for k in range(lp[j], lp[j + 1]):
            acc -= lx[k] * y[li[k]]
        y[j] = acc
    x = np.empty(size)
    for i in range(size):
        x[perm[i]] = y[i]
    return x


@njit(cache=True)
def _csr_matvec(indptr, indices, data, x, out):
    for r in range(out.shape[0]):
        acc = 0.0
        for k in range(indptr[r], indptr[r + 1]):
            acc += data[k] * x[indices[k]]
        out[r] = acc


@njit(cache=True)
def _small_solve(a, b):
    """a^-1 b for a small dense matrix (LU with partial pivoting); least squares if singular."""
    k = b.shape[0]
    lu = a.copy()
    x = b.copy()
    for c in range(k):
        piv = c
        big = abs(lu[c, c])
        for r in range(c + 1, k):
            if abs(lu[r, c]) > big:
                big, piv = abs(lu[r, c]), r
        if big <= 1e-300:
            return np.linalg.lstsq(a, b, rcond=1e-12)[0]
        if piv != c:
            for j in range(k):
                lu[c, j], lu[piv, j] = lu[piv, j], lu[c, j]
            x[c], x[piv] = x[piv], x[c]
        for r in range(c + 1, k):
            f = lu[r, c] / lu[c, c]
            if f != 0.0:
                for j in range(c + 1, k):
                    lu[r, j] -= f * lu[c, j]
                x[r] -= f * x[c]
    for c in range(k - 1, -1, -1):
        acc = x[c]
        for j in range(c + 1, k):
            acc -= lu[c, j] * x[j]
        x[c] = acc / lu[c, c]
    return x


@njit(cache=True)
def _column_dot(mp, mi, mx_data, lam0, kind, r, vec):
    """c' vec for the bordering column of kind ``kind`` on row ``r``: its entries are M's row
    r (hold, hold0) and a 1 at that row's multiplier (hold, release)."""
    acc = 0.0
    if kind != RELEASE:
        for q in range(mp[r], mp[r + 1]):
            acc += mx_data[q] * vec[mi[q]]
    if kind != HOLD0:
        acc += vec[lam0 + r]
    return acc


@njit(cache=True)
def _column_axpy(mp, mi, mx_data, lam0, kind, r, alpha, vec):
    """vec += alpha c for that column (:func:`_column_dot`)."""
    if kind != RELEASE:
        for q in range(mp[r], mp[r + 1]):
            vec[mi[q]] += alpha * mx_data[q]
    if kind != HOLD0:
        vec[lam0 + r] += alpha


def workspace(cap: int, size: int, rows: int) -> tuple:
    """Work arrays of :func:`homotopy` for ``cap`` bordering columns."""
    return (
        np.empty((cap, size)),
        np.empty((cap, 2 * rows)),
        np.empty((cap, cap)),
    )


@njit(cache=True)
def homotopy(
    lp, li, lx, dinv, perm,  # K0's factors
    mp, mi, mx_data,  # M by rows
    fp, fi, fx,  # the unregularised KKT matrix (CSR, both triangles)
    rhs_c, x0_idx, d_x0,  # K0's constant right-hand side, the x0 rows (KKT index), the change
    mx, lam, lo, hi, active, upper, fixed,  # the prepared solution's rows
    n, m, tol, release_tol, max_changes, refine_steps,
    u_all, e_all, schur,  # workspace: (cap, size), (cap, 2 rows), (cap, cap)
):  # fmt: skip
    """The homotopy of :meth:`KKTSensitivity.corrected`. Returns (dx, the worst violation of
    the free rows at dx, active-set changes made, whether dx is the QP's step). The workspace
    (:func:`workspace`, cap = max_changes + 1 columns) is kept by the caller between calls, so a
    call in the control loop allocates nothing."""
    rows = mx.shape[0]
    size = rhs_c.shape[0]
    lam0 = n + m
    rhs = rhs_c.copy()
    for i in range(x0_idx.shape[0]):
        rhs[x0_idx[i]] += d_x0[i]
    v0 = ldl_solve(lp, li, lx, dinv, perm, rhs)
    # (M x, multipliers) at the end point of the working set before bordering
    mxl_v0 = np.empty(2 * rows)
    _csr_matvec(mp, mi, mx_data, v0[:n], mxl_v0[:rows])
    for r in range(rows):
        mxl_v0[r] += mx[r]
        mxl_v0[rows + r] = lam[r] + v0[lam0 + r]
    cap = max_changes + 1
    if u_all.shape[0] < cap or u_all.shape[1] != size or e_all.shape[1] != 2 * rows:
        raise ValueError("homotopy workspace too small")
    # u_all: K0^-1 of each bordering column, e_all: (M u_x, u_lambda); the columns themselves
    # follow from (col_row, col_kind) (:func:`_column_dot`)
    d_all = np.empty(cap)  # the bordered diagonal
    c_v0 = np.empty(cap)
    target = np.empty(cap)
    col_row = np.empty(cap, np.int64)
    col_kind = np.empty(cap, np.int64)
    free = ~active
    movable = active & ~fixed
    sign = np.where(upper, 1.0, -1.0)
    held = np.zeros(rows, np.bool_)
    mxl_c = np.empty(2 * rows)
    mxl_c[:rows] = mx
    mxl_c[rows:] = lam
    mxl_e = np.empty(2 * rows)
    work = np.empty(rows)
    zeta = np.empty(0)
    changes = 0
    k = 0
    while True:
        mxl_e[:] = mxl_v0
        if k:
            zeta = _small_solve(schur[:k, :k], c_v0[:k] - target[:k])
            for i in range(k):
                zi = zeta[i]
                for r in range(2 * rows):
                    mxl_e[r] -= e_all[i, r] * zi
            for i in range(k):
                if col_kind[i] == HOLD0:
                    mxl_e[rows + col_row[i]] = zeta[i]
        # the end point's violations: free rows past a bound, working multipliers of the
        # wrong sign; the ratio test finds the first one met on the way there
        best_tau, best_r, best_primal, best_up, violated = np.inf, -1, False, False, False
        for r in range(rows):  # primal candidates first
            if free[r] and (mxl_e[r] < lo[r] - tol or mxl_e[r] > hi[r] + tol):
                violated = True
                up = mxl_e[r] > hi[r]
                s = 1.0 if up else -1.0
                num = s * ((hi[r] if up else lo[r]) - mxl_c[r])
                den = s * (mxl_e[r] - mxl_c[r])
                tau = max(num, 0.0) / max(den, 1e-300)
                if tau < best_tau or best_r < 0:
                    best_tau, best_r, best_primal, best_up = tau, r, True, up
        for r in range(rows):
            lam_e = mxl_e[rows + r]
            if movable[r] and sign[r] * lam_e < -release_tol:
                violated = True
                lam_c = mxl_c[rows + r]
                num = sign[r] * lam_c
                den = sign[r] * (lam_c - lam_e)
                tau = max(num, 0.0) / max(den, 1e-300)
                if tau < best_tau or best_r < 0:
                    best_tau, best_r, best_primal, best_up = tau, r, False, False
        if not violated or changes >= max_changes:
            v = v0.copy()
            for i in range(k):
                for j in range(size):
                    v[j] -= u_all[i, j] * zeta[i]
            if not violated:  # refine against the unregularised system
                for _ in range(refine_steps):
                    r_v = np.empty(size)
                    _csr_matvec(fp, fi, fx, v, r_v)
                    r_v = rhs - r_v
                    if k == 0:
                        v += ldl_solve(lp, li, lx, dinv, perm, r_v)
                        continue
                    r_t = np.empty(k)
                    for i in range(k):
                        kind, row = col_kind[i], col_row[i]
                        cv = _column_dot(mp, mi, mx_data, lam0, kind, row, v)
                        _column_axpy(mp, mi, mx_data, lam0, kind, row, -zeta[i], r_v)
                        r_t[i] = target[i] - cv - d_all[i] * zeta[i]
                    y = ldl_solve(lp, li, lx, dinv, perm, r_v)
                    cy = np.empty(k)
                    for i in range(k):
                        cy[i] = _column_dot(mp, mi, mx_data, lam0, col_kind[i], col_row[i], y)
                        cy[i] -= r_t[i]
                    dz = _small_solve(schur[:k, :k], cy)
                    for i in range(k):
                        for j in range(size):
                            y[j] -= u_all[i, j] * dz[i]
                    v += y
                    zeta = zeta + dz
            dx = v[:n].copy()
            _csr_matvec(mp, mi, mx_data, dx, work)
            worst = 0.0
            finite = True
            for r in range(rows):
                if free[r]:
                    mx_r = mx[r] + work[r]
                    if not np.isfinite(mx_r):
                        worst = np.inf
                    else:
                        worst = max(worst, lo[r] - mx_r, mx_r - hi[r])
            for j in range(n):
                if not np.isfinite(dx[j]):
                    finite = False
            return dx, worst, changes, (not violated) and np.isfinite(worst) and finite
        t = min(best_tau, 1.0)
        if not np.isfinite(t):
            return v0[:n].copy(), np.inf, changes, False
        for r in range(2 * rows):
            mxl_c[r] += t * (mxl_e[r] - mxl_c[r])
        changes += 1
        r = best_r
        add_kind = -1
        drop_kind = -1
        t_r = 0.0
        if best_primal:  # a free row becomes binding at the bound it crosses
            up = best_up
            t_r = (hi[r] if up else lo[r]) - mx[r]
            if not active[r]:
                add_kind = HOLD
                held[r] = True
            elif up == upper[r]:
                drop_kind = RELEASE  # back into W0: its K0 row holds that bound
            else:  # released from one bound, binding at the other
                add_kind = HOLD0
                held[r] = True
            free[r] = False
            movable[r] = not fixed[r]
            sign[r] = 1.0 if up else -1.0
        else:  # a working row's multiplier reaches zero: it leaves the working set
            if held[r]:
                held[r] = False
                drop_kind = HOLD if not active[r] else HOLD0
            else:
                add_kind = RELEASE
                t_r = -lam[r]
            free[r] = True
            movable[r] = False
        if add_kind >= 0:
            col = np.zeros(size)
            _column_axpy(mp, mi, mx_data, lam0, add_kind, r, 1.0, col)
            u = ldl_solve(lp, li, lx, dinv, perm, col)
            u_all[k] = u
            d_all[k] = -1.0 if add_kind == HOLD else 0.0
            _csr_matvec(mp, mi, mx_data, u[:n], e_all[k, :rows])
            e_all[k, rows:] = u[lam0:]
            for j in range(k + 1):  # c_r' u_j, j <= k
                acc = _column_dot(mp, mi, mx_data, lam0, add_kind, r, u_all[j])
                schur[k, j] = acc
                schur[j, k] = acc
            schur[k, k] -= d_all[k]
            c_v0[k] = _column_dot(mp, mi, mx_data, lam0, add_kind, r, v0)
            target[k] = t_r
            col_row[k] = r
            col_kind[k] = add_kind
            k += 1
        else:  # remove the column (r, drop_kind): the last column takes its place
            i = 0
            while col_row[i] != r or col_kind[i] != drop_kind:
                i += 1
            last = k - 1
            if i != last:
                u_all[i] = u_all[last]
                e_all[i] = e_all[last]
                d_all[i] = d_all[last]
                c_v0[i] = c_v0[last]
                target[i] = target[last]
                col_row[i] = col_row[last]
                col_kind[i] = col_kind[last]
                for j in range(last):
                    schur[i, j] = schur[last, j]
                    schur[j, i] = schur[j, last]
                schur[i, i] = schur[last, last]
            k -= 1
        mxl_c[rows + r] = 0.0
