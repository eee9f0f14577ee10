"""Vehicle parameter file: loading, units, provenance, PyTree structure, clear errors."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
import yaml

from festgp.errors import ParameterFileError
from festgp.physics.params import DEFAULT_CAR_FILE, load_car
from festgp.physics.tyre import MF52Lateral


def test_fest18_values_and_units(car):
    p = car.params
    assert p.name == "FEST18"
    assert p.chassis.mass_kg == 255.0
    # 55/45 split: l_r / L = 0.55.
    assert p.chassis.lr_m / p.chassis.wheelbase_m == pytest.approx(0.55)
    assert p.chassis.wheelbase_m == pytest.approx(1.53)
    assert p.limits.max_power_w == 80e3  # kW converted
    assert p.limits.top_speed_mps == pytest.approx(110 / 3.6)  # km/h converted
    assert car.steering_dead_time_s == pytest.approx(0.150)
    # The steering range comes from the Ackermann table: between outer (26 deg) and inner (36.6).
    assert math.radians(26.0) < p.limits.max_steer_rad < math.radians(36.62)
    assert isinstance(p.tyre_front, MF52Lateral) and p.tyre_front.fz0_n == 667.0


def test_every_value_has_a_source_and_assumed_ones_say_so(car):
    doc = yaml.safe_load(DEFAULT_CAR_FILE.read_text())
    n_entries = sum(len(v) for k, v in doc.items() if isinstance(v, dict))
    assert len(car.provenance) >= n_entries - 1  # tyre_rear is an alias of tyre_front
    assert all(src.strip() for src in car.provenance.values())
    assert car.provenance["chassis.mass"].startswith("assumed")
    assert car.provenance["chassis.yaw_inertia"].startswith("assumed")
    assert "thesis" in car.provenance["chassis.front_weight_fraction"]


def test_pytree_leaves_are_fitable_and_settings_static(params):
    leaves = jax.tree_util.tree_leaves(params)
    # chassis 7 + aero 3 + 2 tyres x 8 + steering 2; limits/settings/name are static.
    assert len(leaves) == 7 + 3 + 16 + 2
    assert all(isinstance(x, float) for x in leaves)

    @jax.jit
    def total_mass_moment(p):
        return p.chassis.mass_kg * p.chassis.lf_m + p.limits.max_power_w * 0.0

    doubled = jax.tree_util.tree_map(lambda x: 2 * x, params)
    assert doubled.limits == params.limits
    assert float(total_mass_moment(doubled)) == pytest.approx(
        4 * params.chassis.mass_kg * params.chassis.lf_m
    )


def _write(tmp_path, mutate):
    doc = yaml.safe_load(DEFAULT_CAR_FILE.read_text())
    mutate(doc)
    path = tmp_path / "car.yaml"
    path.write_text(yaml.safe_dump(doc))
    (tmp_path / "ackermann_table.csv").write_text(
        (DEFAULT_CAR_FILE.parent / "ackermann_table.csv").read_text()
    )
    return path


def _set(doc, section, key, **entry):
    doc[section][key] = {**doc[section][key], **entry}


@pytest.mark.parametrize(
    ("mutate", "field", "words"),
    [
        (lambda d: d["chassis"].pop("mass"), "chassis.mass", "missing"),
        (lambda d: d["chassis"].update(massx={"value": 1}), "chassis.massx", "unknown"),
        (lambda d: _set(d, "chassis", "mass", value="heavy"), "chassis.mass", "number"),
        (lambda d: _set(d, "chassis", "mass", value=-3.0), "chassis.mass", "positive"),
        (lambda d: _set(d, "chassis", "wheelbase", unit="inch"), "chassis.wheelbase", "unit"),
        (lambda d: d["chassis"]["mass"].pop("source"), "chassis.mass", "source"),
        (lambda d: _set(d, "tyre_front", "model", value="mf99"), "tyre_front.model", "unknown"),
        (lambda d: d["tyre_rear"].pop("pky1"), "tyre_rear.pky1", "missing"),
        (lambda d: _set(d, "tyre_front", "pdy1", value=-2.9), "tyre_front", "sign"),
        (lambda d: d.update(extra={}), "extra", "unknown"),
        (lambda d: _set(d, "steering", "ackermann_table", value="nope.csv"), "steering", "nope"),
    ],
)
def test_malformed_file_names_file_and_field(tmp_path, mutate, field, words):
    def deep(doc):
        doc["tyre_rear"] = dict(doc["tyre_rear"])  # break the YAML alias
        mutate(doc)

    path = _write(tmp_path, deep)
    with pytest.raises(ParameterFileError) as err:
        load_car(path)
    msg = str(err.value)
    assert str(path) in msg and field in msg and words in msg


def test_degrees_are_converted(tmp_path):
    path = _write(tmp_path, lambda d: _set(d, "steering", "offset", value=0.5, unit="deg"))
    assert load_car(path).params.steering.offset_rad == pytest.approx(np.deg2rad(0.5))


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ParameterFileError, match="cannot read"):
        load_car(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("chassis: [unclosed\n")
    with pytest.raises(ParameterFileError, match="not valid YAML"):
        load_car(bad)
