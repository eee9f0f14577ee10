"""Lateral tyre force laws, per tyre, pure slip.

Sign convention (festgp, used everywhere inside the package): the slip angle ``alpha`` (rad) is the
angle from the wheel's velocity vector to the wheel plane, positive counter-clockwise seen from
above, so a positive slip angle produces a positive (leftward) lateral force ``F_y`` (N). The
vertical load ``fz`` (N) is positive in compression. ``.tir`` files and TTC rig data use other
conventions; their readers convert at the boundary (:mod:`festgp.physics.tir`,
:mod:`festgp.physics.tyre_rig`).

Each law is a PyTree dataclass with the methods of :class:`TyreLaw` (``lateral_force``,
``cornering_stiffness`` dF_y/dalpha at alpha = 0 in N/rad, ``peak_factor`` D in N, ``friction``
mu_y, ``invalid``), so vehicle models can take any of them for the front and rear axle. Each is
registered in :data:`TYRE_LAWS` (:class:`TyreLawSpec`: its YAML model name, its YAML keys with
their attributes and units, its fit-able cornering-stiffness and friction attributes), which the
vehicle-file loader (:mod:`festgp.physics.params`), system identification
(:mod:`festgp.sysid.params`) and its YAML writer (:mod:`festgp.sysid.yamlio`) read: a new law is
one class and one :func:`register_tyre_law` call.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from festgp.physics.ops import JAX, Ops
from festgp.pytree import pytree_dataclass, replace, static


@runtime_checkable
class TyreLaw(Protocol):
    """What the vehicle models, the speed targets and the loaders need of a lateral tyre law."""

    def lateral_force(self, alpha, fz, ops: Ops = JAX):
        """F_y (N) at slip angle ``alpha`` (rad) and vertical load ``fz`` (N)."""
        ...

    def cornering_stiffness(self, fz):
        """dF_y/dalpha at alpha = 0 (N/rad)."""
        ...

    def peak_factor(self, fz):
        """The peak lateral force D (N); infinite for a law without a friction limit."""
        ...

    def friction(self, fz):
        """The friction coefficient mu_y = D / F_z; infinite for a law without one."""
        ...

    def invalid(self) -> str | None:
        """Why the coefficients are impossible (festgp sign convention), or None."""
        ...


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

    def friction(self, fz):
        return float("inf") + 0.0 * fz

    def invalid(self) -> str | None:
        if not self.cornering_stiffness_n_per_rad > 0:
            return "linear tyre needs a positive cornering stiffness"
        return None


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

    def friction(self, fz):
        return self.mu + 0.0 * fz

    def invalid(self) -> str | None:
        if not (self.b > 0 and self.c > 0 and self.mu > 0):
            return "simple magic formula needs B, C, mu > 0"
        return None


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

    def invalid(self) -> str | None:
        if not (self.pdy1 > 0 and self.pky1 > 0 and self.pky2 > 0 and self.pcy1 > 0):
            return "MF 5.2 needs PCY1, PDY1, PKY1, PKY2 > 0 (festgp sign convention)"
        return None


@dataclass(frozen=True)
class TyreLawSpec:
    """A tyre law as the vehicle YAML files and system identification see it.

    ``model``: the YAML ``model`` name; ``keys``: YAML key -> (attribute, SI unit) in file order
    (``-`` dimensionless); ``optional``: keys a file may leave out (the attribute's default);
    ``stiffness`` / ``peak``: the attributes system identification scales for the cornering
    stiffness and the friction (None: the law has none); ``file_models``: other YAML model names
    that load into this law (a property file, e.g. ``tir`` for MF 5.2)."""

    model: str
    cls: type
    keys: Mapping[str, tuple[str, str]]
    optional: tuple[str, ...] = ()
    stiffness: str | None = None
    peak: str | None = None
    file_models: tuple[str, ...] = ()

    def key_of(self, attribute: str) -> tuple[str, str]:
        """(YAML key, SI unit) of an attribute."""
        for key, (attr, unit) in self.keys.items():
            if attr == attribute:
                return key, unit
        raise KeyError(f"{self.cls.__name__} has no YAML key for {attribute!r}")

    def build(self, values: Mapping[str, float]) -> TyreLaw:
        """The law from ``{YAML key: value in SI units}`` (optional keys may be absent)."""
        return self.cls(**{self.keys[k][0]: v for k, v in values.items()})


TYRE_LAWS: dict[str, TyreLawSpec] = {}
"""YAML model name -> :class:`TyreLawSpec`, in registration order."""


def register_tyre_law(spec: TyreLawSpec) -> TyreLawSpec:
    """Add a tyre law to :data:`TYRE_LAWS` (one model name and one class per law)."""
    if spec.model in TYRE_LAWS or any(s.cls is spec.cls for s in TYRE_LAWS.values()):
        raise ValueError(f"tyre law {spec.model!r} ({spec.cls.__name__}) is registered already")
    if not (isinstance(spec.cls, type) and issubclass(spec.cls, TyreLaw)):
        raise TypeError(f"{spec.cls!r} does not implement TyreLaw")
    TYRE_LAWS[spec.model] = spec
    return spec


def tyre_law(tyre) -> TyreLawSpec:
    """The registry entry of a tyre object (by its exact class)."""
    for spec in TYRE_LAWS.values():
        if type(tyre) is spec.cls:
            return spec
    raise TypeError(f"{type(tyre).__name__} is not a registered tyre law ({list(TYRE_LAWS)})")


register_tyre_law(
    TyreLawSpec(
        "mf52",
        MF52Lateral,
        {
            "fnomin": ("fz0_n", "N"),
            **{k: (k, "-") for k in ("pcy1", "pdy1", "pdy2", "pey1", "pey2", "pky1", "pky2")},
            "lmuy": ("lmuy", "-"),
        },
        optional=("lmuy",),
        stiffness="pky1",
        peak="lmuy",
        file_models=("tir",),
    )
)
register_tyre_law(
    TyreLawSpec(
        "simple",
        SimplePacejka,
        {"b": ("b", "1/rad"), "c": ("c", "-"), "mu": ("mu", "-"), "e": ("e", "-")},
        stiffness="b",
        peak="mu",
    )
)
register_tyre_law(
    TyreLawSpec(
        "linear",
        LinearTyre,
        {"cornering_stiffness": ("cornering_stiffness_n_per_rad", "N/rad")},
        stiffness="cornering_stiffness_n_per_rad",
    )
)

TyreModel = TyreLaw
"""The type of a vehicle's tyre fields: any registered :class:`TyreLaw`."""


def scaled_friction(tyre: TyreLaw, scale) -> TyreLaw:
    """The same tyre on a road of ``scale`` x the grip: its registered friction attribute scaled
    (MF 5.2 LMUY: D_y; K_y stays, so B_y = K_y / (C_y D_y) grows; the simple magic formula's
    mu); a law without one (linear) is returned as it is (the simulator's friction patches)."""
    peak = tyre_law(tyre).peak
    if peak is None:
        return tyre
    return replace(tyre, **{peak: getattr(tyre, peak) * scale})


def finite_friction(tyre: TyreLaw, fz) -> float | None:
    """mu_y of a tyre at load ``fz`` (N) as a float, or None for a law without a limit."""
    mu = float(tyre.friction(fz))
    return mu if math.isfinite(mu) else None


HOOSIER_R25B_12PSI = MF52Lateral(1.0, 2.93, 0.0, -0.59, 0.74, 60.66, 2.641, 1.0, fz0_n=667.0)
"""Hoosier R25B 18.0x7.5-10 at 12 psi on the test belt: the team's reference figures (car.md,
from a PAC2002 fit of TTC round 6): mu 2.93, C 1.0, E -1.0 .. -0.22 and K_y 13.4 .. 34.8 kN/rad
from 300 to 1000 N."""

HOOSIER_R25B_8PSI = MF52Lateral(
    1.24, 2.81, (2.98 - 2.81) / ((300.0 - 667.0) / 667.0), -0.59, 0.74, 60.66, 2.641, 1.0
)
"""The same tyre at 8 psi: C 1.24, mu 2.98 -> 2.81 from 300 to 667 N (car.md); K_y and E assumed
unchanged."""
