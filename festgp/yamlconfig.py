"""Frozen dataclasses from YAML: every key checked, unknown keys and wrong types rejected.

Shared by the plant files (:mod:`festgp.sim.config`), the MPC files (:mod:`festgp.mpc.config`)
and the ablation files (:mod:`festgp.ablation.config`); :func:`load_config` is their loader.
A missing key takes the dataclass default; an unknown key, a wrong type, a value outside a
``Literal`` / :class:`~enum.Enum` field's choices or an unreadable file is one error of the
caller's :class:`~festgp.errors.InputFileError` subclass naming file and field.

Every festgp YAML reader parses with :func:`safe_load`: PyYAML's safe loader with the YAML 1.2
core schema's float rule, so ``1e3`` and ``2.55e2`` are numbers (YAML 1.1 wants a dot and a
signed exponent). Flat name -> value views of a dataclass (:func:`flat_defaults`,
:func:`build_flat`) give settings to key-value parameter systems such as ROS 2 parameters.
"""

from __future__ import annotations

import dataclasses
import enum
import re
import types
import typing
from collections.abc import Mapping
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


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with the YAML 1.2 core schema's float resolver."""


_FLOAT_TAG = "tag:yaml.org,2002:float"
_Loader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != _FLOAT_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(
        r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def safe_load(text: str) -> Any:
    """``yaml.safe_load`` with YAML 1.2 floats (``1e3``, ``2.55e2``, ``-1.5E-2`` are numbers).

    Integers keep PyYAML's rule, which is tried first (``10`` stays an int)."""
    return yaml.load(text, Loader=_Loader)  # a SafeLoader: no arbitrary objects


def read_yaml(path: Path, error: type[InputFileError]) -> dict:
    """The mapping in a YAML file (an empty file is an empty mapping)."""
    try:
        raw = safe_load(Path(path).read_text()) or {}
    except OSError as exc:
        raise error(path, f"cannot read file ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise error(path, f"not valid YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise error(path, f"expected a mapping at the top level, got {type(raw).__name__}")
    return raw


def build(cls, raw: Any, path: Path, error: type[InputFileError], where: str = ""):
    """Instance of dataclass ``cls`` from the mapping ``raw`` (fields named ``source`` skipped),
    each value checked and converted; ``where`` prefixes the field names in errors."""
    if not isinstance(raw, Mapping):
        raise error(path, f"expected a mapping, got {raw!r}", where.rstrip(".") or None)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.name != "source"}
    unknown = sorted(set(raw) - names, key=str)  # keys may be numbers
    if unknown:
        raise error(path, f"unknown key; expected one of {sorted(names)}", f"{where}{unknown[0]}")
    kwargs = {k: _value(hints[k], v, path, error, f"{where}{k}") for k, v in raw.items()}
    return cls(**kwargs)


_SCALARS = (bool, int, float, str)


def flat_defaults(cls, prefix: str = "", skip=()) -> dict[str, Any]:
    """``{prefix + name: default}`` of the scalar fields of dataclass ``cls`` (bool, int, float,
    str, choices as their values); a nested dataclass field ``kf`` gives ``kf.<name>`` entries.
    Fields named in ``skip`` (dotted for nested ones), ``source``, fields of other types and
    fields without a default are left out."""
    return _flat_defaults(cls, prefix, set(skip), "")


def _flat_defaults(cls, prefix: str, skip: set, rel: str) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name, tp = f"{rel}{f.name}", hints[f.name]
        if name in skip or f.name == "source":
            continue
        if dataclasses.is_dataclass(tp):
            out.update(_flat_defaults(tp, prefix, skip, f"{name}."))
            continue
        if tp not in _SCALARS and choices(tp) is None:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            continue
        out[f"{prefix}{name}"] = default.value if isinstance(default, enum.Enum) else default
    return out


def build_flat(cls, values: Mapping[str, Any], path, error: type[InputFileError], where=""):
    """Instance of dataclass ``cls`` from flat ``{name: value}`` (``kf.<name>`` for a nested
    field, as :func:`flat_defaults` names them), checked as a YAML mapping would be; ``where``
    (the names' prefix at the source) goes in front of the field in errors."""
    raw: dict[str, Any] = {}
    for name, value in values.items():
        *parents, leaf = name.split(".")
        node = raw
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return build(cls, raw, Path(path), error, where)


def choices(tp) -> tuple | None:
    """The allowed values of a ``Literal`` or :class:`~enum.Enum` type (None for other types)."""
    if typing.get_origin(tp) is typing.Literal:
        return typing.get_args(tp)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return tuple(member.value for member in tp)
    return None


def check_choices(obj, path: Path, error: type[InputFileError], where: str = "") -> None:
    """Raise ``error`` for a field of dataclass ``obj`` (nested ones too) whose value is not one
    of its ``Literal`` / :class:`~enum.Enum` type's choices (values set in code, not read)."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            check_choices(value, path, error, f"{where}{f.name}.")
        elif (options := choices(hints[f.name])) is not None:
            if _choice(hints[f.name], value) is None:
                raise error(path, _choice_message(options, value), f"{where}{f.name}")


def _choice(tp, value):
    """``value`` as a member of the choice type ``tp``, or None when it is not one."""
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value.value if isinstance(value, tp) else value)
        except ValueError:
            return None
    options = typing.get_args(tp)
    ok = any(type(value) is type(o) and value == o for o in options)
    return value if ok else None


def _choice_message(options, value) -> str:
    return f"must be one of {list(options)}, got {value!r}"


def _value(tp, value, path: Path, error: type[InputFileError], where: str):
    if dataclasses.is_dataclass(tp):
        return build(tp, value, path, error, where + ".")
    if (options := choices(tp)) is not None:
        member = _choice(tp, value)
        if member is None:
            raise error(path, _choice_message(options, value), where)
        return member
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
        try:
            return float(value)
        except OverflowError:  # an integer beyond the float range
            raise error(
                path,
                f"expected a number below 1.8e308, got an integer of {len(str(abs(value)))} digits",
                where,
            ) from None
    if tp is str:
        if not isinstance(value, str):
            raise error(path, f"expected a string, got {value!r}", where)
        return value
    raise error(path, f"unsupported type {tp}", where)  # pragma: no cover
