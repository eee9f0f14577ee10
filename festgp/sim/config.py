"""Simulator plant configuration: every effect switchable, all set in YAML, unknown keys rejected.

The file (e.g. ``data/plants/fest18_real.yaml``) mirrors the dataclasses below; names carry their
units (``_s``, ``_m``, ``_deg``, ``_hz``); degrees are converted to radians where the plant reads
them. A missing section takes its defaults; an unknown key or a wrong type is one
:class:`PlantConfigError` naming the file and the field.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from festgp.errors import InputFileError
from festgp.yamlconfig import load_config

DATA_DIR = Path(__file__).resolve().parents[2] / "data"
PLANTS_DIR = DATA_DIR / "plants"


class PlantConfigError(InputFileError):
    """A plant YAML file has an unknown key, a wrong type or an impossible value."""


@dataclass(frozen=True)
class SteeringActuator:
    """Dead time, first-order lag and rate limit from commanded to actual rack (thesis 5.2.9)."""

    enabled: bool = True
    dead_time_s: float = 0.150
    time_constant_s: float = 0.05
    rate_limit_radps: float = 1.0  # at the wheels; converted to rack travel rate by the table


@dataclass(frozen=True)
class SteeringBias:
    """Real wheel angle = gain * table angle + offset: the unvalidated map of thesis 4.1."""

    enabled: bool = True
    offset_deg: float = 0.4
    gain: float = 0.95


@dataclass(frozen=True)
class Drivetrain:
    """ECU force request m a (+ drag feed-forward), torque and power limits, first-order lag."""

    enabled: bool = True
    time_constant_s: float = 0.04
    max_brake_decel_mps2: float = 15.0
    brake_front_fraction: float = 0.6


@dataclass(frozen=True)
class TorqueVectoring:
    """ECU yaw moment M = gain * delta * min(v_x / speed_full_mps, 1) (thesis 2.2)."""

    enabled: bool = True
    gain_nm_per_rad: float = 800.0
    speed_full_mps: float = 10.0


@dataclass(frozen=True)
class FrictionPatch:
    """Lower friction (e.g. sand) over an arc-length range of the track's centre line."""

    s_start_m: float
    s_end_m: float
    mu_scale: float = 0.6
    half_width_m: float = 4.0


@dataclass(frozen=True)
class Effects:
    """Switches of the plant's effects beyond the dynamic bicycle model."""

    double_track: bool = True  # wheels at +-track/2 (off: slip computed at the axle centre)
    ackermann_geometry: bool = True  # left/right wheel angles from the table (off: bicycle angle)
    lateral_load_transfer: bool = True
    longitudinal_load_transfer: bool = True
    roll_stiffness_front_fraction: float = 0.5
    combined_slip: bool = True  # friction ellipse per wheel
    aero: bool = True  # downforce and drag
    drivetrain: Drivetrain = field(default_factory=Drivetrain)
    torque_vectoring: TorqueVectoring = field(default_factory=TorqueVectoring)
    steering_actuator: SteeringActuator = field(default_factory=SteeringActuator)
    steering_calibration: SteeringBias = field(default_factory=SteeringBias)
    friction_patches: tuple[FrictionPatch, ...] = ()
    road_friction_scale: float = 1.0  # the whole road's grip x the tyre file's (patches on top)


@dataclass(frozen=True)
class Slam:
    enabled: bool = True
    rate_hz: float = 10.0
    latency_s: float = 0.100
    position_noise_m: float = 0.03
    yaw_noise_deg: float = 0.3
    velocity_noise_mps: float = 0.05


@dataclass(frozen=True)
class Imu:
    enabled: bool = True
    rate_hz: float = 100.0
    yaw_rate_noise_radps: float = 0.005
    yaw_rate_bias_radps: float = 0.003
    accel_noise_mps2: float = 0.15
    accel_bias_mps2: float = 0.05


@dataclass(frozen=True)
class WheelSpeeds:
    enabled: bool = True
    rate_hz: float = 100.0
    noise_radps: float = 0.3


@dataclass(frozen=True)
class RackSensor:
    enabled: bool = True
    rate_hz: float = 100.0
    noise_m: float = 2e-5


@dataclass(frozen=True)
class Sensors:
    slam: Slam = field(default_factory=Slam)
    imu: Imu = field(default_factory=Imu)
    wheel_speeds: WheelSpeeds = field(default_factory=WheelSpeeds)
    rack: RackSensor = field(default_factory=RackSensor)


@dataclass(frozen=True)
class PlantConfig:
    """The whole plant: which car, the integration step, the effects and the sensors.

    ``model``: ``module:factory`` of a plant from outside festgp (``docs/plants.md``); empty for
    festgp's double-track plant. The sensors of such a plant read through ``car`` and follow
    ``sensors``; it takes what else of this config it chooses (``effects`` are festgp's plant's).
    """

    car: str = "../fest18/vehicle.yaml"  # relative to the plant file (or absolute)
    model: str = ""
    dt_s: float = 0.001
    effects: Effects = field(default_factory=Effects)
    sensors: Sensors = field(default_factory=Sensors)
    source: str = ""

    def car_path(self) -> Path:
        base = Path(self.source).parent if self.source else PLANTS_DIR
        p = Path(self.car)
        return p if p.is_absolute() else (base / p).resolve()


def ideal() -> PlantConfig:
    """All effects and sensor imperfections off (``data/plants/ideal.yaml``): the plant
    reproduces the dynamic bicycle and the sensors are exact and on time."""
    return load_plant_config(PLANTS_DIR / "ideal.yaml")


def load_plant_config(path: str | Path) -> PlantConfig:
    """Read a plant YAML file (a bare name means ``data/plants/<name>.yaml``)."""
    return load_config(PlantConfig, path, PLANTS_DIR, PlantConfigError, _validate)


FACTORY_SPEC = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
"""``module:factory``: a dotted module path and a (dotted) attribute in it."""


def _validate(cfg: PlantConfig, path: Path) -> None:
    if cfg.model and not FACTORY_SPEC.fullmatch(cfg.model):
        raise PlantConfigError(path, f"expected 'module:factory', got {cfg.model!r}", "model")
    if not 0.0 < cfg.dt_s <= 0.01:
        raise PlantConfigError(path, "must lie in (0, 0.01] s", "dt_s")
    act = cfg.effects.steering_actuator
    if act.dead_time_s < 0 or act.time_constant_s < 0 or act.rate_limit_radps <= 0:
        raise PlantConfigError(
            path, "needs dead time, lag >= 0 and rate limit > 0", "effects.steering_actuator"
        )
    for i, p in enumerate(cfg.effects.friction_patches):
        if not (p.s_end_m > p.s_start_m and 0.0 < p.mu_scale <= 1.5):
            raise PlantConfigError(
                path,
                "needs s_end_m > s_start_m and mu_scale in (0, 1.5]",
                f"effects.friction_patches[{i}]",
            )
    for name in _SENSORS:
        if getattr(cfg.sensors, name).rate_hz <= 0:
            raise PlantConfigError(path, "must be positive", f"sensors.{name}.rate_hz")
    _check_values(cfg, path)
    if not cfg.car_path().exists():
        raise PlantConfigError(path, f"car file {cfg.car_path()} not found", "car")


_SENSORS = ("slam", "imu", "wheel_speeds", "rack")


def _check_values(cfg: PlantConfig, path: Path) -> None:
    """Every number finite; standard deviations, latencies and lags not negative; fractions in
    [0, 1]; gains, decelerations and widths positive. Biases and offsets may take either sign."""
    fx, sensors = cfg.effects, cfg.sensors
    non_negative = {
        "effects.steering_actuator.dead_time_s": fx.steering_actuator.dead_time_s,
        "effects.steering_actuator.time_constant_s": fx.steering_actuator.time_constant_s,
        "effects.drivetrain.time_constant_s": fx.drivetrain.time_constant_s,
        "effects.torque_vectoring.gain_nm_per_rad": fx.torque_vectoring.gain_nm_per_rad,
        "sensors.slam.latency_s": sensors.slam.latency_s,
        "sensors.slam.position_noise_m": sensors.slam.position_noise_m,
        "sensors.slam.yaw_noise_deg": sensors.slam.yaw_noise_deg,
        "sensors.slam.velocity_noise_mps": sensors.slam.velocity_noise_mps,
        "sensors.imu.yaw_rate_noise_radps": sensors.imu.yaw_rate_noise_radps,
        "sensors.imu.accel_noise_mps2": sensors.imu.accel_noise_mps2,
        "sensors.wheel_speeds.noise_radps": sensors.wheel_speeds.noise_radps,
        "sensors.rack.noise_m": sensors.rack.noise_m,
    }
    positive = {
        "effects.road_friction_scale": fx.road_friction_scale,
        "effects.drivetrain.max_brake_decel_mps2": fx.drivetrain.max_brake_decel_mps2,
        "effects.torque_vectoring.speed_full_mps": fx.torque_vectoring.speed_full_mps,
        "effects.steering_calibration.gain": fx.steering_calibration.gain,
        **{f"sensors.{n}.rate_hz": getattr(sensors, n).rate_hz for n in _SENSORS},
    }
    fractions = {
        "effects.roll_stiffness_front_fraction": fx.roll_stiffness_front_fraction,
        "effects.drivetrain.brake_front_fraction": fx.drivetrain.brake_front_fraction,
    }
    signed = {
        "effects.steering_calibration.offset_deg": fx.steering_calibration.offset_deg,
        "sensors.imu.yaw_rate_bias_radps": sensors.imu.yaw_rate_bias_radps,
        "sensors.imu.accel_bias_mps2": sensors.imu.accel_bias_mps2,
    }
    for field_name, v in {**non_negative, **positive, **fractions, **signed}.items():
        if not math.isfinite(v):
            raise PlantConfigError(path, f"must be finite, got {v!r}", field_name)
    for field_name, v in non_negative.items():
        if v < 0:
            raise PlantConfigError(path, f"must be >= 0, got {v!r}", field_name)
    for field_name, v in positive.items():
        if not v > 0:
            raise PlantConfigError(path, f"must be positive, got {v!r}", field_name)
    for field_name, v in fractions.items():
        if not 0.0 <= v <= 1.0:
            raise PlantConfigError(path, f"must lie within [0, 1], got {v!r}", field_name)
    for i, p in enumerate(fx.friction_patches):
        if not p.half_width_m > 0:
            raise PlantConfigError(
                path,
                f"must be positive, got {p.half_width_m!r}",
                f"effects.friction_patches[{i}].half_width_m",
            )
