"""Stage parameters p_1..p_N from a track (known track) or its first metres (mapping lap).

The path is sampled at the progress guesses s_bar_k of the shifted previous plan (thesis 5.2.4:
the MPC gets path points for its horizon). Past the end of what is known (an open track's end, or
the mapping horizon) the path continues straight along its last heading, and ``s_end`` tells the
stop constraint where the known path ends. Positions and arc lengths are relative to an origin
(the car), which keeps the QP well scaled.
"""

from __future__ import annotations

import numpy as np

from festgp.mpc.problem import (
    NP,
    PFRIC,
    PKAPPA,
    PLATRED,
    PMARGIN,
    PPSI,
    PS,
    PSEND,
    PV,
    PWL,
    PWR,
    PX,
    PY,
)
from festgp.track.geometry import Track

UNLIMITED_M = 1.0e4
"""s_end - s of a path that does not end within reach (a known closed track)."""


def known_path_end(track: Track, s_car: float, mapping_horizon_m: float | None) -> float:
    """Absolute arc length where the path the car knows ends (inf: it does not end)."""
    end = np.inf if track.closed else float(track.length)
    if mapping_horizon_m is not None:
        end = min(end, s_car + mapping_horizon_m)
    return end


def stage_parameters(
    track: Track,
    s_abs,
    v_target,
    *,
    origin_xy,
    s_origin: float,
    s_end_abs: float = np.inf,
) -> np.ndarray:
    """(N, NP) array of p_k at the absolute arc lengths ``s_abs`` (:mod:`festgp.mpc.problem`)."""
    s_abs = np.asarray(s_abs, dtype=float)
    s_known = np.minimum(s_abs, s_end_abs) if np.isfinite(s_end_abs) else s_abs
    smp = track.interpolate(s_known)
    beyond = s_abs - s_known
    xy = np.asarray(smp.xy, dtype=float).reshape(-1, 2) - np.asarray(origin_xy, dtype=float)
    psi = np.asarray(smp.psi, dtype=float).reshape(-1)
    p = np.empty((len(s_abs), NP))
    p[:, PX] = xy[:, 0] + beyond * np.cos(psi)
    p[:, PY] = xy[:, 1] + beyond * np.sin(psi)
    p[:, PPSI] = psi
    p[:, PKAPPA] = np.where(beyond > 0.0, 0.0, np.asarray(smp.kappa).reshape(-1))
    p[:, PS] = s_abs - s_origin
    p[:, PWL] = np.asarray(smp.width_left).reshape(-1)
    p[:, PWR] = np.asarray(smp.width_right).reshape(-1)
    p[:, PV] = v_target
    p[:, PSEND] = (s_end_abs - s_origin) if np.isfinite(s_end_abs) else UNLIMITED_M
    p[:, PMARGIN] = 0.0  # no tightening unless festgp.mpc.uncertainty sets it
    p[:, PLATRED] = 0.0
    p[:, PFRIC] = 1.0
    return p
