"""Read and write Adams / MF-Tyre ``.tir`` tyre property files (pure lateral MF 5.2 subset).

File format (MF-Tyre/MF-Swift user manual, section "tyre property file"; Adams Tire PAC2002):
``[SECTION]`` headers; ``KEY = value`` lines with an optional ``$ comment`` (or ``! comment``)
after the value; whole-line comments start with ``$`` or ``!``; strings are quoted (``'PAC2002'``);
table blocks (``{fz pen}`` headers followed by bare rows of numbers) are skipped. Keys are
case-insensitive. MF 5.2 (``FITTYP`` 6, 21 or 52, or ``PROPERTY_FILE_FORMAT`` 'PAC2002' /
'MF_05' / 'MF-TYRE') and MF 6.x (``FITTYP`` 61 or 62, 'PAC2006' / 'MF_61' / 'MF_62') are read; both
share the pure-slip lateral force at zero camber and nominal pressure, which is what
:class:`festgp.physics.tyre.MF52Lateral` models. Other formats (PAC89, PAC94, Fiala, ...) are
rejected.

What is read: ``FNOMIN`` ([VERTICAL]); ``PCY1 PDY1 PDY2 PEY1 PEY2 PKY1 PKY2``
([LATERAL_COEFFICIENTS], required); ``LMUY`` ([SCALING_COEFFICIENTS], 1.0 when absent, as in
MF-Tyre); the scalings ``LFZO LCY LEY LKY`` (1.0 when absent) are folded exactly into ``fz0_n``,
``pcy1``, ``pey1/pey2`` and ``pky1``; ``UNLOADED_RADIUS`` ([DIMENSION]) when present. Every key of
every section stays on :attr:`TirTyre.params` for reference. Terms that would change the pure-slip,
zero-camber curve but that MF52Lateral lacks (shifts ``PHY1 PHY2 PVY1 PVY2``, the asymmetry
``PEY3``, ``PKY4`` != 2) are listed in :attr:`TirTyre.unmodelled` when non-zero and then ignored.

Sign conventions. MF-Tyre / Adams files use the ISO-W (TYDEX) axes: y to the left, slip angle
``alpha_iso`` measured from the wheel plane to the velocity, so a tyre gives ``F_y < 0`` for
``alpha_iso > 0``; with the raw formula (``D = mu_y F_z``, ``B = K_y / (C D)``) that shows as
``PKY1 < 0`` (often ``PDY1 < 0`` too). festgp measures alpha the other way round (velocity to wheel
plane), with the same y axis, so ``alpha = -alpha_iso`` and the festgp force is
``F(alpha) = F_raw(-alpha) = -F_raw(alpha)`` (the curve is odd: no shifts, zero camber).

In the raw formula only the sign of ``K_y`` (``PKY1``) sets the sign of the force: flipping
``D`` (``PDY1`` and ``PDY2`` together, since ``mu_y = PDY1 + PDY2 dfz``) flips ``B`` as well and
leaves ``F`` unchanged, while flipping ``PKY1`` flips ``B`` alone and negates ``F``. Hence, on read:

* ``PDY1 < 0``: negate ``PDY1`` and ``PDY2`` (no change of force, only mu_y > 0);
* ``PKY1 < 0`` (the ISO-W case): negate ``PKY1``; the festgp tyre then gives exactly
  ``-F_raw(alpha)``, i.e. ``F > 0`` for ``alpha > 0``;
* ``PKY1 > 0``: the file already gives ``F > 0`` for positive slip (SAE-style alpha, or Pacejka's
  "adapted ISO"); it is taken as is, so the festgp force equals ``F_raw``.

``PCY1 PEY1 PEY2 PKY2 FNOMIN`` never change sign. :func:`write_tir` writes ISO-W signs
(``PKY1 < 0``, ``PDY1 > 0``), so a write followed by a read gives back the same festgp
coefficients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path

from festgp.errors import TirFileError
from festgp.physics.tyre import MF52Lateral

LATERAL_KEYS = ("PCY1", "PDY1", "PDY2", "PEY1", "PEY2", "PKY1", "PKY2")
"""The MF 5.2 pure-lateral coefficients read from [LATERAL_COEFFICIENTS] (all required)."""

MF52_FITTYP = frozenset({6, 21, 52})
MF6_FITTYP = frozenset({61, 62})
_MF52_NAMES = ("PAC2002", "MF_05", "MF05", "MF_52", "MF52", "MF-TYRE", "MFTYRE")
_MF6_NAMES = ("PAC2006", "MF_61", "MF61", "MF_62", "MF62", "MF_6", "MF6")
_FOLDED_SCALINGS = ("LFZO", "LCY", "LEY", "LKY")
_UNMODELLED_ZERO = ("PHY1", "PHY2", "PVY1", "PVY2", "PEY3")
_LENGTH_TO_M = {"meter": 1.0, "meters": 1.0, "metre": 1.0, "m": 1.0, "mm": 1e-3, "millimeter": 1e-3}
_FORCE_NAMES = ("newton", "newtons", "n")

Value = float | str


@dataclass(frozen=True)
class TirTyre:
    """A ``.tir`` file read into the festgp convention (see the module docstring)."""

    path: Path
    tyre: MF52Lateral
    """Pure-lateral MF 5.2 tyre, festgp signs (PDY1 > 0, PKY1 > 0), LFZO/LCY/LEY/LKY folded in."""
    file_format: str
    """'MF 5.2' or 'MF 6.x' (from FITTYP, else PROPERTY_FILE_FORMAT)."""
    unloaded_radius_m: float | None
    raw_lateral: dict[str, float]
    """FNOMIN and the lateral coefficients exactly as written in the file."""
    flipped_pdy: bool
    """PDY1 and PDY2 were negated (force unchanged)."""
    flipped_pky: bool
    """PKY1 was negated: the file was ISO-W signed and the festgp force is -F_raw(alpha)."""
    unmodelled: tuple[str, ...]
    """Non-zero file terms affecting the zero-camber curve that MF52Lateral ignores."""
    params: dict[str, dict[str, Value]] = field(repr=False)
    """Every ``KEY = value`` of the file by section (upper case); numbers as float."""


# ------------------------------------------------------------------------------------- parsing


def _strip_inline_comment(text: str) -> str:
    """Value text without a trailing ``$``/``!`` comment, quoted strings kept whole."""
    quote = None
    for i, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch in "$!":
            return text[:i]
    return text


def _parse_value(text: str) -> Value:
    """A float when the text is numeric (Fortran ``D`` exponent allowed), else the unquoted text."""
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1].strip()
    try:
        return float(text.replace("D", "E").replace("d", "e"))
    except ValueError:
        return text


def parse_tir_text(text: str, path: str | Path | None = None) -> dict[str, dict[str, Value]]:
    """Split ``.tir`` text into ``{SECTION: {KEY: value}}`` (keys before any header go to '')."""
    sections: dict[str, dict[str, Value]] = {"": {}}
    current = ""
    for lineno, raw_line in enumerate(text.splitlines(), start=1):
        line = raw_line.strip()
        if not line or line[0] in "$!":
            continue
        if line.startswith("["):
            if not line.endswith("]") or len(line) < 3:
                raise TirFileError(path, f"line {lineno}: malformed section header {line!r}")
            current = line[1:-1].strip().upper()
            sections.setdefault(current, {})
            continue
        if "=" not in line:
            continue  # table header {..} or table row: not needed for the lateral force
        key, _, rest = line.partition("=")
        key = key.strip().upper()
        if not key:
            raise TirFileError(path, f"line {lineno}: '=' without a key")
        sections[current][key] = _parse_value(_strip_inline_comment(rest))
    return sections


def _lookup(sections: dict[str, dict[str, Value]], section: str, key: str) -> Value | None:
    """``key`` from its usual ``section``, else from any section (older files move keys)."""
    if key in sections.get(section, {}):
        return sections[section][key]
    for values in sections.values():
        if key in values:
            return values[key]
    return None


def _number(sections, section: str, key: str, path, default: float | None = None) -> float:
    """A required (or defaulted) finite number; TirFileError names the file and the key."""
    value = _lookup(sections, section, key)
    if value is None:
        if default is None:
            raise TirFileError(path, f"missing key in [{section}]", field=key)
        return default
    if isinstance(value, str) or not math.isfinite(value):
        raise TirFileError(path, f"expected a finite number, got {value!r}", field=key)
    return float(value)


def _file_format(sections, path) -> str:
    """'MF 5.2' or 'MF 6.x' from FITTYP (preferred) or PROPERTY_FILE_FORMAT; else TirFileError."""
    fittyp = _lookup(sections, "MODEL", "FITTYP")
    if fittyp is not None:
        if isinstance(fittyp, str) or fittyp != int(fittyp):
            raise TirFileError(path, f"expected an integer, got {fittyp!r}", field="FITTYP")
        if int(fittyp) in MF52_FITTYP:
            return "MF 5.2"
        if int(fittyp) in MF6_FITTYP:
            return "MF 6.x"
        known = sorted(MF52_FITTYP | MF6_FITTYP)
        raise TirFileError(
            path, f"unsupported Magic Formula version {int(fittyp)} (known: {known})", "FITTYP"
        )
    name = _lookup(sections, "MODEL", "PROPERTY_FILE_FORMAT")
    if name is None:
        raise TirFileError(
            path, "cannot tell the tyre model: neither FITTYP nor PROPERTY_FILE_FORMAT", "FITTYP"
        )
    upper = str(name).upper().replace(" ", "")
    if any(upper.startswith(n) for n in _MF6_NAMES):
        return "MF 6.x"
    if any(upper.startswith(n) for n in _MF52_NAMES):
        return "MF 5.2"
    raise TirFileError(
        path, f"unsupported tyre model {name!r} (MF 5.2 or MF 6.x needed)", "PROPERTY_FILE_FORMAT"
    )


def _check_units(sections, path) -> float:
    """Check FORCE is newton; return the factor from the file's LENGTH unit to metres."""
    units = sections.get("UNITS", {})
    force = str(units.get("FORCE", "newton")).lower()
    if force not in _FORCE_NAMES:
        raise TirFileError(path, f"unsupported force unit {force!r} (newton needed)", "FORCE")
    length = str(units.get("LENGTH", "meter")).lower()
    if length not in _LENGTH_TO_M:
        raise TirFileError(path, f"unsupported length unit {length!r}", "LENGTH")
    return _LENGTH_TO_M[length]


def _unmodelled(sections) -> tuple[str, ...]:
    """Keys with a value that changes the zero-camber pure-slip curve but MF52Lateral ignores."""
    out = []
    for key in _UNMODELLED_ZERO:
        value = _lookup(sections, "LATERAL_COEFFICIENTS", key)
        if isinstance(value, float) and value != 0.0:
            out.append(key)
    pky4 = _lookup(sections, "LATERAL_COEFFICIENTS", "PKY4")
    if isinstance(pky4, float) and pky4 != 2.0:
        out.append("PKY4")
    return tuple(out)


def to_festgp_signs(raw: dict[str, float]) -> tuple[dict[str, float], bool, bool]:
    """File-convention PDY1/PDY2/PKY1 to festgp signs; returns (coefficients, flip_pdy, flip_pky).

    See the module docstring: negating PDY1 and PDY2 together leaves F_y unchanged; negating PKY1
    negates F_y, turning an ISO-W file (F_y < 0 for alpha > 0) into the festgp convention.
    """
    out = dict(raw)
    flip_pdy = raw["PDY1"] < 0.0
    flip_pky = raw["PKY1"] < 0.0
    if flip_pdy:
        out["PDY1"], out["PDY2"] = -raw["PDY1"], -raw["PDY2"]
    if flip_pky:
        out["PKY1"] = -raw["PKY1"]
    return out, flip_pdy, flip_pky


def read_tir(path: str | Path) -> TirTyre:
    """Read a ``.tir`` file into a festgp-signed :class:`MF52Lateral` (module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="latin-1")
    except OSError as exc:
        raise TirFileError(path, f"cannot read file: {exc.strerror or exc}") from exc
    sections = parse_tir_text(text, path)
    file_format = _file_format(sections, path)
    length_to_m = _check_units(sections, path)

    raw = {"FNOMIN": _number(sections, "VERTICAL", "FNOMIN", path)}
    for key in LATERAL_KEYS:
        raw[key] = _number(sections, "LATERAL_COEFFICIENTS", key, path)
    if raw["FNOMIN"] <= 0.0:
        raise TirFileError(path, f"must be positive, got {raw['FNOMIN']}", field="FNOMIN")
    for key in ("PCY1", "PDY1", "PKY1", "PKY2"):
        if raw[key] == 0.0:
            raise TirFileError(path, "must be non-zero", field=key)
    scale = {k: _number(sections, "SCALING_COEFFICIENTS", k, path, 1.0) for k in _FOLDED_SCALINGS}
    lmuy = _number(sections, "SCALING_COEFFICIENTS", "LMUY", path, 1.0)

    c, flip_pdy, flip_pky = to_festgp_signs(raw)
    tyre = MF52Lateral(
        pcy1=c["PCY1"] * scale["LCY"],
        pdy1=c["PDY1"],
        pdy2=c["PDY2"],
        pey1=c["PEY1"] * scale["LEY"],
        pey2=c["PEY2"] * scale["LEY"],
        pky1=c["PKY1"] * scale["LKY"],
        pky2=c["PKY2"],
        lmuy=lmuy,
        fz0_n=c["FNOMIN"] * scale["LFZO"],
    )
    radius = _lookup(sections, "DIMENSION", "UNLOADED_RADIUS")
    if radius is not None:
        radius = _number(sections, "DIMENSION", "UNLOADED_RADIUS", path) * length_to_m
    return TirTyre(
        path=path,
        tyre=tyre,
        file_format=file_format,
        unloaded_radius_m=radius,
        raw_lateral=raw,
        flipped_pdy=flip_pdy,
        flipped_pky=flip_pky,
        unmodelled=_unmodelled(sections),
        params=sections,
    )


# ------------------------------------------------------------------------------------- writing


def _line(key: str, value: Value, comment: str = "") -> str:
    text = f"'{value}'" if isinstance(value, str) else repr(float(value))
    out = f"{key:<24} = {text}"
    return f"{out:<48} ${comment}" if comment else out


def write_tir(
    path: str | Path,
    tyre: MF52Lateral,
    *,
    fitted_from: str | Path | None = None,
    comment: str | None = None,
    unloaded_radius_m: float | None = None,
) -> Path:
    """Write ``tyre`` (festgp signs) as an MF 5.2 / PAC2002 ``.tir`` file with ISO-W signs.

    PKY1 is written negative (F_y < 0 for alpha_iso > 0), PDY1/PDY2 as they are (mu_y > 0); the
    unfitted shift and camber terms are written as zero and the other scalings as 1, so any MF 5.2
    reader evaluates the same curve. ``fitted_from`` and ``comment`` go into the header comments.
    """
    path = Path(path)
    values = {k: float(getattr(tyre, k.lower())) for k in LATERAL_KEYS}
    values["LMUY"] = float(tyre.lmuy)
    for key, value in values.items():
        if not math.isfinite(value):
            raise TirFileError(path, f"cannot write a non-finite value {value}", field=key)
    for key in ("PDY1", "PKY1", "PKY2", "PCY1"):
        if values[key] <= 0.0:
            raise TirFileError(path, f"festgp tyre needs {key} > 0, got {values[key]}", key)

    header = [
        "[MDI_HEADER]",
        _line("FILE_TYPE", "tir"),
        _line("FILE_VERSION", 3.0),
        _line("FILE_FORMAT", "ASCII"),
        "! : TIRE_VERSION :      PAC2002 (MF 5.2), pure lateral subset",
        f"! : GENERATED_BY :      festgp.physics.tir, {date.today().isoformat()}",
        "! : SIGNS :             ISO-W (F_y < 0 for alpha > 0, PKY1 < 0)",
    ]
    if fitted_from is not None:
        header.append(f"! : FITTED_FROM :       {fitted_from}")
    for text in (comment or "").splitlines():
        header.append(f"! : COMMENT :           {text}")
    body = [
        "$" + "-" * 64 + "units",
        "[UNITS]",
        _line("LENGTH", "meter"),
        _line("FORCE", "newton"),
        _line("ANGLE", "radians"),
        _line("MASS", "kg"),
        _line("TIME", "second"),
        "$" + "-" * 64 + "model",
        "[MODEL]",
        _line("PROPERTY_FILE_FORMAT", "PAC2002"),
        _line("FITTYP", 6, "Magic Formula version number (MF 5.2)"),
        _line("USE_MODE", 2, "lateral force only"),
        _line("TYRESIDE", "RIGHT"),
    ]
    if unloaded_radius_m is not None:
        body += ["[DIMENSION]", _line("UNLOADED_RADIUS", unloaded_radius_m, "Free tyre radius")]
    body += [
        "[VERTICAL]",
        _line("FNOMIN", float(tyre.fz0_n), "Nominal wheel load"),
        "[SCALING_COEFFICIENTS]",
        _line("LFZO", 1.0, "Scale factor of nominal (rated) load"),
        _line("LCY", 1.0, "Scale factor of Fy shape factor"),
        _line("LMUY", values["LMUY"], "Scale factor of Fy peak friction coefficient"),
        _line("LEY", 1.0, "Scale factor of Fy curvature factor"),
        _line("LKY", 1.0, "Scale factor of Fy cornering stiffness"),
        _line("LHY", 1.0, "Scale factor of Fy horizontal shift"),
        _line("LVY", 1.0, "Scale factor of Fy vertical shift"),
        "[LATERAL_COEFFICIENTS]",
        _line("PCY1", values["PCY1"], "Shape factor Cfy for lateral forces"),
        _line("PDY1", values["PDY1"], "Lateral friction Muy"),
        _line("PDY2", values["PDY2"], "Variation of friction Muy with load"),
        _line("PDY3", 0.0, "Variation of friction Muy with squared camber"),
        _line("PEY1", values["PEY1"], "Lateral curvature Efy at Fznom"),
        _line("PEY2", values["PEY2"], "Variation of curvature Efy with load"),
        _line("PEY3", 0.0, "Zero order camber dependency of curvature Efy"),
        _line("PEY4", 0.0, "Variation of curvature Efy with camber"),
        _line("PKY1", -values["PKY1"], "Maximum value of stiffness Kfy/Fznom"),
        _line("PKY2", values["PKY2"], "Load at which Kfy reaches maximum value"),
        _line("PKY3", 0.0, "Variation of Kfy/Fznom with camber"),
        _line("PHY1", 0.0, "Horizontal shift Shy at Fznom"),
        _line("PHY2", 0.0, "Variation of shift Shy with load"),
        _line("PHY3", 0.0, "Variation of shift Shy with camber"),
        _line("PVY1", 0.0, "Vertical shift in Svy/Fz at Fznom"),
        _line("PVY2", 0.0, "Variation of shift Svy/Fz with load"),
        _line("PVY3", 0.0, "Variation of shift Svy/Fz with camber"),
        _line("PVY4", 0.0, "Variation of shift Svy/Fz with camber and load"),
    ]
    path.write_text("\n".join(header + body) + "\n", encoding="latin-1")
    return path
