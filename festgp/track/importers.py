"""Track files: fssim YAML, eufs / FSDS cone CSV and TUM racetrack-database centre-line CSV.

The format is recognised from the content. Every malformed file raises one
:class:`~festgp.errors.TrackFileError` naming the file and the field at fault.
"""

from __future__ import annotations

import csv
import io
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from festgp.errors import TrackFileError
from festgp.track.builtin import builtin_track, is_builtin_name, skidpad
from festgp.track.geometry import DEFAULT_SPACING_M, MIN_CONES_PER_SIDE, Track
from festgp.yamlconfig import safe_load

EUFS_COLUMNS = ("tag", "x", "y", "direction", "x_variance", "y_variance", "xy_covariance")
CONE_TAGS = {"blue", "yellow", "orange", "big_orange"}
IGNORED_TAGS = {"midpoint", "unknown"}
TUM_COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")

_EUFS_FIELDS = {
    "cones_left": "blue",
    "cones_right": "yellow",
    "cones_orange": "orange",
    "cones_left, cones_right": "blue, yellow",
}
RING_SPREAD_M = 0.45
"""Largest radius spread (standard deviation) of a skidpad's inner cone ring (m)."""
_TUM_FIELDS = {"centre": "x_m, y_m", "width_left": "w_tr_left_m", "width_right": "w_tr_right_m"}


def load_track(name_or_path: str | Path, spacing_m: float = DEFAULT_SPACING_M) -> Track:
    """A built-in layout by name (see :mod:`festgp.track.builtin`) or a track file.

    Files: fssim YAML, eufs CSV (with header), FSDS CSV (eufs columns, no header) or TUM
    racetrack-database CSV. Cone layouts that form two pairs of concentric rings are read as a
    skidpad (:func:`skidpad_from_cones`); ``midpoint`` rows of eufs files are ignored.
    """
    if isinstance(name_or_path, str) and is_builtin_name(name_or_path):
        if not Path(name_or_path).exists():
            return builtin_track(name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise TrackFileError(path, "no such file, and not a built-in track name")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackFileError(path, f"cannot read the file ({exc})") from None
    fmt = detect_format(text)
    if fmt == "tum":
        return _load_tum(path, text, spacing_m)
    if fmt in ("eufs", "fsds"):
        return _load_cone_csv(path, text, fmt == "eufs", spacing_m)
    if fmt == "fssim":
        return _load_fssim(path, text, spacing_m)
    raise TrackFileError(
        path,
        "unrecognised track format (expected fssim YAML, eufs/FSDS cone CSV or TUM CSV)",
    )


def detect_format(text: str) -> str | None:
    """``"tum"``, ``"eufs"``, ``"fsds"``, ``"fssim"`` or None, from the file's first line."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        return None
    first = lines[0]
    head = first.lstrip("#").replace(" ", "").lower()
    if first.startswith("#") and head.startswith("x_m"):
        return "tum"
    if head.startswith("tag,"):
        return "eufs"
    token = first.split(",")[0].strip().lower()
    if "," in first and token in CONE_TAGS | IGNORED_TAGS | {"car_start"}:
        return "fsds"
    if "," in first and len(first.split(",")) == 4 and _all_numeric(first.split(",")):
        return "tum"
    if any(ln.split(":")[0].strip() in ("cones_left", "cones_right") for ln in lines):
        return "fssim"
    return None


def _all_numeric(tokens) -> bool:
    try:
        [float(t) for t in tokens]
    except ValueError:
        return False
    return True


def _rethrow(path: Path, err: TrackFileError, fields: dict[str, str]) -> TrackFileError:
    return TrackFileError(path, err.reason, fields.get(err.field, err.field))


# ---------------------------------------------------------------------------------- fssim
def _yaml_points(path: Path, data: dict, key: str, required: bool) -> np.ndarray:
    if key not in data or data[key] is None:
        if required:
            raise TrackFileError(path, "missing key", key)
        return np.zeros((0, 2))
    value = data[key]
    if not isinstance(value, list):
        raise TrackFileError(
            path, f"must be a list of [x, y] pairs, got {type(value).__name__}", key
        )
    pts = []
    for i, item in enumerate(value):
        if not isinstance(item, (list, tuple)) or len(item) < 2:
            raise TrackFileError(path, f"entry {i} must be an [x, y] pair, got {item!r}", key)
        try:
            xy = (float(item[0]), float(item[1]))
        except (TypeError, ValueError, OverflowError):
            raise TrackFileError(path, f"entry {i} is not numeric: {item!r}", key) from None
        if not np.all(np.isfinite(xy)):
            raise TrackFileError(path, f"entry {i} is not finite: {item!r}", key)
        pts.append(xy)
    return np.array(pts, dtype=float).reshape(-1, 2)


def _load_fssim(path: Path, text: str, spacing_m: float) -> Track:
    try:
        data = safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise TrackFileError(path, f"invalid YAML{where}") from None
    if not isinstance(data, dict):
        raise TrackFileError(path, "expected a mapping with cones_left and cones_right")
    left = _yaml_points(path, data, "cones_left", True)
    right = _yaml_points(path, data, "cones_right", True)
    orange = np.vstack(
        [
            _yaml_points(path, data, "cones_orange", False),
            _yaml_points(path, data, "cones_orange_big", False),
        ]
    )
    pose = None
    if data.get("starting_pose_front_wing") is not None:
        raw = data["starting_pose_front_wing"]
        try:
            pose = tuple(float(v) for v in raw)
        except (TypeError, ValueError, OverflowError):
            raise TrackFileError(
                path, f"must be [x, y, yaw], got {raw!r}", "starting_pose_front_wing"
            ) from None
        if len(pose) != 3 or not np.all(np.isfinite(pose)):
            raise TrackFileError(
                path, f"must be [x, y, yaw], got {raw!r}", "starting_pose_front_wing"
            )
    return _from_cones(path, left, right, orange, pose, {}, spacing_m)


# ------------------------------------------------------------------------------ eufs/FSDS
def _load_cone_csv(path: Path, text: str, has_header: bool, spacing_m: float) -> Track:
    rows = list(csv.reader(io.StringIO(text)))
    start_line = 1
    if has_header:
        header = [h.strip().lower() for h in rows[0]]
        for col in ("tag", "x", "y"):
            if col not in header:
                raise TrackFileError(path, "missing column in the header line", col)
        cols = {c: header.index(c) for c in header}
        rows = rows[1:]
        start_line = 2
    else:
        cols = {c: i for i, c in enumerate(EUFS_COLUMNS)}
    groups: dict[str, list] = {t: [] for t in CONE_TAGS}
    pose = None
    for lineno, row in enumerate(rows, start=start_line):
        if not row or all(not c.strip() for c in row):
            continue
        tag = row[cols["tag"]].strip().lower()
        if tag in IGNORED_TAGS:
            continue
        if tag not in CONE_TAGS and tag != "car_start":
            raise TrackFileError(path, f"line {lineno}: unknown tag {tag!r}", "tag")
        values = {}
        for col in ("x", "y", "direction") if tag == "car_start" else ("x", "y"):
            if col not in cols or cols[col] >= len(row):
                if col == "direction":
                    values[col] = 0.0
                    continue
                raise TrackFileError(path, f"line {lineno}: missing value", col)
            raw = row[cols[col]].strip()
            try:
                values[col] = float(raw)
            except ValueError:
                raise TrackFileError(path, f"line {lineno}: {raw!r} is not a number", col) from None
            if not np.isfinite(values[col]):
                raise TrackFileError(path, f"line {lineno}: {raw!r} is not finite", col)
        if tag == "car_start":
            pose = (values["x"], values["y"], values["direction"])
        else:
            groups[tag].append((values["x"], values["y"]))
    for tag in ("blue", "yellow"):
        if len(groups[tag]) < MIN_CONES_PER_SIDE:
            raise TrackFileError(
                path, f"needs at least {MIN_CONES_PER_SIDE} cones, got {len(groups[tag])}", tag
            )
    pts = {t: np.array(v, dtype=float).reshape(-1, 2) for t, v in groups.items()}
    orange = np.vstack([pts["orange"], pts["big_orange"]])
    return _from_cones(path, pts["blue"], pts["yellow"], orange, pose, _EUFS_FIELDS, spacing_m)


# ------------------------------------------------------------------------------------ TUM
def _load_tum(path: Path, text: str, spacing_m: float) -> Track:
    data = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) < len(TUM_COLUMNS):
            raise TrackFileError(
                path, f"line {lineno}: expected 4 values, got {len(parts)}", TUM_COLUMNS[len(parts)]
            )
        row = []
        for col, raw in zip(TUM_COLUMNS, parts[: len(TUM_COLUMNS)], strict=True):
            try:
                row.append(float(raw))
            except ValueError:
                raise TrackFileError(path, f"line {lineno}: {raw!r} is not a number", col) from None
        data.append(row)
    arr = np.array(data, dtype=float).reshape(-1, 4)
    try:
        return Track.from_centre(
            path.stem,
            arr[:, :2],
            width_left=arr[:, 3],
            width_right=arr[:, 2],
            closed=True,
            spacing_m=spacing_m,
            source=path,
        )
    except TrackFileError as err:
        raise _rethrow(path, err, _TUM_FIELDS) from None


# ------------------------------------------------------------------------------- cones
def _from_cones(path, left, right, orange, pose, fields, spacing_m) -> Track:
    try:
        sk = skidpad_from_cones(left, right, orange, pose, spacing_m=spacing_m)
        if sk is not None:
            return replace(sk, name=path.stem)
        return Track.from_cones(
            path.stem, left, right, orange, start_pose=pose, spacing_m=spacing_m, source=path
        )
    except TrackFileError as err:
        raise _rethrow(path, err, fields) from None


def _circle_fit(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares circle (Kasa 1976): centre and radius."""
    a = np.column_stack([2.0 * pts, np.ones(len(pts))])
    b = np.sum(pts**2, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:2]
    return centre, float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))


def _two_means_split(r: np.ndarray) -> float:
    """Threshold between two clusters of values (1-D two-means, Lloyd iterations)."""
    split = 0.5 * (float(r.min()) + float(r.max()))
    for _ in range(20):
        lo, hi = r[r < split], r[r >= split]
        if len(lo) == 0 or len(hi) == 0:
            break
        split = 0.5 * (float(lo.mean()) + float(hi.mean()))
    return split


def _ring_pair(pts: np.ndarray):
    """Centre, inner and outer radius of two concentric cone rings, or None.

    Split the radii about a first circle fit into two clusters (two-means), refit the centre on
    the inner ring and split again; require rings at least 1.5 m apart and a tight inner ring
    (radius spread <= RING_SPREAD_M, so cone-map noise of 0.2-0.3 m is accepted).
    """
    if len(pts) < 10:
        return None
    centre, _ = _circle_fit(pts)
    r = np.hypot(*(pts - centre).T)
    split = _two_means_split(r)
    if np.count_nonzero(r < split) < 6:
        return None
    centre, _ = _circle_fit(pts[r < split])
    dist = np.hypot(*(pts - centre).T)
    split = _two_means_split(dist)
    inner, outer = dist[dist < split], dist[dist >= split]
    if len(inner) < 6 or len(outer) < 4 or np.std(inner) > RING_SPREAD_M:
        return None
    if np.median(outer) - np.median(inner) < 1.5:
        return None
    return centre, float(np.median(inner)), float(np.median(outer))


def skidpad_from_cones(left, right, orange=None, start_pose=None, spacing_m=DEFAULT_SPACING_M):
    """A skidpad :class:`Track` when the blue and yellow cones form two pairs of rings, else None.

    The cones are split across their principal axis; each half must be two concentric rings
    (inner radius 5-12 m, lane 1.5-5 m wide) and the lane-centre circles must nearly touch.
    The centre line uses the fitted circle centres with radius half their distance (so the
    circles touch, as in the rules) and the mean ring spacing as lane width.
    Driving direction: perpendicular to the line of centres, towards the side the start pose
    faces; entry length from the start pose, exit length from the farthest orange cone ahead.
    The file's cones are kept.
    """
    pts = np.vstack([left, right])
    if len(pts) < 20:
        return None
    mean = pts.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((pts - mean).T))
    axis = evecs[:, int(np.argmax(evals))]
    proj = (pts - mean) @ axis
    fits = [_ring_pair(pts[proj < 0.0]), _ring_pair(pts[proj >= 0.0])]
    if any(f is None for f in fits):
        return None
    (c1, i1, o1), (c2, i2, o2) = fits
    r1, r2 = (i1 + o1) / 2.0, (i2 + o2) / 2.0
    lane = (o1 - i1 + o2 - i2) / 2.0
    d = float(np.hypot(*(c2 - c1)))
    ok = all(5.0 <= r <= 12.0 for r in (i1, i2)) and 1.5 <= lane <= 5.0
    if not (ok and abs(r1 - r2) < 1.0 and abs(d - (r1 + r2)) < 1.5):
        return None
    u = (c2 - c1) / d
    heading = np.array([-u[1], u[0]])
    origin = (c1 + c2) / 2.0
    if (
        start_pose is not None
        and np.dot(heading, [np.cos(start_pose[2]), np.sin(start_pose[2])]) < 0
    ):
        heading = -heading
    entry = 15.0
    if start_pose is not None:
        entry = float(np.clip(np.dot(origin - np.asarray(start_pose[:2]), heading), 5.0, 40.0))
    exit_m = 20.0
    orange = np.zeros((0, 2)) if orange is None else np.asarray(orange).reshape(-1, 2)
    if len(orange):
        ahead = (orange - origin) @ heading
        if np.any(ahead > 0.0):
            exit_m = float(np.clip(ahead.max(), 10.0, 40.0))
    track = skidpad(
        radius_m=d / 2.0,
        lane_width_m=lane,
        entry_m=entry,
        exit_m=exit_m,
        origin=origin,
        yaw=float(np.arctan2(heading[1], heading[0])),
        spacing_m=spacing_m,
    )
    pose = track.start_pose if start_pose is None else tuple(float(v) for v in start_pose)
    return replace(track, cones_left=left, cones_right=right, cones_orange=orange, start_pose=pose)
