"""Minimum-curvature racing line inside a track's boundaries.

The line is the centre line shifted along its normals, r_i = c_i + alpha_i n_i, with alpha_i
inside [-(w_right_i - margin), w_left_i - margin]. It minimises the squared second differences
of its points, sum_i |r_{i+1} - 2 r_i + r_{i-1}|^2, which is quadratic in alpha, so the line
is a box-constrained least-squares problem (a sparse QP). A second difference is kappa_i ds_i^2,
so the objective weighs curvature and, through the spacing ds_i, length: on a ring of constant
curvature the line is the inner circle (shorter), around a corner it cuts the apex (less
curved). Minimum-time lines lie between the shortest and the least-curved ones (Braghin,
Cheli, Melzi and Sabbioni, "Race driver model", Computers & Structures 86, 2008, blend the two;
Heilmeier et al., "Minimum curvature trajectory planning and control for an autonomous race
car", Vehicle System Dynamics 58, 2020, solve a curvature QP of the same kind).

The result is a :class:`Track` whose centre is the racing line and whose widths are the
distances from it to the original boundaries measured along the original normals (w_left -
alpha, w_right + alpha). Along the racing line's own normals the boundaries are at least that
far (a normal tilted by theta meets them at (w - alpha) / cos theta), so the widths are
conservative. The cones stay those of the track.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter1d

from festgp.track.geometry import Track


def _second_difference(n: int, closed: bool) -> sparse.csr_matrix:
    """(n or n-2, n) operator of x_{i-1} - 2 x_i + x_{i+1} (cyclic for a closed line)."""
    if closed:
        i = np.arange(n)
        rows = np.concatenate([i, i, i])
        cols = np.concatenate([(i - 1) % n, i, (i + 1) % n])
        vals = np.concatenate([np.ones(n), -2.0 * np.ones(n), np.ones(n)])
        return sparse.csr_matrix((vals, (rows, cols)), shape=(n, n))
    i = np.arange(1, n - 1)
    rows = np.concatenate([i - 1, i - 1, i - 1])
    cols = np.concatenate([i - 1, i, i + 1])
    vals = np.concatenate([np.ones(n - 2), -2.0 * np.ones(n - 2), np.ones(n - 2)])
    return sparse.csr_matrix((vals, (rows, cols)), shape=(n - 2, n))


CORNER_SMOOTHING_M = 10.0
"""Gaussian bandwidth (m) of the centre-line curvature that tells a corner's inside."""
CORNER_KAPPA = 0.01
"""|smoothed curvature| (1/m) above which a sample belongs to a corner (R < 100 m)."""


def _smoothed(values: np.ndarray, spacing_m: float, sigma_m: float, closed: bool) -> np.ndarray:
    return gaussian_filter1d(values, sigma_m / spacing_m, mode="wrap" if closed else "nearest")


def side_margins(track: Track, margin_m: float, outside_margin_m: float | None = None):
    """(left, right) margins (m) per sample: ``margin_m`` on a corner's inside, the larger
    ``outside_margin_m`` (default: the same) on its outside and on both sides of a straight.
    The corners are where the centre line's curvature, smoothed over CORNER_SMOOTHING_M,
    exceeds CORNER_KAPPA; that takes the exit that follows a corner in too."""
    out = margin_m if outside_margin_m is None else outside_margin_m
    for name, m in (("margin_m", margin_m), ("outside_margin_m", out)):
        if not np.isfinite(m) or m < 0.0:
            raise ValueError(f"{name} must be finite and >= 0, got {m}")
    k = _smoothed(np.asarray(track.kappa, float), track.spacing, CORNER_SMOOTHING_M, track.closed)
    left = np.where(k > CORNER_KAPPA, margin_m, out)
    right = np.where(k < -CORNER_KAPPA, margin_m, out)
    return left, right


def min_curvature_offsets(
    track: Track, margin_m: float, iterations: int = 3, outside_margin_m: float | None = None
) -> np.ndarray:
    """Lateral offsets alpha_i (m, left positive) of the minimum-curvature line, (n,).

    ``margin_m``: the least distance from the line to either boundary; ``outside_margin_m``
    (if given) the least distance to a corner's outer boundary (:func:`side_margins`): a car
    that runs wide at the exit has that much more room. Where the track is narrower than
    the two margins the line keeps to the middle of what is left. An open track's line starts
    and ends on the centre line (the car enters and leaves there).

    Each iteration after the first weights stage i by (ds / ds_i)^2, ds_i the previous line's
    spacing there, which takes that line's ds_i^2 out of the stage's second difference: where
    the line runs on the outside (longer stages) its curvature counts as much as on the inside
    (constant weights change nothing: a ring's line stays the inner circle).
    """
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    m_left, m_right = side_margins(track, margin_m, outside_margin_m)
    import piqp  # lazy: optional dependency, the MPC's QP solver (extra "mpc")

    n = track.n
    hi = np.asarray(track.width_left, float) - m_left
    lo = -(np.asarray(track.width_right, float) - m_right)
    narrow = lo >= hi
    mid = 0.5 * (lo + hi)
    lo = np.where(narrow, mid - 1e-9, lo)
    hi = np.where(narrow, mid + 1e-9, hi)
    if not track.closed:
        lo[[0, -1]], hi[[0, -1]] = -1e-9, 1e-9
    d2 = _second_difference(n, track.closed)
    nrm = track.normal
    c = np.asarray(track.centre, float)
    alpha = np.zeros(n)
    for it in range(iterations):
        weights = np.ones(d2.shape[0])
        if it > 0:
            r = c + alpha[:, None] * nrm
            loop = np.vstack([r, r[:1]]) if track.closed else r
            ds = np.linalg.norm(np.diff(loop, axis=0), axis=1)
            ds_i = 0.5 * (ds + np.roll(ds, 1)) if track.closed else 0.5 * (ds[1:] + ds[:-1])
            weights = (track.spacing / np.maximum(ds_i, 1e-6)) ** 2
        wd2 = sparse.diags(weights) @ d2
        a = sparse.vstack([wd2 @ sparse.diags(nrm[:, 0]), wd2 @ sparse.diags(nrm[:, 1])]).tocsc()
        b = -np.concatenate([wd2 @ c[:, 0], wd2 @ c[:, 1]])
        # min |A alpha - b|^2 on the box, a sparse QP whose Hessian (a fourth difference) is
        # ill-conditioned on long tracks; an interior-point method (PIQP, the MPC's QP solver)
        # converges in few iterations where first-order ADMM (OSQP) needs very many.
        solver = piqp.SparseSolver()
        solver.settings.eps_abs = solver.settings.eps_rel = 1e-9
        solver.settings.max_iter = 200
        solver.setup((a.T @ a).tocsc(), -(a.T @ b), None, None, None, None, None, lo, hi)
        status = solver.solve()
        x = np.array(solver.result.x)
        if status != piqp.Status.PIQP_SOLVED or not np.all(np.isfinite(x)):
            raise RuntimeError(f"minimum-curvature line: PIQP did not solve ({status})")
        alpha = np.clip(x, lo, hi)
    return alpha


def racing_line(track: Track, margin_m: float, outside_margin_m: float | None = None) -> Track:
    """The track re-centred on its minimum-curvature line (see the module docstring).

    Raises ValueError for a layout whose centre line crosses itself by design (skidpad: its
    lanes are the path), and TrackFileError if the re-centred track fails the track checks.
    """
    if track.self_crossing:
        raise ValueError(f"{track.name}: no racing line on a self-crossing layout (skidpad)")
    alpha = min_curvature_offsets(track, margin_m, outside_margin_m=outside_margin_m)
    pts = np.asarray(track.centre, float) + alpha[:, None] * track.normal
    wl = np.asarray(track.width_left, float) - alpha
    wr = np.asarray(track.width_right, float) + alpha
    return Track.from_centre(
        f"{track.name} (racing line)",
        pts,
        wl,
        wr,
        track.closed,
        cones_left=track.cones_left,
        cones_right=track.cones_right,
        cones_orange=track.cones_orange,
        start_pose=track.start_pose if track.closed else None,
        spacing_m=track.spacing,
    )
