"""Frozen dataclasses from YAML: every key checked, unknown keys and wrong types rejected.

Shared by the plant files (:mod:`festgp.sim.config`), the MPC files (:mod:`festgp.mpc.config`)
and the ablation files (:mod:`festgp.ablation.config`); :func:`load_config` is their loader.
A missing key takes the dataclass default; an unknown key, a wrong type or an unreadable file is
one error of the caller's :class:`~festgp.errors.InputFileError` subclass naming file and field.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from festgp.errors import InputFileError


def load_config(cls, name_or_path, folder: Path, error: type[InputFileError], validate=None):
    """``cls`` from a YAML file; a bare name means ``folder/<name>.yaml``. The result's
    ``source`` is the resolved path; ``validate(cfg, path)`` then checks the values."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = Path(folder) / f"{path}.yaml"
    cfg = build(cls, read_yaml(path, error), path, error)
    cfg = dataclasses.replace(cfg, source=str(path.resolve()))
    if validate is not None:
        validate(cfg, path)
    return cfg


def read_yaml(path: Path, error: type[InputFileError]) -> dict:
    """The mapping in a YAML file (an empty file is an empty mapping)."""
    try:
        raw = yaml.safe_load(Path(path).read_text()) or {}
    except OSError as exc:
        raise error(path, f"cannot read file ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise error(path, f"not valid YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise error(path, f"expected a mapping at the top level, got {type(raw).__name__}")
    return raw


def build(cls, raw: Any, path: Path, error: type[InputFileError], where: str = ""):
    """Instance of dataclass ``cls`` from the mapping ``raw`` (fields named ``source`` skipped)."""
    if not isinstance(raw, dict):
        raise error(path, f"expected a mapping, got {raw!r}", where.rstrip(".") or None)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.name != "source"}
    unknown = sorted(set(raw) - names)
    if unknown:
        raise error(path, f"unknown key; expected one of {sorted(names)}", f"{where}{unknown[0]}")
    kwargs = {k: _value(hints[k], v, path, error, f"{where}{k}") for k, v in raw.items()}
    return cls(**kwargs)


def _value(tp, value, path: Path, error: type[InputFileError], where: str):
    if dataclasses.is_dataclass(tp):
        return build(tp, value, path, error, where + ".")
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):  # only "X | None" is used
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _value(args[0], value, path, error, where)
    if origin is tuple:
        (item,) = typing.get_args(tp)[:1]
        if not isinstance(value, list):
            raise error(path, f"expected a list, got {value!r}", where)
        return tuple(_value(item, v, path, error, f"{where}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise error(path, f"expected true/false, got {value!r}", where)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(path, f"expected an integer, got {value!r}", where)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise error(path, f"expected a number, got {value!r}", where)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise error(path, f"expected a string, got {value!r}", where)
        return value
    raise error(path, f"unsupported type {tp}", where)  # pragma: no cover
