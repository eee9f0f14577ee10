"""QP solvers behind the SQP-RTI step, on the fixed-sparsity QP of :mod:`festgp.mpc.qp`.

Both are set up once and then only given new numbers (same sparsity every step):

* :class:`PIQPBackend`: PIQP, a proximal interior-point method (Schwan, Jiang, Kuhn and Jones,
  "PIQP: A Proximal Interior-Point Quadratic Programming Solver", IEEE CDC 2023). The x0 and
  dynamics rows go in as equalities, the stage and jerk rows as two-sided inequalities, and the
  input/slack boxes and the steering range as variable bounds. An interior-point method needs
  about the same number of iterations whatever the active set, which bounds the tail; it cannot
  be warm-started, and does not need to be.
* :class:`OSQPBackend`: OSQP (ADMM), warm-started with the previous duals; cheap while few bounds
  are active, up to its iteration cap once the slack and |v_y| rows are.

``solve`` returns a :class:`QPOutcome`; its ``status`` is one of ``solved``, ``solved
inaccurate``, ``capped`` (iteration limit: the iterate and its primal residual are returned),
``time limit`` or the solver's own failure text.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from festgp.mpc.problem import IDELTA, NW, NZ


@dataclass
class QPOutcome:
    x: np.ndarray
    y: np.ndarray | None
    status: str
    iterations: int
    prim_res: float


@runtime_checkable
class QPSolver(Protocol):
    """A QP solver of the RTI step, set up once for a :class:`festgp.mpc.qp.QPStructure` (built
    as ``Backend(structure, solver_cfg, budget_s)``) and then given the numbers of each QP
    ``min 1/2 x'Px + q'x s.t. l <= A x <= u`` (``px``, ``ax``: the data of the structure's
    fixed patterns) with the time left and the previous duals (None: no warm start)."""

    name: str

    def solve(self, px, q, ax, lo, hi, time_left_s: float, y_warm) -> QPOutcome:
        """Solve one QP (statuses as in the module docstring)."""
        ...


@runtime_checkable
class SensitivityQPSolver(QPSolver, Protocol):
    """A QP solver whose last solution can be carried to a new x0 (the advanced-step feedback,
    :mod:`festgp.mpc.sensitivity`)."""

    def sensitivity(self):
        """The last QP's :class:`festgp.mpc.sensitivity.KKTSensitivity`, factorised; None when
        there is no solved QP or it cannot be factorised."""
        ...


class OSQPBackend:
    """OSQP on the whole constraint matrix ``l <= A x <= u``, warm-started (module docstring)."""

    name = "osqp"

    def __init__(self, structure, solver_cfg, budget_s: float):
        import osqp  # lazy: optional dependency (extra "mpc")

        self.st, self.cfg = structure, solver_cfg
        self._S = osqp.SolverStatus
        self._osqp = osqp
        self._qp = None
        self._settings = {
            "verbose": False,
            "eps_abs": solver_cfg.osqp_eps_abs,
            "eps_rel": solver_cfg.osqp_eps_rel,
            "max_iter": solver_cfg.osqp_max_iter,
            "rho": solver_cfg.osqp_rho,
            "adaptive_rho_interval": solver_cfg.osqp_adaptive_rho_interval,
            "polishing": False,
            "warm_starting": True,
            "check_termination": 5,
            "scaled_termination": solver_cfg.osqp_scaled_termination,
            "time_limit": budget_s,
        }

    def solve(self, px, q, ax, lo, hi, time_left_s: float, y_warm) -> QPOutcome:
        st = self.st
        if self._qp is None:
            self._qp = self._osqp.OSQP()
            p_mat, a_mat = st.p_pattern.copy(), st.a_pattern.copy()
            p_mat.data, a_mat.data = px, ax
            self._qp.setup(p_mat, q, a_mat, lo, hi, **self._settings)
        else:
            # Adaptive rho would otherwise carry over between solves and run away, which makes
            # capped iterates look converged: start every QP from the set rho.
            self._qp.update_settings(rho=self.cfg.osqp_rho)
            self._qp.update(q=q, l=lo, u=hi, Px=px, Ax=ax)
        self._qp.update_settings(time_limit=max(time_left_s, 1e-4))
        y0 = np.zeros(st.n_con) if y_warm is None else y_warm
        self._qp.warm_start(x=np.zeros(st.n_var), y=y0)
        res = self._qp.solve(raise_error=False)
        sv, S = self._S(res.info.status_val), self._S
        status = {
            S.OSQP_SOLVED: "solved",
            S.OSQP_SOLVED_INACCURATE: "solved inaccurate",
            S.OSQP_MAX_ITER_REACHED: "capped",
            S.OSQP_TIME_LIMIT_REACHED: "time limit",
        }.get(sv, res.info.status)
        return QPOutcome(res.x, res.y, status, int(res.info.iter), float(res.info.prim_res))


PIQP_PARTS = ("P", "c", "A", "b", "G", "h_l", "h_u", "x_l", "x_u")
"""Names of :meth:`PIQPBackend.problem`'s parts, as ``piqp.SparseSolver.update`` takes them."""


def configure_piqp(settings, solver_cfg) -> None:
    """PIQP settings from the ``solver.piqp_*`` configuration keys."""
    c = solver_cfg
    settings.verbose = False
    settings.eps_abs, settings.eps_rel = c.piqp_eps_abs, c.piqp_eps_rel
    settings.eps_duality_gap_abs = settings.eps_duality_gap_rel = c.piqp_eps_gap
    settings.max_iter = c.piqp_max_iter
    settings.preconditioner_iter = c.piqp_preconditioner_iter


class PIQPBackend:
    """PIQP with equalities, inequalities and variable bounds separated (module docstring)."""

    name = "piqp"

    def __init__(self, structure, solver_cfg, budget_s: float):
        import piqp  # lazy: optional dependency (extra "mpc")

        del budget_s  # PIQP has no time limit; the caller checks the elapsed time
        self._piqp = piqp
        self.cfg = solver_cfg
        st = structure
        self.st = st
        rows = st.rows
        n_eq = rows["dynamics"][1]
        g0, g1 = rows["stage"][0], rows["jerk"][1]
        if rows["x0"][0] != 0 or rows["dynamics"][0] != rows["x0"][1] or g0 != n_eq:
            raise AssertionError("unexpected row layout of the QP")
        # Index of every entry of the A_eq and G patterns in the data of the full A (CSC).
        tagged = st.a_pattern.copy()
        tagged.data = np.arange(tagged.nnz, dtype=float)
        a_eq, g = tagged[:n_eq].tocsc(), tagged[g0:g1].tocsc()
        a_eq.sort_indices()
        g.sort_indices()
        self._a_eq, self._g = a_eq, g
        self._eq_idx, self._g_idx = a_eq.data.astype(np.int64), g.data.astype(np.int64)
        self._p = st.p_pattern.copy()
        self._rows_eq, self._rows_g = slice(0, n_eq), slice(g0, g1)
        # Variable bounds: the w boxes (one row per w entry, in order) and delta_1..delta_N.
        n, nzv = st.n, (st.n + 1) * NZ
        b0, b1 = rows["box"]
        s0, s1 = rows["steer"]
        self._box_rows, self._box_vars = slice(b0, b1), nzv + np.arange(n * NW)
        self._steer_rows = slice(s0, s1)
        self._steer_vars = np.arange(1, n + 1) * NZ + IDELTA
        self._solver = None
        self._last: tuple | None = None  # the last solved QP's parts
        self._sens = None

    def _bounds(self, lo, hi):
        xl = np.full(self.st.n_var, -np.inf)
        xu = np.full(self.st.n_var, np.inf)
        xl[self._box_vars], xu[self._box_vars] = lo[self._box_rows], hi[self._box_rows]
        xl[self._steer_vars] = lo[self._steer_rows]
        xu[self._steer_vars] = hi[self._steer_rows]
        return xl, xu

    def problem(self, px, q, ax, lo, hi) -> tuple:
        """PIQP's ``(P, c, A, b, G, h_l, h_u, x_l, x_u)`` of the QP (``l <= A x <= u`` split as
        in the class docstring). The matrices are this backend's, refilled on every call."""
        p_mat, a_eq, g = self._p, self._a_eq, self._g
        # PIQP takes writeable arrays only (the assembler's come read-only from JAX).
        p_mat.data = np.array(px)
        a_eq.data = ax[self._eq_idx]
        g.data = ax[self._g_idx]
        b = np.array(lo[self._rows_eq])
        hl, hu = np.array(lo[self._rows_g]), np.array(hi[self._rows_g])
        return (p_mat, np.array(q), a_eq, b, g, hl, hu, *self._bounds(lo, hi))

    def solve(self, px, q, ax, lo, hi, time_left_s: float, y_warm) -> QPOutcome:
        del time_left_s, y_warm
        parts = self.problem(px, q, ax, lo, hi)
        if self._solver is None:
            s = self._piqp.SparseSolver()
            configure_piqp(s.settings, self.cfg)
            s.setup(*parts)
            self._solver = s
        else:
            self._solver.update(**dict(zip(PIQP_PARTS, parts, strict=True)))
        self._last = parts
        status = self._solver.solve()
        res = self._solver.result
        st = self._piqp.Status
        text = {st.PIQP_SOLVED: "solved", st.PIQP_MAX_ITER_REACHED: "capped"}.get(status)
        if text is None:
            text = str(status).split(".")[-1].replace("PIQP_", "").replace("_", " ").lower()
        return QPOutcome(
            np.array(res.x), None, text, int(res.info.iter), float(res.info.primal_res)
        )

    def sensitivity(self):
        """The last QP's solution, ready to be carried to a new x0 (:class:`KKTSensitivity`,
        factorised at PIQP's final iterate); None if there is no solved QP or it cannot be
        factorised."""
        from festgp.mpc.sensitivity import KKTSensitivity  # lazy: numba (extra "mpc")

        if self._solver is None or self._last is None:
            return None
        if self._sens is None:
            bounded = np.concatenate([self._box_vars, self._steer_vars])
            self._sens = KKTSensitivity(self._p, self._a_eq, self._g, self.st.rows["x0"], bounded)
        p_mat, _, a_eq, _, g, hl, hu, xl, xu = self._last
        if not self._sens.factor(
            p_mat.data, a_eq.data, g.data, hl, hu, xl, xu, self._solver.result
        ):
            return None
        return self._sens


BACKENDS: dict[str, type[QPSolver]] = {"piqp": PIQPBackend, "osqp": OSQPBackend}


def make_backend(structure, solver_cfg, budget_s: float) -> QPSolver:
    """The QP solver named by ``solver_cfg.qp_solver``."""
    return BACKENDS[solver_cfg.qp_solver](structure, solver_cfg, budget_s)
