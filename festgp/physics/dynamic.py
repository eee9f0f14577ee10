"""Dynamic bicycle model with load-dependent tyres (thesis sections 4.3-4.4, eqs. 9-14).

=====  ===========  ========  ============================================
index  symbol       unit      meaning
=====  ===========  ========  ============================================
state
0      X            m         position of the CoG, world frame
1      Y            m         position of the CoG, world frame
2      psi          rad       yaw angle
3      v_x          m/s       longitudinal velocity, body frame
4      v_y          m/s       lateral velocity, body frame (left positive)
5      r            rad/s     yaw rate
6      delta        rad       commanded bicycle steering angle
input
0      a            m/s^2     longitudinal acceleration from drivetrain and brakes, net of drag
1      ddelta       rad/s     steering rate
=====  ===========  ========  ============================================

The indices are defined once in :mod:`festgp.physics.state`.

Body-frame single-track equations (thesis eqs. 9-14; the thesis's v_x' = a drops the last two
terms of v_x', kept here for consistency at large steering angles):
    X' = v_x cos psi - v_y sin psi,     Y' = v_x sin psi + v_y cos psi,     psi' = r
    v_x' = a - F_yf sin(delta) / m + v_y r
    v_y' = (F_yr + F_yf cos(delta)) / m - v_x r
    r'   = (F_yf l_f cos(delta) - F_yr l_r) / I_z
    alpha_f = delta - atan((v_y + l_f r) / v_x),   alpha_r = -atan((v_y - l_r r) / v_x)
F_y is positive for positive slip (see :mod:`festgp.physics.tyre`); each axle force is two tyres at
half the axle load. Axle loads: static split, aerodynamic downforce at the centre of pressure and,
optionally, longitudinal load transfer m a h / L.

At low speed the slip angles are singular; the velocity derivatives are blended smoothly
(C1 smoothstep in v_x) into those of the kinematic bicycle written in the same state,
v_y = v_x l_r tan(delta) / L and r = v_x tan(delta) / L, differentiated in time (as in
Kabzan et al., "AMZ Driverless: the full autonomous racing system", JFR 2020). No Python branch
depends on state values, so the model is jit-, vmap- and grad-safe, and CasADi-evaluable.
"""

from __future__ import annotations

from festgp.physics.ops import JAX, Ops
from festgp.physics.params import VehicleParams
from festgp.physics.state import IA, IDDELTA, IDELTA, IPSI, IR, IVX, IVY


def axle_loads(
    vx_mps,
    a_mps2,
    params: VehicleParams,
    *,
    downforce: bool = True,
    longitudinal_transfer: bool | None = None,
):
    """Front and rear axle vertical loads (N): static split m g l_r / L and m g l_f / L, the
    downforce 0.5 rho C_L A v^2 at the centre of pressure and the longitudinal transfer
    m a h / L (front to rear for a > 0).

    ``downforce`` and ``longitudinal_transfer`` (default: the model setting) switch the two
    terms; a double-track model adds its lateral transfer per wheel on top.
    """
    ch, ae, st = params.chassis, params.aero, params.settings
    if longitudinal_transfer is None:
        longitudinal_transfer = st.longitudinal_load_transfer
    weight = ch.mass_kg * st.gravity_mps2
    fz_f = weight * ch.lr_m / ch.wheelbase_m
    fz_r = weight * ch.lf_m / ch.wheelbase_m
    if downforce:
        lift = ae.downforce_area_m2 * ae.dynamic_pressure(vx_mps)
        fz_f = fz_f + lift * ae.cop_front_fraction
        fz_r = fz_r + lift * (1.0 - ae.cop_front_fraction)
    if longitudinal_transfer:
        transfer = ch.mass_kg * a_mps2 * ch.cog_height_m / ch.wheelbase_m
        fz_f, fz_r = fz_f - transfer, fz_r + transfer
    return fz_f, fz_r


def floor_tyre_load(fz_tyre, ops: Ops = JAX):
    """Tyre load (N) floored smoothly at 20 N so that no tyre law divides by zero (lift-off)."""
    return ops.softplus_max(fz_tyre, 20.0, 0.1)


def slip_angles(x, params: VehicleParams, ops: Ops = JAX):
    """Front and rear slip angles (rad) with a smooth floor on v_x (no singularity at v_x = 0)."""
    ch = params.chassis
    vx = ops.softplus_max(x[IVX], params.settings.min_speed_mps, 10.0)
    delta = params.steering.apply(x[IDELTA])
    alpha_f = delta - ops.arctan2(x[IVY] + ch.lf_m * x[IR], vx)
    alpha_r = -ops.arctan2(x[IVY] - ch.lr_m * x[IR], vx)
    return alpha_f, alpha_r


def lateral_forces(x, u, params: VehicleParams, ops: Ops = JAX):
    """Front and rear axle lateral forces (N), each from two tyres at half the axle load."""
    alpha_f, alpha_r = slip_angles(x, params, ops)
    fz_f, fz_r = axle_loads(x[IVX], u[IA], params)
    fy_f = 2.0 * params.tyre_front.lateral_force(alpha_f, floor_tyre_load(0.5 * fz_f, ops), ops)
    fy_r = 2.0 * params.tyre_rear.lateral_force(alpha_r, floor_tyre_load(0.5 * fz_r, ops), ops)
    return fy_f, fy_r


def dynamic_velocity_derivatives(x, u, params: VehicleParams, ops: Ops = JAX):
    """(v_x', v_y', r') of the pure dynamic single-track model, thesis eqs. 12-14."""
    ch = params.chassis
    vx, vy, r = x[IVX], x[IVY], x[IR]
    delta = params.steering.apply(x[IDELTA])
    fy_f, fy_r = lateral_forces(x, u, params, ops)
    dvx = u[IA] - fy_f * ops.sin(delta) / ch.mass_kg + vy * r
    dvy = (fy_r + fy_f * ops.cos(delta)) / ch.mass_kg - vx * r
    dr = (fy_f * ch.lf_m * ops.cos(delta) - fy_r * ch.lr_m) / ch.yaw_inertia_kgm2
    return dvx, dvy, dr


def kinematic_velocity_derivatives(x, u, params: VehicleParams, ops: Ops = JAX):
    """(v_x', v_y', r') of the kinematic bicycle in the dynamic state.

    d/dt [v_x tan(delta) / L] with delta' = gain * ddelta; v_y follows with the factor l_r.
    """
    ch = params.chassis
    delta = params.steering.apply(x[IDELTA])
    ddelta = params.steering.gain * u[IDDELTA]
    sec2 = 1.0 / ops.cos(delta) ** 2
    dr = (u[IA] * ops.tan(delta) + x[IVX] * sec2 * ddelta) / ch.wheelbase_m
    return u[IA], ch.lr_m * dr, dr


def dynamic_bicycle(x, u, params: VehicleParams, ops: Ops = JAX):
    """Time derivative of the dynamic bicycle state (see the module table)."""
    st = params.settings
    psi, vx, vy = x[IPSI], x[IVX], x[IVY]
    dyn = dynamic_velocity_derivatives(x, u, params, ops)
    kin = kinematic_velocity_derivatives(x, u, params, ops)
    w = ops.smoothstep(vx, st.blend_speed_low_mps, st.blend_speed_high_mps)
    dvx, dvy, dr = (w * d + (1.0 - w) * k for d, k in zip(dyn, kin, strict=True))
    return ops.stack(
        [
            vx * ops.cos(psi) - vy * ops.sin(psi),
            vx * ops.sin(psi) + vy * ops.cos(psi),
            x[IR],
            dvx,
            dvy,
            dr,
            u[IDDELTA],
        ]
    )


def understeer_gradient(vx_mps, params: VehicleParams):
    """Understeer gradient K (rad s^2/m) of the linearised model at speed v_x and a = 0.

    K = m / L (l_r / C_f - l_f / C_r) with the axle cornering stiffnesses C at the axle loads,
    so that the steady-state yaw rate is r = v_x delta / (L + K v_x^2)
    (Gillespie, *Fundamentals of Vehicle Dynamics*, eq. 6-15; Rajamani, *Vehicle Dynamics and
    Control*, 3.2).
    """
    ch = params.chassis
    fz_f, fz_r = axle_loads(vx_mps, 0.0, params)
    c_f = 2.0 * params.tyre_front.cornering_stiffness(0.5 * fz_f)
    c_r = 2.0 * params.tyre_rear.cornering_stiffness(0.5 * fz_r)
    return ch.mass_kg / ch.wheelbase_m * (ch.lr_m / c_f - ch.lf_m / c_r)
