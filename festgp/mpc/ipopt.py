"""The reference NLP solver: the problem of :mod:`festgp.mpc.problem` solved to convergence by
CasADi + IPOPT (the real-time SQP of :mod:`festgp.mpc.rti` is tested against it).

The NLP is built once, for fixed vehicle parameters, from the very same ``OCP`` functions with the
CasADi math namespace (:func:`festgp.physics.ops.casadi_ops`): one CasADi ``Function`` per stage
type (dynamics defect; cost and constraints), mapped over the horizon.

Decision vector ``[z_0 .. z_N, w_0 .. w_{N-1}]`` (the layout of the QP in :mod:`festgp.mpc.qp`);
NLP parameters ``[x0 (8), P (N x 9, row-major), a_prev]``. Constraints ``g``, in order:
  1. z_0 - x0 = 0 (the initial state only by equality: a bound on it stalls IPOPT)
  2. z_{k+1} - F(z_k, w_k) = 0                                     (dynamics, N x 8)
  3. h_lower <= h(z_{k+1}, w_k, p_k) <= h_upper                     (stage constraints, N x 9)
  4. |a_k - a_{k-1}| <= jerk dt, a_{-1} = a_prev                    (acceleration rate, N)
Variable bounds: the input/slack boxes on w_k and |delta_k| <= delta_max for k = 1..N; everything
else is free.

Warm start: the primal guess is the caller's (z_bar, w_bar); the multipliers of the last
successful solve are kept and passed back (``shift_duals`` moves them by one stage, ``reset``
forgets them). Two IPOPT instances share the NLP: a cold one with IPOPT's defaults and a warm one
(``warm_start_init_point``, small bound pushes and a small initial barrier parameter) used
whenever multipliers are available; a warm start needs fewer iterations than a cold one.

The mapped stage functions keep the derivatives structured, so construction is quick.
``expand=True`` (the NLP expanded to SX) solves faster but builds slower; ``jit=True`` compiles
the functions with the system C compiler: slow to build, faster solves.

Changing the vehicle parameters means a new NLP: ``solve(..., params=other)`` raises
:class:`ValueError` rather than silently solving the problem of the build-time parameters.
"""

from __future__ import annotations

import math
import shutil
import time

import casadi as ca
import jax
import numpy as np

from festgp.mpc.problem import IA, IDELTA, NH, NP, NW, NZ, OCP
from festgp.mpc.rti import RTIResult
from festgp.physics.ops import casadi_ops

SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
WARM_OPTIONS = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-6,
}
"""IPOPT options of the warm-started instance (a start close to the solution keeps its active
set: bounds are not pushed away and the barrier starts small)."""


def _float_params(params):
    return jax.tree_util.tree_map(float, params)


def _leaves(params) -> tuple[list[float], object]:
    leaves, treedef = jax.tree_util.tree_flatten(params)
    return [float(v) for v in leaves], treedef


class IpoptSolver:
    """CasADi + IPOPT solver of the MPC problem (see the module docstring).

    ``max_iter``, ``tol`` and ``print_level`` are IPOPT's options. ``jit=True`` compiles the NLP's
    functions with the system C compiler (slow to build, faster to evaluate); a
    :class:`RuntimeError` says so when no compiler is found. ``expand=True`` expands the NLP to
    CasADi SX before the solver is built.
    """

    def __init__(
        self,
        ocp: OCP,
        params,
        *,
        max_iter: int = 300,
        tol: float = 1e-8,
        print_level: int = 0,
        jit: bool = False,
        expand: bool = False,
    ):
        compiler = None
        if jit:
            compiler = shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
            if compiler is None:
                raise RuntimeError(
                    "IpoptSolver(jit=True) needs a C compiler (gcc, cc or clang) on PATH; "
                    "none was found: install one or use jit=False"
                )
        self.ocp = ocp
        self.n = n = ocp.n
        self._param_leaves = _leaves(params)
        self._params_checked = params
        pf = _float_params(params)
        ops = casadi_ops()

        # ---- stage functions (SX), mapped over the horizon
        z, z1 = ca.SX.sym("z", NZ), ca.SX.sym("z1", NZ)
        w, p = ca.SX.sym("w", NW), ca.SX.sym("p", NP)
        defect = ca.Function("defect", [z, w, z1], [z1 - ocp.dynamics(z, w, pf, ops)])
        stage = ca.Function(
            "stage",
            [z1, w, p],
            [ocp.stage_cost(z1, w, p, pf, ops), ocp.constraints(z1, w, p, pf, ops)],
        )

        # ---- decision variables and NLP parameters
        self.nzv = nzv = (n + 1) * NZ
        self.n_var = n_var = nzv + n * NW
        x = ca.MX.sym("x", n_var)
        zs = ca.reshape(x[:nzv], NZ, n + 1)  # column k = z_k
        ws = ca.reshape(x[nzv:], NW, n)  # column k = w_k
        par = ca.MX.sym("par", NZ + n * NP + 1)
        x0 = par[:NZ]
        ps = ca.reshape(par[NZ : NZ + n * NP], NP, n)  # column k = p_k (row k of P)
        a_prev = par[NZ + n * NP]

        dyn = defect.map(n)(zs[:, :-1], ws, zs[:, 1:])  # (8, n)
        cost, h = stage.map(n)(zs[:, 1:], ws, ps)  # (1, n), (9, n)
        a = ws[IA, :]
        da = a - ca.horzcat(a_prev, a[:, :-1])
        g = ca.vertcat(zs[:, 0] - x0, ca.vec(dyn), ca.vec(h), ca.vec(da))
        self._nlp = {"x": x, "p": par, "f": ca.sum2(cost), "g": g}

        # ---- bounds
        jerk = ocp.jerk_step_mps2
        self.rows = {
            "x0": (0, NZ),
            "dynamics": (NZ, NZ + n * NZ),
            "stage": (NZ + n * NZ, NZ + n * (NZ + NH)),
            "jerk": (NZ + n * (NZ + NH), NZ + n * (NZ + NH + 1)),
        }
        self.n_con = self.rows["jerk"][1]
        self.lbg = np.concatenate(
            [np.zeros(NZ + n * NZ), np.tile(ocp.h_lower, n), np.full(n, -jerk)]
        )
        self.ubg = np.concatenate(
            [np.zeros(NZ + n * NZ), np.tile(ocp.h_upper, n), np.full(n, jerk)]
        )
        lbz, ubz = np.full((n + 1, NZ), -np.inf), np.full((n + 1, NZ), np.inf)
        lbz[1:, IDELTA], ubz[1:, IDELTA] = -ocp.steer_max_rad, ocp.steer_max_rad
        self.lbx = np.concatenate([lbz.ravel(), np.tile(ocp.w_lower, n)])
        self.ubx = np.concatenate([ubz.ravel(), np.tile(ocp.w_upper, n)])

        # ---- solver options
        self._options = {
            "expand": expand,
            "print_time": False,
            "ipopt": {
                "print_level": int(print_level),
                "sb": "yes",
                "max_iter": int(max_iter),
                "tol": float(tol),
                # the returned point lies within the original bounds (IPOPT relaxes them by
                # ~1e-8 internally): slacks are never negative
                "honor_original_bounds": "yes",
            },
        }
        if compiler is not None:
            self._options.update(
                jit=True,
                compiler="shell",
                jit_options={"compiler": compiler, "flags": ["-O1"], "verbose": False},
            )
        self._cold = ca.nlpsol("festgp_mpc", "ipopt", self._nlp, self._options)
        warm_opts = {**self._options, "ipopt": {**self._options["ipopt"], **WARM_OPTIONS}}
        self._warm = ca.nlpsol("festgp_mpc_warm", "ipopt", self._nlp, warm_opts)
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None

    # ------------------------------------------------------------------ warm start
    @property
    def has_duals(self) -> bool:
        """True when the next solve is warm-started with stored multipliers."""
        return self._lam_g is not None

    def reset(self) -> None:
        """Forget the multipliers (a new run or a plan that was thrown away)."""
        self._lam_g = self._lam_x = None

    def shift_duals(self) -> None:
        """Shift the stage blocks of the stored multipliers by one stage (as
        :meth:`festgp.mpc.rti.RTISolver.shift_duals`); the last stage keeps its own."""
        if self._lam_g is None:
            return
        n = self.n
        lam_g = self._lam_g.copy()
        for name, (a, b) in self.rows.items():
            if name != "x0":
                lam_g[a:b] = _shift(lam_g[a:b].reshape(n, -1)).ravel()
        lam_x = self._lam_x.copy()
        lam_x[NZ : self.nzv] = _shift(lam_x[NZ : self.nzv].reshape(n, NZ)).ravel()
        lam_x[self.nzv :] = _shift(lam_x[self.nzv :].reshape(n, NW)).ravel()
        self._lam_g, self._lam_x = lam_g, lam_x

    # ------------------------------------------------------------------ solve
    def _check_params(self, params) -> None:
        """Raise ValueError for vehicle parameters other than the build-time ones."""
        if params is None or params is self._params_checked:
            return
        leaves, treedef = _leaves(params)
        ref_leaves, ref_def = self._param_leaves
        if treedef != ref_def or not np.array_equal(leaves, ref_leaves):
            raise ValueError(
                "IpoptSolver was built for other vehicle parameters (its NLP is fixed at "
                "construction): build a new IpoptSolver for these parameters"
            )
        self._params_checked = params

    def parameter_vector(self, pstage, x0, a_prev: float) -> np.ndarray:
        """The NLP parameter vector [x0, P (row-major), a_prev]."""
        pstage = np.asarray(pstage, dtype=float)
        if pstage.shape != (self.n, NP):
            raise ValueError(f"stage parameters must have shape {(self.n, NP)}, got {pstage.shape}")
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (NZ,):
            raise ValueError(f"x0 must have {NZ} entries, got {x0.shape}")
        return np.concatenate([x0, pstage.ravel(), [float(a_prev)]])

    def solve(self, zbar, wbar, pstage, x0, a_prev: float, params=None) -> RTIResult:
        """Solve the NLP from the primal guess (z_bar, w_bar), warm-started with the stored
        multipliers when there are any. Non-finite inputs give ``ok=False`` without calling
        IPOPT; a failed solve forgets the multipliers."""
        t0 = time.perf_counter()
        self._check_params(params)
        zbar = np.asarray(zbar, dtype=float)
        wbar = np.asarray(wbar, dtype=float)
        if zbar.shape != (self.n + 1, NZ) or wbar.shape != (self.n, NW):
            raise ValueError(
                f"guess must have shapes {(self.n + 1, NZ)} and {(self.n, NW)}, "
                f"got {zbar.shape} and {wbar.shape}"
            )
        par = self.parameter_vector(pstage, x0, a_prev)
        guess = np.concatenate([zbar.ravel(), wbar.ravel()])
        if not (np.all(np.isfinite(par)) and np.all(np.isfinite(guess))):
            self.reset()
            return self._result(False, zbar, wbar, "non-finite input", 0, math.nan, math.nan, t0)
        # A guess outside the boxes is moved inside (IPOPT would do so itself, less gently).
        guess = np.clip(guess, self.lbx, self.ubx)
        args = {"x0": guess, "p": par, "lbx": self.lbx, "ubx": self.ubx}
        args.update(lbg=self.lbg, ubg=self.ubg)
        if self._lam_g is not None:
            solver = self._warm
            args.update(lam_g0=self._lam_g, lam_x0=self._lam_x)
        else:
            solver = self._cold
        sol = solver(**args)
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        xs = np.asarray(sol["x"]).ravel()
        gs = np.asarray(sol["g"]).ravel()
        cost = float(sol["f"])
        z = xs[: self.nzv].reshape(self.n + 1, NZ)
        w = xs[self.nzv :].reshape(self.n, NW)
        finite = bool(np.all(np.isfinite(xs)) and np.all(np.isfinite(gs)) and math.isfinite(cost))
        ok = status in SUCCESS and finite
        prim = self.violation(xs, gs) if finite else math.nan
        if ok:
            self._lam_g = np.asarray(sol["lam_g"]).ravel().copy()
            self._lam_x = np.asarray(sol["lam_x"]).ravel().copy()
        else:
            self.reset()
        info = {
            "return_status": status,
            "iter_count": iters,
            "warm_start": solver is self._warm,
            "t_wall_ipopt_s": stats.get("t_wall_total", math.nan),
        }
        return self._result(ok, z, w, status, iters, prim, cost, t0, info)

    def violation(self, x: np.ndarray, g: np.ndarray) -> float:
        """Largest violation of the constraints and variable bounds (inf-norm)."""
        vg = np.maximum(self.lbg - g, g - self.ubg)
        vx = np.maximum(self.lbx - x, x - self.ubx)
        return float(max(np.max(vg, initial=0.0), np.max(vx, initial=0.0), 0.0))

    def _result(self, ok, z, w, status, iters, prim, cost, t0, stats=None) -> RTIResult:
        return RTIResult(
            ok=bool(ok),
            z=np.array(z),
            w=np.array(w),
            status=status,
            qp_iterations=iters,
            sqp_iterations=iters,
            prim_res=prim,
            step_norm=math.nan,
            cost=cost,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            stats=dict(stats or {}),
        )


def _shift(block: np.ndarray) -> np.ndarray:
    out = block.copy()
    out[:-1] = block[1:]
    return out
