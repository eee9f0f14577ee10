"""Sequential quadratic programming with real-time iterations (Diehl, Bock and Schloeder, "A
real-time iteration scheme for nonlinear optimization in optimal feedback control", SICON 2005).

Each control step linearises the problem of :mod:`festgp.mpc.problem` along the shifted previous
solution (one jitted, stage-vmapped call: :mod:`festgp.mpc.qp`), gives the QP solver
(:mod:`festgp.mpc.qp_backends`: PIQP by default, or OSQP warm-started with the previous duals)
the new numbers of a QP whose sparsity never changes, and takes the full step. ``iterations > 1``
repeats this (SQP), which converges to the NLP's solution (tested against IPOPT). A QP stopped by
the iteration cap is still used when its primal residual is small (the iterate is feasible to
that tolerance); a QP that ends after the time budget, and anything else, is reported as a
failure and left to the controller's fallbacks.

Observers (:meth:`RTISolver.add_observer`) see every preparation, solve and QP with its inputs,
result and wall time, for studies that record what the loop solved.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import jax
import numpy as np

from festgp.memo import BoundedCache, structure_key, value_key
from festgp.mpc.config import Calibration, Delay, Mapping, Reference, Solver, Uncertainty
from festgp.mpc.learned import LearnedParams, vehicle_of
from festgp.mpc.problem import OCP
from festgp.mpc.qp import QPStructure, StagePatterns, make_assembler
from festgp.mpc.qp_backends import QPOutcome, SensitivityQPSolver, make_backend

_CACHE = BoundedCache(maxsize=8)


def _params_key(params, vehicle_argument: bool):
    """Cache key of the parameters: the vehicle's values (:func:`festgp.memo.value_key`; with
    ``vehicle_argument`` its structure, :func:`festgp.memo.structure_key`, its static limits and
    settings, which set the OCP's bounds, included), and for a GP its array shapes: a new GP of
    the same size, e.g. after online adaptation, reuses the compiled problem (an argument of the
    assembler), as other vehicle values do with ``vehicle_argument``."""
    vehicle = vehicle_of(params)
    key = structure_key(vehicle) if vehicle_argument else value_key(vehicle)
    if isinstance(params, LearnedParams):
        leaves, treedef = jax.tree_util.tree_flatten(params.gp)
        shapes = tuple(np.shape(v) for v in leaves)
        return ("gp", key, str(treedef), shapes)
    return key


def _compiled(ocp: OCP, params, sparse: bool):
    """QP structure and jitted assembler, shared by every solver of the same problem (the
    compilation takes seconds; delay, mapping, reference and QP settings do not change it), for
    the most recently used problems (:class:`festgp.memo.BoundedCache`)."""
    cfg = ocp.config
    key_cfg = dataclasses.replace(
        cfg,
        reference=Reference(),
        delay=Delay(),
        mapping=Mapping(),
        uncertainty=Uncertainty(),
        calibration=Calibration(),
        solver=Solver(
            step_regularization=cfg.solver.step_regularization,
            vehicle_argument=cfg.solver.vehicle_argument,
        ),
        source="",
    )
    key = (key_cfg, _params_key(params, cfg.solver.vehicle_argument), sparse)

    def build():
        stage = StagePatterns.detect(ocp, params) if sparse else StagePatterns.dense()
        structure = QPStructure.build(ocp.n, stage)
        return structure, make_assembler(ocp, structure, params)

    return _CACHE.get(key, build)


@dataclass(frozen=True)
class AdvancedStep:
    """The prepared QP solved for x0 = z_bar_0, ready to be carried to the new x0."""

    x: np.ndarray  # the QP's solution
    sensitivity: object  # festgp.mpc.sensitivity.KKTSensitivity, factorised for this QP
    generation: int  # the solver's preparation count when it was factorised
    qp_iterations: int


@dataclass(frozen=True)
class PreparedQP:
    """A QP assembled ahead of its initial state (:meth:`RTISolver.prepare`)."""

    arrays: tuple  # (Px, q, Ax, l, u) with the x0 rows of l, u for x0 = z_bar_0
    cost: float
    advanced: AdvancedStep | None = None


@dataclass
class RTIResult:
    """Outcome of one control step's solve (z, w are the new linearisation point)."""

    ok: bool
    z: np.ndarray
    w: np.ndarray
    status: str
    qp_iterations: int
    sqp_iterations: int
    prim_res: float
    step_norm: float
    cost: float
    solve_ms: float
    stats: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SolverEvent:
    """One call of :class:`RTISolver`, as its observers see it.

    ``kind``: ``prepare`` (:meth:`RTISolver.prepare`; ``result`` the :class:`PreparedQP`),
    ``solve`` (:meth:`RTISolver.solve`; ``result`` the :class:`RTIResult`) or ``qp`` (one QP
    handed to the QP solver, in a preparation or a solve; ``inputs`` ``px, q, ax, lo, hi,
    time_left_s, y_warm``, ``result`` the :class:`~festgp.mpc.qp_backends.QPOutcome`).
    ``inputs``: the call's arguments by name (the caller's arrays, not copies); ``ms``: its wall
    time."""

    kind: Literal["prepare", "solve", "qp"]
    inputs: dict
    result: object
    ms: float


Observer = Callable[[SolverEvent], None]


class RTISolver:
    """SQP-RTI with a QP solver object set up once (see the module docstring)."""

    def __init__(self, ocp: OCP, params, *, sparse: bool = True):
        self.ocp = ocp
        self.structure, self.assemble = _compiled(ocp, params, sparse)
        self._budget_s = ocp.config.solver.time_budget_ms * 1e-3
        self.qp = make_backend(self.structure, ocp.config.solver, self._budget_s)
        self._y: np.ndarray | None = None
        self._generation = 0
        self._observers: list[Observer] = []
        self.advanced_step = ocp.config.solver.feedback == "advanced-step"
        if self.advanced_step and not isinstance(self.qp, SensitivityQPSolver):
            raise ValueError("solver.feedback 'advanced-step' needs qp_solver 'piqp'")
        if self.advanced_step:
            from festgp.mpc.sensitivity import warm_up  # lazy: numba (extra "mpc")

            warm_up()  # the compiled homotopy, before the first step needs it

    # ------------------------------------------------------------------ observers
    def add_observer(self, fn: Observer) -> Callable[[], None]:
        """Call ``fn(event)`` after every preparation, solve and QP (:class:`SolverEvent`), in
        the order added; returns a function that removes it again."""
        self._observers.append(fn)
        return lambda: self._observers.remove(fn)

    def _notify(self, kind: str, inputs: dict, result, ms: float) -> None:
        event = SolverEvent(kind, inputs, result, ms)
        for fn in tuple(self._observers):
            fn(event)

    def _solve_qp(self, px, q, ax, lo, hi, time_left_s: float, y_warm) -> QPOutcome:
        """The QP solver's ``solve``, timed and shown to the observers when there are any."""
        if not self._observers:
            return self.qp.solve(px, q, ax, lo, hi, time_left_s, y_warm)
        t0 = time.perf_counter()
        res = self.qp.solve(px, q, ax, lo, hi, time_left_s, y_warm)
        ms = (time.perf_counter() - t0) * 1e3
        inputs = {"px": px, "q": q, "ax": ax, "lo": lo, "hi": hi}
        self._notify("qp", {**inputs, "time_left_s": time_left_s, "y_warm": y_warm}, res, ms)
        return res

    def reset(self) -> None:
        """Forget the duals (a new run or a plan that was thrown away)."""
        self._y = None

    def shift_duals(self) -> None:
        """Shift the stage blocks of the dual vector by one stage (warm start of the next step)."""
        if self._y is None:
            return
        y = self._y.copy()
        for name, (a, b) in self.structure.rows.items():
            if name == "x0":
                continue
            block = y[a:b].reshape(self.ocp.n, -1)
            block[:-1] = block[1:].copy()
            y[a:b] = block.ravel()
        self._y = y

    def prepare(self, zbar, wbar, pstage, a_prev: float, params) -> PreparedQP:
        """The QP of the first SQP iteration about (z_bar, w_bar), before the initial state is
        known (the RTI preparation phase): :meth:`solve` with ``prepared=`` then only sets the
        x0 rows. The initial-state rows are the only ones that depend on x0 (:mod:`.qp`).

        With ``solver.feedback: advanced-step`` the QP is also solved here, for x0 = z_bar_0
        (the plan's prediction), and its KKT matrix factorised (:mod:`.sensitivity`), so that
        :meth:`solve` only carries that solution to the new x0."""
        t0 = time.perf_counter()
        inputs = {"zbar": zbar, "wbar": wbar, "pstage": pstage, "a_prev": a_prev, "params": params}
        self._generation += 1
        zbar, wbar = np.array(zbar, dtype=float), np.array(wbar, dtype=float)
        pstage = np.asarray(pstage, dtype=float)
        *arrays, info = self.assemble(zbar, wbar, pstage, zbar[0], a_prev, params)
        arrays = tuple(np.array(v) for v in arrays)
        advanced = None
        if self.advanced_step and all(np.all(np.isfinite(v)) for v in arrays[:3]):
            remaining = self._budget_s - (time.perf_counter() - t0)
            res = self._solve_qp(*arrays, remaining, None)
            within = time.perf_counter() - t0 <= self._budget_s
            if res.status == "solved" and within and np.all(np.isfinite(res.x)):
                sens = self.qp.sensitivity()
                if sens is not None:
                    advanced = AdvancedStep(np.array(res.x), sens, self._generation, res.iterations)
        prepared = PreparedQP(arrays, float(info["cost"]), advanced)
        if self._observers:
            self._notify("prepare", inputs, prepared, (time.perf_counter() - t0) * 1e3)
        return prepared

    def _advanced_step(self, prepared: PreparedQP, d_x0: np.ndarray):
        """The prepared solution carried to the x0 change ``d_x0``
        (:meth:`KKTSensitivity.corrected`): (x or None, the worst violation of the QP's rows
        and bounds, active-set changes, whether x is the QP's solution). A preparation that a
        later one replaced has lost its factorisation (None)."""
        adv = prepared.advanced
        if adv.generation != self._generation:
            return None, math.inf, 0, False
        c = self.ocp.config.solver
        return adv.sensitivity.corrected(  # exact only with a finite solution
            d_x0,
            c.advanced_step_tolerance,
            c.advanced_step_release_tolerance,
            c.advanced_step_max_changes,
        )

    def _apply(self, z, w, x):
        """The QP step ``x`` added to (z, w), the inputs clipped to their boxes, and the step's
        largest input change."""
        dz, dw = self.structure.split(x)
        w = np.clip(w + dw, self.ocp.w_lower, self.ocp.w_upper)
        return z + dz, w, float(np.max(np.abs(dw)))

    def solve(
        self,
        zbar,
        wbar,
        pstage,
        x0,
        a_prev: float,
        params,
        iterations: int = 1,
        tol: float = 0.0,
        budget_ms: float | None = None,
        prepared: PreparedQP | None = None,
    ) -> RTIResult:
        """``iterations`` SQP iterations from (z_bar, w_bar); stops early when the step in w is
        below ``tol`` (inf-norm). ``budget_ms`` overrides the configured time budget.
        ``prepared`` (from :meth:`prepare` with the same z_bar, w_bar, stage parameters and
        a_prev) replaces the first assembly."""
        t0 = time.perf_counter()
        budget_s = self._budget_s if budget_ms is None else budget_ms * 1e-3
        z, w = np.array(zbar, dtype=float), np.array(wbar, dtype=float)
        x0 = np.asarray(x0, dtype=float)
        pstage = np.asarray(pstage, dtype=float)
        qp_iters, it, status, prim, step, cost = 0, 0, "not run", math.nan, math.nan, math.nan
        ok = False
        scfg = self.ocp.config.solver
        max_res = scfg.max_residual
        stats = {}
        for it in range(1, iterations + 1):
            if it == 1 and prepared is not None and prepared.advanced is not None:
                x_adv, viol, changes, exact = self._advanced_step(prepared, x0 - z[0])
                stats["advanced_step_violation"] = viol
                stats["advanced_step_changes"] = changes
                if exact:
                    if time.perf_counter() - t0 > budget_s:
                        status, ok = "time budget exceeded", False
                        break
                    status, ok, prim, cost = "advanced step", True, 0.0, prepared.cost
                    qp_iters += prepared.advanced.qp_iterations
                    z, w, step = self._apply(z, w, x_adv)
                    if step <= tol:
                        break
                    continue
                stats["advanced_step_rejected"] = True
            if it == 1 and prepared is not None:
                px, q, ax, lo, hi = prepared.arrays
                lo, hi = lo.copy(), hi.copy()
                a, b = self.structure.rows["x0"]
                lo[a:b] = hi[a:b] = x0 - z[0]
                cost = prepared.cost
            else:
                *arrays, info = self.assemble(z, w, pstage, x0, a_prev, params)
                px, q, ax, lo, hi = (np.asarray(v) for v in arrays)
                cost = float(info["cost"])
            if not (np.all(np.isfinite(px)) and np.all(np.isfinite(ax)) and np.isfinite(q).all()):
                status, ok = "non-finite linearisation", False
                break
            remaining = budget_s - (time.perf_counter() - t0)
            if remaining <= 0.0:
                status, ok = "time budget exceeded", False
                break
            res = self._solve_qp(px, q, ax, lo, hi, remaining, self._y)
            qp_iters += res.iterations
            prim = res.prim_res
            if res.status in ("solved", "solved inaccurate"):
                status, ok = res.status, True
            elif res.status == "capped" and math.isfinite(prim) and prim <= max_res:
                status, ok = "iteration cap (iterate used)", True
            elif res.status == "time limit":
                status, ok = "time budget exceeded", False
            else:
                status, ok = res.status, False
            if ok and time.perf_counter() - t0 > budget_s:
                status, ok = "time budget exceeded", False
            if ok and not np.all(np.isfinite(res.x)):
                status, ok = "non-finite QP", False
            if not ok:
                break
            self._y = None if res.y is None else np.array(res.y)
            z, w, step = self._apply(z, w, res.x)
            if step <= tol:
                break
        if not ok:
            self._y = None
        result = RTIResult(
            ok=bool(ok),
            z=z,
            w=w,
            status=status,
            qp_iterations=qp_iters,
            sqp_iterations=it,
            prim_res=prim,
            step_norm=step,
            cost=cost,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            stats=stats,
        )
        if self._observers:
            inputs = {"zbar": zbar, "wbar": wbar, "pstage": pstage, "x0": x0, "a_prev": a_prev}
            inputs |= {"params": params, "iterations": iterations, "tol": tol}
            self._notify(
                "solve",
                {**inputs, "budget_ms": budget_ms, "prepared": prepared},
                result,
                result.solve_ms,
            )
        return result
