"""Track files: every shared example loads correctly; every malformed file names file and field."""

from pathlib import Path

import numpy as np
import pytest

from festgp.errors import InputFileError, TrackFileError
from festgp.track import builtin_track, detect_format, load_track

TRACKS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "tracks"
needs_data = pytest.mark.skipif(
    not TRACKS.is_dir(), reason=f"shared example tracks not found at {TRACKS}"
)

# file -> (closed, is skidpad)
EXAMPLES = {
    "fssim/FSG.yaml": (True, False),
    "fssim/acceleration.yaml": (False, False),
    "fssim/skidpad.yaml": (False, True),
    "eufs/acceleration.csv": (False, False),
    "eufs/peanut.csv": (True, False),
    "eufs/skidpad.csv": (False, True),
    "eufs/small_track.csv": (True, False),
    "tumftm/Spielberg.csv": (True, False),
}


@pytest.fixture(scope="module")
def loaded():
    if not TRACKS.is_dir():
        pytest.skip(f"shared example tracks not found at {TRACKS}")
    return {name: load_track(TRACKS / name) for name in EXAMPLES}


@needs_data
def test_examples_cover_the_shared_folder():
    files = {
        str(p.relative_to(TRACKS)) for p in TRACKS.glob("*/*") if p.suffix in (".yaml", ".csv")
    }
    assert files == set(EXAMPLES)


@needs_data
@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_loads_with_right_closure(loaded, name):
    t = loaded[name]
    closed, is_skidpad = EXAMPLES[name]
    assert t.closed is closed
    assert t.self_crossing is is_skidpad
    assert t.name == Path(name).stem
    assert t.n >= 4 and np.all(np.isfinite(t.kappa)) and np.all(t.width_left > 0)
    t.validate()
    # the car starts on the track, heading along it
    s0, _, _ = t.project(np.array(t.start_pose[:2]), s_guess=0.0 if is_skidpad else None)
    assert t.inside(np.array(t.start_pose[:2]), s_guess=s0 if is_skidpad else None)
    assert abs(t.heading_error(t.start_pose[2], s0)) < np.radians(20)  # peanut: 18 deg


@needs_data
@pytest.mark.parametrize(
    "name", [n for n, (_, sk) in EXAMPLES.items() if not sk and "tum" not in n]
)
def test_blue_cones_are_on_the_left(loaded, name):
    t = loaded[name]
    _, e_left, _ = t.project(t.cones_left)
    _, e_right, _ = t.project(t.cones_right)
    assert np.mean(e_left) > 1.0 and np.mean(e_right) < -1.0
    assert np.mean(e_left > 0) > 0.95 and np.mean(e_right < 0) > 0.95


@needs_data
def test_fsg_trackdrive(loaded):
    t = loaded["fssim/FSG.yaml"]
    assert 290.0 < t.length < 320.0
    width = t.width_left + t.width_right
    assert width.min() >= 3.0 and width.max() <= 5.5
    assert len(t.cones_left) == 95 and len(t.cones_right) == 89
    assert np.hypot(*t.centre[0]) < 1.0  # s = 0 at the start pose (0, 0)
    assert np.max(np.abs(np.diff(t.kappa))) < 0.03  # smooth: < 0.03 1/m per 0.5 m


@needs_data
def test_acceleration_runs_through_the_stopping_zone(loaded):
    fs = loaded["fssim/acceleration.yaml"]
    assert fs.centre[-1, 0] == pytest.approx(175.0, abs=0.5)  # orange cones to x = 175 m
    assert fs.centre[0, 0] < -2.0  # back to the staged car at x = -2 m
    assert np.allclose(fs.width_left, 1.9, atol=0.01) and np.allclose(fs.kappa, 0.0, atol=1e-6)
    eu = loaded["eufs/acceleration.csv"]
    assert eu.centre[0, 0] < -53.0 and eu.centre[-1, 0] == pytest.approx(50.0, abs=0.5)


@needs_data
@pytest.mark.parametrize(
    ("name", "distance"), [("fssim/skidpad.yaml", 18.25), ("eufs/skidpad.csv", 18.5)]
)
def test_skidpad_files_follow_the_rules_sequence(loaded, name, distance):
    t = loaded[name]
    radius = distance / 2.0
    entry = t.project(np.array(t.start_pose[:2]), s_guess=0.0)[0]
    entry_len = float(np.argmax(np.abs(t.kappa) > 0.5 / radius)) * t.spacing
    lap = 2 * np.pi * radius
    assert np.mean(
        t.kappa[(t.s > entry_len + 1) & (t.s < entry_len + 2 * lap - 1)]
    ) == pytest.approx(-1.0 / radius, rel=1e-3)  # two laps of the right circle first
    assert np.mean(t.kappa[(t.s > entry_len + 2 * lap + 1) & (t.s < entry_len + 4 * lap - 1)]) == (
        pytest.approx(1.0 / radius, rel=1e-3)
    )
    assert entry < 1.0
    centres = []
    for lo in (entry_len + 1.0, entry_len + 2 * lap + 1.0):
        pts = t.centre[(t.s > lo) & (t.s < lo + lap - 2.0)]
        a = np.column_stack([2 * pts, np.ones(len(pts))])
        sol = np.linalg.lstsq(a, np.sum(pts**2, axis=1), rcond=None)[0]
        centres.append(sol[:2])
    assert np.hypot(*(centres[0] - centres[1])) == pytest.approx(distance, abs=0.05)


@needs_data
def test_eufs_skidpad_blue_cones_left_of_driving_direction(loaded):
    t = loaded["eufs/skidpad.csv"]
    assert np.mean(t.project(t.cones_left)[1]) > 1.0
    assert np.mean(t.project(t.cones_right)[1]) < -1.0


@needs_data
def test_tum_centre_line(loaded):
    t = loaded["tumftm/Spielberg.csv"]
    data = np.loadtxt(TRACKS / "tumftm/Spielberg.csv", delimiter=",", comments="#")
    assert t.length == pytest.approx(4318.0, rel=0.01)
    assert (
        9.0 < np.min(t.width_left + t.width_right) and np.max(t.width_left + t.width_right) < 16.0
    )
    assert t.interpolate(0.0).width_right == pytest.approx(data[0, 2], abs=0.05)
    assert t.interpolate(0.0).width_left == pytest.approx(data[0, 3], abs=0.05)
    assert np.max(np.abs(t.kappa)) < 0.12  # no overshoot from the 5 m input spacing


@needs_data
def test_fsds_headerless_csv_and_content_detection(tmp_path):
    src = (TRACKS / "eufs/small_track.csv").read_text()
    fsds = tmp_path / "fsds_track.csv"
    fsds.write_text("\n".join(src.splitlines()[1:]) + "\n")
    assert detect_format(fsds.read_text()) == "fsds"
    a, b = load_track(TRACKS / "eufs/small_track.csv"), load_track(fsds)
    assert np.allclose(a.centre, b.centre)
    odd_name = tmp_path / "layout.txt"  # recognised by content, not by extension
    odd_name.write_text((TRACKS / "fssim/FSG.yaml").read_text())
    assert detect_format(odd_name.read_text()) == "fssim"
    assert load_track(odd_name).closed


def test_builtin_names_load():
    assert load_track("skidpad").self_crossing
    assert not load_track("acceleration").closed
    assert np.allclose(load_track("trackdrive-3").centre, builtin_track("trackdrive-3").centre)


# ------------------------------------------------------------------------- malformed files
FSSIM_OK = """cones_left:
- [0.0, 2.0]
- [5.0, 2.0]
- [10.0, 2.0]
- [15.0, 2.0]
cones_right:
- [0.0, -2.0]
- [5.0, -2.0]
- [10.0, -2.0]
- [15.0, -2.0]
starting_pose_front_wing: [-1.0, 0.0, 0.0]
"""
EUFS_HEADER = "tag,x,y,direction,x_variance,y_variance,xy_covariance\n"


def eufs_rows(n=5):
    rows = [f"blue,{5.0 * i},2.0,0.0,0.01,0.01,0.0" for i in range(n)]
    rows += [f"yellow,{5.0 * i},-2.0,0.0,0.01,0.01,0.0" for i in range(n)]
    return rows


def circle_tum(width):
    th = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    lines = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"]
    lines += [f"{10 * np.cos(a):.4f},{10 * np.sin(a):.4f},{width},1.0" for a in th]
    return "\n".join(lines) + "\n"


MALFORMED = {
    "no_right.yaml": (FSSIM_OK.split("cones_right")[0], "cones_right"),
    "text_value.yaml": (FSSIM_OK.replace("[5.0, 2.0]", "[5.0, abc]"), "cones_left"),
    "short_pair.yaml": (FSSIM_OK.replace("[5.0, -2.0]", "[5.0]"), "cones_right"),
    "few.yaml": (
        "cones_left: [[0, 2], [5, 2]]\ncones_right: [[0, -2], [5, -2], [9, -2]]\n",
        "cones_left",
    ),
    "pose.yaml": (FSSIM_OK.replace("[-1.0, 0.0, 0.0]", "[-1.0, 0.0]"), "starting_pose_front_wing"),
    "orange.yaml": (FSSIM_OK + "cones_orange: 7\n", "cones_orange"),
    "no_y.csv": ("tag,x,direction\nblue,1.0,0.0\n", "y"),
    "bad_x.csv": (EUFS_HEADER + "\n".join([*eufs_rows(), "blue,1.O,2.0,0,0,0,0"]) + "\n", "x"),
    "bad_tag.csv": (
        EUFS_HEADER + "\n".join([*eufs_rows(), "purple,1.0,2.0,0,0,0,0"]) + "\n",
        "tag",
    ),
    "few_blue.csv": (EUFS_HEADER + "\n".join(eufs_rows()[3:]) + "\n", "blue"),
    "short_row.csv": (EUFS_HEADER + "\n".join([*eufs_rows(), "yellow,3.0"]) + "\n", "y"),
    "fsds_bad.csv": ("\n".join([*eufs_rows(), "yellow,x,1"]) + "\n", "x"),
    "tum_text.csv": (circle_tum(1.0).replace("1.0\n", "wide\n", 1), "w_tr_left_m"),
    "tum_short.csv": (circle_tum(1.0) + "1.0,2.0,3.0\n", "w_tr_left_m"),
    "tum_few.csv": ("# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,1,1\n5,0,1,1\n", "x_m, y_m"),
    "tum_negative.csv": (circle_tum(-1.0), "w_tr_right_m"),
    "tum_crossing.csv": (circle_tum(1.0).replace(",1.0\n", ",12.0\n"), "boundaries"),
}


@pytest.mark.parametrize("fname", sorted(MALFORMED))
def test_malformed_file_names_file_and_field(tmp_path, fname):
    text, field = MALFORMED[fname]
    path = tmp_path / fname
    path.write_text(text)
    with pytest.raises(TrackFileError) as err:
        load_track(path)
    assert isinstance(err.value, InputFileError)
    assert err.value.field == field
    assert str(path) in str(err.value) and f"field '{field}'" in str(err.value)


@pytest.mark.parametrize(
    "text", ["just some words\n", "cones_left: [[0, 1]\n", "", "a: 1\nb: [2, 3]\n", "1,2,3\n"]
)
def test_unrecognised_or_broken_files_raise_one_error(tmp_path, text):
    path = tmp_path / "weird.yaml"
    path.write_text(text)
    with pytest.raises(TrackFileError) as err:
        load_track(path)
    assert str(path) in str(err.value)


def test_missing_file_and_unknown_builtin(tmp_path):
    with pytest.raises(TrackFileError, match="no such file"):
        load_track(tmp_path / "nope.yaml")
    with pytest.raises(TrackFileError, match="no such file"):
        load_track("fsg-north")
    with pytest.raises(TrackFileError) as err:
        builtin_track("fsg-north")
    assert err.value.field == "name"


def test_valid_minimal_files_load(tmp_path):
    p = tmp_path / "ok.yaml"
    p.write_text(FSSIM_OK)
    t = load_track(p)
    assert not t.closed and np.allclose(t.width_left, 2.0)
    q = tmp_path / "ok.csv"
    q.write_text(EUFS_HEADER + "\n".join([*eufs_rows(), "midpoint,1,0,0,0,0,0"]) + "\n")
    assert np.allclose(load_track(q).width_right, 2.0)
