"""Cones to gates (:mod:`festgp.track.cone_map`, steps 1-2): duplicates merged, lone
misclassified colours corrected, and the Delaunay edges between cones that can face each other
across the lane, whose midpoints are the candidate centre points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from festgp.errors import TrackFileError

BLUE, YELLOW, ORANGE = 0, 1, 2
"""Cone colour labels."""


MERGE_M = 0.3
"""Cones closer than this are one cone (m)."""


GATE_MIN_M = 1.0
GATE_MAX_M = 9.0
"""Gate (cone pair across the lane) length range (m)."""


ROW_MAX_M = 6.5
ROW_MIN_ANGLE = np.radians(130.0)
"""Row neighbours of a cone for the colour correction: how far, how nearly opposite."""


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
