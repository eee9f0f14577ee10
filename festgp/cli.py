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


def main() -> None:
    """Console entry point: festgp errors become one clear line and exit code 2."""
    try:
        app()
    except FestgpError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
