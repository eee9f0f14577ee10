"""Inducing-point initialisation: k-means centroids or greedy conditional-variance selection.

* k-means (scipy.cluster.vq.kmeans2, k-means++ seeding with a fixed seed): centroids of the
  normalised training inputs, the usual default (e.g. GPflow examples, Hensman et al. 2013).
* Greedy variance: pivoted Cholesky of Kff, each step taking the training input with the largest
  conditional variance k(x, x) - Qff(x, x) (Burt, Rasmussen & van der Wilk 2020, JMLR, alg. 1;
  Fine & Scheinberg 2001); needs a kernel and picks actual data points.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.cluster.vq import kmeans2

from festgp.gp.kernel import SEKernel


def kmeans_inducing(x, m: int, seed: int = 0):
    """M k-means centroids of ``x`` (N, D); all rows when N <= M."""
    x = np.asarray(x, float)
    if len(x) <= m:
        return x.copy()
    with warnings.catch_warnings():
        # an empty cluster keeps its seed point; duplicate centroids are handled by the jitter
        warnings.simplefilter("ignore", UserWarning)
        centroids, _ = kmeans2(x, m, minit="++", rng=np.random.default_rng(seed))
    return centroids


def se_numpy(kernel: SEKernel, x1, x2):
    """k(X1, X2) with NumPy (one output's kernel)."""
    inv_l = np.exp(-np.asarray(kernel.log_lengthscales))
    a, b = x1 * inv_l, x2 * inv_l
    sq = np.sum(a * a, 1)[:, None] + np.sum(b * b, 1)[None, :] - 2.0 * a @ b.T
    return float(np.exp(kernel.log_signal_var)) * np.exp(-0.5 * np.maximum(sq, 0.0))


def greedy_variance_indices(x, m: int, kernel: SEKernel, seed: int = 0, tol: float = 1e-10):
    """Indices of up to M rows of ``x`` chosen by greedy conditional variance (pivoted Cholesky).

    Stops early once every remaining conditional variance is below ``tol`` s_f^2 (the chosen
    points already explain the rest), so fewer than M indices may come back.
    """
    x = np.asarray(x, float)
    n = len(x)
    sf2 = float(np.exp(kernel.log_signal_var))
    m = min(m, n)
    resid = np.full(n, sf2)
    rows = np.zeros((m, n))
    chosen = [int(np.random.default_rng(seed).integers(n))]
    for j in range(m):
        i = chosen[-1]
        k_i = se_numpy(kernel, x[i : i + 1], x)[0]
        e = (k_i - rows[:j].T @ rows[:j, i]) / np.sqrt(max(resid[i], 1e-300))
        rows[j] = e
        resid = np.maximum(resid - e * e, 0.0)
        resid[chosen] = -1.0
        if j + 1 == m:
            break
        nxt = int(np.argmax(resid))
        if resid[nxt] <= tol * sf2:
            break
        chosen.append(nxt)
    return np.asarray(chosen)


def greedy_inducing(x, m: int, kernel: SEKernel, seed: int = 0):
    """Greedy-variance inducing inputs (copies of rows of ``x``)."""
    x = np.asarray(x, float)
    return x[greedy_variance_indices(x, m, kernel, seed)].copy()
