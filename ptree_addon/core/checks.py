"""Argument checks at the core's border: each turns bad input into a ``PTreeError`` that names the
offending value and, where there is one, the way out; each returns the checked array."""
from __future__ import annotations

import numpy as np

from .errors import PTreeError
from .patterns import ONE_MINUS_EPSILON


def _describe_index(flat_index: int, shape) -> str:
    return str(tuple(int(i) for i in np.unravel_index(flat_index, shape)))


def grid_values(values) -> np.ndarray:
    """A non-negative, finite, not all-zero real grid of at least one axis (float32/64)."""
    try:
        grid = np.asarray(values)
    except Exception as exc:                                   # ragged lists and the like
        raise PTreeError(f"values cannot be read as an array: {exc}") from None
    if grid.dtype == object or grid.dtype.kind not in "biuf":
        raise PTreeError(f"values must be real numbers, got dtype {grid.dtype}")
    if grid.ndim == 0:
        raise PTreeError("values is a 0-d scalar; a grid needs at least one axis (k >= 1)")
    if grid.size == 0:
        raise PTreeError(f"values is empty (shape {grid.shape}); every axis needs >= 1 voxel")
    if grid.dtype.kind == "b" or grid.dtype.itemsize < 4 or grid.dtype.kind in "iu":
        grid = grid.astype(np.float64)
    if grid.dtype.kind == "f":
        finite = np.isfinite(grid)
        if not finite.all():
            nan = int(np.isnan(grid).sum())
            inf = int(grid.size - finite.sum() - nan)
            first = int(np.flatnonzero(~finite.reshape(-1))[0])
            raise PTreeError(
                f"values has {nan} NaN and {inf} infinite entries; the first is at index "
                f"{_describe_index(first, grid.shape)}; replace them (e.g. np.nan_to_num) first")
    negative = grid < 0
    if negative.any():
        count = int(negative.sum())
        first = int(np.flatnonzero(negative.reshape(-1))[0])
        raise PTreeError(
            f"values has {count} negative entries (minimum {float(grid.min())!r}, first at "
            f"{_describe_index(first, grid.shape)}); an importance must be >= 0: take "
            "np.abs or np.clip(values, 0, None) first")
    if not grid.any():
        raise PTreeError(f"values is all zero (shape {grid.shape}): nothing to sample")
    return grid


def tolerance(value) -> float:
    try:
        tol = float(value)
    except (TypeError, ValueError):
        raise PTreeError(f"tolerance must be a number, got {value!r}") from None
    if not np.isfinite(tol) or tol < 0:
        raise PTreeError(f"tolerance must be finite and >= 0, got {value!r}")
    return tol


def uniforms(u, width: int, what: str = "u") -> np.ndarray:
    """(N, width) uniforms in [0, 1]; 1.0 is clamped to the largest double below 1."""
    try:
        arr = np.asarray(u, dtype=np.float64)
    except (TypeError, ValueError):
        raise PTreeError(f"{what} must be an (N, {width}) array of numbers") from None
    if arr.ndim == 1 and width == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != width:
        raise PTreeError(f"{what} must have shape (N, {width}), got {arr.shape}")
    if not arr.size:
        return arr
    low, high = arr.min(), arr.max()             # NaN makes both comparisons false
    if not (low >= 0.0 and high <= 1.0):
        bad = ~((arr >= 0.0) & (arr <= 1.0))
        first = int(np.flatnonzero(bad.reshape(-1))[0])
        raise PTreeError(f"{what} must lie in [0, 1]; {int(bad.sum())} entries do not, the "
                         f"first is {float(arr.reshape(-1)[first])!r} at row {first // width}")
    if high < 1.0:
        return arr                               # read only by the callers: no copy
    # 1.0 is allowed and means the top of the interval: clamp to the largest double below 1.
    return np.minimum(arr, ONE_MINUS_EPSILON)


def points(x, k: int) -> np.ndarray:
    """(N, k) world points without NaN (one point may be given as a length-k vector)."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise PTreeError(f"x must be an (N, {k}) array of numbers") from None
    if arr.ndim == 1 and arr.shape[0] == k:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != k:
        raise PTreeError(f"x must have shape (N, {k}), got {arr.shape}")
    if np.isnan(arr).any():
        raise PTreeError(f"x has {int(np.isnan(arr).sum())} NaN entries")
    return arr


def fixed(value, box):
    """{axis: voxel index} of the fixed axes of ``value`` (length k, NaN for a free axis, a world
    coordinate inside ``box`` for a fixed one), and ``value`` as a float array."""
    k = box.k
    try:
        f = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise PTreeError(f"fixed must be {k} numbers (NaN for a free axis), "
                         f"got {value!r}") from None
    if f.shape != (k,):
        raise PTreeError(f"fixed must have length {k} (NaN for a free axis), "
                         f"got {np.shape(value)}")
    out = {}
    for a in range(k):
        c = f[a]
        if np.isnan(c):
            continue
        low, high = box.bounds[a]
        if not (low <= c <= high):
            raise PTreeError(f"fixed coordinate {float(c)!r} on axis {a} is outside the box "
                             f"[{float(low)!r}, {float(high)!r}]")
        out[a] = int(box.axis_index(a, np.array([c]))[0])
    return out, f


def zero_plane_message(f) -> str:
    desc = ", ".join(f"axis {a} = {float(f[a])!r}" for a in range(len(f)) if not np.isnan(f[a]))
    return (f"the slice {desc} passes through zero mass: no conditional distribution "
            "exists there; move the slice to where the importance is positive")


def slab_axis(axis, k: int) -> int:
    """The slab's axis as an int in [0, k), for a grid of k >= 2 axes."""
    if k < 2:
        raise PTreeError("a slab needs a grid of 2 or more dimensions")
    if isinstance(axis, (bool, np.bool_)) or not isinstance(axis, (int, np.integer)) \
            or not 0 <= int(axis) < k:
        raise PTreeError(f"the slab's axis must be an integer in [0, {k}), got {axis!r}")
    return int(axis)
