"""Track geometry: derived quantities, projection, windows, limits, validation, cones."""

from dataclasses import FrozenInstanceError

import numpy as np
import pytest

from festgp.errors import InputFileError, TrackFileError
from festgp.track.geometry import Track, wrap_angle
from festgp.track.polyline import find_crossings


def circle_points(radius, n=200, ccw=True):
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    if not ccw:
        th = -th
    return np.column_stack([radius * np.cos(th), radius * np.sin(th)])


def circle_track(radius=20.0, width=2.0, ccw=True):
    return Track.from_centre("circle", circle_points(radius, ccw=ccw), width, width, closed=True)


def straight_track(length=50.0, width=1.5):
    x = np.linspace(0.0, length, 11)
    return Track.from_centre("straight", np.column_stack([x, 0 * x]), width, width, closed=False)


def ring_cones(radius, n, rng=None, noise=0.0, phase=0.0):
    pts = circle_points(radius, n)
    c, s = np.cos(phase), np.sin(phase)
    pts = pts @ np.array([[c, s], [-s, c]])
    if rng is not None:
        pts = pts + rng.normal(0.0, noise, pts.shape)
    return pts


# ------------------------------------------------------------------------------ derived
def test_circle_derived_quantities():
    r = 20.0
    t = circle_track(r)
    assert t.closed
    assert t.length == pytest.approx(2 * np.pi * r, rel=1e-3)
    assert np.allclose(np.diff(t.s), t.spacing)
    assert 0.45 <= t.spacing <= 0.55
    assert np.allclose(t.kappa, 1.0 / r, rtol=2e-3)
    assert np.all(np.diff(t.psi) > 0.0)  # continuous (unwrapped) heading, turning left
    assert np.allclose(np.hypot(*t.left_boundary.T), r - 2.0, atol=1e-3)
    assert np.allclose(np.hypot(*t.right_boundary.T), r + 2.0, atol=1e-3)


def test_clockwise_circle_has_negative_curvature():
    t = circle_track(15.0, ccw=False)
    assert np.allclose(t.kappa, -1.0 / 15.0, rtol=3e-3)
    assert np.all(np.diff(t.psi) < 0.0)


def test_track_is_frozen_and_arrays_read_only():
    t = circle_track()
    with pytest.raises(FrozenInstanceError):
        t.name = "x"
    with pytest.raises(ValueError):
        t.centre[0, 0] = 1.0
    assert t.cones_left.shape == (0, 2)
    assert len(t.start_pose) == 3


# ------------------------------------------------------------------------------ project
def test_project_single_point_and_batch():
    r = 20.0
    t = circle_track(r)
    s, e, idx = t.project(np.array([r - 1.0, 0.0]))  # inside a CCW circle = left
    assert isinstance(s, float) and isinstance(idx, int)
    assert e == pytest.approx(1.0, abs=1e-3)
    assert min(s, t.length - s) < 0.02  # chord polyline: error ~ e_lat * spacing / (2 R)
    ang = np.array([0.5, 2.0, 4.0])
    pts = (r + 0.7) * np.column_stack([np.cos(ang), np.sin(ang)])
    s, e, idx = t.project(pts)
    assert s.shape == e.shape == idx.shape == (3,)
    assert np.allclose(e, -0.7, atol=3e-3)  # chords lie ds^2 / (8 R) inside the circle
    assert np.allclose(s, ang * r, rtol=2e-3)
    assert np.all(t.s[idx] <= s + 1e-9) and np.all(s - t.s[idx] <= t.spacing + 1e-9)


def test_project_with_s_guess_searches_a_window():
    t = straight_track(50.0)
    s, e, _ = t.project(np.array([30.0, 0.4]), s_guess=28.0)
    assert s == pytest.approx(30.0) and e == pytest.approx(0.4)
    # the nearest point in the window is its end and the line goes on: the global search
    s, e, _ = t.project(np.array([30.0, 0.4]), s_guess=5.0, window_m=5.0)
    assert s == pytest.approx(30.0) and e == pytest.approx(0.4)
    s, e, _ = t.project(np.array([[30.0, 0.4], [6.0, -0.2]]), s_guess=5.0, window_m=5.0)
    assert s == pytest.approx([30.0, 6.0]) and e == pytest.approx([0.4, -0.2])


def _nearest_brute(track, q):
    """Distance from points q (M, 2) to the nearest point of the whole centre line."""
    a, d, _, _ = track._segments
    t = np.clip(np.sum((q[:, None] - a) * d, -1) / np.sum(d * d, -1), 0.0, 1.0)
    foot = a + t[..., None] * d
    return np.sqrt(np.min(np.sum((q[:, None] - foot) ** 2, -1), axis=1))


def test_windowed_projection_is_the_global_one_near_the_line():
    """Points within 2 m of a winding closed line, guesses up to 4 m off (the narrow window),
    6-12 m (the caller's) and 22 m (past it: the global search): the same answers as the
    global search, bit for bit, at the true nearest distance."""
    th = np.linspace(0.0, 2.0 * np.pi, 300, endpoint=False)
    r = 30.0 + 6.0 * np.sin(3.0 * th)
    t = Track.from_centre("wavy", np.column_stack([r * np.cos(th), r * np.sin(th)]), 3, 3, True)
    rng = np.random.default_rng(4)
    s_true = rng.uniform(0.0, t.length, 400)
    smp = t.interpolate(s_true)
    lateral = rng.uniform(-2.0, 2.0, 400)
    q = smp.xy + lateral[:, None] * np.column_stack([-np.sin(smp.psi), np.cos(smp.psi)])
    s_g, e_g, i_g = t.project(q)
    found = np.hypot(*(q - t.interpolate(s_g).xy).T)  # distance to the point found
    assert np.allclose(found, _nearest_brute(t, q), atol=1e-9)
    sign = rng.choice([-1.0, 1.0], 400)
    for off in (rng.uniform(-4.0, 4.0, 400), sign * rng.uniform(6, 12, 400), sign * 22.0):
        s_w, e_w, i_w = t.project(q, s_guess=(s_true + off) % t.length, window_m=15.0)
        assert np.array_equal(s_w, s_g) and np.array_equal(e_w, e_g) and np.array_equal(i_w, i_g)
    for k in range(0, 400, 40):  # one scalar guess per point: the slice path
        got = t.project(q[k], s_guess=float(s_true[k]) - 3.0)
        assert got == (float(s_g[k]), float(e_g[k]), int(i_g[k]))


def test_self_crossing_track_keeps_the_guessed_lap():
    """On a self-crossing layout a failed window is not redone globally: the guess decides."""
    t0 = circle_track(10.0)
    two = np.concatenate([t0.centre, t0.centre])
    t = Track(
        "twice", two, 2.0, 2.0, closed=True, s=np.arange(len(two)) * t0.spacing,
        psi=np.concatenate([t0.psi, t0.psi + 2 * np.pi]),
        kappa=np.concatenate([t0.kappa, t0.kappa]), length=2 * t0.length, self_crossing=True,
    )  # fmt: skip
    p = t0.centre[10] + 0.3 * t0.normal[10]
    for lap in (0, 1):
        s, _, _ = t.project(p, s_guess=t0.s[10] + lap * t0.length + 1.0)
        assert s == pytest.approx(t0.s[10] + lap * t0.length, abs=t0.spacing)


def test_heading_error_wraps():
    t = straight_track()
    assert t.heading_error(0.3, 10.0) == pytest.approx(0.3)
    assert t.heading_error(2 * np.pi - 0.1, 10.0) == pytest.approx(-0.1)
    assert np.all(np.abs(wrap_angle(np.linspace(-20, 20, 101))) <= np.pi)


# -------------------------------------------------------------------------- interpolate
def test_interpolate_wraps_closed_and_clamps_open():
    c = circle_track(20.0)
    a = c.interpolate(10.0)
    b = c.interpolate(10.0 + c.length)
    assert np.allclose(a.xy, b.xy)
    assert b.psi == pytest.approx(a.psi + 2 * np.pi, abs=1e-6)  # heading keeps turning
    near_end = c.interpolate(c.length - 0.1)
    assert np.hypot(*(near_end.xy - c.centre[0])) < 0.2
    o = straight_track(50.0)
    assert np.allclose(o.interpolate(-5.0).xy, [0.0, 0.0])
    assert np.allclose(o.interpolate(80.0).xy, [50.0, 0.0])
    smp = o.interpolate(np.array([1.0, 2.0, 3.0]))
    assert smp.xy.shape == (3, 2) and np.allclose(smp.width_left, 1.5)


# ------------------------------------------------------------------------- local window
def test_local_window_car_frame_on_straight():
    t = straight_track(100.0)
    yaw = 0.2
    w = t.local_window((10.0, 0.5), yaw, n_points=40, spacing_m=1.0)
    assert w.xy.shape == (40, 2) and w.n_valid == 40
    # back to the world frame: x = 10..49 on y = 0
    c, s = np.cos(yaw), np.sin(yaw)
    world = w.xy @ np.array([[c, s], [-s, c]]) + np.array([10.0, 0.5])
    assert np.allclose(world[:, 0], 10.0 + np.arange(40), atol=1e-9)
    assert np.allclose(world[:, 1], 0.0, atol=1e-9)
    assert np.allclose(w.psi, -yaw)
    assert w.xy[0, 1] < 0.0  # the path is to the car's right
    assert np.allclose(w.kappa, 0.0, atol=1e-9)


def test_local_window_stops_at_open_end():
    t = straight_track(50.0)
    w = t.local_window((45.0, 0.0), 0.0, n_points=10, spacing_m=1.0)
    assert w.n_valid == 6 and np.all(w.valid[:6]) and not np.any(w.valid[6:])
    assert np.allclose(w.xy[6:, 0], 5.0)  # invalid points repeat the end point
    w = t.local_window((0.0, 0.0), 0.0, n_points=11, horizon_m=20.0)
    assert np.allclose(w.xy[:, 0], np.arange(11) * 2.0)


def test_local_window_on_circle_turns_left_and_is_continuous():
    r = 20.0
    t = circle_track(r)
    w = t.local_window((r, -0.01), np.pi / 2 + 0.05, n_points=40, spacing_m=2.0)
    assert w.n_valid == 40
    assert np.all(np.diff(w.psi) > 0.0) and abs(w.psi[0]) < 0.1
    assert np.allclose(w.kappa, 1.0 / r, rtol=5e-3)
    assert np.all(w.xy[5:, 1] > 0.0)  # curving to the car's left


# ------------------------------------------------------------------------------- inside
def test_inside_with_margin_and_open_ends():
    t = straight_track(50.0, width=1.5)
    pts = np.array([[10.0, 1.4], [10.0, -1.4], [10.0, 1.6], [10.0, -1.6], [-1.0, 0.0], [51.0, 0.0]])
    assert t.inside(pts).tolist() == [True, True, False, False, False, False]
    assert t.inside(pts, margin=0.2).tolist() == [False, False, False, False, False, False]
    assert t.inside(np.array([10.0, 0.0])) is True


def test_inside_closed_circle():
    t = circle_track(20.0, width=2.0)
    assert t.inside(np.array([[21.9, 0.0], [18.1, 0.0], [22.1, 0.0], [0.0, 0.0]])).tolist() == [
        True,
        True,
        False,
        False,
    ]


# ----------------------------------------------------------------------------- validate
def test_validate_rejects_bad_centre_lines():
    with pytest.raises(TrackFileError, match="centre") as err:
        Track.from_centre("x", [[0, 0], [1, 0], [2, 0]], 1.0, 1.0, closed=False)
    assert isinstance(err.value, InputFileError) and err.value.field == "centre"
    with pytest.raises(TrackFileError) as err:
        Track.from_centre("x", [[0, 0], [1, 0], [2, np.nan], [3, 0]], 1.0, 1.0, closed=False)
    assert err.value.field == "centre"
    with pytest.raises(TrackFileError) as err:
        Track.from_centre("x", circle_points(10.0), 1.0, 0.0, closed=True)
    assert err.value.field == "width_right"


def test_validate_rejects_crossing_boundaries():
    th = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    eight = np.column_stack([20 * np.sin(th), 10 * np.sin(2 * th)])
    with pytest.raises(TrackFileError, match="cross") as err:
        Track.from_centre("eight", eight, 1.0, 1.0, closed=True, source="eight.csv")
    assert err.value.field == "boundaries" and "eight.csv" in str(err.value)
    with pytest.raises(TrackFileError, match="left boundary folds back"):
        Track.from_centre("tight", circle_points(3.0), 4.0, 1.0, closed=True)
    # peanut r = 12 + 7 cos(2 th): waist 10 m across, end radius of curvature 7.7 m; a 5.5 m
    # left (inner) width folds nowhere but the inner boundary overlaps itself at the waist
    th = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    r = 12 + 7 * np.cos(2 * th)
    peanut = np.column_stack([r * np.cos(th), r * np.sin(th)])
    Track.from_centre("peanut", peanut, 4.5, 1.0, closed=True)
    with pytest.raises(TrackFileError, match="left boundary crosses itself"):
        Track.from_centre("peanut", peanut, 5.5, 1.0, closed=True)


def test_find_crossings_counts_proper_crossings_only():
    x_shape = [
        (np.array([[0.0, 0.0], [2.0, 2.0]]), False),
        (np.array([[0.0, 2.0], [2.0, 0.0]]), False),
    ]
    assert find_crossings(x_shape) == [(0, 1, 0, 0)]
    touching = [
        (np.array([[0.0, 0.0], [2.0, 0.0]]), False),
        (np.array([[1.0, 0.0], [1.0, 2.0]]), False),
    ]
    assert find_crossings(touching) == []
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert find_crossings([(square, True)]) == []


# ---------------------------------------------------------------------------- from_cones
def noisy_ring_track(seed=0, noise=0.1, radius=15.0):
    rng = np.random.default_rng(seed)
    left = ring_cones(radius - 1.75, 40, rng, noise)
    right = ring_cones(radius + 1.75, 52, rng, noise, phase=0.05)
    return left, right


def test_from_cones_noisy_ring_is_closed_with_smooth_curvature():
    r = 15.0
    left, right = noisy_ring_track(radius=r)
    t = Track.from_cones("ring", left, right)
    assert t.closed
    assert t.length == pytest.approx(2 * np.pi * r, rel=0.01)
    assert np.allclose(t.kappa, 1.0 / r, atol=0.015)  # 0.1 m cone noise
    assert np.max(np.abs(np.diff(t.kappa))) < 0.01  # no sample-to-sample jitter
    assert np.allclose(t.width_left + t.width_right, 3.5, atol=0.5)
    assert np.mean(t.project(left)[1]) > 0.0 > np.mean(t.project(right)[1])


def test_from_cones_order_and_direction_do_not_matter():
    left, right = noisy_ring_track(seed=1, noise=0.0)
    ref = Track.from_cones("ref", left, right)
    rng = np.random.default_rng(3)
    shuffled = Track.from_cones("shuffled", rng.permutation(left), rng.permutation(right))
    reversed_ = Track.from_cones("reversed", left[::-1], right[::-1])
    for t in (shuffled, reversed_):
        assert t.closed
        assert t.length == pytest.approx(ref.length, rel=0.01)
        assert np.all(np.diff(t.psi) > 0.0)  # still counter-clockwise: blue on the left
    # blue cones on the right of a CCW ring: the driving direction is clockwise
    cw = Track.from_cones("cw", right, left)
    assert np.all(cw.kappa < 0.0)
    assert np.mean(cw.project(right)[1]) > 0.0


def test_from_cones_open_straight_with_stopping_zone():
    x = np.arange(0.0, 76.0, 5.0)
    left = np.column_stack([x, np.full_like(x, 1.5)])
    right = np.column_stack([x, np.full_like(x, -1.5)])
    xs = np.arange(80.0, 151.0, 5.0)
    orange = np.vstack([np.column_stack([xs, np.full_like(xs, s)]) for s in (1.5, -1.5)])
    t = Track.from_cones("acc", left, right, orange, start_pose=(-2.0, 0.0, 0.0))
    assert not t.closed
    assert t.centre[0, 0] == pytest.approx(-3.0, abs=0.1)  # extended back to the car
    assert t.centre[-1, 0] == pytest.approx(150.0, abs=0.1)  # through the stopping zone
    assert np.allclose(t.kappa, 0.0, atol=1e-6)
    assert np.allclose(t.width_left, 1.5, atol=1e-6)
    assert t.inside(np.array([-2.0, 0.0]))
    rev = Track.from_cones("acc", left[::-1], right[::-1], orange, start_pose=(-2.0, 0.0, 0.0))
    assert np.allclose(rev.centre, t.centre)  # cones listed backwards: same lane and direction


def test_open_u_turn_with_close_ends_is_not_closed():
    th = np.linspace(-np.pi / 2, np.pi / 2, 30)
    arc = np.column_stack([np.cos(th), np.sin(th)])
    legs = np.arange(-60.0, 0.0, 4.0)

    def side(r):
        return np.vstack([np.column_stack([legs, np.full_like(legs, -r)]), r * arc,
                          np.column_stack([legs[::-1], np.full_like(legs, r)])])  # fmt: skip

    t = Track.from_cones("u", side(6.5), side(10.0))  # ends 16 m apart, antiparallel
    assert not t.closed


def test_from_cones_rejects_too_few_and_bad_cones():
    left, right = noisy_ring_track()
    with pytest.raises(TrackFileError) as err:
        Track.from_cones("x", left[:2], right)
    assert err.value.field == "cones_left"
    with pytest.raises(TrackFileError) as err:
        Track.from_cones("x", left, [[1.0, "a"]] * 5)
    assert err.value.field == "cones_right"
