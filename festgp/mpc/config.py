"""MPC settings from YAML (``data/mpc/*.yaml``): horizon, model, cost, constraints, solver, delay.

Names carry their units (``_s``, ``_m``, ``_mps``, ``_rad``). The defaults are the shipped
``data/mpc/default.yaml``'s values (that file spells them out with the reasons), so
``MPCConfig()`` is the default set-up and a file only overrides. A missing key takes its default;
an unknown key, a wrong type, a value outside a field's choices (:mod:`festgp.mpc.choices`) or an
impossible value is one :class:`MPCConfigError` naming the file and the field.
``load_mpc_config("default")`` reads ``data/mpc/default.yaml``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from festgp.errors import InputFileError
from festgp.mpc.choices import (
    CalibrationMode,
    CostKind,
    DelayMode,
    Feedback,
    GGEllipse,
    LateralLimit,
    Model,
    QPSolver,
    ReferencePath,
)
from festgp.yamlconfig import check_choices, load_config

MPC_DIR = Path(__file__).resolve().parents[2] / "data" / "mpc"


class MPCConfigError(InputFileError):
    """An MPC YAML file has an unknown key, a wrong type or an impossible value."""


@dataclass(frozen=True)
class Horizon:
    """N stages of dt_s each (thesis 5.2.3: N = 40, dt = 50 ms), RK4 with ``substeps``."""

    steps: int = 40
    dt_s: float = 0.05
    substeps: int = 2


@dataclass(frozen=True)
class Cost:
    """Stage cost weights (SI units squared inverse; see :mod:`festgp.mpc.problem`).

    ``kind: tracking`` is the thesis cost (cross-track error, acceleration, distance from the
    target speed, steering rate; ``steer_rate_speed_scaled`` couples the last two as the thesis
    first did); ``kind: contouring`` rewards progress instead of a target speed (MPCC, Liniger
    et al. 2015). The lag error keeps the path parameter s on the car in both.
    """

    kind: CostKind = "tracking"
    contour_weight: float = 15.0
    lag_weight: float = 20.0
    speed_weight: float = 1.0
    progress_weight: float = 0.0
    accel_weight: float = 0.02
    steer_rate_weight: float = 20.0
    steer_rate_speed_scaled: bool = False
    lateral_velocity_weight: float = 0.0
    slack_l1: float = 200.0
    slack_l2: float = 200.0


@dataclass(frozen=True)
class Constraints:
    """Bounds; the track, lateral, friction and power limits are soft (slacks), inputs hard."""

    accel_min_mps2: float = -10.0
    accel_max_mps2: float = 8.0
    jerk_max_mps3: float = 80.0
    track_margin_m: float = 1.2
    # Off-tracking: in a corner of curvature kappa the outer front corner, footprint_front_m ahead
    # of the CoG and footprint_half_width_m out, runs about kappa l^2 / 2 outside the CoG's
    # circle; the outer track margin grows by that (OCP.off_tracking; 0: off). Defaults: the
    # simulator's footprint (festgp.sim.metrics.Footprint).
    footprint_front_m: float = 1.55
    footprint_half_width_m: float = 0.7
    lateral_limit: LateralLimit = "vy"  # "vy" (m/s) or "slip" (rear slip angle, rad)
    lateral_max: float = 1.5
    friction_usage: float = 0.9
    friction_long_ratio: float = 1.0
    power_limit: bool = True
    stop_decel_mps2: float = 6.0
    speed_max_mps: float = 24.0  # 0: the car's top speed
    # v_x <= v_target + speed_over_target_mps at every stage (soft, the stop slack; 0: off). The
    # target speed is a wish in the cost; as a limit too, the plan brakes on the straight for a
    # corner it would otherwise enter too fast to brake in (its friction ellipse left none).
    speed_over_target_mps: float = 0.3


@dataclass(frozen=True)
class Reference:
    """Target speed of the tracking cost: ``speed_caution`` x the QSS speed profile of the car
    braking and driving within ``constraints.accel_min_mps2`` / ``accel_max_mps2`` (m/s^2), on a
    road of ``grip_caution`` x its tyres' friction coefficient.

    ``speed_caution`` scales every speed, the straights' too; ``grip_caution`` g only the grip,
    so corners run at sqrt(g) x their QSS speed (m v^2 kappa = g mu m g) and power-limited
    straights keep theirs.

    ``path``: the path the MPC follows on a known track: ``centre`` (the centre line) or
    ``racing-line`` (the minimum-curvature line of :mod:`festgp.track.raceline`, at least
    ``racing_line_margin_m`` from a corner's inner boundary and ``racing_line_outside_margin_m``
    from its outer one, where a car that runs wide at the exit goes; its larger radii give
    higher corner speeds at the same grip). The track bounds stay the cones'. A mapping lap
    follows the centre line (the path is not known far enough ahead to shape a line).

    ``gg_ellipse``: ``brake`` makes the braking bound the longitudinal semi-axis of the
    profile's g-g ellipse (:class:`festgp.track.qss.QSSCar`), so the target brakes on the
    straight rather than in the corner's entry, where the MPC's friction ellipse leaves the car
    little to brake with; ``brake-drive`` the driving bound too; ``off``: the friction circle.
    """

    speed_caution: float = 1.0
    grip_caution: float = 0.74
    path: ReferencePath = "racing-line"
    racing_line_margin_m: float = 1.2
    racing_line_outside_margin_m: float = 1.7
    gg_ellipse: GGEllipse = "brake"


@dataclass(frozen=True)
class Solver:
    """SQP-RTI: iterations per control step, the QP solver and its caps, time budget, fallbacks.

    ``qp_solver``: ``piqp`` (proximal interior point, Schwan, Jiang, Kuhn and Jones, "PIQP: a
    proximal interior-point quadratic programming solver", CDC 2023: an iteration count nearly
    independent of the active set, so the tail is short) or ``osqp`` (ADMM, warm-started; fast
    while few bounds are active, many iterations once the slack and |v_y| rows are).
    ``make bench`` compares them (``mpc.qp_solvers``).
    """

    sqp_iterations: int = 1
    first_iterations: int = 8
    prepare: bool = True  # RTI preparation phase after each command (MPCController.prepare)
    # "qp": solve the QP when the estimate arrives; "advanced-step": solve it in the
    # preparation for the plan's predicted state and correct it by its x0 sensitivity
    # by a parametric active-set homotopy (festgp.mpc.sensitivity): a free row violated by more
    # than advanced_step_tolerance (row units: m, m/s, 1) becomes binding, a working row whose
    # multiplier has the wrong sign by more than advanced_step_release_tolerance (cost units per
    # row unit) is released; if that needs more than advanced_step_max_changes changes of the
    # active set, the QP is solved instead.
    feedback: Feedback = "advanced-step"
    advanced_step_tolerance: float = 1e-4
    advanced_step_release_tolerance: float = 1e-4
    advanced_step_max_changes: int = 60
    qp_solver: QPSolver = "piqp"
    piqp_max_iter: int = 40
    piqp_eps_abs: float = 1e-4
    piqp_eps_rel: float = 1e-3
    piqp_eps_gap: float = 1e-3  # duality gap, absolute and relative
    piqp_preconditioner_iter: int = 2
    osqp_max_iter: int = 1000
    osqp_eps_abs: float = 1e-3
    osqp_eps_rel: float = 1e-3
    osqp_rho: float = 0.01
    osqp_adaptive_rho_interval: int = 25
    osqp_scaled_termination: bool = True
    step_regularization: float = 0.1  # proximal term on the SQP step (does not move the optimum)
    max_residual: float = 0.05  # a capped (max-iter) QP iterate is used below this primal residual
    time_budget_ms: float = 25.0
    first_time_budget_ms: float = 1000.0  # the first solve of a run, at rest before the start
    max_shift_fallbacks: int = 5
    # The vehicle parameters as an argument of the compiled QP assembly and delay prediction:
    # one compilation per vehicle structure, shared by other values (a sweep over cars, the laps
    # of an exploration). False: compiled in as constants (a slower first build per vehicle, the
    # faster step: on the car).
    vehicle_argument: bool = False
    max_plan_slack: float = 5.0  # a plan with a larger slack (or out of range) is started over
    brake_decel_mps2: float = 4.0


@dataclass(frozen=True)
class Delay:
    """Delay handling: ``predict`` the state over latency + the steering's delay from the
    commands already sent (festgp), apply plan command ``command_index`` (the thesis
    work-around, 3 or 5), or ``none``.

    The steering's delay is its dead time ``actuation_s`` plus the time constant
    ``actuator_time_constant_s`` of the first-order lag that follows it: below 1/tau a lag
    1/(1 + tau s) acts as a dead time e^(-tau s) (the first-order-plus-dead-time model of process
    control), and the model has no state for it, so the prediction and the plan take it as that
    much more dead time (:attr:`steering_delay_s`).
    """

    mode: DelayMode = "predict"
    actuation_s: float = 0.15
    actuator_time_constant_s: float = 0.05
    command_index: int = 4  # 0-based: 4 is the thesis's "5th command" (250 ms)
    prediction_dt_s: float = 0.01
    max_pose_age_s: float = 0.5
    # ``predict``: the estimate's v_x and r marked fresh (wheel speeds, IMU: measured at its
    # time, not the pose's) are taken at that time (DelayPredictor.predict, ``fresh``)
    fresh_velocities: bool = True

    @property
    def steering_delay_s(self) -> float:
        """Effective dead time (s) from a steering command to the wheels."""
        return self.actuation_s + self.actuator_time_constant_s


@dataclass(frozen=True)
class Mapping:
    """Mapping lap (thesis 5.2.4): only the centre line up to ``horizon_m`` ahead is known."""

    enabled: bool = False
    horizon_m: float = 15.0
    target_speed_mps: float = 12.0


@dataclass(frozen=True)
class Uncertainty:
    """Constraint tightening by the GP variance propagated along the plan (GP-MPC only;
    :mod:`festgp.mpc.uncertainty`). Each limit is tightened by ``*_sigmas`` standard deviations of
    the matching prediction, capped: track margin + k std(e_c) (at most ``max_margin_m``); |v_y|
    limit - k std(v_y) (at most ``max_lateral_fraction`` of it); friction usage / (1 + k v_x
    std(r) / (mu g)), the admissible lateral acceleration, so the car slows where it is unsure
    (at least ``min_friction_factor``)."""

    enabled: bool = True
    track_sigmas: float = 1.0
    lateral_sigmas: float = 1.0
    friction_sigmas: float = 2.0
    max_margin_m: float = 0.6
    max_lateral_fraction: float = 0.6
    min_friction_factor: float = 0.6


@dataclass(frozen=True)
class Calibration:
    """Steering calibration between the model and the rack (:mod:`festgp.mpc.calibration`).

    ``mode``: ``off`` (send the model's angle), ``fixed`` (wheels = ``gain`` x sent +
    ``offset_deg``, as given) or ``online`` (estimated while driving by recursive least squares,
    from that prior with standard deviations ``prior_*_std``; applied after ``min_samples``).
    ``gain``/``offset_deg`` unset (None): the model's own steering map (a fitted vehicle's
    gain and offset; 1 and 0 on the nominal car), so the layer never undoes a fit.
    ``gp_mode``: the mode a controller with a GP uses instead of ``mode``. The GP's residual is
    taken on the angles sent, against the physics it corrects (:mod:`festgp.gp.data`). With that
    physics fitted to the same logs, the estimator starts from the steering map the pairs were
    corrected with, so ``online`` corrects only a change since the training laps (a rack knocked
    out of true); against a car whose map lacks the rack's error the GP holds part of it and
    ``online`` may count that part twice; ``off``: the GP alone.
    """

    mode: CalibrationMode = "online"
    gp_mode: CalibrationMode = "online"
    gain: float | None = None
    offset_deg: float | None = None
    estimate_gain: bool = False
    min_speed_mps: float = 6.0
    max_lateral_accel_mps2: float = 6.0
    steady_window_s: float = 0.25
    steady_tolerance_rad: float = 0.02
    forgetting: float = 0.999
    prior_gain_std: float = 0.05
    prior_offset_std_deg: float = 0.5
    yaw_rate_std_radps: float = 0.02
    min_samples: int = 15
    gain_min: float = 0.8
    gain_max: float = 1.25
    max_offset_deg: float = 2.0


def speed_limit_mps(config: MPCConfig, top_speed_mps: float) -> float:
    """The MPC's speed bound (m/s): ``constraints.speed_max_mps``, or the car's top speed."""
    return config.constraints.speed_max_mps or float(top_speed_mps)


@dataclass(frozen=True)
class MPCConfig:
    """One MPC set-up; ``model`` is ``dynamic`` (Pacejka) or ``linear`` (thesis 5.2.2)."""

    model: Model = "dynamic"
    rate_hz: float = 20.0
    horizon: Horizon = field(default_factory=Horizon)
    cost: Cost = field(default_factory=Cost)
    constraints: Constraints = field(default_factory=Constraints)
    reference: Reference = field(default_factory=Reference)
    solver: Solver = field(default_factory=Solver)
    delay: Delay = field(default_factory=Delay)
    mapping: Mapping = field(default_factory=Mapping)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    calibration: Calibration = field(default_factory=Calibration)
    source: str = ""

    def replace(self, **sections) -> MPCConfig:
        """Copy with fields of sections replaced: ``cfg.replace(delay={"mode": "none"})``.

        A replaced field outside its choices is an :class:`MPCConfigError` that blames the
        options (``<options>``), not the file the rest came from."""
        changes = {}
        for name, value in sections.items():
            current = getattr(self, name)
            if isinstance(value, dict):
                value = dataclasses.replace(current, **value)
            changes[name] = value
        out = dataclasses.replace(self, **changes)
        check_choices(out, OPTIONS, MPCConfigError)
        validate(out, Path(self.source or "<replace>"))
        return out


OPTIONS = Path("<options>")
"""What an error in the values given to :meth:`MPCConfig.replace` names as its source."""


def validate(cfg: MPCConfig, path: Path) -> None:
    """Raise :class:`MPCConfigError` for values outside their choices or impossible ones."""
    check_choices(cfg, path, MPCConfigError)
    h, c, s, d, ref = cfg.horizon, cfg.constraints, cfg.solver, cfg.delay, cfg.reference
    cal = cfg.calibration
    checks = {
        "rate_hz": cfg.rate_hz > 0,
        "horizon.steps": h.steps >= 2,
        "horizon.dt_s": h.dt_s > 0,
        "horizon.substeps": h.substeps >= 1,
        "constraints.accel_min_mps2": c.accel_min_mps2 < 0.0 < c.accel_max_mps2,
        "constraints.jerk_max_mps3": c.jerk_max_mps3 > 0,
        "constraints.lateral_max": c.lateral_max > 0,
        "constraints.friction_usage": 0 < c.friction_usage <= 1.5,
        "constraints.footprint_front_m": c.footprint_front_m >= 0,
        "constraints.footprint_half_width_m": c.footprint_half_width_m >= 0,
        "constraints.stop_decel_mps2": c.stop_decel_mps2 > 0,
        "constraints.speed_max_mps": c.speed_max_mps >= 0,
        "constraints.speed_over_target_mps": c.speed_over_target_mps >= 0,
        "reference.speed_caution": 0 < cfg.reference.speed_caution <= 1.2,
        "reference.grip_caution": 0 < cfg.reference.grip_caution <= 1.2,
        "reference.racing_line_margin_m": 0 <= ref.racing_line_margin_m < 10,
        "reference.racing_line_outside_margin_m": 0 <= ref.racing_line_outside_margin_m < 10,
        "solver.sqp_iterations": s.sqp_iterations >= 1 and s.first_iterations >= 1,
        "solver.osqp_max_iter": s.osqp_max_iter >= 1,
        "solver.piqp_max_iter": s.piqp_max_iter >= 1,
        "solver.piqp_eps_abs": s.piqp_eps_abs > 0,
        "solver.piqp_eps_rel": s.piqp_eps_rel >= 0,
        "solver.piqp_eps_gap": s.piqp_eps_gap > 0,
        "solver.piqp_preconditioner_iter": s.piqp_preconditioner_iter >= 0,
        "solver.step_regularization": s.step_regularization >= 0,
        "solver.time_budget_ms": s.time_budget_ms > 0,
        "solver.advanced_step_tolerance": s.advanced_step_tolerance >= 0,
        "solver.advanced_step_max_changes": s.advanced_step_max_changes >= 0,
        "solver.advanced_step_release_tolerance": s.advanced_step_release_tolerance >= 0,
        "solver.max_plan_slack": s.max_plan_slack > 0,
        "delay.actuation_s": d.actuation_s >= 0,
        "delay.actuator_time_constant_s": d.actuator_time_constant_s >= 0,
        "delay.command_index": 0 <= d.command_index < h.steps,
        "delay.prediction_dt_s": d.prediction_dt_s > 0,
        "mapping.horizon_m": cfg.mapping.horizon_m > 0,
        "mapping.target_speed_mps": cfg.mapping.target_speed_mps > 0,
        "uncertainty.track_sigmas": cfg.uncertainty.track_sigmas >= 0,
        "uncertainty.lateral_sigmas": cfg.uncertainty.lateral_sigmas >= 0,
        "uncertainty.friction_sigmas": cfg.uncertainty.friction_sigmas >= 0,
        "uncertainty.max_margin_m": cfg.uncertainty.max_margin_m >= 0,
        "uncertainty.max_lateral_fraction": 0 <= cfg.uncertainty.max_lateral_fraction < 1,
        "uncertainty.min_friction_factor": 0 < cfg.uncertainty.min_friction_factor <= 1,
        "calibration.gain": cal.gain_min > 0
        and (cal.gain is None or cal.gain_min <= cal.gain <= cal.gain_max),
        "calibration.offset_deg": cal.offset_deg is None
        or abs(cal.offset_deg) <= cal.max_offset_deg,
        "calibration.forgetting": 0 < cal.forgetting <= 1,
        "calibration.prior_gain_std": cal.prior_gain_std > 0,
        "calibration.prior_offset_std_deg": cal.prior_offset_std_deg > 0,
        "calibration.yaw_rate_std_radps": cal.yaw_rate_std_radps > 0,
        "calibration.steady_window_s": cal.steady_window_s > 0,
        "calibration.min_samples": cal.min_samples >= 0,
    }
    if s.feedback == "advanced-step" and not (s.prepare and s.qp_solver == "piqp"):
        raise MPCConfigError(
            path,
            "'advanced-step' needs qp_solver: piqp and prepare: true (or set feedback: qp)",
            "solver.feedback",
        )
    weights = dataclasses.asdict(cfg.cost)
    for key, value in weights.items():
        if isinstance(value, float):
            checks[f"cost.{key}"] = value >= 0
    for name, ok in checks.items():
        if not ok:
            raise MPCConfigError(path, "impossible value", name)


def load_mpc_config(path: str | Path = "default") -> MPCConfig:
    """Read an MPC YAML file (a bare name means ``data/mpc/<name>.yaml``)."""
    return load_config(MPCConfig, path, MPC_DIR, MPCConfigError, validate)
