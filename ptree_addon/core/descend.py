"""The vectorised descents: by uniforms (``descend``: generate, unify, slab) and by position
(``lookup``: density, the smoothed density's taps, plane restriction).

``descend`` walks a chunk of samples down the heap of ``levels`` one level at a time, and per level
does only four whole-array operations: gather the threshold of each sample's node (``np.take``
with int64 indices into a contiguous history row), compare it with the sample's uniform on that
level's axis, and j <- 2j + bit. No masks, no intervals: renormalisation is folded into the
thresholds (see ``build``), a leaf's +inf thresholds keep a finished sample going low, and every
sample ends at the last level. Then, once per sample, the end point gives the leaf (see
``levels``) and each axis's interval [lo, hi) is read back from the history: y = (u - lo) /
(hi - lo) is the position inside the leaf. The walk takes chunks of 2^15 samples (fewer numpy
calls; the history stays in the last-level cache), the placing passes of 2^13 (its temporaries
stay in L2). The root's threshold is a scalar (no gather); the dense top's gathers need no
clipping, nor its remap into the first band (no index is negative before it). The placing
gathers two packed int64 per sample (its block's and its offset's in the block) that add up to
all axes' voxel corners and the grid's flat index, and reads the density from the grid only
when asked (``with_pdf``). Forced axes (the paper's one-pass ``unify``) compare a huge or tiny constant instead of a
uniform, which picks a child by the fixed voxel index and still goes low under a leaf.
"""
from __future__ import annotations

import contextlib

import numpy as np

from .levels import Levels
from .patterns import ONE_MINUS_EPSILON

_CHUNK = 1 << 15          # samples per pass: fewer numpy calls; the history (depth x 2^15 float64)
                          # stays in the last-level cache (2^14 and 2^16 measured slower)
_PLACE = 1 << 13          # samples placed per pass: the placing's (d, n) temporaries stay in L2
_FORCE = 1e300            # a "uniform" above every threshold and below the +inf of a leaf
_TWO = np.int64(2)
_NO_CHANGE = contextlib.nullcontext()


class _Work:
    """Buffers and tables reused by every chunk of one call: fresh 128 KB arrays per operation
    would cost more than the operations (each a new mapping to fault in), and handling all the
    placed axes in one (d, n) array per step keeps the Python calls per chunk few."""

    def __init__(self, lv: Levels, n: int, box, axes):
        depth = lv.depth
        self.n = n
        self.hist = np.empty((depth + 2, n))
        self.hist[depth] = 0.0               # the row of "no lower bound"
        self.hist[depth + 1] = 1.0           # the row of "no upper bound"
        self.flat_hist = self.hist.reshape(-1)
        self.i64 = np.empty((3, n), dtype=np.int64)
        self.bit = np.empty(n, dtype=bool)
        self.col = np.arange(n, dtype=np.int64)
        self.level_axes = lv.axes.tolist()
        self.dense = int(lv.starts[1]) if len(lv.starts) > 1 else depth
        self.j_row = 0
        self.bands = {int(s): (b, int(s) - int(lv.starts[b - 1]))
                      for b, s in enumerate(lv.starts) if b}
        self.axes = list(axes)
        d = len(self.axes)
        self.ax = np.array(self.axes, dtype=np.intp)
        self.all_axes = self.axes == list(range(lv.k))
        self.blk_corner = lv.blk_corner[self.ax]
        self.low_corner = lv.low_corner[self.ax]
        # a block's corner packed in one int64 (as many bits an axis as its largest corner
        # needs), and above it the flat index of its first voxel where that fits too: one
        # gather for all axes and the grid's index (a block's and an offset's fields add up
        # without a carry: each sum is a voxel's, below its field's maximum)
        widths = [max(1, int(lv.blk_corner[a].max() + lv.low_corner[a].max()).bit_length())
                  for a in range(lv.k)]
        self.packed = lv.k <= 3 and sum(widths) <= 63
        self.pack_flat = False
        if self.packed:
            shifts = np.cumsum([0] + widths[:-1]).astype(np.int64)
            self.blk_pack = (lv.blk_corner << shifts[:, None]).sum(axis=0)
            self.low_pack = (lv.low_corner << shifts[:, None]).sum(axis=0)
            self.shifts = shifts[self.ax][:, None]
            self.masks = ((np.int64(1) << np.array(widths, dtype=np.int64)) - 1)[self.ax][:, None]
            self.flat_shift = sum(widths)
            flat_max = int(lv.blk_flat.max() + lv.low_flat.max())
            self.pack_flat = self.flat_shift + flat_max.bit_length() <= 63
            if self.pack_flat:
                self.blk_pack += lv.blk_flat << self.flat_shift
                self.low_pack += lv.low_flat << self.flat_shift
        self.width = box.width[self.ax][:, None]
        self.low = box.bounds[self.ax, 0][:, None]
        self.near_end = np.array([box.near_end(a) for a in self.axes])[:, None]
        # the voxel level's history rows of all placed axes as one table (as offsets row * n
        # into the flat history), where the axes are short enough
        rows = [lv.vox_rows[a] for a in self.axes]
        self.tabled = all(r is not None for r in rows)
        if self.tabled:
            sizes = [r[0].size for r in rows]
            self.row_off = np.cumsum([0] + sizes[:-1])[:, None]
            self.rows_lo = np.concatenate([r[0] for r in rows]) * n
            self.rows_hi = np.concatenate([r[1] for r in rows]) * n
        p = min(n, _PLACE)                   # the placing's passes
        self.di64 = np.empty((4, d * p), dtype=np.int64)
        self.df64 = np.empty((3, d * p))

    def int_buffers(self, m: int):
        d = len(self.axes)
        return [self.di64[i, :d * m].reshape(d, m) for i in range(4)]

    def float_buffers(self, m: int):
        d = len(self.axes)
        return [self.df64[i, :d * m].reshape(d, m) for i in range(3)]


def descend(lv: Levels, u: np.ndarray, box, axes, forced: dict | None = None,
            with_pdf: bool = True):
    """Descend with uniforms ``u`` (N, >= k) in [0, 1), column a for axis a, and place the
    samples on ``axes`` of ``box``. ``forced[a]``: a voxel index (an int) deciding axis ``a`` by
    position. Returns (x (N, k), the other columns unset; the leaf density (N,), or None with
    ``with_pdf=False``: a tenth of the time less, a random read of the grid per sample)."""
    n = u.shape[0]
    k = lv.k
    x = np.empty((n, k))
    with_pdf = with_pdf or bool(forced)      # a forced descent finds its zero leaves by the pdf
    pdf = np.empty(n) if with_pdf else None
    if n == 0:
        return x, pdf
    work = _Work(lv, min(n, _CHUNK), box, axes)
    force = _forced_values(lv, forced)
    axes = list(axes)
    rows = u.T[:k]
    if not rows.flags.c_contiguous:          # (N, k) rows: transposed one chunk at a time
        rows = None
        buf = np.empty((k, work.n))
    for s in range(0, n, _CHUNK):
        e = min(n, s + _CHUNK)
        if rows is None:
            ub = buf[:, :e - s]
            np.copyto(ub.T, u[s:e, :k])
        else:
            ub = rows[:, s:e]
        j = _walk(lv, ub, force, work)
        for a in range(0, e - s, _PLACE):
            b = min(e - s, a + _PLACE)
            _place(lv, j[a:b], ub[:, a:b], box, axes, work, x[s + a:s + b],
                   None if pdf is None else pdf[s + a:s + b], a)
        if forced:
            _zero_leaves(lv, ub, force, work, box, axes, x[s:e], pdf[s:e])
    return x, pdf


def _forced_values(lv: Levels, forced):
    """Per level: the constant compared instead of a uniform (None: the level's own uniform)."""
    out = [None] * lv.depth
    for a, j in (forced or {}).items():
        for level in np.flatnonzero(lv.axes == a):
            out[level] = _FORCE if int(j) & int(lv.half[level]) else -_FORCE
    return out


def _walk(lv: Levels, u: np.ndarray, force, work: _Work) -> np.ndarray:
    """The end index of each sample at the last level (negative: a leaf's id, see levels), in
    the row ``work.j_row`` of ``work.i64``."""
    m = u.shape[1]
    i64, up = work.i64, work.bit[:m]
    jr, j2r = 0, 2
    j, shift, j2 = i64[jr, :m], i64[1, :m], i64[j2r, :m]
    thr, axes, hist = lv.thr, work.level_axes, work.hist
    dense = work.dense
    work.j_row = jr
    if not lv.depth:                         # a single leaf: the root
        j.fill(1)
        return j
    # the root: one threshold, no gather
    t0 = thr[0][1]
    hist[0, :m].fill(t0)
    ua = u[axes[0]] if force[0] is None else force[0]
    np.greater_equal(ua, t0, out=up)
    np.add(up, _TWO, out=j)
    if 1 in work.bands:                      # a dense top of the root alone: band 1 at once
        lv.remap[1].take(j, out=j2, mode="wrap")
        jr, j2r = j2r, jr
        j, j2 = j2, j
    for level in range(1, lv.depth):
        t = hist[level, :m]                  # this level's thresholds: the history's row
        # the dense top's indices are always in range: no clipping (a third of the gather)
        thr[level].take(j, out=t, mode="wrap" if level < dense else "clip")
        ua = u[axes[level]] if force[level] is None else force[level]
        np.greater_equal(ua, t, out=up)
        np.add(j, j, out=j)
        np.add(j, up, out=j)
        band = work.bands.get(level + 1)
        if band is None:
            continue
        b, height = band
        if b == 1:
            # out of the dense top no index is negative yet: the remap alone
            lv.remap[1].take(j, out=j2, mode="wrap")
        else:
            # into the band's blocks; a negative index (a leaf) passes through unchanged
            np.right_shift(j, height, out=shift)
            np.minimum(shift, 0, out=shift)
            lv.remap[b].take(j, out=j2, mode="clip")
            np.add(j2, shift, out=j2)
        jr, j2r = j2r, jr
        j, j2 = j2, j
    work.j_row = jr
    return j


def leaf_ids(lv: Levels, j: np.ndarray):
    """From end indices: (block of the last band, path bits within it, leaf id or None). A leaf
    id is 0 for a voxel leaf."""
    height = lv.last_height
    block = j >> height
    bits = j & ((1 << height) - 1)
    lid = None
    if block.size and block.min() < 0:
        lid = np.where(block < 0, -block, 0)
        np.maximum(block, 0, out=block)
    if lv.fin_off is not None:
        off = lv.fin_off.take(block)
        sel = np.flatnonzero(off >= 0)          # the few samples in a block with a final table
        if sel.size:
            code = lv.fin_code.take((off[sel] << height) + bits[sel])
            if lid is None:
                lid = np.zeros(j.size, dtype=np.int64)
            lid[sel] = -code
    return block, bits, lid


# long: the descent's hot leaf step; a split would pass it all its in-place scratch buffers
def _place(lv: Levels, j, u, box, axes, work: _Work, x, pdf, at: int = 0) -> None:
    """Positions and densities (``pdf`` None: none) at the end of a walk: every sample as if in
    a voxel leaf (one gather per table for all the placed axes at once), then the samples in
    larger leaves again from the leaf table. ``at``: where these samples start in the walk's
    chunk (their column of the history). (Every index here is in range: ``mode="wrap"`` skips
    numpy's bounds check, a third of a gather's cost.)"""
    m = j.size
    block, bits = (work.i64[r, at:at + m] for r in range(3) if r != work.j_row)  # free now
    np.right_shift(j, lv.last_height, out=block)
    np.bitwise_and(j, (1 << lv.last_height) - 1, out=bits)
    lid = None
    if block.min() < 0 or lv.fin_off is not None:
        block, bits, lid = leaf_ids(lv, j)
    corner, lo_at, hi_at, idx = work.int_buffers(m)
    lo, hi, xa = work.float_buffers(m)
    flat = None
    if work.packed:
        pack = work.blk_pack.take(block, out=idx[0], mode="wrap")
        pack += work.low_pack.take(bits, out=lo_at[0], mode="wrap")
        if work.pack_flat and pdf is not None:
            flat = np.right_shift(pack, work.flat_shift, out=block)   # block: read already
        np.right_shift(pack, work.shifts, out=corner)
        corner &= work.masks
    else:
        work.blk_corner.take(block, axis=1, out=corner, mode="wrap")
        corner += np.take(work.low_corner, bits, axis=1, out=idx, mode="wrap")
    if work.tabled:
        np.add(corner, work.row_off, out=idx)
        work.rows_lo.take(idx, out=lo_at, mode="wrap")
        work.rows_hi.take(idx, out=hi_at, mode="wrap")
    else:
        for i, a in enumerate(work.axes):
            lo_row, hi_row = lv.history_rows(a, corner[i])
            np.multiply(lo_row, work.n, out=lo_at[i])
            np.multiply(hi_row, work.n, out=hi_at[i])
    col = work.col[at:at + m]
    lo_at += col
    hi_at += col
    work.flat_hist.take(lo_at, out=lo, mode="wrap")
    work.flat_hist.take(hi_at, out=hi, mode="wrap")
    # a sample in a larger leaf (lid) is placed again below (``_large_leaves``); here its end
    # point's voxel rows are meaningless and may give an empty or infinite interval (0/0,
    # inf - inf): not worth a warning
    with np.errstate(divide="ignore", invalid="ignore") if lid is not None else _NO_CHANGE:
        hi -= lo
        y = np.subtract(u if work.all_axes else u[work.ax], lo, out=lo)   # u >= lo: y >= 0
        y /= hi
    # y < 1 even where rounding says 1.0: y = min(y, ONE_MINUS_EPSILON), applied below to the
    # few samples near their voxel's end (the others are below it already)
    near = y > work.near_end                     # only these can round onto the voxel's end
    # a voxel leaf's position: in its voxel, below the voxel's end (rounding is monotone, so
    # never below its start); ``box.place`` is this for a leaf of any size. The last step
    # writes x's columns.
    np.add(corner, y, out=xa)
    xa *= work.width
    if work.all_axes:
        np.add(xa, work.low, out=x.T)
    else:
        xa += work.low
        for i, a in enumerate(work.axes):
            x[:, a] = xa[i]
    for i, a in enumerate(work.axes):
        if near[i].any():
            rows = np.flatnonzero(near[i])
            yr = np.minimum(y[i, rows], ONE_MINUS_EPSILON)
            xr = (corner[i, rows] + yr) * work.width[i] + work.low[i]
            x[rows, a] = np.minimum(xr, box.voxel_below_end(a, corner[i, rows]))
    if pdf is not None:
        if flat is None:
            flat = lv.blk_flat.take(block, out=lo_at[0], mode="wrap")
            flat += lv.low_flat.take(bits, out=hi_at[0], mode="wrap")
        lv.voxel_values(flat, out=pdf)
    if lid is not None:
        _large_leaves(lv, lid, u, box, work, x, pdf, at)


def _large_leaves(lv: Levels, lid, u, box, work: _Work, x, pdf, at: int) -> None:
    """The samples whose leaf is above the last level: placed again from the leaf table."""
    sel = np.flatnonzero(lid)
    if not sel.size:
        return
    leaf = lid[sel]
    level = lv.leaf_level.take(leaf)
    nh = work.n
    for a in work.axes:
        corner = lv.leaf_corner[a].take(leaf)
        lo_row, hi_row = lv.history_rows(a, corner, level)
        col = sel + at
        y = _inside(u[a, sel], work.flat_hist, lo_row * nh + col, hi_row * nh + col)
        x[sel, a] = box.place(a, corner, y, lv.sizes[level, a])
    if pdf is not None:
        pdf[sel] = lv.leaf_value.take(leaf)


def _zero_leaves(lv: Levels, u, force, work: _Work, box, axes, x, pdf) -> None:
    """Forced axes can lead a sample into a leaf without mass (the paper's one-pass unify),
    which shares one leaf-table entry: its level and corner are read off the sample's history
    (the first +inf met is the leaf's level, the bits above it its corner)."""
    sel = np.flatnonzero(pdf == 0)
    if not sel.size:
        return
    hist = work.hist[:lv.depth, sel]
    level = np.where(np.isinf(hist).any(axis=0), np.argmax(np.isinf(hist), axis=0), lv.depth)
    corner = np.zeros((lv.k, sel.size), dtype=np.int64)
    for L in range(lv.depth):
        a = int(lv.axes[L])
        ua = u[a, sel] if force[L] is None else force[L]
        corner[a] += ((ua >= hist[L]) & (L < level)) * int(lv.half[L])
    nh = work.n
    for a in axes:
        lo_row, hi_row = lv.history_rows(a, corner[a], level)
        y = _inside(u[a, sel], work.flat_hist, lo_row * nh + sel, hi_row * nh + sel)
        x[sel, a] = box.place(a, corner[a], y, lv.sizes[level, a])


def _inside(ua, flat_hist, lo_at, hi_at) -> np.ndarray:
    """y = (u - lo) / (hi - lo) in [0, 1), lo and hi read from the history. (u >= lo: the
    descent compared them, so y >= 0 without a clamp.)"""
    lo = flat_hist.take(lo_at)
    width = flat_hist.take(hi_at)
    width -= lo
    y = np.subtract(ua, lo, out=lo)
    y /= width
    # Guard: y < 1 even where rounding says 1.0 (pbrt's OneMinusEpsilon clamp).
    return np.minimum(y, ONE_MINUS_EPSILON, out=y)


def lookup(lv: Levels, idx: np.ndarray, levels: bool = False):
    """Leaf densities at voxel indices ``idx`` (k, N), all inside the grid; with ``levels``, also
    each leaf's level. A descent by position only, band by band: the index's bits give the path,
    so only the band crossings need a gather. An exact tree's densities are the grid's own
    (``Levels.grid_exact``): then one gather, no walk."""
    flat = lv.vox_strides @ idx if idx.size else np.zeros(0, dtype=np.int64)
    if lv.grid_exact and not levels:
        return lv.voxel_values(flat)
    j = np.full(idx.shape[1], 1, dtype=np.int64)
    for b, (start, end) in enumerate(zip(lv.starts, list(lv.starts[1:]) + [lv.depth])):
        if b:
            height = int(start) - int(lv.starts[b - 1])
            j = lv.remap[b].take(j, mode="clip") + np.minimum(j >> height, 0)
        j = (j << (int(end) - int(start))) + lv.path_code(b, idx)
    _, _, lid = leaf_ids(lv, j)
    value = lv.voxel_values(flat)
    level = np.full(idx.shape[1], lv.depth, dtype=np.int64)
    if lid is not None:
        sel = np.flatnonzero(lid)
        value[sel] = lv.leaf_value.take(lid[sel])
        level[sel] = lv.leaf_level.take(lid[sel])
    return (value, level) if levels else value
