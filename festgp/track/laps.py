"""Laps: start-line crossings from progress along the centre line, and a lap index per sample.

The start line is s = 0 of the track's centre line. :class:`LapCounter` turns a stream of
projected arc lengths into crossing times (the simulator's lap timing); :func:`lap_index` gives
each sample of a driven path the number of the lap it belongs to (lap 0 runs up to the first
crossing), or, without a closed track, the number of its ``lap_s`` time segment.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

PROJECT_CHUNK = 50
"""Samples projected per call in :func:`lap_index` (each chunk guesses from the previous one)."""
PROJECT_WINDOW_M = 15.0
"""Half-width of the arc-length window searched around each guess, m."""


@dataclass
class LapCounter:
    """Start-line crossings from unwrapped progress along the centre line (the line is s = 0).

    Crossing k happens at progress d0 + k L, with d0 the distance from the start pose to the line
    (a start on the line counts as crossing 0 at t = 0). Lap k is the time between crossings k-1
    and k. An open track (acceleration) has one "lap": from the start to its end.
    """

    length_m: float
    closed: bool
    progress_m: float = 0.0
    last_s: float | None = None
    d0_m: float = 0.0
    crossings_s: list = field(default_factory=list)

    def update(self, t: np.ndarray, s: np.ndarray) -> None:
        for ti, si in zip(t, s, strict=True):
            if self.last_s is None:
                self.last_s = float(si)
                if self.closed:
                    self.d0_m = (-si) % self.length_m
                    if self.d0_m < 1.0 or self.d0_m > self.length_m - 1.0:
                        self.d0_m = 0.0
                        self.crossings_s.append(float(ti))
                else:
                    self.crossings_s.append(float(ti))
                    self.d0_m = self.length_m - si - 0.5 - self.length_m
                continue
            ds = si - self.last_s
            if self.closed:
                ds = (ds + 0.5 * self.length_m) % self.length_m - 0.5 * self.length_m
            self.last_s = float(si)
            before = self.progress_m
            self.progress_m += ds
            target = self.d0_m + len(self.crossings_s) * self.length_m
            if before < target <= self.progress_m:
                self.crossings_s.append(float(ti))

    @property
    def laps_completed(self) -> int:
        return max(len(self.crossings_s) - 1, 0)

    @property
    def lap_times(self) -> list[float]:
        t = self.crossings_s
        return [b - a for a, b in itertools.pairwise(t)]


def lap_index(t: np.ndarray, xy: np.ndarray, track=None, lap_s: float = 25.0) -> np.ndarray:
    """Lap index (N,) of samples at times ``t`` (N,) and positions ``xy`` (N, 2).

    With a closed :class:`~festgp.track.Track`: the start-line crossings of the positions
    projected on its centre line, counted by :class:`LapCounter` (lap 0 runs up to the first
    crossing). Otherwise (no track, or an open one): consecutive segments of ``lap_s`` seconds.
    """
    t = np.asarray(t, dtype=float)
    if track is None or not track.closed:
        return np.floor((t - t[0]) / lap_s).astype(int)
    xy = np.asarray(xy, dtype=float)
    step = np.concatenate([[0.0], np.linalg.norm(np.diff(xy, axis=0), axis=1)])
    counter, s_all = LapCounter(track.length, True), [np.atleast_1d(track.project(xy[:1])[0])]
    for lo in range(1, len(xy), PROJECT_CHUNK):  # guess: the last arc length plus the distance
        guess = float(s_all[-1][-1]) + np.cumsum(step[lo : lo + PROJECT_CHUNK])
        s, _, _ = track.project(
            xy[lo : lo + PROJECT_CHUNK], s_guess=guess, window_m=PROJECT_WINDOW_M
        )
        s_all.append(s)
    counter.update(t, np.concatenate(s_all))
    return np.searchsorted(np.asarray(counter.crossings_s), t, side="right").astype(int)
