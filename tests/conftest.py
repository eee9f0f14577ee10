"""Shared fixtures: float64 everywhere, the FEST18 car, jit-compiled model steps (session scope)."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "57")
# pytest-xdist: each worker on its own DDS domain, so two ROS graphs never see each other.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _WORKER.startswith("gw"):
    os.environ["ROS_DOMAIN_ID"] = str(int(os.environ["ROS_DOMAIN_ID"]) + 1 + int(_WORKER[2:]))
# XLA's persistent compilation cache, shared by the workers and the subprocesses the tests
# start (a clean clone starts with it empty; it lives in the checkout, never in $HOME).
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")

import jax  # noqa: E402  (after the environment above)
import pytest  # noqa: E402

import festgp  # noqa: E402, F401  (enables float64)

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="session")
def car():
    from festgp.physics.params import load_car

    return load_car()


@pytest.fixture(scope="session")
def params(car):
    return car.params


@pytest.fixture(scope="session")
def track():
    """The built-in festgp-trackdrive layout (read-only)."""
    from festgp.track import load_track

    return load_track("festgp-trackdrive")


@pytest.fixture(scope="session")
def dyn_rk4_50ms():
    """Jitted RK4 step of the dynamic bicycle at the MPC's dt = 50 ms (4 substeps)."""
    from festgp.physics.dynamic import dynamic_bicycle
    from festgp.physics.integrators import discretize

    return jax.jit(discretize(dynamic_bicycle, "rk4", 0.05, 4))


@pytest.fixture(scope="session")
def shared_tracks():
    path = SHARED / "data" / "tracks"
    if not path.is_dir():
        pytest.skip(
            f"team reference tracks not found at {path} (../shared is absent in this clone)"
        )
    return path


@pytest.fixture
def run_cli(monkeypatch, capsys):
    """``run_cli(argv)``: the console entry point ``festgp ARGV`` in this process (the arguments
    may be paths); (exit code, stdout, stderr). The exit code is the shell's for the
    ``SystemExit`` it ends with (None: 0, a message: 1); the SIGINT / SIGTERM handlers the entry
    point installs are put back as they were."""
    import signal
    import sys

    from festgp import cli

    def run(argv) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["festgp", *map(str, argv)])
        saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        code = 0
        try:
            cli.main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        finally:
            for s, handler in saved.items():
                signal.signal(s, handler)
        out, err = capsys.readouterr()
        return code, out, err

    return run
