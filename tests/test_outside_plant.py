"""Plants from outside festgp: ``--plant module:factory``, a plant YAML's ``model:`` key and the
``festgp.plants`` entry points, driven through the CLI; the example plant
(``tests/plants/single_track.py``, plain numpy) and its stated grip in the summary."""

from __future__ import annotations

import json
import math
from importlib.metadata import EntryPoint
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from festgp.control.speed import qss_reference
from festgp.factory import PlantFactoryError, check_plant, make_plant, plant_config, plant_grip
from festgp.sim.config import PlantConfigError, load_plant_config
from festgp.track import load_track

REPO = Path(__file__).resolve().parents[1]
SPEC = "tests.plants.single_track:make"
EXAMPLE_YAML = REPO / "tests" / "plants" / "single_track.yaml"


@pytest.fixture()
def in_repo(monkeypatch):
    """The module path ``tests.plants...`` is found from the checkout's root (as on the CLI)."""
    monkeypatch.chdir(REPO)


def test_the_example_plant_drives_a_lap_through_the_cli(in_repo, tmp_path):
    from typer.testing import CliRunner

    from festgp.cli import app

    out = tmp_path / "sim"
    args = ["sim", "--plant", SPEC, "--controller", "pure-pursuit", "--laps", "1"]
    args += ["--track", "festgp-trackdrive", "--out", str(out)]
    res = CliRunner().invoke(app, args, env={"COLUMNS": "200"})
    assert res.exit_code == 0, (res.output, res.exception)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["aborted"] is None
    assert summary["laps_completed"] == 1
    assert summary["cones_hit"] == 0
    (lap,) = summary["lap_times_s"]
    assert math.isfinite(lap) and lap > 0
    assert (out / "bag").is_dir() and (out / "run.png").is_file()
    # the plant's own QSS lap (its stated grip), not the car file's
    track = load_track("festgp-trackdrive")
    plant = make_plant(SPEC, track)
    own = qss_reference(track, plant.qss_params)
    car_file = qss_reference(track, plant.car.params)
    assert summary["qss_source"] == "plant"
    assert summary["qss_lap_time_s"] == pytest.approx(own)
    assert summary["qss_lap_time_car_file_s"] == pytest.approx(car_file)
    assert own > 1.1 * car_file  # less grip and no downforce: a slower QSS lap
    assert lap > own  # nothing laps faster than its quasi-steady limit
    assert summary["lap_time_ratio_to_qss"] == [pytest.approx(lap / own)]
    assert summary["plant_file"] == SPEC


def _is_example(plant) -> bool:
    return type(plant).__module__ == "tests.plants.single_track" and type(plant).__name__ == (
        "SingleTrackPlant"
    )


def test_a_plant_file_names_its_model_and_the_sensors_it_keeps(in_repo):
    config = load_plant_config(EXAMPLE_YAML)
    assert config.model == SPEC
    assert config.car_path() == (REPO / "data" / "fest18" / "vehicle.yaml").resolve()
    plant = make_plant(EXAMPLE_YAML)
    assert _is_example(plant)
    assert plant.config.sensors.slam.latency_s == 0.05
    assert plant.config.sensors.imu.accel_noise_mps2 == 0.0
    bare = make_plant(SPEC)  # a bare module:factory: PlantConfig's default sensors
    assert bare.config.sensors.slam.latency_s == pytest.approx(0.1)


def test_an_entry_point_names_a_plant(in_repo, monkeypatch):
    import festgp.factory as factory

    seen = []

    def entry_points(group):
        seen.append(group)
        return [EntryPoint("single-track-example", SPEC, group)]

    monkeypatch.setattr(factory, "entry_points", entry_points)
    assert _is_example(make_plant("single-track-example"))
    assert seen == ["festgp.plants"]
    seen.clear()
    assert plant_config("ideal").source.endswith("ideal.yaml")  # a YAML of that name comes first
    assert seen == []


@pytest.mark.parametrize(
    ("spec", "pattern"),
    [
        (
            "festgp_no_such_module:make",
            r"plant factory 'festgp_no_such_module:make': cannot import module "
            r"'festgp_no_such_module' \(ModuleNotFoundError",
        ),
        ("festgp.factory:no_such_plant", r"'festgp.factory:no_such_plant': module .* has no"),
        ("festgp.factory:PLANT_ENTRY_POINTS", r"'PLANT_ENTRY_POINTS' is not callable"),
        ("festgp.factory:make_controller", r"cannot be called with config, track, car"),
        (
            "festgp.sim.config:ideal",
            r"'festgp.sim.config:ideal': returned a PlantConfig without the plant protocol's "
            r"members: car .*, rack_target, reset, advance",
        ),
    ],
)
def test_a_factory_that_gives_no_plant_is_one_error_naming_it(spec, pattern):
    with pytest.raises(PlantFactoryError, match=pattern):
        make_plant(spec)


def test_a_plant_file_with_a_bad_model_names_the_file_and_field(tmp_path):
    car = REPO / "data" / "fest18" / "vehicle.yaml"
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"car: {car}\nmodel: not a factory\n")
    with pytest.raises(PlantConfigError, match=r"bad\.yaml: field 'model': expected 'module:"):
        load_plant_config(bad)
    missing = tmp_path / "missing.yaml"
    missing.write_text(f"car: {car}\nmodel: festgp_no_such_module:make\n")
    with pytest.raises(
        PlantFactoryError, match=r"missing\.yaml: field 'model': plant factory 'festgp_no_such"
    ):
        make_plant(missing)


def test_check_plant_lists_what_is_wrong(in_repo):
    plant = make_plant(SPEC)
    check_plant(plant)  # the example passes
    plant.max_steer_rad = 2.0
    plant.dt_s = 0.0
    with pytest.raises(PlantFactoryError, match=r"dt_s = 0\.0, max_steer_rad = 2\.0"):
        check_plant(plant, "mine:make")


def test_plant_grip_is_the_stated_one_else_the_car_files(in_repo, car):
    plant = make_plant(SPEC)
    grip, stated = plant_grip(plant)
    assert stated and grip is not plant.car.params
    assert plant_grip(SimpleNamespace(car=car)) == (car.params, False)


# ---- the example plant itself ---------------------------------------------------------------


def _drive(plant, steer_of_t, speed_mps: float, duration_s: float, period_s: float = 0.01):
    """Hold a speed by a P-loop on v_x and steer by ``steer_of_t``; stacked ground truth."""
    plant.reset(0.0, 0.0, 0.0, speed_mps)
    outs = []
    t = 0.0
    while t < duration_s:
        vx = plant.state[3]
        out = plant.advance(3.0 * (speed_mps - vx), steer_of_t(t), period_s)
        outs.append(out)
        t = float(out.time_s[-1])
    return type(outs[0])(*(np.concatenate([np.asarray(o[i]) for o in outs]) for i in range(9)))


def test_the_example_plant_corners_at_the_grip_it_states(in_repo):
    """A slow ramp steer at 12 m/s: the lateral acceleration levels off at the stated mu g (the
    friction ellipse), and no higher; the rack reads back the real angle through the table."""
    plant = make_plant(SPEC)
    mu = plant.qss_params.tyre_front.friction(1.0)
    out = _drive(plant, lambda t: min(0.02 * t, plant.max_steer_rad), 12.0, 8.0)
    assert np.all(np.isfinite(out.body))
    ay = np.abs(out.accel[:, 1])
    assert ay.max() > 0.9 * mu * 9.81
    assert ay.max() < 1.02 * mu * 9.81
    rack_back = np.interp(out.rack_m, plant._rack_nodes, plant._delta_nodes)
    np.testing.assert_allclose(rack_back, out.delta_rad, atol=1e-6)


def test_the_example_plant_lags_and_limits_its_steering(in_repo):
    plant = make_plant(SPEC)
    tau = plant.params.steer_time_constant_s
    out = _drive(plant, lambda t: 0.05, 10.0, tau)  # one time constant after a step
    assert out.delta_rad[-1] == pytest.approx(0.05 * (1 - math.exp(-1)), rel=0.02)
    out = _drive(plant, lambda t: 1.0, 5.0, 1.0)
    assert out.delta_rad.max() <= plant.max_steer_rad + 1e-12
    assert out.delta_rad[-1] == pytest.approx(plant.max_steer_rad, rel=1e-3)
