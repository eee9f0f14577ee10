"""Standard open-loop test manoeuvres on the vehicle models.

``constant_steer`` is the constant steering-wheel-angle test (ISO 4138, "constant steer angle"
method; the thesis 4.7 proposes it to validate the yaw rate): hold the steering angle, step the
speed, read the steady-state yaw rate, lateral acceleration and radius. The understeer angle
delta - L / R against lateral acceleration is the car's understeer characteristic; its slope at
small a_y is the understeer gradient K.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from festgp.physics.dynamic import IR, IVX, IVY, dynamic_bicycle, slip_angles
from festgp.physics.integrators import discretize
from festgp.physics.params import VehicleParams


@dataclass(frozen=True)
class ConstantSteerResult:
    """Steady state per speed (arrays of shape (n_speeds,), SI units) and the trajectories."""

    delta_rad: float
    speed_mps: np.ndarray
    yaw_rate_radps: np.ndarray
    lateral_accel_mps2: np.ndarray
    radius_m: np.ndarray
    understeer_angle_rad: np.ndarray
    slip_front_rad: np.ndarray
    slip_rear_rad: np.ndarray
    vy_mps: np.ndarray
    xy_m: np.ndarray  # (n_speeds, n_steps + 1, 2)

    def rows(self):
        """One dict per speed, for tables."""
        keys = ("speed_mps", "lateral_accel_mps2", "radius_m", "yaw_rate_radps", "vy_mps")
        out = []
        for i in range(len(self.speed_mps)):
            row = {k: float(getattr(self, k)[i]) for k in keys}
            row["understeer_angle_deg"] = float(np.rad2deg(self.understeer_angle_rad[i]))
            row["slip_front_deg"] = float(np.rad2deg(self.slip_front_rad[i]))
            row["slip_rear_deg"] = float(np.rad2deg(self.slip_rear_rad[i]))
            out.append(row)
        return out


@partial(jax.jit, static_argnames=("n_steps", "dt"))
def _hold_speed_rollouts(params, speeds, delta, n_steps: int, dt: float):
    step = discretize(dynamic_bicycle, "rk4", dt, 1)

    def closed_loop(x, _):
        a = 2.0 * (x[7] - x[IVX])  # proportional speed hold, 0.5 s time constant
        x_next = step(x[:7], jnp.stack([a, 0.0]), params)
        x_next = jnp.concatenate([x_next, x[7:]])
        return x_next, x_next[:7]

    def one(v):
        x0 = jnp.array([0.0, 0.0, 0.0, v, 0.0, 0.0, delta, v])
        _, xs = jax.lax.scan(closed_loop, x0, None, length=n_steps)
        return jnp.concatenate([x0[None, :7], xs], axis=0)

    return jax.vmap(one)(speeds)


def constant_steer(
    params: VehicleParams,
    delta_rad: float,
    speeds_mps,
    duration_s: float = 6.0,
    dt_s: float = 0.002,
) -> ConstantSteerResult:
    """Constant-steer test at each speed (vmapped); steady state read at the end of the run."""
    speeds = jnp.asarray(speeds_mps, dtype=float)
    n = round(duration_s / dt_s)
    xs = _hold_speed_rollouts(params, speeds, float(delta_rad), n, float(dt_s))
    last = xs[:, -1]
    v = jnp.hypot(last[:, IVX], last[:, IVY])
    r = last[:, IR]
    radius = v / jnp.maximum(jnp.abs(r), 1e-9)
    alpha_f, alpha_r = jax.vmap(lambda x: slip_angles(x, params))(last)
    ackermann = params.chassis.wheelbase_m / radius
    return ConstantSteerResult(
        delta_rad=float(delta_rad),
        speed_mps=np.asarray(v),
        yaw_rate_radps=np.asarray(r),
        lateral_accel_mps2=np.asarray(v * r),
        radius_m=np.asarray(radius),
        understeer_angle_rad=np.asarray(params.steering.apply(delta_rad) - ackermann),
        slip_front_rad=np.asarray(alpha_f),
        slip_rear_rad=np.asarray(alpha_r),
        vy_mps=np.asarray(last[:, IVY]),
        xy_m=np.asarray(xs[:, :, :2]),
    )


def plot_constant_steer(result: ConstantSteerResult, path, understeer_gradient=None):
    """Two panels: the circles driven, and understeer angle vs lateral acceleration. PNG.

    ``understeer_gradient`` (rad s^2/m, scalar or one per speed) draws the linear theory K a_y.
    """
    import matplotlib  # lazy: plotting only

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: plotting only

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.8))
    for i, v in enumerate(result.speed_mps):
        ax1.plot(result.xy_m[i, :, 0], result.xy_m[i, :, 1], lw=1, label=f"{v:.0f} m/s")
    ax1.set_aspect("equal")
    ax1.set_xlabel("X (m)")
    ax1.set_ylabel("Y (m)")
    ax1.set_title(f"constant steer {np.rad2deg(result.delta_rad):.1f} deg")
    ax1.legend(fontsize=7, ncol=2)
    ay_g = result.lateral_accel_mps2 / 9.81
    ax2.plot(ay_g, np.rad2deg(result.understeer_angle_rad), "o-", label="dynamic bicycle (RK4)")
    if understeer_gradient is not None:
        k = np.asarray(understeer_gradient)
        ax2.plot(ay_g, np.rad2deg(k * result.lateral_accel_mps2), "--", label="linear theory K a_y")
    ax2.axhline(0.0, color="k", lw=0.5)
    ax2.set_xlabel("lateral acceleration (g)")
    ax2.set_ylabel("understeer angle delta - L/R (deg)")
    ax2.set_title("understeer characteristic")
    ax2.legend()
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
