"""The MPC as a :class:`festgp.control.base.Controller`: the modules of :mod:`festgp.mpc`
composed into one control step that never emits garbage.

One step (:meth:`MPCController.step`) is the pipeline
  estimate -> calibrated -> delay-predicted -> projected -> guess -> solve -> checked -> command:
  1. calibrated: the steering angles the estimate reports become the model's
     (:class:`festgp.mpc.calibration.SteeringOffsetEstimator`, which also takes its yaw rate);
     a non-finite or stale estimate is refused (:func:`festgp.mpc.fallbacks.estimate_fault`).
  2. delay-predicted: the plan's initial state (:func:`festgp.mpc.delay.initial_state`).
  3. projected: its progress s on the path, continuous over laps
     (:func:`festgp.mpc.progress.project_progress`).
  4. guess: the linearisation point (:mod:`festgp.mpc.warm_start`): the QP prepared after the
     previous command (:meth:`MPCController.prepare`), the previous plan shifted by one stage,
     or on the first step a plan along the path; a previous plan that left the model's range
     (:func:`festgp.mpc.fallbacks.plan_sane`) is dropped (``plan_reset``). Its stage parameters:
     the path (:mod:`festgp.mpc.reference`), the GP tightening (:mod:`festgp.mpc.uncertainty`)
     and the grip map (:mod:`festgp.mpc.grip`).
  5. solve: RTI on PIQP or OSQP, or IPOPT for the reference controller.
  6. checked: a failed or non-finite solve gets a fallback (:mod:`festgp.mpc.fallbacks`).
  7. command: the plan's command (:func:`festgp.mpc.delay.plan_command`), clipped to the input
     bounds, its steering rate as sent to the rack, finite by construction.
Every event is counted (:meth:`MPCController.statistics`; names in :mod:`festgp.mpc.status`).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from festgp.control.base import Command, StateEstimate
from festgp.control.speed import SpeedTarget
from festgp.mpc.calibration import SteeringOffsetEstimator
from festgp.mpc.config import MPCConfig, load_mpc_config
from festgp.mpc.delay import CommandBuffer, DelayPredictor, initial_state, plan_command
from festgp.mpc.fallbacks import FallbackPolicy, brake_command, estimate_fault, plan_sane
from festgp.mpc.learned import LearnedParams
from festgp.mpc.problem import (
    IA,
    IDD,
    IPSI,
    IS,
    IVX,
    IX,
    IY,
    NP,
    NW,
    NZ,
    OCP,
    PFRIC,
    PV,
)
from festgp.mpc.progress import project_progress
from festgp.mpc.reference import (
    controller_path,
    known_path_end,
    speed_target,
    stage_parameters,
    target_car,
    target_speeds,
)
from festgp.mpc.rti import RTIResult, RTISolver
from festgp.mpc.status import Event, Fallback
from festgp.mpc.uncertainty import make_propagator, road_mu_g, tighten_stages
from festgp.mpc.warm_start import path_plan, shift_plan, unwrap_to
from festgp.physics.ops import NUMPY
from festgp.physics.params import VehicleParams
from festgp.stats import percentiles
from festgp.track.geometry import Track


@dataclass(frozen=True)
class Linearisation:
    """A QP's linearisation point (``zbar``, ``wbar``, absolute frame), its stage parameters in
    the frame moved by ``shift``, the tightening info, and when prepared ahead the assembled QP
    and the plan it was prepared for."""

    zbar: np.ndarray
    wbar: np.ndarray
    pstage: np.ndarray
    shift: np.ndarray
    gp_info: dict
    qp: object = None
    plan: np.ndarray | None = None


class MPCController:
    """Nonlinear MPC controller (see the module docstring); ``backend`` is ``rti`` or ``ipopt``.

    ``config`` is an :class:`MPCConfig` or a YAML file/name; keyword ``sections`` override parts
    of it, e.g. ``MPCController(params, delay={"mode": "none"}, model="linear")``. ``gp`` (a
    :class:`festgp.gp.predictor.Predictor`) makes it the GP-MPC: physics + GP mean in the model and
    the delay prediction, limits tightened by the propagated variance unless
    ``uncertainty.enabled`` is false (:mod:`festgp.mpc.uncertainty`); :meth:`set_gp` swaps in an
    adapted GP of the same size without recompiling.
    """

    def __init__(
        self,
        params: VehicleParams,
        config: MPCConfig | str | None = None,
        *,
        backend: str = "rti",
        name: str | None = None,
        gp=None,
        **sections,
    ):
        cfg = config if isinstance(config, MPCConfig) else load_mpc_config(config or "default")
        if sections:
            cfg = cfg.replace(**sections)
        if gp is not None and cfg.calibration.mode != cfg.calibration.gp_mode:
            # a GP controller's calibration is calibration.gp_mode (festgp.mpc.config.Calibration)
            cfg = cfg.replace(calibration={"mode": cfg.calibration.gp_mode})
        self.config = cfg
        self.params = params
        self.gp = gp
        self.model_params = params if gp is None else LearnedParams(params, gp)
        self.rate_hz = float(cfg.rate_hz)
        self.ocp = OCP.build(cfg, self.model_params)
        # the plan moves on by one control period per step: a stage, or a part of one above
        # the stage rate (festgp.mpc.warm_start.shift_plan)
        period_stages = 1.0 / (self.rate_hz * self.ocp.dt)
        self.shift_fraction = 1.0 if period_stages > 1.0 - 1e-9 else period_stages
        if backend == "rti":
            self.solver = RTISolver(self.ocp, self.model_params)
        elif backend == "ipopt":
            if gp is not None:
                raise ValueError("the IPOPT reference is physics-only; use backend='rti' with a GP")
            from festgp.mpc.ipopt import IpoptSolver  # lazy: casadi, only for the reference

            self.solver = IpoptSolver(self.ocp, params)
        else:
            raise ValueError(f"unknown MPC backend {backend!r}; use 'rti' or 'ipopt'")
        self.solver_kind = backend
        suffix = "" if backend == "rti" else f"-{backend}"
        base = "mpc" if cfg.model == "dynamic" else "linear-mpc"
        if gp is not None:
            base = "gp-mpc" if cfg.uncertainty.enabled else "gp-mean-mpc"
        self.name = name or f"{base}{suffix}"
        self.tighten = gp is not None and cfg.uncertainty.enabled
        self.propagate = make_propagator(self.ocp) if self.tighten else None
        self.mu_g = road_mu_g(params) if self.tighten else None
        self.predictor = DelayPredictor(
            self.model_params,
            cfg.delay.prediction_dt_s,
            vehicle_argument=cfg.solver.vehicle_argument,
        )
        # the angle the rack is sent vs the model's (festgp.mpc.calibration)
        self.calibration = SteeringOffsetEstimator(
            params, cfg.calibration, cfg.delay.steering_delay_s
        )
        self._sent = 0.0  # the steering angle last sent (rad), as the estimate reports it
        self.buffer = CommandBuffer()
        self.fallbacks = FallbackPolicy(cfg.solver.max_shift_fallbacks)
        self.qss_car = target_car(params, cfg)  # festgp.mpc.reference
        self.track: Track | None = None
        self.path_note: str | None = None  # which path reset() gave the MPC, and why
        self.grip = None  # festgp.mpc.grip.GripMap, set by the online adapter
        self.speed: SpeedTarget | None = None
        self._reset_state()

    # ------------------------------------------------------------------ lifecycle
    def _reset_state(self) -> None:
        self.plan_z: np.ndarray | None = None  # absolute frame: X, Y world, s unwrapped
        self.plan_w: np.ndarray | None = None
        self._prepared: Linearisation | None = None
        self.s_abs: float | None = None  # progress of the last solved step
        self.a_prev = 0.0
        self.fallbacks.succeeded()
        self.events: Counter = Counter()
        self.qp_iterations: list[int] = []
        self.solve_ms: list[float] = []
        self.buffer.clear()
        self.solver.reset()

    def set_gp(self, gp) -> None:
        """Use an adapted GP from the next step on (same inducing-point count: no recompile)."""
        if self.gp is None:
            raise ValueError("set_gp needs a controller built with a GP")
        self.gp = gp
        self.model_params = LearnedParams(self.params, gp)
        self.predictor.params = self.model_params
        self._prepared = None  # assembled with the previous GP

    def reset(self, track: Track) -> None:
        """Use ``track`` (its whole centre line, or only what is seen when mapping). With
        ``reference.path: racing-line`` on a known track, the MPC follows that track's
        minimum-curvature line instead (``self.track`` is then the track re-centred on it)."""
        track, self.path_note = controller_path(track, self.config)
        self.track = track
        self.grip = None
        self.calibration.reset()  # every run starts from the configured calibration
        self.speed = self.speed_target()
        self._reset_state()
        self._warm_up()

    def speed_target(self, grip=None) -> SpeedTarget:
        """The target-speed profile of the current track, on the road of a grip map if given
        (:func:`festgp.mpc.reference.speed_target`)."""
        return speed_target(self.track, self.qss_car, self.config, self.ocp.v_max_mps, grip)

    def set_grip(self, grip, speed: SpeedTarget | None = None) -> None:
        """Use a grip map (:mod:`festgp.mpc.grip`) from the next step on: each stage's friction
        usage is scaled by its factor, and the target speed is ``speed`` (the profile
        :meth:`speed_target` gives for this map, computed off the control loop) or computed
        now. ``None`` goes back to the road the model assumes."""
        if self.track is None:
            raise ValueError("set_grip needs a track: call reset(track) first")
        self.grip = grip
        self.speed = speed if speed is not None else self.speed_target(grip)
        self._prepared = None  # assembled on the previous map

    def _warm_up(self) -> None:
        """Compile the jitted parts now, not in the first control step."""
        if self.solver_kind == "rti":
            n = self.ocp.n
            z, w = np.zeros((n + 1, NZ)), np.zeros((n, NW))
            p = np.zeros((n, NP))
            p[:, PFRIC] = 1.0
            jax_out = self.solver.assemble(z, w, p, z[0], 0.0, self.model_params)
            np.asarray(jax_out[0])
            if self.propagate is not None:
                np.asarray(self.propagate(z, w, self.model_params)[0])
        self.predictor.warm_up()
        self.calibration.warm_up()

    # ------------------------------------------------------------------ the plan's parts
    def _v_target(self, s_abs) -> np.ndarray:
        return target_speeds(self.speed, self.config, s_abs)

    def _initial_guess(self, x0: np.ndarray, s0: float, launch: bool = False):
        """A plan along the path from ``x0`` (:func:`festgp.mpc.warm_start.path_plan`)."""
        a_max = self.config.constraints.accel_max_mps2
        return path_plan(self.ocp, self.track, x0, s0, a_max, self._v_target, launch)

    def _plan_sane(self) -> bool:
        c = self.config
        return plan_sane(
            self.plan_z,
            self.plan_w,
            c.constraints.lateral_max,
            self.ocp.v_max_mps,
            c.solver.max_plan_slack,
        )

    def _drop_plan(self) -> None:
        """Forget the plan (the next solve starts from the path) and the solver's warm start."""
        self.plan_z = self.plan_w = None
        self.solver.reset()

    def _stage_setup(self, zbar, wbar, origin_xy, s_origin: float):
        """Path parameters of the plan's stages in the frame centred at ``origin_xy`` (progress
        counted from ``s_origin``), that frame's shift, and the GP tightening and grip map."""
        origin = np.array(origin_xy, dtype=float)
        horizon = self.config.mapping.horizon_m if self.config.mapping.enabled else None
        s_end = known_path_end(self.track, s_origin, horizon)
        pstage = stage_parameters(
            self.track,
            zbar[1:, IS],
            self._v_target(zbar[1:, IS]),
            origin_xy=origin,
            s_origin=s_origin,
            s_end_abs=s_end,
        )
        shift = np.zeros(NZ)
        shift[IX], shift[IY], shift[IS] = origin[0], origin[1], s_origin
        gp_info = {}
        if self.tighten:
            zrel = zbar - shift
            stds = self.propagate(zrel, wbar, self.model_params)
            c = self.config
            gp_info = tighten_stages(
                pstage, stds, zrel[1:, IVX], c.uncertainty, c.constraints.lateral_max, self.mu_g
            )
        if self.grip is not None:
            factor = self.grip.factor(zbar[1:, IS])
            pstage[:, PFRIC] *= factor
            gp_info["grip_factor_min"] = float(np.min(factor))
        return pstage, shift, gp_info

    def _linearise(self, zbar, wbar, origin_xy, s_origin: float) -> Linearisation:
        pstage, shift, gp_info = self._stage_setup(zbar, wbar, origin_xy, s_origin)
        return Linearisation(zbar, wbar, pstage, shift, gp_info)

    def prepare(self) -> None:
        """RTI preparation phase (Diehl, Bock and Schloeder 2005, sec. 4): linearise and assemble
        the next QP about the shifted plan now, after the command went out, so that the next
        :meth:`step` only inserts the new initial state and solves the QP. Everything but the
        x0 rows depends on the plan alone (the frame is centred on the plan's next state
        instead of the new estimate). Does nothing without a plan, for IPOPT, with
        ``solver.prepare: false``, or when the plan is to be started over."""
        self._prepared = None
        if (
            self.solver_kind != "rti"
            or not self.config.solver.prepare
            or self.plan_z is None
            or self.track is None
            or not self._plan_sane()
        ):
            return
        zbar, wbar = shift_plan(self.plan_z, self.plan_w, self.ocp.dt, self.shift_fraction)
        lin = self._linearise(zbar, wbar, zbar[0, :2], float(zbar[0, IS]))
        qp = self.solver.prepare(zbar - lin.shift, wbar, lin.pstage, self.a_prev, self.model_params)
        self._prepared = dataclasses.replace(lin, qp=qp, plan=self.plan_z)

    # ------------------------------------------------------------------ the step
    def step(self, est: StateEstimate) -> Command:
        """One control decision (finite and within bounds by construction)."""
        if self.track is None:
            raise RuntimeError("MPCController.reset(track) must be called before step()")
        self.events[Event.STEPS] += 1
        self._sent = est.delta_cmd_rad
        est = self.calibration.observe(est)  # from here on, steering angles are the model's
        fault = estimate_fault(est, self.config.delay.max_pose_age_s)
        if fault is not None:
            self.events[Event.REJECTED_INPUT] += 1
            return self._fallback(est, fault)
        x0, predicted_s = initial_state(est, self.config.delay, self.predictor, self.buffer)
        s0 = project_progress(self.track, x0[:2], self.s_abs)
        lin, first, x0 = self._guess(x0, s0)
        res = self._solve(lin, x0, s0, first)
        if not res.ok or not (np.all(np.isfinite(res.z)) and np.all(np.isfinite(res.w))):
            self.events[Event.failed(res.status)] += 1
            if first:
                self.plan_z, self.plan_w = lin.zbar, lin.wbar
            return self._fallback(est, res.status)
        self.events[Event.solved(res.status)] += 1
        self.fallbacks.succeeded()
        self.plan_z, self.plan_w = res.z + lin.shift, res.w
        self.s_abs = s0
        a, rate = plan_command(res.z, res.w, est.delta_cmd_rad, self.config.delay, self.rate_hz)
        return self._emit(est, a, rate, self._info(res, lin, s0, predicted_s))

    def _guess(self, x0: np.ndarray, s0: float) -> tuple[Linearisation, bool, np.ndarray]:
        """The linearisation point for the initial state ``x0`` at progress ``s0``: the prepared
        one if it was prepared for the current plan, else the shifted plan, else (first: True)
        a plan along the path. Returns it, ``first`` and ``x0`` with its heading unwrapped to
        the plan's."""
        prep, self._prepared = self._prepared, None
        if prep is not None and prep.plan is not self.plan_z:
            prep = None  # prepared for a plan that has been replaced since
        if prep is None and self.plan_z is not None and not self._plan_sane():
            self.events[Event.PLAN_RESET] += 1
            self._drop_plan()
        first = self.plan_z is None
        if prep is not None:
            zbar, wbar = prep.zbar, prep.wbar
            self.events[Event.PREPARED_STEPS] += 1
        elif first:
            zbar, wbar = self._initial_guess(x0, s0, launch=self.s_abs is None)
        else:
            zbar, wbar = shift_plan(self.plan_z, self.plan_w, self.ocp.dt, self.shift_fraction)
        if not first:
            x0 = x0.copy()
            x0[IPSI] = unwrap_to(x0[IPSI], zbar[0, IPSI])
            if self.shift_fraction >= 0.5:  # the duals move by whole stages only
                self.solver.shift_duals()  # once per shifted plan, prepared or not
        if prep is None:
            prep = self._linearise(zbar, wbar, x0[:2], s0)
        return prep, first, x0

    def _solve(self, lin: Linearisation, x0: np.ndarray, s0: float, first: bool) -> RTIResult:
        z0 = np.append(x0, s0)
        scfg = self.config.solver
        kwargs = {}
        if self.solver_kind == "rti":
            # The run's first solve (at rest, before the start) may iterate; a plan started over
            # while driving (reset or after braking) gets the normal real-time iteration.
            start = first and self.s_abs is None
            kwargs = {"iterations": scfg.first_iterations if start else scfg.sqp_iterations}
            if start:
                kwargs["budget_ms"] = scfg.first_time_budget_ms
            if lin.qp is not None:
                kwargs["prepared"] = lin.qp
        res: RTIResult = self.solver.solve(
            lin.zbar - lin.shift,
            lin.wbar,
            lin.pstage,
            z0 - lin.shift,
            self.a_prev,
            self.model_params,
            **kwargs,
        )
        self.qp_iterations.append(res.qp_iterations)
        self.solve_ms.append(res.solve_ms)
        if res.stats.get("advanced_step_rejected"):
            self.events[Event.ADVANCED_STEP_REJECTED] += 1
        return res

    def _info(self, res: RTIResult, lin: Linearisation, s0: float, predicted_s: float) -> dict:
        e_c = float(OCP.path_errors(res.z[1], lin.pstage[0], NUMPY)[0])
        return {
            "s_m": s0 % self.track.length if self.track.closed else s0,
            "e_lat_m": e_c,
            "v_target_mps": float(lin.pstage[0, PV]),
            "v_plan_end_mps": float(res.z[-1, IVX]),
            "qp_iterations": float(res.qp_iterations),
            "sqp_iterations": float(res.sqp_iterations),
            "solve_ms": float(res.solve_ms),
            "predicted_s": float(predicted_s),
            "slack_max": float(np.max(res.w[:, 3:])),
            **lin.gp_info,
        }

    def _fallback(self, est: StateEstimate, reason: str) -> Command:
        """The command of a failed step (:class:`festgp.mpc.fallbacks.FallbackPolicy`)."""
        kind = self.fallbacks.failed(self.plan_z is not None)
        self.events[Event(kind.value)] += 1
        if kind is Fallback.SHIFT:
            self.plan_z, self.plan_w = shift_plan(
                self.plan_z, self.plan_w, self.ocp.dt, self.shift_fraction
            )
            a, rate = self.plan_w[0, IA], self.plan_w[0, IDD]
        else:
            self._drop_plan()
            ch = self.params.chassis
            a, rate = brake_command(
                est,
                self.track,
                float(ch.lr_m),
                float(ch.wheelbase_m),
                self.rate_hz,
                self.config.solver.brake_decel_mps2,
            )
        return self._emit(est, a, rate, {"fault": reason, "fallback": kind.level})

    def _emit(self, est: StateEstimate, a: float, rate: float, info: dict) -> Command:
        """The command: ``a`` and ``rate`` within the input bounds (non-finite: braking, no
        steering change), the rate as sent to the rack (:meth:`SteeringOffsetEstimator.send`),
        and the command buffered for the delay prediction."""
        lo, hi = self.ocp.w_lower, self.ocp.w_upper
        smax = self.ocp.steer_max_rad
        brake = -self.config.solver.brake_decel_mps2
        a = float(np.clip(a, lo[IA], hi[IA])) if math.isfinite(a) else brake
        rate = float(np.clip(rate, lo[IDD], hi[IDD])) if math.isfinite(rate) else 0.0
        delta = est.delta_cmd_rad if math.isfinite(est.delta_cmd_rad) else 0.0
        delta_next = float(np.clip(delta + rate / self.rate_hz, -smax, smax))
        t = est.time_s
        if not math.isfinite(t):
            t = float(self.buffer.t[-1]) if len(self.buffer.t) else 0.0
        rate, delta_next = self.calibration.send(
            t, rate, delta_next, self._sent, self.rate_hz, smax, (lo[IDD], hi[IDD])
        )
        self.buffer.push(t, a, delta_next)
        self.a_prev = a
        return Command(a, rate, info)

    # ------------------------------------------------------------------ report
    def statistics(self) -> dict:
        """Solver and fallback counts for ``summary.json``."""
        return {
            "solver": self.solver_kind,
            "model": self.config.model,
            "cost": self.config.cost.kind,
            "delay_mode": self.config.delay.mode,
            "mapping": self.config.mapping.enabled,
            "path": self.path_note,
            "steering_calibration": self.calibration.statistics(),
            "events": {str(k): v for k, v in sorted(self.events.items())},
            "qp_iterations": percentiles(self.qp_iterations),
            "solve_ms": percentiles(self.solve_ms),
        }
