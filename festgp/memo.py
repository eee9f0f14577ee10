"""Bounded memo of compiled functions, keyed by the value of their parameters.

A controller built twice from the same vehicle file (a new race of a sweep, a restarted node)
holds equal parameters in new objects; keying the compiled problem on :func:`value_key` instead
of the objects' identity reuses the compiled code, and the least recently used entries are
dropped beyond ``maxsize``, so a long sweep does not keep every compiled variant alive.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

import jax
import numpy as np


def value_key(tree: Any) -> tuple:
    """A hashable key equal for PyTrees of the same structure, static settings, leaf dtypes,
    shapes and values (bit for bit)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    arrays = [np.asarray(v) for v in leaves]
    return treedef, tuple((a.dtype.str, a.shape, a.tobytes()) for a in arrays)


class BoundedCache:
    """``get(key, make)``: the cached value of ``key``, else ``make()`` stored under it; at most
    ``maxsize`` entries, the least recently used dropped first."""

    def __init__(self, maxsize: int):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._data: OrderedDict[Hashable, Any] = OrderedDict()
        self.misses = 0

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        if key in self._data:
            self._data.move_to_end(key)
            return self._data[key]
        self.misses += 1
        value = make()
        self._data[key] = value
        while len(self._data) > self.maxsize:
            self._data.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._data)

    def clear(self) -> None:
        self._data.clear()
