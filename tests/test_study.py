"""The RTI solver's observers and the study recorders built on them (festgp.study); the
controller and QP-solver protocols the factory's products satisfy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from festgp.control.base import Controller, StateEstimate
from festgp.factory import BASELINES, CONTROLLERS, MPC_CONTROLLERS, make_controller
from festgp.mpc.adapt import OnlineAdapter
from festgp.mpc.controller import MPCController
from festgp.mpc.problem import OCP
from festgp.mpc.qp_backends import OSQPBackend, QPOutcome, QPSolver, SensitivityQPSolver
from festgp.mpc.rti import PreparedQP, RTIResult, RTISolver
from festgp.study import record_qps, record_solver_calls, replay_qps


def _estimate(track, t=1.0, v=6.0):
    x, y, yaw = track.start_pose
    return StateEstimate(t, t - 0.1, x, y, yaw, v, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def mpc(params, track):
    # no wall-clock budget: on a loaded machine a step cut short decides differently
    c = make_controller("mpc", params, solver={"time_budget_ms": 1e5})
    c.reset(track)
    return c


def _split(events):
    """The events grouped per solve: [(qp events before it, the solve event)]."""
    out, pending = [], []
    for e in events:
        if e.kind == "solve":
            out.append((pending, e))
            pending = []
        elif e.kind == "qp":
            pending.append(e)
    return out


def test_observers_see_every_preparation_solve_and_qp(mpc, track):
    events = []
    remove = mpc.solver.add_observer(events.append)
    try:
        mpc.reset(track)
        x0_est = _estimate(track, 1.0)
        mpc.step(x0_est)
        first = list(events)
        events.clear()
        mpc.prepare()
        prepared = list(events)
        events.clear()
        mpc.step(_estimate(track, 1.05, v=6.2))
        second = list(events)
    finally:
        remove()
    # the first step: its QPs, then its solve, whose iterations they add up to
    (qps, solve), *rest = _split(first)
    assert not rest and qps
    assert isinstance(solve.result, RTIResult) and solve.result.ok
    assert solve.ms == solve.result.solve_ms
    assert all(isinstance(e.result, QPOutcome) and e.ms >= 0.0 for e in qps)
    assert sum(e.result.iterations for e in qps) == solve.result.qp_iterations
    assert solve.inputs["prepared"] is None and solve.inputs["x0"].shape == (8,)
    # the preparation: reported once, with the PreparedQP the next solve is given
    prep = [e for e in prepared if e.kind == "prepare"]
    assert len(prep) == 1 and isinstance(prep[0].result, PreparedQP) and prep[0].ms > 0.0
    assert all(e.kind in ("prepare", "qp") for e in prepared)
    ((_, solve2),) = _split(second)
    assert solve2.inputs["prepared"] is prep[0].result
    # removed: nothing more is seen
    n = len(events)
    mpc.step(_estimate(track, 1.1, v=6.4))
    assert len(events) == n


def test_recorders_keep_calls_and_qps_without_replacing_methods(mpc, track):
    calls = record_solver_calls(mpc)
    qps = record_qps(mpc)
    mpc.reset(track)
    steps = 5
    for i in range(steps):
        mpc.step(_estimate(track, 1.0 + 0.05 * i, v=6.0 + 0.2 * i))
        mpc.prepare()
    assert "solve" not in vars(mpc.solver) and "solve" not in vars(mpc.solver.qp)
    assert len(calls) == steps
    assert all(c["ok"] and c["total_ms"] >= c["ms"] > 0.0 for c in calls)
    assert calls[0]["total_ms"] == calls[0]["ms"]  # nothing prepared before the first step
    assert all(c["total_ms"] > c["ms"] for c in calls[1:])  # the preparation it used
    zbar, wbar, pstage, x0, a_prev = calls[1]["args"]
    n = mpc.ocp.n
    assert zbar.shape[0] == n + 1 and wbar.shape[0] == n and pstage.shape[0] == n
    assert x0.shape == (zbar.shape[1],) and np.isfinite(a_prev)
    assert len(qps) >= steps and all(len(q["qp"]) == 5 and q["iterations"] > 0 for q in qps)
    replay = replay_qps(mpc, qps, "piqp")
    assert sum(replay["status"].values()) == len(qps)
    assert replay["status"].get("solved", 0) == len(qps)


def test_recording_needs_the_rti_solver(params):
    class NotRTI:
        solver = object()

    with pytest.raises(TypeError, match="RTI solver"):
        record_solver_calls(NotRTI())


def test_advanced_step_needs_a_sensitivity_qp_solver(mpc, params):
    assert isinstance(mpc.solver.qp, SensitivityQPSolver)
    cfg = mpc.config  # the config loader refuses this pair; the solver checks it again
    osqp = dataclasses.replace(cfg.solver, qp_solver="osqp", feedback="advanced-step")
    with pytest.raises(ValueError, match="advanced-step"):
        RTISolver(OCP.build(dataclasses.replace(cfg, solver=osqp), params), params)
    plain = dataclasses.replace(osqp, feedback="qp")
    solver = RTISolver(OCP.build(dataclasses.replace(cfg, solver=plain), params), params)
    assert isinstance(solver.qp, OSQPBackend) and isinstance(solver.qp, QPSolver)
    assert not isinstance(solver.qp, SensitivityQPSolver)


def test_every_controller_kind_is_a_controller(mpc, params):
    assert MPC_CONTROLLERS == set(CONTROLLERS) - set(BASELINES)
    for name in BASELINES:
        ctrl = make_controller(name, params)
        assert isinstance(ctrl, Controller)
        assert ctrl.prepare() is None and ctrl.statistics() == {}
    assert isinstance(mpc, Controller)
    for cls in (MPCController, OnlineAdapter):
        assert all(callable(getattr(cls, m)) for m in ("reset", "step", "prepare", "statistics"))


def test_the_node_builds_its_controller_through_the_factory(params):
    node_mod = pytest.importorskip("festgp.ros.controller_node")
    car = type("Car", (), {"params": params})()

    class Node:
        def __init__(self, **values):
            self.values = {**node_mod.PARAMETERS, **values}

        def p(self, name):
            return self.values[name]

    build = node_mod.ControllerNode._controller
    pp = build(Node(controller="pure-pursuit"), car, 20.0)
    assert isinstance(pp, Controller) and pp.name == "pure-pursuit"
    for kind in ("gp-mpc", "gp-mean-mpc", "gp-mpc-online"):
        with pytest.raises(ValueError, match="gp_file"):
            build(Node(controller=kind, gp_file=""), car, 20.0)
    with pytest.raises(ValueError, match="unknown controller"):
        build(Node(controller="bang-bang"), car, 20.0)
