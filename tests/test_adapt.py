"""Online adaptation of the GP-MPC (festgp.mpc.adapt): the pair definition against the log
pipeline, skips, the worker thread (never two jobs, never blocking the step, failures counted),
the dictionary bound, and a friction drop on the realistic plant."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from festgp.ablation.jobs import controller_options
from festgp.control.base import Command, StateEstimate
from festgp.gp import GPError, TrainConfig, predict, train_gp
from festgp.gp.online import OnlineConfig, update
from festgp.mpc.adapt import AdaptConfig, OnlineAdapter

RATE_HZ = 20.0
DT = 1.0 / RATE_HZ


class StubMPC:
    """What the adapter needs of a GP-MPC, without an optimiser: accel = sin(0.5 t)."""

    name = "gp-mpc"
    rate_hz = RATE_HZ

    def __init__(self, params, gp):
        self.params, self.gp, self.swaps = params, gp, 0

    def set_gp(self, gp):
        self.gp, self.swaps = gp, self.swaps + 1

    def reset(self, track):
        pass

    def step(self, est):
        return Command(float(np.sin(0.5 * est.time_s)), 0.0)

    def prepare(self):
        pass

    def statistics(self):
        return {"solver": "stub"}


@pytest.fixture(scope="module")
def small_gp():
    """A small GP on (v_x, v_y, r, delta, a) -> (dvy, dr) (synthetic residual)."""
    rng = np.random.default_rng(1)
    n = 200
    x = np.column_stack(
        [
            rng.uniform(6.0, 14.0, n),
            rng.normal(0.0, 0.3, n),
            rng.normal(0.0, 0.5, n),
            rng.normal(0.0, 0.05, n),
            rng.normal(0.0, 1.0, n),
        ]
    )
    y = np.column_stack([0.5 * x[:, 2] - 0.8 * x[:, 1], 4.0 * x[:, 3]]) + 0.05 * rng.normal(
        size=(n, 2)
    )
    cfg = TrainConfig(n_inducing=12, steps=50, eval_every=25, seed=0)
    return train_gp(x, y, config=cfg).predictor, x, y


def signals(t, slow_from=None):
    """True v_x, v_y, r, delta at times ``t`` (a car weaving at about 10 m/s)."""
    vx = 10.0 + 2.0 * np.sin(0.3 * t)
    if slow_from is not None:
        vx = np.where(t >= slow_from, 2.0, vx)
    return vx, 0.3 * np.sin(1.1 * t), 0.6 * np.sin(0.7 * t), 0.06 * np.sin(0.7 * t + 0.3)


def stream(n, *, drop=(), nan_at=(), slow_from=None):
    """Estimates at 20 Hz with poses at 10 Hz that arrive 0.1 s late (as fest18_real's SLAM);
    poses stamped at the indices in ``drop`` never arrive, ``nan_at`` poses carry NaN v_y."""
    t = DT * np.arange(1, n + 1)
    vx, vy, r, delta = signals(t, slow_from)
    out, stamp = [], None
    for k in range(n):
        j = k - 2  # the pose stamped two steps (0.1 s) ago arrives now
        if j >= 0 and j % 2 == 0 and j not in drop:
            stamp = j
        if stamp is None:
            continue
        v = np.nan if stamp in nan_at else vy[stamp]
        out.append(
            StateEstimate(
                time_s=t[k],
                pose_time_s=t[stamp],
                x_m=0.0,
                y_m=0.0,
                yaw_rad=0.0,
                vx_mps=vx[k],
                vy_mps=v,
                yaw_rate_radps=r[k],
                delta_meas_rad=delta[k],
                delta_cmd_rad=delta[k],
            )
        )
    return t, out


def drive(adapter, estimates, sleep_s=0.0):
    """Step through ``estimates``; the wall time of each step (s)."""
    walls = []
    for est in estimates:
        t0 = time.perf_counter()
        adapter.step(est)
        walls.append(time.perf_counter() - t0)
        if sleep_s:
            time.sleep(sleep_s)
    return np.asarray(walls)


def test_pairs_match_the_log_pipeline(params, small_gp):
    """The online pair of a pose interval is the one pairs_from_logs forms from the log."""
    from festgp.gp.data import pairs_from_logs
    from festgp.logs.arrays import LogArrays

    pred = small_gp[0]
    n = 200
    t, ests = stream(n)
    ad = OnlineAdapter(StubMPC(params, pred), AdaptConfig(background=False, record=True))
    ad.reset(None)
    drive(ad, ests)
    ad.flush()
    # the same run as a log on the 20 Hz grid aligned by stamp: SLAM v_x, v_y held from the
    # latest stamp (fresh on even rows), IMU r, rack steering and the command at each row
    vx, vy, r, delta = signals(t)
    held = 2 * (np.arange(n) // 2)
    age = t - t[held]
    last = int(np.flatnonzero(np.isin(t, [e.pose_time_s for e in ests]))[-1]) + 1
    rows = slice(2, last)  # the adapter's history starts with the first pose (at step 2)
    log = LogArrays(
        name="synthetic", rate_hz=RATE_HZ, t=t[rows],
        v=np.column_stack([vx[held], vy[held], r])[rows], steer_rad=delta[rows],
        accel_mps2=np.sin(0.5 * t)[rows], lap=np.zeros(last - 2, int),
        age_s=np.column_stack([age, age, 0 * age])[rows],
    )  # fmt: skip
    ref = pairs_from_logs([log], params)
    _, xs, ys = ad.recorded_pairs()
    assert len(ref) == len(xs) > 80
    np.testing.assert_allclose(xs, ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ys, ref.y, rtol=1e-7, atol=1e-7)
    stats = ad.statistics()["adaptation"]
    assert stats["pairs"]["queued"] == stats["pairs"]["observed"] == len(xs)
    assert stats["pairs"]["skipped"]["no_history"] == 1  # the first interval, then none
    assert sum(stats["pairs"]["skipped"].values()) == 1


def test_slow_gappy_and_nonfinite_pairs_are_skipped_and_counted(params, small_gp):
    pred, _, _ = small_gp
    _, ests = stream(240, drop=(40, 42, 44, 46), nan_at=(80,), slow_from=9.0)
    ad = OnlineAdapter(StubMPC(params, pred), background=False, record=True)
    ad.reset(None)
    drive(ad, ests)
    ad.flush()
    skipped = ad.statistics()["adaptation"]["pairs"]["skipped"]
    assert skipped["gap"] == 1  # one 0.5 s interval instead of five 0.1 s ones
    assert skipped["nonfinite"] == 2  # both intervals touching the NaN pose
    assert skipped["slow"] >= 20  # v_x = 2 m/s from 9 s on
    stamps, xs, _ = ad.recorded_pairs()
    assert np.all(xs[:, 0] >= 4.0) and len(stamps) == ad.counts["queued"]


def test_background_update_never_blocks_the_step_nor_overlaps(params, small_gp):
    pred, x, y = small_gp
    lock, active, peak, calls = threading.Lock(), [0], [0], [0]

    def slow_update(dic, p):
        with lock:
            active[0] += 1
            peak[0] = max(peak[0], active[0])
        time.sleep(0.25)
        with lock:
            active[0] -= 1
            calls[0] += 1
        return update(dic, p)

    stub = StubMPC(params, pred)
    ad = OnlineAdapter(stub, seed=(x, y), update_fn=slow_update, update_period_s=0.1)
    ad.reset(None)
    with ad:
        _, ests = stream(400)
        k = 0
        while not ad.busy:  # up to the first job
            ad.step(ests[k])
            k += 1
        walls = drive(ad, ests[k : k + 20])  # as fast as possible: an update is due every 2nd step
        assert ad.busy and stub.swaps == 0, walls  # the first job is still sleeping
        walls = np.concatenate([walls, drive(ad, ests[k + 20 :], sleep_s=0.004)])
        print(f"step wall time while updating (ms): {1e3 * np.median(walls):.3f} median")
    assert walls.max() < 0.1, walls.max()  # never waited for the 0.25 s update
    assert peak[0] == 1 and ad.max_concurrent_jobs == 1
    assert calls[0] >= 2 and stub.swaps >= 2 and stub.gp is ad.gp is not pred
    stats = ad.statistics()["adaptation"]
    assert stats["updates"]["done"] == stub.swaps
    assert stats["update_ms"]["median"] >= 250.0 and stats["apply_delay_s"]["median"] > 0.1


def test_a_failing_update_is_counted_and_the_old_gp_kept(params, small_gp):
    pred, x, y = small_gp
    calls = []

    def flaky(dic, p):
        calls.append(1)
        if len(calls) == 1:
            raise GPError("posterior not finite (injected)")
        return update(dic, p)

    stub = StubMPC(params, pred)
    ad = OnlineAdapter(stub, seed=(x, y), update_fn=flaky, update_period_s=0.5)
    ad.reset(None)
    _, ests = stream(200)
    with ad:
        k = 0
        while not ad.busy:  # up to the first job
            ad.step(ests[k])
            k += 1
        ad.wait()
        assert ad.updates["failed"] == 1 and "injected" in ad.last_error
        assert stub.gp is pred and stub.swaps == 0  # the old GP stays in use
        drive(ad, ests[k:], sleep_s=0.002)
        ad.flush()
    assert len(calls) >= 2 and stub.swaps >= 1 and stub.gp is not pred
    assert ad.statistics()["adaptation"]["updates"]["failed"] == 1


def test_the_dictionary_respects_its_capacity(params, small_gp):
    pred, x, y = small_gp
    cfg = OnlineConfig(capacity=30, var_threshold=0.0)  # every pair is informative
    ad = OnlineAdapter(
        StubMPC(params, pred), seed=(x, y), background=False, update_period_s=0.5, online=cfg
    )
    ad.reset(None)
    assert ad.dictionary.size == 15
    sizes = []
    for est in stream(600)[1]:
        ad.step(est)
        sizes.append(ad.dictionary.size)
    ad.flush()
    stats = ad.statistics()["adaptation"]
    assert max(sizes) <= 30 and stats["dictionary_size"] == 30 == stats["capacity"]
    assert stats["pairs"]["added"] > 100 and stats["pairs"]["replaced"] > 70
    assert stats["updates"]["done"] > 20 and stats["updates"]["failed"] == 0


def test_adapter_needs_a_gp_mpc(params):
    with pytest.raises(ValueError, match="GP-MPC"):
        OnlineAdapter(StubMPC(params, None))


# --------------------------------------------------------------------- friction drop, closed loop
CAUTION = 0.7
"""Target speed 0.7 x QSS for training and test alike (measured): at 0.75 the unadapted first pass
over the x0.7 patch slides off the track before anything can adapt; at 0.65 the car crosses the
patch so calmly that the initial GP's error there (1.0 m/s^2) is hardly above the rest (0.8), and
adaptation has nothing to show."""
MPC_OPTIONS = {
    **controller_options("mpc", CAUTION, None),
    "solver": {"time_budget_ms": 200.0},
}
"""The ablation's target-speed rules (festgp.ablation.jobs: the centre line and the rules its
cautions were measured with) at CAUTION, and a wide solver time budget: the runs do not depend
on the load of the test machine."""
PATCH_M = (220.0, 300.0)  # data/plants/fest18_friction_drop.yaml


@pytest.fixture(scope="module")
def drop_gp(params, tmp_path_factory):
    """A GP trained on 2 recorded laps of the unpatched plant."""
    from festgp.gp.data import pairs_from_logs
    from festgp.logs import load_dataset
    from festgp.logs.arrays import from_dataset
    from festgp.session import simulate

    out = tmp_path_factory.mktemp("adapt") / "train"
    simulate(
        "festgp-trackdrive", "mpc", laps=2, plant_file="fest18_real", out=out,
        controller_options=MPC_OPTIONS, record=True, show_progress=False,
    )  # fmt: skip
    pairs = pairs_from_logs([from_dataset(load_dataset(out / "bag"))], params)
    cfg = TrainConfig(n_inducing=40, steps=200, eval_every=50, seed=0)
    return train_gp(pairs.x, pairs.y, config=cfg).predictor


def _drop_run(params, track, gp, grip: bool):
    """2 laps of the adapting GP-MPC (``gp-mpc-online``, synchronous) on the plant with the
    friction drop; ``grip``: with the grip map (festgp.mpc.grip) or the GP's adaptation alone."""
    from festgp.factory import make_controller, make_plant
    from festgp.sim.runner import run_closed_loop

    adapt = {"background": False, "record": True, "update_period_s": 1.0}
    adapt["grip"] = {"enabled": grip}
    ad = make_controller("gp-mpc-online", params, gp=gp, adapt=adapt, **MPC_OPTIONS)
    res = run_closed_loop(track, ad, make_plant("fest18_friction_drop", track), laps=2)
    ad.flush()
    s = np.asarray(track.project(res.body[:, :2])[0])
    lap = np.concatenate([[0], np.cumsum(np.diff(s) < -0.5 * track.length)])
    return {"adapter": ad, "gp": gp, "res": res, "s": s, "lap": lap}


@pytest.fixture(scope="module")
def drop_run(params, track, drop_gp):
    """The GP's adaptation alone: the second pass over the patch is as fast as the first, so
    the adapted GP is tested on the same sliding it learnt from."""
    return _drop_run(params, track, drop_gp, grip=False)


@pytest.fixture(scope="module")
def drop_run_grip(params, track, drop_gp):
    """The GP's adaptation and the grip map (the default)."""
    return _drop_run(params, track, drop_gp, grip=True)


def _inside(s):
    return (s >= PATCH_M[0]) & (s <= PATCH_M[1])


def _rmse(pred, x, y):
    e = np.asarray(predict(pred, x)[0]) - y
    return np.sqrt(np.mean(e**2, axis=0))


def _pairs(drop_run):
    """Recorded pairs with the arc length, lap and patch membership of each pose stamp."""
    res = drop_run["res"]
    stamps, x, y = drop_run["adapter"].recorded_pairs()
    s = np.interp(stamps, res.t, drop_run["s"])
    lap = np.round(np.interp(stamps, res.t, drop_run["lap"]))
    return stamps, x, y, lap, _inside(s)


def test_friction_drop_adapted_gp_predicts_the_patch_better(drop_run):
    """The GP in use when the car enters the patch in the second lap (adapted on the first lap)
    predicts that pass's pairs much better than the GP trained before the drop; elsewhere the
    error grows a little (the features hold no position: patch points also act outside)."""
    ad, gp = drop_run["adapter"], drop_run["gp"]
    stamps, x, y, lap, inside = _pairs(drop_run)
    patch = inside & (lap == 1)
    assert patch.sum() > 50
    adapted = ad.gp_at(stamps[patch].min())
    assert adapted is not gp
    before, after = _rmse(gp, x[patch], y[patch]), _rmse(adapted, x[patch], y[patch])
    out_before, out_after = _rmse(gp, x[~inside], y[~inside]), _rmse(ad.gp, x[~inside], y[~inside])
    print(f"patch RMSE (dvy m/s^2, dr rad/s^2): initial {before}, adapted {after}")
    print(f"outside the patch: initial {out_before}, after both laps {out_after}")
    assert np.all(after < 0.75 * before)
    assert np.all(out_after < 1.25 * out_before)


@pytest.mark.parametrize("run", ["drop_run", "drop_run_grip"])
def test_friction_drop_run_is_clean_and_the_adapter_cheap(run, request):
    drop = request.getfixturevalue(run)
    ad, res = drop["adapter"], drop["res"]
    sm = res.summary
    assert sm["aborted"] is None and sm["laps_completed"] == 2
    assert sm["cones_hit"] == 0 and sm["track_limit_violations"] == 0
    st = ad.statistics()
    a = st["adaptation"]
    assert st["events"]["steps"] > 1000 and ad.name == "gp-mpc-online"
    assert a["updates"]["done"] > 30 and a["updates"]["failed"] == 0
    assert a["updates"]["grip_failed"] == 0
    assert a["pairs"]["added"] > 50 and a["dictionary_size"] <= a["capacity"] == 300
    assert a["step_overhead_ms"]["median"] < 0.3
    assert (a["grip_map"] is not None) == (run == "drop_run_grip")
    print(f"adaptation {a}\nlap times {sm['lap_times_s']} s")


def test_friction_drop_grip_map_finds_the_patch_and_the_mpc_slows_down(drop_run_grip):
    """The grip map's lowest factor lies in the patch (x0.7 friction); in the second lap the MPC
    crosses the patch slower than in the first, relative to the rest of the lap (the target
    speed and the friction usage follow the map). Measured: lowest factor 0.83 at 235 m, patch
    speed x0.97 from the first lap to the second, elsewhere x1.04 (the flying lap)."""
    ad, lap, s = drop_run_grip["adapter"], drop_run_grip["lap"], drop_run_grip["s"]
    centres, factor = ad.grip.centres_m, ad.grip.factors
    table = [(round(c), round(f, 2)) for c, f in zip(centres, factor, strict=True)]
    print("grip map (s m, factor):", table)
    assert _inside(centres[np.argmin(factor)])
    assert np.min(factor[_inside(centres)]) < 0.9
    v = drop_run_grip["res"].body[:, 3]
    inside = _inside(s)
    first, last = (float(v[inside & (lap == k)].mean()) for k in (0, 1))
    out_first, out_last = (float(v[~inside & (lap == k)].mean()) for k in (0, 1))
    print(f"mean speed in the patch: first lap {first:.2f} m/s, second {last:.2f} m/s")
    print(f"mean speed elsewhere: first lap {out_first:.2f} m/s, second {out_last:.2f} m/s")
    assert last / first < out_last / out_first - 0.04


def test_festgp_sim_writes_the_grip_map_of_the_online_gp_mpc(drop_gp, tmp_path):
    from festgp.session import simulate

    opts = {**MPC_OPTIONS, "gp": drop_gp, "adapt": {"background": False}}
    res = simulate(
        "festgp-trackdrive", "gp-mpc-online", laps=1, plant_file="fest18_friction_drop",
        out=tmp_path, controller_options=opts, record=False, show_progress=False,
    )  # fmt: skip
    assert (tmp_path / "grip_map.png").stat().st_size > 10_000
    assert res.summary["controller_stats"]["adaptation"]["grip_map"]["observed"] > 100
