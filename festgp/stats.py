"""Summary statistics shared by run summaries, controller reports and benchmarks."""

from __future__ import annotations

import math

import numpy as np

KEYS = ("median", "p99", "max")


def percentiles(values, *, count: bool = False, nan_when_empty: bool = False) -> dict:
    """``{median, p99, max}`` of ``values`` (plus ``n`` with ``count``).

    Empty input gives ``{}``, or NaN for each key with ``nan_when_empty`` (run summaries keep
    their keys).
    """
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return dict.fromkeys(KEYS, math.nan) if nan_when_empty else {}
    out = {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(v.max())}
    if count:
        out["n"] = len(v)
    return out
