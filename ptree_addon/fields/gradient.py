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
    f = as_grid(values)
    x = as_array(x_index, "x_index")
    k = f.ndim
    if x.ndim != 2 or x.shape[1] != k:
        raise FieldError(f"x_index must be (N, {k}) for a {k}-D grid, got shape {x.shape}")
    x = x.astype(np.float64)
    check_finite(x, "x_index")
    sp = np.array(spacing_per_axis(spacing, k), dtype=np.float64)
    if whole_gradient_pays(x.shape[0], f.shape):
        return trilinear_at(zucker_hummel_gradient(f, spacing), x)
    pairs = corners(f.shape, x)
    corner_idx = [idx for idx, _ in pairs]
    weights = [w for _, w in pairs]
    allidx = np.concatenate(corner_idx)
    flat = np.ravel_multi_index(tuple(allidx.T), f.shape)
    uniq, inverse = np.unique(flat, return_inverse=True)
    g = _zh_at_voxels(f, np.array(np.unravel_index(uniq, f.shape)).T)
    if not np.isfinite(g).all():
        raise FieldError("gradient_at read a NaN or infinite value; clean the grid first")
    gi = g[inverse.reshape(1 << k, -1)]                    # (2^k, N, k)
    acc = np.einsum("cn,cnk->nk", np.array(weights), gi)
    return (acc / sp).astype(np.float32)
