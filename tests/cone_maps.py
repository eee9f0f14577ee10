"""Cone maps for the tests: a SLAM-like perturbation of a layout's cones, and maps no lane fits
(a figure-8, a pinched lane). Used by tests/test_cone_map.py and tests/test_bad_inputs.py."""

from __future__ import annotations

import numpy as np

from festgp.track import Track

NOISE_AXIS_M = 0.2 / np.sqrt(2.0)
"""Cone position noise: 0.2 m rms distance (isotropic Gaussian, 0.14 m per axis)."""


def perturb(track: Track, rng: np.random.Generator, noise=NOISE_AXIS_M, flips=0.03, thin=0.2):
    """A SLAM-like cone map of ``track``: shuffled, one side thinned by up to 20 % in runs of up
    to 3 cones, 0.2 m rms position noise, 3 % of the colours flipped, 5 % duplicates and four
    orange start cones on the boundaries at the start pose."""
    blue, yellow = track.cones_left.copy(), track.cones_right.copy()
    s0 = track.project(np.array(track.start_pose[:2]), s_guess=0.0 if track.self_crossing else None)
    side = int(rng.integers(2))
    cones = (blue, yellow)[side]
    s_cone = (
        track.project(cones, s_guess=None)[0] if not track.self_crossing else np.arange(len(cones))
    )
    order = np.argsort(s_cone)
    drop = np.zeros(len(cones), dtype=bool)
    budget = int(thin * len(cones))
    k = int(rng.integers(2))
    while k < len(cones) and budget > 0:
        run = min(int(rng.integers(1, 4)), budget)
        drop[order[k : k + run]] = True
        budget -= run
        k += run + int(rng.integers(2, 6))
    cones = cones[~drop]
    blue, yellow = (cones, yellow) if side == 0 else (blue, cones)
    pts = np.vstack([blue, yellow])
    colour = np.r_[np.zeros(len(blue), int), np.ones(len(yellow), int)]
    flip = rng.choice(len(pts), round(flips * len(pts)), replace=False)
    colour[flip] = 1 - colour[flip]
    dup = rng.choice(len(pts), max(1, round(0.05 * len(pts))), replace=False)
    pts = np.vstack([pts, pts[dup] + rng.normal(0.0, 0.05, (len(dup), 2))])
    colour = np.r_[colour, colour[dup]]
    pts = pts + rng.normal(0.0, noise, pts.shape)
    at = track.interpolate(np.array([s0[0] - 0.5, s0[0] + 0.5]))
    normal = np.column_stack([-np.sin(at.psi), np.cos(at.psi)])
    start_cones = np.vstack(
        [at.xy + at.width_left[:, None] * normal, at.xy - at.width_right[:, None] * normal]
    )
    orange = np.vstack([track.cones_orange, start_cones]) + rng.normal(
        0.0, noise, (len(track.cones_orange) + 4, 2)
    )
    perm = rng.permutation(len(pts))
    pts, colour = pts[perm], colour[perm]
    return pts[colour == 0], pts[colour == 1], rng.permutation(orange)


def figure_eight(a: float = 30.0, width: float = 3.5, spacing: float = 3.0):
    """Cones of a Gerono-lemniscate figure-8 (centre x = a sin t, y = a sin t cos t), without
    the cones that would stand in the crossing."""
    from festgp.track.builtin import _cones_along

    t = np.linspace(0.0, 2.0 * np.pi, 2000, endpoint=False)
    c = np.column_stack([a * np.sin(t), a * np.sin(t) * np.cos(t)])
    d = np.gradient(c, axis=0)
    d /= np.hypot(*d.T)[:, None]
    n = np.column_stack([-d[:, 1], d[:, 0]])
    left = _cones_along(c + 0.5 * width * n, True, spacing)
    right = _cones_along(c - 0.5 * width * n, True, spacing)
    keep = lambda p: p[np.hypot(*p.T) > width]  # noqa: E731
    return keep(left), keep(right), (0.0, 0.0, float(np.arctan2(d[0, 1], d[0, 0])))


def pinched(track: Track, s_from: float, s_to: float, inward_m: float):
    """The track's cones with both sides moved ``inward_m`` towards the centre on [s_from, s_to]."""
    out = []
    for cones, sign in ((track.cones_left, -1.0), (track.cones_right, 1.0)):
        cones = cones.copy()
        s, _, idx = track.project(cones)
        sel = (s > s_from) & (s < s_to)
        cones[sel] += sign * inward_m * track.normal[idx[sel]]
        out.append(cones)
    return out
