"""The ablation's jobs: plain functions of JSON-able arguments, so :mod:`festgp.sweep` can run
them in worker processes or on Ray. Each returns a JSON-able dict."""

from __future__ import annotations

from pathlib import Path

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


def controller_options(controller: str, caution: float, gp: str | None) -> dict:
    """Options of festgp.sim.session.make_controller for one ablation controller."""
    # The ablation's caution scales the whole QSS profile (the road's grip as the model has it)
    # of the centre line: the cautions were chosen there, and every controller drives the same path
    # with the same target-speed rules (circle, no speed cap, the car's top speed) and no steering
    # calibration layer (the GP learns the calibration error with the rest of the residual).
    ref = {
        "speed_caution": float(caution),
        "grip_caution": 1.0,
        "path": "centre",
        "gg_ellipse": "off",
    }
    opts: dict = {
        "reference": ref,
        "constraints": {"speed_over_target_mps": 0.0, "speed_max_mps": 0.0},
        "calibration": {"mode": "off"},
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
) -> dict:
    """One closed-loop run (festgp.sim.session.simulate); the summary's key figures."""
    from festgp.sim.session import simulate

    res = simulate(
        track,
        controller,
        laps=laps,
        plant_file=plant,
        out=Path(out),
        seed=seed,
        controller_options=controller_options(controller, caution, gp),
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
