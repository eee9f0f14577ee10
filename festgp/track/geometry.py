"""Track geometry: centre line at uniform arc length, widths, cones, projection, track limits.

Conventions: SI units, radians; the lateral error and the left width are positive to the LEFT of
the driving direction; headings are counter-clockwise from the world x axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy import interpolate as si
from scipy.spatial import cKDTree

from festgp.errors import TrackFileError

DEFAULT_SPACING_M = 0.5
"""Default arc-length spacing of the resampled centre line (m)."""

CENTRE_SMOOTHING_M = 0.5
"""Default smoothing-spline bandwidth for a given centre line (m): close to interpolation."""

CONE_SMOOTHING_M = 2.0
"""Default smoothing-spline bandwidth for cone midpoints (m): curvature ripple from 0.1 m cone
noise stays about 0.01 1/m, and a 5 m radius comes out about 3 % tighter."""

CLOSED_GAP_SPACINGS = 3.0
CLOSED_GAP_MIN_M = 8.0
CLOSED_GAP_MAX_FRACTION = 0.1
CLOSED_MAX_TURN_DEG = 45.0
CROSSING_TOL_M = 1e-6
MIN_CENTRE_POINTS = 4
MIN_CONES_PER_SIDE = 3
STAGING_MAX_M = 30.0
STOP_ZONE_MARGIN_M = 5.0
CONE_MERGE_M = 0.1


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
            s, length, psi, kappa = _derive_from_points(centre, self.closed)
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
        inputs (TUM files: 5 m) from overshooting. A closed track starts (s = 0) at the sample
        nearest ``start_pose`` when one is given.
        """
        pts = _as_points(centre, "centre", source, MIN_CENTRE_POINTS)
        if smoothing_m is None:
            smoothing_m = max(CENTRE_SMOOTHING_M, float(np.median(_steps(pts))))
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
        fit = _fit_resample(pts, closed, spacing_m, smoothing_m, widths)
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
            distinct = len(_dedupe(pts, CONE_MERGE_M))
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
            centre_rs, psi, kappa, length, _ = _fit_resample(
                mids, closed, spacing_m, smoothing_m, []
            )
            wl = _nearest_on_polyline(centre_rs, left_b, closed)[2]
            wr = _nearest_on_polyline(centre_rs, right_b, closed)[2]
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

    # ----------------------------------------------------------------------------- queries
    def _project_full(self, xy, s_guess=None, window_m: float | None = None):
        """Nearest centre-line point: (s, e_lat, segment index, beyond-the-end flag) per point."""
        q = np.asarray(xy, dtype=float).reshape(-1, 2)
        a, d, s0, s1 = self._segments
        n_seg = len(a)
        if s_guess is None:
            k = min(4, self.n)
            _, vid = self._tree.query(q, k=k)
            vid = np.asarray(vid).reshape(len(q), k)
            cand = np.concatenate([vid - 1, vid], axis=1)
        else:
            window = 10.0 if window_m is None else float(window_m)
            half = max(2, int(np.ceil(window / self.spacing)))
            sg = np.broadcast_to(np.asarray(s_guess, dtype=float), (len(q),))
            i0 = np.floor(self._wrap_s(sg) / self.spacing).astype(int)
            cand = i0[:, None] + np.arange(-half, half + 1)[None, :]
        cand = np.mod(cand, n_seg) if self.closed else np.clip(cand, 0, n_seg - 1)
        aa, dd = a[cand], d[cand]
        l2 = np.maximum(np.sum(dd * dd, axis=-1), 1e-12)
        t = np.clip(np.sum((q[:, None, :] - aa) * dd, axis=-1) / l2, 0.0, 1.0)
        foot = aa + t[..., None] * dd
        dist2 = np.sum((q[:, None, :] - foot) ** 2, axis=-1)
        best = np.argmin(dist2, axis=1)
        rows = np.arange(len(q))
        seg, tb, fb = cand[rows, best], t[rows, best], foot[rows, best]
        s = s0[seg] + tb * (s1[seg] - s0[seg])
        if self.closed:
            s = np.mod(s, self.length)
        direction = d[seg] / np.sqrt(l2[rows, best])[:, None]
        r = q - fb
        e_lat = direction[:, 0] * r[:, 1] - direction[:, 1] * r[:, 0]
        along = np.sum(direction * r, axis=1)
        beyond = np.zeros(len(q), dtype=bool)
        if not self.closed:
            tol = 1e-9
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
        s, e, _, beyond = self._project_full(xy, s_guess)
        smp = self.interpolate(s)
        ok = (e >= -smp.width_right + margin) & (e <= smp.width_left - margin) & ~beyond
        return bool(ok[0]) if np.ndim(xy) == 1 else ok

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


# --------------------------------------------------------------------------------- helpers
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


def _dedupe(points: np.ndarray, min_sep: float, closed: bool = False) -> np.ndarray:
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


def _polyline_arc(poly: np.ndarray, closed: bool) -> tuple[np.ndarray, float]:
    """Arc length at each vertex and total length (closed: including the closing segment)."""
    seg = np.hypot(*np.diff(poly, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1] + (np.hypot(*(poly[0] - poly[-1])) if closed else 0.0)
    return cum, float(total)


def _nearest_on_polyline(q: np.ndarray, poly: np.ndarray, closed: bool, chunk: int = 2048):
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


def _signed_offsets(q: np.ndarray, poly: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Arc position along ``poly`` and signed lateral offset (left positive) of points ``q``.

    The offset is the component normal to the nearest segment (beyond an open end: normal to the
    end segment).
    """
    feet, arcs, _ = _nearest_on_polyline(q, poly, closed)
    cum, total = _polyline_arc(poly, closed)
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


def _derive_from_points(centre: np.ndarray, closed: bool):
    """Arc length, length, heading and curvature of (nearly uniform) points via a cubic spline."""
    n = len(centre)
    if n < 2:
        return np.zeros(n), 0.0, np.zeros(n), np.zeros(n)
    cum, total = _polyline_arc(centre, closed)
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
    d1, d2 = spl(cum, 1), spl(cum, 2)
    psi = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(
        np.sum(d1 * d1, axis=1), 1e-12
    ) ** 1.5
    return cum, total, psi, kappa


def _smoothing_splines(u: np.ndarray, pts: np.ndarray, period: float | None, bandwidth_m: float):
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


def _fit_resample(points, closed, spacing_m, smoothing_m, values):
    """Smoothing spline of ``points`` (chord-length parameter), resampled uniformly in arc length.

    Heading and curvature come from the spline's analytic derivatives,
    kappa = (x'y'' - y'x'') / |r'|^3. ``values`` (one per input point) are interpolated along
    the spline parameter. Returns centre (N, 2), psi, kappa, length and the resampled values.
    """
    pts = np.asarray(points, dtype=float)
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    if closed and np.hypot(*(pts[-1] - pts[0])) <= 1e-6:
        keep[-1] = False
    pts = pts[keep]
    values = [np.asarray(v, dtype=float)[keep] for v in values]
    u, period = _polyline_arc(pts, closed)
    spl = _smoothing_splines(u, pts, period if closed else None, smoothing_m)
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
    psi = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(
        np.sum(d1 * d1, axis=1), 1e-12
    ) ** 1.5
    if closed:
        out_values = [np.interp(ut, np.append(u, period), np.append(v, v[0])) for v in values]
    else:
        out_values = [np.interp(ut, u, v) for v in values]
    return centre, psi, kappa, length, out_values


# --------------------------------------------------------------------------------- cones
def order_cones(cones: np.ndarray, start_xy=None) -> np.ndarray:
    """Cones in driving order: the given order unless a nearest-neighbour chain is much shorter.

    Near-duplicates (< 0.1 m apart) are merged. The nearest-neighbour chain starts from the
    cone nearest ``start_xy`` (else the first given cone); it replaces the given order when
    its length is below 0.8 of the given order's (the given order then zig-zags).
    """
    pts = _dedupe(np.asarray(cones, dtype=float), CONE_MERGE_M)
    if len(pts) < 3:
        return pts
    start = 0 if start_xy is None else int(np.argmin(np.hypot(*(pts - start_xy[:2]).T)))
    remaining = np.ones(len(pts), dtype=bool)
    chain = [start]
    remaining[start] = False
    for _ in range(len(pts) - 1):
        d = np.hypot(*(pts - pts[chain[-1]]).T)
        d[~remaining] = np.inf
        nxt = int(np.argmin(d))
        chain.append(nxt)
        remaining[nxt] = False
    greedy = pts[chain]
    if _polyline_arc(greedy, False)[1] < 0.8 * _polyline_arc(pts, False)[1]:
        return greedy
    return pts


def _steps(poly: np.ndarray) -> np.ndarray:
    return np.hypot(*np.diff(poly, axis=0).T)


def _cone_midpoints(left: np.ndarray, right: np.ndarray, closed: bool) -> np.ndarray:
    """Midpoints between each cone and the nearest point of the other boundary, in track order.

    Each midpoint is keyed by the mean of its two boundary arc fractions (wrapped for closed
    tracks); points closer than 0.3 m are merged.
    """
    cum_l, tot_l = _polyline_arc(left, closed)
    cum_r, tot_r = _polyline_arc(right, closed)
    foot_r, arc_r, _ = _nearest_on_polyline(left, right, closed)
    foot_l, arc_l, _ = _nearest_on_polyline(right, left, closed)
    mids = np.vstack([(left + foot_r) / 2.0, (right + foot_l) / 2.0])
    f_l = np.concatenate([cum_l, arc_l]) / tot_l
    f_r = np.concatenate([arc_r, cum_r]) / tot_r
    if closed:
        diff = (f_r - f_l + 0.5) % 1.0 - 0.5
        key = (f_l + diff / 2.0) % 1.0
    else:
        key = (f_l + f_r) / 2.0
    order = np.argsort(key, kind="stable")
    return _dedupe(mids[order], 0.3, closed)


def _chain_closes(chain: np.ndarray) -> bool:
    """Closed-loop rule for one ordered cone chain (see :func:`centre_from_cones`)."""
    steps = _steps(chain)
    closing = chain[0] - chain[-1]
    gap = float(np.hypot(*closing))
    step = float(np.median(steps))
    close = gap <= max(CLOSED_GAP_SPACINGS * step, CLOSED_GAP_MIN_M)
    close = close and gap <= CLOSED_GAP_MAX_FRACTION * float(steps.sum())
    if close and gap > 2.0 * step:
        for h in (chain[-1] - chain[-2], chain[1] - chain[0]):
            cos = np.dot(h, closing) / max(np.hypot(*h) * gap, 1e-12)
            close = close and cos >= np.cos(np.radians(CLOSED_MAX_TURN_DEG))
    return bool(close)


def _signed_area(chain: np.ndarray) -> float:
    x, y = chain[:, 0], chain[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _extend_with_orange(left, right, mids, orange, half_width):
    """Append orange cones lying beyond an open chain's ends to the side they are on."""
    if len(orange) == 0:
        return left, right
    _, lateral = _signed_offsets(orange, mids, False)
    ends = [mids[0], mids[-1]]
    tangents = [mids[1] - mids[0], mids[-1] - mids[-2]]
    along = []
    for p in orange:
        before = np.dot(p - ends[0], tangents[0]) / np.hypot(*tangents[0])
        after = np.dot(p - ends[1], tangents[1]) / np.hypot(*tangents[1])
        along.append((before, after))
    along = np.array(along)
    beyond_start = along[:, 0] < -0.5
    beyond_end = along[:, 1] > 0.5
    side_ok = (np.abs(lateral) >= 0.7 * half_width) & (np.abs(lateral) <= 2.0 * half_width)
    out = []
    for sign, cones in ((1.0, left), (-1.0, right)):
        sel = side_ok & (np.sign(lateral) == sign)
        pre = orange[sel & beyond_start]
        post = orange[sel & beyond_end]
        pre = pre[np.argsort(along[sel & beyond_start, 0])]
        post = post[np.argsort(along[sel & beyond_end, 1])]
        out.append(_dedupe(np.vstack([pre, cones, post]), 0.1))
    return out[0], out[1]


def centre_from_cones(left, right, orange=None, closed: bool | None = None, start_pose=None):
    """Centre-line points from blue (left) and yellow (right) cones.

    1. Each side is put in order (:func:`order_cones`).
    2. Closed-loop rule (when ``closed`` is None): closed when BOTH cone chains close, i.e. the
       gap between a chain's first and last cone is at most max(3 x its median cone spacing,
       8 m) and at most 10 % of its length, and the closing segment (when longer than two
       spacings) is within 45 deg of the chain's headings at both ends; and fewer than two
       orange cones lie farther than (track width + 5 m) from both chains (such cones mark a
       stopping zone past an open straight).
    3. Both chains get the same sense of travel (closed: the right one also starts beside the
       left one); midpoints: every cone paired with the nearest point of the other side's
       polyline, sorted along the track (:func:`_cone_midpoints`).
    4. Driving direction: if the blue cones lie on the right of the chain, all is reversed.
    5. Open layouts: orange cones beyond either end (and 0.7 to 2 half-widths to a side) extend
       that side's boundary (acceleration stopping zone, start gate); a start pose up to 30 m
       before the first midpoint (and between the lanes) extends the chain and both
       boundaries straight back to 1 m behind it.

    Returns (midpoints (M, 2), left boundary, right boundary, closed); the boundaries are the
    ordered cone polylines that the widths are measured to.
    """
    orange = _empty_cones() if orange is None else np.asarray(orange, dtype=float).reshape(-1, 2)
    start_xy = None if start_pose is None else np.asarray(start_pose[:2], dtype=float)
    left_o = order_cones(left, start_xy)
    right_o = order_cones(right, start_xy)
    half = float(np.median(_nearest_on_polyline(left_o, right_o, False)[2])) / 2.0
    if closed is None:
        closed = _chain_closes(left_o) and _chain_closes(right_o)
        if closed and len(orange):
            d_left = _nearest_on_polyline(orange, left_o, True)[2]
            d_right = _nearest_on_polyline(orange, right_o, True)[2]
            far = np.minimum(d_left, d_right) > 2.0 * half + STOP_ZONE_MARGIN_M
            closed = int(np.count_nonzero(far)) < 2
    if closed:  # same sense of travel, right chain starting beside the left one
        if np.sign(_signed_area(left_o)) != np.sign(_signed_area(right_o)):
            right_o = right_o[::-1]
        i0 = int(np.argmin(np.hypot(*(right_o - left_o[0]).T)))
        right_o = np.roll(right_o, -i0, axis=0)
    elif np.dot(left_o[-1] - left_o[0], right_o[-1] - right_o[0]) < 0.0:
        right_o = right_o[::-1]
    mids = _cone_midpoints(left_o, right_o, closed)
    if np.mean(_signed_offsets(left_o, mids, closed)[1]) < 0.0:  # blue must be on the left
        mids, left_o, right_o = mids[::-1], left_o[::-1], right_o[::-1]
    if not closed and len(orange):
        left_o, right_o = _extend_with_orange(left_o, right_o, mids, orange, half)
        mids = _cone_midpoints(left_o, right_o, False)
    if not closed and start_xy is not None:
        tangent = (mids[1] - mids[0]) / np.hypot(*(mids[1] - mids[0]))
        rel = start_xy - mids[0]
        along = float(np.dot(rel, tangent))
        lateral = float(tangent[0] * rel[1] - tangent[1] * rel[0])
        if -STAGING_MAX_M <= along < 0.0 and abs(lateral) <= half:
            shift = (along - 1.0) * tangent
            mids = np.vstack([mids[0] + shift, mids])
            left_o = np.vstack([left_o[0] + shift, left_o])
            right_o = np.vstack([right_o[0] + shift, right_o])
    return mids, left_o, right_o, bool(closed)
