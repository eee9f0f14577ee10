"""GP variance along the plan and the constraint tightening it buys (GP-MPC).

The state covariance is propagated on the previous solution (the linearisation point), as in
Hewing, Kabzan and Zeilinger, "Cautious model predictive control using Gaussian process
regression", IEEE TCST 2020, eqs. 11-12, with the mean-equivalent linearisation:
    Sigma_{k+1} = A_k Sigma_k A_k^T + B_d diag(dt^2 var_gp(x_k, u_k)) B_d^T,   Sigma_0 = 0,
A_k the Jacobian of the (physics + GP mean) RK4 step, B_d selecting the GP's rows (v_y and r,
and v_x for a GP with a ``dvx`` output: :func:`festgp.mpc.learned.gp_rows`). The GP's variance
is that of the derivative correction; over one stage it adds dt^2 var to the state.

From Sigma_k: std(e_c) (the normal of the path at the plan's heading), std(v_y), std(r). The
controller turns them into the stage parameters PMARGIN, PLATRED, PFRIC
(:mod:`festgp.mpc.problem`; settings :class:`festgp.mpc.config.Uncertainty`): a wider track
margin, a lower |v_y| limit, and a smaller admissible friction usage where the lateral
acceleration v_x r is uncertain, which lowers the corner speed. Unlike Kabzan et al. (RA-L 2019),
the speed limit too is tightened, not only the track constraint.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from festgp.gp.predictor import residual_from_state
from festgp.memo import BoundedCache
from festgp.mpc.config import Uncertainty
from festgp.mpc.learned import LearnedParams, gp_rows, vehicle_of
from festgp.mpc.problem import IPSI, IR, IVY, NV, OCP, PFRIC, PLATRED, PMARGIN

G_MPS2 = 9.81


_PROPAGATORS = BoundedCache(maxsize=8)


def make_propagator(ocp: OCP):
    """Jitted ``(z_bar (N+1, 8), w_bar (N, 7), LearnedParams) -> (std_ec, std_vy, std_r)``, each
    (N,) for stages 1..N; one per model and discretisation (the parameters are arguments)."""
    hz = ocp.config.horizon
    key = (ocp.config.model, hz.steps, hz.dt_s, hz.substeps)
    return _PROPAGATORS.get(key, lambda: _propagator(ocp))


def _propagator(ocp: OCP):
    dt = ocp.dt

    def run(zbar, wbar, params: LearnedParams):
        rows = jnp.array(gp_rows(params.gp))  # static: the GP's outputs
        xs, us = zbar[:-1, :NV], wbar[:, :2]
        jac = jax.vmap(jax.jacfwd(ocp.step_vehicle), in_axes=(0, 0, None))(xs, us, params)
        var = jax.vmap(lambda x, u: residual_from_state(params.gp, x, u)[1])(xs, us)

        def body(cov, inp):
            a, v = inp
            cov = a @ cov @ a.T
            cov = cov.at[rows, rows].add(dt * dt * v)
            return cov, cov

        _, covs = jax.lax.scan(body, jnp.zeros((NV, NV)), (jac, var))
        psi = zbar[1:, IPSI]
        normal = jnp.stack([-jnp.sin(psi), jnp.cos(psi)], axis=1)
        var_ec = jnp.einsum("ki,kij,kj->k", normal, covs[:, :2, :2], normal)
        std = lambda v: jnp.sqrt(jnp.maximum(v, 0.0))  # noqa: E731
        return std(var_ec), std(covs[:, IVY, IVY]), std(covs[:, IR, IR])

    return jax.jit(run)


def road_mu_g(params) -> float:
    """Admissible acceleration mu g (m/s^2) of the front tyre at its static load."""
    vp = vehicle_of(params)
    fz = 0.25 * float(vp.chassis.mass_kg) * G_MPS2  # a tyre's static load
    return G_MPS2 * float(vp.tyre_front.peak_factor(fz)) / fz


def friction_factor(ay_std_mps2, mu_g_mps2: float, sigmas: float, min_factor: float):
    """Friction-usage factor 1 / (1 + sigmas ay_std / (mu g)), at least ``min_factor``: the
    admissible acceleration lowered by ``sigmas`` standard deviations of the lateral
    acceleration the model may be wrong by (m/s^2)."""
    ay_std = np.asarray(ay_std_mps2, dtype=float)
    return np.maximum(1.0 / (1.0 + sigmas * ay_std / mu_g_mps2), min_factor)


def tightening(
    std_ec, std_vy, std_r, vx, cfg: Uncertainty, lateral_max: float, mu_g: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(extra track margin m, |v_y| limit reduction m/s, friction usage factor) per stage;
    ``mu_g`` from :func:`road_mu_g` (computed once per controller)."""
    std_ec, std_vy, std_r = (np.asarray(a, dtype=float) for a in (std_ec, std_vy, std_r))
    margin = np.minimum(cfg.track_sigmas * std_ec, cfg.max_margin_m)
    lat = np.minimum(cfg.lateral_sigmas * std_vy, cfg.max_lateral_fraction * lateral_max)
    ay_std = np.abs(np.asarray(vx, dtype=float)) * std_r
    fric = friction_factor(ay_std, mu_g, cfg.friction_sigmas, cfg.min_friction_factor)
    return margin, lat, fric


def tighten_stages(
    pstage: np.ndarray, stds, vx, cfg: Uncertainty, lateral_max: float, mu_g: float
) -> dict:
    """Write the :func:`tightening` of the propagated ``stds`` = (std_ec, std_vy, std_r) into the
    PMARGIN, PLATRED and PFRIC columns of the stage parameters ``pstage`` (in place); returns
    the largest standard deviations and the lowest friction factor (the command's info)."""
    std_ec, std_vy, std_r = stds
    margin, lat, fric = tightening(std_ec, std_vy, std_r, vx, cfg, lateral_max, mu_g)
    pstage[:, PMARGIN], pstage[:, PLATRED], pstage[:, PFRIC] = margin, lat, fric
    return {
        "gp_std_ec_m": float(np.max(std_ec)),
        "gp_std_vy_mps": float(np.max(std_vy)),
        "gp_std_r_radps": float(np.max(std_r)),
        "gp_friction_factor_min": float(np.min(fric)),
    }
