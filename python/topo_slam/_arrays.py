"""Array helpers shared by the worlds, walks and logs: read-only copies, field-by-field
equality, and the checks that turn user input into validated arrays (a bad value raises
``ValueError`` naming the field)."""

from __future__ import annotations

import math
import operator
from dataclasses import fields

import numpy as np

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1


def readonly(a, dtype=None) -> np.ndarray:
    """A read-only copy of ``a``."""
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


def fields_equal(a, b) -> bool:
    """Field-by-field equality; arrays compare by shape and value."""
    if type(a) is not type(b):
        return NotImplemented
    for f in fields(a):
        if not f.compare:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (
                isinstance(x, np.ndarray)
                and isinstance(y, np.ndarray)
                and x.shape == y.shape
                and np.array_equal(x, y)
            ):
                return False
        elif x != y:
            return False
    return True


def array_key(a: np.ndarray) -> tuple:
    return (a.shape, a.tobytes())


def scalar_int(value, name: str, lo: int) -> int:
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    try:
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if not lo <= value <= INT64_MAX:
        raise ValueError(f"{name} must be in {lo}..{INT64_MAX}, got {value}")
    return int(value)


def int_array(value, name: str, length: int | None, lo: int | None) -> np.ndarray:
    """``value`` as a read-only 1-D int64 array (of ``length``), entries ``>= lo``."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must be a 1-D array of integers ({exc})") from None
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        arr = arr.astype(np.int64)
    elif arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}")
    if arr.dtype.kind == "u" and arr.size and int(arr.max()) > INT64_MAX:
        raise ValueError(f"{name} must hold 64-bit signed integers, got {int(arr.max())}")
    arr = arr.astype(np.int64)
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {arr.shape[0]}")
    if lo is not None and arr.size and int(arr.min()) < lo:
        i = int(np.argmin(arr))
        raise ValueError(f"{name} must be >= {lo}, got {int(arr[i])} at index {i}")
    return readonly(arr)


def float_array(value, name: str, shape: tuple) -> np.ndarray:
    """``value`` as a read-only float64 array; ``shape`` entries may be None (any)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must be an array of numbers ({exc})") from None
    if arr.size == 0:
        # An empty input takes the wanted shape when that is empty too (a log of 0 steps).
        own = arr.shape if arr.ndim == len(shape) else (0,) * len(shape)
        target = tuple(o if s is None else s for s, o in zip(shape, own))
        if math.prod(target) == 0:
            arr = arr.reshape(target)
    if arr.size and arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    try:
        arr = arr.astype(np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must hold real numbers ({exc})") from None
    want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        where = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ValueError(f"{name} holds a non-finite value at index {where}")
    return readonly(arr)
