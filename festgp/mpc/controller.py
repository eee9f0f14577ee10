"""The MPC as a :class:`festgp.control.base.Controller`: estimate -> delay compensation -> path ->
solve -> command, with fallbacks that never emit garbage.

One step:
  1. Reject a non-finite or stale estimate (pose older than ``delay.max_pose_age_s``).
  2. Initial state: ``predict`` integrates from the pose time to ``time + actuation`` with the
     commands sent (:mod:`festgp.mpc.delay`); ``nth-command`` and ``none`` take the estimate as it
     is (the thesis's work-around then applies the plan's command ``command_index``).
  3. Progress s of that state on the track (continuous over laps); the previous plan shifted by
     one stage is the linearisation point (first step: the centre line at the current speed,
     solved with ``first_iterations`` SQP iterations). A previous plan that left the model's
     range (:meth:`MPCController._plan_sane`) is dropped for the centre line (``plan_reset``).
  4. Path parameters at the plan's s (known track, or only ``mapping.horizon_m`` ahead).
  5. Solve (RTI on PIQP or OSQP, or IPOPT for the reference controller).
  6. On failure (QP failed, infeasible, over its time budget, non-finite): the shifted previous
     plan's first command, at most ``solver.max_shift_fallbacks`` times in a row; after that, or
     without a plan, controlled braking in lane (``brake_decel_mps2``, pure-pursuit steering on
     the centre line). Every event is counted (:meth:`MPCController.statistics`).
Commands are clipped to the input bounds and checked finite before they leave.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import numpy as np

from festgp.control.base import Command, StateEstimate
from festgp.control.baselines import lookahead_point, pure_pursuit_curvature, to_car_frame
from festgp.control.speed import SpeedTarget
from festgp.mpc.calibration import SteeringCalibration
from festgp.mpc.config import MPCConfig, load_mpc_config
from festgp.mpc.delay import CommandBuffer, DelayPredictor
from festgp.mpc.learned import LearnedParams
from festgp.mpc.problem import (
    IA,
    IDD,
    IDELTA,
    IPSI,
    IR,
    IS,
    IVS,
    IVX,
    IVY,
    IX,
    IY,
    NP,
    NW,
    NZ,
    OCP,
    PFRIC,
    PLATRED,
    PMARGIN,
    PV,
)
from festgp.mpc.reference import controller_path, known_path_end, stage_parameters, target_car
from festgp.mpc.rti import RTIResult, RTISolver
from festgp.mpc.uncertainty import make_propagator, road_mu_g, tightening
from festgp.physics.ops import NUMPY
from festgp.physics.params import VehicleParams
from festgp.stats import percentiles
from festgp.track.geometry import Track

TWO_PI = 2.0 * math.pi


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
        if gp is not None and cfg.calibration.mode != "off":
            # the GP was trained on the angles sent: it holds the calibration error already
            cfg = cfg.replace(calibration={"mode": "off"})
        self.config = cfg
        self.params = params
        self.gp = gp
        self.model_params = params if gp is None else LearnedParams(params, gp)
        self.rate_hz = float(cfg.rate_hz)
        self.ocp = OCP.build(cfg, self.model_params)
        if backend == "rti":
            self.solver = RTISolver(self.ocp, self.model_params)
        elif backend == "ipopt":
            if gp is not None:
                raise ValueError("the IPOPT reference is physics-only; use backend='rti' with a GP")
            from festgp.mpc.ipopt import IpoptSolver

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
        self.predictor = DelayPredictor(self.model_params, cfg.delay.prediction_dt_s)
        # the angle the rack is sent vs the model's (festgp.mpc.calibration)
        self.calibration = SteeringCalibration(params, cfg.calibration, cfg.delay.steering_delay_s)
        self._sent = 0.0  # the steering angle last sent (rad), as the estimate reports it
        self.buffer = CommandBuffer()
        self.qss_car = target_car(params, cfg)  # festgp.mpc.reference
        self.track: Track | None = None
        self.path_note: str | None = None  # which path reset() gave the MPC, and why
        self.grip = None  # festgp.mpc.grip.GripMap, set by the online adapter
        self._reset_state()

    # ------------------------------------------------------------------ lifecycle
    def _reset_state(self) -> None:
        self.plan_z: np.ndarray | None = None  # absolute frame: X, Y world, s unwrapped
        self.plan_w: np.ndarray | None = None
        self._prepared: dict | None = None
        self.s_abs: float | None = None
        self.a_prev = 0.0
        self.fail_streak = 0
        self.events: Counter = Counter()
        self.qp_iterations: list[int] = []
        self.solve_ms: list[float] = []
        self.buffer.clear()
        if hasattr(self.solver, "reset"):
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
        (:class:`festgp.mpc.grip.GripMap`: mu scaled by its factor along the track)."""
        mu_scale = None if grip is None else grip.factor(self.track.s)
        return SpeedTarget.build(
            self.track,
            self.qss_car,
            caution=self.config.reference.speed_caution,
            v_max_mps=self.ocp.v_max_mps,
            mu_scale=mu_scale,
        )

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

    # ------------------------------------------------------------------ helpers
    def _project(self, xy) -> float:
        """Continuous (unwrapped over laps) arc length of ``xy``."""
        track = self.track
        guess = None if self.s_abs is None else self.s_abs % track.length
        s, _, _ = track.project(xy, s_guess=guess)
        if self.s_abs is None or not track.closed:
            return float(s)
        return float(s + track.length * round((self.s_abs - s) / track.length))

    def _initial_guess(self, x0: np.ndarray, s0: float, launch: bool = False):
        """A plan along the centre line at the car's speed (at least 1 m/s). ``launch`` (the
        run's first plan): at the speeds the car can reach instead, from its speed at
        ``accel_max`` up to the target speed; a plan at 1 m/s stays metres short of where a
        launching car will be, and the QP linearised there left the track in its tail. A plan
        started over while driving keeps the car's speed: a sliding car (FSG friction patch)
        given the target's speeds left the track."""
        n, dt = self.ocp.n, self.ocp.dt
        a_max = self.config.constraints.accel_max_mps2
        v = np.full(n + 1, max(float(x0[IVX]), 1.0))
        s = s0 + dt * np.arange(n + 1) * v[0]
        if launch:  # the run's first plan only: 40 scalar steps
            for k in range(n):
                s[k + 1] = s[k] + dt * v[k]
                v_tgt = float(self._v_target(np.array([s[k + 1]]))[0])
                v[k + 1] = max(min(v[k] + a_max * dt, v_tgt), 1.0)
        if not self.track.closed:
            s = np.minimum(s, self.track.length)
        smp = self.track.interpolate(s)
        z = np.zeros((n + 1, NZ))
        z[:, IX : IY + 1] = np.asarray(smp.xy).reshape(-1, 2)
        z[:, IPSI] = np.asarray(smp.psi) + TWO_PI * round((x0[IPSI] - smp.psi[0]) / TWO_PI)
        z[:, IVX] = v
        z[:, IDELTA] = x0[IDELTA]
        z[:, IS] = s
        z[0, :7] = x0
        w = np.zeros((n, NW))
        w[:, IVS] = v[:-1]
        w[:, IA] = np.clip(np.diff(v) / dt, self.ocp.w_lower[IA], self.ocp.w_upper[IA])
        return z, w

    def _shifted(self):
        """Previous plan shifted by one stage; the new last stage extrapolated."""
        z, w, dt = self.plan_z, self.plan_w, self.ocp.dt
        zs = np.vstack([z[1:], z[-1:]])
        last = zs[-1]
        c, s = math.cos(last[IPSI]), math.sin(last[IPSI])
        last[IX] += dt * (last[IVX] * c - last[IVY] * s)
        last[IY] += dt * (last[IVX] * s + last[IVY] * c)
        last[IPSI] += dt * last[IR]
        last[IS] += dt * w[-1, IVS]
        ws = np.vstack([w[1:], w[-1:]])
        return zs, ws

    def _reset_plan(self) -> None:
        """Drop a plan that diverged (its tail beyond the model's range, e.g. v_y of 12 m/s after
        braking into the kinematic blend): it linearises the next QP into nonsense (the launch
        QPs on FSG then stayed infeasible for several steps). The next solve starts from the
        centre line."""
        self.events["plan_reset"] += 1
        self.plan_z = self.plan_w = None
        if hasattr(self.solver, "reset"):
            self.solver.reset()

    def _stage_setup(self, zbar, wbar, origin_xy, s_origin: float):
        """Path parameters of the plan's stages in the frame centred at ``origin_xy`` (progress
        counted from ``s_origin``), that frame's shift, and the GP tightening (GP-MPC)."""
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
        gp_info = self._tighten(zbar - shift, wbar, pstage) if self.tighten else {}
        if self.grip is not None:
            factor = self.grip.factor(zbar[1:, IS])
            pstage[:, PFRIC] *= factor
            gp_info["grip_factor_min"] = float(np.min(factor))
        return pstage, shift, gp_info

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
        zbar, wbar = self._shifted()
        pstage, shift, gp_info = self._stage_setup(zbar, wbar, zbar[0, :2], float(zbar[0, IS]))
        qp = self.solver.prepare(zbar - shift, wbar, pstage, self.a_prev, self.model_params)
        self._prepared = {
            "plan": self.plan_z,
            "zbar": zbar,
            "wbar": wbar,
            "pstage": pstage,
            "shift": shift,
            "gp_info": gp_info,
            "qp": qp,
        }

    def _plan_sane(self) -> bool:
        """The previous plan stays inside the model's range: |v_y| <= 3 x the lateral limit,
        0 <= v_x <= 1.2 v_max, slacks <= ``solver.max_plan_slack``."""
        z, w, c = self.plan_z, self.plan_w, self.config
        vy_ok = np.max(np.abs(z[:, IVY])) <= 3.0 * c.constraints.lateral_max
        vx_ok = np.min(z[:, IVX]) >= -0.5 and np.max(z[:, IVX]) <= 1.2 * self.ocp.v_max_mps
        return bool(vy_ok and vx_ok and np.max(w[:, 3:]) <= c.solver.max_plan_slack)

    def _v_target(self, s_abs) -> np.ndarray:
        if self.config.mapping.enabled:
            return np.full(len(s_abs), self.config.mapping.target_speed_mps)
        return self.speed.profile(s_abs)

    # ------------------------------------------------------------------ fallbacks
    def _brake(self, est: StateEstimate, reason: str) -> Command:
        self.events["fallback_brake"] += 1
        self.plan_z = self.plan_w = None
        if hasattr(self.solver, "reset"):
            self.solver.reset()
        a = -self.config.solver.brake_decel_mps2
        rate = 0.0
        vals = (est.x_m, est.y_m, est.yaw_rad, est.vx_mps, est.delta_cmd_rad)
        if all(math.isfinite(float(v)) for v in vals):
            lr = float(self.params.chassis.lr_m)
            yaw = est.yaw_rad
            rear = np.array([est.x_m - lr * math.cos(yaw), est.y_m - lr * math.sin(yaw)])
            s, _, _ = self.track.project(rear)
            target, _ = lookahead_point(self.track, rear, s, 3.0 + 0.3 * max(est.vx_mps, 0.0))
            k = pure_pursuit_curvature(to_car_frame(target, rear, est.yaw_rad))
            delta = math.atan(k * float(self.params.chassis.wheelbase_m))
            rate = (delta - est.delta_cmd_rad) * self.rate_hz
        if est.vx_mps is not None and math.isfinite(est.vx_mps) and est.vx_mps <= 0.1:
            a = 0.0
        return self._emit(est, a, rate, {"fault": reason, "fallback": 2.0})

    def _shift_fallback(self, est: StateEstimate, reason: str) -> Command:
        self.fail_streak += 1
        if self.plan_z is None or self.fail_streak > self.config.solver.max_shift_fallbacks:
            return self._brake(est, reason)
        self.events["fallback_shift"] += 1
        self.plan_z, self.plan_w = self._shifted()
        w = self.plan_w[0]
        return self._emit(est, w[IA], w[IDD], {"fault": reason, "fallback": 1.0})

    def _emit(self, est: StateEstimate, a: float, rate: float, info: dict) -> Command:
        lo, hi = self.ocp.w_lower, self.ocp.w_upper
        brake = -self.config.solver.brake_decel_mps2
        a = float(np.clip(a, lo[IA], hi[IA])) if math.isfinite(a) else brake
        rate = float(np.clip(rate, lo[IDD], hi[IDD])) if math.isfinite(rate) else 0.0
        delta = est.delta_cmd_rad if math.isfinite(est.delta_cmd_rad) else 0.0
        delta_next = float(
            np.clip(delta + rate / self.rate_hz, -self.ocp.steer_max_rad, self.ocp.steer_max_rad)
        )
        t = est.time_s
        if not math.isfinite(t):
            t = float(self.buffer.t[-1]) if len(self.buffer.t) else 0.0
        cal = self.calibration
        if cal.cfg.mode != "off":  # send the rate that turns the wheels as the model's angle
            sent = self._sent if math.isfinite(self._sent) else 0.0
            dmax = self.ocp.steer_max_rad
            rate = (float(np.clip(cal.to_sent(delta_next), -dmax, dmax)) - sent) * self.rate_hz
            rate = float(np.clip(rate, lo[IDD], hi[IDD]))
            sent_next = sent + rate / self.rate_hz
            cal.record(t, sent_next)
            delta_next = cal.to_model(sent_next)
        self.buffer.push(t, a, delta_next)
        self.a_prev = a
        return Command(a, rate, info)

    # ------------------------------------------------------------------ the step
    def step(self, est: StateEstimate) -> Command:
        """One control decision (finite and within bounds by construction)."""
        if self.track is None:
            raise RuntimeError("MPCController.reset(track) must be called before step()")
        self.events["steps"] += 1
        # From here on, steering angles are the model's: the calibration maps the angle sent.
        self._sent = est.delta_cmd_rad
        if self.calibration.cfg.mode != "off":
            if est.yaw_rate_fresh:
                self.calibration.update(est.time_s, est.vx_mps, est.yaw_rate_radps)
            est = dataclasses.replace(
                est, delta_cmd_rad=self.calibration.to_model(est.delta_cmd_rad)
            )
        x_est = est.as_array()
        fresh = math.isfinite(est.time_s) and math.isfinite(est.pose_time_s)
        if not (np.all(np.isfinite(x_est)) and fresh):
            self.events["rejected_input"] += 1
            return self._shift_fallback(est, "non-finite state estimate")
        age = est.time_s - est.pose_time_s
        if age > self.config.delay.max_pose_age_s or age < -1e-6:
            self.events["rejected_input"] += 1
            return self._shift_fallback(est, f"stale pose ({age * 1e3:.0f} ms old)")
        if len(self.buffer.t) == 0:
            self.buffer.clear(est.delta_cmd_rad)
        dcfg = self.config.delay
        x0 = x_est.copy()
        predicted_s = 0.0
        if dcfg.mode == "predict":
            now = {}  # measured at time_s: taken there, not predicted from the pose
            if dcfg.fresh_velocities:
                if est.vx_fresh:
                    now[IVX] = est.vx_mps
                if est.yaw_rate_fresh:
                    now[IR] = est.yaw_rate_radps
            x0, predicted_s = self.predictor.predict(
                x_est, est.pose_time_s, est.time_s, dcfg.steering_delay_s, self.buffer, now
            )
            x0[IDELTA] = est.delta_cmd_rad
        s0 = self._project(x0[:2])
        prep, self._prepared = self._prepared, None
        if prep is not None and prep["plan"] is not self.plan_z:
            prep = None  # prepared for a plan that has been replaced since
        if prep is None and self.plan_z is not None and not self._plan_sane():
            self._reset_plan()
        first = self.plan_z is None
        if prep is not None:
            zbar, wbar, pstage, shift = prep["zbar"], prep["wbar"], prep["pstage"], prep["shift"]
            gp_info = prep["gp_info"]
            self.events["prepared_steps"] += 1
        elif first:
            zbar, wbar = self._initial_guess(x0, s0, launch=self.s_abs is None)
        else:
            zbar, wbar = self._shifted()
        if not first:
            x0[IPSI] += TWO_PI * round((zbar[0, IPSI] - x0[IPSI]) / TWO_PI)
            if hasattr(self.solver, "shift_duals"):  # once per shifted plan, prepared or not
                self.solver.shift_duals()
        if prep is None:
            pstage, shift, gp_info = self._stage_setup(zbar, wbar, x0[:2], s0)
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
            if prep is not None:
                kwargs["prepared"] = prep["qp"]
        res: RTIResult = self.solver.solve(
            zbar - shift, wbar, pstage, z0 - shift, self.a_prev, self.model_params, **kwargs
        )
        self.qp_iterations.append(res.qp_iterations)
        self.solve_ms.append(res.solve_ms)
        if res.stats.get("advanced_step_rejected"):
            self.events["advanced step rejected (QP solved)"] += 1
        if not res.ok or not (np.all(np.isfinite(res.z)) and np.all(np.isfinite(res.w))):
            self.events[f"failed: {res.status}"] += 1
            if first:
                self.plan_z, self.plan_w = zbar, wbar
            return self._shift_fallback(est, res.status)
        self.events[f"status: {res.status}"] += 1
        self.fail_streak = 0
        self.plan_z, self.plan_w = res.z + shift, res.w
        self.s_abs = s0
        k = dcfg.command_index if dcfg.mode == "nth-command" else 0
        a = float(res.w[k, IA])
        if dcfg.mode == "nth-command":
            rate = (float(res.z[k + 1, IDELTA]) - est.delta_cmd_rad) * self.rate_hz
        else:
            rate = float(res.w[k, IDD])
        e_c = float(OCP.path_errors(res.z[1], pstage[0], NUMPY)[0])
        info = {
            "s_m": s0 % self.track.length if self.track.closed else s0,
            "e_lat_m": e_c,
            "v_target_mps": float(pstage[0, PV]),
            "v_plan_end_mps": float(res.z[-1, IVX]),
            "qp_iterations": float(res.qp_iterations),
            "sqp_iterations": float(res.sqp_iterations),
            "solve_ms": float(res.solve_ms),
            "predicted_s": float(predicted_s),
            "slack_max": float(np.max(res.w[:, 3:])),
            **gp_info,
        }
        return self._emit(est, a, rate, info)

    def _tighten(self, zbar, wbar, pstage) -> dict:
        """Fill the tightening columns of ``pstage`` from the GP variance along the plan."""
        std_ec, std_vy, std_r = self.propagate(zbar, wbar, self.model_params)
        margin, lat, fric = tightening(
            std_ec,
            std_vy,
            std_r,
            zbar[1:, IVX],
            self.config.uncertainty,
            self.config.constraints.lateral_max,
            self.mu_g,
        )
        pstage[:, PMARGIN], pstage[:, PLATRED], pstage[:, PFRIC] = margin, lat, fric
        return {
            "gp_std_ec_m": float(np.max(std_ec)),
            "gp_std_vy_mps": float(np.max(std_vy)),
            "gp_std_r_radps": float(np.max(std_r)),
            "gp_friction_factor_min": float(np.min(fric)),
        }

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
            "events": dict(sorted(self.events.items())),
            "qp_iterations": percentiles(self.qp_iterations),
            "solve_ms": percentiles(self.solve_ms),
        }
