"""Sweep runner: local processes and a local Ray instance give the serial results; failures, dead
workers, result files and resume; job validation and the missing-Ray error."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from festgp.sweep import WORKER_ENV, Job, load_results, run_jobs, worker_env

SQUARE = "festgp.sweep:_selftest_square"


def mixed_jobs(calls_dir: Path | None = None) -> list[Job]:
    """Four squares, a job that raises, an unknown module, an unknown function, a bad return."""
    extra = {} if calls_dir is None else {"calls_dir": str(calls_dir)}
    jobs = [Job(f"sq{i}", SQUARE, {"x": i, **extra}) for i in range(4)]
    jobs += [
        Job("fail", "festgp.sweep:_selftest_fail", {"message": "boom"}),
        Job("nomodule", "festgp.no_such_module:f"),
        Job("nofunction", "festgp.sweep:no_such_function"),
        Job("notjson", "festgp.sweep:_selftest_not_json"),
    ]
    return jobs


def check_mixed(results, serial=None) -> None:
    """The outcomes every runner must give for mixed_jobs()."""
    keys = ["sq0", "sq1", "sq2", "sq3", "fail", "nomodule", "nofunction", "notjson"]
    assert list(results) == keys
    for i in range(4):
        r = results[f"sq{i}"]
        assert r.ok and r.error is None and r.value == {"x": i, "y": i * i}
        assert r.seconds >= 0 and r.worker
    fail = results["fail"]
    assert not fail.ok and fail.error == "ValueError: boom"
    assert "_selftest_fail" in fail.traceback
    assert results["nomodule"].error.startswith("ImportError: cannot import job function")
    assert "festgp.no_such_module" in results["nomodule"].error
    assert "'no_such_function'" in results["nofunction"].error
    assert results["notjson"].error.startswith("TypeError: the return value")
    if serial is not None:
        assert {k: (r.ok, r.value, r.error) for k, r in results.items()} == {
            k: (r.ok, r.value, r.error) for k, r in serial.items()
        }


@pytest.fixture(scope="module")
def serial():
    return run_jobs(mixed_jobs(), workers=1, progress=False)


# ----------------------------------------------------------------------------- no processes


def test_job_validation():
    with pytest.raises(ValueError, match="job key"):
        Job("a/b", SQUARE)
    with pytest.raises(ValueError, match="module:function"):
        Job("a", "festgp.sweep._selftest_square")
    with pytest.raises(TypeError, match="not JSON-able"):
        Job("a", SQUARE, {"x": object()})
    with pytest.raises(ValueError, match="duplicate job key"):
        run_jobs([Job("a", SQUARE, {"x": 1}), Job("a", SQUARE, {"x": 2})], progress=False)
    with pytest.raises(ValueError, match="resume=True needs out_dir"):
        run_jobs([Job("a", SQUARE, {"x": 1})], resume=True, progress=False)
    assert run_jobs([], progress=False) == {}


def test_worker_env_merges_callers_flags(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    env = worker_env({"MY_VAR": "7"})
    assert env["XLA_FLAGS"] == "--xla_dump_to=/tmp/x " + WORKER_ENV["XLA_FLAGS"]
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert env["OPENBLAS_NUM_THREADS"] == "1" and env["MY_VAR"] == "7"


def test_serial_runs_in_process(serial):
    check_mixed(serial)
    (env_job,) = run_jobs([Job("env", "festgp.sweep:_selftest_env")], workers=1).values()
    assert env_job.value["pid"] == os.getpid()


def test_address_without_ray_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(RuntimeError, match=r"needs Ray.*festgp\[cluster\]"):
        run_jobs([Job("a", SQUARE, {"x": 1})], address="auto", progress=False)


# ----------------------------------------------------------------------------- local processes


@pytest.fixture(scope="module")
def pool_run(tmp_path_factory):
    """mixed_jobs() + an environment probe on 2 spawned workers, results in out_dir."""
    base = tmp_path_factory.mktemp("sweep")
    out, calls = base / "out", base / "calls"
    calls.mkdir()
    jobs = [*mixed_jobs(calls), Job("env", "festgp.sweep:_selftest_env")]
    results = run_jobs(jobs, workers=2, out_dir=out, progress=True)
    return results, out, calls


def test_pool_matches_serial(pool_run, serial):
    results, _, _ = pool_run
    check_mixed({k: r for k, r in results.items() if k != "env"}, serial)


def test_pool_workers_environment(pool_run):
    env = pool_run[0]["env"].value
    assert env["pid"] != os.getpid()
    assert env["OPENBLAS_NUM_THREADS"] == "1"
    assert "--xla_cpu_multi_thread_eigen=false" in env["XLA_FLAGS"]
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == os.environ.get(
        "ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"
    )
    assert os.environ.get("XLA_FLAGS") != env["XLA_FLAGS"]  # this process is left as it was


def test_out_dir_files_and_resume(pool_run, tmp_path):
    results, out, calls = pool_run
    assert sorted(p.stem for p in out.glob("*.json")) == sorted(results)
    assert not list(out.glob(".*"))  # no temporary files left
    record = json.loads((out / "sq3.json").read_text())
    assert record["ok"] and record["value"] == {"x": 3, "y": 9} and record["fn"] == SQUARE
    assert json.loads((out / "fail.json").read_text())["error"] == "ValueError: boom"
    assert len(list(calls.iterdir())) == 4  # one call per square

    # Resume: done squares are skipped, a changed job, new ones and the failures run again.
    jobs = mixed_jobs(calls)
    jobs[3] = Job("sq3", SQUARE, {"x": 30, "calls_dir": str(calls)})
    jobs += [Job("sq4", SQUARE, {"x": 4, "calls_dir": str(calls)})]
    again = run_jobs(jobs, workers=1, out_dir=out, resume=True, progress=False)
    assert len(list(calls.iterdir())) == 4 + 2  # sq3 (changed) and sq4
    assert [k for k, r in again.items() if r.resumed] == ["sq0", "sq1", "sq2"]
    assert again["sq1"].value == {"x": 1, "y": 1} and again["sq4"].value == {"x": 4, "y": 16}
    assert again["sq3"].value == {"x": 30, "y": 900}
    assert not again["fail"].ok and not again["fail"].resumed
    assert json.loads((out / "sq3.json").read_text())["value"] == {"x": 30, "y": 900}
    stored = load_results(out)
    assert sorted(stored) == sorted([*again, "env"])
    assert {k: (r.ok, r.value) for k, r in stored.items() if k != "env"} == {
        k: (r.ok, r.value) for k, r in again.items()
    }


def test_dead_worker_fails_only_its_job():
    jobs = [Job("crash", "festgp.sweep:_selftest_crash")]
    jobs += [Job(f"sq{i}", SQUARE, {"x": i}) for i in range(3)]
    results = run_jobs(jobs, workers=2, progress=False)
    assert not results["crash"].ok
    assert results["crash"].error.startswith("BrokenProcessPool: a worker process died")
    assert all(results[f"sq{i}"].ok and results[f"sq{i}"].value["y"] == i * i for i in range(3))


# ----------------------------------------------------------------------------- Ray


def _free_port() -> int:
    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if not 10000 <= port < 20000:  # Ray's default worker port range
            return port


@pytest.fixture(scope="module")
def ray_address():
    """A local single-node Ray (2 CPUs, loopback only), stopped by killing its process group."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_USAGE_STATS_ENABLED", "0")
        # On Linux Ray swaps 127.0.0.1 for the host's address unless this is 0: it keeps every
        # Ray socket on loopback (checked with ss: nothing listens elsewhere).
        mp.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        # Ray >= 2.61 starts with token authentication on and refuses to start without a token;
        # this throwaway loopback cluster needs none (older Ray ignores the variable).
        mp.setenv("RAY_AUTH_MODE", "disabled")
        pytest.importorskip("ray", reason="ray is not installed (pip install 'festgp[cluster]')")
        exe = Path(sys.executable).with_name("ray")
        ray_cli = str(exe) if exe.exists() else shutil.which("ray")
        if ray_cli is None:
            pytest.skip("the ray command line is not on PATH")
        temp = tempfile.mkdtemp(prefix="fgray", dir="/tmp")  # short: Unix socket paths
        port, client_port = _free_port(), _free_port()
        cmd = [
            ray_cli,
            "start",
            "--head",
            "--block",
            "--num-cpus=2",
            f"--port={port}",
            "--node-ip-address=127.0.0.1",
            f"--ray-client-server-port={client_port}",
            f"--dashboard-agent-listen-port={_free_port()}",
            "--include-dashboard=false",
            "--disable-usage-stats",
            "--object-store-memory=100000000",
            f"--temp-dir={temp}",
        ]
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        lines: list[str] = []
        started = threading.Event()

        def read() -> None:
            for line in proc.stdout:
                lines.append(line)
                if "Ray runtime started" in line:
                    started.set()

        threading.Thread(target=read, daemon=True).start()
        try:
            deadline = time.monotonic() + 90
            while not started.wait(0.2):
                if proc.poll() is not None or time.monotonic() > deadline:
                    pytest.fail("ray start failed:\n" + "".join(lines[-40:]))
            yield {
                "gcs": f"127.0.0.1:{port}",
                "client": f"ray://127.0.0.1:{client_port}",
                "logs": Path(temp, "session_latest", "logs"),
            }
        finally:
            # SIGTERM lets raylet and the workers clean up; `ray start --block` and gcs_server
            # take over 20 s to follow, so what is left of the group is killed after 3 s.
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=3)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            shutil.rmtree(temp, ignore_errors=True)


def test_ray_cluster_matches_serial(ray_address, serial, tmp_path):
    jobs = [*mixed_jobs(), Job("env", "festgp.sweep:_selftest_env")]
    results = run_jobs(jobs, address=ray_address["gcs"], out_dir=tmp_path, progress=True)
    check_mixed({k: r for k, r in results.items() if k != "env"}, serial)
    env = results["env"].value
    assert env["pid"] != os.getpid()
    assert env["OPENBLAS_NUM_THREADS"] == "1"
    assert "--xla_cpu_multi_thread_eigen=false" in env["XLA_FLAGS"]
    assert sorted(p.stem for p in tmp_path.glob("*.json")) == sorted(results)

    import ray

    assert not ray.is_initialized()  # run_jobs disconnects what it connected
