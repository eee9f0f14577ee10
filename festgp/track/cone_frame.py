"""The centre polyline the cones are read against (:mod:`festgp.track.cone_map`): arc length
and normals, every local projection of the cones on it, resampling and smoothing, open ends
extended, and a place on it named as (s, x, y)."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from festgp.track.polyline import polyline_arc

OPEN_EXTEND_M = 15.0
"""Open ends: the rough line is extended this far straight to find cones beyond them (m)."""


ROUGH_SMOOTHING_M = 3.0
FRAME_SMOOTHING_M = 1.5
"""Gaussian smoothing (m) of the walk's midpoints and of each refined centre line, the
frame the cones are projected on (the returned points are not smoothed)."""


SAMPLE_M = 1.0
"""Arc-length spacing of the centre points returned (m)."""


def _frame(centre: np.ndarray, closed: bool):
    """Arc length, unit tangents and left normals of a polyline's vertices."""
    cum, total = polyline_arc(centre, closed)
    if closed:
        t = np.roll(centre, -1, axis=0) - np.roll(centre, 1, axis=0)
    else:
        t = np.gradient(centre, axis=0)
    t /= np.maximum(np.hypot(*t.T), 1e-12)[:, None]
    return cum, total, t, np.column_stack([-t[:, 1], t[:, 0]])


def _project_all(points: np.ndarray, centre: np.ndarray, closed: bool, radius: float):
    """Every local projection of each point on the centre polyline: (point index, s, e).

    The centre samples within ``radius`` of a point are split into runs of consecutive
    indices; each run gives one projection (its nearest segment), so a cone beside two passes
    of the track is seen from both.
    """
    cum, total, _, _ = _frame(centre, closed)
    n = len(centre)
    a = centre if closed else centre[:-1]
    d = (np.roll(centre, -1, axis=0) if closed else centre[1:]) - a
    l2 = np.maximum(np.sum(d * d, axis=1), 1e-12)
    n_seg = len(a)
    tree = cKDTree(centre)
    out_i, out_s, out_e = [], [], []
    for i, near in enumerate(tree.query_ball_point(points, radius)):
        if not near:
            continue
        near = np.sort(np.asarray(near, dtype=int))
        splits = np.flatnonzero(np.diff(near) > 1) + 1
        runs = np.split(near, splits)
        if closed and len(runs) > 1 and runs[0][0] == 0 and runs[-1][-1] == n - 1:
            runs = [np.concatenate([runs[-1], runs[0]]), *runs[1:-1]]
        q = points[i]
        for run in runs:
            segs = np.unique(np.concatenate([run - 1, run]))
            segs = np.mod(segs, n_seg) if closed else segs[(segs >= 0) & (segs < n_seg)]
            t = np.clip(np.sum((q - a[segs]) * d[segs], axis=1) / l2[segs], 0.0, 1.0)
            foot = a[segs] + t[:, None] * d[segs]
            k = int(np.argmin(np.sum((q - foot) ** 2, axis=1)))
            seg, tk = segs[k], t[k]
            if not closed and ((seg == 0 and tk <= 0.0) or (seg == n_seg - 1 and tk >= 1.0)):
                continue  # beside neither end's extension
            r = q - foot[k]
            e = (d[seg, 0] * r[1] - d[seg, 1] * r[0]) / np.sqrt(l2[seg])
            s = cum[seg] + tk * np.sqrt(l2[seg])
            out_i.append(i)
            out_s.append(s % total if closed else s)
            out_e.append(e)
    return np.array(out_i, dtype=int), np.array(out_s), np.array(out_e), total


def _extend_open(centre: np.ndarray, length_m: float) -> np.ndarray:
    """An open polyline extended straight by ``length_m`` at both ends."""
    t0 = centre[1] - centre[0]
    t1 = centre[-1] - centre[-2]
    t0 /= max(np.hypot(*t0), 1e-12)
    t1 /= max(np.hypot(*t1), 1e-12)
    steps = np.arange(1, int(np.ceil(length_m / SAMPLE_M)) + 1) * SAMPLE_M
    head = centre[0] - steps[::-1, None] * t0
    tail = centre[-1] + steps[:, None] * t1
    return np.vstack([head, centre, tail])


def _resample(points: np.ndarray, closed: bool, smoothing_m: float) -> np.ndarray:
    """Points resampled every SAMPLE_M of arc length and Gaussian-smoothed over ``smoothing_m``."""
    pts = np.asarray(points, dtype=float)
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    pts = pts[keep]
    ext = np.vstack([pts, pts[:1]]) if closed else pts
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ext, axis=0).T))])
    n = max(4, int(np.ceil(cum[-1] / SAMPLE_M)))
    s = np.arange(n) * cum[-1] / n if closed else np.linspace(0.0, cum[-1], n + 1)
    out = np.column_stack([np.interp(s, cum, c) for c in ext.T])
    sigma = smoothing_m / (cum[-1] / n)
    return gaussian_filter1d(out, sigma, axis=0, mode="wrap" if closed else "nearest")


def _place(centre, s, closed) -> str:
    cum, total, _, _ = _frame(centre, closed)
    x = np.interp(s, np.append(cum, total) if closed else cum,
                  np.append(centre[:, 0], centre[0, 0]) if closed else centre[:, 0])  # fmt: skip
    y = np.interp(s, np.append(cum, total) if closed else cum,
                  np.append(centre[:, 1], centre[0, 1]) if closed else centre[:, 1])  # fmt: skip
    return f"s = {s:.1f} m, (x, y) = ({x:.1f}, {y:.1f}) m"
