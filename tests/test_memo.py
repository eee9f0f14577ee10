"""Compiled problems keyed by parameter values, in a bounded cache (festgp.memo)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from festgp.memo import BoundedCache, value_key
from festgp.physics.params import load_car


def test_value_key_equal_for_equal_values_and_different_otherwise():
    a, b = load_car().params, load_car().params
    assert a is not b
    assert value_key(a) == value_key(b)
    heavier = dataclasses.replace(
        a, chassis=dataclasses.replace(a.chassis, mass_kg=a.chassis.mass_kg + 1.0)
    )
    assert value_key(heavier) != value_key(a)
    # same values, other dtype or shape: other keys
    assert value_key(np.zeros(3)) != value_key(np.zeros(3, np.float32))
    assert value_key(np.zeros(3)) != value_key(np.zeros((3, 1)))


def test_bounded_cache_drops_the_least_recently_used():
    made = []
    cache = BoundedCache(maxsize=2)

    def make(k):
        made.append(k)
        return k * 10

    assert cache.get(1, lambda: make(1)) == 10
    assert cache.get(2, lambda: make(2)) == 20
    assert cache.get(1, lambda: make(1)) == 10  # hit: 1 is now the most recent
    assert cache.get(3, lambda: make(3)) == 30  # evicts 2
    assert len(cache) == 2
    assert cache.get(1, lambda: make(1)) == 10
    assert cache.get(2, lambda: make(2)) == 20  # made again
    assert made == [1, 2, 3, 2]
    with pytest.raises(ValueError, match="maxsize"):
        BoundedCache(0)


def test_controllers_from_equal_vehicle_files_share_the_compiled_problem():
    pytest.importorskip("piqp")
    from festgp.mpc.controller import MPCController

    first = MPCController(load_car().params)
    compiled = first.solver.assemble._cache_size()
    second = MPCController(load_car().params)  # a new object of the same values
    assert second.solver.assemble is first.solver.assemble
    assert second.predictor._run is first.predictor._run
    assert second.solver.assemble._cache_size() == compiled  # nothing traced again
    # the shared assembler takes the second controller's (equal) parameters ...
    z = np.zeros((second.ocp.n + 1, 8))
    z[:, 3] = 5.0
    w = np.zeros((second.ocp.n, 7))
    p = np.zeros((second.ocp.n, 12))
    out = second.solver.assemble(z, w, p, z[0], 0.0, second.params)
    assert np.all(np.isfinite(np.asarray(out[0])))
    # ... and refuses parameters of other values (they are compiled in)
    params = second.params
    other = dataclasses.replace(
        params, chassis=dataclasses.replace(params.chassis, mass_kg=params.chassis.mass_kg + 5)
    )
    with pytest.raises(ValueError, match="other vehicle parameters"):
        second.solver.assemble(z, w, p, z[0], 0.0, other)


def test_with_the_vehicle_an_argument_other_cars_share_the_compiled_problem():
    """solver.vehicle_argument: a heavier car reuses the compiled assembler and delay scans with
    nothing traced again, and gets its own QP (that of an assembler built for it)."""
    pytest.importorskip("piqp")
    from festgp.mpc.controller import MPCController
    from festgp.mpc.qp import make_assembler

    solver = {"vehicle_argument": True}
    params = load_car().params
    first = MPCController(params, solver=solver)
    z = np.zeros((first.ocp.n + 1, 8))
    z[:, 3], z[:, 4] = 5.0, 0.3
    w = np.zeros((first.ocp.n, 7))
    p = np.zeros((first.ocp.n, 12))
    out = first.solver.assemble(z, w, p, z[0], 0.0, params)
    traced = first.solver.assemble._cache_size()
    other = dataclasses.replace(
        params, chassis=dataclasses.replace(params.chassis, mass_kg=params.chassis.mass_kg + 5)
    )
    second = MPCController(other, solver=solver)
    assert second.solver.assemble is first.solver.assemble
    assert second.predictor._run is first.predictor._run
    shared = second.solver.assemble(z, w, p, z[0], 0.0, other)
    assert first.solver.assemble._cache_size() == traced == 1
    own = make_assembler(second.ocp, second.solver.structure, other)(z, w, p, z[0], 0.0, other)
    for a, b in zip(shared[:5], own[:5], strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    # the heavier car's dynamics Jacobians (A), not the first car's
    assert not np.allclose(np.asarray(shared[2]), np.asarray(out[2]))
    # the default compiles the vehicle in: another car is another compiled problem
    assert MPCController(other).solver.assemble is not first.solver.assemble


def test_a_second_race_with_a_newly_loaded_car_traces_nothing():
    """A sweep worker runs race after race, each loading its car and plant anew: after the
    first, nothing is traced (or compiled) again."""
    pytest.importorskip("piqp")
    import jax.monitoring

    from festgp.factory import make_controller, make_plant
    from festgp.sim.runner import run_closed_loop
    from festgp.track import load_track

    def race():
        track = load_track("festgp-trackdrive")
        plant = make_plant(track=track)
        controller = make_controller("mpc", load_car().params)
        return run_closed_loop(track, controller, plant, laps=1, max_time_s=1.5)

    race()
    traced = []

    def listener(event, duration_s, **kwargs):
        if event == "/jax/core/compile/jaxpr_trace_duration":
            traced.append(kwargs.get("fun_name", "?"))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        res = race()
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert res.summary["sim_time_s"] >= 1.5
    assert traced == [], f"traced again in the second race: {traced}"
