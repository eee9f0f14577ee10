"""Frozen dataclasses registered as JAX PyTrees.

Fields are leaves (arrays or floats that may be fitted or differentiated) unless declared with
:func:`static`, which makes them hashable compile-time settings (they never become tracers and a
change of value triggers a new trace).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

T = TypeVar("T")


def static(default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A dataclass field that is a static (non-leaf) setting of the PyTree."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Decorate ``cls`` as a frozen dataclass and register it with JAX as a PyTree."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


def replace(obj: T, **changes: Any) -> T:
    """``dataclasses.replace`` re-exported for PyTree dataclasses."""
    return dataclasses.replace(obj, **changes)
