"""Physics + GP: the learned model the GP-MPC, the delay predictor and the evaluation share.

:class:`LearnedParams` bundles the vehicle parameters with a trained sparse-GP predictor
(:class:`festgp.gp.predictor.Predictor`); both are PyTree leaves, so a jitted MPC takes a new GP
(online adaptation, same inducing-point count) without recompiling. :func:`augmented` adds the GP
mean to the derivatives of the rows the GP's outputs name (:func:`gp_rows`: v_y and r, and v_x
for a GP with a ``dvx`` output) of any vehicle model written in the ``ops`` namespace
(Hewing, Kabzan and Zeilinger, "Cautious model predictive control using Gaussian process
regression", IEEE TCST 2020, eq. 5: x' = f(x, u) + B_d d(x, u), B_d selecting those rows).

The GP was trained on one-step residuals averaged over the log period (festgp.gp.features), a
correction of the continuous-time derivative; adding it inside the RK4 stages is consistent to
first order in dt.
"""

from __future__ import annotations

from collections.abc import Callable

from festgp.gp.predictor import Predictor, residual_from_state
from festgp.physics.ops import JAX, Ops
from festgp.physics.params import VehicleParams
from festgp.pytree import pytree_dataclass


def gp_rows(gp: Predictor) -> tuple[int, ...]:
    """State rows ``gp`` corrects, in the order of its outputs (v_y, r: (4, 5) for the default
    ``dvy``, ``dr``); static, part of its feature set
    (:attr:`festgp.gp.features.FeatureSet.output_state_indices`)."""
    return gp.features.output_state_indices


@pytree_dataclass
class LearnedParams:
    """Vehicle parameters and the GP residual model."""

    vehicle: VehicleParams
    gp: Predictor


def vehicle_of(params) -> VehicleParams:
    """The physical parameters of ``params`` (itself, or the vehicle part of LearnedParams)."""
    return params.vehicle if isinstance(params, LearnedParams) else params


def augmented(model: Callable) -> Callable:
    """``model(x, u, vehicle_params, ops)`` -> ``f(x, u, learned_params, ops)`` = model + GP mean
    on the GP's rows (:func:`gp_rows`). Called with plain VehicleParams it is the physics model."""

    def f(x, u, params, ops: Ops = JAX):
        dx = model(x, u, vehicle_of(params), ops)
        if not isinstance(params, LearnedParams):
            return dx
        mean, _ = residual_from_state(params.gp, x, u, ops=ops)
        return ops.index_add(dx, gp_rows(params.gp), mean)

    f.__name__ = f"{getattr(model, '__name__', 'model')}_plus_gp"
    return f
