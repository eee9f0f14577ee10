"""Delay compensation: predict the state over the known latencies with the commands already sent.

The pose is ``time_s - pose_time_s`` old (SLAM latency, thesis 5.2.9: about 100 ms, plus up to one
SLAM period) and a steering command reaches the wheels ``actuation_s`` later (about 150 ms). The
MPC therefore plans from the state at ``t_apply = time_s + actuation_s``: starting at the pose time
with the estimated velocities, the model is integrated to ``t_apply`` with the steering angle that
was really at the wheels (the command sent ``actuation_s`` earlier, from the buffer) and the
accelerations sent (the last one held after ``time_s``). Everything it needs was sent already:
delta_wheel(tau) = delta_cmd(tau - actuation_s) and tau - actuation_s <= time_s.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from festgp.control.base import StateEstimate
from festgp.memo import BoundedCache, device_tree, structure_key, value_key
from festgp.mpc.config import Delay
from festgp.mpc.learned import LearnedParams, augmented, vehicle_of
from festgp.mpc.problem import IA, IDD
from festgp.physics.dynamic import IDELTA, IR, IVX, dynamic_bicycle
from festgp.physics.integrators import rk4_step


class CommandBuffer:
    """Commands as sent: from ``t_s`` on, acceleration ``a`` and commanded angle ``delta``."""

    def __init__(self, capacity: int = 200):
        self.capacity = int(capacity)
        self.clear()

    def clear(self, delta0: float = 0.0) -> None:
        self.t = np.empty(0)
        self.a = np.empty(0)
        self.delta = np.empty(0)
        self.delta0 = float(delta0)

    def push(self, t_s: float, a: float, delta: float) -> None:
        self.t = np.append(self.t, t_s)[-self.capacity :]
        self.a = np.append(self.a, a)[-self.capacity :]
        self.delta = np.append(self.delta, delta)[-self.capacity :]

    def at(self, times) -> tuple[np.ndarray, np.ndarray]:
        """(a, delta) in force at ``times`` (before the first command: 0 and ``delta0``)."""
        times = np.asarray(times, dtype=float)
        if len(self.t) == 0:
            return np.zeros_like(times), np.full_like(times, self.delta0)
        i = np.searchsorted(self.t, times + 1e-9, side="right") - 1
        j = np.maximum(i, 0)
        return np.where(i >= 0, self.a[j], 0.0), np.where(i >= 0, self.delta[j], self.delta0)


_CACHE = BoundedCache(maxsize=8)


def _compile(learned: bool, dt: float, vehicle=None):
    """Jitted ``run(x0, deltas, accels, active, replace, fresh_mask, fresh_values, [vehicle,]
    gp)``: RK4 steps of ``dt`` (masked by ``active``) with the wheel angles ``deltas`` and the
    accelerations sent; before each step where ``replace`` is set, the states in
    ``fresh_mask`` take ``fresh_values`` (the measurements at the estimate's time). With
    ``vehicle`` given it is compiled in and not an argument."""
    model = augmented(dynamic_bicycle)

    def run(x0, deltas, accels, active, replace, fresh_mask, fresh_values, vehicle, gp):
        p = LearnedParams(vehicle, gp) if learned else vehicle
        x0 = x0.at[IDELTA].set(deltas[0])

        def body(x, inp):
            d0, d1, a, on, rep = inp
            x = jnp.where(rep & fresh_mask, fresh_values, x)
            u = jnp.stack([a, (d1 - d0) / dt])
            xn = rk4_step(model, x, u, p, dt)
            xn = xn.at[IDELTA].set(d1)
            return jnp.where(on, xn, x), None

        inputs = (deltas[:-1], deltas[1:], accels, active, replace)
        x, _ = jax.lax.scan(body, x0, inputs)
        return x

    if vehicle is None:
        return jax.jit(run)
    return jax.jit(
        lambda x0, d, a, on, rep, mask, values, gp: run(
            x0, d, a, on, rep, mask, values, vehicle, gp
        )
    )


class DelayPredictor:
    """Jitted forward prediction over at most ``max_horizon_s`` in steps of ``dt_s`` (RK4).

    The scan runs over the needed steps rounded up to a multiple of ``BUCKET`` (one compiled
    length per bucket, all compiled by :meth:`warm_up`), not always over the longest horizon; a
    small bucket keeps the short segment after the estimate short. A GP (LearnedParams) is an
    argument, so :attr:`params` may be set to an adapted GP on the same vehicle without
    recompiling; the vehicle parameters are compiled in as constants, or with
    ``vehicle_argument`` are an argument too (vehicles of one structure share the scans).
    """

    BUCKET = 8

    def __init__(
        self,
        params,
        dt_s: float = 0.01,
        max_horizon_s: float = 0.8,
        *,
        vehicle_argument: bool = False,
    ):
        """``params``: VehicleParams, or LearnedParams to predict with physics + GP mean."""
        self.params = params
        self._vehicle = vehicle_of(params)
        self._learned = isinstance(params, LearnedParams)
        self._argument = bool(vehicle_argument)
        self.dt = float(dt_s)
        self.m = self.BUCKET * math.ceil(math.ceil(max_horizon_s / dt_s) / self.BUCKET)
        if self._argument:
            key = (structure_key(self._vehicle), self._learned, self.dt, True)
            make = lambda: _compile(self._learned, self.dt)  # noqa: E731
        else:
            key = (value_key(self._vehicle), self._learned, self.dt, False)
            make = lambda: _compile(self._learned, self.dt, self._vehicle)  # noqa: E731
        self._run = _CACHE.get(key, make)
        self._warm = False

    def _args(self) -> tuple:
        """([vehicle,] gp) for the compiled scan."""
        if vehicle_of(self.params) is not self._vehicle:
            raise ValueError("DelayPredictor: other vehicle parameters than it was built for")
        gp = self.params.gp if self._learned else None
        return (device_tree(self._vehicle), gp) if self._argument else (gp,)

    def warm_up(self) -> None:
        """Compile every scan length now (not in a control step)."""
        if self._warm:
            return
        self._warm = True
        x = np.zeros(7)
        for m in range(self.BUCKET, self.m + 1, self.BUCKET):
            z = np.zeros(m)
            off = z > 0
            np.asarray(self._run(x, np.zeros(m + 1), z, off, off, x > 0, x, *self._args()))

    def predict(
        self,
        x_pose,
        pose_time_s: float,
        time_s: float,
        actuation_s: float,
        buffer: CommandBuffer,
        fresh: dict[int, float] | None = None,
    ):
        """State (7,) at ``time_s + actuation_s`` from the state ``x_pose`` valid at pose time.

        ``fresh``: states measured at ``time_s`` rather than at the pose time, by state index
        (the wheel-speed v_x and the IMU yaw rate, :class:`festgp.control.base.StateEstimate`):
        the prediction runs to ``time_s``, takes these values there and goes on to
        ``time_s + actuation_s``, instead of integrating the accelerations of the pose's age
        onto a speed that has them already. The steering entry of the result is
        the angle at the wheels then (= the command in force at ``time_s``). Predictions beyond
        ``max_horizon_s`` are cut (the prediction is then short). One jitted call (two with
        ``fresh``, one per segment). Returns the state and the seconds predicted.
        """
        x = np.asarray(x_pose, dtype=float)
        t_end = time_s + actuation_s

        def steps(t0: float, t1: float) -> int:
            return round(max(t1 - t0, 0.0) / self.dt)

        if fresh:
            before = min(steps(pose_time_s, time_s), self.m)  # up to the measurements
            after = min(steps(pose_time_s + before * self.dt, t_end), self.m - before)
        else:
            before, after = min(steps(pose_time_s, t_end), self.m), 0
        total = before + after
        m = max(self.BUCKET * math.ceil(total / self.BUCKET), self.BUCKET)
        tau = pose_time_s + self.dt * np.arange(m + 1)
        a_sent, _ = buffer.at(np.minimum(tau[:-1], time_s))
        _, d_wheel = buffer.at(tau - actuation_s)
        idx = np.arange(m)
        mask, values = np.zeros(len(x), dtype=bool), np.zeros(len(x))
        for i, v in (fresh or {}).items():
            mask[i], values[i] = True, v
        replace = (idx == before) & bool(fresh)
        x = np.array(
            self._run(x, d_wheel, a_sent, idx < total, replace, mask, values, *self._args())
        )
        if fresh and before >= m:  # the measurements' time is the scan's end: replace there
            x[mask] = values[mask]
        return x, total * self.dt


def initial_state(
    est: StateEstimate, cfg: Delay, predictor: DelayPredictor, buffer: CommandBuffer
) -> tuple[np.ndarray, float]:
    """The plan's initial state (7,) for the estimate ``est`` and the seconds predicted.

    ``predict``: the state at ``time_s + steering_delay_s`` (:meth:`DelayPredictor.predict`,
    with the estimate's fresh v_x and r when ``fresh_velocities``), its steering entry the
    angle last commanded; ``nth-command`` and ``none``: the estimate as it is. An empty
    ``buffer`` (the first step) starts from the estimate's commanded angle."""
    if len(buffer.t) == 0:
        buffer.clear(est.delta_cmd_rad)
    x0 = est.as_array()
    if cfg.mode != "predict":
        return x0, 0.0
    now = {}  # measured at time_s: taken there, not predicted from the pose
    if cfg.fresh_velocities:
        if est.vx_fresh:
            now[IVX] = est.vx_mps
        if est.yaw_rate_fresh:
            now[IR] = est.yaw_rate_radps
    x0, predicted_s = predictor.predict(
        x0, est.pose_time_s, est.time_s, cfg.steering_delay_s, buffer, now
    )
    x0[IDELTA] = est.delta_cmd_rad
    return x0, predicted_s


def plan_command(
    z: np.ndarray, w: np.ndarray, delta_cmd_rad: float, cfg: Delay, rate_hz: float
) -> tuple[float, float]:
    """(acceleration, steering rate) to send from the plan (z, w): its first input, or with
    ``nth-command`` (the thesis's work-around for the delay) input ``command_index`` and the
    rate that reaches that stage's angle from ``delta_cmd_rad`` in one period."""
    if cfg.mode != "nth-command":
        return float(w[0, IA]), float(w[0, IDD])
    k = cfg.command_index
    return float(w[k, IA]), (float(z[k + 1, IDELTA]) - delta_cmd_rad) * rate_hz
