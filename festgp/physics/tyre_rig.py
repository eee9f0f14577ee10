"""Tyre test rig data in the FSAE TTC layout: read, split into tests, and synthesise (thesis 4.3.2).

Channels, units and axes as the TTC (Calspan) files store them: ``ET`` elapsed time (s), ``SA``
slip angle (deg), ``FY`` lateral force (N), ``FZ`` vertical force (N, negative in compression),
``P`` inflation pressure (kPa), ``IA`` inclination angle (deg). The axes are SAE: x forward,
y to the right, z down, SA positive clockwise seen from above (velocity turned to the right of the
wheel heading); so a positive SA gives a negative FY.

Conversion to festgp (:mod:`festgp.physics.tyre`: y to the left, alpha from the velocity to the
wheel plane, positive counter-clockwise) happens in one place, :func:`to_festgp` (and its inverse
:func:`from_festgp` for the generator)::

    alpha_rad = +deg2rad(SA)    (same angle: velocity -> wheel plane CCW = wheel -> velocity CW)
    fy_n      = -FY             (SAE y points right, festgp y points left)
    fz_n      = -FZ             (load positive in compression)

so the data show ``fy_n > 0`` for ``alpha_rad > 0``, like a festgp tyre law.

Test layout (thesis 4.3.2): one long vector per channel; a new test starts after a time gap of
more than 10 s. Each cornering test sweeps SA 0 -> +max -> -max -> 0 after a short warm-up at
zero slip; the two middle quarters of the sweep (its monotonic +max -> -max pass through zero) are
kept, which also drops the turning points where the rig's hysteresis is largest.
"""

from __future__ import annotations

import csv
import io
import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.io import loadmat, savemat
from scipy.io.matlab import MatReadError

from festgp.errors import RigDataError
from festgp.physics.ops import NUMPY
from festgp.physics.tyre import MF52Lateral

CHANNELS = ("ET", "SA", "FY", "FZ", "P", "IA")
"""TTC channel names used here (other channels in a file are ignored)."""
UNITS = ("s", "deg", "N", "N", "kPa", "deg")
PSI_TO_KPA = 6.894757293168361

"""NumPy math namespace: evaluates the tyre laws without JAX (fast for one-off synthesis)."""


@dataclass(frozen=True, eq=False)
class RigData:
    """Rig channels as read: TTC layout, SAE axes, file units (see the module docstring)."""

    et: np.ndarray
    sa: np.ndarray
    fy: np.ndarray
    fz: np.ndarray
    p: np.ndarray
    ia: np.ndarray
    source: Path | None = None

    def __len__(self) -> int:
        return int(self.et.shape[0])

    def channel(self, name: str) -> np.ndarray:
        return getattr(self, name.lower())


@dataclass(frozen=True, eq=False)
class FestgpChannels:
    """Rig samples in festgp convention and SI units."""

    t_s: np.ndarray
    alpha_rad: np.ndarray
    fy_n: np.ndarray
    fz_n: np.ndarray
    p_kpa: np.ndarray
    ia_deg: np.ndarray


@dataclass(frozen=True, eq=False)
class RigTest:
    """One rig test: the kept middle half of its sweep (festgp convention) and its labels.

    ``fz_mean_n`` is the mean load over the whole test; ``p_kpa`` and ``ia_deg`` are the test's
    mean pressure and inclination rounded to integers (thesis 4.3.2), used to select tests.
    """

    index: int
    alpha_rad: np.ndarray
    fy_n: np.ndarray
    fz_n: np.ndarray
    fz_mean_n: float
    p_kpa: int
    ia_deg: int
    source: Path | None = None

    def __len__(self) -> int:
        return int(self.alpha_rad.shape[0])


# ------------------------------------------------------------------------- sign conventions


def to_festgp(data: RigData) -> FestgpChannels:
    """TTC/SAE channels to festgp: alpha = deg2rad(SA), F_y = -FY, F_z = -FZ (module docstring)."""
    return FestgpChannels(
        t_s=data.et,
        alpha_rad=np.deg2rad(data.sa),
        fy_n=-data.fy,
        fz_n=-data.fz,
        p_kpa=data.p,
        ia_deg=data.ia,
    )


def from_festgp(ch: FestgpChannels, source: Path | None = None) -> RigData:
    """Inverse of :func:`to_festgp`."""
    return RigData(
        et=np.asarray(ch.t_s, float),
        sa=np.rad2deg(ch.alpha_rad),
        fy=-np.asarray(ch.fy_n, float),
        fz=-np.asarray(ch.fz_n, float),
        p=np.asarray(ch.p_kpa, float),
        ia=np.asarray(ch.ia_deg, float),
        source=source,
    )


# ----------------------------------------------------------------------------------- readers


def _check_columns(columns: dict[str, np.ndarray], path: Path) -> RigData:
    """Lengths equal, not empty, not all NaN; RigDataError names file and channel."""
    n = columns["ET"].shape[0]
    if n == 0:
        raise RigDataError(path, "no samples", field="ET")
    for name in CHANNELS:
        col = columns[name]
        if col.shape[0] != n:
            raise RigDataError(path, f"has {col.shape[0]} samples, ET has {n}", field=name)
        if np.all(np.isnan(col)):
            raise RigDataError(path, "has no numeric samples (all NaN)", field=name)
    return RigData(**{k.lower(): columns[k] for k in CHANNELS}, source=path)


def _split_line(line: str, sep: str | None) -> list[str]:
    if sep == ",":
        return next(csv.reader(io.StringIO(line)))
    return line.split(sep) if sep else line.split()


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_text(path: Path) -> RigData:
    """CSV / TSV / whitespace table: optional title lines, header of names, optional units row."""
    try:
        lines = path.read_text(encoding="latin-1").splitlines()
    except OSError as exc:
        raise RigDataError(path, f"cannot read file: {exc.strerror or exc}") from exc
    lines = [(i, ln.rstrip("\r\n")) for i, ln in enumerate(lines, start=1) if ln.strip()]
    if not lines:
        raise RigDataError(path, "empty file")
    header_at, sep, names = None, None, []
    for k, (_, line) in enumerate(lines[:10]):
        sep = "," if "," in line else "\t" if "\t" in line else None
        names = [c.strip().upper() for c in _split_line(line, sep)]
        if "ET" in names or sum(n in CHANNELS for n in names) >= 2:
            header_at = k
            break
    if header_at is None:
        raise RigDataError(path, "no header row with channel names (ET, SA, FY, FZ, P, IA)")
    for name in CHANNELS:
        if name not in names:
            raise RigDataError(path, "channel missing from the header", field=name)
    index = {name: names.index(name) for name in CHANNELS}
    rows = lines[header_at + 1 :]
    if rows and not any(_is_number(c) for c in _split_line(rows[0][1], sep)):
        rows = rows[1:]  # units row (TTC .dat exports): no numeric cell
    if not rows:
        raise RigDataError(path, "no data rows after the header")
    if sep == ",":
        cells = list(csv.reader(line for _, line in rows))
    else:
        cells = [_split_line(line, sep) for _, line in rows]
    columns = {}
    for name, j in index.items():
        for (lineno, _), row in zip(rows, cells, strict=True):
            if len(row) <= j:
                raise RigDataError(path, f"line {lineno}: row has no cell for it", field=name)
        col = [row[j].strip() for row in cells]
        try:
            columns[name] = np.array(col, dtype=float)
        except ValueError:
            bad = next(i for i, c in enumerate(col) if not _is_number(c))
            raise RigDataError(
                path, f"line {rows[bad][0]}: non-numeric value {col[bad]!r}", field=name
            ) from None
    return _check_columns(columns, path)


def _read_mat(path: Path) -> RigData:
    """MATLAB file with ET, SA, FY, FZ, P, IA as (column) vectors, as the TTC .mat files."""

    try:
        mat = loadmat(path)
    except (MatReadError, OSError, ValueError, TypeError, NotImplementedError) as exc:
        raise RigDataError(path, f"cannot read MATLAB file: {exc}") from exc
    keys = {k.upper(): k for k in mat if not k.startswith("__")}
    columns = {}
    for name in CHANNELS:
        if name not in keys:
            raise RigDataError(path, "channel missing from the MATLAB file", field=name)
        value = np.asarray(mat[keys[name]])
        if value.dtype.kind not in "biuf":
            raise RigDataError(path, f"not numeric (MATLAB type {value.dtype})", field=name)
        if value.ndim > 2 or (value.ndim == 2 and min(value.shape) > 1):
            raise RigDataError(path, f"expected a vector, got shape {value.shape}", field=name)
        columns[name] = value.astype(float).ravel()
    return _check_columns(columns, path)


def read_rig(path: str | Path) -> RigData:
    """Read TTC-layout rig data from ``.mat`` (MATLAB) or a delimited text file (CSV/TSV/.dat)."""
    path = Path(path)
    if not path.is_file():
        raise RigDataError(path, "file not found")
    if path.suffix.lower() == ".mat":
        return _read_mat(path)
    return _read_text(path)


def write_rig_csv(path: str | Path, data: RigData) -> Path:
    """Write ``data`` as CSV: header of channel names, units row, full float64 precision."""
    path = Path(path)
    table = np.column_stack([data.channel(name) for name in CHANNELS])
    with path.open("w", encoding="latin-1", newline="") as fh:
        fh.write(",".join(CHANNELS) + "\n" + ",".join(UNITS) + "\n")
        np.savetxt(fh, table, fmt="%.17g", delimiter=",")
    return path


def write_rig_mat(path: str | Path, data: RigData) -> Path:
    """Write ``data`` as a MATLAB file with one column vector per channel (TTC .mat layout)."""

    path = Path(path)
    savemat(path, {name: data.channel(name).reshape(-1, 1) for name in CHANNELS})
    return path


# ------------------------------------------------------------------------------- test split


def _sweep_window(t: np.ndarray, sa: np.ndarray, threshold: float) -> np.ndarray:
    """Mask of the two middle quarters (by time) of the sweep: the samples with |SA| > threshold
    bound the sweep, so a zero-slip warm-up before it does not shift the quarters."""
    active = np.flatnonzero(np.abs(sa) > threshold)
    if active.size < 4:
        return np.zeros(t.shape, bool)
    t0, t1 = t[active[0]], t[active[-1]]
    return (t >= t0 + 0.25 * (t1 - t0)) & (t <= t0 + 0.75 * (t1 - t0))


def split_tests(data: RigData, gap_s: float = 10.0, sweep_threshold: float = 0.05) -> list[RigTest]:
    """Split at time gaps over ``gap_s`` and keep the middle half of each sweep (thesis 4.3.2).

    A sample belongs to the sweep once |SA| exceeds ``sweep_threshold`` times the test's largest
    |SA|. Samples with a NaN in any channel are dropped first; segments without a sweep (a lone
    warm-up roll) are dropped, and ``RigTest.index`` keeps the segment number.
    """
    ch = to_festgp(data)
    arrays = [ch.t_s, ch.alpha_rad, ch.fy_n, ch.fz_n, ch.p_kpa, ch.ia_deg]
    ok = np.all(np.isfinite(np.column_stack(arrays)), axis=1)
    t, alpha, fy, fz, p, ia = (a[ok] for a in arrays)
    if t.size and np.any(np.diff(t) < 0.0):
        raise RigDataError(data.source, "time is not increasing", field="ET")
    bounds = np.concatenate(([0], np.flatnonzero(np.diff(t) > gap_s) + 1, [t.size]))
    tests = []
    for index, (start, stop) in enumerate(itertools.pairwise(bounds)):
        s = slice(start, stop)
        a = alpha[s]
        keep = _sweep_window(t[s], a, sweep_threshold * np.max(np.abs(a), initial=0.0))
        if not np.any(keep):
            continue  # no sweep (e.g. a pure warm-up or a static test)
        tests.append(
            RigTest(
                index=index,
                alpha_rad=a[keep],
                fy_n=fy[s][keep],
                fz_n=fz[s][keep],
                fz_mean_n=float(np.mean(fz[s])),
                p_kpa=round(float(np.mean(p[s]))),
                ia_deg=round(float(np.mean(ia[s]))),
                source=data.source,
            )
        )
    return tests


# -------------------------------------------------------------------------------- generator


def _sweep_profile(n: int, sa_max: float) -> np.ndarray:
    """Triangle 0 -> +sa_max -> -sa_max -> 0 over ``n`` samples (constant sweep rate)."""
    u = np.linspace(0.0, 1.0, n)
    return sa_max * np.interp(u, [0.0, 0.25, 0.75, 1.0], [0.0, 1.0, -1.0, 0.0])


def generate_rig_data(
    tyres_by_pressure: dict[int, MF52Lateral],
    loads_n: tuple[float, ...] = (300.0, 500.0, 667.0, 1000.0, 1300.0),
    ia_deg: tuple[float, ...] = (0.0,),
    *,
    sa_max_deg: float = 12.0,
    sweep_rate_deg_s: float = 4.0,
    sample_rate_hz: float = 100.0,
    warmup_s: float = 2.0,
    gap_s: float = 15.0,
    fy_noise_rel: float = 0.015,
    fy_noise_n: float = 10.0,
    fz_ripple_rel: float = 0.015,
    sa_noise_deg: float = 0.005,
    p_noise_kpa: float = 0.5,
    ia_noise_deg: float = 0.05,
    seed: int = 0,
) -> RigData:
    """Synthetic TTC-style cornering data from known tyres (the real TTC data are not public).

    One test per (pressure, IA, load), in that nesting order, each a ``warmup_s`` roll at zero
    slip and then a 0 -> +max -> -max -> 0 sweep at ``sweep_rate_deg_s``; tests are ``gap_s``
    apart in ET. The force comes from the tyre's zero-camber law at the actual load (IA is only a
    label here). Noise: F_y white noise with sigma = fy_noise_rel * peak + fy_noise_n; actual load
    ripple of fz_ripple_rel RMS (a wheel-rate sine plus white noise; FZ records it); white noise on
    SA, P and IA. Returned in TTC/SAE convention via :func:`from_festgp`.

    ``sa_max_deg`` 12: the TTC sweeps of FS tyres reach about 12 deg, past the 8-10 deg where
    these tyres peak and past any slip the car uses; the thesis's "about 30 deg" can be set here.
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / sample_rate_hz
    n_warm = round(warmup_s * sample_rate_hz)
    n_sweep = round(4.0 * sa_max_deg / sweep_rate_deg_s * sample_rate_hz) + 1
    chunks, t_start = [], 0.0
    for p_kpa, tyre in tyres_by_pressure.items():
        for ia in ia_deg:
            for load in loads_n:
                n = n_warm + n_sweep
                t = t_start + dt * np.arange(n)
                sa = np.concatenate([np.zeros(n_warm), _sweep_profile(n_sweep, sa_max_deg)])
                alpha = np.deg2rad(sa)
                wheel_hz = 7.8  # about 25 mph on an 18 in tyre
                ripple = np.sqrt(2.0) * 0.8 * np.sin(2 * np.pi * wheel_hz * t + rng.uniform(0, 6.3))
                ripple += 0.6 * rng.standard_normal(n)
                fz = load * (1.0 + fz_ripple_rel * ripple)
                force = np.asarray(tyre.lateral_force(alpha, fz, NUMPY))
                sigma = fy_noise_rel * float(tyre.peak_factor(load)) + fy_noise_n
                chunks.append(
                    (
                        t,
                        np.deg2rad(sa + sa_noise_deg * rng.standard_normal(n)),
                        force + sigma * rng.standard_normal(n),
                        fz,
                        p_kpa + p_noise_kpa * rng.standard_normal(n),
                        ia + ia_noise_deg * rng.standard_normal(n),
                    )
                )
                t_start = t[-1] + gap_s
    t, alpha, fy, fz, p, ia = (np.concatenate(c) for c in zip(*chunks, strict=True))
    return from_festgp(FestgpChannels(t, alpha, fy, fz, p, ia))
