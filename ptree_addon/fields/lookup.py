"""Look-ups of a field at index-space points: nearest voxel (``sample_at``), multilinear between
voxel centres (``trilinear_at``) and the corner voxels and weights that interpolation uses."""
from __future__ import annotations

import numpy as np

from .checks import FieldError, as_array, check_finite


def _field_and_points(field, x_index):
    x = as_array(x_index, "x_index")
    if x.ndim != 2 or not 1 <= x.shape[1] <= 3:
        raise FieldError(f"x_index must be an (N, k) array of index-space points with k in 1..3, "
                         f"got shape {x.shape}")
    x = x.astype(np.float64)
    check_finite(x, "x_index")
    k = x.shape[1]
    f = as_array(field, "field")
    if f.ndim not in (k, k + 1):
        raise FieldError(f"field must have {k} axes (scalar) or {k + 1} (vector, components "
                         f"last) for {k}-D points, got shape {f.shape}")
    if any(n == 0 for n in f.shape[:k]):
        raise FieldError(f"field is empty (shape {f.shape})")
    return f, x, k


def _looked_up(vals: np.ndarray, what: str) -> np.ndarray:
    # the field is not scanned whole on every call; only what was read is checked
    if vals.dtype.kind == "f" and not np.isfinite(vals).all():
        row = int(np.argmin(np.isfinite(vals).reshape(len(vals), -1).all(axis=1)))
        raise FieldError(f"{what} read a NaN or infinite field entry for point {row}; clean the "
                         "field first")
    return vals


def sample_at(field, x_index) -> np.ndarray:
    """Nearest-voxel look-up of ``field`` at (N, k) index-space points.

    The voxel is floor(x) per axis, clipped to the grid (so x = n, the far face, is the last
    voxel). ``field`` has k axes (scalar: returns (N,)) or k + 1 (vector, components last: returns
    (N, c)); its dtype is kept.
    """
    f, x, k = _field_and_points(field, x_index)
    idx = tuple(np.clip(np.floor(x[:, a]), 0, f.shape[a] - 1).astype(np.intp) for a in range(k))
    return _looked_up(f[idx], "sample_at")


def corners(shape, x: np.ndarray):
    """The 2^k voxel-centre corners around each (N, k) point and their multilinear weights:
    a list of ((N, k) voxel indices, (N,) weights). Beyond the outermost centres the point is
    clamped, so weights stay in [0, 1] and sum to 1."""
    k = x.shape[1]
    lo, t = [], []
    for a in range(k):
        n = shape[a]
        u = np.clip(x[:, a] - 0.5, 0.0, n - 1)
        i0 = np.minimum(np.floor(u), max(n - 2, 0)).astype(np.intp)
        lo.append(i0)
        t.append(u - i0)
    out = []
    for corner in range(1 << k):                         # 2^k corners, vectorised over points
        idx = np.empty((x.shape[0], k), dtype=np.intp)
        w = np.ones(x.shape[0])
        for a in range(k):
            up = (corner >> a) & 1
            idx[:, a] = np.minimum(lo[a] + up, shape[a] - 1)
            w *= t[a] if up else 1.0 - t[a]
        out.append((idx, w))
    return out


def trilinear_at(field, x_index) -> np.ndarray:
    """Multilinear interpolation of ``field`` at (N, k) index-space points, float32.

    Samples sit at voxel centres (voxel j at j + 0.5); beyond the outermost centres the value is
    held (clamped), so the result stays within the field's range. Scalar fields give (N,), vector
    fields (components last) (N, c); k = 1 (linear), 2 (bilinear) or 3 (trilinear).
    """
    f, x, k = _field_and_points(field, x_index)
    tail = f.shape[k:]
    # one flat gather per corner (cheaper than a k-array fancy index); float64 weights and
    # sum, so constant fields stay exact and results stay within the field's range
    strides = np.cumprod((1,) + f.shape[:k][::-1])[:k][::-1].astype(np.intp)
    flat = f.reshape((-1,) + tail)
    acc = np.zeros((x.shape[0],) + tail, dtype=np.float64)
    for idx, w in corners(f.shape, x):
        acc += flat[idx @ strides] * w.reshape((-1,) + (1,) * len(tail))
    # a NaN or inf read anywhere (even at weight 0) leaves a non-finite sum
    return _looked_up(acc, "trilinear_at").astype(np.float32)
