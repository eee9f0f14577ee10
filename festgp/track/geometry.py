"""Track geometry: centre line at uniform arc length, widths, cones, projection, track limits.

Conventions: SI units, radians; the lateral error and the left width are positive to the LEFT of
the driving direction; headings are counter-clockwise from the world x axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from festgp.errors import TrackFileError
from festgp.track.from_cones import CONE_MERGE_M, centre_from_cones
from festgp.track.polyline import (
    MIN_CENTRE_POINTS,
    dedupe,
    derive_from_points,
    find_crossings,
    fit_resample,
    nearest_on_polyline,
    step_lengths,
)

DEFAULT_SPACING_M = 0.5
"""Default arc-length spacing of the resampled centre line (m)."""

CENTRE_SMOOTHING_M = 0.5
"""Default smoothing-spline bandwidth for a given centre line (m): close to interpolation."""

CONE_SMOOTHING_M = 2.0
"""Default smoothing-spline bandwidth for cone midpoints (m): the half-width over which cone
position noise is averaged (:func:`~festgp.track.polyline.smoothing_splines`)."""

MIN_CONES_PER_SIDE = 3
"""Fewest distinct cones per side for a centre line from cones."""

NARROW_WINDOW_M = 5.0
"""Half-width (m) of arc length first searched about a projection's guess (then the caller's
window, then the whole centre line, where the nearest point lies on the searched window's edge)."""


NARROW_EDGE = 2
"""Segments at each end of the narrow window whose nearest points count as on its edge: the
polyline's distance has shallow local minima a segment apart on the inside of a curve."""


class _Segments(NamedTuple):
    """Centre-line segments by component: start points, vectors, squared lengths (floored), unit
    vectors, start arc lengths and arc-length steps."""

    ax: np.ndarray
    ay: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    l2: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    s0: np.ndarray
    ds: np.ndarray


def _on_edge(from_first, to_last, t, edge: int) -> np.ndarray:
    """Whether nearest points, ``from_first`` / ``to_last`` segments from a searched window's
    ends at parameter ``t`` on their segment, lie on its edge (see ``Track._nearest_window``)."""
    if edge == 0:
        return ((from_first == 0) & (t <= 0.0)) | ((to_last == 0) & (t >= 1.0))
    return (from_first < edge) | (to_last < edge)


def _empty_cones() -> np.ndarray:
    return np.zeros((0, 2))


def wrap_angle(angle):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _frozen(a, shape_tail: tuple[int, ...] = ()) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if shape_tail and arr.size == 0:
        arr = arr.reshape((0, *shape_tail))
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class TrackSample:
    """Centre-line quantities at given arc lengths (arrays, or scalars for a scalar query)."""

    s: np.ndarray
    xy: np.ndarray
    psi: np.ndarray
    kappa: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray


@dataclass(frozen=True)
class LocalPath:
    """The next centre-line points in the car frame (x forward, y left), as the MPC gets them.

    ``psi`` is the path heading relative to the car yaw (wrapped to [-pi, pi) at the first point,
    continuous after it). ``valid`` is False for points past the end of an open track; those
    repeat the last centre-line point (``n_valid`` counts the valid ones, which come first).
    """

    s: np.ndarray
    xy: np.ndarray
    psi: np.ndarray
    kappa: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray
    valid: np.ndarray

    @property
    def n_valid(self) -> int:
        """Number of valid points (a prefix of the arrays)."""
        return int(np.count_nonzero(self.valid))


@dataclass(frozen=True, eq=False)
class Track:
    """A race track: centre line sampled at uniform arc length, widths to each side and cones.

    Build one with :meth:`from_centre` or :meth:`from_cones` (both validate). Constructed
    directly, ``centre`` must be uniformly spaced; ``s``, ``psi``, ``kappa`` and ``length`` left
    as None are then derived by an interpolating cubic spline. ``psi`` is continuous
    (unwrapped). For a closed track ``centre[0]`` is not repeated and ``length`` includes the
    closing segment. ``self_crossing`` marks layouts whose centre line crosses itself by design
    (skidpad): the crossing checks are skipped and :meth:`project` needs ``s_guess`` to pick
    the right lap.
    """

    name: str
    centre: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray
    closed: bool
    cones_left: np.ndarray = field(default_factory=_empty_cones)
    cones_right: np.ndarray = field(default_factory=_empty_cones)
    cones_orange: np.ndarray = field(default_factory=_empty_cones)
    start_pose: tuple[float, float, float] | None = None
    s: np.ndarray | None = None
    psi: np.ndarray | None = None
    kappa: np.ndarray | None = None
    length: float | None = None
    self_crossing: bool = False

    def __post_init__(self):
        put = object.__setattr__
        centre = np.array(self.centre, dtype=float)
        if centre.ndim != 2 or centre.shape[1] != 2:
            raise TrackFileError(
                None, f"must be an (N, 2) array, got shape {centre.shape}", "centre"
            )
        n = len(centre)
        put(self, "centre", _frozen(centre))
        put(self, "closed", bool(self.closed))
        for name in ("width_left", "width_right"):
            w = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (n,))
            put(self, name, _frozen(w))
        for name in ("cones_left", "cones_right", "cones_orange"):
            c = _frozen(np.asarray(getattr(self, name), dtype=float).reshape(-1, 2), (2,))
            put(self, name, c)
        if self.s is None or self.psi is None or self.kappa is None or self.length is None:
            s, length, psi, kappa = derive_from_points(centre, self.closed)
            put(self, "s", s if self.s is None else self.s)
            put(self, "length", length if self.length is None else self.length)
            put(self, "psi", psi if self.psi is None else self.psi)
            put(self, "kappa", kappa if self.kappa is None else self.kappa)
        for name in ("s", "psi", "kappa"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (n,):
                raise TrackFileError(None, f"must have shape ({n},), got {arr.shape}", name)
            put(self, name, _frozen(arr))
        put(self, "length", float(self.length))
        if self.start_pose is None:
            pose = (*centre[0], self.psi[0]) if n else (0.0, 0.0, 0.0)
        else:
            pose = self.start_pose
        put(self, "start_pose", tuple(float(v) for v in pose))

    def __repr__(self) -> str:
        kind = "closed" if self.closed else "open"
        return f"Track({self.name!r}, {kind}, length={self.length:.1f} m, n={self.n})"

    # ----------------------------------------------------------------------------- factories
    @classmethod
    def from_centre(
        cls,
        name: str,
        centre,
        width_left,
        width_right,
        closed: bool,
        *,
        cones_left=None,
        cones_right=None,
        cones_orange=None,
        start_pose=None,
        spacing_m: float = DEFAULT_SPACING_M,
        smoothing_m: float | None = None,
        source: str | Path | None = None,
    ) -> Track:
        """Track from centre-line points and widths: smoothing spline, uniform resampling, checks.

        Widths may be scalars or one value per input point. ``smoothing_m`` is the spline
        bandwidth; None means max(CENTRE_SMOOTHING_M, median input spacing), which keeps sparse
        inputs (such as TUM files) from overshooting. A closed track starts (s = 0) at the sample
        nearest ``start_pose`` when one is given.
        """
        pts = _as_points(centre, "centre", source, MIN_CENTRE_POINTS)
        if smoothing_m is None:
            smoothing_m = max(CENTRE_SMOOTHING_M, float(np.median(step_lengths(pts))))
        widths = []
        for label, w in (("width_left", width_left), ("width_right", width_right)):
            try:
                w = np.broadcast_to(np.asarray(w, dtype=float), (len(pts),))
            except (ValueError, TypeError) as exc:
                msg = f"needs one value per centre point ({exc})"
                raise TrackFileError(source, msg, label) from None
            if not np.all(np.isfinite(w)) or np.any(w <= 0.0):
                raise TrackFileError(source, "widths must be finite and positive", label)
            widths.append(w)
        fit = fit_resample(pts, closed, spacing_m, smoothing_m, widths)
        centre_rs, psi, kappa, length, (wl, wr) = fit
        track = cls._assemble(
            name, centre_rs, wl, wr, closed, psi, kappa, length, start_pose,
            cones_left, cones_right, cones_orange,
        )  # fmt: skip
        track.validate(source)
        return track

    @classmethod
    def from_cones(
        cls,
        name: str,
        left_cones,
        right_cones,
        orange=None,
        closed: bool | None = None,
        *,
        start_pose=None,
        spacing_m: float = DEFAULT_SPACING_M,
        smoothing_m: float = CONE_SMOOTHING_M,
        source: str | Path | None = None,
    ) -> Track:
        """Track from blue (left) and yellow (right) cone positions, in any order and count.

        Centre points from :func:`centre_from_cones` (ordering, midpoints, closed-loop rule,
        driving direction with blue on the left); then the smoothing spline of bandwidth
        ``smoothing_m``, uniform resampling and widths as the distances to the cone polylines.
        """
        left = _as_points(left_cones, "cones_left", source, MIN_CONES_PER_SIDE)
        right = _as_points(right_cones, "cones_right", source, MIN_CONES_PER_SIDE)
        orange_pts = (
            _empty_cones() if orange is None else _as_points(orange, "cones_orange", source, 0)
        )
        for label, pts in (("cones_left", left), ("cones_right", right)):
            distinct = len(dedupe(pts, CONE_MERGE_M))
            if distinct < MIN_CONES_PER_SIDE:
                raise TrackFileError(
                    source,
                    f"needs at least {MIN_CONES_PER_SIDE} distinct cones, got {distinct}"
                    f" (cones closer than {CONE_MERGE_M} m count once)",
                    label,
                )
        try:
            mids, left_b, right_b, closed = centre_from_cones(
                left, right, orange_pts, closed, start_pose
            )
            if len(mids) < MIN_CENTRE_POINTS:
                raise TrackFileError(
                    source,
                    "too few distinct cone pairs for a centre line",
                    "cones_left, cones_right",
                )
            centre_rs, psi, kappa, length, _ = fit_resample(
                mids, closed, spacing_m, smoothing_m, []
            )
            wl = nearest_on_polyline(centre_rs, left_b, closed)[2]
            wr = nearest_on_polyline(centre_rs, right_b, closed)[2]
        except TrackFileError:
            raise
        except (ValueError, IndexError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise TrackFileError(
                source,
                f"cannot build a centre line from these cones ({type(exc).__name__}: {exc})",
                "cones_left, cones_right",
            ) from None
        track = cls._assemble(
            name, centre_rs, wl, wr, closed, psi, kappa, length, start_pose, left, right, orange_pts
        )
        track.validate(source)
        return track

    @classmethod
    def _assemble(
        cls, name, centre, wl, wr, closed, psi, kappa, length, start_pose, cl, cr, co
    ) -> Track:
        """Roll a closed track to start at the sample nearest the start pose, then construct."""
        n = len(centre)
        if closed and start_pose is not None:
            i0 = int(np.argmin(np.sum((centre - np.asarray(start_pose[:2], float)) ** 2, axis=1)))
            centre, wl, wr, kappa = (np.roll(a, -i0, axis=0) for a in (centre, wl, wr, kappa))
            psi = np.unwrap(np.roll(psi, -i0))
        psi = psi - 2.0 * np.pi * np.round(psi[0] / (2.0 * np.pi))  # psi[0] in [-pi, pi]
        ds = length / n if closed else length / (n - 1)
        empty = _empty_cones()
        return cls(
            name=name,
            centre=centre,
            width_left=wl,
            width_right=wr,
            closed=closed,
            cones_left=empty if cl is None else cl,
            cones_right=empty if cr is None else cr,
            cones_orange=empty if co is None else co,
            start_pose=start_pose,
            s=np.arange(n) * ds,
            psi=psi,
            kappa=kappa,
            length=length,
        )

    # ----------------------------------------------------------------------------- derived
    @property
    def n(self) -> int:
        """Number of centre-line samples."""
        return len(self.centre)

    @property
    def spacing(self) -> float:
        """Arc-length spacing of the samples (m)."""
        return self.length / (self.n if self.closed else self.n - 1)

    @cached_property
    def normal(self) -> np.ndarray:
        """Unit normals pointing to the left of the driving direction, (N, 2)."""
        return np.column_stack([-np.sin(self.psi), np.cos(self.psi)])

    @cached_property
    def left_boundary(self) -> np.ndarray:
        """Left boundary polyline, centre + width_left * normal, (N, 2)."""
        return _frozen(self.centre + self.width_left[:, None] * self.normal)

    @cached_property
    def right_boundary(self) -> np.ndarray:
        """Right boundary polyline, centre - width_right * normal, (N, 2)."""
        return _frozen(self.centre - self.width_right[:, None] * self.normal)

    @cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centre-line segments: start points, vectors, start and end arc lengths."""
        a = self.centre
        b = np.roll(a, -1, axis=0) if self.closed else a[1:]
        a = a if self.closed else a[:-1]
        s0 = self.s if self.closed else self.s[:-1]
        s1 = np.append(self.s[1:], self.length) if self.closed else self.s[1:]
        return a, b - a, s0, s1

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.centre)

    @cached_property
    def _closing_psi(self) -> float:
        return float(self.psi[-1] + wrap_angle(self.psi[0] - self.psi[-1]))

    @cached_property
    def _seg(self) -> _Segments:
        """The segments by component, with squared lengths, unit vectors and arc-length steps."""
        a, d, s0, s1 = self._segments
        l2 = np.maximum(np.sum(d * d, axis=-1), 1e-12)
        u = d / np.sqrt(l2)[:, None]
        cols = (a[:, 0], a[:, 1], d[:, 0], d[:, 1], l2, u[:, 0], u[:, 1], s0, s1 - s0)
        return _Segments(*(np.ascontiguousarray(c) for c in cols))

    @cached_property
    def _width_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, width_left, width_right) as :meth:`interpolate` reads them (closed: wrapped)."""
        xp, wl, wr = self.s, self.width_left, self.width_right
        if self.closed:
            xp, wl, wr = np.append(xp, self.length), np.append(wl, wl[0]), np.append(wr, wr[0])
        return xp, wl, wr

    # ----------------------------------------------------------------------------- queries
    def _nearest(self, q, cand):
        """Nearest point of candidate segments to each point ``q`` (M, 2): (segment, t, foot,
        position of the best candidate). ``cand`` is a slice (the same segments for every
        point) or an (M, K) array of segment indices."""
        g = self._seg
        qx, qy = q[:, 0:1], q[:, 1:2]
        ax, ay, dx, dy = g.ax[cand], g.ay[cand], g.dx[cand], g.dy[cand]
        t = np.minimum(np.maximum(((qx - ax) * dx + (qy - ay) * dy) / g.l2[cand], 0.0), 1.0)
        fx, fy = ax + t * dx, ay + t * dy
        ex, ey = qx - fx, qy - fy
        best = np.argmin(ex * ex + ey * ey, axis=1)
        k = t.shape[1]
        flat = np.arange(len(q)) * k + best
        seg = best + cand.start if isinstance(cand, slice) else cand.reshape(-1)[flat]
        foot = np.column_stack([fx.reshape(-1)[flat], fy.reshape(-1)[flat]])
        return seg, t.reshape(-1)[flat], foot, best

    def _nearest_global(self, q):
        """(segment, t, foot): the segments beside the nearest centre-line samples (k-d tree)."""
        k = min(4, self.n)
        _, vid = self._tree.query(q, k=k)
        vid = np.asarray(vid).reshape(len(q), k)
        cand = np.concatenate([vid - 1, vid], axis=1)
        n_seg = len(self._seg.ax)
        cand = np.mod(cand, n_seg) if self.closed else np.clip(cand, 0, n_seg - 1)
        return self._nearest(q, cand)[:3]

    def _nearest_window(self, q, s_guess, window_m: float, edge: int = 0):
        """(segment, t, foot, failed) within ``window_m`` of ``s_guess`` (scalar or (M,)).

        ``failed`` marks the points whose nearest point lies on the window's edge where the
        centre line goes on beyond it, so that the true nearest may lie outside: the window's
        first or last vertex (``edge`` = 0), or any of its first or last ``edge`` segments.
        """
        n_seg = len(self._seg.ax)
        half = max(2, int(np.ceil(window_m / self.spacing)))
        if np.ndim(s_guess) == 0:
            i0 = int(np.floor(self._wrap_s(s_guess) / self.spacing))
            lo, hi = i0 - half, i0 + half + 1
            if not self.closed:
                lo, hi = max(lo, 0), min(hi, n_seg)
            if 0 <= lo < hi <= n_seg:  # one run of segments for every point: a slice
                seg, t, foot, _ = self._nearest(q, slice(lo, hi))
                first = lo if self.closed or lo > 0 else -n_seg
                last = hi - 1 if self.closed or hi < n_seg else 2 * n_seg
                return seg, t, foot, _on_edge(seg - first, last - seg, t, edge)
        sg = np.broadcast_to(np.asarray(s_guess, dtype=float), (len(q),))
        i0 = np.floor(self._wrap_s(sg) / self.spacing).astype(int)
        cand = i0[:, None] + np.arange(-half, half + 1)[None, :]
        cand = np.mod(cand, n_seg) if self.closed else np.clip(cand, 0, n_seg - 1)
        seg, t, foot, best = self._nearest(q, cand)
        if self.closed:
            return seg, t, foot, _on_edge(best, 2 * half - best, t, edge)
        first = np.where(cand[:, 0] > 0, cand[:, 0], -n_seg)
        last = np.where(cand[:, -1] < n_seg - 1, cand[:, -1], 2 * n_seg)
        return seg, t, foot, _on_edge(seg - first, last - seg, t, edge)

    def _project_full(self, xy, s_guess=None, window_m: float | None = None):
        """Nearest centre-line point: (s, e_lat, segment index, beyond-the-end flag) per point.

        With ``s_guess``: the segments within :data:`NARROW_WINDOW_M` of the guess; for the
        points whose nearest point lies on that window's edge, those within ``window_m``; where
        that fails too, the global search (not on a self-crossing track, whose laps only the
        guess tells apart).
        """
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        g = self._seg
        n_seg = len(g.ax)
        if s_guess is None:
            seg, tb, fb = self._nearest_global(q)
        else:
            window = 10.0 if window_m is None else float(window_m)
            narrow = min(window, NARROW_WINDOW_M)
            edge = NARROW_EDGE if window > narrow else 0
            seg, tb, fb, failed = self._nearest_window(q, s_guess, narrow, edge)
            if window > narrow and failed.any():
                idx = np.nonzero(failed)[0]
                sg = s_guess if np.ndim(s_guess) == 0 else np.broadcast_to(s_guess, len(q))[idx]
                seg[idx], tb[idx], fb[idx], failed[idx] = self._nearest_window(q[idx], sg, window)
            if failed.any() and not self.self_crossing:
                idx = np.nonzero(failed)[0]
                seg[idx], tb[idx], fb[idx] = self._nearest_global(q[idx])
        s = g.s0[seg] + tb * g.ds[seg]
        if self.closed:
            s = np.mod(s, self.length)
        ux, uy = g.ux[seg], g.uy[seg]
        rx, ry = q[:, 0] - fb[:, 0], q[:, 1] - fb[:, 1]
        e_lat = ux * ry - uy * rx
        beyond = np.zeros(len(q), dtype=bool)
        if not self.closed:
            tol = 1e-9
            along = ux * rx + uy * ry
            beyond = ((seg == 0) & (tb <= 0.0) & (along < -tol)) | (
                (seg == n_seg - 1) & (tb >= 1.0) & (along > tol)
            )
        return s, e_lat, seg, beyond

    def project(self, xy, s_guess=None, window_m: float | None = None):
        """Arc length, signed lateral error (left positive) and segment index of point(s) ``xy``.

        ``xy`` is (2,) or (M, 2); a single point gives scalars. The index is that of the
        centre-line sample starting the nearest segment. With ``s_guess`` (scalar or (M,)) only
        the centre line within ``window_m`` (default 10 m) of it is searched.
        """
        s, e, idx, _ = self._project_full(xy, s_guess, window_m)
        if np.ndim(xy) == 1:
            return float(s[0]), float(e[0]), int(idx[0])
        return s, e, idx

    def _wrap_s(self, s):
        s = np.asarray(s, dtype=float)
        return np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)

    def interpolate(self, s) -> TrackSample:
        """Centre point, continuous heading, curvature and widths at arc length(s) ``s``.

        Closed tracks wrap (the heading keeps turning over laps); open tracks clamp to [0, length].
        """
        s_in = np.asarray(s, dtype=float)
        sw = self._wrap_s(s_in)
        xp = self.s
        cols = [self.centre[:, 0], self.centre[:, 1], self.psi, self.kappa]
        cols += [self.width_left, self.width_right]
        if self.closed:
            xp = np.append(xp, self.length)
            cols = [np.append(c, c[0]) for c in cols]
            cols[2][-1] = self._closing_psi
        x, y, psi, kappa, wl, wr = (np.interp(sw, xp, c) for c in cols)
        if self.closed:
            laps = np.floor(s_in / self.length)
            psi = psi + laps * (self._closing_psi - self.psi[0])
        return TrackSample(
            s=sw, xy=np.stack([x, y], axis=-1), psi=psi, kappa=kappa, width_left=wl, width_right=wr
        )

    def heading_error(self, psi_car, s):
        """Car heading minus centre-line heading at ``s``, wrapped to [-pi, pi)."""
        return wrap_angle(np.asarray(psi_car, dtype=float) - self.interpolate(s).psi)

    def local_window(
        self,
        pose_xy,
        yaw: float,
        n_points: int = 40,
        spacing_m: float = 1.0,
        horizon_m: float | None = None,
        s_guess: float | None = None,
    ) -> LocalPath:
        """The next ``n_points`` centre-line points from the car's projection, in the car frame.

        Points are ``spacing_m`` apart in arc length (``horizon_m / (n_points - 1)`` when a
        horizon is given), the first at the car's projection onto the centre line.
        """
        if horizon_m is not None:
            spacing_m = float(horizon_m) / max(n_points - 1, 1)
        s0, _, _ = self.project(np.asarray(pose_xy, dtype=float).reshape(2), s_guess)
        s_raw = s0 + spacing_m * np.arange(n_points)
        valid = np.ones(n_points, dtype=bool) if self.closed else s_raw <= self.length + 1e-9
        smp = self.interpolate(s_raw)
        c, sn = np.cos(yaw), np.sin(yaw)
        rel = smp.xy - np.asarray(pose_xy, dtype=float).reshape(2)
        xy_car = np.column_stack([c * rel[:, 0] + sn * rel[:, 1], -sn * rel[:, 0] + c * rel[:, 1]])
        dpsi = smp.psi - yaw
        dpsi = dpsi - dpsi[0] + wrap_angle(dpsi[0])
        return LocalPath(
            s=smp.s,
            xy=xy_car,
            psi=dpsi,
            kappa=smp.kappa,
            width_left=smp.width_left,
            width_right=smp.width_right,
            valid=valid,
        )

    def inside(self, xy, margin: float = 0.0, s_guess=None):
        """Whether point(s) lie within the boundaries shrunk by ``margin``; past an open end: no."""
        ok = self.project_inside(xy, s_guess, margin=margin)[3]
        return bool(ok[0]) if np.ndim(xy) == 1 else ok

    def project_inside(self, xy, s_guess=None, window_m: float | None = None, margin: float = 0.0):
        """:meth:`project` and :meth:`inside` of points ``xy`` (M, 2) in one search: arc length,
        lateral error, segment index and whether each point lies within the boundaries."""
        s, e, seg, beyond = self._project_full(xy, s_guess, window_m)
        xp, wl, wr = self._width_table
        sw = self._wrap_s(s)
        ok = (e >= -np.interp(sw, xp, wr) + margin) & (e <= np.interp(sw, xp, wl) - margin)
        return s, e, seg, ok & ~beyond

    # ----------------------------------------------------------------------------- checks
    def validate(self, source: str | Path | None = None) -> None:
        """Raise :class:`TrackFileError` for too few points, bad values or crossing boundaries."""
        if self.n < MIN_CENTRE_POINTS:
            raise TrackFileError(
                source, f"needs at least {MIN_CENTRE_POINTS} points, got {self.n}", "centre"
            )
        for name in ("centre", "width_left", "width_right", "s", "psi", "kappa"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise TrackFileError(source, "contains non-finite values", name)
        for name in ("cones_left", "cones_right", "cones_orange"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise TrackFileError(source, "contains non-finite values", name)
        for name in ("width_left", "width_right"):
            w = getattr(self, name)
            if np.any(w <= 0.0):
                i = int(np.argmin(w))
                raise TrackFileError(
                    source, f"must be positive (got {w[i]:.3g} m at s = {self.s[i]:.1f} m)", name
                )
        if not (self.length > 0.0 and np.all(np.diff(self.s) > 0.0)):
            raise TrackFileError(source, "arc length must increase along the centre line", "s")
        if self.self_crossing:
            return
        for side, fold in (
            ("left", self.width_left * self.kappa),
            ("right", -self.width_right * self.kappa),
        ):
            if np.any(fold >= 1.0):
                i = int(np.argmax(fold))
                radius = 1.0 / abs(self.kappa[i])
                raise TrackFileError(
                    source,
                    f"{side} boundary folds back at s = {self.s[i]:.1f} m (width"
                    f" {fold[i] * radius:.2f} m exceeds the corner radius {radius:.2f} m)",
                    "boundaries",
                )
        hits = find_crossings(
            [(self.left_boundary, self.closed), (self.right_boundary, self.closed)]
        )
        if hits:
            pi, pj, si_, _ = hits[0]
            what = {(0, 0): "left boundary crosses itself", (1, 1): "right boundary crosses itself"}
            msg = what.get((pi, pj), "left and right boundaries cross each other")
            k = min(si_, self.n - 1)
            x, y = self.centre[k]
            raise TrackFileError(
                source,
                f"{msg} near ({x:.1f}, {y:.1f}) m, s = {self.s[k]:.1f} m"
                f" ({len(hits)} crossing segment pairs)",
                "boundaries",
            )


def _as_points(a, label: str, source, min_count: int) -> np.ndarray:
    """An (N, 2) finite float array with at least ``min_count`` rows, else TrackFileError."""
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrackFileError(source, f"must be numeric (x, y) pairs ({exc})", label) from None
    if arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise TrackFileError(
            source, f"must be a list of (x, y) pairs, got shape {arr.shape}", label
        )
    if not np.all(np.isfinite(arr)):
        raise TrackFileError(source, "contains non-finite values", label)
    if len(arr) < min_count:
        raise TrackFileError(source, f"needs at least {min_count} points, got {len(arr)}", label)
    return arr
