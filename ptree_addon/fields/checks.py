"""Validation shared by the field modules: ``FieldError`` and the checks of grids, numbers,
choices, spacing and clamp ranges, plus the slab row ranges every slab loop walks."""
from __future__ import annotations

import math
import numbers

import numpy as np

from ..core.errors import PTreeError

# Elements per slab scratch buffer: 2 MB float32, stays in cache. slab_rows reads it at every
# call, so a test can shrink it (fields.checks.SLAB) to reach every halo case.
SLAB = 1 << 19


class FieldError(PTreeError):
    """A grid, vector field or option that cannot be turned into an importance or orientation."""


def where(flat_index, shape) -> str:
    """A flat C-order index as the voxel index tuple it names, for error messages."""
    return str(tuple(int(i) for i in np.unravel_index(int(flat_index), shape)))


def check_finite(arr: np.ndarray, name: str) -> None:
    if arr.dtype.kind != "f":
        return
    finite = np.isfinite(arr)
    if finite.all():
        return
    nan = int(np.isnan(arr).sum())
    inf = int(arr.size - np.count_nonzero(finite) - nan)
    first = int(np.argmin(finite.reshape(-1)))      # first False in C order
    raise FieldError(f"{name} has {nan} NaN and {inf} infinite entries; the first is at index "
                     f"{where(first, arr.shape)}; replace them (e.g. np.nan_to_num) first")


def as_array(values, name: str) -> np.ndarray:
    try:
        arr = np.asarray(values)
    except Exception as exc:                         # ragged lists and the like
        raise FieldError(f"{name} cannot be read as an array: {exc}") from None
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise FieldError(f"{name} must be real numbers, got dtype {arr.dtype}")
    return arr


def as_grid(values, name: str = "values") -> np.ndarray:
    """A validated 1-3 D real grid (not copied)."""
    grid = as_array(values, name)
    if not 1 <= grid.ndim <= 3:
        raise FieldError(f"{name} must be a 1-, 2- or 3-D grid (nx[, ny[, nz]]), got shape "
                         f"{grid.shape}")
    if grid.size == 0:
        raise FieldError(f"{name} is empty (shape {grid.shape}); every axis needs >= 1 voxel")
    check_finite(grid, name)
    return grid


def real(x, name: str) -> float:
    # bool is an int to Python but never a sensible width, gamma or spacing
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        raise FieldError(f"{name} must be a real number, got {x!r}")
    v = float(x)
    if not math.isfinite(v):
        raise FieldError(f"{name} must be finite, got {x!r}")
    return v


def positive(x, name: str) -> float:
    v = real(x, name)
    if v <= 0:
        raise FieldError(f"{name} must be > 0, got {x!r}")
    return v


def choice(x, choices, name: str) -> str:
    if not isinstance(x, str) or x not in choices:
        raise FieldError(f"unknown {name} {x!r}: it must be one of {', '.join(choices)}")
    return x


def spacing_per_axis(spacing, ndim: int) -> tuple:
    """``spacing`` (None, one number or one per axis) as ``ndim`` positive floats."""
    if spacing is None:
        return (1.0,) * ndim
    if isinstance(spacing, (numbers.Real, np.generic)) and not isinstance(spacing, str):
        s = positive(spacing, "spacing")
        return (s,) * ndim
    try:
        items = list(spacing)
    except TypeError:
        raise FieldError(f"spacing must be a positive number or {ndim} positive numbers (one per "
                         f"axis), got {spacing!r}") from None
    if len(items) != ndim:
        raise FieldError(f"spacing must have {ndim} entries for a {ndim}-D grid (one per axis), "
                         f"got {len(items)}: {spacing!r}")
    return tuple(positive(v, f"spacing[{a}]") for a, v in enumerate(items))


def clamp_range(clamp):
    """``clamp`` as None or a checked (lo, hi) pair of floats with lo < hi."""
    if clamp is None:
        return None
    try:
        lo, hi = clamp
    except (TypeError, ValueError):
        raise FieldError(f"clamp must be None or a pair (lo, hi), got {clamp!r}") from None
    lo, hi = real(lo, "clamp lo"), real(hi, "clamp hi")
    if not lo < hi:
        raise FieldError(f"clamp needs lo < hi, got ({lo!r}, {hi!r}); swap them or widen the "
                         "range")
    return lo, hi


def slab_rows(n0: int, per_row: int):
    """Row ranges [s, e) on axis 0 whose scratch fits in about ``SLAB`` elements.

    The budget is read from the package at every call, not copied at import, so a test that
    shrinks ``SLAB`` reaches every slab loop.
    """
    m = max(1, min(n0, SLAB // max(per_row, 1)))
    for s in range(0, n0, m):
        yield s, min(s + m, n0)
