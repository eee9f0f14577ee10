"""Kinematic bicycle model (thesis section 4.2, eqs. 3-6), with the steering angle as a state.

=====  ===========  ========  ============================================
index  symbol       unit      meaning
=====  ===========  ========  ============================================
state
0      X            m         position, world frame
1      Y            m         position, world frame
2      psi          rad       yaw angle
3      v            m/s       speed of the centre of gravity
4      delta        rad       commanded bicycle steering angle
input
0      a            m/s^2     longitudinal acceleration
1      ddelta       rad/s     steering rate
=====  ===========  ========  ============================================

    X' = v cos(psi + beta),  Y' = v sin(psi + beta),  psi' = v cos(beta) tan(delta) / L,
    beta = arctan(l_r tan(delta) / L),  v' = a,  delta' = ddelta,
where delta here is the real wheel angle after the steering calibration (gain, offset).
"""

from __future__ import annotations

from festgp.physics.ops import JAX, Ops
from festgp.physics.params import VehicleParams

STATE_NAMES = ("X", "Y", "psi", "v", "delta")
INPUT_NAMES = ("a", "ddelta")
NX, NU = 5, 2


def slip_angle_cog(delta_rad, params: VehicleParams, ops: Ops = JAX):
    """Kinematic body slip angle beta = arctan(l_r tan(delta) / L) (thesis eq. 6)."""
    ch = params.chassis
    return ops.arctan(ch.lr_m * ops.tan(delta_rad) / ch.wheelbase_m)


def kinematic_bicycle(x, u, params: VehicleParams, ops: Ops = JAX):
    """Time derivative of the kinematic bicycle state (see the module table)."""
    psi, v, delta_cmd = x[2], x[3], x[4]
    a, ddelta = u[0], u[1]
    delta = params.steering.apply(delta_cmd)
    beta = slip_angle_cog(delta, params, ops)
    return ops.stack(
        [
            v * ops.cos(psi + beta),
            v * ops.sin(psi + beta),
            v * ops.cos(beta) * ops.tan(delta) / params.chassis.wheelbase_m,
            a,
            ddelta,
        ]
    )
