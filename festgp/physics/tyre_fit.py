"""Fit the MF 5.2 pure-lateral tyre to rig tests (thesis 4.3.4, done there by hand; here by NLS).

All loads are fitted at once: ``PCY1 PDY1 PDY2 PEY1 PEY2 PKY1 PKY2`` (``LMUY`` fixed at 1, the
nominal load ``FNOMIN`` given) minimise the sum over samples of
``((F(alpha, F_z) - F_y) / F_z,m)^2``, where ``F_z,m`` is the test's mean load, so every load
counts alike (the rig noise grows with the force). Solver: :func:`scipy.optimize.least_squares`
(trust-region reflective, box bounds) with the residual and its Jacobian (``jax.jacfwd``) jitted
once per padded data size. The bounds keep the formula sane: C in [0.5, 2.5], mu_y > 0,
PKY1 > 0, PKY2 > 0, PEY1 <= 1 (E is also clipped at 1 inside :class:`MF52Lateral`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

from festgp.errors import RigDataError
from festgp.physics.ops import NUMPY
from festgp.physics.tyre import MF52Lateral
from festgp.physics.tyre_rig import PSI_TO_KPA, RigTest

PARAMS = ("pcy1", "pdy1", "pdy2", "pey1", "pey2", "pky1", "pky2")
LOWER = np.array([0.5, 0.05, -5.0, -20.0, -20.0, 0.1, 0.05])
UPPER = np.array([2.5, 10.0, 5.0, 1.0, 20.0, 1000.0, 50.0])
RECOMMENDED_PRESSURE_KPA = round(12.0 * PSI_TO_KPA)
"""Hoosier's recommended 12 psi (83 kPa), the pressure the thesis fitted at."""
_PAD = 1024


# ------------------------------------------------------------------------------- selection


def select_tests(
    tests: list[RigTest],
    pressure_kpa: float = RECOMMENDED_PRESSURE_KPA,
    ia_deg: int = 0,
) -> list[RigTest]:
    """Tests at the tested pressure nearest to ``pressure_kpa`` and at inclination ``ia_deg``."""
    at_ia = [t for t in tests if t.ia_deg == ia_deg]
    if not at_ia:
        source = tests[0].source if tests else None
        raise RigDataError(source, f"no test at {ia_deg} deg inclination", field="IA")
    nearest = min({t.p_kpa for t in at_ia}, key=lambda p: (abs(p - pressure_kpa), p))
    return [t for t in at_ia if t.p_kpa == nearest]


# ------------------------------------------------------------------------------------ model


def _tyre(theta, fz0_n: float) -> MF52Lateral:
    return MF52Lateral(*(theta[i] for i in range(len(PARAMS))), lmuy=1.0, fz0_n=fz0_n)


def _residuals(theta, alpha, fz, fy, w, fz0_n):
    return w * (_tyre(theta, fz0_n).lateral_force(alpha, fz) - fy)


_residuals_jit = jax.jit(_residuals, static_argnums=5)
_jacobian_jit = jax.jit(jax.jacfwd(_residuals), static_argnums=5)


def _stack(tests: list[RigTest]):
    """Concatenated samples padded (zero weight) to a multiple of _PAD, so shapes repeat."""
    alpha = np.concatenate([t.alpha_rad for t in tests])
    fz = np.concatenate([t.fz_n for t in tests])
    fy = np.concatenate([t.fy_n for t in tests])
    w = np.concatenate([np.full(len(t), 1.0 / t.fz_mean_n) for t in tests])
    pad = -alpha.size % _PAD
    fz = np.pad(fz, (0, pad), constant_values=float(np.mean(fz)))  # finite model at padding
    alpha, fy, w = (np.pad(a, (0, pad)) for a in (alpha, fy, w))
    return tuple(jnp.asarray(a) for a in (alpha, fz, fy, w))


def initial_guess(tests: list[RigTest], fz0_n: float = 667.0) -> np.ndarray:
    """Coefficients from the data: mu_i = peak |F_y| / F_z and K_i = slope at |alpha| < 1.5 deg
    per test, then mu_y = PDY1 + PDY2 dfz by linear regression and K_y(F_z) by a PKY2 grid with
    PKY1 by least squares; C = 1.3, E = 0."""
    fz = np.array([t.fz_mean_n for t in tests])
    mu = np.array([np.percentile(np.abs(t.fy_n), 98) / t.fz_mean_n for t in tests])
    k = []
    for t in tests:
        near = np.abs(t.alpha_rad) < np.deg2rad(1.5)
        a, f = t.alpha_rad[near], t.fy_n[near]
        k.append(np.dot(a, f) / np.dot(a, a) if a.size > 3 else 20.0 * t.fz_mean_n)
    k = np.array(k)
    dfz = (fz - fz0_n) / fz0_n
    if np.ptp(fz) > 0.05 * fz0_n:
        pdy2, pdy1 = np.polyfit(dfz, mu, 1)
    else:
        pdy1, pdy2 = float(np.mean(mu)), 0.0
    best = (np.inf, 20.0, 2.0)
    for pky2 in np.geomspace(0.3, 20.0, 60):
        shape = fz0_n * np.sin(2.0 * np.arctan(fz / (pky2 * fz0_n)))
        pky1 = np.dot(shape, k) / np.dot(shape, shape)
        err = np.sum(((pky1 * shape - k) / k) ** 2)
        best = min(best, (err, pky1, pky2))
    theta = np.array([1.3, pdy1, pdy2, 0.0, 0.0, best[1], best[2]])
    return np.clip(theta, LOWER + 1e-9, UPPER - 1e-9)


# -------------------------------------------------------------------------------------- fit


@dataclass(frozen=True)
class TestFit:
    """Per-test summary: labels, sample count, RMS residual, and peak |F_y| of fit vs data."""

    index: int
    fz_n: float
    p_kpa: int
    ia_deg: int
    n: int
    rms_n: float
    peak_fit_n: float
    peak_data_n: float


@dataclass(frozen=True)
class FitResult:
    """Fitted tyre (festgp convention), overall RMS residual (N) and per-test table."""

    tyre: MF52Lateral
    rms_n: float
    tests: tuple[TestFit, ...]
    success: bool
    message: str
    nfev: int
    wall_s: float

    def report(self) -> str:
        t = self.tyre
        lines = [
            f"MF 5.2 lateral fit (FNOMIN {t.fz0_n:.0f} N, LMUY 1): {self.message} "
            f"({self.nfev} evaluations, {self.wall_s:.2f} s)",
            "  " + "  ".join(f"{k.upper()} {float(getattr(t, k)):.4g}" for k in PARAMS),
            f"  RMS residual {self.rms_n:.1f} N",
            "  test   Fz [N]  P [kPa]  IA [deg]     n  RMS [N]  peak fit [N]  peak data [N]",
        ]
        for r in self.tests:
            lines.append(
                f"  {r.index:4d} {r.fz_n:8.0f} {r.p_kpa:8d} {r.ia_deg:9d} {r.n:5d} {r.rms_n:8.1f}"
                f" {r.peak_fit_n:13.0f} {r.peak_data_n:14.0f}"
            )
        return "\n".join(lines)


def curve_peak(tyre: MF52Lateral, fz_n: float, alpha_max_rad: float, n: int = 2001) -> float:
    """max |F_y| of ``tyre`` at load ``fz_n`` over |alpha| <= ``alpha_max_rad``."""
    alpha = np.linspace(-alpha_max_rad, alpha_max_rad, n)
    return float(np.max(np.abs(tyre.lateral_force(alpha, fz_n, NUMPY))))


def _data_peak(test: RigTest, window: int = 11) -> float:
    """max |F_y| of the data after a running mean over ``window`` samples ordered by slip."""
    fy = test.fy_n[np.argsort(test.alpha_rad)]
    if fy.size < window:
        return float(np.max(np.abs(fy)))
    return float(np.max(np.abs(np.convolve(fy, np.ones(window) / window, mode="valid"))))


def _summary(test: RigTest, tyre: MF52Lateral) -> TestFit:
    resid = tyre.lateral_force(test.alpha_rad, test.fz_n, NUMPY) - test.fy_n
    return TestFit(
        index=test.index,
        fz_n=test.fz_mean_n,
        p_kpa=test.p_kpa,
        ia_deg=test.ia_deg,
        n=len(test),
        rms_n=float(np.sqrt(np.mean(resid**2))),
        peak_fit_n=curve_peak(tyre, test.fz_mean_n, float(np.max(np.abs(test.alpha_rad)))),
        peak_data_n=_data_peak(test),
    )


def fit_mf52(
    tests: list[RigTest],
    fz0_n: float = 667.0,
    initial: MF52Lateral | None = None,
    *,
    max_nfev: int = 200,
    tol: float = 1e-10,
) -> FitResult:
    """Least-squares MF 5.2 lateral fit over all ``tests`` at once (module docstring).

    ``initial`` (its fz0_n is ignored) replaces :func:`initial_guess`; ``max_nfev`` and ``tol``
    go to :func:`scipy.optimize.least_squares`. Raises RigDataError when ``tests`` is empty.
    """
    if not tests:
        raise RigDataError(None, "no rig tests to fit")
    start = time.perf_counter()
    data = _stack(tests)
    if initial is None:
        x0 = initial_guess(tests, fz0_n)
    else:
        x0 = np.clip([float(getattr(initial, k)) for k in PARAMS], LOWER + 1e-9, UPPER - 1e-9)
    sol = least_squares(
        lambda x: np.asarray(_residuals_jit(jnp.asarray(x), *data, fz0_n)),
        x0,
        jac=lambda x: np.asarray(_jacobian_jit(jnp.asarray(x), *data, fz0_n)),
        bounds=(LOWER, UPPER),
        method="trf",
        x_scale="jac",
        ftol=tol,
        xtol=tol,
        gtol=tol,
        max_nfev=max_nfev,
    )
    tyre = _tyre([float(v) for v in sol.x], fz0_n)
    rows = tuple(_summary(t, tyre) for t in tests)
    n = sum(r.n for r in rows)
    rms = float(np.sqrt(sum(r.n * r.rms_n**2 for r in rows) / n))
    return FitResult(
        tyre=tyre,
        rms_n=rms,
        tests=rows,
        success=bool(sol.success),
        message=str(sol.message),
        nfev=int(sol.nfev),
        wall_s=time.perf_counter() - start,
    )


# ------------------------------------------------------------------------------------- plot


def plot_fit(tests: list[RigTest], result: FitResult, path: str | Path) -> Path:
    """PNG of the data (dots) and the fitted curves (lines), one colour per load; returns path."""
    import matplotlib  # lazy: plotting only
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: plotting only
    from matplotlib.figure import Figure  # lazy: plotting only

    path = Path(path)
    fig = Figure(figsize=(7.0, 4.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["viridis"]
    loads = sorted({round(t.fz_mean_n, -1) for t in tests})  # one colour per load (10 N bins)
    for test in sorted(tests, key=lambda t: t.fz_mean_n):
        k = loads.index(round(test.fz_mean_n, -1))
        colour = cmap(0.1 + 0.8 * k / max(len(loads) - 1, 1))
        a_max = float(np.max(np.abs(test.alpha_rad)))
        alpha = np.linspace(-a_max, a_max, 301)
        fit = result.tyre.lateral_force(alpha, test.fz_mean_n, NUMPY)
        ax.plot(np.rad2deg(test.alpha_rad), test.fy_n, ".", ms=1.5, color=colour, alpha=0.4)
        ax.plot(np.rad2deg(alpha), fit, "-", lw=1.6, color=colour, label=f"{test.fz_mean_n:.0f} N")
    p = ", ".join(str(v) for v in sorted({t.p_kpa for t in tests}))
    ax.set_title(f"MF 5.2 lateral fit, P {p} kPa, RMS {result.rms_n:.0f} N")
    ax.set_xlabel("slip angle alpha [deg]")
    ax.set_ylabel("lateral force F_y [N]")
    ax.grid(True, alpha=0.3)
    ax.legend(title="F_z", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path
