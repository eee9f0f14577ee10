"""Command outputs that are never lost, and a clean end on SIGINT / SIGTERM.

A command writes into a temporary sibling of its output (``<out>.partial-<pid>``) and moves it
into place only when it succeeds: the previous results are replaced then, never before. A run that
fails or is interrupted leaves the previous results as they were and its own partial output beside
them as ``<out>.partial/``, with ``FAILED.txt`` or ``ABORTED.txt`` saying why and when; the
exception carries a one-line note saying where things are (:func:`outcome_note`).

SIGTERM becomes :class:`Terminated`, a :class:`KeyboardInterrupt`, so that it takes the same clean
path as Ctrl-C: context managers close their bags, the output stays partial, the exit code is
``128 + signal`` (:func:`exit_code`). :func:`deferred_signals` holds both signals back while a block
that must not be interrupted runs (compilation inside C extensions, the final renames) and raises
once it is done. :func:`start_up` is that for the build before a command writes anything: a
command line that allows it (:func:`end_start_up_at_once`) ends there at once instead, as nothing
is open to finalise.
"""

from __future__ import annotations

import datetime as _dt
import fnmatch
import gc
import os
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from festgp.errors import FestgpError

PARTIAL_SUFFIX = ".partial"
"""Suffix of the folder a failed or interrupted run leaves beside its output."""
FAILED_NOTE = "FAILED.txt"
ABORTED_NOTE = "ABORTED.txt"


class OutputPathError(FestgpError, ValueError):
    """An output path that cannot be written safely (a file where a folder is needed, a path under
    a file, the command's own input, a folder with files festgp did not write)."""

    def __init__(self, path: str | Path, message: str):
        self.path = Path(path)
        super().__init__(f"{self.path}: {message}")


class Terminated(KeyboardInterrupt):
    """A termination signal (SIGTERM) raised as an interrupt in the main thread."""

    def __init__(self, signum: int = signal.SIGTERM):
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)


def signal_of(exc: BaseException) -> int:
    """The signal an interrupt stands for: SIGTERM for :class:`Terminated`, else SIGINT."""
    return exc.signum if isinstance(exc, Terminated) else int(signal.SIGINT)


def exit_code(exc: BaseException) -> int:
    """Shell convention for a process ended by a signal: ``128 + signal`` (130 SIGINT, 143
    SIGTERM)."""
    return 128 + signal_of(exc)


def describe(exc: BaseException) -> str:
    """``interrupted (SIGINT)`` for an interrupt, ``Type: message`` for anything else."""
    if isinstance(exc, KeyboardInterrupt):
        return f"interrupted ({signal.Signals(signal_of(exc)).name})"
    return f"{type(exc).__name__}: {exc}"


def outcome_note(exc: BaseException) -> str:
    """The notes :func:`output_dir` / :func:`output_file` attached to ``exc``, on one line."""
    return "; ".join(getattr(exc, "__notes__", ()) or ())


# ---- signals ---------------------------------------------------------------------------------


_LAST_INTERRUPT: list[BaseException] = []


def _swallowed_here(frame) -> bool:
    """Python ignores an exception raised inside a gc callback or a ``__del__`` method (JAX
    registers a gc callback, so an interrupt can land there and be lost)."""
    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in callbacks or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def _interruption(signum: int) -> KeyboardInterrupt:
    exc = KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)
    _LAST_INTERRUPT[:] = [exc]
    return exc


def _interrupt(signum, frame) -> None:
    if _swallowed_here(frame):  # deliver it again once the callback has returned
        threading.Timer(0.05, os.kill, (os.getpid(), signum)).start()
        return
    raise _interruption(signum)


def install_interrupt_handlers() -> None:
    """SIGINT raises ``KeyboardInterrupt`` and SIGTERM :class:`Terminated` in the main thread, the
    same clean path for both; each is remembered for :func:`last_interrupt`.

    An interrupt that lands inside a gc callback or ``__del__`` (where Python would ignore it) is
    delivered again shortly after. A signal the parent set to be ignored stays ignored; off the
    main thread nothing changes (Python runs signal handlers in the main thread only).
    """
    if threading.current_thread() is not threading.main_thread():
        return
    for s in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(s) is not signal.SIG_IGN:
            signal.signal(s, _interrupt)


def last_interrupt() -> BaseException | None:
    """The interrupt the handlers of :func:`install_interrupt_handlers` raised last (a CLI
    framework may turn it into ``SystemExit(130)``: this keeps which signal it was)."""
    return _LAST_INTERRUPT[-1] if _LAST_INTERRUPT else None


@contextmanager
def deferred_signals(signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """Hold SIGINT / SIGTERM back while the block runs, then deliver the first that arrived.

    Delivery calls the handler that was installed before (``KeyboardInterrupt`` for SIGINT,
    :class:`Terminated` after :func:`install_interrupt_handlers`); a signal whose action was the
    default is raised again with that action, an ignored one is dropped. Off the main thread the
    block just runs.
    """
    with _held(signals, None):
        yield


_OPEN_OUTPUTS = [0]
"""How many :func:`output_dir` / :func:`output_file` blocks are running in this process."""
_END_AT_ONCE: list[Callable[[KeyboardInterrupt], object]] = []


def end_start_up_at_once(end: Callable[[KeyboardInterrupt], object] | None) -> None:
    """Let a signal during a :func:`start_up` block call ``end(interrupt)``, which reports and
    ends the process (it must not return), while no output folder or file is open; ``None``
    goes back to deferring. For a command line's entry point: a library caller (a notebook, a
    test) keeps the deferred interrupt."""
    _END_AT_ONCE[:] = [] if end is None else [end]


@contextmanager
def start_up(signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """The build before a command writes anything (jit and numba compilation): SIGINT / SIGTERM
    are held back to the block's end as by :func:`deferred_signals`, except that where
    :func:`end_start_up_at_once` allowed it and no output is open, the first one ends the
    process at once, from the handler: nothing is open to finalise, and the compilation is
    never unwound by an exception."""
    with _held(signals, _END_AT_ONCE[0] if _END_AT_ONCE else None):
        yield


@contextmanager
def _held(signals: Iterable[int], end: Callable[[KeyboardInterrupt], object] | None):
    """:func:`deferred_signals`; with ``end``: :func:`start_up`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum, frame) -> None:
        if end is not None and not _OPEN_OUTPUTS[0]:
            end(_interruption(signum))
        caught.append(signum)

    previous = {}
    for s in signals:
        previous[s] = signal.getsignal(s)
        if previous[s] is not signal.SIG_IGN:
            signal.signal(s, hold)
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if caught:
            first = caught[0]
            handler = previous[first]
            if callable(handler):
                handler(first, None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(first)


# ---- paths -----------------------------------------------------------------------------------


def _absolute(path: str | Path) -> Path:
    return Path(os.path.abspath(os.fspath(path)))


def _inside(a: Path, b: Path) -> bool:
    """``a`` is ``b`` or lies inside it (both resolved)."""
    return a == b or b in a.parents


def check_output(
    out: str | Path,
    *,
    kind: str = "dir",
    inputs: Iterable[str | Path] = (),
    known: Iterable[str] | None = None,
    merge: bool = False,
) -> Path:
    """Refuse an output path that cannot be written safely; returns it absolute.

    ``kind``: ``"dir"`` (an output folder) or ``"file"``. Refused: a folder output that is an
    existing file, a file output that is an existing folder, a path under a file, a path equal to,
    inside or holding one of ``inputs`` or the current folder, and (with ``known``, glob patterns
    of the names the command writes) an existing non-empty folder holding other names: it is
    replaced as a whole on success, so it must be festgp's own. ``merge`` (the folder is written
    into, not replaced): it may hold the inputs and the current folder.

    Raises:
        OutputPathError: with the path and the reason.
    """
    if kind not in ("dir", "file"):
        raise ValueError(f"kind must be 'dir' or 'file', got {kind!r}")
    path = _absolute(out)
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise OutputPathError(out, f"lies under {parent}, which is a file, not a folder")
    if path.exists():
        if kind == "dir" and not path.is_dir():
            raise OutputPathError(out, "is an existing file; the output must be a folder")
        if kind == "file" and path.is_dir():
            raise OutputPathError(out, "is an existing folder; the output must be a file name")
    real = path.resolve()
    for item in inputs:
        src = _absolute(item).resolve()
        if _inside(real, src) or (not merge and _inside(src, real)):
            where = "is" if real == src else "lies inside" if _inside(real, src) else "holds"
            raise OutputPathError(
                out, f"{where} the input {item}; writing it would destroy the input"
            )
    if kind == "dir" and not merge and _inside(Path.cwd().resolve(), real):
        raise OutputPathError(out, "is or holds the current folder; choose a folder below it")
    if kind == "dir" and known is not None and path.is_dir():
        patterns = tuple(known)
        foreign = sorted(
            p.name
            for p in path.iterdir()
            if not any(fnmatch.fnmatchcase(p.name, pat) for pat in patterns)
        )
        if foreign:
            shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
            raise OutputPathError(
                out,
                f"holds files this command does not write ({shown}) and would be replaced as a "
                "whole; choose a new or empty folder",
            )
    return path


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _note_text(out: Path, exc: BaseException) -> str:
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    return (
        f"{'aborted' if isinstance(exc, KeyboardInterrupt) else 'failed'}: {describe(exc)}\n"
        f"time (UTC): {now}\n"
        f"output it was for: {out}\n"
        f"command: {' '.join(sys.argv)}\n"
        f"pid: {os.getpid()}\n"
        f"Previous results in {out.name} (if any): untouched.\n"
    )


def _keep_partial(out: Path, work: Path, exc: BaseException) -> None:
    """Move a failed run's work folder to ``<out>.partial/`` with its note (empty: removed)."""
    with deferred_signals():
        if not any(work.iterdir()):
            work.rmdir()
            exc.add_note(f"nothing written; {out} left as it was")
            return
        dest = out.with_name(out.name + PARTIAL_SUFFIX)
        _remove(dest)
        os.rename(work, dest)
        name = ABORTED_NOTE if isinstance(exc, KeyboardInterrupt) else FAILED_NOTE
        (dest / name).write_text(_note_text(out, exc), encoding="utf8")
        exc.add_note(f"{out} left as it was; partial output in {dest}/ ({name})")


def _merge_dir(work: Path, out: Path) -> None:
    """Move each entry of ``work`` into ``out``, replacing the entry of that name only."""
    with deferred_signals():
        out.mkdir(parents=True, exist_ok=True)
        for entry in sorted(work.iterdir()):
            dest = out / entry.name
            if dest.exists() or dest.is_symlink():
                old = out / f".{entry.name}.previous-{os.getpid()}"
                _remove(old)
                os.rename(dest, old)
                os.rename(entry, dest)
                _remove(old)
            else:
                os.rename(entry, dest)
        work.rmdir()


def _commit_dir(work: Path, out: Path) -> None:
    """Put ``work`` in place of ``out``; the previous ``out`` is removed only after the swap."""
    with deferred_signals():
        if not (out.exists() or out.is_symlink()):
            os.rename(work, out)
            return
        old = out.with_name(f"{out.name}.previous-{os.getpid()}")
        _remove(old)
        os.rename(out, old)
        try:
            os.rename(work, out)
        except BaseException:
            os.rename(old, out)
            raise
        _remove(old)


@contextmanager
def output_dir(
    out: str | Path,
    *,
    inputs: Iterable[str | Path] = (),
    known: Iterable[str] | None = None,
    merge: bool = False,
) -> Iterator[Path]:
    """Work in ``<out>.partial-<pid>/<name>/`` and move it to ``out`` when the block succeeds.

    Yields the (empty, existing) work folder, named as ``out`` (a bag writer names its files
    after its folder): write everything there. On success the previous ``out`` is replaced as a
    whole or, with ``merge``, each entry the block wrote replaces the entry of that name in
    ``out`` and the others stay (for a folder several commands write into); on an exception
    (interrupts included) it stays as it was, the work folder becomes ``<out>.partial/`` with
    ``FAILED.txt`` or ``ABORTED.txt`` (or is removed when empty), a note saying so is added to
    the exception and it propagates. ``inputs`` and ``known`` are checked first
    (:func:`check_output`).
    """
    path = check_output(out, kind="dir", inputs=inputs, known=None if merge else known, merge=merge)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_name(f"{path.name}.partial-{os.getpid()}")
    _OPEN_OUTPUTS[0] += 1
    try:
        _remove(staging)  # a leftover of an earlier process with this pid
        work = staging / path.name
        work.mkdir(parents=True)
        try:
            try:
                yield work
            except BaseException as exc:
                _keep_partial(path, work, exc)
                raise
            (_merge_dir if merge else _commit_dir)(work, path)
        finally:
            with suppress(OSError):
                staging.rmdir()  # empty now, unless a rename failed: then it keeps the results
    finally:
        _OPEN_OUTPUTS[0] -= 1


@contextmanager
def output_file(out: str | Path, *, inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """Write ``.<stem>.partial-<pid><suffix>`` beside ``out``, then rename it to ``out``.

    Yields the temporary path (not created: the writer creates it). On success it replaces
    ``out`` atomically (``os.replace``); on an exception it is removed, ``out`` stays as it was
    and a note saying so is added to the exception.

    Raises:
        OutputPathError: ``out`` is a folder, under a file or one of ``inputs``; or the block
            wrote nothing to the temporary path.
    """
    path = check_output(out, kind="file", inputs=inputs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
    _OPEN_OUTPUTS[0] += 1
    try:
        try:
            yield tmp
        except BaseException as exc:
            with deferred_signals():
                _remove(tmp)
            exc.add_note(f"{out} left as it was")
            raise
        if not tmp.is_file():
            raise OutputPathError(out, "nothing was written")
        with deferred_signals():
            os.replace(tmp, path)
    finally:
        _OPEN_OUTPUTS[0] -= 1


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to a temporary file beside ``path`` and ``os.replace`` it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
