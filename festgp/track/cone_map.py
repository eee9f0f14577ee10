"""Centre line and boundaries from an unordered map of coloured cones, as FS path planners do it.

1. Cones closer than ``MERGE_M`` are one cone (duplicates of a SLAM map); a blue or yellow cone
   whose two row neighbours (:func:`correct_colours`) both have the other colour takes it.
2. Delaunay triangulation of all cones. Its edges ``GATE_MIN_M`` to ``GATE_MAX_M`` long are the
   *gates*, their midpoints the candidate centre points (Kabzan et al. 2020, "AMZ Driverless",
   J. Field Robotics 37, sec. 5); blue-blue and yellow-yellow edges are *walls* (a cone row),
   gates only as a last resort; orange cones pair with either side.
3. A walk over the gate midpoints from the start pose (or the most consistent blue-yellow gate):
   each step picks the next midpoint ahead by a cost of heading change, gate orientation (a gate
   lies across the lane), width change, distance and walls crossed, looking one step further
   before it commits. It closes when it comes back past its start, else it ends where no gate
   lies ahead, and open layouts are walked backwards from the start too. The heading limit and
   the walls keep it from cutting across a single row of cones between two passes.
4. The walk is a rough centre line; every cone is projected on it (a cone beside two passes is
   seen by both), its side is its lateral offset's sign (so a misclassified colour does no
   harm), a cone behind a nearer one of the same side (another pass) and outliers against the
   side's running median are dropped, and the centre is the middle of the two sides' offsets
   interpolated along the arc length; where one side has a gap, the lane width is carried
   across it from the other side. Projected again on the result, ``REFINE_ITERATIONS`` times.
5. Impossible maps raise :class:`~festgp.errors.TrackFileError` naming the place (s, x, y):
   a self-crossing centre line, a run of ``SWAP_RUN`` or more cones on the wrong side (blue on
   the right of the driving direction: swapped colours, or a figure-8 read as a pinched loop),
   a lane narrower than ``min_width_m``, or a walk that leaves a quarter of the cones beside no
   lane.

Conventions: SI units, radians; blue cones on the left of the driving direction, yellow on the
right; orange and big-orange cones (start gate, stopping zone) may be on either side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import Delaunay, QhullError, cKDTree

from festgp.errors import TrackFileError
from festgp.track.polyline import find_crossings, polyline_arc

BLUE, YELLOW, ORANGE = 0, 1, 2
"""Cone colour labels."""

MERGE_M = 0.3
"""Cones closer than this are one cone (m)."""
GATE_MIN_M = 1.0
GATE_MAX_M = 9.0
"""Gate (cone pair across the lane) length range (m)."""
STEP_MAX_M = 14.0
"""Farthest next gate midpoint of one walk step (m): three missing cones at 4-5 m spacing."""
STEP_MAX_ANGLE = np.radians(65.0)
GATE_MAX_ANGLE = np.radians(65.0)
"""Largest angle of a step to the heading, and of a gate's normal to the heading."""
ANGLE_SCALE = np.radians(25.0)
WIDTH_WEIGHT = 2.0
DISTANCE_SCALE_M = 6.0
"""Walk step cost: (angle / ANGLE_SCALE)^2 for the step and the gate, WIDTH_WEIGHT x the
squared relative width change, distance / DISTANCE_SCALE_M."""
ROW_MAX_M = 6.5
ROW_MIN_ANGLE = np.radians(130.0)
"""Row neighbours of a cone for the colour correction: how far, how nearly opposite."""
CROSS_COST = 10.0
SAME_COLOUR_COST = 15.0
"""Walk step cost per wall (blue-blue or yellow-yellow Delaunay edge) crossed, and of a gate
between two cones of one colour (one of them misclassified)."""
HEADING_AGREE = np.radians(30.0)
"""A gate sets the heading (with the step) only within this angle of the step."""
LOOKAHEAD = 4
"""Cheapest next gates whose own best next step is looked at before the walk commits."""
CLOSE_MIN_M = 40.0
"""Shortest walk that may close the loop (m)."""
STAGING_MAX_M = 30.0
"""A start pose up to this far before an open layout's first centre point extends it (m)."""
OPEN_EXTEND_M = 15.0
"""Open ends: the rough line is extended this far straight to find cones beyond them (m)."""
SWAP_RUN = 4
"""This many consecutive cones of one side with the other side's colour are a swapped map."""
UNUSED_MAX_FRACTION = 0.25
"""Largest fraction of blue and yellow cones beside no lane before the map is rejected."""
DEFAULT_CAR_WIDTH_M = 1.45
"""Car width when none is given: FEST18 track width 1.20 m plus one tyre width (m)."""
WIDTH_MARGIN_M = 0.25
"""Clearance each side of the car that a lane must leave (m)."""
DEFAULT_MIN_WIDTH_M = DEFAULT_CAR_WIDTH_M + 2.0 * WIDTH_MARGIN_M
"""Narrowest lane accepted by default (m)."""
SIDE_GAP = 1.0
"""Farther than this many of its median cone spacings (in arc length) from a cone of one side,
that side is in a gap: the centre keeps the lane width from the other side."""
ROUGH_SMOOTHING_M = 3.0
FRAME_SMOOTHING_M = 1.5
"""Gaussian smoothing (m) of the walk's midpoints and of each refined centre line, the
frame the cones are projected on (the returned points are not smoothed)."""
REFINE_ITERATIONS = 5
"""Projections of the cones on the centre line, each on the last one's result."""
SAMPLE_M = 1.0
"""Arc-length spacing of the centre points returned (m)."""


@dataclass(frozen=True)
class ConeCentre:
    """A centre line from cones: points in driving order and the two boundary polylines.

    ``left`` and ``right`` are the cones seen on each side, in driving order (a cone between
    two passes appears once per pass); ``width`` is the lane width at each centre point.
    """

    centre: np.ndarray
    left: np.ndarray
    right: np.ndarray
    width: np.ndarray
    closed: bool


# ------------------------------------------------------------------------------ cones
def merge_cones(xy: np.ndarray, label: np.ndarray, min_sep: float = MERGE_M):
    """Groups of cones closer than ``min_sep`` (transitively) averaged; label by majority."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    label = np.asarray(label, dtype=int)
    n = len(xy)
    parent = np.arange(n)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in cKDTree(xy).query_pairs(min_sep):
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([root(i) for i in range(n)])
    keys, inv = np.unique(roots, return_inverse=True)
    out = np.zeros((len(keys), 2))
    np.add.at(out, inv, xy)
    out /= np.bincount(inv)[:, None]
    votes = np.zeros((len(keys), 3))
    np.add.at(votes, (inv, label), 1.0)
    votes[:, ORANGE] -= 0.5  # ties go to blue or yellow
    return out, np.argmax(votes, axis=1)


@dataclass(frozen=True)
class _Gates:
    mid: np.ndarray  # (G, 2)
    normal: np.ndarray  # (G, 2) unit, along the gate (right cone -> left cone where known)
    width: np.ndarray  # (G,)
    directed: np.ndarray  # (G,) bool: one cone blue and the other yellow
    same: np.ndarray  # (G,) bool: both cones blue or both yellow (a misclassified cone)
    wall_a: np.ndarray  # (E, 2) blue-blue and yellow-yellow Delaunay edges: start points
    wall_d: np.ndarray  # (E, 2) and vectors


def _crossings(p: np.ndarray, q: np.ndarray, gates: _Gates) -> np.ndarray:
    """Number of walls (same-colour cone edges) crossed by each segment p -> q[k]."""
    a, d = gates.wall_a, gates.wall_d
    if len(a) == 0:
        return np.zeros(len(q))
    near = np.hypot(*(a + d / 2.0 - p).T) <= STEP_MAX_M + GATE_MAX_M
    a, d = a[near], d[near]
    v = q - p  # (K, 2)

    def cross(u, w):
        return u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]

    s1 = cross(v[:, None], a[None] - p)
    s2 = cross(v[:, None], a[None] + d[None] - p)
    s3 = cross(d[None], p - a[None])
    s4 = cross(d[None], q[:, None] - a[None])
    hit = (s1 * s2 < 0.0) & (s3 * s4 < 0.0)
    return np.count_nonzero(hit, axis=1)


def _delaunay_edges(xy: np.ndarray) -> np.ndarray:
    """Unique edges (E, 2) of the Delaunay triangulation of the cones."""
    try:
        simp = Delaunay(xy).simplices
    except (QhullError, ValueError) as exc:
        raise TrackFileError(
            None, f"cannot triangulate the cones ({exc})", "cones_left, cones_right"
        ) from None
    edges = np.vstack([simp[:, [0, 1]], simp[:, [1, 2]], simp[:, [0, 2]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def correct_colours(xy: np.ndarray, label: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Labels with lone misclassified blue/yellow cones set to their row's colour.

    A cone's row neighbours are the two blue or yellow Delaunay neighbours within ``ROW_MAX_M``
    that lie most nearly on opposite sides of it (at least ``ROW_MIN_ANGLE`` apart, a cone row
    rather than a cone across the lane); when both are blue, or both yellow, the cone takes
    their colour.
    """
    out = label.copy()
    nbrs: list[list[int]] = [[] for _ in range(len(xy))]
    for a, b in edges:
        if np.hypot(*(xy[a] - xy[b])) <= ROW_MAX_M:
            nbrs[a].append(b)
            nbrs[b].append(a)
    for i, nb in enumerate(nbrs):
        nb = np.array([j for j in nb if label[j] != ORANGE], dtype=int)
        if label[i] == ORANGE or len(nb) < 2:
            continue
        u = xy[nb] - xy[i]
        u /= np.hypot(*u.T)[:, None]
        cos = u @ u.T
        j, k = np.unravel_index(np.argmin(cos), cos.shape)
        if cos[j, k] > np.cos(ROW_MIN_ANGLE):
            continue
        lj, lk = label[nb[j]], label[nb[k]]
        if lj == lk and lj != ORANGE and lj != label[i]:
            out[i] = lj
    return out


def _gates(xy: np.ndarray, label: np.ndarray, edges: np.ndarray) -> _Gates:
    """Delaunay edges between cones that can face each other across the lane."""
    a, b = edges[:, 0], edges[:, 1]
    la, lb = label[a], label[b]
    same = ((la == BLUE) & (lb == BLUE)) | ((la == YELLOW) & (lb == YELLOW))
    d = xy[b] - xy[a]
    w = np.hypot(*d.T)
    wall = same & (w <= GATE_MAX_M)
    wall_a, wall_d = xy[a[wall]], d[wall]
    ok = (w >= GATE_MIN_M) & (w <= GATE_MAX_M)
    a, b, d, w, same = a[ok], b[ok], d[ok], w[ok], same[ok]
    # orient right -> left: blue is left, yellow is right
    flip = (label[a] == BLUE) | (label[b] == YELLOW)
    d = np.where(flip[:, None], -d, d)
    directed = ((label[a] == BLUE) & (label[b] == YELLOW)) | (
        (label[a] == YELLOW) & (label[b] == BLUE)
    )
    return _Gates((xy[a] + xy[b]) / 2.0, d / w[:, None], w, directed, same, wall_a, wall_d)


# ------------------------------------------------------------------------------- walk
def _travel(normal: np.ndarray) -> np.ndarray:
    """Driving direction of a gate whose normal points right -> left."""
    return np.column_stack([normal[..., 1], -normal[..., 0]])


def _step_costs(p, h, w, mid, travel, width, same, gates: _Gates):
    """Cost of stepping from (p, heading h, width w) to each gate; inf where not allowed.

    Gates are undirected (either sense of ``travel``); each wall (a same-colour cone pair) that
    the step crosses costs CROSS_COST, a gate between two cones of one colour SAME_COLOUR_COST.
    """
    v = mid - p
    d = np.hypot(*v.T)
    u = v / np.maximum(d, 1e-9)[:, None]
    a_step = np.arccos(np.clip(u @ h, -1.0, 1.0))
    a_gate = np.arccos(np.clip(np.abs(travel @ h), 0.0, 1.0))
    ok = (d > 0.3) & (v @ h > 0.3) & (a_step <= STEP_MAX_ANGLE) & (a_gate <= GATE_MAX_ANGLE)
    ok &= d <= STEP_MAX_M
    cost = (a_step / ANGLE_SCALE) ** 2 + (a_gate / ANGLE_SCALE) ** 2
    cost += WIDTH_WEIGHT * ((width - w) / w) ** 2 + d / DISTANCE_SCALE_M
    if np.any(ok):
        cost[ok] += CROSS_COST * _crossings(p, mid[ok], gates)
    cost += SAME_COLOUR_COST * same
    return np.where(ok, cost, np.inf), u


def _new_heading(u, t):
    """Heading after a step along ``u`` to a gate of driving direction +-``t``: their mean
    when they agree within HEADING_AGREE, else the step's (a gate skewed across a gap)."""
    t = t if t @ u >= 0.0 else -t
    if t @ u < np.cos(HEADING_AGREE):
        return u
    h = u + t
    return h / max(np.hypot(*h), 1e-9)


def _walk(gates: _Gates, tree: cKDTree, p0, h0, w0, used: np.ndarray, close_to: list[int] | None):
    """Gate indices in walk order from (p0, h0) and whether the walk closed.

    With ``close_to`` (a list, may be empty) the walk may close: after ``CLOSE_MIN_M``, when
    its best next gate is one of those or of its own first two, or its next step passes within
    half a lane width of its start or first gates while heading the start's way.
    """
    travel = _travel(gates.normal)
    p0, h0 = np.asarray(p0, dtype=float), np.asarray(h0, dtype=float)
    p, h, w = p0, h0, float(w0)
    order: list[int] = []
    walked = 0.0
    for _ in range(len(gates.width) + 1):
        free = ~used
        targets = []
        if close_to is not None and walked >= CLOSE_MIN_M:
            targets = [*close_to, *order[:2]]
            free[targets] = True
        idx = np.array(tree.query_ball_point(p, STEP_MAX_M), dtype=int)
        idx = idx[free[idx]] if len(idx) else idx
        best, best_cost = -1, np.inf
        if len(idx):
            same = gates.same[idx]
            cost, u = _step_costs(
                p, h, w, gates.mid[idx], travel[idx], gates.width[idx], same, gates
            )
            if np.any(np.isfinite(cost[~same])):  # same-colour gates only as a last resort
                cost[same] = np.inf
            for k in np.argsort(cost)[:LOOKAHEAD]:
                if not np.isfinite(cost[k]):
                    break
                g = idx[k]
                if g in targets:
                    ahead = 0.0
                else:
                    h1 = _new_heading(u[k], travel[g])
                    w1 = 0.5 * (w + gates.width[g])
                    nxt = np.array(tree.query_ball_point(gates.mid[g], STEP_MAX_M), dtype=int)
                    nxt = nxt[free[nxt] & (nxt != g)]
                    ahead = 8.0
                    if len(nxt):
                        c2, _ = _step_costs(
                            gates.mid[g], h1, w1, gates.mid[nxt], travel[nxt], gates.width[nxt],
                            gates.same[nxt], gates,
                        )  # fmt: skip
                        ahead = min(ahead, float(c2.min()))
                if cost[k] + ahead < best_cost:
                    best, best_cost = g, cost[k] + ahead
        if best < 0:
            return order, False
        if best in targets:
            return order, True
        v = gates.mid[best] - p
        if close_to is not None and walked >= CLOSE_MIN_M and h @ h0 > 0.0:
            firsts = np.vstack([p0[None], gates.mid[[*close_to, *order[:3]]]])
            if np.min(_segment_distance(firsts, p, gates.mid[best])) <= 0.5 * w:
                return order, True
        walked += float(np.hypot(*v))
        h = _new_heading(v / np.hypot(*v), travel[best])
        w = 0.5 * (w + gates.width[best])
        p = gates.mid[best]
        used[best] = True
        order.append(int(best))
    return order, False


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points q (M, 2) to the segment a-b."""
    d = b - a
    t = np.clip((q - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.hypot(*(q - a - t[:, None] * d).T)


def _start_gate(gates: _Gates) -> int:
    """The blue-yellow gate with most blue-yellow neighbours of the same orientation."""
    cand = np.flatnonzero(gates.directed)
    if len(cand) == 0:
        cand = np.arange(len(gates.width))
    travel = _travel(gates.normal)
    tree = cKDTree(gates.mid[cand])
    med = float(np.median(gates.width[cand]))
    score = np.zeros(len(cand))
    for k, nb in enumerate(tree.query_ball_point(gates.mid[cand], 6.0)):
        nb = np.asarray(nb, dtype=int)
        score[k] = np.count_nonzero(travel[cand[nb]] @ travel[cand[k]] > np.cos(np.radians(30)))
    score -= np.abs(gates.width[cand] - med) / max(med, 1e-9)
    return int(cand[int(np.argmax(score))])


# ---------------------------------------------------------------------------- refine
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


def _check_crossing(mids: np.ndarray, closed: bool) -> None:
    """A self-crossing centre line (figure-8): TrackFileError naming the place."""
    hits = find_crossings([(mids, closed)])
    if hits:
        k = hits[0][2]
        s = polyline_arc(mids, closed)[0][k]
        raise TrackFileError(
            None,
            f"the centre line crosses itself at {_place(mids, s, closed)} (a figure-8 layout;"
            " only the skidpad may cross itself, and it is recognised by its rings)",
            "cones_left, cones_right",
        )


def _check_sides(label, il, sl, ir, sr, proj, closed):
    """A run of SWAP_RUN cones with the other side's colour: the sides are swapped there."""
    for idx, s, wrong, side in ((il, sl, YELLOW, "left"), (ir, sr, BLUE, "right")):
        bad = label[idx] == wrong
        run = 0
        for k in range(len(bad) + (SWAP_RUN if closed else 0)):
            kk = k % len(bad)
            run = run + 1 if bad[kk] else 0
            if run >= SWAP_RUN:
                k0 = (kk - SWAP_RUN + 1) % len(bad)
                colour = "yellow" if wrong == YELLOW else "blue"
                raise TrackFileError(
                    None,
                    f"{colour} cones on the {side} of the driving direction from"
                    f" {_place(proj, s[k0], closed)} ({SWAP_RUN} or more in a row): blue and"
                    " yellow are swapped there, the start pose faces the wrong way, or the"
                    " track crosses itself (a figure-8)",
                    "cones_left, cones_right",
                )


# ------------------------------------------------------------------------------ main
def centre_from_cone_map(
    blue,
    yellow,
    orange=None,
    closed: bool | None = None,
    start_pose=None,
    min_width_m: float = DEFAULT_MIN_WIDTH_M,
) -> ConeCentre:
    """Centre line of the lane that the cones bound (see the module docstring for the steps).

    ``closed`` None: closed when the walk returns to its start. ``start_pose`` (x, y, yaw):
    where the walk starts and which way it goes; without one the walk starts at the most
    consistent blue-yellow gate and the driving direction keeps blue on the left. Raises
    :class:`TrackFileError` for the impossible maps of the module docstring.
    """
    blue = np.asarray(blue, dtype=float).reshape(-1, 2)
    yellow = np.asarray(yellow, dtype=float).reshape(-1, 2)
    orange = np.zeros((0, 2)) if orange is None else np.asarray(orange, dtype=float).reshape(-1, 2)
    xy = np.vstack([blue, yellow, orange])
    label = np.concatenate(
        [np.full(len(blue), BLUE), np.full(len(yellow), YELLOW), np.full(len(orange), ORANGE)]
    )
    xy, label = merge_cones(xy, label)
    edges = _delaunay_edges(xy)
    label = correct_colours(xy, label, edges)
    gates = _gates(xy, label, edges)
    if len(gates.width) == 0:
        raise TrackFileError(
            None, "no blue-yellow cone pairs across a lane", "cones_left, cones_right"
        )
    tree = cKDTree(gates.mid)
    used = np.zeros(len(gates.width), dtype=bool)
    w0 = float(np.median(gates.width[gates.directed] if gates.directed.any() else gates.width))
    if start_pose is not None:
        p0 = np.asarray(start_pose[:2], dtype=float)
        h0 = np.array([np.cos(start_pose[2]), np.sin(start_pose[2])])
        head: list[int] = []
        close_to: list[int] = []
    else:
        g0 = _start_gate(gates)
        p0, h0 = gates.mid[g0], _travel(gates.normal[g0][None])[0]
        used[g0] = True
        head = [g0]
        close_to = [g0]
        w0 = float(gates.width[g0])
    fwd, did_close = _walk(gates, tree, p0, h0, w0, used, None if closed is False else close_to)
    if closed is True and not did_close:
        end = gates.mid[fwd[-1]] if fwd else p0
        raise TrackFileError(
            None,
            "the cones do not form a closed loop (the path through them ends at"
            f" ({end[0]:.1f}, {end[1]:.1f}) m)",
            "cones_left, cones_right",
        )
    order = head + fwd
    pts = [gates.mid[order]]
    if not did_close:
        back, _ = _walk(gates, tree, p0, -h0, w0, used, None)
        pts = [gates.mid[back[::-1]], *pts]
        order = back[::-1] + order
    if len(order) < 4:
        raise TrackFileError(
            None, "too few cone pairs along a path for a centre line", "cones_left, cones_right"
        )
    if not did_close:  # half gates to a cone in the lane (end of the stopping zone)
        narrow = gates.width[order] < 0.6 * np.median(gates.width[order])
        keep = np.flatnonzero(~narrow)
        if len(keep):
            order = order[keep[0] : keep[-1] + 1]
            pts = [gates.mid[order]]
    rough = np.vstack(pts)
    if len(rough) < 4:
        raise TrackFileError(
            None, "too few cone pairs along a path for a centre line", "cones_left, cones_right"
        )
    width_ref = float(np.median(gates.width[order]))
    rough = _resample(rough, did_close, ROUGH_SMOOTHING_M)
    if start_pose is None and _blue_on_right(xy, label, rough, did_close, width_ref):
        rough = rough[::-1]
    mids, left, right, width, used_cones = _refine(xy, label, rough, did_close, width_ref)
    _check_map(label, mids, width, used_cones, did_close, min_width_m)
    if not did_close and start_pose is not None:
        n = len(mids)
        mids, left, right = _extend_to_start(mids, left, right, p0, float(np.median(width)) / 2.0)
        width = np.concatenate([np.full(len(mids) - n, width[0]), width])
    return ConeCentre(mids, left, right, width, bool(did_close))


def _blue_on_right(xy, label, rough, closed, width_ref) -> bool:
    """Whether more blue and yellow cones lie on the wrong side of the rough line than right."""
    proj = rough if closed else _extend_open(rough, OPEN_EXTEND_M)
    idx, _, e, _ = _project_all(xy, proj, closed, width_ref)
    lab = label[idx]
    right = np.count_nonzero((lab == BLUE) & (e > 0)) + np.count_nonzero((lab == YELLOW) & (e < 0))
    wrong = np.count_nonzero((lab == BLUE) & (e < 0)) + np.count_nonzero((lab == YELLOW) & (e > 0))
    return wrong > right


def _check_map(label, mids, width, used, closed, min_width_m):
    """Narrow lane and cones beside no lane: TrackFileError naming the place."""
    if np.min(width) < min_width_m:
        k = int(np.argmin(width))
        s = polyline_arc(mids, closed)[0][k]
        raise TrackFileError(
            None,
            f"the lane is {width[k]:.2f} m wide at {_place(mids, s, closed)}, narrower than"
            f" the car with its margins ({min_width_m:.2f} m)",
            "cones_left, cones_right",
        )
    coloured = label != ORANGE
    unused = coloured & ~used
    if np.count_nonzero(unused) > UNUSED_MAX_FRACTION * np.count_nonzero(coloured):
        x, y = mids[-1]
        raise TrackFileError(
            None,
            f"{np.count_nonzero(unused)} of {np.count_nonzero(coloured)} blue and yellow cones"
            f" lie beside no lane of the path through the cones (it ends at ({x:.1f}, {y:.1f})"
            " m)",
            "cones_left, cones_right",
        )


def _extend_to_start(mids, left, right, p0, half):
    """Open layouts: a start pose up to STAGING_MAX_M before the first centre point (between
    the lanes) extends the centre and both boundaries straight back to 1 m behind it."""
    tangent = (mids[1] - mids[0]) / np.hypot(*(mids[1] - mids[0]))
    rel = p0 - mids[0]
    along = float(np.dot(rel, tangent))
    lateral = float(tangent[0] * rel[1] - tangent[1] * rel[0])
    if -STAGING_MAX_M <= along < 0.0 and abs(lateral) <= half:
        shift = (along - 1.0) * tangent
        mids = np.vstack([mids[0] + shift, mids])
        left = np.vstack([left[0] + shift, left])
        right = np.vstack([right[0] + shift, right])
    return mids, left, right
