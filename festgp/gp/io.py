"""GP files: one ``.npz`` holding the predictor's arrays and a JSON metadata record.

Arrays (normalised units, see :mod:`festgp.gp.predictor`): ``inducing`` (P, M, D),
``log_lengthscales`` (P, D), ``log_signal_var``, ``log_noise_var``, ``jitter`` (P,), ``alpha``
(P, M), ``w`` (P, M, M), ``x_mean``, ``x_std`` (D,), ``y_mean``, ``y_std`` (P,). ``metadata`` is
a JSON string: format name and version, festgp version, feature names and feature-set version,
output names, method, and whatever the trainer recorded (logs used, row counts, date,
hyperparameters in physical units). Loading checks the format and, when asked, the feature set.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import tempfile
import zipfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from festgp import __version__
from festgp.gp.errors import GPError
from festgp.gp.features import FeatureSet, Normalization
from festgp.gp.kernel import SEKernel
from festgp.gp.predictor import Predictor, from_posterior, summary
from festgp.gp.sgpr import METHODS, SGPRParams

FORMAT_NAME = "festgp-sparse-gp"
FORMAT_VERSION = 1
ARRAYS = (
    "inducing",
    "log_lengthscales",
    "log_signal_var",
    "log_noise_var",
    "jitter",
    "alpha",
    "w",
    "x_mean",
    "x_std",
    "y_mean",
    "y_std",
)


def save_gp(path: str | Path, pred: Predictor, metadata: dict | None = None) -> Path:
    """Write ``pred`` and ``metadata`` (e.g. :meth:`TrainResult.metadata`) to ``path`` (.npz).

    The file is written to a temporary name and renamed, so a reader never sees half a file.
    """
    path = Path(path)
    meta = dict(metadata or {})
    meta.setdefault("hyperparameters", summary(pred))
    meta.update(
        format=FORMAT_NAME,
        format_version=FORMAT_VERSION,
        festgp_version=__version__,
        feature_names=list(pred.features.names),
        feature_version=pred.features.version,
        output_names=list(pred.features.outputs),
        method=pred.method,
        n_inducing=pred.n_inducing,
        saved=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    )
    prm, nm = pred.params, pred.norm
    arrays = dict(
        inducing=prm.inducing,
        log_lengthscales=prm.kernel.log_lengthscales,
        log_signal_var=prm.kernel.log_signal_var,
        log_noise_var=prm.log_noise_var,
        jitter=pred.jitter,
        alpha=pred.alpha,
        w=pred.w,
        x_mean=nm.x_mean,
        x_std=nm.x_std,
        y_mean=nm.y_mean,
        y_std=nm.y_std,
    )
    arrays = {k: np.asarray(v, np.float64) for k, v in arrays.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, metadata=np.asarray(json.dumps(meta, default=str)), **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_metadata(path: str | Path) -> dict:
    """The JSON metadata of a GP file (format checked)."""
    with _open(Path(path)) as data:
        return _metadata(Path(path), data)


def load_gp(path: str | Path, expected: FeatureSet | None = None) -> Predictor:
    """Read a GP file. With ``expected``, its feature names, outputs and feature-set version
    must match. Raises :class:`GPError` naming the file and what was expected vs found."""
    path = Path(path)
    with _open(path) as data:
        meta = _metadata(path, data)
        try:
            found = FeatureSet(
                names=tuple(meta["feature_names"]),
                outputs=tuple(meta["output_names"]),
                version=str(meta["feature_version"]),
            )
        except GPError as exc:
            raise GPError(f"{path}: {exc}") from None
        if expected is not None and found != expected:
            raise GPError(
                f"{path}: GP trained on {found.describe()}; expected {expected.describe()}"
            )
        missing = [k for k in ARRAYS if k not in data.files]
        if missing:
            raise GPError(f"{path}: GP file lacks arrays {missing}")
        a = _arrays(path, data)
    p, m, d = a["inducing"].shape if a["inducing"].ndim == 3 else (0, 0, 0)
    shapes = dict(
        log_lengthscales=(p, d),
        log_signal_var=(p,),
        log_noise_var=(p,),
        jitter=(p,),
        alpha=(p, m),
        w=(p, m, m),
        x_mean=(d,),
        x_std=(d,),
        y_mean=(p,),
        y_std=(p,),
    )
    wrong = {k: a[k].shape for k, s in shapes.items() if a[k].shape != s}
    if p != found.n_outputs or d != found.n_inputs or wrong:
        raise GPError(
            f"{path}: array shapes do not fit {found.n_outputs} outputs x {found.n_inputs} "
            f"features: inducing {a['inducing'].shape}, {wrong}"
        )
    _check_values(path, a, meta)
    a = {k: jnp.asarray(v) for k, v in a.items()}
    params = SGPRParams(
        kernel=SEKernel(a["log_lengthscales"], a["log_signal_var"]),
        log_noise_var=a["log_noise_var"],
        inducing=a["inducing"],
    )
    norm = Normalization(a["x_mean"], a["x_std"], a["y_mean"], a["y_std"])
    return from_posterior(params, a["alpha"], a["w"], a["jitter"], norm, found, meta["method"])


NOT_A_GP_FILE = "not a festgp GP file (expected the .npz archive `festgp gp train` writes)"


def _open(path: Path):
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except FileNotFoundError:
        raise GPError(f"{path}: GP file not found") from None
    except IsADirectoryError:
        raise GPError(f"{path}: is a directory; {NOT_A_GP_FILE}") from None
    except OSError as exc:
        raise GPError(f"{path}: cannot read the GP file ({exc.strerror})") from None
    if magic != _ZIP_MAGIC:  # an .npz is a zip archive; anything else is not ours
        raise GPError(f"{path}: {NOT_A_GP_FILE}")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise GPError(f"{path}: {NOT_A_GP_FILE}: {type(exc).__name__}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise GPError(f"{path}: {NOT_A_GP_FILE}")
    return data


_ZIP_MAGIC = b"PK\x03\x04"


def _arrays(path: Path, data) -> dict:
    """The predictor's arrays, each read as a float64 array; a damaged member is one error."""
    out = {}
    for k in ARRAYS:
        try:
            out[k] = np.asarray(data[k], dtype=np.float64)
        except (OSError, ValueError, TypeError, zipfile.BadZipFile, EOFError) as exc:
            raise GPError(f"{path}: array {k!r} is unreadable ({type(exc).__name__})") from None
    return out


def _check_values(path: Path, a: dict, meta: dict) -> None:
    """Finite arrays, positive scales, a known method and the inducing count the metadata says."""
    bad = [k for k, v in a.items() if not np.all(np.isfinite(v))]
    if bad:
        raise GPError(f"{path}: inconsistent GP file: non-finite values in {bad}")
    bad = [k for k in ("x_std", "y_std", "jitter") if not np.all(a[k] > 0)]
    if bad:
        raise GPError(f"{path}: inconsistent GP file: {bad} must be positive")
    if meta["method"] not in METHODS:
        raise GPError(
            f"{path}: inconsistent GP file: method {meta['method']!r}; expected one of {METHODS}"
        )
    m = a["inducing"].shape[1]
    if "n_inducing" in meta and meta["n_inducing"] != m:
        raise GPError(
            f"{path}: inconsistent GP file: metadata says {meta['n_inducing']!r} inducing "
            f"points, the arrays hold {m}"
        )


def _metadata(path: Path, data) -> dict:
    if "metadata" not in data.files:
        raise GPError(f"{path}: no 'metadata' record; not a {FORMAT_NAME} file")
    try:
        meta = json.loads(str(data["metadata"]))
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise GPError(f"{path}: {NOT_A_GP_FILE}: {type(exc).__name__}") from None
    except ValueError as exc:
        raise GPError(f"{path}: metadata is not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise GPError(f"{path}: metadata is not a JSON object; not a {FORMAT_NAME} file")
    if meta.get("format") != FORMAT_NAME:
        raise GPError(f"{path}: format {meta.get('format')!r}; expected {FORMAT_NAME!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise GPError(
            f"{path}: GP file format version {meta.get('format_version')!r}; this festgp "
            f"reads version {FORMAT_VERSION}"
        )
    for key in ("feature_names", "output_names", "feature_version", "method"):
        if key not in meta:
            raise GPError(f"{path}: metadata lacks {key!r}")
    for key in ("feature_names", "output_names"):
        if not (isinstance(meta[key], list) and all(isinstance(n, str) for n in meta[key])):
            raise GPError(f"{path}: metadata {key!r} is not a list of names: {meta[key]!r}")
    return meta
