"""The ablation trains on the team's own logs: a remapped copy of a simulated run (other topics and
types, degrees, km/h, rpm, an frd IMU, ackermann_msgs commands) read through its log map gives the
fit and the GP training pairs of the original; the GP file records where each feature came from."""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np
import pytest

pytest.importorskip("rosbags")

from test_logmap import REMAP_YAML, write_definitions, write_remapped

from festgp.ablation.config import AblationConfig, AblationConfigError, with_logs
from festgp.ablation.pipeline import check_training_logs, train_models
from festgp.errors import LogMapError
from festgp.logs import topics as T
from festgp.physics.params import load_car

RUN_S = 40.0
"""Two 25 s lap segments (the copy has no run metadata, so laps are time segments in both)."""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return write_definitions(tmp_path_factory.mktemp("ablation_logs"))


@pytest.fixture(scope="module")
def original(folder):
    """RUN_S seconds of pure pursuit on the fest18_real plant, recorded in festgp's layout."""
    from festgp.factory import make_controller, make_plant
    from festgp.logs import BagRecorder
    from festgp.sim.runner import GT_EXTRAS, run_closed_loop
    from festgp.track import load_track

    track = load_track("festgp-trackdrive")
    plant = make_plant("fest18_real", track)
    ctrl = make_controller("pure-pursuit", plant.car.params)
    path = folder / "original"
    with BagRecorder(path, extra_state_fields=GT_EXTRAS) as rec:
        run_closed_loop(track, ctrl, plant, max_time_s=RUN_S, recorder=rec)
    return path


@pytest.fixture(scope="module")
def remapped(folder, original):
    """The same run under the team's layout (tests/test_logmap.py), ROS 2 sqlite3."""
    return write_remapped(original, folder / "remapped")


def _tiny() -> AblationConfig:
    cfg = AblationConfig()
    return replace(
        cfg,
        fit=replace(cfg.fit, adam_steps=20, lbfgs_steps=0),
        gp=replace(cfg.gp, n_inducing=8, steps=10),
        source="tiny",
    )


@pytest.fixture(scope="module")
def trained(folder, original, remapped):
    """The training part of the ablation on the original (festgp's layout, no map) and on the
    remapped copy (its map)."""
    a = train_models(with_logs(_tiny(), [original]), folder / "out_a", progress=False)
    b = train_models(
        with_logs(_tiny(), [remapped], folder / "remap.yaml"), folder / "out_b", progress=False
    )
    return a, b


def test_remapped_logs_give_the_same_fit_and_gp_rows(trained, original, remapped, folder):
    a, b = trained
    assert a.data == {"source": "logs", "logs": [str(original)], "log_map": None}
    assert b.data["logs"] == [str(remapped)]
    assert b.data["log_map"] == str(folder / "remap.yaml")
    assert not (folder / "out_b" / "train").exists()  # nothing was driven
    pa, pb = load_car(a.car).params, load_car(b.car).params
    nominal = load_car().params
    moved = False
    for x, y, n in zip(*(jax.tree_util.tree_leaves(p) for p in (pa, pb, nominal)), strict=True):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-6, atol=1e-9)
        moved |= not np.allclose(np.asarray(x), np.asarray(n), rtol=1e-6)
    assert moved, "the fit left every parameter at its nominal value"
    assert len(a.pairs) == len(b.pairs) > 50
    np.testing.assert_array_equal(b.pairs.lap, a.pairs.lap)
    np.testing.assert_allclose(b.pairs.x, a.pairs.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.pairs.y, a.pairs.y, rtol=0, atol=1e-6)
    assert b.pairs.dropped == a.pairs.dropped


def test_gp_file_records_where_each_feature_came_from(trained, folder):
    from festgp.gp.io import read_metadata

    a, b = trained
    own, team = (read_metadata(t.gp)["sources"] for t in (a, b))
    assert own["reference"] == team["reference"] == "slam"
    assert own["log_map"] == "<default>" and team["log_map"] == str(folder / "remap.yaml")
    assert set(team["features"]) == {"vx", "vy", "r", "delta", "a"}
    (vx,) = team["features"]["vx"]["channels"]
    assert (vx["topic"], vx["field"], vx["unit"]) == ("/estimation/state", "vx_kmh", "km/h")
    (r,) = team["features"]["r"]["channels"]
    assert (r["topic"], r["field"], r["frame"]) == ("/sensors/imu", "angular_velocity.z", "frd")
    (delta,) = team["features"]["delta"]["channels"]
    assert (delta["topic"], delta["field"], delta["unit"], delta["scale"]) == (
        "/can/steering",
        "position[steer]",
        "deg",
        0.1,
    )
    (acc,) = team["features"]["a"]["channels"]
    assert (acc["topic"], acc["field"]) == ("/cmd", "drive.acceleration")
    assert "derived" in team["outputs"]["dvy"]
    assert team["outputs"]["dvy"]["channels"][0]["field"] == "vy_kmh"
    assert own["features"]["vx"]["channels"][0]["topic"] == T.SLAM_ODOM
    assert own["features"]["r"]["channels"][0]["topic"] == T.IMU
    assert own["features"]["delta"]["channels"][0]["field"] == "position[bicycle_angle]"


def test_gp_info_prints_the_sources(trained, run_cli):
    _, b = trained
    code, text, err = run_cli(["gp", "info", str(b.gp)])
    assert code == 0, err
    assert "/estimation/state vx_kmh [km/h]" in text
    assert "/can/steering position[steer] [deg x0.1]" in text
    assert "velocity reference: slam" in text


def test_rack_only_map_derives_the_steering_angle(folder):
    from festgp.gp.data import feature_sources
    from festgp.gp.features import FeatureSet
    from festgp.logs.logmap import default_map

    m = default_map()
    no_angle = type(m)(channels={k: v for k, v in m.channels.items() if k != "steering.angle"})
    src = feature_sources(FeatureSet(names=("vx", "delta", "ddelta")), "smoothed", no_angle)
    assert src["features"]["delta"]["derived"].startswith("bicycle angle from steering.rack")
    assert src["features"]["delta"]["channels"][0]["field"] == "position[rack]"
    assert src["features"]["ddelta"]["derived"] == "(delta[k+1] - delta[k]) / dt"
    assert "smoother" in src["features"]["vx"]["derived"]
    used = {c["channel"] for c in src["features"]["vx"]["channels"]}
    assert {"slam.vx", "imu.ax", "imu.r"} <= used


# ---- bad inputs ---------------------------------------------------------------------------------


def test_a_map_that_does_not_read_the_log_names_the_entry(folder, original, remapped):
    bad = folder / "imu_nope.yaml"
    imu = "topic: /sensors/imu, field: angular_velocity.z"
    bad.write_text(REMAP_YAML.replace(imu, imu.replace("/sensors/imu", "/imu")))
    with pytest.raises(LogMapError, match=r"field 'channels\.imu\.r': topic '/imu' of the map"):
        check_training_logs(with_logs(_tiny(), [remapped], bad))
    team_map = folder / "remap.yaml"  # the team's map does not read festgp's own layout
    with pytest.raises(LogMapError, match=r"original: field 'channels\.slam\.x': topic"):
        check_training_logs(with_logs(_tiny(), [original], team_map))


def test_missing_logs_and_a_map_without_logs_are_refused(folder, original):
    with pytest.raises(AblationConfigError, match=r"'recording\.logs\[0\]': no such log"):
        with_logs(_tiny(), [folder / "nope"])
    with pytest.raises(AblationConfigError, match=r"'recording\.log_map': a log map reads"):
        with_logs(_tiny(), [], folder / "remap.yaml")
    with pytest.raises(AblationConfigError, match=r"'recording\.logs': .* is given twice"):
        with_logs(_tiny(), [original, original])


def test_config_file_with_logs_and_driving_keys_is_refused(folder, original):
    from festgp.ablation.config import load_ablation_config

    good = folder / "team.yaml"
    good.write_text("recording: {tracks: [trackdrive-11], logs: [original], log_map: remap.yaml}\n")
    cfg = load_ablation_config(good)
    assert cfg.recording.logs == (str(original),)  # relative to the file's folder
    assert cfg.recording.log_map == str(folder / "remap.yaml")
    bad = folder / "both.yaml"
    bad.write_text("recording: {logs: [original], cautions: [0.7]}\n")
    with pytest.raises(AblationConfigError, match=r"'recording\.cautions': would be ignored"):
        load_ablation_config(bad)
