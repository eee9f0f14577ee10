"""Fixed-step integrators with substeps, and a scanned rollout.

``discretize(f, method, dt, substeps)`` turns a continuous model ``f(x, u, params, ops)`` into a
discrete step ``step(x, u, params) -> x_next`` holding ``u`` constant over ``dt`` (zero-order hold).
The method is chosen at trace time from a static string, never from state values. The substeps
run through ``ops.repeat``: with JAX a ``lax.fori_loop`` (one traced body: compile time does not
grow with their count), with CasADi unrolled into one expression.
"""

from __future__ import annotations

from collections.abc import Callable

import jax

from festgp.physics.ops import JAX, Ops

Model = Callable  # f(x, u, params, ops) -> x_dot


def euler_step(f: Model, x, u, params, dt: float, ops: Ops = JAX):
    """Explicit Euler: x + dt f(x, u)."""
    return x + dt * f(x, u, params, ops)


def rk4_step(f: Model, x, u, params, dt: float, ops: Ops = JAX):
    """Classical 4th-order Runge-Kutta (thesis 4.6: removes the yaw-rate oscillation of Euler)."""
    k1 = f(x, u, params, ops)
    k2 = f(x + 0.5 * dt * k1, u, params, ops)
    k3 = f(x + 0.5 * dt * k2, u, params, ops)
    k4 = f(x + dt * k3, u, params, ops)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


METHODS = {"euler": euler_step, "rk4": rk4_step}


def discretize(f: Model, method: str = "rk4", dt: float = 0.05, substeps: int = 1):
    """Discrete-time step of ``f`` over ``dt`` with ``substeps`` equal substeps."""
    if method not in METHODS:
        raise ValueError(f"unknown integrator {method!r}; use one of {sorted(METHODS)}")
    if substeps < 1 or dt <= 0:
        raise ValueError(f"need dt > 0 and substeps >= 1, got dt={dt}, substeps={substeps}")
    one = METHODS[method]
    h = dt / substeps

    def step(x, u, params, ops: Ops = JAX):
        return ops.repeat(lambda z: one(f, z, u, params, h, ops), substeps, x)

    step.__doc__ = f"{method} step of {getattr(f, '__name__', 'model')}: dt={dt}, {substeps} sub."
    return step


def rollout(step: Callable, x0, us, params):
    """States x_0..x_N (shape (N+1, nx)) from inputs u_0..u_{N-1} (shape (N, nu)), by lax.scan."""

    def body(x, u):
        x_next = step(x, u, params)
        return x_next, x_next

    _, xs = jax.lax.scan(body, x0, us)
    return jax.numpy.concatenate([x0[None], xs], axis=0)


def forced_rollout(step: Callable, x0, us, params, *, index=None, forced=None, output=None):
    """A rollout under logged (forced) inputs, by lax.scan: outputs y_0..y_N, shape (N+1, ...).

    Before step k the state component ``index`` is set to the logged value ``forced[k]`` (shape
    (N,)): a state the model would integrate, such as the steering angle, held to what was
    measured or commanded; then x_{k+1} = step(x_k, u_k, params) with u_k = ``us[k]``.
    ``output(x)`` is what is kept of each state (default: the state). With ``index`` None this is
    :func:`rollout`. Vectorise over rollouts with ``jax.vmap``.
    """
    keep = (lambda x: x) if output is None else output

    def body(x, inp):
        u, value = inp
        if index is not None:
            x = x.at[index].set(value)
        x_next = step(x, u, params)
        return x_next, keep(x_next)

    _, ys = jax.lax.scan(body, x0, (us, None if index is None else forced))
    return jax.numpy.concatenate([keep(x0)[None], ys], axis=0)
