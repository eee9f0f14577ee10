"""Online adaptation of the GP-MPC's residual GP on the car.

:class:`OnlineAdapter` wraps a GP-MPC (:class:`festgp.mpc.controller.MPCController` built with a
GP) and is itself a :class:`festgp.control.base.Controller`. It keeps the bounded dictionary of
recent informative points of Kabzan et al. ("Learning-based model predictive control for
autonomous racing", RA-L 2019; :mod:`festgp.gp.online`: added on high variance or error,
forgetting, outlier rejection) and refits the GP from it with the hyperparameters fixed.

Per control step (on the critical path, only bookkeeping, no JAX call):

1. the estimate's v_x, r and measured steering (and, after the controller's step, the commanded
   acceleration) go into a short history at the step time;
2. when a new pose arrived (``pose_time_s`` changed), one training pair is formed over the pose
   interval T0 -> T1 exactly as :func:`festgp.gp.data.pairs_from_logs` forms it from a log: state
   (0, 0, 0, v_x, v_y, r, delta) at each pose stamp (v_y from the pose, v_x, r and the measured
   steering ``delta_meas_rad`` held from the latest step at or before the stamp), input
   (a(T0), (delta(T1) - delta(T0)) / dt), dt = T1 - T0. Pairs slower than ``min_speed_mps``
   (the kinematic blend), across a gap (dt > ``max_gap_factor`` x the median pose interval),
   non-finite or without history are skipped and counted; the rest are queued;
3. every ``update_period_s`` (controller time) a job takes the queue: targets = the one-step
   residual of the *physics* model (``controller.params``,
   :func:`festgp.gp.features.one_step_residuals`, padded batches: one compiled shape), then
   :func:`festgp.gp.online.observe` (scored with the GP in use) and
   :func:`festgp.gp.online.update`; the same pairs, at the arc length of their pose, go into the
   grip map (:mod:`festgp.mpc.grip`, ``grip.enabled``; not on a mapping lap), and the target-speed
   profile on the new map is computed in the job too. With ``background=True`` the job runs on
   one worker thread (``ThreadPoolExecutor(max_workers=1)``); a later step that finds it done
   swaps the new GP in with ``controller.set_gp`` (no recompilation) and the map with
   ``controller.set_grip``. A step never waits for a job, at most one job
   runs at a time, and a job that raises is counted and leaves the GP in use unchanged.
   ``background=False`` runs the job inside the step (deterministic; for tests and replays).

The dictionary is seeded from the GP's training pairs (``seed``) or, without them, from
pseudo-observations (the GP's mean at its inducing inputs), since :func:`update` rebuilds the GP
from the dictionary alone.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from festgp.control.base import Command, StateEstimate
from festgp.gp.features import one_step_residuals
from festgp.gp.online import Dictionary, OnlineConfig, observe, seed_dictionary, update
from festgp.gp.predictor import Predictor, predict
from festgp.mpc.grip import GripMap, GripMapConfig
from festgp.mpc.uncertainty import road_mu_g
from festgp.physics.dynamic import IVY
from festgp.stats import percentiles

SKIP_REASONS = ("slow", "gap", "nonfinite", "no_history", "nonfinite_target")
"""Why a pose interval gave no observed pair (counted per reason)."""


@dataclass(frozen=True)
class AdaptConfig:
    """Online-adaptation settings (SI units); ``online`` holds the dictionary's thresholds."""

    update_period_s: float = 1.0
    background: bool = True
    min_speed_mps: float = 4.0
    max_gap_factor: float = 1.5
    history_s: float = 2.0
    batch: int = 32
    n_seed: int | None = None
    record: bool = False
    online: OnlineConfig = field(default_factory=OnlineConfig)
    grip: GripMapConfig = field(default_factory=GripMapConfig)

    def __post_init__(self):
        if isinstance(self.online, dict):
            object.__setattr__(self, "online", OnlineConfig(**self.online))
        if isinstance(self.grip, dict):
            object.__setattr__(self, "grip", GripMapConfig(**self.grip))
        if self.update_period_s <= 0 or self.batch < 1 or self.history_s <= 0:
            raise ValueError("AdaptConfig needs update_period_s > 0, batch >= 1, history_s > 0")


@dataclass
class _JobResult:
    dictionary: Dictionary
    predictor: Predictor | None
    skipped_nonfinite: int = 0
    observe_ms: float = 0.0
    update_ms: float | None = None
    error: str | None = None
    recorded: tuple | None = None
    grip: GripMap | None = None
    speed: object | None = None  # the target-speed profile on the new grip map
    grip_ms: float | None = None
    grip_error: str | None = None


@dataclass
class _Step:
    """One history row at a control step: time (s), v_x (m/s), r (rad/s), delta (rad), a."""

    t: float
    vx: float
    r: float
    delta: float
    a: float = math.nan


class OnlineAdapter:
    """A GP-MPC whose GP adapts online (see the module docstring); a Controller itself.

    ``controller``: an MPCController with a GP. ``seed``: the GP's training pairs (features
    (N, D), targets (N, P), physical units) to seed the dictionary. ``update_fn`` replaces
    :func:`festgp.gp.online.update` (tests inject slow or failing ones).
    """

    def __init__(
        self,
        controller,
        config: AdaptConfig | None = None,
        *,
        seed: tuple | None = None,
        name: str | None = None,
        update_fn: Callable[[Dictionary, Predictor], Predictor] = update,
        **overrides,
    ):
        if getattr(controller, "gp", None) is None:
            raise ValueError("OnlineAdapter needs a GP-MPC (an MPCController built with gp=...)")
        cfg = AdaptConfig() if config is None else config
        if overrides:
            cfg = dataclasses.replace(cfg, **overrides)
        self.config = cfg
        self.controller = controller
        self.initial_gp: Predictor = controller.gp
        self.seed = seed
        self.update_fn = update_fn
        self.name = name or f"{controller.name}-online"
        self.rate_hz = float(controller.rate_hz)
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        self._active_jobs = 0
        self.max_concurrent_jobs = 0
        self.dictionary = self._seeded()
        self._clear()

    # ------------------------------------------------------------------ lifecycle
    def _seeded(self) -> Dictionary:
        pred, cfg = self.initial_gp, self.config
        if self.seed is not None:
            x, y = self.seed
        else:  # pseudo-observations: the GP's mean at its inducing inputs
            nm = pred.norm
            z = np.asarray(pred.params.inducing).reshape(-1, pred.params.inducing.shape[-1])
            x = z * np.asarray(nm.x_std) + np.asarray(nm.x_mean)
            y = np.asarray(predict(pred, x)[0])
        return seed_dictionary(pred, x, y, cfg.online, cfg.n_seed)

    def _clear(self) -> None:
        self.gp: Predictor = self.initial_gp
        self._history: deque[_Step] = deque(
            maxlen=math.ceil(self.config.history_s * self.rate_hz) + 2
        )
        self._last_pose_t: float | None = None
        self._prev_fresh: tuple | None = None  # (stamp s, v_y m/s, arc length m or nan)
        self._s_guess: float | None = None
        self._intervals: deque[float] = deque(maxlen=21)
        self._queue: list[tuple] = []
        self._future: Future | None = None
        self._submitted_at: float | None = None
        self._next_update_t: float | None = None
        self.counts: Counter = Counter({k: 0 for k in ("intervals", "queued", *SKIP_REASONS)})
        keys = ("started", "done", "failed", "unchanged", "grip_updates", "grip_failed")
        self.updates: Counter = Counter({k: 0 for k in keys})
        self.last_error: str | None = None
        self.update_ms: list[float] = []
        self.observe_ms: list[float] = []
        self.grip_ms: list[float] = []
        self.job_ms: list[float] = []
        self.apply_delay_s: list[float] = []
        self.overhead_ms: list[float] = []
        self.pairs: dict[str, list] = {"t": [], "x": [], "y": []}
        self.grip: GripMap | None = None
        self.gp_history: list[tuple[float, Predictor]] = [(-math.inf, self.initial_gp)]

    def reset(self, track) -> None:
        """Start a run: the initial GP and a freshly seeded dictionary; compile everything the
        jobs use (the residual flow, observe's scoring, update) now, not during the run."""
        self._drain()
        if self.controller.gp is not self.initial_gp:
            self.controller.set_gp(self.initial_gp)
        self.controller.reset(track)
        self.dictionary = self._seeded()
        self._clear()
        cfg = self.config.grip
        mapping = getattr(getattr(self.controller, "config", None), "mapping", None)
        mapping_lap = getattr(mapping, "enabled", False)  # the track grows: no fixed bins
        if cfg.enabled and hasattr(self.controller, "set_grip") and not mapping_lap:
            path = self.controller.track  # the path the controller follows (a racing line?)
            self.grip = GripMap(path.length, path.closed, road_mu_g(self.controller.params), cfg)
            self.controller.set_grip(self.grip.copy(), self.controller.speed)
        self._warm_up()

    def _warm_up(self) -> None:
        x = np.zeros((1, 7))
        x[0, 3] = 10.0
        self._residuals(x, np.zeros((1, 2)), x.copy(), np.array([0.1]))
        f = self.initial_gp.features.from_state(x, np.zeros((1, 2)))
        y = np.zeros((1, self.initial_gp.n_outputs))  # one target per GP output
        if self.grip is not None:
            self._grip_innovations(np.asarray(f), y)
        observe(self.dictionary, self.initial_gp, np.asarray(f), y)
        if self.dictionary.size:
            update(self.dictionary, self.initial_gp)

    def wait(self, timeout_s: float | None = None) -> None:
        """Wait (off the control loop) for a running job and take its result now."""
        if self._future is not None:
            self._apply(self._future.result(timeout_s), math.inf)
            self._future = None

    def flush(self) -> None:
        """:meth:`wait`, then process what is queued (inline): e.g. at the end of a run, so
        that :meth:`statistics` and :meth:`recorded_pairs` cover every pair."""
        self.wait()
        if self._queue:
            batch, self._queue = self._queue, []
            self.updates["started"] += 1
            self._submitted_at = None
            self._apply(self._job(self.dictionary, self.gp, batch, self._grip_copy()), math.inf)

    def close(self) -> None:
        """Wait for a running job and stop the worker thread."""
        self._drain()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _drain(self) -> None:
        """Wait for a running job and drop its result."""
        if self._future is not None:
            self._future.result()
            self._future = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ the step
    def prepare(self) -> None:
        """Nothing: the wrapped GP-MPC assembles its QP in :meth:`step`, with the GP that step
        may just have swapped in (``set_gp`` discards a preparation)."""

    def step(self, est: StateEstimate) -> Command:
        """Bookkeeping (poll the job, history, one pair per new pose, start a job when due)
        around the GP-MPC's step; never waits for a background job."""
        t_start = time.perf_counter()
        job_s = 0.0
        if self._future is not None and self._future.done():
            self._apply(self._future.result(), est.time_s)
            self._future = None
        row = _Step(est.time_s, est.vx_mps, est.yaw_rate_radps, est.delta_meas_rad)
        self._history.append(row)
        pt = est.pose_time_s
        if math.isfinite(pt) and pt != self._last_pose_t:
            self._last_pose_t = pt
            self._on_pose(pt, est.vy_mps, self._arc_length(est))
        if self._next_update_t is None and math.isfinite(est.time_s):
            self._next_update_t = est.time_s + self.config.update_period_s
        due = self._next_update_t is not None and est.time_s >= self._next_update_t
        if due and self._queue and self._future is None:
            self._next_update_t = est.time_s + self.config.update_period_s
            job_s = self._start_job(est.time_s)
        t_ctrl = time.perf_counter()
        cmd = self.controller.step(est)
        t_back = time.perf_counter()
        row.a = float(cmd.accel_mps2)
        t_end = time.perf_counter()
        self.overhead_ms.append(((t_ctrl - t_start) - job_s + (t_end - t_back)) * 1e3)
        return cmd

    def _at(self, stamp: float) -> _Step | None:
        """The latest history row at or before ``stamp`` (within one control period)."""
        for row in reversed(self._history):
            if row.t <= stamp + 1e-6:
                return row if stamp - row.t <= 1.0 / self.rate_hz + 1e-6 else None
        return None

    def _arc_length(self, est: StateEstimate) -> float:
        """Arc length (m) of the pose for the grip map (nan without a map or pose)."""
        track = None if self.grip is None else self.controller.track
        if track is None:
            return math.nan
        if not (math.isfinite(est.x_m) and math.isfinite(est.y_m)):
            return math.nan
        s, _, _ = track.project(np.array([est.x_m, est.y_m]), s_guess=self._s_guess)
        self._s_guess = s
        return s

    def _on_pose(self, t1: float, vy1: float, s1: float = math.nan) -> None:
        prev, self._prev_fresh = self._prev_fresh, (t1, vy1, s1)
        if prev is None:
            return
        t0, vy0, s0 = prev
        dt = t1 - t0
        self.counts["intervals"] += 1
        if dt > 0:
            self._intervals.append(dt)
        nominal = float(np.median(self._intervals)) if self._intervals else dt
        r0, r1 = self._at(t0), self._at(t1)
        if r0 is None or r1 is None:
            self.counts["no_history"] += 1
            return
        vals = (dt, r0.vx, vy0, r0.r, r0.delta, r0.a, r1.vx, vy1, r1.r, r1.delta)
        if not all(math.isfinite(v) for v in vals):
            self.counts["nonfinite"] += 1
            return
        if not 0.0 < dt <= self.config.max_gap_factor * nominal:
            self.counts["gap"] += 1
            return
        if r0.vx < self.config.min_speed_mps:
            self.counts["slow"] += 1
            return
        self._queue.append((*vals, t1, s0 + 0.5 * r0.vx * dt))
        self.counts["queued"] += 1

    # ------------------------------------------------------------------ jobs
    def _start_job(self, now_s: float) -> float:
        """Hand the queued pairs to a job; returns the seconds spent running it inline."""
        batch, self._queue = self._queue, []
        self.updates["started"] += 1
        args = (self.dictionary, self.gp, batch, self._grip_copy())
        self._submitted_at = now_s
        if self.config.background:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gp-adapt")
            self._future = self._pool.submit(self._job, *args)
            return 0.0
        t0 = time.perf_counter()
        self._apply(self._job(*args), now_s)
        return time.perf_counter() - t0

    def _padded(self, fn, *arrays):
        """``fn`` over rows in padded batches of ``config.batch`` (one compiled shape); its
        outputs (tuples of row arrays) are concatenated."""
        b, n = self.config.batch, len(arrays[0])
        outs = []
        for lo in range(0, n, b):
            sl = slice(lo, min(lo + b, n))
            m = sl.stop - sl.start
            pad = [np.concatenate([a[sl], np.repeat(a[sl][-1:], b - m, 0)]) for a in arrays]
            outs.append([np.asarray(o)[:m] for o in fn(*pad)])
        return tuple(np.concatenate(col) for col in zip(*outs, strict=True))

    def _residuals(self, x0, u, x1, dt):
        """Physics one-step residuals (features, targets)."""
        params, features = self.controller.params, self.initial_gp.features
        return self._padded(lambda *a: one_step_residuals(*a, params, features), x0, u, x1, dt)

    def _grip_innovations(self, f, y):
        """Lateral-acceleration innovations against the initial GP-MPC model and their expected
        variances (the initial GP's, with noise), for the grip map."""
        gp = self.initial_gp
        col = list(gp.features.output_state_indices).index(IVY)
        mean, var = self._padded(lambda x: predict(gp, x, True), f)
        return y[:, col] - mean[:, col], var[:, col]

    def _job(
        self, dic: Dictionary, pred: Predictor, batch: list, grip: GripMap | None = None
    ) -> _JobResult:
        """Residuals -> observe (-> grip map) -> update (worker thread or inline); never
        raises. ``grip``: a copy of the map in use, updated here."""
        with self._lock:
            self._active_jobs += 1
            self.max_concurrent_jobs = max(self.max_concurrent_jobs, self._active_jobs)
        try:
            t0 = time.perf_counter()
            try:
                a = np.asarray(batch, float)
                n = len(a)
                x0, x1 = np.zeros((n, 7)), np.zeros((n, 7))
                x0[:, 3:7], x1[:, 3:7] = a[:, 1:5], a[:, 6:10]
                u = np.column_stack([a[:, 5], (a[:, 9] - a[:, 4]) / a[:, 0]])
                f, y = self._residuals(x0, u, x1, a[:, 0])
                ok = np.all(np.isfinite(f), 1) & np.all(np.isfinite(y), 1)
                recorded = (a[ok, 10], f[ok], y[ok]) if self.config.record else None
                new_dic = observe(dic, pred, f[ok], y[ok]) if np.any(ok) else dic
            except Exception as exc:  # counted; the GP in use stays
                return _JobResult(dic, None, error=f"observe: {exc!r}")
            t1 = time.perf_counter()
            res = _JobResult(
                new_dic, None, int(np.count_nonzero(~ok)), (t1 - t0) * 1e3, recorded=recorded
            )
            if grip is not None:
                self._update_grip(res, grip, a, f, y, ok)
                t1 = time.perf_counter()
            if new_dic.counts["added"] == dic.counts["added"]:
                return res  # nothing new in the dictionary: the GP would not change
            try:
                res.predictor = self.update_fn(new_dic, self.initial_gp)
            except Exception as exc:
                res.error = f"update: {exc!r}"
            res.update_ms = (time.perf_counter() - t1) * 1e3
            return res
        finally:
            with self._lock:
                self._active_jobs -= 1

    def _update_grip(self, res: _JobResult, grip: GripMap, a, f, y, ok) -> None:
        """The job's grip-map part: the batch's innovations into the map, and the target-speed
        profile on the new map when its factors changed (``res.speed`` None: the controller
        keeps the map and the profile it has); an error is counted and leaves the map in use."""
        t0 = time.perf_counter()
        try:
            use = ok & np.isfinite(a[:, 11])
            if not np.any(use):
                return
            nu, r = self._grip_innovations(f[use], y[use])
            before = grip.factors
            grip.update(a[use, 11], a[use, 10], nu, r)
            res.grip = grip
            if not np.array_equal(grip.factors, before):
                res.speed = self.controller.speed_target(grip)
        except Exception as exc:  # counted; the map in use stays
            res.grip, res.speed, res.grip_error = None, None, f"grip: {exc!r}"
        finally:
            res.grip_ms = (time.perf_counter() - t0) * 1e3

    def _apply(self, res: _JobResult, now_s: float) -> None:
        """Take a finished job's result (main thread): dictionary, counts, the new GP."""
        self.dictionary = res.dictionary
        self.counts["nonfinite_target"] += res.skipped_nonfinite
        if res.recorded is not None:
            for key, v in zip(("t", "x", "y"), res.recorded, strict=True):
                self.pairs[key].extend(v)
        self.observe_ms.append(res.observe_ms)
        if res.grip_ms is not None:
            self.grip_ms.append(res.grip_ms)
        if res.grip_error is not None:
            self.updates["grip_failed"] += 1
            self.last_error = res.grip_error
        elif res.grip is not None:
            self.grip = res.grip
            self.updates["grip_updates"] += 1
            if res.speed is not None:  # new factors (set_grip drops the preparation)
                self.controller.set_grip(res.grip.copy(), res.speed)
        self.job_ms.append(res.observe_ms + (res.update_ms or 0.0))
        if res.update_ms is not None:
            self.update_ms.append(res.update_ms)
        if res.error is not None:
            self.updates["failed"] += 1
            self.last_error = res.error
        elif res.predictor is None:
            self.updates["unchanged"] += 1
        else:
            self.controller.set_gp(res.predictor)
            self.gp = res.predictor
            self.updates["done"] += 1
            if self.config.record:
                self.gp_history.append((now_s, res.predictor))
        if self._submitted_at is not None and math.isfinite(now_s):
            self.apply_delay_s.append(now_s - self._submitted_at)

    def _grip_copy(self) -> GripMap | None:
        return None if self.grip is None else self.grip.copy()

    @property
    def busy(self) -> bool:
        """A background job is running or finished but not yet taken."""
        return self._future is not None

    def gp_at(self, time_s: float) -> Predictor:
        """The GP in use at controller time ``time_s`` (needs ``record=True``)."""
        cur = self.initial_gp
        for t, pred in self.gp_history:
            if t <= time_s:
                cur = pred
        return cur

    def recorded_pairs(self):
        """(pose stamps (n,), features (n, D), targets (n, P)) of the pairs observed so far
        (``record=True``; only those of finished jobs)."""
        d = self.initial_gp.features.n_inputs
        p = self.initial_gp.n_outputs
        x = np.asarray(self.pairs["x"], float).reshape(-1, d)
        return np.asarray(self.pairs["t"], float), x, np.asarray(self.pairs["y"]).reshape(-1, p)

    # ------------------------------------------------------------------ report
    def statistics(self) -> dict:
        """The GP-MPC's statistics plus the adaptation's counts and timings."""
        stats = dict(self.controller.statistics())
        dc = self.dictionary.counts
        stats["adaptation"] = {
            "background": self.config.background,
            "update_period_s": self.config.update_period_s,
            "pairs": {
                "intervals": self.counts["intervals"],
                "queued": self.counts["queued"],
                "skipped": {k: self.counts[k] for k in SKIP_REASONS},
                "observed": dc.get("seen", 0),
                "added": dc.get("added", 0),
                "replaced": dc.get("replaced", 0),
                "uninformative": dc.get("uninformative", 0),
                "flagged": dc.get("flagged", 0),
                "confirmed": dc.get("confirmed", 0),
                "rejected_outliers": dc.get("rejected", 0),
            },
            "dictionary_size": self.dictionary.size,
            "capacity": self.dictionary.config.capacity,
            "updates": {**dict(self.updates), "last_error": self.last_error},
            "update_ms": percentiles(self.update_ms, count=True),
            "observe_ms": percentiles(self.observe_ms, count=True),
            "job_ms": percentiles(self.job_ms, count=True),
            "apply_delay_s": percentiles(self.apply_delay_s, count=True),
            "step_overhead_ms": percentiles(self.overhead_ms, count=True),
            "max_concurrent_jobs": self.max_concurrent_jobs,
            "grip_ms": percentiles(self.grip_ms, count=True),
            "grip_map": None if self.grip is None else self.grip.summary(),
        }
        return stats
