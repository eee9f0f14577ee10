"""Timings of the GP predictor and the online update (run by hand; not part of the tests).

.venv/bin/python bench/gp_bench.py [--inducing 50] [--points 40]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from festgp.gp.features import DEFAULT_FEATURES, Normalization
from festgp.gp.kernel import SEKernel
from festgp.gp.online import OnlineConfig, observe, seed_dictionary, update
from festgp.gp.predictor import (
    Predictor,
    build_predictor,
    mean_and_jacobian,
    mean_var_and_jacobians,
    predict,
)
from festgp.gp.sgpr import SGPRParams


def synthetic_predictor(n_inducing: int = 50, n_data: int = 300, seed: int = 0) -> Predictor:
    """A predictor on the default feature set from random (normalised) data, no training."""
    rng = np.random.default_rng(seed)
    d, p = DEFAULT_FEATURES.n_inputs, DEFAULT_FEATURES.n_outputs
    x = rng.standard_normal((n_data, d))
    y = np.column_stack([np.sin(x[:, 0]) * x[:, 2], np.cos(x[:, 1]) + 0.3 * x[:, 3]])
    params = SGPRParams(
        kernel=SEKernel(jnp.full((p, d), np.log(1.5)), jnp.zeros(p)),
        log_noise_var=jnp.full(p, np.log(0.01)),
        inducing=jnp.asarray(rng.standard_normal((p, n_inducing, d))),
    )
    norm = Normalization.fit(x, y)
    return build_predictor(params, norm, DEFAULT_FEATURES, x, y)


def _time(fn, *args, repeats: int) -> dict:
    jax.block_until_ready(fn(*args))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        samples.append(time.perf_counter() - t0)
    s = np.asarray(samples) * 1e3
    return {"median_ms": float(np.median(s)), "p90_ms": float(np.percentile(s, 90))}


def bench_predictor(n_inducing: int = 50, n_points: int = 40, repeats: int = 300) -> dict:
    """Wall time (ms) of mean + variance, mean + Jacobian, and mean, variance and both
    Jacobians over ``n_points`` feature vectors at ``n_inducing`` inducing points (2 outputs)."""
    pred = synthetic_predictor(n_inducing)
    x = jnp.asarray(np.random.default_rng(1).standard_normal((n_points, pred.features.n_inputs)))
    return {
        "n_inducing": n_inducing,
        "n_points": n_points,
        "mean_var": _time(predict, pred, x, repeats=repeats),
        "mean_jacobian": _time(mean_and_jacobian, pred, x, repeats=repeats),
        "mean_var_jacobians": _time(mean_var_and_jacobians, pred, x, repeats=repeats),
    }


def bench_online_update(capacity: int = 300, n_inducing: int = 50, repeats: int = 20) -> dict:
    """Wall time (ms) of :func:`festgp.gp.online.update` on a full dictionary, and of
    :func:`festgp.gp.online.observe` per observed point (batches of 64)."""
    rng = np.random.default_rng(2)
    pred = synthetic_predictor(n_inducing)
    d = pred.features.n_inputs
    x = rng.standard_normal((2 * capacity, d))
    y = np.column_stack([np.sin(x[:, 0]), np.cos(x[:, 1])])
    dic = seed_dictionary(pred, x, y, OnlineConfig(capacity=capacity), n_seed=capacity)
    result = {"capacity": capacity, "n_inducing": n_inducing, "size": dic.size}
    result["update"] = _time(lambda: update(dic, pred).alpha, repeats=repeats)
    xs = rng.standard_normal((64, d))
    ys = np.column_stack([np.sin(xs[:, 0]), np.cos(xs[:, 1])])
    obs = _time(lambda: observe(dic, pred, xs, ys).x, repeats=repeats)
    result["observe_per_point_ms"] = obs["median_ms"] / 64
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inducing", type=int, default=50, help="inducing points per output")
    ap.add_argument("--points", type=int, default=40, help="feature vectors per call")
    ap.add_argument("--capacity", type=int, default=300, help="online dictionary size")
    a = ap.parse_args()
    out = {
        "predictor": bench_predictor(a.inducing, a.points),
        "online_update": bench_online_update(a.capacity, a.inducing),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
