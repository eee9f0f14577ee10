"""The centre line from every cone's offset to a rough one (:mod:`festgp.track.cone_map`,
step 4): each side's profile along the arc length with other passes and outliers dropped, the
centre between the two sides, a side's gap bridged with the lane width of the other."""

from __future__ import annotations

import numpy as np

from festgp.errors import TrackFileError
from festgp.track.cone_checks import _check_crossing, _check_sides
from festgp.track.cone_frame import (
    FRAME_SMOOTHING_M,
    OPEN_EXTEND_M,
    SAMPLE_M,
    _extend_open,
    _frame,
    _project_all,
    _resample,
)
from festgp.track.cone_gates import ORANGE

SIDE_GAP = 1.0
"""Farther than this many of its median cone spacings (in arc length) from a cone of one side,
that side is in a gap: the centre keeps the lane width from the other side."""


REFINE_ITERATIONS = 5
"""Projections of the cones on the centre line, each on the last one's result."""


def _running_median(s: np.ndarray, e: np.ndarray, period: float | None, half: int = 2):
    """Median of each observation's neighbours (``half`` each side, in s order)."""
    n = len(e)
    if n == 0:
        return e
    k = np.arange(-half, half + 1)
    idx = np.arange(n)[:, None] + k[None]
    idx = np.mod(idx, n) if period is not None else np.clip(idx, 0, n - 1)
    return np.median(e[idx], axis=1)


def _side_profile(s, e, orange, period: float | None, robust: bool = True):
    """Observations sorted by s, less: cones behind a nearer row (another pass), orange cones
    within 3 m of a blue or yellow one (a start gate beside the lane) and, when ``robust``,
    outliers against the running median."""
    order = np.argsort(s, kind="stable")
    s, e, orange = s[order], e[order], orange[order]
    drop = _behind_nearer(s, np.abs(e), period)
    if np.any(orange) and not np.all(orange):
        drop |= orange & (_gap(s, s[~orange], period) <= 3.0)
    s, e, order = s[~drop], e[~drop], order[~drop]
    if not robust:
        return s, e, order
    med = _running_median(s, e, period)
    keep = np.abs(e - med) <= np.maximum(0.7, 0.2 * np.abs(med))
    return s[keep], e[keep], order[keep]


def _behind_nearer(s, dist, period: float | None, ds: float = 3.0, gap: float = 1.0):
    """Observations with a nearer one (by ``gap``) within ``ds`` of arc length (mask)."""
    ss = s if period is None else np.concatenate([s - period, s, s + period])
    dd = dist if period is None else np.tile(dist, 3)
    lo = np.searchsorted(ss, s - ds)
    hi = np.searchsorted(ss, s + ds, side="right")
    return np.array([dd[a:b].min() < d - gap for a, b, d in zip(lo, hi, dist, strict=True)])


def _interp(s_q, s, e, period: float | None):
    if period is not None:
        s = np.concatenate([s - period, s, s + period])
        e = np.concatenate([e, e, e])
    return np.interp(s_q, s, e)


def _forward(mids: np.ndarray, normal: np.ndarray, closed: bool) -> np.ndarray:
    """Points whose step from the last kept point runs forward along the frame (mask)."""
    keep = np.ones(len(mids), dtype=bool)
    last = 0
    for i in range(1, len(mids)):
        t = np.array([normal[i, 1], -normal[i, 0]])
        if (mids[i] - mids[last]) @ t > 0.2 * SAMPLE_M:
            last = i
        else:
            keep[i] = False
    return keep


def _median_step(s, period: float | None) -> float:
    """Median arc-length spacing of sorted observations."""
    steps = np.diff(np.append(s, s[0] + period) if period is not None else s)
    return float(np.median(steps[steps > 0.3])) if np.any(steps > 0.3) else 1.0


def _gap(s_q, s, period: float | None):
    """Arc-length distance from each query to the nearest observation."""
    if period is not None:
        s = np.concatenate([s - period, s, s + period])
    j = np.clip(np.searchsorted(s, s_q), 1, len(s) - 1)
    return np.minimum(np.abs(s_q - s[j - 1]), np.abs(s[j] - s_q))


def _refine(xy, label, rough, closed, width_ref):
    """Centre points, boundaries and widths from every cone's offset to a rough centre line."""
    centre = rough
    for it in range(REFINE_ITERATIONS):
        proj = centre if closed else _extend_open(centre, OPEN_EXTEND_M)
        radius = max(1.25 * width_ref, 0.5 * width_ref + 1.5)
        idx, s, e, total = _project_all(xy, proj, closed, radius)
        period = total if closed else None
        inner = (label[idx] != ORANGE) | (np.abs(e) >= 0.35 * width_ref)  # orange in the lane: end
        sides = []
        for sign in (1.0, -1.0):
            sel = inner & (np.sign(e) == sign)
            orange = label[idx[sel]] == ORANGE
            ss, ee, order = _side_profile(s[sel], e[sel], orange, period, robust=it > 0)
            if len(ss) < 2:
                raise TrackFileError(
                    None,
                    f"too few cones on the {'left' if sign > 0 else 'right'} of the path"
                    " through the cones",
                    "cones_left, cones_right",
                )
            sides.append((ss, ee, idx[sel][order]))
        (sl, el, il), (sr, er, ir) = sides
        if closed:
            s_grid = np.arange(int(np.ceil(total / SAMPLE_M))) * (total / np.ceil(total / SAMPLE_M))
        else:
            lo, hi = min(sl[0], sr[0]), max(sl[-1], sr[-1])
            s_grid = np.linspace(lo, hi, max(4, int(np.ceil((hi - lo) / SAMPLE_M)) + 1))
        cum, tot_p, _, normal = _frame(proj, closed)
        xp = np.append(cum, tot_p) if closed else cum
        base = np.column_stack(
            [np.interp(s_grid, xp, np.append(c, c[0]) if closed else c) for c in proj.T]
        )
        nrm = np.column_stack(
            [np.interp(s_grid, xp, np.append(c, c[0]) if closed else c) for c in normal.T]
        )
        nrm /= np.maximum(np.hypot(*nrm.T), 1e-12)[:, None]
        e_l, gap_l = _interp(s_grid, sl, el, period), _gap(s_grid, sl, period)
        e_r, gap_r = _interp(s_grid, sr, er, period), _gap(s_grid, sr, period)
        rel_l = gap_l / _median_step(sl, period)
        rel_r = gap_r / _median_step(sr, period)
        both = (rel_l <= SIDE_GAP) & (rel_r <= SIDE_GAP)
        e_c = 0.5 * (e_l + e_r)
        if np.any(both) and not np.all(both):  # one side in a gap: keep the lane width
            width = _interp(s_grid, s_grid[both], (e_l - e_r)[both], period)
            one = np.where(rel_l < rel_r, e_l - 0.5 * width, e_r + 0.5 * width)
            e_c = np.where(both, e_c, one)
            e_l, e_r = (
                np.where(both, e_l, e_c + 0.5 * width),
                np.where(both, e_r, e_c - 0.5 * width),
            )
        mids = base + e_c[:, None] * nrm
        fwd = _forward(mids, nrm, closed)  # offsets inside a kink of the frame fold back
        mids, base, nrm, s_grid, e_l, e_r = (a[fwd] for a in (mids, base, nrm, s_grid, e_l, e_r))
        rel_l, rel_r = rel_l[fwd], rel_r[fwd]
        if it < REFINE_ITERATIONS - 1:
            centre = _resample(mids, closed, FRAME_SMOOTHING_M)
    _check_crossing(mids, closed)
    _check_sides(label, il, sl, ir, sr, proj, closed)
    used = np.zeros(len(xy), dtype=bool)
    used[il] = True
    used[ir] = True
    left = _fill_gaps(xy[il], sl, base + e_l[:, None] * nrm, s_grid, rel_l > SIDE_GAP)
    right = _fill_gaps(xy[ir], sr, base + e_r[:, None] * nrm, s_grid, rel_r > SIDE_GAP)
    return mids, left, right, e_l - e_r, used


def _fill_gaps(cones, s_cones, boundary, s_grid, gap):
    """A side's cones in driving order with the interpolated boundary filling its gaps."""
    s = np.concatenate([s_cones, s_grid[gap]])
    pts = np.vstack([cones, boundary[gap]])
    return pts[np.argsort(s, kind="stable")]
