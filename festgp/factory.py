"""The one place controllers and plants are built by name: the CLI, the ablation, the ROS nodes,
``make bench`` and the experiments all call :func:`make_controller` and :func:`make_plant`."""

from __future__ import annotations

from pathlib import Path

from festgp.control.base import Controller
from festgp.control.baselines import BASELINES
from festgp.gp.io import load_gp
from festgp.mpc.adapt import AdaptConfig, OnlineAdapter
from festgp.mpc.controller import MPCController
from festgp.physics.params import Car, load_car
from festgp.sim.config import PlantConfig, load_plant_config
from festgp.sim.plant import DoubleTrackPlant, patches_from_track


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


def make_plant(
    plant: str | Path | PlantConfig = "fest18_real", track=None, car: Car | None = None
) -> DoubleTrackPlant:
    """The simulated car from a plant config (name, YAML path or object); ``track`` places the
    config's friction patches along it; ``car`` overrides the config's vehicle file."""
    config = plant if isinstance(plant, PlantConfig) else load_plant_config(plant)
    patches = None
    if track is not None:
        patches = patches_from_track(track, config.effects.friction_patches)
    return DoubleTrackPlant(
        config, car if car is not None else load_car(config.car_path()), patches=patches
    )
