"""The optimal control problem, written once for every solver (SQP-RTI and CasADi/IPOPT).

Stage k = 0..N-1 maps (z_k, w_k) to z_{k+1} by RK4 on the vehicle model (thesis 5.2.3: inputs
acceleration and steering rate, the steering angle a state) and scores (z_{k+1}, w_k) against the
path parameters p_{k+1}. All functions take a math namespace ``ops`` (:mod:`festgp.physics.ops`),
so the IPOPT reference builds its NLP from the very same code.

=========  =======================================================================  ==========
vector     entries                                                                  unit
=========  =======================================================================  ==========
z (8)      X, Y, psi, v_x, v_y, r, delta (the dynamic bicycle state), s (progress)  SI
w (7)      a, ddelta, v_s (progress speed), slacks: track, lateral, friction+power, stop
p (12)     x_r, y_r, psi_r, kappa_r, s_r (path point and its arc length), width     m, rad,
           left, width right, v_target, s_end (where the known path ends), the     1/m, m/s
           uncertainty tightening: extra track margin, lateral-limit reduction,
           friction-usage factor (0, 0, 1 without a GP; festgp.mpc.uncertainty)
=========  =======================================================================  ==========

Path errors (Liniger, Domahidi and Morari, "Optimization-based autonomous racing of 1:43 scale
RC cars", OCAM 2015, eqs. 9-10) against the path expanded to first order about s_r:
    x_p = x_r + cos(psi_r)(s - s_r),   y_p = y_r + sin(psi_r)(s - s_r),
    psi_p = psi_r + kappa_r (s - s_r)
    e_c = -sin(psi_p)(X - x_p) + cos(psi_p)(Y - y_p)     (left of the path positive)
    e_l =  cos(psi_p)(X - x_p) + sin(psi_p)(Y - y_p)     (ahead positive)
Cost: 0.5 |R|^2 + linear terms with residuals R = [sqrt(q_c) e_c, sqrt(q_l) e_l,
sqrt(q_v)(v_x - v_target), sqrt(r_a) a, sqrt(r_dd) ddelta (x v_x if speed-scaled),
sqrt(q_vy) v_y, sqrt(rho_2) slacks] and linear part rho_1 sum(slacks) - q_p dt v_s.
Constraints h(z_{k+1}, w_k, p) <= 0 or >= 0 (bounds constant across stages): track edges (the
outer one widened by the footprint's off-tracking in corners, :meth:`OCP.off_tracking`) and the
lateral limit (|v_y| or |alpha_r|), the friction ellipse per axle and the power limit, all soft
(power shares the friction slack: as a hard row its linearisation can make a launch QP
infeasible when the plan brakes and steers hard at the horizon's end); "can stop before the
known path ends" v_x^2 / (2 b) <= s_end - (s + e_l) and v_x <= v_max (soft). Inputs and the steering
angle are hard boxes; the acceleration rate is a linear constraint between stages.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from festgp.mpc.config import MPCConfig, speed_limit_mps
from festgp.mpc.learned import augmented, vehicle_of
from festgp.physics.dynamic import axle_loads, dynamic_bicycle, slip_angles
from festgp.physics.integrators import discretize
from festgp.physics.linear import linear_bicycle
from festgp.physics.ops import JAX, Ops
from festgp.physics.params import VehicleParams
from festgp.physics.state import IDELTA, IPSI, IR, IVX, IVY, IX, IY, NX  # noqa: F401 (z)

NV = NX  # vehicle states in z: the dynamic bicycle's (festgp.physics.state)
IS = NV  # progress s, appended after them
NZ, NW, NP, NH = NV + 1, 7, 12, 9
IA, IDD, IVS, ISIG_T, ISIG_L, ISIG_F, ISIG_S = range(NW)
PX, PY, PPSI, PKAPPA, PS, PWL, PWR, PV, PSEND, PMARGIN, PLATRED, PFRIC = range(NP)
NSLACK = 4
H_NAMES = (
    "track_right",
    "track_left",
    "lateral_low",
    "lateral_high",
    "friction_front",
    "friction_rear",
    "power",
    "stop_before_path_end",
    "speed_max",
)
MODELS: dict[str, Callable] = {"dynamic": dynamic_bicycle, "linear": linear_bicycle}
INF = np.inf


@dataclass(frozen=True, eq=False)
class OCP:
    """The MPC problem: horizon, model, weights, bounds; see the module docstring.

    Floats are Python constants (baked into traced functions); the vehicle parameters are passed
    explicitly to every function so that fitted or learned parameters can be swapped in.
    """

    config: MPCConfig
    n: int
    dt: float
    model: Callable
    step_vehicle: Callable
    w_lower: np.ndarray
    w_upper: np.ndarray
    h_lower: np.ndarray
    h_upper: np.ndarray
    steer_max_rad: float
    jerk_step_mps2: float
    v_max_mps: float

    @classmethod
    def build(cls, config: MPCConfig, params) -> OCP:
        """``params``: VehicleParams (physics) or LearnedParams (physics + GP mean)."""
        hz, c = config.horizon, config.constraints
        lim = vehicle_of(params).limits
        model = augmented(MODELS[config.model])
        v_max = speed_limit_mps(config, lim.top_speed_mps)
        w_lower = np.array([c.accel_min_mps2, -lim.max_steer_rate_radps, 0.0, 0.0, 0.0, 0.0, 0.0])
        w_upper = np.array([c.accel_max_mps2, lim.max_steer_rate_radps, 1.5 * v_max] + [INF] * 4)
        h_lower = np.array([0.0, -INF, 0.0] + [-INF] * 6)
        h_upper = np.array([INF, 0.0, INF] + [0.0] * 6)
        return cls(
            config=config,
            n=hz.steps,
            dt=hz.dt_s,
            model=model,
            step_vehicle=discretize(model, "rk4", hz.dt_s, hz.substeps),
            w_lower=w_lower,
            w_upper=w_upper,
            h_lower=h_lower,
            h_upper=h_upper,
            steer_max_rad=float(lim.max_steer_rad),
            jerk_step_mps2=c.jerk_max_mps3 * hz.dt_s,
            v_max_mps=float(v_max),
        )

    # ------------------------------------------------------------------ dynamics
    def dynamics(self, z, w, params: VehicleParams, ops: Ops = JAX):
        """z_{k+1}: RK4 on the vehicle model, s advanced by dt v_s."""
        x_next = self.step_vehicle(z[:NV], w[:2], params, ops)
        return ops.stack([*(x_next[i] for i in range(NV)), z[IS] + self.dt * w[IVS]])

    # ------------------------------------------------------------------ path errors
    @staticmethod
    def path_errors(z, p, ops: Ops = JAX):
        """(e_c, e_l) in m against the first-order path about s_r (module docstring)."""
        ds = z[IS] - p[PS]
        xp = p[PX] + ops.cos(p[PPSI]) * ds
        yp = p[PY] + ops.sin(p[PPSI]) * ds
        psi = p[PPSI] + p[PKAPPA] * ds
        dx, dy = z[IX] - xp, z[IY] - yp
        return -ops.sin(psi) * dx + ops.cos(psi) * dy, ops.cos(psi) * dx + ops.sin(psi) * dy

    # ------------------------------------------------------------------ cost
    def residuals(self, z, w, p, params: VehicleParams, ops: Ops = JAX):
        """Least-squares residuals R (cost 0.5 |R|^2)."""
        del params
        cw = self.config.cost
        e_c, e_l = self.path_errors(z, p, ops)
        tracking = cw.kind == "tracking"
        q_v = cw.speed_weight if tracking else 0.0
        dd = w[IDD] * z[IVX] if cw.steer_rate_speed_scaled else w[IDD]
        rho = np.sqrt(cw.slack_l2)
        return ops.stack(
            [
                np.sqrt(cw.contour_weight) * e_c,
                np.sqrt(cw.lag_weight) * e_l,
                np.sqrt(q_v) * (z[IVX] - p[PV]),
                np.sqrt(cw.accel_weight) * w[IA],
                np.sqrt(cw.steer_rate_weight) * dd,
                np.sqrt(cw.lateral_velocity_weight) * z[IVY],
                *(rho * w[ISIG_T + i] for i in range(NSLACK)),
            ]
        )

    def linear_cost(self, z, w, p, ops: Ops = JAX):
        """rho_1 sum(slacks) - q_p dt v_s (the progress reward of the contouring cost)."""
        del z, p
        cw = self.config.cost
        q_p = cw.progress_weight if cw.kind == "contouring" else 0.0
        slacks = w[ISIG_T] + w[ISIG_L] + w[ISIG_F] + w[ISIG_S]
        return cw.slack_l1 * slacks - q_p * self.dt * w[IVS]

    def stage_cost(self, z, w, p, params: VehicleParams, ops: Ops = JAX):
        """0.5 |R|^2 + linear cost of one stage."""
        r = self.residuals(z, w, p, params, ops)
        return 0.5 * ops.sumsqr(r) + self.linear_cost(z, w, p, ops)

    # ------------------------------------------------------------------ constraints
    def off_tracking(self, kappa, ops: Ops = JAX):
        """Extra (right, left) track margin (m) for the outer front corner of the footprint in
        a corner of path curvature ``kappa`` (1/m, left positive): a body point l ahead of the
        CoG and h out lies sqrt((R + h)^2 + l^2) - (R + h) outside the CoG's circle of radius
        R = 1 / kappa (vehicle off-tracking, e.g. Gillespie, "Fundamentals of Vehicle Dynamics",
        1992, sec. 6), written as k l^2 / (sqrt((1 + k h)^2 + k^2 l^2) + 1 + k h) with k = |kappa|,
        exact and finite on straights. A left turn widens the right margin."""
        c = self.config.constraints
        l2, h = c.footprint_front_m**2, c.footprint_half_width_m

        def sweep(k):
            a = 1.0 + k * h
            return k * l2 / (ops.sqrt(a * a + k * k * l2) + a)

        return sweep(ops.fmax(kappa, 0.0)), sweep(ops.fmax(-kappa, 0.0))

    def constraints(self, z, w, p, params: VehicleParams, ops: Ops = JAX):
        """h(z_{k+1}, w_k, p_{k+1}) in the order of ``H_NAMES``; bounds ``h_lower/h_upper``."""
        c = self.config.constraints
        params = vehicle_of(params)
        ch, ae = params.chassis, params.aero
        x = z[:NV]
        e_c, e_l = self.path_errors(z, p, ops)
        if c.lateral_limit == "vy":
            lat = z[IVY]
        else:
            lat = slip_angles(x, params, ops)[1]
        fz_f, fz_r = axle_loads(z[IVX], w[IA], params)
        drag = ae.drag_n(z[IVX])
        fx = ch.mass_kg * w[IA] + drag
        # Friction ellipse per axle on the forces the motion needs (g-g diagram): the lateral
        # force m v_x r split by the static moment balance. Unlike the slip-angle forces it is
        # meaningful at every speed (the kinematic blend included) and smooth, so the ellipse
        # holds from standstill and the QP stays well conditioned.
        f_lat = ch.mass_kg * z[IVX] * z[IR]
        fy_f, fy_r = f_lat * ch.lr_m / ch.wheelbase_m, f_lat * ch.lf_m / ch.wheelbase_m
        fric = []
        for fy, fz, tyre in ((fy_f, fz_f, params.tyre_front), (fy_r, fz_r, params.tyre_rear)):
            fz = ops.fmax(fz, 40.0)
            peak = 2.0 * tyre.peak_factor(0.5 * fz)
            fx_axle = fx * fz / (fz_f + fz_r)
            fric.append((fy / peak) ** 2 + (fx_axle / (c.friction_long_ratio * peak)) ** 2)
        usage = (c.friction_usage * p[PFRIC]) ** 2
        power = fx * z[IVX] / params.limits.max_power_w - 1.0 if c.power_limit else 0.0 * fx - 1.0
        power = power - w[ISIG_F]
        b = c.stop_decel_mps2
        stop = z[IVX] ** 2 / (2.0 * b) - (p[PSEND] - (z[IS] + e_l))
        sweep_r, sweep_l = self.off_tracking(p[PKAPPA], ops)
        v_cap = self.v_max_mps
        if c.speed_over_target_mps > 0.0:
            v_cap = ops.fmin(v_cap, p[PV] + c.speed_over_target_mps)
        return ops.stack(
            [
                e_c + w[ISIG_T] + (p[PWR] - c.track_margin_m - p[PMARGIN] - sweep_r),
                e_c - w[ISIG_T] - (p[PWL] - c.track_margin_m - p[PMARGIN] - sweep_l),
                lat + w[ISIG_L] + (c.lateral_max - p[PLATRED]),
                lat - w[ISIG_L] - (c.lateral_max - p[PLATRED]),
                fric[0] - w[ISIG_F] - usage,
                fric[1] - w[ISIG_F] - usage,
                power,
                stop - w[ISIG_S],
                z[IVX] - v_cap - w[ISIG_S],
            ]
        )
