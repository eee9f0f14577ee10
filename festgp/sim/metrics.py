"""Closed-loop metrics: laps at the start line (:class:`~festgp.track.laps.LapCounter`), cones
hit, track limits, extremes, timing.

The car's footprint is a rectangle (length x width, centred on the CoG shifted by
``footprint_offset_m`` towards the front). A track-limit violation is an event: the footprint
leaves the boundary (any corner outside) after having been inside (rules D 8.1: leaving the track).
A cone counts as hit once, when it comes within the cone radius of the footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from festgp.track.laps import LapCounter

CONE_RADIUS_M = 0.114  # FSG small cone base radius (228 mm base)
CONE_REACH_M = 3.0
"""Cones within this distance of a footprint's centre get their clearance computed."""


@dataclass
class Footprint:
    length_m: float = 2.9
    width_m: float = 1.4
    offset_m: float = 0.1

    def corners(self, x, y, psi):
        """(M, 4, 2) world coordinates of the four corners for M poses."""
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]]) + np.array(
            [self.offset_m, 0.0]
        )
        c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
        wx = x[:, None] + c * local[:, 0] - s * local[:, 1]
        wy = y[:, None] + s * local[:, 0] + c * local[:, 1]
        return np.stack([wx, wy], axis=-1)


class RunMetrics:
    """Accumulates metrics over ground-truth chunks of the plant."""

    def __init__(self, track, footprint: Footprint | None = None):
        self.track = track
        self.fp = footprint or Footprint()
        self.laps = LapCounter(track.length, track.closed)
        cones = [c for c in (track.cones_left, track.cones_right, track.cones_orange) if len(c)]
        self.cones = np.concatenate(cones) if cones else np.zeros((0, 2))
        self._cone_tree = cKDTree(self.cones) if len(self.cones) else None
        self.cones_hit: set[int] = set()
        self.min_cone_clearance = math.inf  # footprint to a cone's edge (m), cones within 3 m
        self.violations = 0
        self.time_outside_s = 0.0
        self._outside = False
        self.max_abs_e = 0.0
        self.max_abs_vy = 0.0
        self.max_abs_slip = np.zeros(4)
        self.s_guess = None

    def update(self, t, body, slip, dt_s: float, every: int = 5) -> tuple[float, float]:
        """Update from per-step arrays (t (n,), body (n,6), slip (n,4)), subsampled by ``every``.

        Returns the arc length and lateral error of the chunk's last step (projected with the
        subsampled ones, in the same search).
        """
        body_all = np.asarray(body)
        t, body = np.asarray(t)[::every], body_all[::every]
        x, y, psi = body[:, 0], body[:, 1], body[:, 2]
        m = len(t)
        corners = self.fp.corners(x, y, psi)
        # one projection: the subsampled poses, their footprint corners and the last pose
        pts = np.concatenate([body[:, :2], corners.reshape(-1, 2), body_all[-1:, :2]])
        s_all, e_all, _, inside = self.track.project_inside(pts, self.s_guess, window_m=15.0)
        s, e = s_all[:m], e_all[:m]
        self.s_guess = float(s[-1])
        self.laps.update(t.tolist(), s.tolist())  # Python floats: a faster loop
        self.max_abs_e = max(self.max_abs_e, float(np.max(np.abs(e))))
        self.max_abs_vy = max(self.max_abs_vy, float(np.max(np.abs(body[:, 4]))))
        self.max_abs_slip = np.maximum(self.max_abs_slip, np.max(np.abs(slip), axis=0))
        out = ~np.all(inside[m:-1].reshape(m, 4), axis=1)
        entered = out & ~np.concatenate([[self._outside], out[:-1]])
        self.violations += int(np.count_nonzero(entered))
        self._outside = bool(out[-1])
        self.time_outside_s += float(np.sum(out)) * dt_s * every
        if self._cone_tree is not None:
            self._cones(corners)
        return float(s_all[-1]), float(e_all[-1])

    def _cones(self, corners):
        """Clearances to the cones near this chunk's footprints (found with a k-d tree)."""
        centre = corners.mean(axis=1)
        lo, hi = centre.min(axis=0), centre.max(axis=0)
        reach = 0.5 * math.hypot(*(hi - lo)) + CONE_REACH_M
        idx = self._cone_tree.query_ball_point(0.5 * (lo + hi), reach)
        if not idx:
            return
        idx = np.asarray(idx, dtype=int)
        near, clear = cone_clearances(self.cones[idx], corners, centre=centre)
        if len(near):
            self.min_cone_clearance = min(self.min_cone_clearance, float(clear.min()))
            self.cones_hit.update(idx[near[(clear < 0.0).any(axis=1)]].tolist())

    def summary(self) -> dict:
        return {
            "lap_times_s": self.laps.lap_times,
            "laps_completed": self.laps.laps_completed,
            "cones_hit": len(self.cones_hit),
            # the closest the car's footprint came to a cone's edge (m; <= 0: a hit)
            "min_cone_clearance_m": (
                self.min_cone_clearance if math.isfinite(self.min_cone_clearance) else None
            ),
            "track_limit_violations": self.violations,
            "time_outside_track_s": self.time_outside_s,
            "max_abs_lateral_error_m": self.max_abs_e,
            "max_abs_vy_mps": self.max_abs_vy,
            "max_abs_slip_deg": [float(v) for v in np.rad2deg(self.max_abs_slip)],
        }


def cone_clearances(
    cones, corners, within_m: float = CONE_REACH_M, centre=None
) -> tuple[np.ndarray, np.ndarray]:
    """Clearance (m) from the footprints ``corners`` (M, 4, 2) to the edge of each cone (N, 2)
    that comes within ``within_m`` of a footprint's centre: (the cones' indices (K,), their
    clearances (K, M)); <= 0 is a hit (cone radius CONE_RADIUS_M). ``centre``: the footprints'
    centres (M, 2), if already computed."""
    cones = np.asarray(cones, dtype=float).reshape(-1, 2)
    if len(cones) == 0 or len(corners) == 0:
        return np.zeros(0, dtype=int), np.zeros((0, len(corners)))
    centre = corners.mean(axis=1) if centre is None else centre
    dx = cones[:, 0:1] - centre[:, 0]
    dy = cones[:, 1:2] - centre[:, 1]
    near = np.nonzero(np.sqrt(dx * dx + dy * dy).min(axis=1) < within_m)[0]
    clear = _point_rect_distance(cones[near], corners) - CONE_RADIUS_M
    return near, clear.reshape(len(near), len(corners))


_NEXT_CORNER = np.array([1, 2, 3, 0])


def _point_rect_distance(p, corners):
    """Distance from each point p (K, 2) to each rectangle (M, 4, 2) (0 inside): (K, M)."""
    ax, ay = corners[..., 0], corners[..., 1]  # (M, 4): edge i runs from corner i to i + 1
    nxt = corners[:, _NEXT_CORNER]
    ex, ey = nxt[..., 0] - ax, nxt[..., 1] - ay
    px, py = p[:, 0, None, None], p[:, 1, None, None]
    pax, pay = px - ax, py - ay  # (K, M, 4)
    t = np.minimum(np.maximum((pax * ex + pay * ey) / (ex * ex + ey * ey), 0.0), 1.0)
    fx, fy = px - (ax + t * ex), py - (ay + t * ey)
    dist = np.sqrt(fx * fx + fy * fy).min(axis=2)
    cross = ex * pay - ey * pax
    inside = (cross.max(axis=2) <= 0) | (cross.min(axis=2) >= 0)
    return np.where(inside, 0.0, dist)
