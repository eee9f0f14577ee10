"""Model validation against a logged run (thesis section 4.7, figures 10-13).

The thesis integrated both bicycle models open loop over a whole lap and compared the drift with
SLAM. That mixes every error into one number that only grows; here the main measure is the
*multi-step prediction error*: from many start times (every ``stride_s``) the kinematic and the
dynamic model are initialised from the reference state and integrated over each horizon with the
logged inputs, then compared with the reference at the horizon. The whole-lap open-loop
integration (the thesis's figure) and a yaw-rate comparison are kept for plotting.

The log is read by :func:`festgp.logs.arrays.from_dataset` (the reader system identification
and the GP training data share). Model inputs, from ``/control/command`` (zero-order hold over
each grid period ``1 / rate_hz``):

* ``a``: the logged ``acceleration`` command.
* steering, ``steering="angle"`` (default): at the start of every step the model's steering state
  is *set* to the logged commanded ``steering_angle`` and held over the step (``ddelta = 0``).
  This is what the car's steering controller is asked to do (it turns the commanded angle into a
  rack target) and what the simulator's plant receives. ``steering="rate"``: the model integrates
  ``ddelta`` = the logged ``steering_rate`` from the reference steering angle at the start (ground
  truth mapped back through ``params.steering``, or the rack sensor's bicycle angle); a ramp
  between commands instead of the hold, i.e. about half a control period late.
  ``steering="measured"``: the steering state is set to the rack sensor's bicycle angle (nominal
  table) at every step: the dead time and lag are then in the input, as in the GP-MPC's
  prediction (which starts from the angle at the wheels after the delay), and what remains is
  the vehicle model's error, the part a GP residual learns. ``steering="measured-ramp"``: the
  same angles, linear between consecutive grid rows (the model starts each window from the
  measured angle and integrates ``ddelta = (delta_{k+1} - delta_k) rate_hz``). The car's rack
  moves continuously (actuator lag and rate limit), so the hold is about half a grid period
  late on every steering ramp and the ramp follows the rack more closely
  (tests/test_sim_validation.py checks that it predicts the yaw rate better). The GP's training
  pairs ramp their steering the same way (:mod:`festgp.gp.data`).

Neither input knows the steering actuator's dead time and lag or the steering calibration error
of the real car (or of the ``fest18_real`` plant): that is exactly the mismatch this measures.

Reference (``reference=``, :data:`festgp.logs.arrays.Reference`): ``"ground_truth"`` (simulator
runs: the interpolated true state), ``"slam"`` (what the car has: SLAM pose and body velocity,
IMU yaw rate), ``"smoothed"`` (SLAM pose, velocities of the offline SLAM + IMU smoother, IMU yaw
rate) or ``"auto"`` (ground truth when the bag has it, else SLAM). With SLAM the grid holds each
10 Hz pose for a while, so start times are snapped to the freshest pose within a stride and each
target is compared with the prediction at the time the held sample was *measured* (grid time
minus its age, interpolated linearly between prediction steps), so a held sample is not mistaken
for a model error.

Errors at horizon ``h``: position RMSE (m), lateral velocity RMSE (m/s; the kinematic model's
``v_y = v sin(beta)``) and yaw-rate RMSE (rad/s; kinematic ``r = v cos(beta) tan(delta) / L``).
Integration: RK4 at ``dt = 1 / rate_hz`` with ``substeps`` substeps, one
:func:`~festgp.physics.integrators.forced_rollout` per start, ``vmap`` over starts, jit-compiled
once per model (starts go in fixed-size chunks).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from festgp.errors import LogFileError
from festgp.logs.arrays import REFERENCES as LOG_REFERENCES
from festgp.logs.arrays import LogArrays, from_dataset
from festgp.logs.dataset import LogDataset, load_dataset
from festgp.mpc.learned import LearnedParams, augmented
from festgp.physics import dynamic, kinematic
from festgp.physics.integrators import discretize, forced_rollout
from festgp.physics.params import VehicleParams

MODELS = ("kinematic", "dynamic")
"""Models validated, in table order."""
METRICS = ("pos_rmse_m", "vy_rmse_mps", "r_rmse_radps")
"""Error measures per model and horizon."""
REFERENCES = ("auto", *LOG_REFERENCES)
"""The log references (:data:`festgp.logs.arrays.Reference`) and ``"auto"``."""
STEERING_MODES = ("angle", "rate", "measured", "measured-ramp")
_MAX_CHUNK = 1024
_FORMAT = "festgp_validation/1"


# ------------------------------------------------------------------------------ integration
GP_MODEL = "dynamic+gp"
"""The dynamic bicycle plus a GP residual (``validate_bag(..., gp=...)``)."""


def _delta_index(model: str) -> int:
    return kinematic.NX - 1 if model == "kinematic" else dynamic.IDELTA


def _rollouts_impl(x0s, us, angles, params, *, model, dt, substeps, set_angle):
    """States (S, H+1, nx) from x0s (S, nx) under inputs us (S, H, 2) and angles (S, H)."""
    if model == "kinematic":
        f = kinematic.kinematic_bicycle
    elif model == GP_MODEL:
        f = augmented(dynamic.dynamic_bicycle)
    else:
        f = dynamic.dynamic_bicycle
    step = discretize(f, "rk4", dt, substeps)
    index = _delta_index(model) if set_angle else None

    def one(x0, u, ang):
        return forced_rollout(step, x0, u, params, index=index, forced=ang)

    return jax.vmap(one)(x0s, us, angles)


_rollouts = jax.jit(_rollouts_impl, static_argnames=("model", "dt", "substeps", "set_angle"))


def _chunk_size(n: int) -> int:
    return min(_MAX_CHUNK, 1 << max(0, (n - 1).bit_length()))


def _batched_rollouts(model, x0s, us, angles, params, dt, substeps, set_angle, chunk):
    """Run :func:`_rollouts` in chunks of ``chunk`` lanes (padded): one compile per chunk size."""
    n = x0s.shape[0]
    out = []
    for lo in range(0, n, chunk):
        sl = np.arange(lo, lo + chunk).clip(max=n - 1)
        xs = _rollouts(
            jnp.asarray(x0s[sl]),
            jnp.asarray(us[sl]),
            jnp.asarray(angles[sl]),
            params,
            model=model,
            dt=dt,
            substeps=substeps,
            set_angle=set_angle,
        )
        out.append(np.asarray(xs)[: min(chunk, n - lo)])
    return np.concatenate(out, axis=0)


def _outputs(model: str, xs: np.ndarray, params: VehicleParams) -> dict[str, np.ndarray]:
    """Position (..., 2), yaw, v_y and r from model states (..., nx)."""
    if model != "kinematic":
        return {
            "xy": xs[..., :2],
            "psi": xs[..., dynamic.IPSI],
            "vy": xs[..., dynamic.IVY],
            "r": xs[..., dynamic.IR],
        }
    v, delta = xs[..., 3], params.steering.apply(xs[..., 4])
    beta = np.arctan(params.chassis.lr_m * np.tan(delta) / params.chassis.wheelbase_m)
    return {
        "xy": xs[..., :2],
        "psi": xs[..., 2],
        "vy": v * np.sin(beta),
        "r": v * np.cos(beta) * np.tan(delta) / params.chassis.wheelbase_m,
    }


# ------------------------------------------------------------------------------ reference
@dataclass
class _Reference:
    """The reference states of a log and the age, in grid rows, of its held pose, velocities
    and yaw rate (zero where every row is fresh)."""

    name: str
    xy: np.ndarray
    psi: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    r: np.ndarray
    pos_age_rows: np.ndarray
    v_age_rows: np.ndarray
    r_age_rows: np.ndarray
    held: bool
    """The pose is a held sample (SLAM): starts snap to fresh poses, targets need a new one."""


def _reference(log: LogArrays) -> _Reference:
    n = len(log.t)
    zero = np.zeros(n)
    age = None if log.age_s is None else log.age_s * log.rate_hz
    return _Reference(
        str(log.reference),
        log.xy,
        log.psi,
        log.v[:, 0],
        log.v[:, 1],
        log.v[:, 2],
        zero if log.pose_age_s is None else log.pose_age_s * log.rate_hz,
        zero if age is None else age[:, 1],
        zero if age is None else age[:, 2],
        log.pose_age_s is not None,
    )


def _rate_mode_start(log: LogArrays, params: VehicleParams) -> np.ndarray:
    """``steering="rate"``: the steering angle each window starts from, in the model's
    (commanded) space: the true angle mapped back through ``params.steering`` (ground truth),
    else the rack sensor's."""
    if log.reference != "ground_truth":
        return log.steer_rad
    if log.steer_true_rad is None:
        raise LogFileError(log.name, "the ground truth has no steering angle 'delta'")
    cal = params.steering
    return (log.steer_true_rad - float(cal.offset_rad)) / float(cal.gain)


def _initial_states(model: str, ref: _Reference, delta0: np.ndarray) -> np.ndarray:
    if model != "kinematic":
        return np.column_stack([ref.xy, ref.psi, ref.vx, ref.vy, ref.r, delta0])
    return np.column_stack([ref.xy, ref.psi, np.hypot(ref.vx, ref.vy), delta0])


def _at_age(series: np.ndarray, n: int, age_rows: np.ndarray) -> np.ndarray:
    """series (S, H+1, ...) read at fractional step n - age (clipped to [0, n]), per start."""
    jf = np.clip(n - age_rows, 0.0, float(n))
    j0 = np.floor(jf).astype(int)
    j1 = np.minimum(j0 + 1, n)
    w = jf - j0
    rows = np.arange(series.shape[0])
    a, b = series[rows, j0], series[rows, j1]
    if series.ndim == 3:
        w = w[:, None]
    return (1.0 - w) * a + w * b


def _rmse(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(err**2))) if err.size else math.nan


# ------------------------------------------------------------------------------ report
@dataclass
class ValidationReport:
    """Multi-step prediction errors of both models on one logged run, plus plotting series.

    ``rmse[model][horizon_s][metric]`` with ``model`` in :data:`MODELS` and ``metric`` in
    :data:`METRICS`; ``n_starts[horizon_s]`` start times behind each entry (the same starts for
    every horizon: those whose longest-horizon window lies in valid data).
    """

    bag: str
    reference: str
    steering: str
    rate_hz: float
    substeps: int
    stride_s: float
    horizons_s: tuple[float, ...]
    rmse: dict[str, dict[float, dict[str, float]]]
    n_starts: dict[float, int]
    t: np.ndarray
    """(N,) grid time, s."""
    ref_xy: np.ndarray
    """(N, 2) reference position."""
    slam_xy: np.ndarray
    """(N, 2) SLAM position."""
    truth_xy: np.ndarray | None
    """(N, 2) true position (simulator runs) or None."""
    open_loop: dict[str, dict[str, np.ndarray]]
    """Whole-run open-loop integration per model: ``t``, ``xy``, ``r``, ``vy``, ``drift_m``
    (distance to SLAM at each step)."""
    yaw_rate: dict[str, np.ndarray | None]
    """``t``, ``imu``, ``truth`` (or None) and, per model, the yaw rate predicted
    ``horizons_s[0]`` ahead (NaN where no prediction ends)."""
    growth: dict[str, Any]
    """Error growth per prediction step: ``horizon_s`` (H,) and, per model, the three metrics
    as (H,) arrays."""
    segments: dict[str, list[np.ndarray]] = field(default_factory=dict)
    """Per model, predicted paths (H_max+1, 2) from the strided start times (for the path plot)."""

    def as_dict(self) -> dict:
        """JSON-ready summary (NaN written as null)."""

        def clean(v):
            return None if not math.isfinite(v) else float(v)

        ol = {
            m: {
                "duration_s": clean(float(d["t"][-1] - d["t"][0])),
                "final_drift_m": clean(float(d["drift_m"][-1])),
                "max_drift_m": clean(float(np.max(d["drift_m"]))),
            }
            for m, d in self.open_loop.items()
        }
        yaw = {}
        for m in self.rmse:
            pred = self.yaw_rate[m]
            for src in ("imu", "truth"):
                ref = self.yaw_rate[src]
                if ref is None:
                    continue
                ok = np.isfinite(pred)
                yaw[f"{m}_vs_{src}_rmse_radps"] = clean(_rmse(pred[ok] - ref[ok]))
        if self.yaw_rate["truth"] is not None:
            yaw["imu_vs_truth_rmse_radps"] = clean(
                _rmse(self.yaw_rate["imu"] - self.yaw_rate["truth"])
            )
        return {
            "format": _FORMAT,
            "bag": self.bag,
            "reference": self.reference,
            "steering": self.steering,
            "rate_hz": self.rate_hz,
            "substeps": self.substeps,
            "stride_s": self.stride_s,
            "horizons_s": list(self.horizons_s),
            "n_starts": {f"{h:g}": n for h, n in self.n_starts.items()},
            "rmse": {
                m: {f"{h:g}": {k: clean(v) for k, v in row.items()} for h, row in per.items()}
                for m, per in self.rmse.items()
            },
            "open_loop": ol,
            "yaw_rate": yaw,
        }

    def to_json(self, path: str | Path) -> Path:
        """Write :meth:`as_dict` as JSON; returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.as_dict(), indent=2))
        return path

    def table(self) -> str:
        """The RMSE table as aligned text, one row per model and horizon."""
        lines = [
            f"model validation: {self.bag} (reference {self.reference}, steering {self.steering})",
            f"{'model':<10} {'horizon s':>9} {'starts':>6} {'pos m':>9} {'v_y m/s':>9} "
            f"{'r rad/s':>9}",
        ]
        for m in self.rmse:
            for h in self.horizons_s:
                row = self.rmse[m][h]
                lines.append(
                    f"{m:<10} {h:>9.2f} {self.n_starts[h]:>6d} {row['pos_rmse_m']:>9.4f} "
                    f"{row['vy_rmse_mps']:>9.4f} {row['r_rmse_radps']:>9.4f}"
                )
        return "\n".join(lines)

    def plot(self, folder: str | Path) -> list[Path]:
        """Write ``validation_path.png``, ``validation_yaw_rate.png`` and
        ``validation_error_growth.png`` into ``folder``; returns their paths."""
        import matplotlib  # lazy: plotting only

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # lazy: plotting only

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        colours = {"kinematic": "tab:orange", "dynamic": "tab:green", GP_MODEL: "tab:purple"}
        paths = []

        fig, axes = plt.subplots(1, 2, figsize=(14, 6.5))
        for ax, kind in zip(axes, ("open", "segments"), strict=True):
            if self.truth_xy is not None:
                ax.plot(*self.truth_xy.T, color="black", lw=1.2, label="ground truth")
            ax.plot(*self.slam_xy.T, ".", color="tab:blue", ms=2, label="SLAM")
            for m in self.rmse:
                if kind == "open":
                    ax.plot(
                        *self.open_loop[m]["xy"].T,
                        color=colours[m],
                        lw=1.0,
                        label=f"{m} (open loop)",
                    )
                else:
                    for i, seg in enumerate(self.segments.get(m, [])):
                        ax.plot(
                            *seg.T,
                            color=colours[m],
                            lw=1.0,
                            label=f"{m} ({self.horizons_s[-1]:g} s predictions)"
                            if i == 0
                            else None,
                        )
            ax.set_aspect("equal")
            ax.set_xlabel("X (m)")
            ax.set_ylabel("Y (m)")
            ax.legend(fontsize=8)
        axes[0].set_title("whole-run open-loop integration (thesis 4.7)", fontsize=10)
        axes[1].set_title(f"predictions from every {self.stride_s:g} s", fontsize=10)
        fig.tight_layout()
        paths.append(folder / "validation_path.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

        fig, ax = plt.subplots(figsize=(12, 4.5))
        yr = self.yaw_rate
        ax.plot(yr["t"], yr["imu"], color="tab:blue", lw=0.8, label="IMU")
        if yr["truth"] is not None:
            ax.plot(yr["t"], yr["truth"], color="black", lw=1.0, label="ground truth")
        for m in self.rmse:
            ax.plot(
                yr["t"],
                yr[m],
                color=colours[m],
                lw=1.0,
                label=f"{m} ({self.horizons_s[0]:g} s ahead)",
            )
        ax.set_xlabel("t (s)")
        ax.set_ylabel("yaw rate r (rad/s)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(folder / "validation_yaw_rate.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

        fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
        labels = ("position RMSE (m)", "v_y RMSE (m/s)", "yaw rate RMSE (rad/s)")
        hs = self.growth["horizon_s"]
        for ax, metric, label in zip(axes, METRICS, labels, strict=True):
            for m in self.rmse:
                ax.plot(hs, self.growth[m][metric], color=colours[m], lw=1.0, label=m)
                ax.plot(
                    self.horizons_s,
                    [self.rmse[m][h][metric] for h in self.horizons_s],
                    "o",
                    color=colours[m],
                )
            ax.set_xlabel("prediction horizon (s)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"error growth vs horizon ({self.reference} reference)", fontsize=10)
        fig.tight_layout()
        paths.append(folder / "validation_error_growth.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
        return paths


# ------------------------------------------------------------------------------ validation
def _steps(value_s: float, rate_hz: float, what: str) -> int:
    n = round(value_s * rate_hz)
    if not (value_s > 0 and n >= 1 and abs(n - value_s * rate_hz) < 1e-6):
        raise ValueError(
            f"{what} = {value_s!r} s must be a positive multiple of the grid period "
            f"1/rate_hz = {1.0 / rate_hz:g} s"
        )
    return n


def validate_bag(
    bag_path: str | Path,
    params,
    *,
    rate_hz: float = 20.0,
    horizons_s=(0.5, 1.0, 2.0),
    stride_s: float = 0.5,
    reference: str = "auto",
    steering: str = "angle",
    substeps: int = 4,
    gp=None,
    logmap=None,
) -> ValidationReport:
    """Multi-step prediction errors of the kinematic and dynamic bicycle on a logged run.

    ``bag_path``: the bag, or a :class:`festgp.logs.LogDataset` already loaded from it at
    ``rate_hz`` (several validations of one log read it once).
    ``params``: the :class:`VehicleParams` the models use (or a :class:`festgp.physics.Car`).
    ``gp``: a GP predictor; adds the model ``dynamic+gp`` (the dynamic bicycle + GP mean, as the
    GP-MPC predicts). ``logmap``: a :class:`festgp.logs.logmap.LogMap` for a log festgp did not
    write.
    See the module docstring for inputs, reference and metrics.

    Raises:
        LogFileError: from :func:`festgp.logs.load_dataset` (missing/corrupt bag, missing topic,
            too few rows).
        ValueError: bad arguments, ``reference="ground_truth"`` on a bag without ground truth, or a
            run too short (too few valid rows) for a horizon.
    """
    params = getattr(params, "params", params)
    if not isinstance(params, VehicleParams):
        raise TypeError(f"params must be VehicleParams or a Car, got {type(params).__name__}")
    if reference not in REFERENCES:
        raise ValueError(f"unknown reference {reference!r}; use one of {REFERENCES}")
    if steering not in STEERING_MODES:
        raise ValueError(f"unknown steering {steering!r}; use one of {STEERING_MODES}")
    if not rate_hz > 0 or int(substeps) < 1:
        raise ValueError(f"need rate_hz > 0 and substeps >= 1, got {rate_hz}, {substeps}")
    horizons = tuple(sorted({float(h) for h in horizons_s}))
    if not horizons:
        raise ValueError("horizons_s is empty")
    n_h = {h: _steps(h, rate_hz, "horizon") for h in horizons}
    stride = _steps(stride_s, rate_hz, "stride_s")
    h_max = max(n_h.values())

    if isinstance(bag_path, LogDataset):
        ds = bag_path
        if ds.rate_hz != float(rate_hz):
            raise ValueError(f"{ds.path}: loaded at {ds.rate_hz:g} Hz, not rate_hz={rate_hz:g}")
    else:
        ds = load_dataset(bag_path, rate_hz, logmap=logmap)
    n = len(ds)
    if reference == "auto":
        reference = "ground_truth" if ds.gt_state is not None else "slam"
    source = "command" if steering == "angle" else "measured"
    if steering == "rate" and reference == "ground_truth":
        source = "command"  # starts from the true angle: the rack sensor is not needed
    log = from_dataset(ds, reference=reference, steering=source, laps=np.zeros(n, dtype=int))
    ref = _reference(log)
    dt = 1.0 / rate_hz
    valid = np.asarray(ds.valid, dtype=bool)
    span_s = float(ds.t[-1] - ds.t[0])
    if n <= h_max:
        raise LogFileError(
            ds.path,
            f"run too short for the {horizons[-1]:g} s horizon: {n} rows "
            f"({span_s:.2f} s) at {rate_hz:g} Hz, need more than {h_max}",
        )

    # Inputs per row, and per (start, step) by index (clamped at the end; masked later).
    accel, angle = log.accel_mps2, log.steer_rad
    set_angle = steering in ("angle", "measured")
    if steering == "measured-ramp":  # first-order hold between the measured angles
        ddelta = np.append(np.diff(angle), 0.0) * rate_hz
        delta0 = angle
    else:
        ddelta = np.zeros(n) if set_angle else log.steer_rate_radps
        delta0 = angle if set_angle else _rate_mode_start(log, params)
    idx = np.clip(np.arange(n)[:, None] + np.arange(h_max)[None, :], 0, n - 1)
    us = np.stack([accel[idx], ddelta[idx]], axis=-1)
    angles = angle[idx]

    # Windows [k, k+j] entirely valid: cumulative count of invalid rows.
    bad = np.concatenate([[0], np.cumsum(~valid)])

    def window_ok(starts: np.ndarray, j: int) -> np.ndarray:
        end = starts + j
        ok = end <= n - 1
        endc = np.minimum(end, n - 1)
        ok &= (bad[endc + 1] - bad[starts]) == 0
        if ref.held:  # the held target must have been measured after the start
            ok &= ref.pos_age_rows[endc] < j
        return ok

    # Start rows: every stride from the first valid row; with SLAM snapped to the freshest pose.
    first = int(np.argmax(valid)) if valid.any() else n
    cands = np.arange(first, n, stride)
    if ref.held:
        win = np.clip(cands[:, None] + np.arange(stride)[None, :], 0, n - 1)
        cands = win[np.arange(len(cands)), np.argmin(ref.pos_age_rows[win], axis=1)]
    starts_all = np.unique(cands)
    # One set of start times for every horizon (those whose longest window is valid), so the
    # horizons are compared on the same data and the growth curve is consistent.
    keep = np.ones(len(starts_all), dtype=bool)
    for h in horizons:
        keep &= window_ok(starts_all, n_h[h])
    starts = starts_all[keep]
    if len(starts) == 0:
        raise LogFileError(
            ds.path,
            f"run too short for the {horizons[-1]:g} s horizon: {int(valid.sum())} "
            f"valid rows of {n} ({span_s:.2f} s at {rate_hz:g} Hz) hold no fully valid "
            f"{horizons[-1]:g} s window",
        )

    rmse: dict[str, dict[float, dict[str, float]]] = {}
    growth: dict[str, Any] = {"horizon_s": np.arange(1, h_max + 1) * dt}
    yaw: dict[str, np.ndarray | None] = {
        "t": ds.t,
        "imu": ds.imu_r,
        "truth": ds.gt("r") if ds.gt_state is not None else None,
    }
    open_loop: dict[str, dict[str, np.ndarray]] = {}
    segments: dict[str, list[np.ndarray]] = {}
    rows_all = np.arange(n)
    chunk = _chunk_size(n)
    models = {m: params for m in MODELS}
    if gp is not None:
        models[GP_MODEL] = LearnedParams(params, gp)
    for model, mparams in models.items():
        x0 = _initial_states(model, ref, delta0)
        xs = _batched_rollouts(model, x0, us, angles, mparams, dt, int(substeps), set_angle, chunk)
        out = _outputs(model, xs, params)  # (n, h_max+1, ...)

        def errors(starts: np.ndarray, j: int, out=out) -> dict[str, np.ndarray]:
            tgt = np.minimum(starts + j, n - 1)
            sub = {k: v[starts] for k, v in out.items()}
            xy = _at_age(sub["xy"], j, ref.pos_age_rows[tgt])
            vy = _at_age(sub["vy"], j, ref.v_age_rows[tgt])
            r = _at_age(sub["r"], j, ref.r_age_rows[tgt])
            return {
                "pos_rmse_m": np.linalg.norm(xy - ref.xy[tgt], axis=-1),
                "vy_rmse_mps": vy - ref.vy[tgt],
                "r_rmse_radps": r - ref.r[tgt],
            }

        rmse[model] = {}
        for h in horizons:
            rmse[model][h] = {k: _rmse(e) for k, e in errors(starts, n_h[h]).items()}
        growth[model] = {k: np.full(h_max, np.nan) for k in METRICS}
        for j in range(1, h_max + 1):
            s = starts[window_ok(starts, j)]
            for k, e in errors(s, j).items():
                growth[model][k][j - 1] = _rmse(e)
        segments[model] = [out["xy"][k] for k in starts]

        # Yaw rate predicted horizons[0] ahead, at the row where each prediction ends.
        j = n_h[horizons[0]]
        r_pred = np.full(n, np.nan)
        src = rows_all[window_ok(rows_all, j)]
        r_pred[src + j] = out["r"][src, j]
        yaw[model] = r_pred

        # Whole-run open loop from the first valid row: chained h_max-step rollouts.
        open_loop[model] = _open_loop(
            model,
            x0[first],
            us,
            angles,
            first,
            h_max,
            mparams,
            dt,
            int(substeps),
            set_angle,
            ds,
        )

    n_starts = {h: len(starts) for h in horizons}
    return ValidationReport(
        bag=str(ds.path),
        reference=ref.name,
        steering=steering,
        rate_hz=float(rate_hz),
        substeps=int(substeps),
        stride_s=float(stride_s),
        horizons_s=horizons,
        rmse=rmse,
        n_starts=n_starts,
        t=ds.t,
        ref_xy=ref.xy,
        slam_xy=ds.slam_xy,
        truth_xy=np.column_stack([ds.gt("X"), ds.gt("Y")]) if ds.gt_state is not None else None,
        open_loop=open_loop,
        yaw_rate=yaw,
        growth=growth,
        segments=segments,
    )


def _open_loop(model, x_first, us, angles, first, h_max, params, dt, substeps, set_angle, ds):
    """Integrate from row ``first`` to the end without correction (the thesis's figures 10-13).

    Chained ``h_max``-step pieces through the rollout with one lane: one compile of that shape
    for any log length, and no work wasted on padding lanes.
    """
    n = len(ds)
    x = np.asarray(x_first, dtype=float)
    states = [x[None]]
    k = first
    while k < n - 1:
        xs = _batched_rollouts(
            model, x[None], us[k : k + 1], angles[k : k + 1], params, dt, substeps, set_angle, 1
        )[0]
        m = min(h_max, n - 1 - k)
        states.append(xs[1 : m + 1])
        x = xs[m]
        k += m
    xs = np.concatenate(states, axis=0)
    out = _outputs(model, xs, params)
    drift = np.linalg.norm(out["xy"] - ds.slam_xy[first:], axis=-1)
    return {"t": ds.t[first:], "xy": out["xy"], "r": out["r"], "vy": out["vy"], "drift_m": drift}
