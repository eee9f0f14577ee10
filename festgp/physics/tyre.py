"""Lateral tyre force laws, per tyre, pure slip.

Sign convention (festgp, used everywhere inside the package): the slip angle ``alpha`` (rad) is the
angle from the wheel's velocity vector to the wheel plane, positive counter-clockwise seen from
above, so a positive slip angle produces a positive (leftward) lateral force ``F_y`` (N). The
vertical load ``fz`` (N) is positive in compression. ``.tir`` files and TTC rig data use other
conventions; their readers convert at the boundary (:mod:`festgp.physics.tir`,
:mod:`festgp.physics.tyre_rig`).

Each law is a PyTree dataclass with ``lateral_force(alpha, fz, ops)``, ``cornering_stiffness(fz)``
(dF_y/dalpha at alpha = 0, N/rad) and ``peak_factor(fz)`` (D, N), so vehicle models can take any of
them for the front and rear axle.
"""

from __future__ import annotations

from festgp.physics.ops import JAX, Ops
from festgp.pytree import pytree_dataclass, replace, static


def magic_formula(alpha, b, c, d, e, ops: Ops = JAX):
    """Pacejka's magic formula F = D sin(C atan(B a - E (B a - atan(B a)))).

    Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., eq. 4.49; thesis section 4.3.4.
    """
    ba = b * alpha
    return d * ops.sin(c * ops.arctan(ba - e * (ba - ops.arctan(ba))))


@pytree_dataclass
class LinearTyre:
    """F_y = C_alpha alpha; valid for |alpha| <= about 3 deg (thesis 4.3.3)."""

    cornering_stiffness_n_per_rad: float

    def lateral_force(self, alpha, fz, ops: Ops = JAX):
        del fz, ops
        return self.cornering_stiffness_n_per_rad * alpha

    def cornering_stiffness(self, fz):
        return self.cornering_stiffness_n_per_rad + 0.0 * fz

    def peak_factor(self, fz):
        return float("inf") + 0.0 * fz


@pytree_dataclass
class SimplePacejka:
    """Magic formula with constant B (1/rad), C, E and a friction coefficient: D = mu F_z.

    The "simplified Pacejka" used by AMZ/fssim per axle; load dependence only through D.
    """

    b: float
    c: float
    mu: float
    e: float

    def lateral_force(self, alpha, fz, ops: Ops = JAX):
        return magic_formula(alpha, self.b, self.c, self.mu * fz, self.e, ops)

    def cornering_stiffness(self, fz):
        return self.b * self.c * self.mu * fz

    def peak_factor(self, fz):
        return self.mu * fz


@pytree_dataclass
class MF52Lateral:
    """Magic Formula 5.2 (PAC2002) pure lateral force at zero camber and no shifts.

    Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., eqs. 4.E19-4.E30 (camber and shift terms zero):
        dfz = (F_z - F_z0) / F_z0
        C_y = PCY1
        mu_y = (PDY1 + PDY2 dfz) LMUY,          D_y = mu_y F_z
        E_y = PEY1 + PEY2 dfz                    (kept <= 1)
        K_y = PKY1 F_z0 sin(2 atan(F_z / (PKY2 F_z0)))
        B_y = K_y / (C_y D_y)
    Coefficients in the festgp sign convention (PDY1 > 0, PKY1 > 0); ``fz0_n`` (FNOMIN) is static.
    """

    pcy1: float
    pdy1: float
    pdy2: float
    pey1: float
    pey2: float
    pky1: float
    pky2: float
    lmuy: float = 1.0
    fz0_n: float = static(667.0)

    def _dfz(self, fz):
        return (fz - self.fz0_n) / self.fz0_n

    def friction(self, fz):
        """mu_y(F_z) including the scaling factor LMUY."""
        return (self.pdy1 + self.pdy2 * self._dfz(fz)) * self.lmuy

    def peak_factor(self, fz):
        return self.friction(fz) * fz

    def curvature_factor(self, fz, ops: Ops = JAX):
        return ops.fmin(self.pey1 + self.pey2 * self._dfz(fz), 1.0)

    def cornering_stiffness(self, fz, ops: Ops = JAX):
        return self.pky1 * self.fz0_n * ops.sin(2.0 * ops.arctan(fz / (self.pky2 * self.fz0_n)))

    def lateral_force(self, alpha, fz, ops: Ops = JAX):
        d = self.peak_factor(fz)
        b = self.cornering_stiffness(fz, ops) / (self.pcy1 * d)
        return magic_formula(alpha, b, self.pcy1, d, self.curvature_factor(fz, ops), ops)


TyreModel = LinearTyre | SimplePacejka | MF52Lateral


def scaled_friction(tyre: TyreModel, scale) -> TyreModel:
    """The same tyre on a road of ``scale`` x the grip: MF 5.2 scales LMUY (D_y; K_y stays, so
    B_y = K_y / (C_y D_y) grows), the simple magic formula its mu; a linear tyre has no friction
    limit and is returned as it is (the simulator's friction patches)."""
    if isinstance(tyre, MF52Lateral):
        return replace(tyre, lmuy=tyre.lmuy * scale)
    if isinstance(tyre, SimplePacejka):
        return replace(tyre, mu=tyre.mu * scale)
    return tyre


HOOSIER_R25B_12PSI = MF52Lateral(1.0, 2.93, 0.0, -0.59, 0.74, 60.66, 2.641, 1.0, fz0_n=667.0)
"""Hoosier R25B 18.0x7.5-10 at 12 psi on the test belt: the team's reference figures (car.md,
from a PAC2002 fit of TTC round 6): mu 2.93, C 1.0, E -1.0 .. -0.22 and K_y 13.4 .. 34.8 kN/rad
from 300 to 1000 N."""

HOOSIER_R25B_8PSI = MF52Lateral(
    1.24, 2.81, (2.98 - 2.81) / ((300.0 - 667.0) / 667.0), -0.59, 0.74, 60.66, 2.641, 1.0
)
"""The same tyre at 8 psi: C 1.24, mu 2.98 -> 2.81 from 300 to 667 N (car.md); K_y and E assumed
unchanged."""
