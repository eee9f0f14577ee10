"""Bounded memo of compiled functions, keyed by the structure or the value of their parameters.

Parameters that are arguments of a compiled function (the vehicle of the MPC's QP assembly and
delay prediction) key it by :func:`structure_key`: a fitted car, a new grip or a restarted node
reuses the compiled code. Parameters compiled in as constants key it by :func:`value_key`. The
least recently used entries are dropped beyond ``maxsize``, so a long sweep does not keep every
compiled variant alive.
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


def structure_key(tree: Any) -> tuple:
    """A hashable key equal for PyTrees of the same structure, static settings, leaf dtypes and
    shapes, and the same exactly-zero leaves (a zero coefficient can remove a Jacobian entry
    that a sparsity pattern detected with it leaves out); the values may differ."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    arrays = [np.asarray(v) for v in leaves]
    return treedef, tuple((a.dtype.str, a.shape, bool(np.all(a == 0))) for a in arrays)


_DEVICE: OrderedDict[int, tuple[Any, Any]] = OrderedDict()


def device_tree(tree: Any, maxsize: int = 16) -> Any:
    """``tree`` with its leaves as JAX arrays, converted once per object (for the ``maxsize``
    objects used last): a compiled function that takes parameters as an argument is then called
    without converting their leaves again."""
    hit = _DEVICE.get(id(tree))
    if hit is not None and hit[0] is tree:
        _DEVICE.move_to_end(id(tree))
        return hit[1]
    converted = jax.tree_util.tree_map(jax.numpy.asarray, tree)
    _DEVICE[id(tree)] = (tree, converted)  # the object is kept, so its id stays its own
    while len(_DEVICE) > maxsize:
        _DEVICE.popitem(last=False)
    return converted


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
