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
from scipy.spatial import cKDTree

from festgp.errors import TrackFileError
from festgp.track.cone_checks import (
    DEFAULT_CAR_WIDTH_M,
    DEFAULT_MIN_WIDTH_M,
    SWAP_RUN,
    UNUSED_MAX_FRACTION,
    WIDTH_MARGIN_M,
    _check_map,
)
from festgp.track.cone_frame import (
    FRAME_SMOOTHING_M,
    OPEN_EXTEND_M,
    ROUGH_SMOOTHING_M,
    SAMPLE_M,
    _extend_open,
    _project_all,
    _resample,
)
from festgp.track.cone_gates import (
    BLUE,
    GATE_MAX_M,
    GATE_MIN_M,
    MERGE_M,
    ORANGE,
    ROW_MAX_M,
    ROW_MIN_ANGLE,
    YELLOW,
    _delaunay_edges,
    _gates,
    correct_colours,
    merge_cones,
)
from festgp.track.cone_sides import REFINE_ITERATIONS, SIDE_GAP, _refine
from festgp.track.cone_walk import (
    ANGLE_SCALE,
    CLOSE_MIN_M,
    CROSS_COST,
    DISTANCE_SCALE_M,
    GATE_MAX_ANGLE,
    HEADING_AGREE,
    LOOKAHEAD,
    SAME_COLOUR_COST,
    STEP_MAX_ANGLE,
    STEP_MAX_M,
    _start_gate,
    _travel,
    _walk,
)

__all__ = [
    "ANGLE_SCALE",
    "BLUE",
    "CLOSE_MIN_M",
    "CROSS_COST",
    "DEFAULT_CAR_WIDTH_M",
    "DEFAULT_MIN_WIDTH_M",
    "DISTANCE_SCALE_M",
    "FRAME_SMOOTHING_M",
    "GATE_MAX_ANGLE",
    "GATE_MAX_M",
    "GATE_MIN_M",
    "HEADING_AGREE",
    "LOOKAHEAD",
    "MERGE_M",
    "OPEN_EXTEND_M",
    "ORANGE",
    "REFINE_ITERATIONS",
    "ROUGH_SMOOTHING_M",
    "ROW_MAX_M",
    "ROW_MIN_ANGLE",
    "SAME_COLOUR_COST",
    "SAMPLE_M",
    "SIDE_GAP",
    "STAGING_MAX_M",
    "STEP_MAX_ANGLE",
    "STEP_MAX_M",
    "SWAP_RUN",
    "UNUSED_MAX_FRACTION",
    "WIDTH_MARGIN_M",
    "YELLOW",
    "ConeCentre",
    "centre_from_cone_map",
    "correct_colours",
    "merge_cones",
]

STAGING_MAX_M = 30.0
"""A start pose up to this far before an open layout's first centre point extends it (m)."""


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
