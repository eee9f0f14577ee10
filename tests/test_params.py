"""Vehicle parameter file: loading, units, provenance, PyTree structure, clear errors."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
import yaml

from festgp.errors import ParameterFileError
from festgp.physics.params import DEFAULT_CAR_FILE, load_car
from festgp.physics.tyre import (
    TYRE_LAWS,
    LinearTyre,
    MF52Lateral,
    SimplePacejka,
    TyreLaw,
    TyreLawSpec,
    register_tyre_law,
    scaled_friction,
    tyre_law,
)
from festgp.pytree import pytree_dataclass, replace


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


# --- YAML numbers ---------------------------------------------------------------------------


def test_yaml_exponent_floats_are_numbers():
    from festgp.yamlconfig import safe_load

    doc = safe_load("a: 2.55e2\nb: 1e3\nc: -1.5E-2\nd: 10\ne: 1.0e-4\nf: '1e3'\ng: .inf\n")
    want = {"a": 255.0, "b": 1000.0, "c": -0.015, "d": 10, "e": 1e-4, "f": "1e3", "g": math.inf}
    assert doc == want
    assert type(doc["d"]) is int and type(doc["b"]) is float
    assert safe_load("x: 1e\ny: e3\n") == {"x": "1e", "y": "e3"}  # not numbers


def test_exponent_without_a_dot_loads_in_a_vehicle_file(tmp_path):
    text = DEFAULT_CAR_FILE.read_text()
    line = "  mass: {value: 255.0, unit: kg,"
    assert line in text
    path = tmp_path / "car.yaml"
    path.write_text(text.replace(line, "  mass: {value: 2.55e2, unit: kg,"))
    (tmp_path / "ackermann_table.csv").write_text(
        (DEFAULT_CAR_FILE.parent / "ackermann_table.csv").read_text()
    )
    assert load_car(path).params.chassis.mass_kg == 255.0


# --- tyre-law registry ----------------------------------------------------------------------


def _tyre_doc(spec, tyre) -> dict:
    """A vehicle-file tyre section written from the registry entry alone."""
    entry = {"model": {"value": spec.model, "unit": "-", "source": "test"}}
    for key, (attr, unit) in spec.keys.items():
        entry[key] = {"value": float(getattr(tyre, attr)), "unit": unit, "source": "test"}
    return entry


SAMPLE_TYRES = {
    "mf52": MF52Lateral(1.3, 2.5, -0.1, -0.5, 0.6, 55.0, 2.5, 0.9, fz0_n=700.0),
    "simple": SimplePacejka(b=10.0, c=1.4, mu=1.6, e=0.2),
    "linear": LinearTyre(cornering_stiffness_n_per_rad=30e3),
}


def test_every_registered_law_loads_from_its_registry_keys(tmp_path):
    assert list(TYRE_LAWS) == list(SAMPLE_TYRES)
    for model, tyre in SAMPLE_TYRES.items():
        spec = TYRE_LAWS[model]
        assert tyre_law(tyre) is spec and isinstance(tyre, TyreLaw)
        path = _write(tmp_path, lambda d, s=spec, t=tyre: d.update(tyre_front=_tyre_doc(s, t)))
        loaded = load_car(path).params.tyre_front
        assert loaded == tyre, model
        half = scaled_friction(tyre, 0.5)
        if spec.peak is None:
            assert half == tyre
        else:
            assert getattr(half, spec.peak) == 0.5 * getattr(tyre, spec.peak)


@pytest.mark.parametrize(
    ("tyre", "words"),
    [
        (replace(SAMPLE_TYRES["mf52"], pky1=-1.0), "PKY1"),
        (replace(SAMPLE_TYRES["simple"], mu=0.0), "mu > 0"),
        (LinearTyre(cornering_stiffness_n_per_rad=-5.0), "positive cornering stiffness"),
    ],
)
def test_impossible_coefficients_name_the_tyre(tmp_path, tyre, words):
    spec = tyre_law(tyre)
    path = _write(tmp_path, lambda d: d.update(tyre_front=_tyre_doc(spec, tyre)))
    with pytest.raises(ParameterFileError, match=words) as err:
        load_car(path)
    assert "tyre_front" in str(err.value)


@pytree_dataclass
class _Fiala:
    """A brush-model stand-in: F_y = C a / (1 + |C a| / (mu F_z)) (a new law for the test)."""

    stiffness_n_per_rad: float
    mu: float

    def lateral_force(self, alpha, fz, ops=None):
        ca = self.stiffness_n_per_rad * alpha
        return ca / (1.0 + abs(ca) / (self.mu * fz))

    def cornering_stiffness(self, fz):
        return self.stiffness_n_per_rad + 0.0 * fz

    def peak_factor(self, fz):
        return self.mu * fz

    def friction(self, fz):
        return self.mu + 0.0 * fz

    def invalid(self):
        return None if self.stiffness_n_per_rad > 0 and self.mu > 0 else "brush needs C, mu > 0"


def test_a_new_tyre_law_is_one_class_and_one_registry_entry(tmp_path, params):
    from festgp.control.speed import qss_car_from_params
    from festgp.sysid.params import locate
    from festgp.sysid.yamlio import _tyre_section

    spec = TyreLawSpec(
        "brush",
        _Fiala,
        {"stiffness": ("stiffness_n_per_rad", "N/rad"), "mu": ("mu", "-")},
        stiffness="stiffness_n_per_rad",
        peak="mu",
    )
    register_tyre_law(spec)
    try:
        with pytest.raises(ValueError, match="registered already"):
            register_tyre_law(spec)
        tyre = _Fiala(25e3, 1.5)
        section = _tyre_section(tyre, "test")  # the fitted-YAML writer
        assert section["model"]["value"] == "brush" and section["stiffness"]["unit"] == "N/rad"
        path = _write(tmp_path, lambda d: d.update(tyre_front=section, tyre_rear=section))
        car = load_car(path)
        assert car.params.tyre_front == tyre
        field = locate(car.params, "cornering_stiffness_rear")  # system identification
        assert field == ("tyre_rear", "stiffness_n_per_rad", "tyre_rear.stiffness", "N/rad")
        assert locate(car.params, "tyre_peak_front")[2] == "tyre_front.mu"
        assert scaled_friction(tyre, 0.5).mu == 0.75
        assert qss_car_from_params(car.params).mu == 1.5  # the speed targets' road mu
    finally:
        TYRE_LAWS.pop("brush")
    with pytest.raises(TypeError, match="does not implement TyreLaw"):
        register_tyre_law(TyreLawSpec("nothing", dict, {}))
    with pytest.raises(TypeError, match="not a registered tyre law"):
        tyre_law(_Fiala(1.0, 1.0))
