"""Property-based tests (hypothesis) of the file readers: whatever a file holds, the reader gives
its object or the project's own error naming the file, never another exception.

Vehicle YAML (:func:`festgp.physics.params.load_car`) and plant YAML
(:func:`festgp.sim.config.load_plant_config`): random structural mutations of the shipped files
(values replaced by other types and magnitudes, entries deleted or added) and random edits of their
text. Track files (:func:`festgp.track.load_track`): cone sets and centre lines drawn around the
built-in trackdrive layout, written as fssim YAML, eufs/FSDS CSV and TUM CSV, then edited.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from festgp.errors import InputFileError, ParameterFileError, TrackFileError
from festgp.physics.params import DEFAULT_CAR_FILE, Car, load_car
from festgp.sim.config import PLANTS_DIR, PlantConfig, PlantConfigError, load_plant_config
from festgp.track import load_track
from festgp.track.geometry import Track

SETTINGS = settings(
    max_examples=50,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

LEAVES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(
        [0, -1, 1e9, -1e-9, 1e300, 10**400, "1.0e9", "2.55e2", "nan", "-.inf", "mm", "deg"]
    ),
    st.text(max_size=6),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.sampled_from(["value", "unit", "source", "x"]), st.integers(), max_size=3),
)
EDGE_VALUES = st.sampled_from(
    [10**400, -(10**400), math.nan, math.inf, "x", "", None, True, [], [1.0], [1.0, "y"], {}]
)
"""Values at the edges of what a number field may meet."""
TEXT_NOISE = st.text(alphabet=":{}[]-#,&*!|>%@`'\"\n\t 0123456789.eE", min_size=1, max_size=6)


def _paths(node, prefix=()):
    """Every key path in a nested mapping/list document."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for k, v in items:
        out.append((*prefix, k))
        if isinstance(v, dict | list) and v:
            out.extend(_paths(v, (*prefix, k)))
    return out


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


@st.composite
def mutated(draw, doc: dict, leaves=LEAVES) -> dict:
    """``doc`` with 1-3 random replacements (from ``leaves``), deletions or unknown keys."""
    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get(doc, path[:-1])
        op = draw(st.sampled_from(["set", "set", "delete", "add"]))
        if op == "set":
            parent[path[-1]] = draw(leaves)
        elif op == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.sampled_from(["extra", "mass_kg", "value", 3, None]))] = draw(leaves)
    return doc


@st.composite
def edited_text(draw, text: str) -> str:
    """``text`` with a random chunk inserted, deleted or the tail cut off."""
    pos = draw(st.integers(0, len(text)))
    op = draw(st.sampled_from(["insert", "delete", "truncate"]))
    if op == "insert":
        return text[:pos] + draw(TEXT_NOISE) + text[pos:]
    if op == "delete":
        return text[:pos] + text[pos + draw(st.integers(1, 40)) :]
    return text[:pos]


def _plain(doc):
    """The YAML document without anchors (the shipped file aliases tyre_rear to tyre_front)."""
    return yaml.safe_load(yaml.safe_dump(doc))


CAR_DOC = _plain(yaml.safe_load(DEFAULT_CAR_FILE.read_text()))
PLANT_DOC = yaml.safe_load((PLANTS_DIR / "fest18_real.yaml").read_text())
PLANT_DOC["car"] = str(DEFAULT_CAR_FILE)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("properties")
    shutil.copy(DEFAULT_CAR_FILE.parent / "ackermann_table.csv", d)
    return d


def _loads_or_names_file(load, path: Path, ok_type, error_type):
    try:
        obj = load(path)
    except error_type as exc:
        assert str(path) in str(exc), str(exc)
        return None
    assert isinstance(obj, ok_type)
    return obj


def _dump(doc) -> str:
    try:
        return yaml.safe_dump(doc, allow_unicode=True)
    except yaml.YAMLError:  # e.g. a key type PyYAML cannot represent; write it as text
        return repr(doc)


# ---- vehicle YAML -----------------------------------------------------------------------------


@SETTINGS
@given(doc=mutated(CAR_DOC))
def test_mutated_vehicle_yaml_loads_or_names_the_file(workdir, doc):
    path = workdir / "car.yaml"
    path.write_text(_dump(doc))
    car = _loads_or_names_file(load_car, path, Car, ParameterFileError)
    if car is not None:  # what loads is physical
        ch = car.params.chassis
        assert all(math.isfinite(v) and v > 0 for v in (ch.mass_kg, ch.cog_height_m, ch.lf_m))


@SETTINGS
@given(text=edited_text(DEFAULT_CAR_FILE.read_text()))
def test_edited_vehicle_yaml_text_loads_or_names_the_file(workdir, text):
    path = workdir / "car_text.yaml"
    path.write_text(text)
    _loads_or_names_file(load_car, path, Car, ParameterFileError)


def test_the_unmutated_vehicle_yaml_loads(workdir):
    path = workdir / "car_plain.yaml"
    path.write_text(_dump(CAR_DOC))
    assert load_car(path).params.chassis.mass_kg == load_car().params.chassis.mass_kg


# ---- plant YAML -------------------------------------------------------------------------------


@SETTINGS
@given(doc=mutated(PLANT_DOC))
def test_mutated_plant_yaml_loads_or_names_the_file(workdir, doc):
    path = workdir / "plant.yaml"
    path.write_text(_dump(doc))
    cfg = _loads_or_names_file(load_plant_config, path, PlantConfig, PlantConfigError)
    if cfg is not None:
        assert cfg.sensors.slam.position_noise_m >= 0 and cfg.dt_s > 0


@SETTINGS
@given(text=edited_text((PLANTS_DIR / "fest18_real.yaml").read_text()))
def test_edited_plant_yaml_text_loads_or_names_the_file(workdir, text):
    path = workdir / "plant_text.yaml"
    path.write_text(text.replace("../fest18/vehicle.yaml", str(DEFAULT_CAR_FILE)))
    _loads_or_names_file(load_plant_config, path, PlantConfig, PlantConfigError)


# ---- track files ------------------------------------------------------------------------------

BASE = load_track("festgp-trackdrive")
EVERY = 8  # every 8th boundary sample as a cone (about 4 m apart)


@st.composite
def cone_sets(draw):
    """Blue/yellow cones from the built-in layout: a random contiguous share, jittered, some
    dropped or swapped, optionally shuffled; or a few random points."""
    if draw(st.booleans()):
        n = draw(st.integers(0, 12))
        pts = st.tuples(st.floats(-50, 50), st.floats(-50, 50))
        return (
            np.array(draw(st.lists(pts, min_size=n, max_size=n))).reshape(-1, 2),
            np.array(draw(st.lists(pts, min_size=n, max_size=n))).reshape(-1, 2),
        )
    left, right = BASE.left_boundary[::EVERY], BASE.right_boundary[::EVERY]
    share = draw(st.floats(0.05, 1.0))
    k = max(1, int(share * len(left)))
    jitter = draw(st.floats(0.0, 3.0))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    left = left[:k] + rng.normal(scale=jitter, size=(k, 2))
    right = right[:k] + rng.normal(scale=jitter, size=(k, 2))
    if draw(st.booleans()):
        keep = rng.random(k) > draw(st.floats(0.0, 0.5))
        left, right = left[keep], right[keep]
    if draw(st.booleans()):
        left, right = right, left
    if draw(st.booleans()):
        rng.shuffle(left)
    return left, right


def _fssim(left, right) -> str:
    doc = {"cones_left": left.tolist(), "cones_right": right.tolist()}
    return yaml.safe_dump(doc)


def _eufs(left, right, header: bool) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if header:
        w.writerow(["tag", "x", "y", "direction", "x_variance", "y_variance", "xy_covariance"])
    for tag, pts in (("blue", left), ("yellow", right)):
        for x, y in pts:
            w.writerow([tag, f"{x:.3f}", f"{y:.3f}", 0, 0.01, 0.01, 0.0])
    return buf.getvalue()


def _tum(scale: float, widths: tuple[float, float], every: int) -> str:
    c = BASE.centre[::every] * scale
    rows = [f"{x:.3f},{y:.3f},{widths[1]:.3f},{widths[0]:.3f}" for x, y in c]
    return "# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(rows) + "\n"


@st.composite
def track_files(draw) -> tuple[str, str]:
    fmt = draw(st.sampled_from(["fssim", "eufs", "fsds", "tum"]))
    if fmt == "tum":
        widths = (draw(st.floats(-1.0, 6.0)), draw(st.floats(-1.0, 6.0)))
        text = _tum(draw(st.floats(0.05, 2.0)), widths, draw(st.integers(1, 200)))
        return ".csv", text
    left, right = draw(cone_sets())
    if fmt == "fssim":
        return ".yaml", _fssim(left, right)
    return ".csv", _eufs(left, right, header=fmt == "eufs")


def _load_track_or_error(path: Path):
    try:
        track = load_track(path)
    except TrackFileError as exc:
        assert str(path) in str(exc), str(exc)
        return None
    assert isinstance(track, Track)
    assert track.length > 0 and np.all(np.isfinite(track.centre))
    return track


@SETTINGS
@given(file=track_files())
def test_random_cone_sets_give_a_track_or_a_track_error(workdir, file):
    suffix, text = file
    path = workdir / f"track{suffix}"
    path.write_text(text)
    _load_track_or_error(path)


@SETTINGS
@given(file=track_files(), data=st.data())
def test_malformed_track_files_give_a_track_or_a_track_error(workdir, file, data):
    suffix, text = file
    path = workdir / f"track_edit{suffix}"
    path.write_text(data.draw(edited_text(text)))
    _load_track_or_error(path)


FSSIM_DOC = {
    "cones_left": BASE.left_boundary[::EVERY].tolist(),
    "cones_right": BASE.right_boundary[::EVERY].tolist(),
    "cones_orange": [[0.0, 1.0]],
    "starting_pose_front_wing": [0.0, 0.0, 0.0],
}


@SETTINGS
@given(doc=mutated(FSSIM_DOC, EDGE_VALUES))
def test_mutated_fssim_yaml_gives_a_track_or_a_track_error(workdir, doc):
    path = workdir / "track_doc.yaml"
    path.write_text(_dump(doc))
    _load_track_or_error(path)


@SETTINGS
@given(raw=st.binary(max_size=300))
def test_arbitrary_bytes_as_a_track_file_give_a_track_error(workdir, raw):
    path = workdir / "track_bytes.yaml"
    path.write_bytes(raw)
    with pytest.raises(TrackFileError) as err:
        load_track(path)
    assert str(path) in str(err.value) and isinstance(err.value, InputFileError)


def test_the_generated_files_of_the_whole_layout_load(workdir):
    """The generators are sound: the full layout in each format loads as a closed track."""
    left, right = BASE.left_boundary[::EVERY], BASE.right_boundary[::EVERY]
    for name, text in (
        ("full.yaml", _fssim(left, right)),
        ("full_eufs.csv", _eufs(left, right, header=True)),
        ("full_fsds.csv", _eufs(left, right, header=False)),
        ("full_tum.csv", _tum(1.0, (1.5, 1.5), 4)),
    ):
        path = workdir / name
        path.write_text(text)
        track = load_track(path)
        assert track.closed and track.length == pytest.approx(BASE.length, rel=0.1), name
