"""Closed loop: runner, metrics, bag recording, the sim session and its CLI outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from festgp.control.base import Command
from festgp.control.baselines import PurePursuit
from festgp.logs import BagRecorder, bag_topics, load_dataset
from festgp.session import simulate
from festgp.sim.config import load_plant_config
from festgp.sim.plant import DoubleTrackPlant
from festgp.sim.runner import GT_EXTRAS, run_closed_loop
from festgp.track import load_track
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
