"""Structural equality of flexsync's frozen dataclasses, which hold NumPy arrays."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np


def same(a, b) -> bool:
    """Whether ``a`` and ``b`` hold the same values: arrays elementwise (shape included),
    dataclasses field by field (of the same class), sequences and mappings item by
    item, numbers by value (a float and a float64 alike)."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(a, b))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        )
    if isinstance(a, Mapping):
        return isinstance(b, Mapping) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return (
            isinstance(b, tuple | list)
            and len(a) == len(b)
            and all(same(x, y) for x, y in zip(a, b, strict=True))
        )
    numbers = int | float | np.number
    if isinstance(a, numbers) and isinstance(b, numbers):
        return bool(a == b)
    return type(a) is type(b) and bool(a == b)
