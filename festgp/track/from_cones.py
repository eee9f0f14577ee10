"""Centre line from cone positions for :meth:`~festgp.track.geometry.Track.from_cones`.

The cones may come in any order, with gaps, duplicates, noise, a few wrong colours and orange
start and stopping-zone cones; the lane is found by :mod:`festgp.track.cone_map` (Delaunay
gates and a walk over their midpoints).

Conventions: SI units, radians; blue cones on the left of the driving direction, yellow on the
right.
"""

from __future__ import annotations

import numpy as np

from festgp.track.cone_map import DEFAULT_MIN_WIDTH_M, STAGING_MAX_M, centre_from_cone_map

CONE_MERGE_M = 0.1
"""Cones closer than this count once towards the fewest cones a side needs (m)."""

__all__ = ["CONE_MERGE_M", "STAGING_MAX_M", "centre_from_cones"]


def centre_from_cones(
    left,
    right,
    orange=None,
    closed: bool | None = None,
    start_pose=None,
    min_width_m: float = DEFAULT_MIN_WIDTH_M,
):
    """Centre-line points from blue (left) and yellow (right) cones, in any order.

    ``closed`` None: closed when the path through the cones returns to its start. Open layouts:
    the centre runs as far as cones of either side reach (orange stopping-zone cones included);
    a start pose up to ``STAGING_MAX_M`` before the first centre point (and between the lanes)
    extends the centre and both boundaries straight back to 1 m behind it.

    Returns (centre points (M, 2), left boundary, right boundary, closed); the boundaries are
    the cones seen on each side in driving order, the polylines that the widths are measured to.
    Raises :class:`~festgp.errors.TrackFileError` for maps no lane fits (see
    :func:`~festgp.track.cone_map.centre_from_cone_map`).
    """
    res = centre_from_cone_map(
        np.asarray(left, dtype=float),
        np.asarray(right, dtype=float),
        orange,
        closed=closed,
        start_pose=start_pose,
        min_width_m=min_width_m,
    )
    return res.centre, res.left, res.right, res.closed
