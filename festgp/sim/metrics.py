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

from festgp.track.laps import LapCounter

CONE_RADIUS_M = 0.114  # FSG small cone base radius (228 mm base)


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
        self.cones_hit: set[int] = set()
        self.min_cone_clearance = math.inf  # footprint to a cone's edge (m), cones within 3 m
        self.violations = 0
        self.time_outside_s = 0.0
        self._outside = False
        self.max_abs_e = 0.0
        self.max_abs_vy = 0.0
        self.max_abs_slip = np.zeros(4)
        self.s_guess = None

    def update(self, t, body, slip, dt_s: float, every: int = 5):
        """Update from per-step arrays (t (n,), body (n,6), slip (n,4)), subsampled by ``every``."""
        t, body = np.asarray(t)[::every], np.asarray(body)[::every]
        slip = np.asarray(slip)
        x, y, psi = body[:, 0], body[:, 1], body[:, 2]
        s, e, _ = self.track.project(body[:, :2], s_guess=self.s_guess, window_m=15.0)
        self.s_guess = float(s[-1])
        self.laps.update(t, s)
        self.max_abs_e = max(self.max_abs_e, float(np.max(np.abs(e))))
        self.max_abs_vy = max(self.max_abs_vy, float(np.max(np.abs(body[:, 4]))))
        self.max_abs_slip = np.maximum(self.max_abs_slip, np.max(np.abs(slip), axis=0))
        corners = self.fp.corners(x, y, psi)
        m = corners.shape[0]
        inside = self.track.inside(corners.reshape(-1, 2), s_guess=np.repeat(s, 4)).reshape(m, 4)
        out = ~np.all(inside, axis=1)
        for o in out:
            if o and not self._outside:
                self.violations += 1
            self._outside = bool(o)
        self.time_outside_s += float(np.sum(out)) * dt_s * every
        if len(self.cones):
            self._cones(corners)

    def _cones(self, corners):
        near, clear = cone_clearances(self.cones, corners)
        if len(near):
            self.min_cone_clearance = min(self.min_cone_clearance, float(np.min(clear)))
        for i, c in zip(near, clear, strict=True):
            if np.any(c < 0.0):
                self.cones_hit.add(int(i))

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


def cone_clearances(cones, corners, within_m: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Clearance (m) from the footprints ``corners`` (M, 4, 2) to the edge of each cone (N, 2)
    that comes within ``within_m`` of a footprint's centre: (the cones' indices (K,), their
    clearances (K, M)); <= 0 is a hit (cone radius CONE_RADIUS_M)."""
    cones = np.asarray(cones, dtype=float).reshape(-1, 2)
    if len(cones) == 0 or len(corners) == 0:
        return np.zeros(0, dtype=int), np.zeros((0, len(corners)))
    centre = corners.mean(axis=1)
    dist = np.linalg.norm(cones[None] - centre[:, None], axis=-1)  # (M, N)
    near = np.nonzero(np.min(dist, axis=0) < within_m)[0]
    clear = np.array([_point_rect_distance(cones[i], corners) for i in near]) - CONE_RADIUS_M
    return near, clear.reshape(len(near), len(corners))


def _point_rect_distance(p, corners):
    """Distance from point p to each rectangle (M, 4, 2) (0 inside)."""
    a = corners
    b = np.roll(corners, -1, axis=1)
    d = b - a
    t = np.clip(np.sum((p - a) * d, axis=-1) / np.sum(d * d, axis=-1), 0, 1)
    foot = a + t[..., None] * d
    dist = np.min(np.linalg.norm(p - foot, axis=-1), axis=1)
    cross = d[..., 0] * (p[1] - a[..., 1]) - d[..., 1] * (p[0] - a[..., 0])
    inside = np.all(cross <= 0, axis=1) | np.all(cross >= 0, axis=1)
    return np.where(inside, 0.0, dist)
