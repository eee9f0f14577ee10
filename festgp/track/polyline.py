"""Polyline helpers: merging near points, arc length, nearest points, signed offsets, crossings,
and the smoothing spline that resamples points uniformly in arc length.

Pure numpy/scipy; SI units; lateral offsets positive to the left of a polyline's direction.
"""

from __future__ import annotations

import numpy as np
from scipy import interpolate as si
from scipy.spatial import cKDTree

MIN_CENTRE_POINTS = 4
"""Fewest points of a centre line (a cubic spline needs four)."""

CROSSING_TOL_M = 1e-6
"""Distance from a segment's line below which an end point counts as touching, not crossing (m)."""


def dedupe(points: np.ndarray, min_sep: float, closed: bool = False) -> np.ndarray:
    """Merge (average) runs of consecutive points closer than ``min_sep``."""
    if len(points) == 0:
        return points
    groups = [[points[0]]]
    for p in points[1:]:
        if np.hypot(*(p - np.mean(groups[-1], axis=0))) < min_sep:
            groups[-1].append(p)
        else:
            groups.append([p])
    out = np.array([np.mean(g, axis=0) for g in groups])
    if closed and len(out) > 2 and np.hypot(*(out[0] - out[-1])) < min_sep:
        out = np.vstack([(out[0] + out[-1]) / 2.0, out[1:-1]])
    return out


def step_lengths(poly: np.ndarray) -> np.ndarray:
    """Lengths of the segments between consecutive vertices (open polyline)."""
    return np.hypot(*np.diff(poly, axis=0).T)


def polyline_arc(poly: np.ndarray, closed: bool) -> tuple[np.ndarray, float]:
    """Arc length at each vertex and total length (closed: including the closing segment)."""
    seg = np.hypot(*np.diff(poly, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1] + (np.hypot(*(poly[0] - poly[-1])) if closed else 0.0)
    return cum, float(total)


def nearest_on_polyline(q: np.ndarray, poly: np.ndarray, closed: bool, chunk: int = 2048):
    """Nearest points of a polyline to ``q`` (M, 2): feet (M, 2), arc positions, distances."""
    a = poly if closed else poly[:-1]
    d = (np.roll(poly, -1, axis=0) if closed else poly[1:]) - a
    l2 = np.maximum(np.sum(d * d, axis=1), 1e-12)
    cum = np.concatenate([[0.0], np.cumsum(np.sqrt(l2))])
    feet, arcs, dists = [], [], []
    for i in range(0, len(q), chunk):
        qq = q[i : i + chunk]
        t = np.clip(np.einsum("msk,sk->ms", qq[:, None, :] - a[None], d) / l2, 0.0, 1.0)
        foot = a[None] + t[..., None] * d[None]
        dist2 = np.sum((qq[:, None, :] - foot) ** 2, axis=-1)
        j = np.argmin(dist2, axis=1)
        rows = np.arange(len(qq))
        feet.append(foot[rows, j])
        arcs.append(cum[j] + t[rows, j] * np.sqrt(l2[j]))
        dists.append(np.sqrt(dist2[rows, j]))
    return np.concatenate(feet), np.concatenate(arcs), np.concatenate(dists)


def signed_offsets(q: np.ndarray, poly: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Arc position along ``poly`` and signed lateral offset (left positive) of points ``q``.

    The offset is the component normal to the nearest segment (beyond an open end: normal to the
    end segment).
    """
    feet, arcs, _ = nearest_on_polyline(q, poly, closed)
    cum, total = polyline_arc(poly, closed)
    ext = np.vstack([poly, poly[:1]]) if closed else poly
    cum_ext = np.append(cum, total) if closed else cum
    j = np.clip(np.searchsorted(cum_ext, arcs, side="right") - 1, 0, len(ext) - 2)
    tangent = ext[j + 1] - ext[j]
    tangent /= np.maximum(np.hypot(*tangent.T), 1e-12)[:, None]
    r = q - feet
    cross = tangent[:, 0] * r[:, 1] - tangent[:, 1] * r[:, 0]
    return arcs, cross


def find_crossings(polylines: list[tuple[np.ndarray, bool]], tol: float = CROSSING_TOL_M):
    """Proper crossings among polylines: list of (poly i, poly j, segment i, segment j).

    Candidate pairs come from a k-d tree on segment midpoints (two segments can only cross when
    their midpoints are within the longer segment length); the test is the orientation test
    (signed distances of each segment's ends from the other's line differ in sign by more than
    ``tol``). Touching and collinear overlaps are not counted; neighbouring segments are skipped.
    """
    starts, vecs, owner, index, counts = [], [], [], [], []
    for k, (poly, closed) in enumerate(polylines):
        poly = np.asarray(poly, dtype=float)
        a = poly if closed else poly[:-1]
        b = np.roll(poly, -1, axis=0) if closed else poly[1:]
        starts.append(a)
        vecs.append(b - a)
        owner.append(np.full(len(a), k))
        index.append(np.arange(len(a)))
        counts.append((len(a), closed))
    a = np.concatenate(starts)
    d = np.concatenate(vecs)
    owner = np.concatenate(owner)
    index = np.concatenate(index)
    if len(a) < 2:
        return []
    seg_len = np.hypot(d[:, 0], d[:, 1])
    pairs = cKDTree(a + d / 2.0).query_pairs(float(seg_len.max()) + tol, output_type="ndarray")
    if len(pairs) == 0:
        return []
    i, j = pairs[:, 0], pairs[:, 1]
    same = owner[i] == owner[j]
    gap = np.abs(index[i] - index[j])
    n_own = np.array([c[0] for c in counts])[owner[i]]
    closed_own = np.array([c[1] for c in counts])[owner[i]]
    adjacent = same & ((gap <= 1) | (closed_own & (gap == n_own - 1)))
    i, j = i[~adjacent], j[~adjacent]
    hit = _segments_cross(a[i], d[i], a[j], d[j], tol)
    i, j = i[hit], j[hit]
    return [
        (int(owner[p]), int(owner[q]), int(index[p]), int(index[q]))
        for p, q in zip(i, j, strict=True)
    ]


def _segments_cross(a, da, c, dc, tol: float) -> np.ndarray:
    """Vectorized proper-crossing test of segments a + t da and c + u dc."""

    def side(p, dp, q):
        length = np.maximum(np.hypot(dp[:, 0], dp[:, 1]), 1e-12)
        return (dp[:, 0] * (q[:, 1] - p[:, 1]) - dp[:, 1] * (q[:, 0] - p[:, 0])) / length

    s1, s2 = side(a, da, c), side(a, da, c + dc)
    s3, s4 = side(c, dc, a), side(c, dc, a + da)
    return (((s1 > tol) & (s2 < -tol)) | ((s1 < -tol) & (s2 > tol))) & (
        ((s3 > tol) & (s4 < -tol)) | ((s3 < -tol) & (s4 > tol))
    )


def heading_curvature(d1: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unwrapped heading and curvature kappa = (x'y'' - y'x'') / |r'|^3 from (N, 2) derivatives."""
    psi = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(
        np.sum(d1 * d1, axis=1), 1e-12
    ) ** 1.5
    return psi, kappa


def derive_from_points(centre: np.ndarray, closed: bool):
    """Arc length, length, heading and curvature of (nearly uniform) points via a cubic spline."""
    n = len(centre)
    if n < 2:
        return np.zeros(n), 0.0, np.zeros(n), np.zeros(n)
    cum, total = polyline_arc(centre, closed)
    if n < MIN_CENTRE_POINTS:
        d = np.diff(centre, axis=0)
        psi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        return cum, total, np.append(psi, psi[-1]), np.zeros(n)
    if closed:
        spl = si.CubicSpline(
            np.append(cum, total), np.vstack([centre, centre[:1]]), bc_type="periodic"
        )
    else:
        spl = si.CubicSpline(cum, centre, bc_type="natural")
    psi, kappa = heading_curvature(spl(cum, 1), spl(cum, 2))
    return cum, total, psi, kappa


def smoothing_splines(u: np.ndarray, pts: np.ndarray, period: float | None, bandwidth_m: float):
    """Cubic penalized smoothing splines x(u), y(u); periodic ones by fitting three laps.

    Penalty lam * integral(f''^2) with lam = bandwidth^4 * (points per metre), so that the
    equivalent kernel has about ``bandwidth_m`` half-width (Silverman 1984, Ann. Statist. 12).
    """
    if period is not None:
        u = np.concatenate([u - period, u, u + period])
        pts = np.vstack([pts, pts, pts])
    if len(u) < 5 or bandwidth_m <= 0.0:
        k = min(3, len(u) - 1)
        return [si.make_interp_spline(u, pts[:, i], k=k) for i in (0, 1)]
    lam = bandwidth_m**4 * (len(u) - 1) / (u[-1] - u[0])
    return [si.make_smoothing_spline(u, pts[:, i], lam=lam) for i in (0, 1)]


def fit_resample(points, closed, spacing_m, smoothing_m, values):
    """Smoothing spline of ``points`` (chord-length parameter), resampled uniformly in arc length.

    Heading and curvature come from the spline's analytic derivatives
    (:func:`heading_curvature`). ``values`` (one per input point) are interpolated along the
    spline parameter. Returns centre (N, 2), psi, kappa, length and the resampled values.
    """
    pts = np.asarray(points, dtype=float)
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    if closed and np.hypot(*(pts[-1] - pts[0])) <= 1e-6:
        keep[-1] = False
    pts = pts[keep]
    values = [np.asarray(v, dtype=float)[keep] for v in values]
    u, period = polyline_arc(pts, closed)
    spl = smoothing_splines(u, pts, period if closed else None, smoothing_m)
    u_end = period if closed else u[-1]
    uu = np.linspace(0.0, u_end, max(4000, 20 * len(pts)))
    dense = np.column_stack([f(uu) for f in spl])
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    length = float(arc[-1])
    if closed:
        n = max(MIN_CENTRE_POINTS, round(length / spacing_m))
        targets = np.arange(n) * (length / n)
    else:
        n = max(MIN_CENTRE_POINTS, round(length / spacing_m) + 1)
        targets = np.linspace(0.0, length, n)
    ut = np.interp(targets, arc, uu)
    centre = np.column_stack([f(ut) for f in spl])
    d1 = np.column_stack([f(ut, 1) for f in spl])
    d2 = np.column_stack([f(ut, 2) for f in spl])
    psi, kappa = heading_curvature(d1, d2)
    if closed:
        out_values = [np.interp(ut, np.append(u, period), np.append(v, v[0])) for v in values]
    else:
        out_values = [np.interp(ut, u, v) for v in values]
    return centre, psi, kappa, length, out_values
