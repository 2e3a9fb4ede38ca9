"""The Zucker-Hummel gradient: the whole field slab by slab (``zucker_hummel_gradient``,
``gradient_slabs``), at points only (``gradient_at``), and which of the two pays
(``whole_gradient_pays``).

Zucker & Hummel, "A three dimensional edge operator", PAMI 3(3), 1981: the operator McCool &
Harwood (GI '97, section 9) orient glyphs by.
"""
from __future__ import annotations

import math

import numpy as np

from .checks import FieldError, as_array, as_grid, check_finite, slab_rows, spacing_per_axis
from .lookup import corners, trilinear_at

_F32_SAFE = 1e36         # |values| up to this leave the float32 gradient's intermediates finite


# ---------------------------------------------------------------------------- the whole field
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


def _work_dtype(grid: np.ndarray, big: float):
    # float32 is exact enough for differences of float32 data; wider or huge data goes float64
    return (np.float32 if np.result_type(grid.dtype, np.float32) == np.float32
            and big <= _F32_SAFE else np.float64)


def _fill_halo(qv: np.ndarray, grid: np.ndarray, s: int, e: int) -> None:
    """Rows s-1 .. e of ``grid`` into ``qv`` (e-s+2 rows, one more voxel each side on the other
    axes), the halo filled by edge replication: np.pad(grid, 1, mode="edge")[s:e+2]."""
    nd, n0 = grid.ndim, grid.shape[0]
    k = e - s
    interior = tuple(slice(1, -1) for _ in grid.shape[1:])
    # halo rows s-1 and e replicate the edge rows where they fall outside the grid
    src0, src1 = max(s - 1, 0), min(e + 1, n0)
    r0 = src0 - (s - 1)
    qv[(slice(r0, r0 + src1 - src0),) + interior] = grid[src0:src1]
    if s == 0:
        qv[0] = qv[1]
    if e == n0:
        qv[k + 1] = qv[k]
    for b in range(1, nd):                           # sequential per axis = np.pad mode="edge"
        qv[_sl(nd, b, 0)] = qv[_sl(nd, b, 1)]
        qv[_sl(nd, b, -1)] = qv[_sl(nd, b, -2)]


def _across_2d(d: np.ndarray, b: int, r_e, buf: np.ndarray) -> np.ndarray:
    """C + r_e * E of the differences ``d`` over the 3-voxel cross-section along axis b."""
    nd = d.ndim
    cshape = list(d.shape)
    cshape[b] -= 2
    c = _view(buf, cshape)
    np.add(d[_sl(nd, b, slice(None, -2))], d[_sl(nd, b, slice(2, None))], out=c)
    c *= r_e
    c += d[_sl(nd, b, slice(1, -1))]
    return c


def _across_3d(d: np.ndarray, p: int, r: int, r_e, r_c, buf_p: np.ndarray,
               buf_c: np.ndarray) -> np.ndarray:
    """C + r_e * (E + r_c * K) of the differences ``d`` over the 3x3 cross-section in (p, r)."""
    nd = d.ndim
    ashape = list(d.shape)
    ashape[p] -= 2
    sums = _view(buf_p, ashape)                      # neighbours along p, halo on r kept
    np.add(d[_sl(nd, p, slice(None, -2))], d[_sl(nd, p, slice(2, None))], out=sums)
    dc = d[_sl(nd, p, slice(1, -1))]
    cshape = list(ashape)
    cshape[r] -= 2
    c = _view(buf_c, cshape)
    np.add(sums[_sl(nd, r, slice(None, -2))], sums[_sl(nd, r, slice(2, None))],
           out=c)                                    # the 4 corners
    c *= r_c
    c += sums[_sl(nd, r, slice(1, -1))]              # the 4 edges
    c += dc[_sl(nd, r, slice(None, -2))]
    c += dc[_sl(nd, r, slice(2, None))]
    c *= r_e
    c += dc[_sl(nd, r, slice(1, -1))]                # the centre
    return c


def _derivative_along(qv: np.ndarray, a: int, weights: tuple, scratch: list,
                      out: np.ndarray) -> None:
    """``out`` = the ZH derivative along axis a of the halo-padded slab ``qv`` (its interior)."""
    nd = qv.ndim
    w0, r_e, r_c = weights
    dshape = list(qv.shape)
    dshape[a] -= 2
    d = _view(scratch[0], dshape)
    np.subtract(qv[_sl(nd, a, slice(2, None))], qv[_sl(nd, a, slice(None, -2))], out=d)
    others = [b for b in range(nd) if b != a]
    if not others:
        c = d
    elif len(others) == 1:
        c = _across_2d(d, others[0], r_e, scratch[1])
    else:
        c = _across_3d(d, others[0], others[1], r_e, r_c, scratch[1], scratch[2])
    np.multiply(c, w0, out=out)


def _one_sided_faces(ga: np.ndarray, a: int, n_a: int, first: bool, last: bool, two) -> None:
    """Replication makes the face difference f1 - f0 over a step of 1, not 2: double it so the
    faces of axis a (length ``n_a``) get the one-sided derivative (exact for ramps, not halved).
    Along axis 0 a slab holds the first / last face only if ``first`` / ``last``."""
    if n_a < 2:
        return
    nd = ga.ndim
    # (slices, not integers: a 1D face would be a scalar copy, not a view)
    if a > 0 or first:
        face = ga[_sl(nd, a, slice(0, 1))]
        face *= two
    if a > 0 or last:
        face = ga[_sl(nd, a, slice(-1, None))]
        face *= two


def gradient_slabs(grid: np.ndarray, spacing: tuple, dst=None, dst_dtype=np.float32):
    """Yield (s, e, g) with g the ZH gradient of rows s:e (shape (e-s,) + rest + (ndim,)).

    ``grid`` is a checked grid (``as_grid``), ``spacing`` one positive float per axis. ``dst``
    given: g is dst[s:e], written in place. Otherwise g is a reused scratch array of
    ``dst_dtype``. The halo is filled per slab by edge replication, so no padded copy of the whole
    grid is ever made.
    """
    nd, shape = grid.ndim, grid.shape
    n0, rest = shape[0], shape[1:]
    big = max(float(grid.max()), -float(grid.min()))
    work = _work_dtype(grid, big)
    padded_rest = tuple(n + 2 for n in rest)
    rows = list(slab_rows(n0, int(np.prod(padded_rest))))
    m = max(e - s for s, e in rows)
    q = np.empty((m + 2,) + padded_rest, dtype=work)
    scratch = [np.empty(q.size, dtype=work) for _ in range(3)]
    if dst is None:
        scratch_g = np.empty((m,) + rest + (nd,), dtype=dst_dtype)
    weights = [tuple(work(w) for w in ws) for ws in _zh_weights(nd, spacing)]
    two = work(2)

    for s, e in rows:
        qv = q[:e - s + 2]
        _fill_halo(qv, grid, s, e)
        g = dst[s:e] if dst is not None else scratch_g[:e - s]
        for a in range(nd):
            ga = g[..., a]
            _derivative_along(qv, a, weights[a], scratch, ga)
            _one_sided_faces(ga, a, shape[a], s == 0, e == n0, two)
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
    grid = as_grid(values)
    h = spacing_per_axis(spacing, grid.ndim)
    out = np.empty(grid.shape + (grid.ndim,), dtype=np.float32)
    with np.errstate(over="ignore", invalid="ignore"):    # overflow is reported per slab
        for _ in gradient_slabs(grid, h, dst=out):
            pass
    return out


# ------------------------------------------------------------------------------- at points
_BLOCK_CHUNK = 1 << 12   # points per chunk of the point-wise gradient (a 4^k block each)


def _sl_block(k: int, axis: int, s) -> tuple:
    t = [slice(None)] * (k + 1)              # k block axes, then the points
    t[axis] = s
    return tuple(t)


def _zh_block(block: np.ndarray, k: int, weights: list) -> list:
    """Per axis, the Zucker-Hummel derivative at the 2^k inner voxels of 4^k blocks (shape
    (4,)*k + (m,)): the same operations in the same order as ``_derivative_along`` on the
    edge-replicated grid, so each value is bit for bit the whole field's (faces not yet
    doubled). Returns k arrays of shape (2,)*k + (m,)."""
    lo, mid, hi = slice(0, 2), slice(1, 3), slice(2, 4)
    out = []
    for a in range(k):
        w0, r_e, r_c = weights[a]
        d = np.subtract(block[_sl_block(k, a, hi)], block[_sl_block(k, a, lo)])
        others = [b for b in range(k) if b != a]
        if not others:
            c = d
        elif len(others) == 1:
            b = others[0]
            c = np.add(d[_sl_block(k, b, lo)], d[_sl_block(k, b, hi)])
            c *= r_e
            c += d[_sl_block(k, b, mid)]
        else:
            p, r = others
            sums = np.add(d[_sl_block(k, p, lo)], d[_sl_block(k, p, hi)])
            dc = d[_sl_block(k, p, mid)]
            c = np.add(sums[_sl_block(k, r, lo)], sums[_sl_block(k, r, hi)])   # the 4 corners
            c *= r_c
            c += sums[_sl_block(k, r, mid)]                                     # the 4 edges
            c += dc[_sl_block(k, r, lo)]
            c += dc[_sl_block(k, r, hi)]
            c *= r_e
            c += dc[_sl_block(k, r, mid)]                                       # the centre
        out.append(np.multiply(c, w0, out=c if c is not d else None))
    return out


def _gradient_chunk(flat: np.ndarray, shape, x: np.ndarray, weights: list, work) -> np.ndarray:
    """The interpolated ZH gradient at one chunk of (m, k) points: each point's 4^k block of
    voxels (edge-replicated) in one gather, the ZH derivative at its 2^k inner voxels, then
    ``trilinear_at``'s own lerps. (k, m) in ``work``."""
    k, m = len(shape), x.shape[0]
    strides = [1] * k
    for a in range(k - 2, -1, -1):
        strides[a] = strides[a + 1] * int(shape[a + 1])
    idx = np.zeros((1,) * k + (m,), dtype=np.intp)
    ts, faces = [], []
    for a in range(k):
        n = int(shape[a])
        u = np.subtract(x[:, a], 0.5)                 # as lookup._Lerp: the lower corner, t
        np.maximum(u, 0.0, out=u)
        np.minimum(u, float(n - 1), out=u)
        fl = np.floor(u)
        np.minimum(fl, float(max(n - 2, 0)), out=fl)
        np.subtract(u, fl, out=u)
        ts.append(u.astype(work))
        lo = fl.astype(np.intp)
        rows = lo + np.arange(-1, 3, dtype=np.intp)[:, None]          # (4, m) block rows
        np.clip(rows, 0, n - 1, out=rows)
        if n > 1:        # a face voxel's difference spans one step: doubled (one-sided)
            inner = rows[1:3]
            faces.append(np.where((inner == 0) | (inner == n - 1), work(2), work(1)))
        else:
            faces.append(None)
        rows *= strides[a]
        idx = idx + rows.reshape((1,) * a + (4,) + (1,) * (k - 1 - a) + (m,))
    block = np.take(flat, idx)
    if block.dtype != work:
        block = block.astype(work)
    grads = _zh_block(block, k, weights)
    g = np.stack(grads)                                                # (k,) + (2,)*k + (m,)
    for a, face in enumerate(faces):
        if face is not None:
            for j in range(2):
                g[(a,) + _sl_block(k, a, j)[:k]] *= face[j]
    for a in range(k):                    # lerp along axis 0, 1, 2 as trilinear_at does
        lo_, hi_ = g[:, 0], g[:, 1]
        np.subtract(hi_, lo_, out=hi_)
        np.multiply(hi_, ts[a], out=hi_)
        np.add(lo_, hi_, out=lo_)
        g = lo_
    return g


def whole_gradient_pays(n_points: int, shape) -> bool:
    """Whether to make the whole gradient field rather than ``n_points`` point-wise gradients:
    once the points' 2^k corner voxels would be more than 1/200 of the grid. Point-wise costs
    ~0.5 us a point (a 4^k block each), the whole field 10-30 ns a voxel, so for one scatter the
    break-even is nearer 1/25 of the grid; the earlier switch is kept because the pipeline
    memoises the field with the tree, and every later re-scatter then reads it (8 gathers a
    point, ~0.07 us) instead of differentiating again."""
    return n_points * (1 << len(shape)) * 200 > int(np.prod(shape))


def gradient_at(values, x_index, spacing=None, whole=None) -> np.ndarray:
    """The Zucker-Hummel gradient at (N, k) index-space points, interpolated multilinearly
    between voxel centres (as :func:`trilinear_at` of :func:`zucker_hummel_gradient`), float32
    (N, k), per world unit given ``spacing``.

    Only the voxels the points touch are differentiated (each point's 4^k block, in chunks),
    so a few thousand glyphs on a large grid cost a few thousand operator evaluations, not a
    gradient field the size of the grid, and the grid is never scanned whole (only what is read
    is checked). For float32 grids the result is bit for bit the interpolated whole field. The
    whole field is made instead when the points would touch more than 1/200 of the voxels
    (``whole=None``); ``whole=False`` never makes it (a caller whose memory budget has no room
    for 4 bytes a voxel per axis), ``whole=True`` always does.
    """
    f = as_array(values, "values")
    if not 1 <= f.ndim <= 3 or f.size == 0:
        as_grid(f)                                 # raises the grid's own message
    x = as_array(x_index, "x_index")
    k = f.ndim
    if x.ndim != 2 or x.shape[1] != k:
        raise FieldError(f"x_index must be (N, {k}) for a {k}-D grid, got shape {x.shape}")
    x = np.asarray(x, dtype=np.float64)
    check_finite(x, "x_index")
    h = spacing_per_axis(spacing, k)
    if whole if whole is not None else whole_gradient_pays(x.shape[0], f.shape):
        return trilinear_at(zucker_hummel_gradient(f, h), x)
    out = np.empty((x.shape[0], k), dtype=np.float32)
    flat = f.reshape(-1)
    first = _work_dtype(f, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        for s in range(0, x.shape[0], _BLOCK_CHUNK):
            e = min(s + _BLOCK_CHUNK, x.shape[0])
            for work in (first, np.float64):
                weights = [tuple(work(w) for w in ws) for ws in _zh_weights(k, h)]
                g = _gradient_chunk(flat, f.shape, x[s:e], weights, work)
                if np.isfinite(g).all():
                    break             # (float32 overflow of huge values: once more in float64)
            else:
                raise FieldError("gradient_at read a NaN or infinite value; clean the grid "
                                 "first")
            out[s:e] = g.T
    return out
