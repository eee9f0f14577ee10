"""Parallel job runner for sweeps: local processes by default, a Ray cluster when given an address.

A :class:`Job` names its function by import path (``"package.module:function"``) and carries
JSON-able keyword arguments, so it can run in a fresh spawned process or on a Ray worker.
:func:`run_jobs` runs a list of them and returns one :class:`JobResult` per key::

    jobs = [Job(f"seed{s}", "experiments.ablation:race", {"seed": s}) for s in range(8)]
    results = run_jobs(jobs, out_dir=Path("out/sweep"), resume=True)  # local, one per core
    results = run_jobs(jobs, address="auto")                          # on a running Ray cluster

A job that raises (or whose worker process dies) gives ``ok=False`` with the error text; the
others go on. With ``out_dir`` every result is written as ``<key>.json`` the moment it arrives,
and ``resume=True`` skips the jobs whose file holds a successful result of the same job.

Local workers are spawned (JAX is not fork-safe), so a script that calls :func:`run_jobs` must
do it under ``if __name__ == "__main__":``. Workers run with one BLAS/XLA thread each
(:data:`WORKER_ENV`), so N workers on N cores do not oversubscribe. On Ray every worker must be
able to import festgp and the job modules: install the project on the cluster, or pass
``runtime_env={"py_modules": [...]}`` or ``working_dir``.

The ``_selftest_*`` functions at the end are job functions for the tests (tests/test_sweep.py).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import importlib
import json
import logging
import multiprocessing
import os
import re
import socket
import time
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

__all__ = ["WORKER_ENV", "Job", "JobResult", "load_results", "run_jobs", "worker_env"]

#: Environment of every worker process (local or Ray). One thread per BLAS call and per XLA
#: computation; DDS discovery stays on this host if a job touches ROS. ``XLA_FLAGS`` is appended
#: to the caller's own flags, and a ROS discovery range the caller set is kept.
WORKER_ENV: dict[str, str] = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
}

_KEY_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._,=+-]{0,199}")
_FN_RE = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*")


@dataclass(frozen=True)
class Job:
    """One unit of a sweep.

    ``key`` names the job and its result file (letters, digits and ``._,=+-``); ``fn`` is the
    function's import path ``"module:function"``; ``kwargs`` are its JSON-able keyword arguments.
    """

    key: str
    fn: str
    kwargs: dict[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if not isinstance(self.key, str) or not _KEY_RE.fullmatch(self.key):
            raise ValueError(
                f"job key {self.key!r}: use 1-200 letters, digits or '._,=+-' "
                "(it names the result file), starting with a letter or digit"
            )
        if not isinstance(self.fn, str) or not _FN_RE.fullmatch(self.fn):
            raise ValueError(f"job {self.key}: fn {self.fn!r} is not a 'module:function' path")
        if not isinstance(self.kwargs, dict):
            raise TypeError(f"job {self.key}: kwargs must be a dict, got {type(self.kwargs)}")
        try:
            json.dumps(self.kwargs, allow_nan=True)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"job {self.key}: kwargs are not JSON-able: {exc}") from exc


@dataclass(frozen=True)
class JobResult:
    """The outcome of one job.

    ``value`` is the function's return as it reads back from JSON (tuples become lists, numpy
    scalars and arrays plain numbers and lists); ``error`` is ``"Type: message"`` and
    ``traceback`` the worker's traceback when ``ok`` is False. ``seconds`` is the time the
    function ran (for a dead worker, the time since submission); ``worker`` is ``host:pid``;
    ``resumed`` marks a result read back from ``out_dir`` instead of run.
    """

    key: str
    ok: bool
    value: Any = None
    error: str | None = None
    traceback: str | None = None
    seconds: float = 0.0
    worker: str = ""
    resumed: bool = False


# ----------------------------------------------------------------------------- public API


def worker_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment variables set for workers: :data:`WORKER_ENV` merged with the caller's.

    The caller's ``XLA_FLAGS`` are kept (the thread flags are added unless already given), and
    so is a ``ROS_AUTOMATIC_DISCOVERY_RANGE`` the caller set; ``extra`` overrides everything.
    """
    env = dict(WORKER_ENV)
    own_xla = os.environ.get("XLA_FLAGS", "").strip()
    if own_xla:
        env["XLA_FLAGS"] = (
            own_xla
            if "xla_cpu_multi_thread_eigen" in own_xla
            else f"{own_xla} {WORKER_ENV['XLA_FLAGS']}"
        )
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = os.environ.get(
        "ROS_AUTOMATIC_DISCOVERY_RANGE", WORKER_ENV["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    )
    env.update({str(k): str(v) for k, v in (extra or {}).items()})
    return env


def run_jobs(
    jobs: Sequence[Job],
    *,
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    out_dir: Path | str | None = None,
    resume: bool = False,
    env: Mapping[str, str] | None = None,
    runtime_env: Mapping[str, Any] | None = None,
) -> dict[str, JobResult]:
    """Run ``jobs`` in parallel and return ``{key: JobResult}`` in the order of ``jobs``.

    Args:
        jobs: the jobs; keys must be unique.
        workers: local worker processes (default: the CPUs this process may use, at most one per
            job); 1 runs the jobs one after another in this process (no pool; for debugging).
            With ``address``: the most tasks in flight at once (default: all).
        address: a Ray cluster (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``); each job
            then runs as a Ray task with ``num_cpus=1``. ``None`` runs local processes.
        progress: show a progress bar (done/total, failures, elapsed, ETA) on stderr.
        out_dir: write each result to ``out_dir/<key>.json`` (atomically) as it arrives.
        resume: with ``out_dir``, skip the jobs whose file holds a successful result of the same
            ``fn`` and ``kwargs`` (failed ones run again).
        env: extra environment variables for the workers (see :func:`worker_env`); they are not
            applied with ``workers=1``, which runs in this process.
        runtime_env: extra Ray ``runtime_env`` (e.g. ``py_modules``); its ``env_vars`` are merged.
    """
    jobs = list(jobs)
    seen: set[str] = set()
    for job in jobs:
        if not isinstance(job, Job):
            raise TypeError(f"run_jobs takes Job objects, got {type(job).__name__}")
        if job.key in seen:
            raise ValueError(f"duplicate job key {job.key!r}")
        seen.add(job.key)
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if resume and out_dir is None:
        raise ValueError("resume=True needs out_dir")
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

    results: dict[str, JobResult] = {}
    if resume:
        for job in jobs:
            done = _read_done(out, job)
            if done is not None:
                results[job.key] = done
    todo = [job for job in jobs if job.key not in results]
    worker_vars = worker_env(env)

    with _Progress(len(jobs), len(results), enabled=progress) as bar:

        def on_result(job: Job, res: JobResult) -> None:
            results[job.key] = res
            if out is not None:
                _write_result(out, job, res)
            bar.advance(failed=not res.ok)

        if not todo:
            pass
        elif address is not None:
            _run_ray(todo, address, workers, worker_vars, runtime_env, on_result)
        elif (workers or _cpu_count()) == 1:
            for job in todo:
                on_result(job, _result(job.key, _execute(job.fn, job.kwargs)))
        else:
            n = min(workers or _cpu_count(), len(todo))
            _run_local(todo, n, worker_vars, on_result)
    return {job.key: results[job.key] for job in jobs}


def load_results(out_dir: Path | str) -> dict[str, JobResult]:
    """Read every ``<key>.json`` result in ``out_dir`` (as written by :func:`run_jobs`)."""
    results = {}
    for path in sorted(Path(out_dir).glob("*.json")):
        try:
            record = json.loads(path.read_text())
            results[record["key"]] = _result(record["key"], record, resumed=True)
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return results


# ----------------------------------------------------------------------------- execution


def _resolve(fn: str) -> Callable[..., Any]:
    module_name, _, attr_path = fn.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(f"cannot import job function {fn!r}: {exc}") from exc
    for attr in attr_path.split("."):
        try:
            obj = getattr(obj, attr)
        except AttributeError:
            raise ImportError(
                f"cannot import job function {fn!r}: {module_name!r} has no attribute {attr!r}"
            ) from None
    if not callable(obj):
        raise ImportError(f"job function {fn!r} is not callable")
    return obj


def _json_default(obj: Any) -> Any:
    """numpy scalars and arrays -> Python numbers and lists; anything else is refused."""
    tolist = getattr(obj, "tolist", None)
    if callable(tolist) and type(obj).__module__ == "numpy":
        return tolist()
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def _execute(fn: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Run one job function in this process; never raises (except KeyboardInterrupt)."""
    worker = f"{socket.gethostname()}:{os.getpid()}"
    t0 = time.perf_counter()
    try:
        value = _resolve(fn)(**kwargs)
        try:
            value = json.loads(json.dumps(value, default=_json_default, allow_nan=True))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"the return value of {fn} is not JSON-able: {exc}") from None
    except (Exception, SystemExit) as exc:
        return {
            "ok": False,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
            "seconds": time.perf_counter() - t0,
            "worker": worker,
        }
    return {"ok": True, "value": value, "seconds": time.perf_counter() - t0, "worker": worker}


def _result(key: str, record: Mapping[str, Any], resumed: bool = False) -> JobResult:
    return JobResult(
        key=key,
        ok=bool(record["ok"]),
        value=record.get("value"),
        error=record.get("error"),
        traceback=record.get("traceback"),
        seconds=float(record.get("seconds", 0.0)),
        worker=str(record.get("worker", "")),
        resumed=resumed,
    )


def _failure(key: str, error: str, seconds: float) -> JobResult:
    return JobResult(key, ok=False, error=error, traceback=None, seconds=seconds)


def _init_worker(env: dict[str, str]) -> None:
    os.environ.update(env)


def _run_local(
    jobs: list[Job], workers: int, env: dict[str, str], on_result: Callable[[Job, JobResult], None]
) -> None:
    """Spawned worker processes, at most ``workers`` jobs in flight.

    When a worker dies (crash, out of memory) the pool breaks and every job in flight fails
    with it; those jobs then run again one at a time, so only the job that kills its worker on
    its own is reported as failed.
    """
    queue = deque(jobs)
    suspects: deque[Job] = deque()
    ctx = multiprocessing.get_context("spawn")  # JAX is not fork-safe
    pool: cf.ProcessPoolExecutor | None = None
    inflight: dict[cf.Future, tuple[Job, float, bool]] = {}
    # Workers start while the pool takes jobs: the environment must be set in this process
    # then (OPENBLAS_NUM_THREADS is read when numpy loads, before any initializer runs).
    with _environ(env):
        try:
            while queue or suspects or inflight:
                if pool is None:
                    pool = cf.ProcessPoolExecutor(
                        workers, mp_context=ctx, initializer=_init_worker, initargs=(env,)
                    )
                if suspects:
                    if not inflight:
                        job = suspects.popleft()
                        fut = pool.submit(_execute, job.fn, job.kwargs)
                        inflight[fut] = (job, time.perf_counter(), True)
                else:
                    while queue and len(inflight) < workers:
                        job = queue.popleft()
                        fut = pool.submit(_execute, job.fn, job.kwargs)
                        inflight[fut] = (job, time.perf_counter(), False)
                done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
                broken = False
                for fut in done:
                    job, t_submit, isolated = inflight.pop(fut)
                    try:
                        on_result(job, _result(job.key, fut.result()))
                    except cf.process.BrokenProcessPool:
                        broken = True
                        if isolated:
                            msg = "a worker process died while running this job (crash, OOM?)"
                            on_result(
                                job,
                                _failure(
                                    job.key,
                                    f"BrokenProcessPool: {msg}",
                                    time.perf_counter() - t_submit,
                                ),
                            )
                        else:
                            suspects.append(job)
                    except Exception as exc:  # not from the job itself (_execute catches those)
                        err = f"{type(exc).__name__}: {exc}"
                        on_result(job, _failure(job.key, err, time.perf_counter() - t_submit))
                if broken:
                    for fut in cf.as_completed(list(inflight)):  # they fail now, or just ended
                        job, _, _ = inflight.pop(fut)
                        if fut.exception() is None:
                            on_result(job, _result(job.key, fut.result()))
                        else:
                            suspects.append(job)
                    pool.shutdown(wait=True, cancel_futures=True)
                    pool = None
        finally:
            if pool is not None:
                pool.shutdown(wait=not inflight, cancel_futures=True)


def _run_ray(
    jobs: list[Job],
    address: str,
    workers: int | None,
    env: dict[str, str],
    runtime_env: Mapping[str, Any] | None,
    on_result: Callable[[Job, JobResult], None],
) -> None:
    """Each job as a Ray task (num_cpus=1); results are taken as they arrive (ray.wait)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray  # lazy: optional dependency (extra "cluster")
    except ImportError as exc:
        raise RuntimeError(
            f"run_jobs(address={address!r}) needs Ray, which is not installed: "
            "pip install 'festgp[cluster]' (or 'ray[default]')"
        ) from exc

    rt = dict(runtime_env or {})
    rt["env_vars"] = {**env, **dict(rt.get("env_vars") or {})}
    own = not ray.is_initialized()
    if own:
        ray.init(address=address, logging_level=logging.WARNING)
    try:
        task = ray.remote(num_cpus=1)(_execute).options(runtime_env=rt)
        queue = deque(jobs)
        limit = workers or len(jobs)
        refs: dict[Any, tuple[Job, float]] = {}
        try:
            while queue or refs:
                while queue and len(refs) < limit:
                    job = queue.popleft()
                    refs[task.remote(job.fn, job.kwargs)] = (job, time.perf_counter())
                ready, _ = ray.wait(list(refs), num_returns=1)
                for ref in ready:
                    job, t_submit = refs.pop(ref)
                    try:
                        res = _result(job.key, ray.get(ref))
                    except Exception as exc:  # worker died, node lost, task cancelled ...
                        err = f"{type(exc).__name__}: {exc}"
                        res = _failure(job.key, err, time.perf_counter() - t_submit)
                    on_result(job, res)
        except KeyboardInterrupt:
            for ref in refs:
                with contextlib.suppress(Exception):
                    ray.cancel(ref)
            raise
    finally:
        if own:
            ray.shutdown()


# ----------------------------------------------------------------------------- helpers


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def _environ(env: Mapping[str, str]) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _record(job: Job, res: JobResult) -> dict[str, Any]:
    return {
        "key": job.key,
        "fn": job.fn,
        "kwargs": job.kwargs,
        "ok": res.ok,
        "value": res.value,
        "error": res.error,
        "traceback": res.traceback,
        "seconds": res.seconds,
        "worker": res.worker,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _write_result(out: Path, job: Job, res: JobResult) -> None:
    path = out / f"{job.key}.json"
    tmp = out / f".{job.key}.{uuid.uuid4().hex}.tmp"
    try:
        tmp.write_text(json.dumps(_record(job, res), indent=1, allow_nan=True) + "\n")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _read_done(out: Path, job: Job) -> JobResult | None:
    """The stored successful result of exactly this job, or None."""
    try:
        record = json.loads((out / f"{job.key}.json").read_text())
    except (OSError, ValueError):
        return None
    same = (
        isinstance(record, dict)
        and record.get("ok") is True
        and record.get("fn") == job.fn
        and record.get("kwargs") == json.loads(json.dumps(job.kwargs, allow_nan=True))
    )
    return _result(job.key, record, resumed=True) if same else None


class _Progress:
    """A rich progress bar (done/total, failures, elapsed, ETA), or nothing."""

    def __init__(self, total: int, done: int, enabled: bool):
        self._bar = None
        if enabled:
            self._bar = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("[red]{task.fields[failed]} failed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(stderr=True),
            )
            self._task = self._bar.add_task("sweep", total=total, completed=done, failed=0)
        self._failed = 0

    def __enter__(self) -> _Progress:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()

    def advance(self, failed: bool) -> None:
        self._failed += int(failed)
        if self._bar is not None:
            self._bar.update(self._task, advance=1, failed=self._failed)


# ----------------------------------------------------------------------------- test helpers
# Job functions for tests/test_sweep.py (importable in spawned and Ray workers alike).


def _selftest_square(x: float, calls_dir: str | None = None) -> dict[str, float]:
    """Test helper: ``{"x": x, "y": x*x}``; with ``calls_dir`` leaves one file per call there."""
    if calls_dir is not None:
        Path(calls_dir, f"{x}-{os.getpid()}-{uuid.uuid4().hex[:8]}").touch()
    return {"x": x, "y": x * x}


def _selftest_fail(message: str) -> None:
    """Test helper: raises ``ValueError(message)``."""
    raise ValueError(message)


def _selftest_env() -> dict[str, Any]:
    """Test helper: the worker's pid and its values of the :data:`WORKER_ENV` variables."""
    return {"pid": os.getpid(), **{k: os.environ.get(k) for k in WORKER_ENV}}


def _selftest_not_json() -> object:
    """Test helper: returns a value that is not JSON-able."""
    return object()


def _selftest_crash(code: int = 3) -> None:
    """Test helper: kills its worker process (as a segfault or the OOM killer would)."""
    os._exit(code)
