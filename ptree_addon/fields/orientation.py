"""Per-voxel glyph directions: the Zucker-Hummel gradient, a given vector field, or none."""
from __future__ import annotations

import numpy as np

from .checks import FieldError, as_array, as_grid, check_finite, choice
from .gradient import zucker_hummel_gradient

ORIENT = ("GRADIENT", "VECTOR", "NONE")


def orientation(values=None, mode: str = "GRADIENT", *, vectors=None, spacing=None):
    """Per-voxel glyph directions, or None.

    "GRADIENT": ``zucker_hummel_gradient(values, spacing)`` (values.shape + (ndim,), float32; a
    2D grid gives 2-component in-plane directions). "VECTOR": ``vectors`` itself, an (..., 3)
    array (e.g. ``Grid.vectors``), checked finite and, when ``values`` is given, on the same
    voxels; returned as float32 (the same array if it already is). "NONE": None (the inputs are
    not looked at). ``vectors`` is ignored by "GRADIENT", ``spacing`` by "VECTOR".
    """
    mode = choice(mode, ORIENT, "orientation mode")
    if mode == "NONE":
        return None
    if mode == "GRADIENT":
        if values is None:
            raise FieldError("orientation mode 'GRADIENT' needs values (the scalar grid); pass "
                             "values=..., or use mode 'VECTOR' with vectors=... or 'NONE'")
        return zucker_hummel_gradient(values, spacing)
    if vectors is None:
        raise FieldError("orientation mode 'VECTOR' needs vectors=... (an (..., 3) array); use "
                         "mode 'GRADIENT' to derive directions from the values")
    vec = as_array(vectors, "vectors")
    if vec.ndim < 2 or vec.ndim > 4 or vec.shape[-1] != 3:
        raise FieldError(f"vectors must have shape (nx[, ny[, nz]], 3), got {vec.shape}")
    if values is not None:
        grid = as_grid(values)
        if vec.shape[:-1] != grid.shape:
            raise FieldError(f"vectors must lie on the values' voxels: shape {grid.shape + (3,)}, "
                             f"got {vec.shape}")
    if vec.size == 0:
        raise FieldError(f"vectors is empty (shape {vec.shape})")
    with np.errstate(over="ignore"):
        vec = np.asarray(vec, dtype=np.float32)       # a float64 overflow shows up as inf below
    check_finite(vec, "vectors (as float32)")
    return vec
