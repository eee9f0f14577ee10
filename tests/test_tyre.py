"""Tyre laws: reference figures, symmetry, stiffness definitions, both math back ends."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from festgp.physics.ops import JAX, casadi_ops
from festgp.physics.tyre import (
    HOOSIER_R25B_12PSI,
    LinearTyre,
    MF52Lateral,
    SimplePacejka,
    magic_formula,
)

HOOSIER = HOOSIER_R25B_12PSI


@pytest.mark.parametrize(
    ("fz", "ky", "e"),
    [
        (300.0, 13_400, -1.00),
        (500.0, 21_300, -0.78),
        (667.0, 26_800, -0.59),
        (1000.0, 34_800, -0.22),
    ],
)
def test_mf52_reproduces_reference_figures(fz, ky, e):
    """car.md: Hoosier R25B effective factors from a TTC round 6 PAC2002 fit."""
    assert float(HOOSIER.cornering_stiffness(fz)) == pytest.approx(ky, rel=0.01)
    assert float(HOOSIER.curvature_factor(fz)) == pytest.approx(e, abs=0.01)
    assert float(HOOSIER.peak_factor(fz)) == pytest.approx(2.93 * fz)


@pytest.mark.parametrize(
    "tyre", [HOOSIER, SimplePacejka(b=12.56, c=1.38, mu=1.6, e=-0.58), LinearTyre(25_000.0)]
)
def test_odd_symmetry_and_stiffness_is_slope_at_zero(tyre):
    alpha = jnp.linspace(-0.4, 0.4, 81)
    fz = 700.0
    f = tyre.lateral_force(alpha, fz)
    np.testing.assert_allclose(f, -f[::-1], atol=1e-9)
    assert np.all(np.sign(f[alpha > 0]) > 0)  # festgp convention: F_y > 0 for alpha > 0
    slope = jax.grad(lambda a: tyre.lateral_force(a, fz))(0.0)
    assert float(slope) == pytest.approx(float(tyre.cornering_stiffness(fz)), rel=1e-9)


def test_mf52_peak_and_friction_scaling():
    alpha = jnp.linspace(0.0, 0.5, 2001)
    road = MF52Lateral(**{**HOOSIER.__dict__, "lmuy": 0.6})
    peak_belt = float(jnp.max(HOOSIER.lateral_force(alpha, 667.0)))
    peak_road = float(jnp.max(road.lateral_force(alpha, 667.0)))
    # C = 1: the curve approaches D from below over the swept range.
    assert 0.97 * 2.93 * 667 < peak_belt <= 2.93 * 667
    assert peak_road / peak_belt == pytest.approx(0.6, rel=0.01)
    # LMUY scales friction, not the cornering stiffness.
    assert float(road.cornering_stiffness(667.0)) == pytest.approx(26_800, rel=0.01)


def test_magic_formula_small_slip_is_linear():
    b, c, d, e = 10.0, 1.3, 1000.0, -0.5
    a = 1e-4
    assert float(magic_formula(a, b, c, d, e)) == pytest.approx(b * c * d * a, rel=1e-6)


def test_casadi_backend_matches_jax():
    ca_ops = casadi_ops()
    import casadi as ca

    a = ca.SX.sym("a")
    f = ca.Function("f", [a], [HOOSIER.lateral_force(a, 812.0, ca_ops)])
    for alpha in (-0.3, -0.01, 0.0, 0.05, 0.2):
        want = float(HOOSIER.lateral_force(alpha, 812.0, JAX))
        assert float(f(alpha)) == pytest.approx(want, rel=1e-12, abs=1e-9)
