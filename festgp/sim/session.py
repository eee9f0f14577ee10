"""One simulated run end to end: plant, controller, bag, summary.json and plots in a folder.

This is what ``festgp sim`` and ``make demo`` call. The bag is always finalised, also when the run
fails half-way (the recorder's context manager), so what was driven stays readable.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from festgp.control.baselines import BASELINES
from festgp.control.speed import qss_car_from_params
from festgp.physics.params import load_car
from festgp.sim.config import load_plant_config
from festgp.sim.plant import DoubleTrackPlant, patches_from_track
from festgp.sim.plots import plot_grip_map, plot_run
from festgp.sim.runner import GT_EXTRAS, RunResult, run_closed_loop, write_summary
from festgp.track import lap_time, load_track


def _mpc(solver: str, model: str = "dynamic"):
    def make(params, **options):
        from festgp.mpc.controller import MPCController

        if model != "dynamic":
            options = {"model": model, **options}
        return MPCController(params, backend=solver, **options)

    make.__doc__ = f"MPC ({model} model, {solver} solver); options go to MPCController."
    return make


def _gp_mpc(tighten: bool):
    def make(params, gp=None, **options):
        """GP-MPC: ``gp`` is a GP file (festgp gp train) or a Predictor."""
        from festgp.gp.io import load_gp
        from festgp.mpc.controller import MPCController

        if gp is None:
            raise ValueError("gp-mpc needs a GP: --gp FILE (trained with `festgp gp train`)")
        pred = load_gp(gp) if isinstance(gp, str | Path) else gp
        unc = {**options.pop("uncertainty", {}), "enabled": tighten}
        return MPCController(params, gp=pred, uncertainty=unc, **options)

    return make


def _gp_mpc_online(params, gp=None, adapt=None, **options):
    """GP-MPC adapting its GP online (festgp.mpc.adapt); ``adapt``: AdaptConfig fields."""
    from festgp.mpc.adapt import AdaptConfig, OnlineAdapter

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


def make_controller(name: str, params, **options):
    """A controller by its CLI name, e.g. ``pure-pursuit``, ``stanley``."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    return CONTROLLERS[name](params, **options)


def qss_reference(track, params) -> float:
    """Quasi-steady-state minimum lap time (s) of the car on the track (flying lap)."""
    return float(lap_time(track, qss_car_from_params(params)))


def simulate(
    track_name: str,
    controller_name: str = "pure-pursuit",
    *,
    laps: int = 2,
    plant_file: str | Path = "fest18_real",
    out: Path = Path("out/sim"),
    seed: int = 0,
    controller_options: dict | None = None,
    record: bool = True,
    show_progress: bool = True,
    overwrite: bool = True,
    controller_car: str | Path | None = None,
) -> RunResult:
    """Drive ``laps`` laps and write ``out/`` (bag/, summary.json, run.png).

    ``controller_car``: the vehicle YAML the controller's model uses (e.g. a fitted one from
    ``festgp fit``); default the plant's own car file (the nominal parameters).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    track = load_track(track_name)
    config = load_plant_config(plant_file)
    patches = patches_from_track(track, config.effects.friction_patches)
    plant = DoubleTrackPlant(config, load_car(config.car_path()), patches=patches)
    params = plant.car.params if controller_car is None else load_car(controller_car).params
    controller = make_controller(controller_name, params, **(controller_options or {}))
    qss = qss_reference(track, plant.car.params)
    meta = {
        "track": track_name,
        "controller": controller_name,
        "controller_options": controller_options or {},
        "laps": laps,
        "seed": seed,
        "controller_car": str(controller_car) if controller_car else None,
        "plant_file": config.source,
        "plant_config": json.loads(json.dumps(dataclasses.asdict(config), default=str)),
    }
    recorder = None
    if record:
        from festgp.logs import BagRecorder

        recorder = BagRecorder(
            out / "bag", extra_state_fields=GT_EXTRAS, metadata=meta, overwrite=overwrite
        )
    t0 = time.perf_counter()
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("lap {task.completed:.0f}/{task.total:.0f}  sim {task.fields[sim]:.1f} s"),
        TimeElapsedColumn(),
        disable=not show_progress,
    ) as bar:
        task = bar.add_task(f"{controller_name} on {track.name}", total=laps, sim=0.0)

        def progress(done, t):
            bar.update(task, completed=done, sim=t)

        with recorder if recorder is not None else contextlib.nullcontext():
            result = run_closed_loop(
                track,
                controller,
                plant,
                laps=laps,
                seed=seed,
                recorder=recorder,
                qss_lap_time_s=qss,
                progress=progress,
            )
    wall = time.perf_counter() - t0
    result.summary["wall_time_s"] = wall
    result.summary["real_time_factor"] = result.summary["sim_time_s"] / wall
    result.summary["track"] = track.name
    result.summary["plant_file"] = config.source
    write_summary(result.summary, out)
    # The path the controller followed (the MPC's racing line; an adapter wraps the MPC).
    inner = getattr(controller, "controller", controller)
    line = getattr(inner, "track", None)
    plot_run(track, result, out / "run.png", line=None if line is track else line)
    grip = getattr(controller, "grip", None)  # the online adapter's grip map
    if grip is not None:  # its bins are along the controller's path
        plot_grip_map(track if line is None else line, grip, out / "grip_map.png")
    return result
