"""Settings of the ablation study (``data/ablation/<name>.yaml``)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from festgp.ablation.jobs import RULES
from festgp.errors import InputFileError
from festgp.gp.features import SOURCES as GP_FEATURES
from festgp.logs.arrays import REFERENCES as GP_REFERENCES
from festgp.logs.arrays import Reference
from festgp.yamlconfig import load_config, read_yaml

ABLATION_DIR = Path(__file__).resolve().parents[2] / "data" / "ablation"
CONTROLLERS = ("mpc", "gp-mean-mpc", "gp-mpc")
"""physics-only MPC (fitted parameters), GP-mean MPC, GP-MPC with variance tightening."""


class AblationConfigError(InputFileError):
    """An ablation YAML with an unknown key or an impossible value."""


@dataclass(frozen=True)
class Recording:
    """Training laps: the physics MPC on the training tracks at each of ``cautions`` (so the
    data span the speeds the races reach; a GP is only trusted near its data), bags recorded.

    ``logs``: the team's own logs instead (rosbag2 folders, ROS 1 bags, CSV or Parquet, read
    through the log map ``log_map``, :mod:`festgp.logs.logmap`; none: festgp's own layout):
    the logs win, no laps are driven, and the driving keys (:data:`DRIVING_KEYS`) must then be
    left out of the file. ``tracks`` stay the tuning tracks. Relative paths are taken from the
    config file's folder."""

    tracks: tuple[str, ...] = ("trackdrive-11", "trackdrive-12")
    controller: str = "mpc"
    cautions: tuple[float, ...] = (0.7, 0.85)
    laps: int = 3
    plant: str = "fest18_real"
    seed: int = 100
    logs: tuple[str, ...] = ()
    log_map: str | None = None


DRIVING_KEYS = ("controller", "cautions", "laps", "plant", "seed")
"""The recording keys that only say how training laps are driven (unused with ``logs``)."""


@dataclass(frozen=True)
class Fit:
    """System identification (festgp.sysid.fit.fit_logs) settings."""

    enabled: bool = True
    adam_steps: int = 150
    lbfgs_steps: int = 10
    horizon_s: float = 0.5


@dataclass(frozen=True)
class GPTraining:
    """GP residual training (festgp.gp.data.train_from_logs): velocities from
    ``reference`` on a ``rate_hz`` grid, one pair every ``step_s``, GP inputs ``features``.
    The defaults are raw SLAM pairs at its 10 Hz; ``racing.yaml`` uses smoothed 20 ms pairs
    (festgp.gp.data describes both)."""

    n_inducing: int = 50
    steps: int = 300
    reference: Reference = "slam"
    rate_hz: float = 20.0
    step_s: float = 0.1
    min_speed_mps: float = 4.0
    features: tuple[str, ...] = ("vx", "vy", "r", "delta", "a")


@dataclass(frozen=True)
class Race:
    """Tuning on the training tracks (the best safe caution per controller), then the races."""

    test_tracks: tuple[str, ...] = ("festgp-trackdrive", "trackdrive-21")
    plants: tuple[str, ...] = ("fest18_real", "fest18_real_patch", "fest18_real_bias")
    seeds: tuple[int, ...] = (0, 1)
    controllers: tuple[str, ...] = CONTROLLERS
    cautions: tuple[float, ...] = (0.7, 0.75, 0.8, 0.85, 0.9)
    tune_plant: str = "fest18_real"
    laps: int = 2
    rmse_caution: float = 0.85  # the physics MPC's caution on the logs the model RMSE is taken on
    # also race each GP controller at the physics MPC's chosen caution (same target speed)
    equal_caution: bool = True
    # path margins (m) tuned with the caution, rules "default" only: a margin m puts the racing
    # line m inside a corner's inner cones and m + 0.5 from its outer ones and keeps the car's
    # centre m from the cone lines (as in data/mpc/default.yaml); empty: the MPC's own
    margins_m: tuple[float, ...] = ()


@dataclass(frozen=True)
class AblationConfig:
    recording: Recording = field(default_factory=Recording)
    fit: Fit = field(default_factory=Fit)
    gp: GPTraining = field(default_factory=GPTraining)
    race: Race = field(default_factory=Race)
    horizons_s: tuple[float, ...] = (0.5, 1.0, 2.0)
    # the controllers' target-speed rules and what the cautions scale, in the recording, the
    # tuning and the races (festgp.ablation.jobs.controller_options): "centre" or "default"
    rules: str = "centre"
    source: str = ""


def _resolve(name: str, base: Path) -> Path:
    p = Path(name)
    return p if p.is_absolute() else base / p


def validate_logs(rc: Recording, path) -> None:
    """Every log of ``rc.logs`` and its map exist (relative paths: from the folder of the
    config ``path``), no log twice, a map only with logs."""
    base = Path(path).parent
    if rc.log_map is not None and not rc.logs:
        raise AblationConfigError(
            path, "a log map reads recording.logs, and none are given", "recording.log_map"
        )
    for i, log in enumerate(rc.logs):
        if not _resolve(log, base).exists():
            raise AblationConfigError(path, f"no such log: {log}", f"recording.logs[{i}]")
    twice = sorted({log for log in rc.logs if rc.logs.count(log) > 1})
    if twice:
        raise AblationConfigError(
            path,
            f"{twice[0]} is given twice (a log given twice is its own validation data)",
            "recording.logs",
        )
    if rc.log_map is not None and not _resolve(rc.log_map, base).is_file():
        raise AblationConfigError(path, f"no such log map: {rc.log_map}", "recording.log_map")


def validate(cfg: AblationConfig, path) -> None:
    validate_logs(cfg.recording, path)
    bad = [c for c in cfg.race.controllers if c not in CONTROLLERS]
    if bad:
        raise AblationConfigError(path, f"unknown controller(s) {bad}; use {CONTROLLERS}", "race")
    checks = {
        "recording.laps": cfg.recording.laps >= 1,
        "recording.cautions": bool(cfg.recording.cautions)
        and all(0 < c <= 1.2 for c in cfg.recording.cautions),
        "recording.tracks": len(cfg.recording.tracks) >= 1,
        "race.test_tracks": len(cfg.race.test_tracks) >= 1,
        "race.cautions": bool(cfg.race.cautions) and all(0 < c <= 1.2 for c in cfg.race.cautions),
        "race.rmse_caution": 0 < cfg.race.rmse_caution <= 1.2,
        "race.laps": cfg.race.laps >= 2,
        "gp.n_inducing": cfg.gp.n_inducing >= 4,
        "gp.reference": cfg.gp.reference in GP_REFERENCES,
        "gp.features": set(cfg.gp.features) <= set(GP_FEATURES) and len(cfg.gp.features) > 0,
        "gp.step_s": cfg.gp.rate_hz > 0 and cfg.gp.step_s * cfg.gp.rate_hz >= 1 - 1e-9,
        "rules": cfg.rules in RULES,
        "race.margins_m": all(0.7 <= m <= 3.0 for m in cfg.race.margins_m)
        and (not cfg.race.margins_m or cfg.rules == "default"),
    }
    overlap = set(cfg.recording.tracks) & set(cfg.race.test_tracks)
    if overlap:
        raise AblationConfigError(
            path, f"test tracks {sorted(overlap)} are also training tracks", "race.test_tracks"
        )
    for name, ok in checks.items():
        if not ok:
            raise AblationConfigError(path, "impossible value", name)


def load_ablation_config(name_or_path: str | Path = "default") -> AblationConfig:
    """``data/ablation/<name>.yaml`` or a path; ``recording.logs`` and ``recording.log_map``
    resolved from the file's folder. With ``recording.logs``, a driving key
    (:data:`DRIVING_KEYS`) in the file is an error: it would be ignored."""
    cfg = load_config(AblationConfig, name_or_path, ABLATION_DIR, AblationConfigError, validate)
    rc = cfg.recording
    if not rc.logs:
        return cfg
    path = Path(cfg.source)
    written = read_yaml(path, AblationConfigError).get("recording") or {}
    ignored = [k for k in DRIVING_KEYS if k in written]
    if ignored:
        raise AblationConfigError(
            path,
            "would be ignored: recording.logs are the training data and no laps are driven "
            "(recording.tracks stay the tuning tracks); leave it out",
            f"recording.{ignored[0]}",
        )
    base = path.parent
    logs = tuple(str(_resolve(log, base)) for log in rc.logs)
    log_map = None if rc.log_map is None else str(_resolve(rc.log_map, base))
    return replace(cfg, recording=replace(rc, logs=logs, log_map=log_map))


def with_logs(
    cfg: AblationConfig, logs: Sequence[str | Path] = (), log_map: str | Path | None = None
) -> AblationConfig:
    """``cfg`` training on ``logs`` read through ``log_map`` (``festgp ablation --logs --map``):
    they override ``recording.logs`` and ``recording.log_map`` (the map alone keeps the file's
    logs); the recording's driving keys are then unused. Relative paths: from the working
    folder (stored absolute)."""
    rc = cfg.recording
    if logs:
        rc = replace(rc, logs=tuple(os.path.abspath(p) for p in logs), log_map=None)
    if log_map is not None:
        rc = replace(rc, log_map=os.path.abspath(log_map))
    out = replace(cfg, recording=rc)
    validate_logs(out.recording, Path(cfg.source or "<cli>"))
    return out
