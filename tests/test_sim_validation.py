"""Model validation on logged runs: ideal plant (= the dynamic bicycle) vs the FEST18-like plant."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("rosbags")

from festgp.control.baselines import PurePursuit
from festgp.errors import LogFileError
from festgp.logs.bag import BagRecorder
from festgp.sim import validation
from festgp.sim.config import load_plant_config
from festgp.sim.plant import DoubleTrackPlant
from festgp.sim.runner import GT_EXTRAS, run_closed_loop
from festgp.sim.validation import METRICS, MODELS, validate_bag
from festgp.track import load_track

RUN_S = 12.0


def _bicycle_params(params):
    """The bicycle model with what the ideal plant switches off (aero, load transfer)."""
    aero = dataclasses.replace(params.aero, downforce_area_m2=0.0, drag_area_m2=0.0)
    st = dataclasses.replace(params.settings, longitudinal_load_transfer=False)
    return dataclasses.replace(params, aero=aero, settings=st)


def _record(path, plant, car, name):
    track = load_track("festgp-trackdrive")
    with BagRecorder(path, extra_state_fields=GT_EXTRAS, metadata={"plant": name}) as rec:
        res = run_closed_loop(
            track, PurePursuit(car.params), plant, laps=1, max_time_s=RUN_S, recorder=rec
        )
    assert res.summary["sim_time_s"] >= RUN_S - 0.1  # drove the whole time, on track
    assert "left the track" not in str(res.summary["aborted"])
    return path


@pytest.fixture(scope="module")
def ideal_bag(tmp_path_factory, car):
    plant = DoubleTrackPlant(load_plant_config("ideal"), car)  # every effect off, ideal sensors
    return _record(tmp_path_factory.mktemp("val") / "ideal", plant, car, "ideal")


@pytest.fixture(scope="module")
def real_bag(tmp_path_factory, car):
    plant = DoubleTrackPlant(load_plant_config("fest18_real"), car)
    return _record(tmp_path_factory.mktemp("val") / "real", plant, car, "fest18_real")


@pytest.fixture(scope="module")
def ideal_report(ideal_bag, params):
    return validate_bag(ideal_bag, _bicycle_params(params), reference="ground_truth")


def _pos(report, model, h):
    return report.rmse[model][h]["pos_rmse_m"]


def test_dynamic_model_reproduces_the_ideal_plant(ideal_report):
    r = ideal_report
    assert r.reference == "ground_truth" and r.steering == "angle"
    assert set(r.rmse) == set(MODELS)
    assert all(set(r.rmse[m][h]) == set(METRICS) for m in MODELS for h in r.horizons_s)
    assert all(n >= 15 for n in r.n_starts.values())  # many start times over 12 s
    dyn, kin = _pos(r, "dynamic", 1.0), _pos(r, "kinematic", 1.0)
    assert dyn < 0.05  # measured 0.0075 m
    assert dyn < 0.1 * kin  # the kinematic model misses the tyre slip (measured 0.22 m)
    assert r.rmse["dynamic"][1.0]["vy_rmse_mps"] < 0.1 * r.rmse["kinematic"][1.0]["vy_rmse_mps"]
    assert r.rmse["dynamic"][1.0]["r_rmse_radps"] < 0.01
    for m in MODELS:  # errors grow with the horizon
        p = [_pos(r, m, h) for h in r.horizons_s]
        assert p[0] < p[1] < p[2]
    # Open loop over the whole run: the dynamic model drifts far less than the kinematic one.
    ol = r.open_loop
    assert ol["dynamic"]["drift_m"][-1] < 0.2 * ol["kinematic"]["drift_m"][-1]
    assert ol["dynamic"]["xy"].shape == (len(ol["dynamic"]["t"]), 2)


def test_report_json_table_and_plots(ideal_report, tmp_path):
    r = ideal_report
    doc = json.loads(r.to_json(tmp_path / "v.json").read_text())
    assert doc["format"] == "festgp_validation/1"
    assert doc["rmse"]["dynamic"]["1"]["pos_rmse_m"] == pytest.approx(_pos(r, "dynamic", 1.0))
    assert doc["n_starts"]["2"] == r.n_starts[2.0]
    assert doc["yaw_rate"]["imu_vs_truth_rmse_radps"] < 1e-9  # ideal sensors
    text = r.table()
    assert "kinematic" in text and "dynamic" in text and text.count("\n") == 1 + 2 * 3
    paths = r.plot(tmp_path / "plots")
    assert [p.name for p in paths] == [
        "validation_path.png",
        "validation_yaw_rate.png",
        "validation_error_growth.png",
    ]
    assert all(p.stat().st_size > 10_000 for p in paths)
    growth = r.growth["dynamic"]["pos_rmse_m"]
    assert growth.shape == (40,) and np.all(np.diff(growth) > 0)


def test_steering_rate_input_lags_the_held_command(ideal_bag, params, ideal_report):
    """Integrating the logged rate ramps between commands: worse on a plant that holds them."""
    r = validate_bag(ideal_bag, _bicycle_params(params), steering="rate", horizons_s=(1.0,))
    assert _pos(r, "dynamic", 1.0) > 3 * _pos(ideal_report, "dynamic", 1.0)


def test_measured_steering_ramp_matches_a_continuous_rack(real_bag, params):
    """fest18_real's rack moves continuously (actuator lag and rate limit): a ramp between the
    measured angles predicts the yaw rate far better than holding each one over the grid period
    (measured 1 s RMSE 0.040 vs 0.056 rad/s, v_y 0.030 vs 0.040 m/s)."""
    kw = {"reference": "ground_truth", "horizons_s": (1.0,)}
    log = validation.load_dataset(real_bag, 20.0)  # one read for both (a LogDataset is taken)
    hold, ramp = (
        validate_bag(log, params, steering=m, **kw).rmse["dynamic"][1.0]
        for m in ("measured", "measured-ramp")
    )
    again = validate_bag(real_bag, params, steering="measured-ramp", **kw).rmse["dynamic"][1.0]
    assert again == ramp  # the same numbers from the bag's path
    assert ramp["r_rmse_radps"] < 0.8 * hold["r_rmse_radps"]
    assert ramp["vy_rmse_mps"] < 0.9 * hold["vy_rmse_mps"]
    assert ramp["pos_rmse_m"] < hold["pos_rmse_m"]


def test_real_plant_mismatch_is_caught(real_bag, params, ideal_report):
    r = validate_bag(real_bag, params, reference="ground_truth")
    for h in r.horizons_s:  # steering delay + calibration error: far above the ideal case
        assert _pos(r, "dynamic", h) > 2 * _pos(ideal_report, "dynamic", h)
    assert _pos(r, "dynamic", 1.0) > 0.2  # measured 0.44 m
    assert (
        r.rmse["dynamic"][1.0]["r_rmse_radps"]
        > 5 * ideal_report.rmse["dynamic"][1.0]["r_rmse_radps"]
    )
    for m in MODELS:
        p = [_pos(r, m, h) for h in r.horizons_s]
        assert p[0] < p[1] < p[2]
    # The car's view (SLAM at 10 Hz, 100 ms late, noisy; IMU yaw rate) tells the same story:
    # the held SLAM samples are compared at their measurement time, not mistaken for model error.
    s = validate_bag(real_bag, params, reference="slam", horizons_s=(1.0, 2.0))
    assert s.reference == "slam"
    for h in (1.0, 2.0):
        assert _pos(s, "dynamic", h) == pytest.approx(_pos(r, "dynamic", h), rel=0.2)


def test_without_ground_truth_auto_uses_slam(ideal_bag, params, ideal_report, monkeypatch):
    ds = validation.load_dataset(ideal_bag, 20.0)
    no_gt = dataclasses.replace(ds, gt_state=None, gt_fields=())
    monkeypatch.setattr(validation, "load_dataset", lambda path, rate_hz, logmap=None: no_gt)
    with pytest.raises(ValueError, match="no /ground_truth/state"):
        validate_bag(ideal_bag, params, reference="ground_truth")
    r = validate_bag(ideal_bag, _bicycle_params(params))
    assert r.reference == "slam" and r.truth_xy is None
    # Ideal sensors: SLAM = truth, so the same numbers.
    assert _pos(r, "dynamic", 1.0) == pytest.approx(_pos(ideal_report, "dynamic", 1.0), rel=1e-6)


def test_clear_errors(ideal_bag, params, tmp_path):
    with pytest.raises(ValueError, match="too short for the 20 s horizon"):
        validate_bag(ideal_bag, params, horizons_s=(1.0, 20.0))
    with pytest.raises(LogFileError):
        validate_bag(tmp_path / "missing", params)
    with pytest.raises(ValueError, match="multiple of the grid period"):
        validate_bag(ideal_bag, params, horizons_s=(0.33,))
    with pytest.raises(ValueError, match="unknown reference"):
        validate_bag(ideal_bag, params, reference="gps")
    with pytest.raises(ValueError, match="unknown steering"):
        validate_bag(ideal_bag, params, steering="torque")
    with pytest.raises(ValueError, match="loaded at 20 Hz, not rate_hz=10"):
        validate_bag(validation.load_dataset(ideal_bag, 20.0), params, rate_hz=10.0)


def test_smoothed_velocities_beat_raw_slam_on_a_plant_log(real_bag):
    """The offline SLAM + IMU smoother on the fest18_real plant's log (noisy, late SLAM, biased
    IMU): v_y at least twice as close to the truth as the raw 10 Hz samples; the sysid/GP logs
    built on it have every row fresh."""
    from festgp.logs import load_dataset
    from festgp.logs import topics as T
    from festgp.logs.arrays import from_dataset
    from festgp.logs.smoother import smooth_log

    ds = load_dataset(real_bag, 50.0)
    v, std = smooth_log(ds)  # smoothed at 100 Hz from the bag, on the 50 Hz grid
    ok = ds.valid & (ds.gt("vx") > 3.0)
    fresh = ok & ds.fresh(T.SLAM_ODOM)
    for i, name in enumerate(("vx", "vy")):
        smooth = np.sqrt(np.mean((v[ok, i] - ds.gt(name)[ok]) ** 2))
        raw = np.sqrt(np.mean((ds.slam_v[fresh, i] - ds.gt(name)[fresh]) ** 2))
        assert smooth < 0.5 * raw, (name, smooth, raw)
    assert np.all(std[ok] > 0) and np.all(std[ok] < 0.05)
    arr = from_dataset(ds, reference="smoothed", lap_s=100.0)
    assert arr.age_s is None and np.allclose(arr.v[:, :2], v) and np.allclose(arr.v[:, 2], ds.imu_r)


def test_gp_train_cli_on_a_plant_log(real_bag, tmp_path):
    """`festgp gp train` on a bag: raw SLAM pairs by default; smoothed velocities, 20 ms pairs
    and the steering rate on request, with the provenance kept; an unknown feature is refused."""
    from typer.testing import CliRunner

    from festgp.cli import app
    from festgp.gp import load_gp
    from festgp.gp.io import read_metadata

    out = tmp_path / "gp.npz"
    args = ["gp", "train", "--bag", str(real_bag), "--out", str(out), "--steps", "5"]
    res = CliRunner().invoke(app, [*args, "--inducing", "8"])
    assert res.exit_code == 0, res.output
    assert load_gp(out).features.names == ("vx", "vy", "r", "delta", "a")
    assert read_metadata(out)["reference"] == "slam" and read_metadata(out)["step_s"] == 0.1
    smooth = ["--reference", "smoothed", "--rate", "50", "--step", "0.02"]
    res = CliRunner().invoke(app, [*args, *smooth, "--features", "vx,vy,r,delta,a,ddelta"])
    assert res.exit_code == 0, res.output
    assert load_gp(out).features.names == ("vx", "vy", "r", "delta", "a", "ddelta")
    meta = read_metadata(out)
    assert meta["reference"] == "smoothed" and meta["step_s"] == 0.02
    bad = CliRunner().invoke(app, [*args, "--features", "vx,speed"])
    assert bad.exit_code != 0 and "unknown GP features" in str(bad.exception)


def test_validation_against_the_smoothed_reference(real_bag, params):
    """The smoothed velocities are a reference too: the pose stays SLAM's, held, so the same
    start times are chosen as against raw SLAM; the velocities then differ."""
    kw = dict(horizons_s=(0.5, 1.0), steering="measured-ramp")
    slam = validate_bag(real_bag, params, reference="slam", **kw)
    smooth = validate_bag(real_bag, params, reference="smoothed", **kw)
    assert smooth.reference == "smoothed" and smooth.n_starts == slam.n_starts
    for h in (0.5, 1.0):
        a, b = slam.rmse["dynamic"][h], smooth.rmse["dynamic"][h]
        assert all(np.isfinite(list(b.values())))
        assert b["vy_rmse_mps"] != a["vy_rmse_mps"]


def test_train_from_logs_reads_bags_or_arrays(real_bag):
    """GP training from logs is one call: from the bag folder or from arrays already read, the
    same pairs and the same GP; the provenance names the logs, the physics and the settings."""
    from festgp.gp import TrainConfig, predict
    from festgp.gp.data import TrainingData, train_from_logs
    from festgp.logs.arrays import read_logs
    from festgp.physics.params import DEFAULT_CAR_FILE, load_car

    data = TrainingData("slam", 20.0, 0.1, ("vx", "vy", "r", "delta", "a"))
    cfg = TrainConfig(n_inducing=8, steps=5)
    res, report = train_from_logs([real_bag], None, data, cfg)
    sources = res.provenance.pop("sources")  # festgp's own topics (tests/test_ablation_logs.py)
    assert sources["features"]["vx"]["channels"][0]["topic"] == "/slam/odom"
    assert res.provenance == {
        "logs": [str(real_bag)],
        "physics": str(DEFAULT_CAR_FILE),
        "reference": "slam",
        "rate_hz": 20.0,
        "step_s": 0.1,
    }
    assert len(report.pairs) > 50 and report.pairs_s > 0 and report.train_s > 0
    arrays = read_logs([real_bag], 20.0, reference="slam")
    res2, report2 = train_from_logs(arrays, load_car(), data, cfg)
    np.testing.assert_array_equal(report2.pairs.x, report.pairs.x)
    np.testing.assert_array_equal(report2.pairs.y, report.pairs.y)
    x = report.pairs.x[:10]
    np.testing.assert_array_equal(predict(res2.predictor, x)[0], predict(res.predictor, x)[0])
