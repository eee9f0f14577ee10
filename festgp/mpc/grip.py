"""Grip map: where on the track the model's lateral acceleration is wrong, learned while driving,
and the friction usage the MPC allows itself there.

The GP's features hold no position, so an adapted GP cannot tell the MPC *where* a sandy stretch
is. The grip map can. For each observed pair of the online adapter (:mod:`festgp.mpc.adapt`) at
arc length s, the innovation of the lateral-velocity derivative against the model the MPC was
built with (physics + the GP mean before adaptation, g0),

    nu = [x1 - Phi_dt(x0, u)]_(v_y) / dt - g0_(v_y)(x0, u)       (m/s^2: a lateral acceleration)

is normalised by the GP's predictive variance with noise R (the error the model expects), and
each arc-length bin keeps the discounted mean of nu^2 / R (the normalised innovation squared,
NIS; Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
2001, sec. 5.4: about 1 where the model is as good as it says), with a prior of ``prior_count``
observations at 1 and forgetting with time constant ``memory_s``. Only an excess beyond what
chance gives counts: the mean of n squared standard normals has standard deviation sqrt(2 / n),
so with n_b the bin's (discounted) count plus the prior's, the error the model does not expect
there is the lateral-acceleration standard deviation

    sigma_b = sqrt(max(NIS_b - 1 - z sqrt(2 / n_b), 0) R_b)     (m/s^2; R_b the bin's mean R)

with z = ``significance`` (without it, the NIS scatter of a perfect model alone would lower the
grip in some bins). The map's factor on the friction usage is the law of the GP-variance tightening
(:func:`festgp.mpc.uncertainty.friction_factor`): lambda_b = 1 / (1 + k sigma_b / (mu g)), at
least ``min_factor``.

Why not an extended Kalman filter on a friction scale: under combined slip the plant's rear
slides, which the single-track model cannot tell from more front grip, so the signed evidence of
a uniform friction scale can point the wrong way inside a low-grip patch; the NIS rises wherever
the model is wrong, whatever the sign.

The MPC uses the map twice (:meth:`festgp.mpc.controller.MPCController.set_grip`): each stage's
friction usage is scaled by lambda(s_k), and the target speed is the QSS profile on a road of
mu lambda(s), so that the car also brakes before such a stretch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from festgp.mpc.uncertainty import friction_factor


@dataclass(frozen=True)
class GripMapConfig:
    """Grip-map settings (SI units)."""

    enabled: bool = True
    bin_m: float = 5.0
    prior_count: float = 5.0
    memory_s: float = 300.0
    sigmas: float = 2.0
    significance: float = 2.0
    min_factor: float = 0.6

    def __post_init__(self):
        if not (self.bin_m > 0 and self.prior_count > 0 and self.memory_s > 0):
            raise ValueError("GripMapConfig needs bin_m, prior_count and memory_s > 0")
        if not (self.sigmas >= 0 and self.significance >= 0 and 0.0 < self.min_factor <= 1.0):
            raise ValueError(
                "GripMapConfig needs sigmas >= 0, significance >= 0 and 0 < min_factor <= 1"
            )


class GripMap:
    """Discounted NIS of the lateral acceleration per arc-length bin of one track.

    ``length_m``: the track length; ``closed``: the bins wrap. ``mu_g_mps2``: the road's
    admissible acceleration mu g that sigma is compared with. :meth:`factor` is what the MPC
    reads; :meth:`copy` gives a snapshot for the control loop while a job updates another.
    """

    def __init__(
        self, length_m: float, closed: bool, mu_g_mps2: float, config: GripMapConfig | None = None
    ):
        if not (length_m > 0 and mu_g_mps2 > 0):
            raise ValueError(f"need length_m > 0 and mu_g > 0, got {length_m}, {mu_g_mps2}")
        self.config = config or GripMapConfig()
        self.length_m, self.closed, self.mu_g = float(length_m), bool(closed), float(mu_g_mps2)
        n = max(1, math.ceil(self.length_m / self.config.bin_m))
        self.bin_m = self.length_m / n
        self.weight = np.zeros(n)  # discounted observation count
        self.nis_sum = np.zeros(n)  # discounted sum of nu^2 / R
        self.r_sum = np.zeros(n)  # discounted sum of R (m^2/s^4)
        self.t_last = np.full(n, np.nan)
        self.counts = {"observed": 0, "nonfinite": 0}
        self.factors = np.ones(n)  # lambda per bin

    @property
    def n_bins(self) -> int:
        return len(self.factors)

    @property
    def centres_m(self) -> np.ndarray:
        return (np.arange(self.n_bins) + 0.5) * self.bin_m

    def copy(self) -> GripMap:
        new = GripMap.__new__(GripMap)
        new.__dict__.update(self.__dict__)
        for key in ("weight", "nis_sum", "r_sum", "t_last", "factors"):
            setattr(new, key, getattr(self, key).copy())
        new.counts = dict(self.counts)
        return new

    def bin_of(self, s_m) -> np.ndarray:
        s = np.asarray(s_m, dtype=float)
        s = np.mod(s, self.length_m) if self.closed else np.clip(s, 0.0, self.length_m)
        return np.minimum((s / self.bin_m).astype(int), self.n_bins - 1)

    def factor(self, s_m) -> np.ndarray:
        """lambda at arc length(s) ``s_m``: linear between bin centres (wraps on a closed track)."""
        s = np.asarray(s_m, dtype=float)
        c, m = self.centres_m, self.factors
        if self.closed:
            s = np.mod(s, self.length_m)
            c = np.concatenate([[c[-1] - self.length_m], c, [c[0] + self.length_m]])
            m = np.concatenate([[m[-1]], m, [m[0]]])
        return np.interp(s, c, m)

    def nis(self) -> np.ndarray:
        """Per-bin NIS estimate with the prior (1 where nothing was seen)."""
        n0 = self.config.prior_count
        return (n0 + self.nis_sum) / (n0 + self.weight)

    def sigma_mps2(self) -> np.ndarray:
        """Per-bin lateral-acceleration error the model does not expect (m/s^2)."""
        r_mean = np.where(self.weight > 0, self.r_sum / np.maximum(self.weight, 1e-12), 0.0)
        chance = self.config.significance * np.sqrt(2.0 / (self.config.prior_count + self.weight))
        return np.sqrt(np.maximum(self.nis() - 1.0 - chance, 0.0) * r_mean)

    def update(self, s_m, t_s, innovation, noise_var) -> None:
        """Add observations: arc lengths ``s_m`` (n,), times ``t_s`` (n,), lateral-acceleration
        innovations ``innovation`` (n,) (m/s^2) and their expected variances ``noise_var`` (n,)
        (m^2/s^4); non-finite rows are counted and skipped."""
        cfg = self.config
        s, t, nu, r = (
            np.asarray(a, dtype=float).reshape(-1) for a in (s_m, t_s, innovation, noise_var)
        )
        ok = np.isfinite(s) & np.isfinite(t) & np.isfinite(nu) & np.isfinite(r) & (r > 0)
        self.counts["nonfinite"] += int(np.count_nonzero(~ok))
        for b, ti, nui, ri in zip(self.bin_of(s[ok]), t[ok], nu[ok], r[ok], strict=True):
            if np.isfinite(self.t_last[b]) and ti > self.t_last[b]:
                keep = math.exp(-(ti - self.t_last[b]) / cfg.memory_s)
                self.weight[b] *= keep
                self.nis_sum[b] *= keep
                self.r_sum[b] *= keep
            self.t_last[b] = np.fmax(self.t_last[b], ti)  # fmax: nan (never seen) gives ti
            self.weight[b] += 1.0
            self.nis_sum[b] += nui * nui / ri
            self.r_sum[b] += ri
            self.counts["observed"] += 1
        self.factors = friction_factor(self.sigma_mps2(), self.mu_g, cfg.sigmas, cfg.min_factor)

    def summary(self) -> dict:
        """Lowest factor and where, bins below 0.95, and the counts (for summary.json)."""
        i = int(np.argmin(self.factors))
        return {
            "bin_m": self.bin_m,
            "min_factor": float(self.factors[i]),
            "min_at_m": float(self.centres_m[i]),
            "max_sigma_mps2": float(np.max(self.sigma_mps2())),
            "bins_below_0.95": int(np.sum(self.factors < 0.95)),
            **self.counts,
        }
