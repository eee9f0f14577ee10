"""Impossible cone maps (:mod:`festgp.track.cone_map`, step 5): a self-crossing centre line,
swapped sides, a lane narrower than the car, cones beside no lane; each one
:class:`~festgp.errors.TrackFileError` naming the place (s, x, y)."""

from __future__ import annotations

import numpy as np

from festgp.errors import TrackFileError
from festgp.track.cone_frame import _place
from festgp.track.cone_gates import BLUE, ORANGE, YELLOW
from festgp.track.polyline import find_crossings, polyline_arc

SWAP_RUN = 4
"""This many consecutive cones of one side with the other side's colour are a swapped map."""


UNUSED_MAX_FRACTION = 0.25
"""Largest fraction of blue and yellow cones beside no lane before the map is rejected."""


DEFAULT_CAR_WIDTH_M = 1.45
"""Car width when none is given: FEST18 track width 1.20 m plus one tyre width (m)."""


WIDTH_MARGIN_M = 0.25
"""Clearance each side of the car that a lane must leave (m)."""


DEFAULT_MIN_WIDTH_M = DEFAULT_CAR_WIDTH_M + 2.0 * WIDTH_MARGIN_M
"""Narrowest lane accepted by default (m)."""


def _check_crossing(mids: np.ndarray, closed: bool) -> None:
    """A self-crossing centre line (figure-8): TrackFileError naming the place."""
    hits = find_crossings([(mids, closed)])
    if hits:
        k = hits[0][2]
        s = polyline_arc(mids, closed)[0][k]
        raise TrackFileError(
            None,
            f"the centre line crosses itself at {_place(mids, s, closed)} (a figure-8 layout;"
            " only the skidpad may cross itself, and it is recognised by its rings)",
            "cones_left, cones_right",
        )


def _check_sides(label, il, sl, ir, sr, proj, closed):
    """A run of SWAP_RUN cones with the other side's colour: the sides are swapped there."""
    for idx, s, wrong, side in ((il, sl, YELLOW, "left"), (ir, sr, BLUE, "right")):
        bad = label[idx] == wrong
        run = 0
        for k in range(len(bad) + (SWAP_RUN if closed else 0)):
            kk = k % len(bad)
            run = run + 1 if bad[kk] else 0
            if run >= SWAP_RUN:
                k0 = (kk - SWAP_RUN + 1) % len(bad)
                colour = "yellow" if wrong == YELLOW else "blue"
                raise TrackFileError(
                    None,
                    f"{colour} cones on the {side} of the driving direction from"
                    f" {_place(proj, s[k0], closed)} ({SWAP_RUN} or more in a row): blue and"
                    " yellow are swapped there, the start pose faces the wrong way, or the"
                    " track crosses itself (a figure-8)",
                    "cones_left, cones_right",
                )


def _check_map(label, mids, width, used, closed, min_width_m):
    """Narrow lane and cones beside no lane: TrackFileError naming the place."""
    if np.min(width) < min_width_m:
        k = int(np.argmin(width))
        s = polyline_arc(mids, closed)[0][k]
        raise TrackFileError(
            None,
            f"the lane is {width[k]:.2f} m wide at {_place(mids, s, closed)}, narrower than"
            f" the car with its margins ({min_width_m:.2f} m)",
            "cones_left, cones_right",
        )
    coloured = label != ORANGE
    unused = coloured & ~used
    if np.count_nonzero(unused) > UNUSED_MAX_FRACTION * np.count_nonzero(coloured):
        x, y = mids[-1]
        raise TrackFileError(
            None,
            f"{np.count_nonzero(unused)} of {np.count_nonzero(coloured)} blue and yellow cones"
            f" lie beside no lane of the path through the cones (it ends at ({x:.1f}, {y:.1f})"
            " m)",
            "cones_left, cones_right",
        )
