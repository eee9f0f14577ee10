"""Tests of the .tir reader/writer (festgp.physics.tir)."""

from __future__ import annotations

import numpy as np
import pytest

from festgp.errors import InputFileError, TirFileError
from festgp.physics.ops import NUMPY
from festgp.physics.tir import read_tir, write_tir
from festgp.physics.tyre import MF52Lateral

# Hoosier R25B 12 psi reference set (car.md), festgp signs.
REFERENCE = MF52Lateral(1.0, 2.93, 0.0, -0.59, 0.74, 60.66, 2.641, fz0_n=667.0)
ALPHA = np.deg2rad(np.linspace(-15.0, 15.0, 61))
LOADS = np.array([300.0, 500.0, 667.0, 1000.0, 1300.0])

# A hand-written ISO-W file in the style of the TTC/Stackpole PAC2002 fits: comment header,
# inline $ comments, a quoted string holding a '$', a table block, no [SCALING_COEFFICIENTS]
# (LMUY defaults to 1), and the ISO signs PDY1 < 0, PKY1 < 0.
ISO_FILE = """\
[MDI_HEADER]
FILE_TYPE                ='tir'
FILE_VERSION             =3.0
FILE_FORMAT              ='ASCII'
! : TIRE_VERSION :      PAC2002
! : COMMENT :           Hoosier R25B 18.0x7.5-10, 12 psi (hand-written test file)
$----------------------------------------------------------------units
[UNITS]
LENGTH                   ='mm'
FORCE                    ='newton'
ANGLE                    ='radians'
$----------------------------------------------------------------model
[MODEL]
PROPERTY_FILE_FORMAT     ='PAC2002'
FITTYP                   = {fittyp}           $Magic Formula Version number
TYRESIDE                 ='RIGHT $ mounted'    $Mounted side of tyre at vehicle/test bench
LONGVL                   = 11.176              $Measurement speed
$-----------------------------------------------------------dimensions
[DIMENSION]
UNLOADED_RADIUS          = 228.6               $Free tyre radius
WIDTH                    = 190.5
[SHAPE]
{{radial width}}
 1.0    0.0
 1.0    0.4
$-------------------------------------------------------------vertical
[VERTICAL]
FNOMIN                   = 667                 $Nominal wheel load
VERTICAL_STIFFNESS       = 8.7D+04             $Tyre vertical stiffness
$--------------------------------------------------------------lateral
[LATERAL_COEFFICIENTS]
PCY1                     = 1.0                 $Shape factor Cfy for lateral forces
PDY1                     = {pdy1}              $Lateral friction Muy
PDY2                     = {pdy2}              $Variation of friction Muy with load
PDY3                     = 3.1
PEY1                     = -0.59
PEY2                     = 0.74
PEY3                     = 0.0
PKY1                     = {pky1}              $Maximum value of stiffness Kfy/Fznom
PKY2                     = 2.641               $Load at which Kfy reaches maximum value
PKY3                     = 0.41
PHY1                     = {phy1}
PVY1                     = 0.0
"""
ISO = {"fittyp": 6, "pdy1": -2.93, "pdy2": 0.12, "pky1": -60.66, "phy1": 0.0}


def _write(tmp_path, name="tyre.tir", text=None, **changes):
    path = tmp_path / name
    path.write_text(text if text is not None else ISO_FILE.format(**{**ISO, **changes}))
    return path


def _forces(tyre):
    return np.array([tyre.lateral_force(ALPHA, fz, NUMPY) for fz in LOADS])


def test_round_trip_of_written_file(tmp_path):
    tyre = MF52Lateral(1.24, 2.81, -0.309, -0.5, 0.7, 61.2, 2.7, lmuy=0.6, fz0_n=700.0)
    path = write_tir(
        tmp_path / "out.tir",
        tyre,
        fitted_from="rig/run6.csv",
        comment="line one\nline two",
        unloaded_radius_m=0.2286,
    )
    text = path.read_text()
    assert "FITTED_FROM :       rig/run6.csv" in text and "line two" in text
    back = read_tir(path)
    assert back.tyre == tyre
    assert back.file_format == "MF 5.2" and back.unloaded_radius_m == 0.2286
    assert back.raw_lateral["PKY1"] == -61.2  # written with ISO-W signs
    assert back.flipped_pky and not back.flipped_pdy and back.unmodelled == ()
    assert back.params["MODEL"]["PROPERTY_FILE_FORMAT"] == "PAC2002"


def test_hand_written_iso_file(tmp_path):
    tir = read_tir(_write(tmp_path))
    t = tir.tyre
    assert (t.pcy1, t.pdy1, t.pdy2, t.pey1, t.pey2, t.pky1, t.pky2) == (
        1.0,
        2.93,
        -0.12,
        -0.59,
        0.74,
        60.66,
        2.641,
    )
    assert t.lmuy == 1.0 and t.fz0_n == 667.0  # LMUY absent -> 1.0
    assert tir.unloaded_radius_m == pytest.approx(0.2286)
    assert tir.params["MODEL"]["TYRESIDE"] == "RIGHT $ mounted"
    assert tir.params["VERTICAL"]["VERTICAL_STIFFNESS"] == 8.7e4
    assert tir.params["LATERAL_COEFFICIENTS"]["PDY3"] == 3.1  # kept for reference
    assert tir.flipped_pdy and tir.flipped_pky
    # festgp convention: positive slip, positive force.
    assert np.all(_forces(t)[:, ALPHA > 0] > 0)


@pytest.mark.parametrize("pdy_sign", [1.0, -1.0])
@pytest.mark.parametrize("pky_sign", [1.0, -1.0])
def test_sign_conversion_matches_raw_formula(tmp_path, pdy_sign, pky_sign):
    """The converted tyre reproduces -F_raw (ISO-W file, PKY1 < 0) or F_raw (PKY1 > 0), where
    F_raw is the MF 5.2 formula evaluated with the file's coefficients as written."""
    raw = {"pdy1": 2.93 * pdy_sign, "pdy2": 0.12 * pdy_sign, "pky1": 60.66 * pky_sign}
    tir = read_tir(_write(tmp_path, **raw))
    raw_formula = MF52Lateral(1.0, raw["pdy1"], raw["pdy2"], -0.59, 0.74, raw["pky1"], 2.641)
    expected = -_forces(raw_formula) if pky_sign < 0 else _forces(raw_formula)
    np.testing.assert_allclose(_forces(tir.tyre), expected, rtol=1e-12, atol=1e-9)
    assert tir.tyre.pdy1 > 0 and tir.tyre.pky1 > 0
    assert tir.flipped_pdy == (pdy_sign < 0) and tir.flipped_pky == (pky_sign < 0)
    # Flipping D alone (PDY1 and PDY2 together) leaves the raw force unchanged.
    flipped = MF52Lateral(1.0, -raw["pdy1"], -raw["pdy2"], -0.59, 0.74, raw["pky1"], 2.641)
    np.testing.assert_allclose(_forces(flipped), _forces(raw_formula), rtol=1e-12, atol=1e-9)


def test_mf6_scalings_and_unmodelled_terms(tmp_path):
    text = ISO_FILE.format(**{**ISO, "fittyp": 61, "phy1": 0.003})
    text += "[SCALING_COEFFICIENTS]\nLFZO = 1.1\nLKY = 0.5 $ half\nLMUY = 0.6\n"
    tir = read_tir(_write(tmp_path, text=text))
    assert tir.file_format == "MF 6.x"
    assert tir.tyre.fz0_n == pytest.approx(667.0 * 1.1)
    assert tir.tyre.pky1 == pytest.approx(60.66 * 0.5) and tir.tyre.lmuy == 0.6
    assert tir.unmodelled == ("PHY1",)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("PKY2                     = 2.641", "", "PKY2"),  # missing key
        ("FNOMIN                   = 667", "", "FNOMIN"),
        ("PDY1                     = {pdy1}", "PDY1 = 2.9x3", "PDY1"),  # malformed value
        ("PEY1                     = -0.59", "PEY1 = 'abc'", "PEY1"),
        ("FITTYP                   = {fittyp}", "FITTYP = 3", "FITTYP"),  # unknown format
        ("FITTYP                   = {fittyp}", "", None),
        ("FORCE                    ='newton'", "FORCE = 'kilonewton'", "FORCE"),
    ],
)
def test_errors_name_file_and_key(tmp_path, old, new, field):
    text = ISO_FILE.replace(old, new)
    if field is None:  # no FITTYP and an unknown PROPERTY_FILE_FORMAT
        text = text.replace("'PAC2002'", "'PAC89'")
        field = "PROPERTY_FILE_FORMAT"
    path = _write(tmp_path, text=text.format(**ISO))
    with pytest.raises(TirFileError) as err:
        read_tir(path)
    assert err.value.field == field
    assert str(path) in str(err.value) and field in str(err.value)
    assert isinstance(err.value, InputFileError)


def test_missing_file(tmp_path):
    with pytest.raises(TirFileError, match="cannot read"):
        read_tir(tmp_path / "nope.tir")


def test_write_rejects_non_festgp_signs(tmp_path):
    bad = MF52Lateral(1.0, 2.93, 0.0, -0.59, 0.74, -60.66, 2.641)
    with pytest.raises(TirFileError) as err:
        write_tir(tmp_path / "bad.tir", bad)
    assert err.value.field == "PKY1"
