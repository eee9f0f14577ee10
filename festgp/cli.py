"""The ``festgp`` command line (typer). Verbs are thin wrappers over library functions."""

from __future__ import annotations

from pathlib import Path

import typer

from festgp.errors import FestgpError

app = typer.Typer(
    help="festgp: learning-based MPC for the FEST18 Formula Student driverless car.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

CAR_OPTION = typer.Option(None, "--car", help="vehicle parameter YAML (default: data/fest18)")


@app.command()
def demo(
    out: Path = typer.Option(Path("out/demo"), help="folder for plots and results"),
    car: Path = CAR_OPTION,
) -> None:
    """Run the main job on the bundled defaults (tyre fit from rig data, constant-steer test)."""
    from festgp.demo import run_demo

    run_demo(out, car)


@app.command("constant-steer")
def constant_steer_cmd(
    steer_deg: float = typer.Option(4.0, help="bicycle steering angle (deg)"),
    v_min: float = typer.Option(4.0, help="lowest speed (m/s)"),
    v_max: float = typer.Option(22.0, help="highest speed (m/s)"),
    n: int = typer.Option(10, help="number of speeds"),
    out: Path = typer.Option(Path("out/constant_steer"), help="output folder"),
    car: Path = CAR_OPTION,
) -> None:
    """Constant-steer test (ISO 4138) on the dynamic bicycle: the understeer characteristic."""
    from festgp.demo import constant_steer_report

    constant_steer_report(out, car, steer_deg, v_min, v_max, n)


@app.command("tyre-fit")
def tyre_fit_cmd(
    rig: Path = typer.Argument(..., help="rig data in the TTC layout (.csv or .mat)"),
    pressure_kpa: float = typer.Option(83.0, help="fit the tests nearest this pressure (kPa)"),
    fz0: float = typer.Option(667.0, help="nominal load FNOMIN (N)"),
    out: Path = typer.Option(Path("out/tyre_fit"), help="folder for the plot and the .tir"),
) -> None:
    """Fit the MF 5.2 lateral coefficients to tyre-test-rig data; writes a .tir and a plot."""
    from festgp.demo import tyre_fit_report

    tyre_fit_report(rig, out, pressure_kpa, fz0)


@app.command()
def sim(
    track: str = typer.Option("festgp-trackdrive", help="built-in name or track file"),
    controller: str = typer.Option(
        "pure-pursuit", help="pure-pursuit | stanley | mpc | mpc-ipopt | linear-mpc"
    ),
    laps: int = typer.Option(2, min=1, help="laps to drive"),
    plant: str = typer.Option("fest18_real", help="plant YAML (file or name in data/plants)"),
    out: Path = typer.Option(Path("out/sim"), help="output folder (bag/, summary.json, run.png)"),
    seed: int = typer.Option(0, help="sensor-noise seed"),
    caution: float = typer.Option(None, help="speed caution factor of the baselines (0..1)"),
    mpc_config: Path = typer.Option(None, help="MPC YAML (default data/mpc/default.yaml)"),
    delay: str = typer.Option(None, help="MPC delay handling: predict | nth-command | none"),
    mapping: bool = typer.Option(False, help="MPC mapping lap: only 15 m of path known"),
    gp: Path = typer.Option(None, help="GP file for gp-mpc / gp-mean-mpc (festgp gp train)"),
    controller_car: Path = typer.Option(
        None, help="vehicle YAML of the controller's model (e.g. from festgp fit)"
    ),
) -> None:
    """Closed-loop simulation: writes the bag, summary.json and plots to OUT."""
    import json

    from festgp.session import simulate

    options = {} if caution is None else {"caution": caution}
    if gp is not None:
        options["gp"] = str(gp)
    if controller.startswith(("mpc", "linear-mpc", "gp-")):
        if mpc_config is not None:
            options["config"] = str(mpc_config)
        if delay is not None:
            options["delay"] = {"mode": delay}
        if mapping:
            options["mapping"] = {"enabled": True}
    result = simulate(
        track,
        controller,
        laps=laps,
        plant_file=plant,
        out=out,
        seed=seed,
        controller_options=options,
        controller_car=controller_car,
    )
    typer.echo(json.dumps(result.summary, indent=1))
    typer.echo(f"written {out}/summary.json, {out}/run.png, {out}/bag")


@app.command()
def laptime(
    track: str = typer.Option("festgp-trackdrive", help="built-in name or track file"),
    car: Path = CAR_OPTION,
) -> None:
    """Quasi-steady-state minimum lap time of the car on a track (the physical limit)."""
    from festgp.control.speed import qss_reference
    from festgp.physics.params import DEFAULT_CAR_FILE, load_car
    from festgp.track import load_track

    t = load_track(track)
    params = load_car(car or DEFAULT_CAR_FILE).params
    typer.echo(f"{t.name}: length {t.length:.1f} m, QSS lap time {qss_reference(t, params):.2f} s")


@app.command()
def validate(
    bag: Path = typer.Option(..., help="bag folder of a run"),
    out: Path = typer.Option(None, help="report folder (default: BAG/../validation)"),
    car: Path = CAR_OPTION,
) -> None:
    """Model validation: kinematic and dynamic models against a logged run (0.5/1/2 s RMSE)."""
    from festgp.physics.params import DEFAULT_CAR_FILE, load_car
    from festgp.sim.validation import validate_bag

    report = validate_bag(bag, load_car(car or DEFAULT_CAR_FILE).params)
    folder = out or bag.parent / "validation"
    folder.mkdir(parents=True, exist_ok=True)
    report.to_json(folder / "validation.json")
    report.plot(folder)
    typer.echo(report.table())
    typer.echo(f"written {folder}")


@app.command()
def replay(
    bag: Path = typer.Option(..., help="bag folder to feed through the controller (open loop)"),
    out: Path = typer.Option(None, help="bag folder for what it would have commanded"),
    track: str = typer.Option("festgp-trackdrive", help="the known track the run drove"),
    controller: str = typer.Option("mpc", help="mpc | pure-pursuit | stanley"),
    mpc_config: Path = typer.Option(None, help="MPC YAML (default data/mpc/default.yaml)"),
    car: Path = CAR_OPTION,
) -> None:
    """Bag replay: the car's control loop on a recorded run; writes OUT and prints a summary."""
    import json

    from rich.progress import Progress

    from festgp.can.rack import RackMap
    from festgp.factory import make_controller
    from festgp.onboard.loop import ControlLoop
    from festgp.onboard.replay import replay_bag
    from festgp.physics.params import DEFAULT_CAR_FILE, load_car
    from festgp.track import load_track

    car_obj = load_car(car or DEFAULT_CAR_FILE)
    options = {"config": str(mpc_config)} if mpc_config and controller == "mpc" else {}
    ctrl = make_controller(controller, car_obj.params, **options)
    loop = ControlLoop(ctrl, car_obj, track=load_track(track))
    rack = RackMap.from_car(car_obj)
    with Progress(transient=True) as bar:
        task = bar.add_task("replay", total=None)
        summary = replay_bag(
            loop,
            bag,
            out,
            rack_of=rack.rack_m,
            overwrite=True,
            progress=lambda done, _: bar.update(task, completed=done),
        )
    typer.echo(json.dumps(summary, indent=1))


@app.command()
def fit(
    bag: list[Path] = typer.Option(..., help="run bag folder(s); repeat --bag for several"),
    out: Path = typer.Option(Path("out/fit/vehicle.yaml"), help="fitted vehicle YAML"),
    car: Path = CAR_OPTION,
    horizon_s: float = typer.Option(0.5, help="rollout window length (s)"),
    adam_steps: int = typer.Option(200, help="Adam steps (then L-BFGS)"),
    reference: str = typer.Option(
        "slam", help="velocities fitted: slam | smoothed (SLAM + IMU, offline) | ground_truth"
    ),
) -> None:
    """Fit I_z, tyre stiffnesses and the steering offset/gain to logged laps (gradient descent)."""
    from rich.progress import Progress

    from festgp.physics.params import DEFAULT_CAR_FILE
    from festgp.sysid.fit import FitOptions, fit_logs

    with Progress(transient=True) as bar:
        task = bar.add_task("fit", total=None)
        res = fit_logs(
            [str(b) for b in bag],
            str(car or DEFAULT_CAR_FILE),
            horizon_s=horizon_s,
            reference=reference,
            options=FitOptions(adam_steps=adam_steps),
            progress=lambda step, tr, va: bar.update(
                task, completed=step, description=f"fit: train {tr:.4g} val {va:.4g}"
            ),
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    res.write_yaml(out)
    typer.echo(res.table())
    typer.echo(f"written {out}")


gp_app = typer.Typer(help="Sparse-GP residual model.", no_args_is_help=True)
app.add_typer(gp_app, name="gp")


@gp_app.command("train")
def gp_train(
    bag: list[Path] = typer.Option(..., help="run bag folder(s); repeat --bag for several"),
    out: Path = typer.Option(Path("out/gp/gp.npz"), help="GP file"),
    car: Path = typer.Option(None, help="the (fitted) physics the GP corrects (festgp fit)"),
    inducing: int = typer.Option(50, help="inducing points per output"),
    steps: int = typer.Option(300, help="optimiser steps"),
    reference: str = typer.Option(
        "slam", help="velocities: slam | smoothed (SLAM + IMU, offline) | ground_truth"
    ),
    rate: float = typer.Option(20.0, help="grid the logs are read on (Hz)"),
    step: float = typer.Option(0.1, help="time between training pairs (s)"),
    features: str = typer.Option(
        "vx,vy,r,delta,a", help="GP inputs, comma-separated (also: ddelta)"
    ),
) -> None:
    """Train the GP residual of the v_y and r dynamics on logged laps."""
    from rich.progress import Progress

    from festgp.gp import FeatureSet, TrainConfig, save_gp, train_gp
    from festgp.gp.data import pairs_from_logs, training_logs
    from festgp.physics.params import DEFAULT_CAR_FILE, load_car

    params = load_car(car or DEFAULT_CAR_FILE).params
    feature_set = FeatureSet(names=tuple(f.strip() for f in features.split(",") if f.strip()))
    logs = training_logs(bag, reference, rate)
    pairs = pairs_from_logs(logs, params, feature_set, step_s=step)
    typer.echo(f"{len(pairs)} training pairs from {len(bag)} log(s); dropped {pairs.dropped}")
    with Progress(transient=True) as bar:
        task = bar.add_task("GP training", total=steps)
        res = train_gp(
            pairs.x,
            pairs.y,
            features=feature_set,
            config=TrainConfig(n_inducing=inducing, steps=steps),
            progress=lambda k, *a: bar.update(task, completed=k),
            provenance={
                "logs": [str(b) for b in bag],
                "physics": str(car or DEFAULT_CAR_FILE),
                "reference": reference,
                "rate_hz": rate,
                "step_s": step,
            },
        )
    path = save_gp(out, res.predictor, res.metadata())
    typer.echo(f"written {path}")


@app.command()
def ablation(
    out: Path = typer.Option(Path("out/ablation"), help="output folder (summary.json, table.md)"),
    config: str = typer.Option("default", help="data/ablation/<name>.yaml or a file"),
    address: str = typer.Option(None, help="Ray cluster address (default: local processes)"),
    workers: int = typer.Option(None, help="local worker processes (default: CPU count)"),
) -> None:
    """The ablation: record, fit, GP, tune, race (physics MPC vs GP-MPC); prints the table."""
    from festgp.ablation import load_ablation_config, run_ablation

    summary = run_ablation(
        load_ablation_config(config), out, address=address, workers=workers, progress=True
    )
    typer.echo(f"written {out}/summary.json, {out}/table.md ({summary['total_s']:.0f} s)")


def main() -> None:
    """Console entry point: festgp errors become one clear line and exit code 2."""
    try:
        app()
    except FestgpError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
