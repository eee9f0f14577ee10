"""Linear-tyre, small-angle single-track model (thesis 5.2.2; the KIT 2019 linear MPC model).

Same state and input as :mod:`festgp.physics.dynamic` (X, Y, psi, v_x, v_y, r, delta; a, ddelta).
The velocity equations use constant axle cornering stiffnesses C_f, C_r at the static axle loads
and small angles (sin delta = 0, cos delta = 1):
    alpha_f = delta - (v_y + l_f r) / v_x,     alpha_r = -(v_y - l_r r) / v_x
    v_x' = a + v_y r,    v_y' = (C_f alpha_f + C_r alpha_r) / m - v_x r,
    r' = (l_f C_f alpha_f - l_r C_r alpha_r) / I_z
(Rajamani, *Vehicle Dynamics and Control*, eq. 2.31), so for a fixed v_x the lateral dynamics are
linear. Valid only for |alpha| within a few degrees (the thesis: 3 deg). The position equations
stay exact, and at low speed the same kinematic blend as the dynamic model applies.
"""

from __future__ import annotations

from festgp.physics.dynamic import IR, IVX, IVY, axle_loads, kinematic_velocity_derivatives
from festgp.physics.ops import JAX, Ops
from festgp.physics.params import VehicleParams


def axle_cornering_stiffness(params: VehicleParams):
    """(C_f, C_r) in N/rad: two tyres per axle at half the static axle load."""
    fz_f, fz_r = axle_loads(0.0, 0.0, params)
    c_f = 2.0 * params.tyre_front.cornering_stiffness(0.5 * fz_f)
    c_r = 2.0 * params.tyre_rear.cornering_stiffness(0.5 * fz_r)
    return c_f, c_r


def linear_bicycle(x, u, params: VehicleParams, ops: Ops = JAX):
    """Time derivative of the linear-tyre model (see the module docstring)."""
    ch, st = params.chassis, params.settings
    psi, vx, vy, r = x[2], x[IVX], x[IVY], x[IR]
    delta = params.steering.apply(x[6])
    c_f, c_r = axle_cornering_stiffness(params)
    v = ops.softplus_max(vx, st.min_speed_mps, 10.0)
    alpha_f = delta - (vy + ch.lf_m * r) / v
    alpha_r = -(vy - ch.lr_m * r) / v
    fy_f, fy_r = c_f * alpha_f, c_r * alpha_r
    dyn = (
        u[0] + vy * r,
        (fy_f + fy_r) / ch.mass_kg - vx * r,
        (ch.lf_m * fy_f - ch.lr_m * fy_r) / ch.yaw_inertia_kgm2,
    )
    kin = kinematic_velocity_derivatives(x, u, params, ops)
    w = ops.smoothstep(vx, st.blend_speed_low_mps, st.blend_speed_high_mps)
    dvx, dvy, dr = (w * d + (1.0 - w) * k for d, k in zip(dyn, kin, strict=True))
    return ops.stack(
        [
            vx * ops.cos(psi) - vy * ops.sin(psi),
            vx * ops.sin(psi) + vy * ops.cos(psi),
            r,
            dvx,
            dvy,
            dr,
            u[1],
        ]
    )
