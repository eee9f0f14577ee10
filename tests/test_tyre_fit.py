"""End-to-end tyre fit: synthetic TTC data -> CSV / MAT -> split -> select -> MF 5.2 fit."""

from __future__ import annotations

import numpy as np
import pytest

from festgp.errors import RigDataError
from festgp.physics.tir import read_tir, write_tir
from festgp.physics.tyre import HOOSIER_R25B_8PSI, HOOSIER_R25B_12PSI
from festgp.physics.tyre_fit import curve_peak, fit_mf52, plot_fit, select_tests
from festgp.physics.tyre_rig import (
    generate_rig_data,
    read_rig,
    split_tests,
    write_rig_csv,
    write_rig_mat,
)

# Hoosier R25B reference set at 12 psi (car.md) and an 8 psi variant: C 1.24, mu_y 2.98 at
# 300 N falling to 2.81 at 667 N (PDY2 = (2.98 - 2.81) / dfz(300 N)); stiffness and curvature
# assumed unchanged.
REF_12PSI = HOOSIER_R25B_12PSI
VAR_8PSI = HOOSIER_R25B_8PSI
LOADS = (300.0, 500.0, 667.0, 1000.0, 1300.0)
SA_MAX = np.deg2rad(12.0)


@pytest.fixture(scope="module")
def rig_files(tmp_path_factory):
    data = generate_rig_data({83: REF_12PSI, 55: VAR_8PSI}, LOADS, seed=0)
    folder = tmp_path_factory.mktemp("rig")
    return write_rig_csv(folder / "ttc.csv", data), write_rig_mat(folder / "ttc.mat", data)


@pytest.fixture(scope="module")
def tests(rig_files):
    return split_tests(read_rig(rig_files[0]))


@pytest.fixture(scope="module")
def fit_12psi(tests):
    return fit_mf52(select_tests(tests, 83.0), fz0_n=667.0)


@pytest.fixture(scope="module")
def fit_8psi(tests):
    return fit_mf52(select_tests(tests, 55.0), fz0_n=667.0)


def _errors(fit, truth):
    """Per load: relative error (%) of the peak |F_y| over +-12 deg and of K_y at alpha = 0."""
    out = {}
    for fz in LOADS:
        peak = curve_peak(fit.tyre, fz, SA_MAX) / curve_peak(truth, fz, SA_MAX) - 1.0
        k = float(fit.tyre.cornering_stiffness(fz)) / float(truth.cornering_stiffness(fz)) - 1.0
        out[fz] = (100.0 * peak, 100.0 * k)
    return out


def test_mat_and_csv_split_identically(rig_files, tests):
    from_mat = split_tests(read_rig(rig_files[1]))
    assert len(from_mat) == len(tests) == 2 * len(LOADS)
    for a, b in zip(from_mat, tests, strict=True):
        np.testing.assert_array_equal(a.alpha_rad, b.alpha_rad)
        np.testing.assert_array_equal(a.fy_n, b.fy_n)


def test_select_by_nearest_pressure_and_zero_inclination(tests):
    assert {t.p_kpa for t in select_tests(tests)} == {83}  # default: 12 psi
    assert {t.p_kpa for t in select_tests(tests, 50.0)} == {55}
    assert len(select_tests(tests, 70.0)) == len(LOADS)
    with pytest.raises(RigDataError) as err:
        select_tests(tests, 83.0, ia_deg=4)
    assert err.value.field == "IA"


def test_fit_reproduces_12psi_reference(fit_12psi):
    assert fit_12psi.success
    for fz, (peak, k) in _errors(fit_12psi, REF_12PSI).items():
        assert abs(peak) < 2.0, f"peak at {fz} N off by {peak:.2f} %"
        assert abs(k) < 2.0, f"stiffness at {fz} N off by {k:.2f} %"
    assert fit_12psi.tyre.pcy1 == pytest.approx(1.0, abs=0.1)
    assert fit_12psi.tyre.lmuy == 1.0 and fit_12psi.tyre.fz0_n == 667.0
    # Residual close to the generator's noise (1.5 % of peak + 10 N: 23 N .. 69 N).
    assert 30.0 < fit_12psi.rms_n < 60.0


def test_fit_recovers_8psi_variant(fit_8psi, fit_12psi):
    tyre = fit_8psi.tyre
    assert tyre.pcy1 == pytest.approx(1.24, abs=0.1)  # C trades off against E over +-12 deg
    assert tyre.pcy1 > fit_12psi.tyre.pcy1 + 0.15
    assert float(tyre.friction(300.0)) == pytest.approx(2.98, rel=0.02)
    assert float(tyre.friction(667.0)) == pytest.approx(2.81, rel=0.02)
    for fz, (peak, k) in _errors(fit_8psi, VAR_8PSI).items():
        assert abs(peak) < 2.0 and abs(k) < 2.0, (fz, peak, k)


def test_report_and_per_test_table(fit_12psi):
    rows = fit_12psi.tests
    assert [round(r.fz_n) for r in rows] == [300, 500, 667, 1000, 1300]
    assert all(r.p_kpa == 83 and r.ia_deg == 0 and r.n > 500 for r in rows)
    for r in rows:
        assert r.peak_fit_n == pytest.approx(r.peak_data_n, rel=0.03)
    text = fit_12psi.report()
    assert "PCY1" in text and "RMS residual" in text and len(text.splitlines()) == 4 + len(rows)


def test_plot_written(tmp_path, tests, fit_12psi):
    path = plot_fit(select_tests(tests), fit_12psi, tmp_path / "fit.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_fitted_tyre_round_trips_through_tir(tmp_path, rig_files, fit_12psi):
    path = write_tir(tmp_path / "r25b_12psi.tir", fit_12psi.tyre, fitted_from=rig_files[0])
    assert read_tir(path).tyre == fit_12psi.tyre


def test_fit_needs_tests():
    with pytest.raises(RigDataError):
        fit_mf52([])
