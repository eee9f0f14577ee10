"""Closed loop: runner, metrics, bag recording, the sim session and its CLI outputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from festgp.control.base import Command
from festgp.control.baselines import PurePursuit
from festgp.logs import BagRecorder, bag_topics, load_dataset
from festgp.session import simulate
from festgp.sim.config import load_plant_config
from festgp.sim.plant import DoubleTrackPlant
from festgp.sim.runner import GT_EXTRAS, run_closed_loop
from festgp.track import Track, load_track
from festgp.track.laps import LapCounter

SUMMARY_KEYS = {
    "lap_times_s",
    "cones_hit",
    "track_limit_violations",
    "max_abs_lateral_error_m",
    "max_abs_vy_mps",
    "step_time_ms",
    "deadline_misses",
    "qss_lap_time_s",
}


@pytest.fixture(scope="module")
def real_plant(car):
    return DoubleTrackPlant(load_plant_config("fest18_real"), car)


def test_lap_counter_counts_start_line_crossings():
    lc = LapCounter(length_m=100.0, closed=True)
    s = np.concatenate(
        [
            np.linspace(97.0, 99.9, 10),
            np.linspace(0.0, 99.9, 50),
            np.linspace(0.0, 99.9, 50),
            np.linspace(0.0, 10.0, 5),
        ]
    )
    lc.update(np.arange(len(s)) * 1.0, s)
    assert lc.laps_completed == 2  # the first crossing starts the timing (standing start)
    assert lc.lap_times == [50.0, 50.0]


def test_cone_clearance_is_the_gap_from_the_footprint_to_the_cone_edge():
    """A car driving straight along y = 0.5 past left cones at y = 2.0: the footprint's left
    edge is at 0.5 + 0.7 m, so the clearance is 2.0 - 1.2 - the cone radius; a car at y = 1.0
    touches the 10 it passes (clearance <= 0) and counts them."""
    from festgp.sim.metrics import CONE_RADIUS_M, RunMetrics
    from festgp.track import Track

    x = np.linspace(0.0, 60.0, 200)
    cones = np.column_stack([np.arange(5.0, 56.0, 5.0), np.full(11, 2.0)])
    straight = Track.from_centre(
        "straight", np.column_stack([x, np.zeros_like(x)]), 3.0, 3.0, False, cones_left=cones
    )
    for y, clearance, hits in ((0.5, 2.0 - 1.2 - CONE_RADIUS_M, 0), (1.25, None, 10)):
        m = RunMetrics(straight)
        xs = np.linspace(1.0, 50.0, 2000)
        body = np.column_stack([xs, np.full_like(xs, y), np.zeros((len(xs), 4))])
        m.update(xs / 10.0, body, np.zeros((len(xs), 4)), 0.001, every=1)
        s = m.summary()
        if clearance is None:
            assert s["min_cone_clearance_m"] <= 0.0 and s["cones_hit"] == hits
        else:
            assert s["min_cone_clearance_m"] == pytest.approx(clearance, abs=1e-6)
            assert s["cones_hit"] == 0


def test_pure_pursuit_laps_fsg_without_violation(shared_tracks, real_plant, params):
    """Issue acceptance: 3 laps of the FSG layout, plant delay + bias + latency on, cautious."""
    track = load_track(shared_tracks / "fssim" / "FSG.yaml")
    res = run_closed_loop(track, PurePursuit(params), real_plant, laps=3)
    s = res.summary
    assert s["aborted"] is None and s["laps_completed"] == 3
    assert s["cones_hit"] == 0 and s["track_limit_violations"] == 0
    assert all(25.0 < t < 60.0 for t in s["lap_times_s"])
    assert SUMMARY_KEYS <= set(s)


class _Garbage:
    name, rate_hz = "garbage", 20.0

    def reset(self, track):
        pass

    def step(self, est):
        return Command(float("nan"), float("inf"))

    def prepare(self):
        pass

    def statistics(self):
        return {}


def test_runner_never_applies_a_non_finite_command(real_plant):
    track = load_track("acceleration")
    res = run_closed_loop(track, _Garbage(), real_plant, laps=1, max_time_s=2.0)
    assert np.all(np.isfinite(res.body)) and np.all(np.isfinite(res.delta_cmd))
    assert any(i.get("fault") for i in res.info)
    assert res.summary["aborted"].startswith("time limit")


def test_session_writes_bag_summary_and_plot(tmp_path):
    res = simulate(
        "festgp-trackdrive",
        "pure-pursuit",
        laps=1,
        plant_file="fest18_real",
        out=tmp_path,
        show_progress=False,
    )
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["laps_completed"] == 1 and summary["qss_lap_time_s"] > 10.0
    assert summary["lap_times_s"][0] > summary["qss_lap_time_s"]  # no one beats physics
    assert (tmp_path / "run.png").stat().st_size > 10_000
    topics = bag_topics(tmp_path / "bag")
    assert {"/slam/odom", "/imu/data", "/control/command", "/ground_truth/state"} <= set(topics)
    n_ticks = len(res.t)
    assert topics["/control/command"].count == n_ticks
    # SLAM at 10 Hz over the run, each arriving 100 ms after its stamp.
    assert abs(topics["/slam/odom"].count - 10 * summary["sim_time_s"]) < 3
    ds = load_dataset(tmp_path / "bag", rate_hz=20.0)
    assert set(GT_EXTRAS) <= set(ds.gt_fields)
    assert np.max(np.abs(ds.gt("vx") - ds.slam_v[:, 0])) < 2.0


def test_crash_mid_run_leaves_a_readable_bag(tmp_path, real_plant, params):
    class _Crash(PurePursuit):
        calls = 0

        def step(self, est):
            self.calls += 1
            if self.calls > 30:
                raise RuntimeError("controller crashed")
            return super().step(est)

    track = load_track("festgp-trackdrive")
    with pytest.raises(RuntimeError, match="crashed"):
        with BagRecorder(tmp_path / "bag", extra_state_fields=GT_EXTRAS) as rec:
            run_closed_loop(track, _Crash(params), real_plant, laps=1, recorder=rec)
    topics = bag_topics(tmp_path / "bag")
    # Every command decided before the crash (30 steps plus the ticks before the first pose).
    assert 30 <= topics["/control/command"].count <= 33
    assert topics["/ground_truth/state"].count > 100


class _Wrapped:
    """A plant that passes everything to ``inner`` (the members the runner uses)."""

    def __init__(self, inner):
        self.inner = inner
        self.car, self.config, self.dt_s = inner.car, inner.config, inner.dt_s

    def reset(self, *a, **k):
        self.inner.reset(*a, **k)

    def rack_target(self, delta):
        return self.inner.rack_target(delta)

    def advance(self, a, delta, duration_s):
        return self.inner.advance(a, delta, duration_s)


class _GoesNaN(_Wrapped):
    """The body state turns NaN from ``at_s`` on (the runner must stop before reading it)."""

    at_s = 1.5

    def advance(self, a, delta, duration_s):
        out = self.inner.advance(a, delta, duration_s)
        t = np.asarray(out.time_s)
        body = np.array(out.body)
        body[t >= self.at_s - 1e-9, 4] = np.nan
        return out._replace(body=body)


def test_non_finite_plant_state_ends_the_run_before_any_metric(tmp_path, real_plant, params):
    """Issue 21: one clear message naming the time, no RuntimeWarning from the metrics (every
    warning is an error here), nothing of the bad chunk logged, and the bag finalised."""
    import warnings

    from festgp.logs.bag import recorder_status

    track = load_track("festgp-trackdrive")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with BagRecorder(tmp_path / "bag", extra_state_fields=GT_EXTRAS) as rec:
            res = run_closed_loop(track, PurePursuit(params), _GoesNaN(real_plant), recorder=rec)
    s = res.summary
    assert s["aborted"] == "plant state not finite at t = 1.500 s"
    assert np.all(np.isfinite(res.body)) and res.t[-1] < 1.5
    assert math.isfinite(s["max_abs_vy_mps"]) and math.isfinite(s["max_abs_lateral_error_m"])
    assert recorder_status(tmp_path / "bag") == ("complete", None)
    ds = load_dataset(tmp_path / "bag", rate_hz=20.0)
    assert np.all(np.isfinite(ds.gt("vy"))) and ds.t[-1] < 1.5


class _Steers(_Wrapped):
    """A plant with its own, narrower steering range."""

    max_steer_rad = 0.05


class _TurnLeft:
    """Asks for the full steering rate to the left, always."""

    name, rate_hz = "left", 20.0

    def reset(self, track):
        pass

    def step(self, est):
        return Command(0.5, 10.0)

    def prepare(self):
        pass

    def statistics(self):
        return {}


def test_runner_clips_steering_to_the_plants_own_limit(real_plant):
    """Issue 21: the plant's ``max_steer_rad`` bounds the commanded angle; without one, its
    car's limit does (as before)."""
    track = load_track("acceleration")
    res = run_closed_loop(track, _TurnLeft(), _Steers(real_plant), max_time_s=2.0)
    assert np.max(res.delta_cmd) == pytest.approx(0.05, abs=1e-12)
    wide = float(real_plant.car.params.limits.max_steer_rad)
    assert wide > 0.1
    res = run_closed_loop(track, _TurnLeft(), _Wrapped(real_plant), max_time_s=2.0)
    assert np.max(res.delta_cmd) == pytest.approx(wide, abs=1e-12)


def test_cone_search_near_the_car_finds_what_a_search_over_all_cones_finds():
    """The k-d tree picks the cones near each chunk's footprints: the same clearances and hits
    as comparing every cone with every footprint, chunk by chunk, on a path that brushes
    cones."""
    from festgp.sim.metrics import RunMetrics, cone_clearances

    track = load_track("festgp-trackdrive")
    rng = np.random.default_rng(2)
    s = np.linspace(0.0, 0.6 * track.length, 3000)
    smp = track.interpolate(s)
    lateral = 1.3 * np.sin(s / 7.0) + rng.normal(0.0, 0.05, len(s))
    xy = smp.xy + lateral[:, None] * np.column_stack([-np.sin(smp.psi), np.cos(smp.psi)])
    body = np.column_stack([xy, smp.psi + 0.1 * np.sin(s), np.zeros((len(s), 3))])
    m = RunMetrics(track)
    hits, best = set(), np.inf
    for lo in range(0, len(s), 50):
        chunk = body[lo : lo + 50]
        m.update(s[lo : lo + 50] / 10.0, chunk, np.zeros((len(chunk), 4)), 0.001)
        sub = chunk[::5]
        corners = m.fp.corners(sub[:, 0], sub[:, 1], sub[:, 2])
        near, clear = cone_clearances(m.cones, corners)
        if len(near):
            best = min(best, float(clear.min()))
            hits |= {int(i) for i, c in zip(near, clear, strict=True) if np.any(c < 0.0)}
    assert hits and m.cones_hit == hits  # the path does hit cones
    assert m.min_cone_clearance == best


def test_track_limit_violations_are_entries_across_chunks():
    """Leaving the track counts once per exit, also when the exit spans two chunks."""
    from festgp.sim.metrics import RunMetrics

    x = np.linspace(0.0, 100.0, 101)
    straight = Track.from_centre("straight", np.column_stack([x, 0 * x]), 2.0, 2.0, False)
    n = 400
    y = np.zeros(n)
    y[50:120] = 2.5  # out (the footprint's edge is 0.7 m beyond the CoG) across chunk 1 / 2
    y[200:230] = -2.5  # out within chunk 4
    y[300:301] = 1.6  # one sample out
    xs = np.linspace(5.0, 60.0, n)
    body = np.column_stack([xs, y, np.zeros((n, 4))])
    m = RunMetrics(straight)
    for lo in range(0, n, 100):
        m.update(xs[lo : lo + 100], body[lo : lo + 100], np.zeros((100, 4)), 0.001, every=1)
    assert m.violations == 3
    assert m.time_outside_s == pytest.approx((70 + 30 + 1) * 0.001)
