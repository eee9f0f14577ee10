"""Tests of the TTC-layout rig data reader, test splitter and generator (physics.tyre_rig)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.io import savemat

from festgp.errors import InputFileError, RigDataError
from festgp.physics.tyre import MF52Lateral
from festgp.physics.tyre_rig import (
    CHANNELS,
    RigData,
    generate_rig_data,
    read_rig,
    split_tests,
    to_festgp,
    write_rig_csv,
    write_rig_mat,
)

REFERENCE = MF52Lateral(1.0, 2.93, 0.0, -0.59, 0.74, 60.66, 2.641)
SOFT = MF52Lateral(1.24, 2.81, -0.309, -0.59, 0.74, 60.66, 2.641)
LOADS = (300.0, 667.0, 1000.0)
IAS = (0.0, 4.0)
SA_MAX_DEG = 12.0


@pytest.fixture(scope="module")
def data() -> RigData:
    return generate_rig_data({83: REFERENCE, 55: SOFT}, LOADS, IAS, sa_max_deg=SA_MAX_DEG, seed=3)


@pytest.fixture(scope="module")
def tests(data):
    return split_tests(data)


def test_split_gives_the_generated_tests(tests):
    expected = [(p, ia, fz) for p in (83, 55) for ia in IAS for fz in LOADS]
    assert len(tests) == len(expected)
    for test, (p, ia, fz) in zip(tests, expected, strict=True):
        assert (test.p_kpa, test.ia_deg) == (p, ia)
        assert test.fz_mean_n == pytest.approx(fz, rel=2e-3)
    assert [t.index for t in tests] == list(range(len(expected)))


def test_kept_samples_are_the_monotonic_middle_half(tests):
    # 4 * 12 deg at 4 deg/s and 100 Hz: 1201 sweep samples, half of them kept.
    for test in tests:
        assert np.all(np.diff(test.alpha_rad) < 0.0)  # +max -> -max
        assert np.rad2deg(test.alpha_rad[0]) > 0.95 * SA_MAX_DEG
        assert np.rad2deg(test.alpha_rad[-1]) < -0.95 * SA_MAX_DEG
        assert abs(len(test) - 600) <= 20


def test_sign_conventions(data, tests):
    positive = data.sa > 2.0
    assert np.all(data.fz < 0.0)  # TTC/SAE: compression negative
    assert np.mean(data.fy[positive]) < 0.0  # SAE: positive SA, negative FY
    ch = to_festgp(data)
    assert np.all(ch.fz_n > 0.0) and np.mean(ch.fy_n[ch.alpha_rad > np.deg2rad(2.0)]) > 0.0
    for test in tests:  # festgp: fy has the sign of alpha away from zero
        far = np.abs(test.alpha_rad) > np.deg2rad(2.0)
        assert np.all(np.sign(test.fy_n[far]) == np.sign(test.alpha_rad[far]))


def test_split_at_gaps_over_ten_seconds():
    # A zero-slip roll, 9 s later a sweep, 11 s later another sweep: only the 11 s gap splits.
    dt = 0.01
    roll, n = np.arange(100) * dt, 400
    t1 = roll[-1] + 9.0 + np.arange(n) * dt
    t2 = t1[-1] + 11.0 + np.arange(n) * dt
    sweep = 10.0 * np.interp(np.linspace(0, 1, n), [0, 0.25, 0.75, 1], [0, 1, -1, 0])
    t = np.concatenate([roll, t1, t2])
    sa = np.concatenate([np.zeros(100), sweep, sweep])
    fz = np.concatenate([np.full(100, -300.0), np.full(2 * n, -500.0)])
    ones = np.ones(t.size)
    data = RigData(t, sa, -100.0 * sa, fz, 83.0 * ones, 0.0 * ones)
    first, second = split_tests(data)
    assert first.fz_mean_n == pytest.approx((100 * 300 + n * 500) / (100 + n))  # roll merged
    assert second.fz_mean_n == 500.0 and (first.index, second.index) == (0, 1)
    assert len(first) == len(second) == pytest.approx(n / 2, abs=10)
    # With a 5 s threshold the roll is a test of its own, without a sweep: dropped, index kept.
    assert [t.index for t in split_tests(data, gap_s=5.0)] == [1, 2]


def test_csv_and_mat_give_identical_arrays(tmp_path, data):
    csv_data = read_rig(write_rig_csv(tmp_path / "rig.csv", data))
    mat_data = read_rig(write_rig_mat(tmp_path / "rig.mat", data))
    for name in CHANNELS:
        np.testing.assert_array_equal(csv_data.channel(name), mat_data.channel(name))
        np.testing.assert_array_equal(csv_data.channel(name), data.channel(name))
    assert csv_data.source == tmp_path / "rig.csv" and mat_data.source == tmp_path / "rig.mat"


def test_reads_ttc_dat_layout(tmp_path):
    """Title line, tab-separated names in another order with extra channels, a units row."""
    path = tmp_path / "run6.dat"
    path.write_text(
        "Tire: Hoosier 18.0x7.5-10 R25B, Round 6 (synthetic)\n"
        "ET\tV\tSA\tIA\tP\tFY\tFZ\n"
        "s\tkph\tdeg\tdeg\tkPa\tN\tN\n"
        "0.00\t40.2\t0.5\t0.0\t83.1\t-90.0\t-660.0\n"
        "0.01\t40.3\t0.6\t0.1\t82.9\t-99.5\t-661.0\n"
    )
    rig = read_rig(path)
    np.testing.assert_array_equal(rig.sa, [0.5, 0.6])
    np.testing.assert_array_equal(rig.fz, [-660.0, -661.0])
    path.write_text("ET SA FY FZ P IA\n0 1 2 3 4 5\n1 1 2 3 4 5\n")  # whitespace separated
    np.testing.assert_array_equal(read_rig(path).ia, [5.0, 5.0])


CSV_OK = "ET,SA,FY,FZ,P,IA\ns,deg,N,N,kPa,deg\n0,1,-20,-500,83,0\n0.01,1.1,-22,-501,83,0\n"


@pytest.mark.parametrize(
    ("text", "field", "match"),
    [
        (CSV_OK.replace("FY,", "FX,"), "FY", "missing"),
        (CSV_OK.replace("-22,", "abc,"), "FY", "line 4: non-numeric value 'abc'"),
        (CSV_OK.replace(",-501,83,0", ",-501"), "P", "line 4"),
        ("", None, "empty file"),
        ("ET,SA,FY,FZ,P,IA\n", None, "no data rows"),
        ("1,2,3\n4,5,6\n", None, "no header row"),
        (CSV_OK.replace("-500,", "nan,").replace("-501,", "nan,"), "FZ", "all NaN"),
    ],
)
def test_csv_reader_errors(tmp_path, text, field, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(RigDataError, match=match) as err:
        read_rig(path)
    assert err.value.field == field and str(path) in str(err.value)
    assert isinstance(err.value, InputFileError)


def _mat(path, **changes):
    columns = {name: np.arange(5.0).reshape(-1, 1) for name in CHANNELS}
    columns.update(changes)
    savemat(path, {k: v for k, v in columns.items() if v is not None})
    return path


@pytest.mark.parametrize(
    ("changes", "field", "match"),
    [
        ({"FY": None}, "FY", "missing"),
        ({"IA": np.arange(4.0).reshape(-1, 1)}, "IA", "4 samples, ET has 5"),
        ({"P": "eighty-three"}, "P", "not numeric"),
        ({"SA": np.ones((5, 2))}, "SA", "vector"),
        ({"FZ": np.full((5, 1), np.nan)}, "FZ", "all NaN"),
    ],
)
def test_mat_reader_errors(tmp_path, changes, field, match):
    path = _mat(tmp_path / "bad.mat", **changes)
    with pytest.raises(RigDataError, match=match) as err:
        read_rig(path)
    assert err.value.field == field and str(path) in str(err.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(RigDataError, match="file not found"):
        read_rig(tmp_path / "missing.csv")
    (tmp_path / "junk.mat").write_bytes(b"not a MATLAB file")
    with pytest.raises(RigDataError, match="cannot read MATLAB"):
        read_rig(tmp_path / "junk.mat")
