"""Closed-loop MPC studies shared by ``make bench`` and ``experiments/``: drive a track with the
RTI controller while recording every solver call, replay the same calls through IPOPT, and
compare against the baselines on the same plant."""

from __future__ import annotations

import dataclasses
import time
from collections import Counter

import numpy as np

from festgp.mpc.controller import MPCController
from festgp.mpc.qp_backends import make_backend
from festgp.mpc.rti import RTISolver, SolverEvent
from festgp.sim.runner import run_closed_loop
from festgp.stats import percentiles


def drive(track, controller, plant, laps: int, qss_lap_time_s: float, **kw) -> dict:
    """run_closed_loop's summary plus the controller's per-step times."""
    res = run_closed_loop(track, controller, plant, laps=laps, qss_lap_time_s=qss_lap_time_s, **kw)
    s = dict(res.summary)
    s["step_ms_all"] = percentiles(res.step_ms[res.step_ms > 0], count=True)
    return s, res


def _rti(controller: MPCController) -> RTISolver:
    if not isinstance(controller.solver, RTISolver):
        raise TypeError(f"recording needs the RTI solver, not {type(controller.solver).__name__}")
    return controller.solver


def record_solver_calls(controller: MPCController) -> list:
    """Keep each of the controller's solver calls (an observer on its RTI solver): the inputs,
    ``ms`` the solve, ``total_ms`` the solve plus the RTI preparation whose QP it used (the whole
    cost of the step's optimisation, for comparisons with IPOPT)."""
    calls = []
    prep_ms = {}

    def observe(event: SolverEvent) -> None:
        if event.kind == "prepare":
            prep_ms[id(event.result)] = event.ms
        elif event.kind == "solve":
            inp, res = event.inputs, event.result
            extra = prep_ms.get(id(inp["prepared"]), 0.0)
            prep_ms.clear()
            args = (inp["zbar"], inp["wbar"], inp["pstage"], inp["x0"])
            calls.append(
                {
                    "args": (*(np.array(v) for v in args), inp["a_prev"]),
                    "ms": res.solve_ms,
                    "total_ms": res.solve_ms + extra,
                    "ok": res.ok,
                    "w": np.array(res.w),
                }
            )

    _rti(controller).add_observer(observe)
    return calls


def record_qps(controller: MPCController) -> list:
    """Keep each QP the controller's RTI solver hands its QP solver: the numbers, time and
    iterations."""
    qps = []

    def observe(event: SolverEvent) -> None:
        if event.kind == "qp":
            arrays = (np.array(event.inputs[k]) for k in ("px", "q", "ax", "lo", "hi"))
            qps.append({"qp": tuple(arrays), "ms": event.ms, "iterations": event.result.iterations})

    _rti(controller).add_observer(observe)
    return qps


def replay_qps(controller: MPCController, qps: list, qp_solver: str) -> dict:
    """The recorded QPs, in order, through another QP backend (OSQP warm-started with the duals
    of the previous QP, as in the loop): time and iteration distributions, status counts."""
    cfg = dataclasses.replace(controller.config.solver, qp_solver=qp_solver)
    budget_s = cfg.time_budget_ms * 1e-3
    backend = make_backend(controller.solver.structure, cfg, budget_s)
    ms, iters, status, y = [], [], Counter(), None
    for rec in qps:
        t0 = time.perf_counter()
        res = backend.solve(*rec["qp"], budget_s, y)
        ms.append((time.perf_counter() - t0) * 1e3)
        iters.append(res.iterations)
        status[res.status] += 1
        y = res.y if res.status in ("solved", "solved inaccurate") else None
    return {
        "solve_ms": percentiles(ms, count=True),
        "iterations": percentiles(iters),
        "status": dict(status),
    }


def replay_with_ipopt(controller: MPCController, calls: list, progress=None) -> dict:
    """Solve the recorded problems to convergence with IPOPT (warm-started primal from the same
    guess, multipliers from its previous solve shifted): time distribution and the difference of
    the first command to the RTI one."""
    from festgp.mpc.ipopt import IpoptSolver  # lazy: CasADi (extra "mpc"), heavy to import

    ip = IpoptSolver(controller.ocp, controller.params)
    ms, ok, da, dd = [], 0, [], []
    for i, c in enumerate(calls):
        z, w, p, x0, a_prev = c["args"]
        t0 = time.perf_counter()
        r = ip.solve(z, w, p, x0, a_prev)
        ms.append((time.perf_counter() - t0) * 1e3)
        if r.ok:
            ok += 1
            if c["ok"]:
                da.append(abs(r.w[0, 0] - c["w"][0, 0]))
                dd.append(abs(r.w[0, 1] - c["w"][0, 1]))
            ip.shift_duals()
        else:
            ip.reset()
        if progress is not None:
            progress(i + 1, len(calls))
    return {
        "solve_ms": percentiles(ms, count=True),
        "solved": ok,
        "calls": len(calls),
        "first_command_difference": {
            "accel_mps2": percentiles(da, count=True),
            "steer_rate_radps": percentiles(dd, count=True),
        },
    }
