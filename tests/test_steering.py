"""Steering geometry: table interpolation, mirror symmetry, cot formula, inverse map."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from festgp.errors import ParameterFileError
from festgp.physics.steering import (
    AckermannTable,
    bicycle_angle,
    bicycle_angle_from_inner,
    bicycle_angle_from_outer,
    load_ackermann_table,
)


@pytest.fixture(scope="module")
def geom(params):
    return params.chassis.track_width_m, params.chassis.wheelbase_m


def test_table_nodes_are_reproduced(car):
    t = car.ackermann
    left, right = t.wheel_angles(jnp.asarray(t.rack_m))
    np.testing.assert_allclose(left, t.inner_rad, atol=1e-12)
    np.testing.assert_allclose(right, t.outer_rad, atol=1e-12)
    # Full travel: inner 36.62 deg, outer 26 deg at 30.3 mm (thesis appendix 2).
    assert np.rad2deg(left[-1]) == pytest.approx(36.62) and t.max_rack_m == pytest.approx(0.0303)


def test_mirror_symmetry(car):
    rack = jnp.linspace(0.0, car.ackermann.max_rack_m, 57)
    l_pos, r_pos = car.ackermann.wheel_angles(rack)
    l_neg, r_neg = car.ackermann.wheel_angles(-rack)
    np.testing.assert_allclose(l_neg, -r_pos, atol=1e-14)
    np.testing.assert_allclose(r_neg, -l_pos, atol=1e-14)


def test_bicycle_angle_lies_between_inner_and_outer(car, geom):
    rack = jnp.linspace(1e-4, car.ackermann.max_rack_m, 40)
    left, right = car.ackermann.wheel_angles(rack)
    delta = car.ackermann.bicycle_angle(rack, *geom)
    assert np.all(delta < left) and np.all(delta > right)
    # The two cot-formula estimates differ by the table's departure from ideal Ackermann at the
    # assumed track width: under 1.5 deg over the whole travel.
    d_in = bicycle_angle_from_inner(left, *geom)
    d_out = bicycle_angle_from_outer(right, *geom)
    assert np.max(np.abs(np.rad2deg(d_in - d_out))) < 1.5


def test_cot_formula_is_exact_for_ideal_ackermann(geom):
    track, wb = geom
    delta = jnp.linspace(-0.5, 0.5, 21)
    # Ideal Ackermann: cot(in) = cot(d) - D/2L, cot(out) = cot(d) + D/2L (left turns).
    t = jnp.tan(delta)
    t_left = t / (1.0 - t * track / (2 * wb))
    t_right = t / (1.0 + t * track / (2 * wb))
    got = bicycle_angle(jnp.arctan(t_left), jnp.arctan(t_right), track, wb)
    np.testing.assert_allclose(got, delta, atol=1e-12)


def test_round_trip_rack_to_bicycle_to_rack(car, geom):
    inverse = jax.jit(car.ackermann.rack_from_bicycle(*geom))
    rack = jnp.linspace(-car.ackermann.max_rack_m, car.ackermann.max_rack_m, 201)
    delta = car.ackermann.bicycle_angle(rack, *geom)
    np.testing.assert_allclose(inverse(delta), rack, atol=1e-6)  # 1 micrometre
    # Beyond the range: clamped at full travel.
    assert float(inverse(1.0)) == pytest.approx(car.ackermann.max_rack_m)


def test_differentiable_at_straight_ahead(car, geom):
    g = jax.grad(lambda r: car.ackermann.bicycle_angle(r, *geom))(0.0)
    # Near-zero slope of the bicycle angle vs rack travel: about (2.02 deg / 2.15 mm).
    assert float(g) == pytest.approx(np.deg2rad(2.02) / 2.15e-3, rel=0.02)


def test_bad_tables(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("left_wheel_deg,rack_travel_mm\n0,0\n")
    with pytest.raises(ParameterFileError, match="right_wheel_deg"):
        load_ackermann_table(path)
    path.write_text("left_wheel_deg,right_wheel_deg,rack_travel_mm\n0,0,0\n2,2.1,x\n")
    with pytest.raises(ParameterFileError, match="non-numeric"):
        load_ackermann_table(path)
    path.write_text("left_wheel_deg,right_wheel_deg,rack_travel_mm\n0,0,0\n2,2.1,3\n1,4,2\n")
    with pytest.raises(ParameterFileError, match=str(path)):
        load_ackermann_table(path)


def test_table_type():
    t = AckermannTable(np.array([0, 0.01]), np.array([0, 0.2]), np.array([0, 0.18]))
    assert t.max_rack_m == 0.01
