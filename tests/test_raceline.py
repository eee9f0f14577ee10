"""Minimum-curvature racing line (festgp.track.raceline): geometry, bounds, lap-time gain."""

from __future__ import annotations

import numpy as np
import pytest

from festgp.control.speed import qss_reference
from festgp.track import Track
from festgp.track.raceline import min_curvature_offsets, racing_line


def _circle(radius=20.0, half_width=3.0, n=400):
    """Counter-clockwise ring: the left side is the inside."""
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    pts = radius * np.column_stack([np.cos(th), np.sin(th)])
    return Track.from_centre("ring", pts, half_width, half_width, True, spacing_m=0.5)


def _corner(angle_deg=90.0, radius=10.0, straight=30.0, half_width=3.0):
    """Open track: a straight, a left-hand arc of ``angle_deg``, a straight."""
    a = np.radians(angle_deg)
    s1 = np.column_stack([np.linspace(-straight, 0.0, 120, endpoint=False), np.zeros(120)])
    th = np.linspace(0.0, a, 80, endpoint=False)
    arc = np.column_stack([radius * np.sin(th), radius * (1.0 - np.cos(th))])
    end = np.array([radius * np.sin(a), radius * (1.0 - np.cos(a))])
    d = np.array([np.cos(a), np.sin(a)])
    s2 = end + np.linspace(0.0, straight, 120)[:, None] * d
    pts = np.vstack([s1, arc, s2])
    return Track.from_centre("corner", pts, half_width, half_width, False, spacing_m=0.5)


def test_ring_line_is_the_inner_circle_at_the_margin():
    """On a ring of constant width every circle has the same turn, and the second differences
    (kappa ds^2 = ds^2 / R) are least on the shortest: the inner circle the margin allows, at
    the same offset all round (the problem is rotationally symmetric)."""
    ring = _circle()
    alpha = min_curvature_offsets(ring, margin_m=1.0)
    np.testing.assert_allclose(alpha, 2.0, atol=1e-3)  # left = inside, 3 m - 1 m


def test_corner_line_cuts_the_apex_and_keeps_the_margin():
    """A 90 deg left-hander: outside (right) before and after, inside (left) at the apex, the
    line never closer than the margin to a boundary, and far less curved than the centre."""
    t = _corner()
    margin = 1.0
    alpha = min_curvature_offsets(t, margin)
    assert np.all(alpha <= t.width_left - margin + 1e-6)
    assert np.all(alpha >= -(t.width_right - margin) - 1e-6)
    s_apex = 30.0 + 0.5 * np.radians(90.0) * 10.0
    i_apex = int(np.argmin(np.abs(t.s - s_apex)))
    i_entry = int(np.argmin(np.abs(t.s - 18.0)))
    i_exit = int(np.argmin(np.abs(t.s - (2 * s_apex - 18.0))))
    assert alpha[i_apex] > 1.5  # inside, near the 2 m the margin allows
    assert alpha[i_entry] < -1.0 and alpha[i_exit] < -1.0  # outside
    assert alpha[0] == pytest.approx(0.0, abs=1e-6) and alpha[-1] == pytest.approx(0.0, abs=1e-6)
    line = racing_line(t, margin)
    assert np.max(np.abs(line.kappa)) < 0.7 * np.max(np.abs(t.kappa))


def test_racing_line_track_keeps_the_real_boundaries(track):
    """The re-centred track's boundaries lie within the original track, and the line itself
    keeps the margin from the original boundaries (measured by projection onto the centre)."""
    margin = 1.5
    line = racing_line(track, margin)
    _, e, _ = track.project(line.centre)
    smp = track.interpolate(track.project(line.centre)[0])
    assert np.all(e <= smp.width_left - margin + 0.05)
    assert np.all(-e <= smp.width_right - margin + 0.05)
    for boundary in (line.left_boundary, line.right_boundary):
        s, e_b, _ = track.project(boundary)
        b = track.interpolate(s)
        assert np.all(e_b <= b.width_left + 0.05) and np.all(-e_b <= b.width_right + 0.05)
    np.testing.assert_array_equal(line.cones_left, track.cones_left)
    assert np.linalg.norm(line.centre[0] - np.asarray(track.start_pose[:2])) < 2.0


def test_racing_line_lowers_the_qss_lap_time(track, params):
    """The point of the line: larger radii, higher corner speeds (built-in trackdrive: 0.91 x
    the centre line's QSS lap at 1.5 m margin); a zero-width allowance gives the centre back."""
    q0 = qss_reference(track, params)
    q1 = qss_reference(racing_line(track, 1.5), params)
    assert q1 < 0.95 * q0
    far = min_curvature_offsets(track, margin_m=10.0)  # wider than the track: keep the middle
    np.testing.assert_allclose(far, 0.5 * (track.width_left - track.width_right), atol=1e-6)


def test_bad_margin_is_refused(track):
    with pytest.raises(ValueError, match="margin_m"):
        min_curvature_offsets(track, -0.1)
    with pytest.raises(ValueError, match="margin_m"):
        min_curvature_offsets(track, float("nan"))


def test_outside_margin_keeps_the_line_off_the_outer_boundary():
    """A left-hander with 1 m inside and 2 m outside margin: the apex still goes to the inside
    limit, and nowhere (entry, exit, the straights) does the line come nearer than 2 m to the
    right (outer) boundary; the margins themselves follow the smoothed curvature's sign."""
    from festgp.track.raceline import side_margins

    t = _corner()
    left, right = side_margins(t, 1.0, 2.0)
    i_apex = int(np.argmin(np.abs(t.s - (30.0 + 0.25 * np.pi * 10.0))))
    assert left[i_apex] == 1.0 and right[i_apex] == 2.0
    assert left[0] == right[0] == 2.0  # a straight: the outside margin both sides
    alpha = min_curvature_offsets(t, 1.0, outside_margin_m=2.0)
    assert np.all(alpha >= -(t.width_right - 2.0) - 1e-6)
    assert alpha[i_apex] > 1.5
    wide = min_curvature_offsets(t, 1.0)
    assert wide.min() < alpha.min() - 0.3  # without it the line did go out there
    with pytest.raises(ValueError, match="outside_margin_m"):
        side_margins(t, 1.0, -1.0)


def test_long_circuit_and_self_crossing_layouts(shared_tracks):
    """Spielberg (8,629 samples, a Hessian far worse conditioned than FSG's) gets a line
    within its margins; a skidpad (centre line crossing itself by design) is refused clearly."""
    from festgp.track import load_track, skidpad

    spielberg = load_track(shared_tracks / "tumftm" / "Spielberg.csv")
    alpha = min_curvature_offsets(spielberg, 1.2, outside_margin_m=1.6)
    assert np.all(alpha <= spielberg.width_left - 1.2 + 1e-6)
    assert np.all(alpha >= -(spielberg.width_right - 1.2) - 1e-6)
    assert np.ptp(alpha) > 4.0  # a wide circuit: the line uses its width
    with pytest.raises(ValueError, match="self-crossing"):
        racing_line(skidpad(), 1.2)
