"""Free parameters of the system identification and their optimiser coordinates.

The optimiser works on z (one entry per free parameter, 0 = nominal): positive constants as
p = p0 exp(0.1 z) (one unit is about 10 %), the steering offset as p0 + z * 1 deg. A unit of z
then moves the predicted yaw rate by comparable amounts, so Adam's steps are comparable across
entries and the L-BFGS Hessian is well conditioned.

Tyre coefficients per axle (whatever the tyre law exposes): the cornering-stiffness scale (MF 5.2
``PKY1``, which scales K_y at every load, Pacejka eq. 4.E25; simple magic formula ``B``; linear
C_alpha) and the friction scale (MF 5.2 ``LMUY``, which leaves K_y unchanged; simple ``mu``).
The steering calibration is :class:`~festgp.physics.params.SteeringCalibration`: real angle =
gain * logged angle + offset, applied by the models to their steering state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from festgp.physics.params import VehicleParams
from festgp.physics.tyre import tyre_law
from festgp.sysid.data import SysidError

LOG_SCALE = 0.1
"""Log-ratio per optimiser unit for positive constants (e^0.1: about 10 %)."""
OFFSET_SCALE_RAD = math.radians(1.0)
"""Steering offset per optimiser unit (rad)."""
PARAMETERS = (
    "yaw_inertia",
    "cornering_stiffness_front",
    "cornering_stiffness_rear",
    "tyre_peak_front",
    "tyre_peak_rear",
    "steering_offset",
    "steering_gain",
)
"""Everything :class:`FitSpec` can free, in table order."""


@dataclass(frozen=True)
class FitSpec:
    """Which parameters are free, and the prior towards the nominal values."""

    yaw_inertia: bool = True
    cornering_stiffness: bool = True
    tyre_peak: bool = False
    steering_offset: bool = True
    steering_gain: bool = True
    prior_weight: float = 1e-3
    prior_sigma_log: float = 0.3
    """Prior standard deviation of the log ratio of positive constants (0.3: about 30 %)."""
    prior_sigma_offset_rad: float = math.radians(2.0)

    def free(self) -> tuple[str, ...]:
        on = {
            "yaw_inertia": self.yaw_inertia,
            "cornering_stiffness_front": self.cornering_stiffness,
            "cornering_stiffness_rear": self.cornering_stiffness,
            "tyre_peak_front": self.tyre_peak,
            "tyre_peak_rear": self.tyre_peak,
            "steering_offset": self.steering_offset,
            "steering_gain": self.steering_gain,
        }
        names = tuple(n for n in PARAMETERS if on[n])
        if not names:
            raise SysidError("FitSpec frees no parameter")
        return names


def _tyre_attr(tyre, what: str, axle: str) -> tuple[str, str, str]:
    """(attribute, YAML key, SI unit) of a tyre's stiffness or peak scale, as its law is
    registered (:data:`festgp.physics.tyre.TYRE_LAWS`)."""
    law = tyre_law(tyre)
    attr = law.stiffness if what == "stiffness" else law.peak
    if attr is None:
        raise SysidError(f"tyre_{axle} ({type(tyre).__name__}) has no {what} parameter to fit")
    return (attr, *law.key_of(attr))


def locate(params: VehicleParams, name: str) -> tuple[str, str, str, str]:
    """(VehicleParams field, its attribute, YAML field ``section.key``, SI unit) of a parameter."""
    if name == "yaw_inertia":
        return "chassis", "yaw_inertia_kgm2", "chassis.yaw_inertia", "kg m^2"
    if name == "steering_offset":
        return "steering", "offset_rad", "steering.offset", "rad"
    if name == "steering_gain":
        return "steering", "gain", "steering.gain", "-"
    if name not in PARAMETERS:
        raise ValueError(f"unknown parameter {name!r}; use one of {PARAMETERS}")
    axle = name.rsplit("_", 1)[1]
    what = "stiffness" if name.startswith("cornering") else "peak"
    attr, key, unit = _tyre_attr(getattr(params, f"tyre_{axle}"), what, axle)
    return f"tyre_{axle}", attr, f"tyre_{axle}.{key}", unit


def get_value(params: VehicleParams, name: str):
    part, attr, _, _ = locate(params, name)
    return getattr(getattr(params, part), attr)


def set_value(params: VehicleParams, name: str, value) -> VehicleParams:
    part, attr, _, _ = locate(params, name)
    return dataclasses.replace(
        params, **{part: dataclasses.replace(getattr(params, part), **{attr: value})}
    )


def apply(z, nominal: VehicleParams, names: Sequence[str]) -> VehicleParams:
    """Parameters at optimiser point z (0 = nominal); traceable."""
    params = nominal
    for i, name in enumerate(names):
        p0 = get_value(nominal, name)
        if name == "steering_offset":
            value = p0 + OFFSET_SCALE_RAD * z[i]
        else:
            value = p0 * jnp.exp(LOG_SCALE * z[i])
        params = set_value(params, name, value)
    return params


def _prior_sigma_z(spec: FitSpec, names) -> np.ndarray:
    return np.array(
        [
            spec.prior_sigma_offset_rad / OFFSET_SCALE_RAD
            if n == "steering_offset"
            else spec.prior_sigma_log / LOG_SCALE
            for n in names
        ]
    )


def set_values_float(params: VehicleParams, names: Sequence[str]) -> VehicleParams:
    """The same parameters with the named leaves as Python floats (not arrays)."""
    for n in names:
        params = set_value(params, n, float(get_value(params, n)))
    return params


def as_constants(params: VehicleParams) -> VehicleParams:
    """Every leaf as a Python float: a hashable PyTree the loss can take as a static argument,
    so XLA folds the constants of the parameters that are not fitted."""
    return jax.tree.map(float, params)
