"""Centre line from cone positions: cone ordering, midpoints, the closed-loop rule, the driving
direction and the extension of open layouts by orange cones and the start pose.

Conventions: SI units, radians; blue cones on the left of the driving direction, yellow on the
right.
"""

from __future__ import annotations

import numpy as np

from festgp.track.polyline import (
    dedupe,
    nearest_on_polyline,
    polyline_arc,
    signed_offsets,
    step_lengths,
)

CONE_MERGE_M = 0.1
"""Cones closer than this are one cone (m)."""

# closed-loop rule and open-layout extension, steps 2 and 5 of :func:`centre_from_cones`
CLOSED_GAP_SPACINGS = 3.0
CLOSED_GAP_MIN_M = 8.0
CLOSED_GAP_MAX_FRACTION = 0.1
CLOSED_MAX_TURN_DEG = 45.0
STAGING_MAX_M = 30.0
STOP_ZONE_MARGIN_M = 5.0


def order_cones(cones: np.ndarray, start_xy=None) -> np.ndarray:
    """Cones in driving order: the given order unless a nearest-neighbour chain is much shorter.

    Near-duplicates (closer than ``CONE_MERGE_M``) are merged. The nearest-neighbour chain
    starts from the cone nearest ``start_xy`` (else the first given cone); it replaces the given
    order when its length is below 0.8 of the given order's (the given order then zig-zags).
    """
    pts = dedupe(np.asarray(cones, dtype=float), CONE_MERGE_M)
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
    if polyline_arc(greedy, False)[1] < 0.8 * polyline_arc(pts, False)[1]:
        return greedy
    return pts


def _cone_midpoints(left: np.ndarray, right: np.ndarray, closed: bool) -> np.ndarray:
    """Midpoints between each cone and the nearest point of the other boundary, in track order.

    Each midpoint is keyed by the mean of its two boundary arc fractions (wrapped for closed
    tracks); points closer than 0.3 m are merged.
    """
    cum_l, tot_l = polyline_arc(left, closed)
    cum_r, tot_r = polyline_arc(right, closed)
    foot_r, arc_r, _ = nearest_on_polyline(left, right, closed)
    foot_l, arc_l, _ = nearest_on_polyline(right, left, closed)
    mids = np.vstack([(left + foot_r) / 2.0, (right + foot_l) / 2.0])
    f_l = np.concatenate([cum_l, arc_l]) / tot_l
    f_r = np.concatenate([arc_r, cum_r]) / tot_r
    if closed:
        diff = (f_r - f_l + 0.5) % 1.0 - 0.5
        key = (f_l + diff / 2.0) % 1.0
    else:
        key = (f_l + f_r) / 2.0
    order = np.argsort(key, kind="stable")
    return dedupe(mids[order], 0.3, closed)


def _chain_closes(chain: np.ndarray) -> bool:
    """Closed-loop rule for one ordered cone chain (see :func:`centre_from_cones`)."""
    steps = step_lengths(chain)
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
    _, lateral = signed_offsets(orange, mids, False)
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
        out.append(dedupe(np.vstack([pre, cones, post]), CONE_MERGE_M))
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
    orange = np.zeros((0, 2)) if orange is None else np.asarray(orange, dtype=float).reshape(-1, 2)
    start_xy = None if start_pose is None else np.asarray(start_pose[:2], dtype=float)
    left_o = order_cones(left, start_xy)
    right_o = order_cones(right, start_xy)
    half = float(np.median(nearest_on_polyline(left_o, right_o, False)[2])) / 2.0
    if closed is None:
        closed = _chain_closes(left_o) and _chain_closes(right_o)
        if closed and len(orange):
            d_left = nearest_on_polyline(orange, left_o, True)[2]
            d_right = nearest_on_polyline(orange, right_o, True)[2]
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
    if np.mean(signed_offsets(left_o, mids, closed)[1]) < 0.0:  # blue must be on the left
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
