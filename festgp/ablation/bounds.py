"""Lap-time bounds of an ablation's test tracks: what each table row aims at, and what the plant
allows.

As ratios to the QSS lap the table is measured against (the centre line, the nominal car's
friction circle at static tyre loads: festgp.control.speed.qss_reference):

* ``targets``: per table row, the lap time of the target-speed profile its caution gives on its
  path (festgp.mpc.reference: racing line or centre line, acceleration bounds, speed bound); a
  controller that met its target everywhere would lap in this;
* ``ceiling``: the same profile at caution 1 on a road whose grip is the plant's steady-state
  cornering grip at each speed (festgp.sim.limits: a speed-dependent fraction of the QSS
  circle): the quasi-steady best any controller following the path could do on the
  plant. It leaves out transients (the dead time, the steering rate limit), so it is generous.
"""

from __future__ import annotations

import numpy as np

from festgp.ablation.jobs import controller_options
from festgp.control.speed import SpeedTarget, qss_reference
from festgp.factory import make_plant
from festgp.mpc.config import load_mpc_config, speed_limit_mps
from festgp.mpc.reference import controller_path, target_car
from festgp.physics.params import load_car
from festgp.sim.config import load_plant_config
from festgp.sim.limits import SteadyStateSolver, ceiling_profile, grip_fraction
from festgp.track import load_track
from festgp.track.qss import profile_lap_time

SPEEDS_MPS = tuple(float(v) for v in np.arange(6.0, 26.0, 2.0))
"""Speeds (m/s) of the plant's grip table; the ceiling interpolates between them."""


def mpc_config(caution: float, rules: str, margin_m: float | None = None):
    """The MPC set-up of an ablation controller at ``caution`` and path margin ``margin_m``
    (festgp.ablation.jobs.controller_options)."""
    opts = controller_options("mpc", caution, None, rules, margin_m)
    return load_mpc_config("default").replace(**opts)


def plant_grip(plant: str, speeds=SPEEDS_MPS) -> list:
    """Steady-state lateral limits (festgp.sim.limits.CorneringPoint) of a plant variant."""
    solver = SteadyStateSolver(make_plant(plant))
    return [solver.limit(v) for v in speeds]


def lap_bounds(tracks, plant: str, car_file, rows: dict, rules: str, points=None) -> dict:
    """``{"plant", "grip_fraction", "tracks": {track: {"qss_s", "ceiling", "targets"}}}``, the
    last two per row (module docstring). ``rows``: table row name -> caution or (caution, path
    margin m or None); ``car_file``: the controllers' car; ``points``: the plant's
    :func:`plant_grip` if already computed (increasing speeds)."""
    config = load_plant_config(plant)
    nominal = load_car(config.car_path()).params
    params = load_car(car_file).params
    points = plant_grip(plant) if points is None else points
    speeds = [p.speed_mps for p in points]
    tunings = {r: (t, None) if np.isscalar(t) else tuple(t) for r, t in rows.items()}
    full_grip = {"grip_caution": 1.0, "speed_caution": 1.0}
    car_full = target_car(params, mpc_config(1.0, rules).replace(reference=full_grip))
    frac = grip_fraction(points, car_full)
    out = {
        "plant": plant,
        "grip_fraction": {f"{p.speed_mps:g}": float(f) for p, f in zip(points, frac, strict=True)},
        "tracks": {},
    }
    for name in tracks:
        track = load_track(name)
        qss = qss_reference(track, nominal)
        per_margin, ceiling, targets = {}, {}, {}
        for row, (caution, margin) in tunings.items():
            cfg = mpc_config(caution, rules, margin)
            v_max = speed_limit_mps(cfg, params.limits.top_speed_mps)
            if margin not in per_margin:  # the path and its ceiling depend on the margin only
                path, _ = controller_path(track, cfg)
                _, t = ceiling_profile(path, car_full, speeds, frac, v_max_mps=v_max)
                per_margin[margin] = (path, t / qss)
            path, ceiling[row] = per_margin[margin]
            target = SpeedTarget.build(
                path, target_car(params, cfg), caution=cfg.reference.speed_caution, v_max_mps=v_max
            )
            targets[row] = profile_lap_time(path, target.v_ref) / qss
        out["tracks"][name] = {"qss_s": qss, "ceiling": ceiling, "targets": targets}
    return out


def markdown(bounds: dict, achieved: dict | None = None) -> str:
    """A table of the bounds: per row and track, ceiling / target / median flying lap (from
    ``achieved``: row -> track -> ratio on the bounds' plant; "-" where none)."""
    names = list(bounds["tracks"])
    achieved = achieved or {}

    def cell(v):
        return "-" if v is None or not np.isfinite(v) else f"{v:.3f}"

    lines = [
        f"Lap / QSS on {bounds['plant']}: ceiling (the plant's steady-state grip on the row's "
        "path) / the row's own target / its median flying lap",
        "",
        "| row | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for row in next(iter(bounds["tracks"].values()))["targets"]:
        cells = []
        for n in names:
            t = bounds["tracks"][n]
            lap = achieved.get(row, {}).get(n)
            cells.append(f"{cell(t['ceiling'][row])} / {cell(t['targets'][row])} / {cell(lap)}")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
