"""The walk over the gate midpoints that gives the rough centre line
(:mod:`festgp.track.cone_map`, step 3): step costs, the one-step look-ahead, closing the loop
and the start gate."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from festgp.track.cone_gates import GATE_MAX_M, _Gates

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
