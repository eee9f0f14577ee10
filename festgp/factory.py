"""The one place controllers and plants are built by name: the CLI, the ablation, the ROS nodes,
``make bench`` and the experiments all call :func:`make_controller` and :func:`make_plant`.

A plant from outside festgp is a factory named ``module:factory`` (a plant YAML's ``model:`` key,
``--plant module:factory``, or a name in the entry-point group ``festgp.plants``); it is called
with the keyword arguments it names out of ``config``, ``track``, ``car`` and must return an
object with the members of :class:`festgp.sim.plant.Plant` (``docs/plants.md``).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import os
import sys
from importlib.metadata import entry_points
from numbers import Real
from pathlib import Path

from festgp.control.base import Controller
from festgp.control.baselines import BASELINES
from festgp.errors import FestgpError
from festgp.gp.io import load_gp
from festgp.mpc.adapt import AdaptConfig, OnlineAdapter
from festgp.mpc.controller import MPCController
from festgp.physics.params import Car, VehicleParams, load_car
from festgp.sim.config import FACTORY_SPEC, PLANTS_DIR, PlantConfig, Sensors, load_plant_config
from festgp.sim.plant import DoubleTrackPlant, Plant, patches_from_track

PLANT_ENTRY_POINTS = "festgp.plants"
"""Entry-point group of plant factories: ``--plant NAME`` finds NAME there when no
``data/plants/NAME.yaml`` exists."""


def _mpc(solver: str, model: str = "dynamic"):
    def make(params, **options):
        if model != "dynamic":
            options = {"model": model, **options}
        return MPCController(params, backend=solver, **options)

    make.__doc__ = f"MPC ({model} model, {solver} solver); options go to MPCController."
    return make


def _gp_mpc(tighten: bool):
    def make(params, gp=None, **options):
        """GP-MPC: ``gp`` is a GP file (festgp gp train) or a Predictor."""

        if gp is None:
            raise ValueError("gp-mpc needs a GP: --gp FILE (trained with `festgp gp train`)")
        pred = load_gp(gp) if isinstance(gp, str | Path) else gp
        unc = {**options.pop("uncertainty", {}), "enabled": tighten}
        return MPCController(params, gp=pred, uncertainty=unc, **options)

    return make


def _gp_mpc_online(params, gp=None, adapt=None, **options):
    """GP-MPC adapting its GP online (festgp.mpc.adapt); ``adapt``: AdaptConfig fields."""
    return OnlineAdapter(_gp_mpc(True)(params, gp=gp, **options), AdaptConfig(**(adapt or {})))


CONTROLLERS = dict(BASELINES)
CONTROLLERS.update(
    {
        "mpc": _mpc("rti"),
        "mpc-ipopt": _mpc("ipopt"),
        "linear-mpc": _mpc("rti", "linear"),
        "gp-mpc": _gp_mpc(True),
        "gp-mpc-online": _gp_mpc_online,
        "gp-mean-mpc": _gp_mpc(False),
    }
)


MPC_CONTROLLERS = frozenset(CONTROLLERS) - frozenset(BASELINES)
"""Controllers built on :class:`MPCController`: they take its options (``config``, ``delay``,
``mapping``, ``rate_hz``, ...)."""

GP_CONTROLLERS = frozenset(("gp-mpc", "gp-mpc-online", "gp-mean-mpc"))
"""Controllers that need a GP (``gp=``: a file or a Predictor)."""


def make_controller(name: str, params, **options) -> Controller:
    """A controller by its CLI name, e.g. ``pure-pursuit``, ``stanley``, ``mpc``."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    return CONTROLLERS[name](params, **options)


class PlantFactoryError(FestgpError, ValueError):
    """A plant factory that cannot be imported or called, or returns no plant; the message names
    the ``module:factory`` (and the plant file whose ``model:`` key gave it)."""

    def __init__(self, spec: str, message: str, source: str = ""):
        self.spec = spec
        where = f"{source}: field 'model': " if source else ""
        super().__init__(f"{where}plant factory {spec!r}: {message}")


def make_plant(
    plant: str | Path | PlantConfig = "fest18_real", track=None, car: Car | None = None
) -> Plant:
    """The simulated car from a plant config (name, YAML path or object), a ``module:factory``
    or a name in the ``festgp.plants`` entry points; ``track`` places the config's friction
    patches along it; ``car`` overrides the config's vehicle file. A config whose ``model`` names
    a factory gives that factory's plant (module docstring)."""
    config = plant_config(plant)
    if config.model:
        return _outside_plant(config, track, car)
    patches = None
    if track is not None:
        patches = patches_from_track(track, config.effects.friction_patches)
    return DoubleTrackPlant(
        config, car if car is not None else load_car(config.car_path()), patches=patches
    )


def plant_config(plant: str | Path | PlantConfig) -> PlantConfig:
    """The plant config :func:`make_plant` builds from: a bare ``module:factory`` (or an entry
    point's) is :class:`PlantConfig`'s defaults (the FEST18 car file and sensors) with that
    ``model``; anything else is read by :func:`festgp.sim.config.load_plant_config`."""
    if isinstance(plant, PlantConfig):
        return plant
    if isinstance(plant, str) and not Path(plant).exists():
        if FACTORY_SPEC.fullmatch(plant):
            return dataclasses.replace(PlantConfig(), model=plant)
        spec = _entry_point(plant)
        if spec is not None:
            return dataclasses.replace(PlantConfig(), model=spec)
    return load_plant_config(plant)


def _entry_point(name: str) -> str | None:
    """``module:factory`` of entry point ``name`` in :data:`PLANT_ENTRY_POINTS`, unless a plant
    YAML of that name exists or ``name`` is not a bare name."""
    if Path(name).suffix or Path(name).name != name:
        return None
    if (PLANTS_DIR / f"{name}.yaml").exists():
        return None
    for ep in entry_points(group=PLANT_ENTRY_POINTS):
        if ep.name == name:
            return ep.value
    return None


def resolve_factory(spec: str, source: str = ""):
    """The callable ``module:factory`` names. The current folder joins the end of ``sys.path``
    when it is not on it (``python -m`` puts it first; a console script does not), so a
    checkout's own modules are found from its root."""
    if not FACTORY_SPEC.fullmatch(spec):
        raise PlantFactoryError(spec, "expected 'module:factory'", source)
    module_name, attr = spec.split(":")
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)
    try:
        obj = importlib.import_module(module_name)
    except Exception as exc:  # any failure while importing (ImportError, SyntaxError, ...)
        raise PlantFactoryError(
            spec, f"cannot import module {module_name!r} ({type(exc).__name__}: {exc})", source
        ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PlantFactoryError(spec, f"module {module_name!r} has no {attr!r}", source)
        obj = getattr(obj, part)
    if not callable(obj):
        raise PlantFactoryError(spec, f"{attr!r} is not callable", source)
    return obj


FACTORY_ARGUMENTS = ("config", "track", "car")
"""What a plant factory may take, by keyword: the :class:`PlantConfig`, the track (or None) and
the festgp :class:`Car` (the config's car file unless :func:`make_plant` was given one)."""


def _outside_plant(config: PlantConfig, track, car: Car | None) -> Plant:
    spec, source = config.model, config.source
    factory = resolve_factory(spec, source)
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # no signature (e.g. a builtin): offer everything
        signature = None
    parameters = () if signature is None else signature.parameters.values()
    takes_all = signature is None or any(p.kind is p.VAR_KEYWORD for p in parameters)
    named = {p.name for p in parameters}
    wanted = [a for a in FACTORY_ARGUMENTS if takes_all or a in named]
    available = {"config": config, "track": track, "car": car}
    if "car" in wanted and car is None:
        available["car"] = load_car(config.car_path())
    kwargs = {name: available[name] for name in wanted}
    if signature is not None:
        try:
            signature.bind(**kwargs)
        except TypeError as exc:
            given = ", ".join(kwargs) or "no arguments"
            raise PlantFactoryError(
                spec, f"cannot be called with {given} by keyword ({exc})", source
            ) from None
    try:
        plant = factory(**kwargs)
    except FestgpError:
        raise
    except Exception as exc:
        raise PlantFactoryError(spec, f"failed: {type(exc).__name__}: {exc}", source) from exc
    check_plant(plant, spec, source)
    return plant


def plant_grip(plant) -> tuple[VehicleParams, bool]:
    """The parameters of a plant's QSS lap and whether the plant stated them: its ``qss_params``
    where it has them (its own grip), else its car's (the car file's)."""
    grip = getattr(plant, "qss_params", None)
    return (plant.car.params, False) if grip is None else (grip, True)


def check_plant(plant, spec: str = "plant", source: str = "") -> None:
    """``plant`` has the members of :class:`festgp.sim.plant.Plant` the runner reads (a positive
    ``dt_s``, a festgp :class:`Car`, ``config.sensors``, ``rack_target``, ``reset``,
    ``advance``) and, where it states them, a valid ``max_steer_rad`` and ``qss_params``;
    else one :class:`PlantFactoryError` listing what is missing."""
    problems = []
    dt = getattr(plant, "dt_s", None)
    if not (isinstance(dt, Real) and math.isfinite(dt) and dt > 0):
        problems.append("dt_s (a positive number of seconds)" if dt is None else f"dt_s = {dt!r}")
    if not isinstance(getattr(plant, "car", None), Car):
        problems.append("car (a festgp.physics.params.Car)")
    if not isinstance(getattr(getattr(plant, "config", None), "sensors", None), Sensors):
        problems.append("config.sensors (a festgp.sim.config.Sensors)")
    methods = ("rack_target", "reset", "advance")
    problems += [m for m in methods if not callable(getattr(plant, m, None))]
    steer = getattr(plant, "max_steer_rad", None)
    if steer is not None and not (isinstance(steer, Real) and 0 < steer < math.pi / 2):
        problems.append(f"max_steer_rad = {steer!r} (expected within (0, pi/2) rad)")
    grip = getattr(plant, "qss_params", None)
    if grip is not None and not isinstance(grip, VehicleParams):
        problems.append("qss_params (a festgp.physics.params.VehicleParams)")
    if problems:
        raise PlantFactoryError(
            spec,
            f"returned a {type(plant).__name__} without the plant protocol's members: "
            f"{', '.join(problems)} (see docs/plants.md)",
            source,
        )
