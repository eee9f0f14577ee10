"""The sparse QP of one SQP iteration: fixed sparsity built once, numeric values by one jit call.

Variables (delta form about the linearisation point z_bar, w_bar):
``[dz_0 .. dz_N, dw_0 .. dw_{N-1}]``. Constraint rows, in order:
  1. dz_0 = x0 - z_bar_0 (the initial state only by equality: a bound on it stalls solvers)
  2. dz_{k+1} - A_k dz_k - B_k dw_k = F(z_bar_k, w_bar_k) - z_bar_{k+1}     (dynamics, N x 8)
  3. h_lower - h_bar_k <= Jh_k [dz_{k+1}; dw_k] <= h_upper - h_bar_k        (stage constraints)
  4. |a_k - a_{k-1}| <= jerk dt, a_{-1} the acceleration last sent          (acceleration rate)
  5. w_lower - w_bar_k <= dw_k <= w_upper - w_bar_k                          (input/slack boxes)
  6. |delta_{k+1}| <= delta_max                                              (steering range)
Cost: Gauss-Newton Hessian J_R^T J_R per stage (15 x 15 blocks of (z_{k+1}, w_k)) plus a proximal
term ``step_regularization`` I on the step (damps the step, leaves the SQP fixed point where it is),
and the exact gradient. Every block keeps its structural zeros, so the pattern never changes and the
solver object is set up once and then only given new numbers (``Px``, ``Ax``, ``q``, ``l``, ``u``).

The model Jacobian pushes only the 7 tangent directions that matter (psi, v_x, v_y, r, delta; a,
ddelta): the step is invariant to translation (X, Y) and s, v_s enter linearly.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from festgp.memo import device_tree, structure_key, value_key
from festgp.mpc.learned import LearnedParams, vehicle_of
from festgp.mpc.problem import IA, IDELTA, IS, IVS, NH, NV, NW, NZ, OCP

NB = NZ + NW  # stage block (z_{k+1}, w_k)
HESS_REG = 1e-6


@dataclass(frozen=True)
class StagePatterns:
    """Structural non-zeros of the per-stage blocks, as (row, col) index arrays.

    ``hess``: upper triangle of J_R^T J_R (15 x 15, diagonal always kept); ``jh``: constraint
    Jacobian (NH x 15); ``a``/``b``: model Jacobians (8 x 8, 8 x 3).
    """

    hess: tuple[np.ndarray, np.ndarray]
    jh: tuple[np.ndarray, np.ndarray]
    a: tuple[np.ndarray, np.ndarray]
    b: tuple[np.ndarray, np.ndarray]

    @classmethod
    def dense(cls) -> StagePatterns:
        full = np.ones((NH, NB), bool)
        return cls(
            np.triu_indices(NB),
            np.nonzero(full),
            np.nonzero(np.ones((NZ, NZ), bool)),
            np.nonzero(np.ones((NZ, 3), bool)),
        )

    @classmethod
    def detect(cls, ocp: OCP, params, samples: int = 24, seed: int = 0) -> StagePatterns:
        """Union of the non-zeros of the Jacobians at random stage points spanning the model's
        range (speeds 0.2..35 m/s, both sides of the kinematic blend, all headings). Entries that
        are structurally zero are exactly zero at every point; everything else is kept."""
        rng = np.random.default_rng(seed)
        lo_z = np.array([-50, -50, -np.pi, 0.2, -2.5, -2.5, -0.55, -50.0])
        hi_z = np.array([50, 50, np.pi, 35.0, 2.5, 2.5, 0.55, 50.0])
        lo_w = np.array([-10, -1, 0, 0, 0, 0, 0.0])
        hi_w = np.array([8, 1, 35, 2, 2, 2, 2.0])
        lo_p = np.array([-50, -50, -np.pi, -0.3, -50, 0.5, 0.5, 0, -10.0, 0.0, 0.0, 0.3])
        hi_p = np.array([50, 50, np.pi, 0.3, 50, 4, 4, 35, 200.0, 0.5, 0.5, 1.0])
        z = rng.uniform(lo_z, hi_z, (samples, NZ))
        z1 = rng.uniform(lo_z, hi_z, (samples, NZ))
        w = rng.uniform(lo_w, hi_w, (samples, NW))
        p = rng.uniform(lo_p, hi_p, (samples, len(lo_p)))
        if ocp.config.solver.vehicle_argument:  # one compiled function per structure
            lin = jax.jit(lambda z, w, z1, p, prm: stage_linearization(ocp, prm)(z, w, z1, p))
            _, a, b, _, _, jr, jh, _ = lin(z, w, z1, p, params)
        else:
            _, a, b, _, _, jr, jh, _ = jax.jit(stage_linearization(ocp, params))(z, w, z1, p)
        nz = [np.any(np.asarray(m) != 0.0, axis=0) for m in (a, b, jr, jh)]
        a_nz, b_nz, jr_nz, jh_nz = nz
        hess_nz = (jr_nz.T.astype(int) @ jr_nz.astype(int)) > 0
        hess_nz |= np.eye(NB, dtype=bool)
        hess_nz = np.triu(hess_nz)
        return cls(np.nonzero(hess_nz), np.nonzero(jh_nz), np.nonzero(a_nz), np.nonzero(b_nz))


@dataclass(frozen=True, eq=False)
class QPStructure:
    """Index layout, sparsity patterns and the COO -> CSC permutations of P and A."""

    n: int
    n_var: int
    n_con: int
    p_pattern: sp.csc_matrix
    a_pattern: sp.csc_matrix
    p_perm: np.ndarray
    a_perm: np.ndarray
    rows: dict
    stage: StagePatterns

    @classmethod
    def build(cls, n: int, stage: StagePatterns | None = None) -> QPStructure:
        stage = stage or StagePatterns.dense()
        nzv = (n + 1) * NZ
        n_var = nzv + n * NW
        k = np.arange(n)

        def iz(kk, j):
            return np.asarray(kk)[..., None] * NZ + np.asarray(j)

        def iw(kk, j):
            return nzv + np.asarray(kk)[..., None] * NW + np.asarray(j)

        # P: diagonal of z_0, then the upper triangle of each stage block.
        blk = np.concatenate([iz(k + 1, np.arange(NZ)), iw(k, np.arange(NW))], axis=1)  # (n, 15)
        tri_i, tri_j = stage.hess
        p_rows = np.concatenate([np.arange(NZ), blk[:, tri_i].ravel()])
        p_cols = np.concatenate([np.arange(NZ), blk[:, tri_j].ravel()])

        rows, cols, r0 = [], [], 0
        sections = {}

        def add(r, c, name=None, count=None):
            rows.append(np.asarray(r).ravel())
            cols.append(np.asarray(c).ravel())
            if name is not None:
                sections[name] = (r0, r0 + count)

        # 1. initial state
        add(np.arange(NZ), np.arange(NZ), "x0", NZ)
        r0 += NZ
        # 2. dynamics: per stage [I on z_{k+1} (8), -A (8x8), -B (8x3: a, ddelta, v_s)]
        dyn_r = r0 + k[:, None] * NZ + np.arange(NZ)  # (n, 8)
        (ai, aj), (bi, bj) = stage.a, stage.b
        r_i = np.concatenate([dyn_r, dyn_r[:, ai], dyn_r[:, bi]], axis=1)
        c_i = np.concatenate(
            [iz(k + 1, np.arange(NZ)), iz(k, aj), iw(k, bj)],
            axis=1,
        )
        add(r_i, c_i, "dynamics", n * NZ)
        r0 += n * NZ
        # 3. stage constraints: NH x 15 per stage (structural non-zeros)
        h_r = r0 + k[:, None] * NH + np.arange(NH)  # (n, NH)
        hi_, hj_ = stage.jh
        add(h_r[:, hi_], blk[:, hj_], "stage", n * NH)
        r0 += n * NH
        # 4. acceleration rate: a_k (k >= 0) and -a_{k-1} (k >= 1)
        add(r0 + k, iw(k, IA), "jerk", n)
        rows.append(r0 + k[1:])
        cols.append(iw(k[1:] - 1, IA).ravel())
        r0 += n
        # 5. boxes on w
        add(r0 + np.arange(n * NW), nzv + np.arange(n * NW), "box", n * NW)
        r0 += n * NW
        # 6. steering range on delta_1..delta_N
        add(r0 + k, iz(k + 1, IDELTA), "steer", n)
        r0 += n
        a_rows, a_cols = np.concatenate(rows), np.concatenate(cols)

        def pattern(r, c, shape):
            m = sp.coo_matrix((np.arange(1, len(r) + 1, dtype=float), (r, c)), shape=shape)
            m = m.tocsc()
            m.sort_indices()
            if m.nnz != len(r):
                raise AssertionError("duplicate entries in a QP sparsity pattern")
            return m, (m.data - 1).astype(np.int64)

        p_pat, p_perm = pattern(p_rows, p_cols, (n_var, n_var))
        a_pat, a_perm = pattern(a_rows, a_cols, (r0, n_var))
        return cls(n, n_var, r0, p_pat, a_pat, p_perm, a_perm, sections, stage)

    def split(self, x):
        """(dz (N+1, 8), dw (N, 7)) from a primal vector."""
        nzv = (self.n + 1) * NZ
        return x[:nzv].reshape(self.n + 1, NZ), x[nzv:].reshape(self.n, NW)


def stage_linearization(ocp: OCP, params):
    """Function (z_bar, w_bar, p) -> per-stage model, cost and constraint Jacobians (vmapped)."""
    tangents = jnp.eye(7)  # psi, vx, vy, r, delta, a, ddelta

    def model_jac(z, w):
        x, u = z[:NV], w[:2]

        def jvp(t):
            tx = jnp.concatenate([jnp.zeros(2), t[:5]])
            return jax.jvp(lambda xx, uu: ocp.step_vehicle(xx, uu, params), (x, u), (tx, t[5:]))

        x_next, cols = jax.vmap(jvp, out_axes=(None, 1))(tangents)  # (7,), (7, 7)
        a = jnp.eye(NZ).at[:NV, 2:NV].set(cols[:, :5])
        b = jnp.zeros((NZ, 3)).at[:NV, :2].set(cols[:, 5:]).at[IS, 2].set(ocp.dt)
        f = jnp.concatenate([x_next, (z[IS] + ocp.dt * w[IVS])[None]])
        return f, a, b

    def cost_con(z1, w, p):
        def both(zw):
            zz, ww = zw[:NZ], zw[NZ:]
            r = ocp.residuals(zz, ww, p, params)
            h = ocp.constraints(zz, ww, p, params)
            lin = ocp.linear_cost(zz, ww, p)
            return r, h, lin

        def with_values(zw):
            out = both(zw)
            return out, out

        (jr, jh, glin), (r, h, _) = jax.jacfwd(with_values, has_aux=True)(jnp.concatenate([z1, w]))
        return r, h, jr, jh, glin

    def per_stage(z, w, z1, p):
        f, a, b = model_jac(z, w)
        r, h, jr, jh, glin = cost_con(z1, w, p)
        return f, a, b, r, h, jr, jh, glin

    return jax.vmap(per_stage)


def make_assembler(ocp: OCP, structure: QPStructure, params):
    """``assemble(z_bar, w_bar, P, x0, a_prev, params) -> (Px, q, Ax, l, u, info)``, jitted.

    ``P`` holds the stage parameters p_1..p_N (N, NP). ``info`` has the stage cost and the
    linearisation's dynamics defect (for convergence checks). A GP (LearnedParams) is an
    argument, so an adapted GP of the same size runs without recompiling. The vehicle parameters
    of ``params`` are compiled in as constants (other values raise ``ValueError``; equal ones in
    another object are accepted), or with ``solver.vehicle_argument`` are an argument too (their
    leaves converted once per object, :func:`festgp.memo.device_tree`): other values of the
    same structure (a fitted car, another grip) then run without recompiling, another structure
    raises ``ValueError``.
    """
    vehicle = vehicle_of(params)
    learned = isinstance(params, LearnedParams)
    n = ocp.n
    pat = structure.stage
    reg = max(ocp.config.solver.step_regularization, HESS_REG)
    tri_i, tri_j = pat.hess
    w_lo, w_hi = jnp.asarray(ocp.w_lower), jnp.asarray(ocp.w_upper)
    h_lo, h_hi = jnp.asarray(ocp.h_lower), jnp.asarray(ocp.h_upper)
    jerk, dmax = ocp.jerk_step_mps2, ocp.steer_max_rad
    p_perm, a_perm = jnp.asarray(structure.p_perm), jnp.asarray(structure.a_perm)

    def assemble_gp(zbar, wbar, pstage, x0, a_prev, vehicle, gp):
        params = LearnedParams(vehicle, gp) if learned else vehicle
        lin = stage_linearization(ocp, params)
        f, a, b, r, h, jr, jh, glin = lin(zbar[:-1], wbar, zbar[1:], pstage)
        hess = jnp.einsum("kri,krj->kij", jr, jr) + reg * jnp.eye(NB)
        grad = jnp.einsum("kri,kr->ki", jr, r) + glin
        px = jnp.concatenate([jnp.full(NZ, reg), hess[:, tri_i, tri_j].ravel()])[p_perm]
        q = jnp.concatenate([jnp.zeros(NZ), grad[:, :NZ].ravel(), grad[:, NZ:].ravel()])
        dyn_vals = jnp.concatenate(
            [jnp.ones((n, NZ)), -a[:, pat.a[0], pat.a[1]], -b[:, pat.b[0], pat.b[1]]], axis=1
        )
        ax = jnp.concatenate(
            [
                jnp.ones(NZ),
                dyn_vals.ravel(),
                jh[:, pat.jh[0], pat.jh[1]].ravel(),
                jnp.ones(n),
                -jnp.ones(n - 1),
                jnp.ones(n * NW),
                jnp.ones(n),
            ]
        )[a_perm]
        defect = f - zbar[1:]
        a_seq = wbar[:, IA]
        da = a_seq - jnp.concatenate([jnp.reshape(a_prev, (1,)), a_seq[:-1]])
        lo = jnp.concatenate(
            [
                x0 - zbar[0],
                defect.ravel(),
                (h_lo - h).ravel(),
                -jerk - da,
                (w_lo - wbar).ravel(),
                -dmax - zbar[1:, IDELTA],
            ]
        )
        hi = jnp.concatenate(
            [
                x0 - zbar[0],
                defect.ravel(),
                (h_hi - h).ravel(),
                jerk - da,
                (w_hi - wbar).ravel(),
                dmax - zbar[1:, IDELTA],
            ]
        )
        cost = 0.5 * jnp.sum(r * r) + jnp.sum(jax.vmap(ocp.linear_cost)(zbar[1:], wbar, pstage))
        info = {"cost": cost, "defect": jnp.max(jnp.abs(defect)), "h": h}
        return px, q, ax, lo, hi, info

    if ocp.config.solver.vehicle_argument:
        jitted = jax.jit(assemble_gp)
        built = structure_key(vehicle)

        def assemble(zbar, wbar, pstage, x0, a_prev, params):
            v = device_tree(vehicle_of(params))
            if jax.tree_util.tree_structure(v) != built[0]:
                raise ValueError(
                    "this QP assembler was compiled for vehicle parameters of another structure; "
                    "build a new RTISolver for these"
                )
            return jitted(zbar, wbar, pstage, x0, a_prev, v, params.gp if learned else None)

        assemble._cache_size = jitted._cache_size
        return assemble

    def assemble_constant(zbar, wbar, pstage, x0, a_prev, gp):
        return assemble_gp(zbar, wbar, pstage, x0, a_prev, vehicle, gp)

    jitted = jax.jit(assemble_constant)
    vehicle_key = value_key(vehicle)
    equal = {id(vehicle): vehicle}  # parameter objects found equal to the compiled ones (kept)

    def assemble(zbar, wbar, pstage, x0, a_prev, params):
        v = vehicle_of(params)
        if equal.get(id(v)) is not v:
            if value_key(v) != vehicle_key:
                raise ValueError(
                    "this QP assembler was compiled for other vehicle parameters; build a new "
                    "RTISolver for these"
                )
            equal[id(v)] = v
        return jitted(zbar, wbar, pstage, x0, a_prev, params.gp if learned else None)

    assemble._cache_size = jitted._cache_size
    return assemble
