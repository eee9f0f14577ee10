"""Differentiable vehicle physics: parameters, steering geometry, tyres, bicycle models.

Everything here is a pure function of explicit parameter PyTrees, written once against the math
namespace in :mod:`festgp.physics.ops` so JAX (fitting, GP, simulator, RTI MPC) and CasADi
(reference NLP solver) evaluate the same definition.
"""

from festgp.physics.dynamic import dynamic_bicycle, understeer_gradient
from festgp.physics.integrators import discretize, rollout
from festgp.physics.kinematic import kinematic_bicycle
from festgp.physics.params import Car, VehicleParams, load_car

__all__ = [
    "Car",
    "VehicleParams",
    "discretize",
    "dynamic_bicycle",
    "kinematic_bicycle",
    "load_car",
    "rollout",
    "understeer_gradient",
]
