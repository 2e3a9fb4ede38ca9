"""Scalar grid -> the importance the probability tree samples and the directions glyphs take.

McCool & Harwood, "Probability Trees" (GI '97), section 9: the importance is the scalar value
(Figure 9), a Gaussian band about an isovalue (Figure 10), or the gradient magnitude; glyphs are
oriented by the gradient "estimated according to the 3x3 operator given in [26]" (Zucker & Hummel,
"A three dimensional edge operator", PAMI 3(3), 1981).

Conventions (the same as ``ptree_addon.io.grid.Grid``):

* A grid is a dense numpy array of shape (nx,), (nx, ny) or (nx, ny, nz), axis 0 = x. Voxel
  (i, j, k) spans [i, i+1) x [j, j+1) x [k, k+1) in index space, so its centre is at
  (i + 0.5, j + 0.5, k + 0.5). A per-voxel quantity (value, gradient) belongs to the centre.
* ``spacing`` is the voxel size per axis in world units (a number or one per axis; default 1).
  Gradients are per world unit: d/dx = (d/di) / spacing_x.
* Outputs are float32 (the add-on's grid type); arithmetic that could overflow or lose the
  answer in float32 is done in float64 and then stored.
* The sampler normalises the importance itself, so its overall scale does not matter: only its
  shape (ratios between voxels) changes where glyphs land.
* Bad input raises ``FieldError`` (a ``PTreeError``, hence a ``ValueError``) naming the bad value
  and the way out. NaN or infinite input is always an error, never silently propagated.

Large grids are processed in slabs along axis 0, so besides the result only a few megabytes of
scratch are used (a 256^3 gradient needs its 192 MB output and little else).
"""
from __future__ import annotations

import math
import numbers

import numpy as np

from .core.errors import PTreeError

__all__ = ["FieldError", "IMPORTANCE", "NEGATIVES", "ORIENT", "importance",
           "zucker_hummel_gradient", "orientation", "sample_at", "trilinear_at", "gradient_at"]

IMPORTANCE = ("VALUE", "ISOSURFACE", "GRADIENT")
NEGATIVES = ("ABS", "CLIP", "ERROR")
ORIENT = ("GRADIENT", "VECTOR", "NONE")

_SLAB = 1 << 19          # elements per slab scratch buffer: 2 MB float32, stays in cache
_F32_SAFE = 1e36         # |values| up to this leave the float32 gradient's intermediates finite


class FieldError(PTreeError):
    """A grid, vector field or option that cannot be turned into an importance or orientation."""


# ------------------------------------------------------------------------------- validation
def _where(flat_index, shape) -> str:
    return str(tuple(int(i) for i in np.unravel_index(int(flat_index), shape)))


def _check_finite(arr: np.ndarray, name: str) -> None:
    if arr.dtype.kind != "f":
        return
    finite = np.isfinite(arr)
    if finite.all():
        return
    nan = int(np.isnan(arr).sum())
    inf = int(arr.size - np.count_nonzero(finite) - nan)
    first = int(np.argmin(finite.reshape(-1)))      # first False in C order
    raise FieldError(f"{name} has {nan} NaN and {inf} infinite entries; the first is at index "
                     f"{_where(first, arr.shape)}; replace them (e.g. np.nan_to_num) first")


def _as_array(values, name: str) -> np.ndarray:
    try:
        arr = np.asarray(values)
    except Exception as exc:                         # ragged lists and the like
        raise FieldError(f"{name} cannot be read as an array: {exc}") from None
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise FieldError(f"{name} must be real numbers, got dtype {arr.dtype}")
    return arr


def _as_grid(values, name: str = "values") -> np.ndarray:
    """A validated 1-3 D real grid (not copied)."""
    grid = _as_array(values, name)
    if not 1 <= grid.ndim <= 3:
        raise FieldError(f"{name} must be a 1-, 2- or 3-D grid (nx[, ny[, nz]]), got shape "
                         f"{grid.shape}")
    if grid.size == 0:
        raise FieldError(f"{name} is empty (shape {grid.shape}); every axis needs >= 1 voxel")
    _check_finite(grid, name)
    return grid


def _real(x, name: str) -> float:
    # bool is an int to Python but never a sensible width, gamma or spacing
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        raise FieldError(f"{name} must be a real number, got {x!r}")
    v = float(x)
    if not math.isfinite(v):
        raise FieldError(f"{name} must be finite, got {x!r}")
    return v


def _positive(x, name: str) -> float:
    v = _real(x, name)
    if v <= 0:
        raise FieldError(f"{name} must be > 0, got {x!r}")
    return v


def _choice(x, choices, name: str) -> str:
    if not isinstance(x, str) or x not in choices:
        raise FieldError(f"unknown {name} {x!r}: it must be one of {', '.join(choices)}")
    return x


def _spacing(spacing, ndim: int) -> tuple:
    if spacing is None:
        return (1.0,) * ndim
    if isinstance(spacing, (numbers.Real, np.generic)) and not isinstance(spacing, str):
        s = _positive(spacing, "spacing")
        return (s,) * ndim
    try:
        items = list(spacing)
    except TypeError:
        raise FieldError(f"spacing must be a positive number or {ndim} positive numbers (one per "
                         f"axis), got {spacing!r}") from None
    if len(items) != ndim:
        raise FieldError(f"spacing must have {ndim} entries for a {ndim}-D grid (one per axis), "
                         f"got {len(items)}: {spacing!r}")
    return tuple(_positive(v, f"spacing[{a}]") for a, v in enumerate(items))


def _clamp(clamp):
    if clamp is None:
        return None
    try:
        lo, hi = clamp
    except (TypeError, ValueError):
        raise FieldError(f"clamp must be None or a pair (lo, hi), got {clamp!r}") from None
    lo, hi = _real(lo, "clamp lo"), _real(hi, "clamp hi")
    if not lo < hi:
        raise FieldError(f"clamp needs lo < hi, got ({lo!r}, {hi!r}); swap them or widen the "
                         "range")
    return lo, hi


def _slabs(n0: int, per_row: int):
    """Row ranges [s, e) on axis 0 whose scratch fits in about _SLAB elements."""
    m = max(1, min(n0, _SLAB // max(per_row, 1)))
    for s in range(0, n0, m):
        yield s, min(s + m, n0)


# ------------------------------------------------------------------------- Zucker-Hummel
def _zh_weights(ndim: int, spacing: tuple):
    """Per axis (w0, r_edge, r_corner): the derivative is w0 * (C + r_e * (E + r_c * K)).

    C, E and K are the central differences f(+1) - f(-1) along the axis summed over the centre,
    edge and corner neighbours of the cross-section. Zucker-Hummel weights each neighbour by
    x/|r|: 1, 1/sqrt(2), 1/sqrt(3) in 3D; 1, 1/sqrt(2) in 2D. w0 = 1 / (2 * sum of weights *
    spacing) makes a linear ramp exact.
    """
    if ndim == 3:
        total = 1.0 + 4.0 / math.sqrt(2.0) + 4.0 / math.sqrt(3.0)
        r_e, r_c = 1.0 / math.sqrt(2.0), math.sqrt(2.0) / math.sqrt(3.0)
    elif ndim == 2:
        total = 1.0 + 2.0 / math.sqrt(2.0)
        r_e, r_c = 1.0 / math.sqrt(2.0), 0.0
    else:
        total, r_e, r_c = 1.0, 0.0, 0.0
    return [(1.0 / (2.0 * total * h), r_e, r_c) for h in spacing]


def _sl(nd: int, axis: int, s) -> tuple:
    t = [slice(None)] * nd
    t[axis] = s
    return tuple(t)


def _view(buf: np.ndarray, shape) -> np.ndarray:
    return buf[:int(np.prod(shape))].reshape(shape)


def _gradient_slabs(grid: np.ndarray, spacing: tuple, dst=None, dst_dtype=np.float32):
    """Yield (s, e, g) with g the ZH gradient of rows s:e (shape (e-s,) + rest + (ndim,)).

    ``dst`` given: g is dst[s:e], written in place. Otherwise g is a reused scratch array of
    ``dst_dtype``. The halo is filled per slab by edge replication, so no padded copy of the whole
    grid is ever made.
    """
    nd, shape = grid.ndim, grid.shape
    n0, rest = shape[0], shape[1:]
    big = max(float(grid.max()), -float(grid.min()))
    # float32 is exact enough for differences of float32 data; wider or huge data goes float64
    work = (np.float32 if np.result_type(grid.dtype, np.float32) == np.float32
            and big <= _F32_SAFE else np.float64)
    padded_rest = tuple(n + 2 for n in rest)
    rows = list(_slabs(n0, int(np.prod(padded_rest))))
    m = max(e - s for s, e in rows)
    q = np.empty((m + 2,) + padded_rest, dtype=work)
    scratch = [np.empty(q.size, dtype=work) for _ in range(3)]
    if dst is None:
        scratch_g = np.empty((m,) + rest + (nd,), dtype=dst_dtype)
    weights = [tuple(work(w) for w in ws) for ws in _zh_weights(nd, spacing)]
    two = work(2)
    interior = tuple(slice(1, -1) for _ in rest)

    for s, e in rows:
        k = e - s
        qv = q[:k + 2]
        # halo rows s-1 and e replicate the edge rows where they fall outside the grid
        src0, src1 = max(s - 1, 0), min(e + 1, n0)
        r0 = src0 - (s - 1)
        qv[(slice(r0, r0 + src1 - src0),) + interior] = grid[src0:src1]
        if s == 0:
            qv[0] = qv[1]
        if e == n0:
            qv[k + 1] = qv[k]
        for b in range(1, nd):                       # sequential per axis = np.pad mode="edge"
            qv[_sl(nd, b, 0)] = qv[_sl(nd, b, 1)]
            qv[_sl(nd, b, -1)] = qv[_sl(nd, b, -2)]
        g = dst[s:e] if dst is not None else scratch_g[:k]

        for a in range(nd):
            w0, r_e, r_c = weights[a]
            dshape = list(qv.shape)
            dshape[a] -= 2
            d = _view(scratch[0], dshape)
            np.subtract(qv[_sl(nd, a, slice(2, None))], qv[_sl(nd, a, slice(None, -2))], out=d)
            others = [b for b in range(nd) if b != a]
            ga = g[..., a]
            if not others:
                np.multiply(d, w0, out=ga)
            elif len(others) == 1:
                (b,) = others
                cshape = list(dshape)
                cshape[b] -= 2
                c = _view(scratch[1], cshape)
                np.add(d[_sl(nd, b, slice(None, -2))], d[_sl(nd, b, slice(2, None))], out=c)
                c *= r_e
                c += d[_sl(nd, b, slice(1, -1))]
                np.multiply(c, w0, out=ga)
            else:
                p, r = others
                ashape = list(dshape)
                ashape[p] -= 2
                sums = _view(scratch[1], ashape)         # neighbours along p, halo on r kept
                np.add(d[_sl(nd, p, slice(None, -2))], d[_sl(nd, p, slice(2, None))], out=sums)
                dc = d[_sl(nd, p, slice(1, -1))]
                cshape = list(ashape)
                cshape[r] -= 2
                c = _view(scratch[2], cshape)
                np.add(sums[_sl(nd, r, slice(None, -2))], sums[_sl(nd, r, slice(2, None))],
                       out=c)                            # the 4 corners
                c *= r_c
                c += sums[_sl(nd, r, slice(1, -1))]      # the 4 edges
                c += dc[_sl(nd, r, slice(None, -2))]
                c += dc[_sl(nd, r, slice(2, None))]
                c *= r_e
                c += dc[_sl(nd, r, slice(1, -1))]        # the centre
                np.multiply(c, w0, out=ga)
            # Replication makes the face difference f1 - f0 over a step of 1, not 2: double it
            # so the faces get the one-sided derivative (exact for ramps, not halved).
            if shape[a] >= 2:
                # (slices, not integers: a 1D face would be a scalar copy, not a view)
                if a > 0 or s == 0:
                    face = ga[_sl(nd, a, slice(0, 1))]
                    face *= two
                if a > 0 or e == n0:
                    face = ga[_sl(nd, a, slice(-1, None))]
                    face *= two
        if not np.isfinite(g).all():
            raise FieldError(
                f"the gradient of rows {s}:{e} overflows {np.dtype(g.dtype).name} (values up to "
                f"{big!r}, spacing {spacing}); rescale the values or use a larger spacing")
        yield s, e, g


def zucker_hummel_gradient(values, spacing=None) -> np.ndarray:
    """The Zucker-Hummel gradient of a 1-3 D grid: float32 of shape values.shape + (ndim,).

    3D: for d/dx, the central difference f(x+1) - f(x-1) is summed over the 3x3 cross-section in
    (y, z) with weights 1 (centre), 1/sqrt(2) (the 4 edge neighbours), 1/sqrt(3) (the 4 corners),
    i.e. each neighbour weighted by x/|r|; likewise for y and z. 2D: the 3x3 analogue (centre 1,
    corners 1/sqrt(2)). 1D: the central difference. The sums are normalised so that a linear ramp
    a*x + b*y + c*z gives exactly (a, b, c) with spacing 1, and divided by ``spacing`` per axis
    (gradient per world unit).

    Boundaries: the grid is extended by replicating its edge voxels. Across the derivative axis
    that only feeds the smoothing; along it, the face voxels' difference f1 - f0 (what
    replication leaves) is taken over its true step of 1, i.e. a one-sided difference, so ramps
    stay exact up to the faces. An axis of one voxel has derivative 0.
    """
    grid = _as_grid(values)
    h = _spacing(spacing, grid.ndim)
    out = np.empty(grid.shape + (grid.ndim,), dtype=np.float32)
    with np.errstate(over="ignore", invalid="ignore"):    # overflow is reported per slab
        for _ in _gradient_slabs(grid, h, dst=out):
            pass
    return out


# ------------------------------------------------------------------------------ importance
def importance(values, mode: str = "VALUE", *, iso_value=0.5, iso_width=0.1, clamp=None,
               gamma=1.0, negatives: str = "CLIP", spacing=None) -> np.ndarray:
    """The importance to sample: float32, non-negative, finite, of the same shape as ``values``.

    ``mode``:
      * "VALUE": the value itself (Figure 9), after the ``negatives`` policy: "ABS" takes |v|,
        "CLIP" max(v, 0), "ERROR" raises FieldError naming the count, the first negative index and
        the most negative value.
      * "ISOSURFACE": a Gaussian band about the isovalue (Figure 10),
        exp(-((v - iso_value) / iso_width)^2 / 2); ``iso_width`` > 0 in the data's units (the band
        falls to half its peak at iso_value +- iso_width * sqrt(2 ln 2)).
      * "GRADIENT": the magnitude of ``zucker_hummel_gradient(values, spacing)``.
    For ISOSURFACE and GRADIENT the result is non-negative whatever the sign of the data, so
    ``negatives`` does not apply (it is still validated).

    Remap, after the mode: ``clamp=(lo, hi)`` maps [lo, hi] linearly onto [0, 1], clipping outside;
    then ``gamma`` (> 0) raises to x**gamma. Without clamp, and gamma != 1, the gamma is applied
    to x / max(x) so that it shapes the contrast rather than the units. The sampler normalises the
    importance, so its overall scale does not matter.

    An all-zero result is returned as is (float32 zeros); the tree refuses it with its own error.
    """
    grid = _as_grid(values)
    mode = _choice(mode, IMPORTANCE, "importance mode")
    negatives = _choice(negatives, NEGATIVES, "negatives policy")
    iso_value = _real(iso_value, "iso_value")
    iso_width = _positive(iso_width, "iso_width")
    lohi = _clamp(clamp)
    gamma = _positive(gamma, "gamma")
    h = _spacing(spacing, grid.ndim)

    if mode == "VALUE" and negatives == "ERROR":
        neg = grid < 0
        count = int(np.count_nonzero(neg))
        if count:
            first = int(np.argmax(neg.reshape(-1)))
            low = int(np.argmin(grid.reshape(-1)))
            raise FieldError(
                f"values has {count} negative entries; the first is at index "
                f"{_where(first, grid.shape)}, the most negative is {float(grid.flat[low])!r} at "
                f"{_where(low, grid.shape)}; use negatives='ABS' or 'CLIP', or shift the data")

    out = np.empty(grid.shape, dtype=np.float32)
    per_row = int(np.prod(grid.shape[1:]))

    def remap(x: np.ndarray) -> np.ndarray:              # float64 in, float64 out
        if lohi is not None:
            lo, hi = lohi
            x = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
            if gamma != 1.0:
                x = x ** gamma
        return x

    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        if mode == "GRADIENT":
            for s, e, g in _gradient_slabs(grid, h, dst_dtype=np.float64):
                out[s:e] = remap(np.sqrt(np.einsum("...i,...i->...", g, g)))
                _check_slab(out, s, e, f"the gradient magnitude (spacing {h})")
        else:
            for s, e in _slabs(grid.shape[0], per_row):
                x = grid[s:e].astype(np.float64)
                if mode == "ISOSURFACE":
                    x -= iso_value
                    x /= iso_width                # not * (1/w): a tiny w would make 0 * inf
                    np.square(x, out=x)
                    x *= -0.5
                    np.exp(x, out=x)
                elif negatives == "ABS":
                    np.abs(x, out=x)
                else:                                     # CLIP; ERROR has passed the check
                    np.maximum(x, 0.0, out=x)
                out[s:e] = remap(x)
                _check_slab(out, s, e, "the importance")

        if lohi is None and gamma != 1.0:
            top = float(out.max())
            if top > 0:
                for s, e in _slabs(grid.shape[0], per_row):
                    x = out[s:e].astype(np.float64)
                    x /= top
                    out[s:e] = x ** gamma
    return out


def _check_slab(out: np.ndarray, s: int, e: int, what: str) -> None:
    # only float64 data beyond float32's range (or a tiny spacing) can get here
    if not np.isfinite(out[s:e]).all():
        raise FieldError(f"{what} exceeds the float32 range in rows {s}:{e}; rescale the values "
                         "or give clamp=(lo, hi)")


# ----------------------------------------------------------------------------- orientation
def orientation(values=None, mode: str = "GRADIENT", *, vectors=None, spacing=None):
    """Per-voxel glyph directions, or None.

    "GRADIENT": ``zucker_hummel_gradient(values, spacing)`` (values.shape + (ndim,), float32; a
    2D grid gives 2-component in-plane directions). "VECTOR": ``vectors`` itself, an (..., 3)
    array (e.g. ``Grid.vectors``), checked finite and, when ``values`` is given, on the same
    voxels; returned as float32 (the same array if it already is). "NONE": None (the inputs are
    not looked at). ``vectors`` is ignored by "GRADIENT", ``spacing`` by "VECTOR".
    """
    mode = _choice(mode, ORIENT, "orientation mode")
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
    vec = _as_array(vectors, "vectors")
    if vec.ndim < 2 or vec.ndim > 4 or vec.shape[-1] != 3:
        raise FieldError(f"vectors must have shape (nx[, ny[, nz]], 3), got {vec.shape}")
    if values is not None:
        grid = _as_grid(values)
        if vec.shape[:-1] != grid.shape:
            raise FieldError(f"vectors must lie on the values' voxels: shape {grid.shape + (3,)}, "
                             f"got {vec.shape}")
    if vec.size == 0:
        raise FieldError(f"vectors is empty (shape {vec.shape})")
    with np.errstate(over="ignore"):
        vec = np.asarray(vec, dtype=np.float32)       # a float64 overflow shows up as inf below
    _check_finite(vec, "vectors (as float32)")
    return vec


# -------------------------------------------------------------------------------- look-ups
def _field_and_points(field, x_index):
    x = _as_array(x_index, "x_index")
    if x.ndim != 2 or not 1 <= x.shape[1] <= 3:
        raise FieldError(f"x_index must be an (N, k) array of index-space points with k in 1..3, "
                         f"got shape {x.shape}")
    x = x.astype(np.float64)
    _check_finite(x, "x_index")
    k = x.shape[1]
    f = _as_array(field, "field")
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


def _corners(shape, x: np.ndarray):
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
    for idx, w in _corners(f.shape, x):
        acc += flat[idx @ strides] * w.reshape((-1,) + (1,) * len(tail))
    # a NaN or inf read anywhere (even at weight 0) leaves a non-finite sum
    return _looked_up(acc, "trilinear_at").astype(np.float32)


def _zh_at_voxels(f: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The Zucker-Hummel gradient (per index step) at voxels ``idx`` (M, k) only: the same
    operator and face rule as :func:`zucker_hummel_gradient`, without computing the field."""
    k = f.ndim
    n = np.array(f.shape)
    out = np.zeros((idx.shape[0], k), dtype=np.float64)
    offsets = np.array(np.meshgrid(*([[-1, 0, 1]] * k), indexing="ij")).reshape(k, -1).T
    for a in range(k):
        num = np.zeros(idx.shape[0])
        wsum = 0.0
        for o in offsets:
            if o[a] != 0:
                continue
            # weight 1 / distance of the (+-1 along a, o across) neighbours: 1, 1/sqrt2, 1/sqrt3
            w = 1.0 / math.sqrt(1.0 + float(np.sum(o != 0)))
            wsum += w
            base = np.clip(idx + o, 0, n - 1)
            hi_, lo_ = base.copy(), base.copy()
            hi_[:, a] = np.minimum(idx[:, a] + 1, n[a] - 1)
            lo_[:, a] = np.maximum(idx[:, a] - 1, 0)
            num += w * (f[tuple(hi_.T)].astype(np.float64) - f[tuple(lo_.T)].astype(np.float64))
        d = num / (2.0 * wsum)
        # at a face the difference spans one step, not two: a one-sided difference
        if n[a] > 1:
            face = (idx[:, a] == 0) | (idx[:, a] == n[a] - 1)
            d[face] *= 2.0
        else:
            d[:] = 0.0
        out[:, a] = d
    return out


def whole_gradient_pays(n_points: int, shape) -> bool:
    """Whether the whole gradient field is cheaper than ``n_points`` point-wise gradients: once
    the points' 2^k corner voxels would be more than 1/200 of the grid (point-wise costs ~1.5 us
    per voxel touched, the whole field ~10 ns per voxel)."""
    return n_points * (1 << len(shape)) * 200 > int(np.prod(shape))


def gradient_at(values, x_index, spacing=None) -> np.ndarray:
    """The Zucker-Hummel gradient at (N, k) index-space points, interpolated multilinearly
    between voxel centres (as :func:`trilinear_at` of :func:`zucker_hummel_gradient`), float32
    (N, k), per world unit given ``spacing``.

    Only the voxels the points touch are differentiated, so a few thousand glyphs on a large
    grid cost a few thousand operator evaluations, not a gradient field the size of the grid
    (which is made instead when the points would touch more than 1/200 of the voxels:
    point-wise costs ~1.5 us per voxel, the field ~10 ns).
    """
    f = _as_grid(values)
    x = _as_array(x_index, "x_index")
    k = f.ndim
    if x.ndim != 2 or x.shape[1] != k:
        raise FieldError(f"x_index must be (N, {k}) for a {k}-D grid, got shape {x.shape}")
    x = x.astype(np.float64)
    _check_finite(x, "x_index")
    sp = np.array(_spacing(spacing, k), dtype=np.float64)
    if whole_gradient_pays(x.shape[0], f.shape):
        return trilinear_at(zucker_hummel_gradient(f, spacing), x)
    pairs = _corners(f.shape, x)
    corners = [idx for idx, _ in pairs]
    weights = [w for _, w in pairs]
    allidx = np.concatenate(corners)
    flat = np.ravel_multi_index(tuple(allidx.T), f.shape)
    uniq, inverse = np.unique(flat, return_inverse=True)
    g = _zh_at_voxels(f, np.array(np.unravel_index(uniq, f.shape)).T)
    if not np.isfinite(g).all():
        raise FieldError("gradient_at read a NaN or infinite value; clean the grid first")
    gi = g[inverse.reshape(1 << k, -1)]                    # (2^k, N, k)
    acc = np.einsum("cn,cnk->nk", np.array(weights), gi)
    return (acc / sp).astype(np.float32)
