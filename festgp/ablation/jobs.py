"""The ablation's jobs: plain functions of JSON-able arguments, so :mod:`festgp.sweep` can run
them in worker processes or on Ray. Each returns a JSON-able dict."""

from __future__ import annotations

from pathlib import Path

from festgp.exploration import ExploreOptions, explore_and_race, summary
from festgp.session import simulate

SUMMARY_KEYS = (
    "lap_times_s",
    "lap_time_ratio_to_qss",
    "qss_lap_time_s",
    "cones_hit",
    "track_limit_violations",
    "max_abs_lateral_error_m",
    "max_abs_vy_mps",
    "step_time_ms",
    "deadline_misses",
    "aborted",
)


RULES = ("centre", "default")
"""Target-speed rules of the ablation's controllers (:func:`controller_options`)."""


OUTSIDE_EXTRA_M = 0.5
"""A path margin m (``margin_m``) puts the racing line m + this from a corner's outer cones."""


def controller_options(
    controller: str, caution: float, gp: str | None, rules="centre", margin_m: float | None = None
) -> dict:
    """Options of festgp.factory.make_controller for one ablation controller.

    ``rules="centre"``: the caution scales the whole QSS profile (the road's grip as the model
    has it) of the centre line, with the centre-line target-speed rules (circle, no speed limit
    row, the car's top speed) and no steering calibration layer.
    ``rules="default"``: the MPC's default rules (``data/mpc/default.yaml``: racing line, g-g
    ellipse, speed limit row, 24 m/s) with the caution as the grip caution; the MPC then
    estimates the steering offset online, a GP controller as ``calibration.gp_mode`` says
    (:class:`festgp.mpc.config.Calibration`).
    ``margin_m`` (``"default"`` rules only): the racing line ``margin_m`` inside a corner's inner
    cones and ``margin_m + OUTSIDE_EXTRA_M`` from its outer ones, and the track constraint's
    margin ``margin_m``; None: the MPC config's."""
    if rules not in RULES:
        raise ValueError(f"unknown ablation rules {rules!r}; use one of {RULES}")
    if margin_m is not None and rules != "default":
        raise ValueError("a path margin needs the 'default' rules (a racing line)")
    if rules == "default":
        opts: dict = {"reference": {"grip_caution": float(caution)}}
        if margin_m is not None:
            opts["reference"]["racing_line_margin_m"] = float(margin_m)
            opts["reference"]["racing_line_outside_margin_m"] = float(margin_m) + OUTSIDE_EXTRA_M
            opts["constraints"] = {"track_margin_m": float(margin_m)}
    else:
        ref = {
            "speed_caution": float(caution),
            "grip_caution": 1.0,
            "path": "centre",
            "gg_ellipse": "off",
        }
        opts = {
            "reference": ref,
            "constraints": {"speed_over_target_mps": 0.0, "speed_max_mps": 0.0},
            "calibration": {"mode": "off", "gp_mode": "off"},
        }
    if controller != "mpc":
        opts["gp"] = gp
    return opts


def drive(
    *,
    track: str,
    controller: str,
    caution: float,
    laps: int,
    plant: str,
    seed: int,
    car: str | None = None,
    gp: str | None = None,
    out: str,
    record: bool = False,
    rules: str = "centre",
    margin_m: float | None = None,
) -> dict:
    """One closed-loop run (festgp.session.simulate); the summary's key figures."""
    res = simulate(
        track,
        controller,
        laps=laps,
        plant_file=plant,
        out=Path(out),
        seed=seed,
        controller_options=controller_options(controller, caution, gp, rules, margin_m),
        record=record,
        show_progress=False,
        controller_car=car,
    )
    s = res.summary
    out_d = {k: s.get(k) for k in SUMMARY_KEYS}
    out_d["laps_completed"] = len(s.get("lap_times_s") or [])
    out_d["controller_events"] = (s.get("controller_stats") or {}).get("events", {})
    if record:
        out_d["bag"] = str(Path(out) / "bag")
    return out_d


RACE_KEYS = (
    *SUMMARY_KEYS,
    "flying_lap_s",
    "flying_lap_ratio_to_qss",
    "grip_used",
    "model_scale",
)


def learn_and_race(
    *,
    explore_track: str,
    race_track: str,
    plant: str,
    seed: int,
    out: str,
    race_laps: int = 3,
    max_laps: int = 8,
) -> dict:
    """The learning workflow on one plant (:mod:`festgp.exploration`): explore lap by lap on
    ``explore_track``, then race the learned car ``race_laps`` laps on ``race_track`` (bags in
    ``out/explore/lap_NN`` and ``out/race``); the exploration's laps and the race's key figures
    (its QSS lap on the grip the plant states)."""
    e, r, _ = explore_and_race(
        explore_track, race_track, plant, Path(out), ExploreOptions(max_laps=max_laps),
        race_laps=race_laps, seed=seed,
    )  # fmt: skip
    s = summary(e)
    s["race"] = {k: r.get(k) for k in RACE_KEYS}
    s["race"]["laps_completed"] = len(r.get("lap_times_s") or [])
    s["exploration_cones"] = sum(lap["cones"] for lap in s["laps"])
    s["exploration_violations"] = sum(lap["violations"] for lap in s["laps"])
    return s
