"""The car's progress s along the MPC's path, continuous over laps."""

from __future__ import annotations

from festgp.track.geometry import Track


def project_progress(track: Track, xy, s_prev: float | None) -> float:
    """Arc length of ``xy`` on ``track``, unwrapped over laps to the lap of ``s_prev`` (the
    previous step's progress, also the projection's guess; None: the first step, the arc length
    on the first lap). On an open track the plain arc length."""
    guess = None if s_prev is None else s_prev % track.length
    s, _, _ = track.project(xy, s_guess=guess)
    if s_prev is None or not track.closed:
        return float(s)
    return float(s + track.length * round((s_prev - s) / track.length))
