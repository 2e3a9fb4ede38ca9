"""The ``curve`` pattern: a 1D inverse CDF along the Hilbert curve of the grid's box.

What it does. Each axis of the grid's box is cut into 2^q equal cells, q = ceil(log2 of the
longest axis) (so a cell is at most one voxel wide; a cell edge is a voxel boundary only where the
axis has a power-of-two length), and the (2^q)^k cells are put in the order of a Hilbert curve
through the box (Hamilton's formulation, tabulated). The cells with mass under the tree's density
are cumulated in that order. One well-stratified coordinate u0 (the first Sobol' dimension: a
scrambled van der Corput sequence, nested) picks the cell by inverse CDF, and the k other Sobol'
coordinates place the point in the cell: carried onto the density inside the cell (constant on
each of its <= 2^k parts in different voxels) by the per-axis conditional inverse CDF
(continuous, faces kept, exact). Measured, this placement clumps no more than continuing the
curve inside the cell by the rest of u0 (tried: 2^12 sub-cells along the curve, then jitter),
and fewer where a voxel holds many points (there the points keep the net of Sobol' dims 1..k).

Why. Every dyadic sub-box of the box (its halves, quarters, eighths, ... per axis) is a union of
cells that is *one run* of the curve, so its share of u0 is one interval, and a prefix of a van der
Corput sequence leaves every interval within about one point of N * its length: N = 10^3 .. 10^5
points put N * mass +- ~1 into each of the 8^3 (and 32^3) bins of the box, against the tree's
descent, which loses its stratification at every split plane. The price: a curve segment is a
compact blob, not a net's box, so glyph spacing is that of jittered strata (He & Owen 2016: van der
Corput along a Hilbert curve is stratified sampling), and clumps are more frequent than with
``sobol`` (measured in ``docs/error_vs_time.md``).

Exactness. A scrambled Sobol' point is uniform on [0, 1)^(1+k) (the scramble's random digital
shift), so u0 draws the cell with exactly its mass, independently of u[1:], and the in-cell warp
of the uniform u[1:] gives a point exactly distributed as the tree's piecewise-constant density in
the cell (its parts' densities read by ``lookup``, the tree's own: with ``tolerance > 0`` a large
leaf's voxels carry the leaf's density). The returned pdf is that voxel's density. Nested and
reproducible: a point depends only on (seed, its index); pure numpy integer tables, the same bits
on numpy 1.26 and 2.x.

Cost. The table (the cells with mass: flat index and cumulated mass, 12 bytes a cell; 79 MiB and
1.5 s on the 256^3 blobs, 132 MiB at the build's peak) is built on first use and kept with the
tree (``tree.table``), without a global sort: the box's sub-boxes of one level are visited along
the curve and each one's cells sorted locally. Each point costs one ``searchsorted`` and 2^k
density lookups (its cell's parts): 2.2-3.3x the descent's time with ``sobol``. Slices
(``fixed=``, exact, order 0) get a table per voxel layer over the free axes, the last
``PLANES_KEPT`` kept (a ``restrict.PlaneCache``).
"""
from __future__ import annotations

import functools

import numpy as np

from .descend import lookup
from .patterns import ONE_MINUS_EPSILON

#: Cells of one sub-box of the build (2^BUILD_CELL_BITS at most): bounds its temporaries.
BUILD_CELL_BITS = 15
#: Points per chunk of ``BoxCurveTable.draw``.
DRAW_CHUNK = 1 << 14


# ------------------------------------------------------------------------------ Hilbert curve
# Hamilton's formulation ("Compact Hilbert indices", 2006): the state of a cell is its entry
# corner e (k bits) and direction d (0 <= d < k); a cell's children are visited in Gray-code
# order, transformed by T_(e,d)(b) = rotate_right(b ^ e, d + 1). Tabulated per (state, child).
def _rotl(x, r, n):
    r %= n
    return ((x << r) | (x >> (n - r))) & ((1 << n) - 1)


def _rotr(x, r, n):
    r %= n
    return ((x >> r) | (x << (n - r))) & ((1 << n) - 1)


def _gray(i):
    return i ^ (i >> 1)


def _gray_inverse(g):
    i = 0
    while g:
        i ^= g
        g >>= 1
    return i


def _trailing_ones(i):
    c = 0
    while i & 1:
        c += 1
        i >>= 1
    return c


def _entry(w):
    return 0 if w == 0 else _gray(2 * ((w - 1) // 2))


def _direction(w, n):
    if w == 0:
        return 0
    return _trailing_ones(w - 1 if w % 2 == 0 else w) % n


@functools.lru_cache(maxsize=None)
def tables(k: int):
    """(encode, decode) of the k-D curve, flat over (state << k) + child: ``encode[:, j]``:
    (digit, next state) of child c (bit a of c: the child's upper half on axis a) of a cell in
    state s; ``decode[:, j]``: (child, next state) of the w-th child along the curve."""
    S = (1 << k) * k
    enc = np.zeros((2, S << k), dtype=np.int64)
    dec = np.zeros((2, S << k), dtype=np.int64)
    for e in range(1 << k):
        for d in range(k):
            s = e * k + d
            for c in range(1 << k):
                w = _gray_inverse(_rotr(c ^ e, d + 1, k))
                nxt = (e ^ _rotl(_entry(w), d + 1, k)) * k + (d + _direction(w, k) + 1) % k
                enc[:, (s << k) + c] = (w, nxt)
                c2 = _rotl(_gray(c), d + 1, k) ^ e          # here c plays the digit w
                nxt = (e ^ _rotl(_entry(c), d + 1, k)) * k + (d + _direction(c, k) + 1) % k
                dec[:, (s << k) + c] = (c2, nxt)
    for t in (enc, dec):
        t.flags.writeable = False
    return enc, dec


def _bits(shape) -> int:
    return max(1, int(np.ceil(np.log2(max(max(shape), 2)))))


def hilbert_key(coords, bits: int, state: int = 0):
    """Hilbert indices (int64) of integer points ``coords`` (k, N), each axis in [0, 2^bits),
    on the curve of a cube in ``state`` (0: the root's), and the state each point's cell ends
    in (what the curve does inside it)."""
    coords = [np.asarray(c, dtype=np.int64) for c in coords]
    k = len(coords)
    enc = tables(k)[0]
    n = coords[0].shape[0] if coords else 0
    s = np.full(n, state, dtype=np.int64)
    key = np.zeros(n, dtype=np.int64)
    for lvl in range(bits - 1, -1, -1):
        c = np.zeros(n, dtype=np.int64)
        for a in range(k):
            c |= ((coords[a] >> lvl) & 1) << a
        idx = (s << k) | c
        w, s = enc[0].take(idx), enc[1].take(idx)
        key = (key << k) | w
    return key, s


def hilbert_coords(key, bits: int, k: int):
    """Inverse of ``hilbert_key``: the k coordinate arrays (int64) of indices ``key``."""
    key = np.asarray(key, dtype=np.int64)
    dec = tables(k)[1]
    s = np.zeros(key.shape, dtype=np.int64)
    out = [np.zeros(key.shape, dtype=np.int64) for _ in range(k)]
    for lvl in range(bits - 1, -1, -1):
        idx = (s << k) | ((key >> (k * lvl)) & ((1 << k) - 1))
        c, s = dec[0].take(idx), dec[1].take(idx)
        for a in range(k):
            out[a] |= ((c >> a) & 1) << lvl
    return out


def full_table(tree) -> "BoxCurveTable":
    """The curve table of the whole grid."""
    lv = tree.levels
    return BoxCurveTable(tree.shape, lambda idx: lookup(lv, idx))


def plane_table(tree, fixed_idx: dict) -> "BoxCurveTable":
    """The curve table of the voxel layer ``fixed_idx`` ({axis: voxel index}) over the free axes:
    the conditional of the piecewise-constant density there is the layer's densities."""
    free = [a for a in range(tree.k) if a not in fixed_idx]
    return BoxCurveTable(tuple(tree.shape[a] for a in free), _plane_density(tree, fixed_idx))


# ------------------------------------------------------------------------------ the tables
PLANES_KEPT = 16      # per-layer tables kept with a tree (restrict.PlaneCache)


def table_bytes(table) -> int:
    return table.nbytes


def full_table_bytes(shape, voxels_with_mass: int) -> int:
    """About what ``full_table`` will take (before making it, for a memory budget): 12 bytes
    a cell with mass, the box cut into 2^q cells an axis (q = ceil(log2 of the longest
    axis)), so a voxel with mass holds prod(2^q / n) cells on average (at most)."""
    q = max(int(n) - 1 for n in shape).bit_length()
    cells = 1.0
    for n in shape:
        cells *= (1 << q) / int(n)
    return int(12 * voxels_with_mass * cells)


def dims(k: int) -> int:
    """Uniforms a point of the curve pattern takes on k free axes."""
    return 1 + k


def place(tree, table, u, axes, fixed_idx=None):
    """World points (N, k) and joint densities (N,) of uniforms ``u`` (1 + len(axes), N) drawn
    from ``table`` over the tree's ``axes`` (the other axes' columns left 0 for the caller, who
    sets them; ``fixed_idx`` their voxel indices, for the density lookups)."""
    lv = tree.levels
    density = _plane_density(tree, fixed_idx) if fixed_idx else (lambda idx: lookup(lv, idx))
    vox, y, dens = table.draw(u, density)
    box = tree.box
    x = np.zeros((y.shape[1], tree.k))
    for r, a in enumerate(list(axes)):
        x[:, a] = box.place(a, vox[r], y[r])
    return x, dens


# ------------------------------------------------------------------- the box's own curve
def _axis_cells(n: int, q: int):
    """Cells c = 0 .. 2^q - 1 of an axis of n voxels, each [c n / 2^q, (c + 1) n / 2^q) (exact
    dyadic arithmetic): the lower voxel v0, the split point, the widths w0, w1 of the cell's
    parts in v0 and in v0 + 1 (w1 = 0 when the cell lies in one voxel)."""
    c = np.arange(1 << q, dtype=np.float64)
    lo = c * (n / float(1 << q))
    hi = (c + 1) * (n / float(1 << q))
    v0 = np.minimum(np.floor(lo).astype(np.int64), n - 1)
    split = np.minimum(v0 + 1.0, hi)
    return v0, lo, split, hi


class BoxCurveTable:
    """An inverse CDF along the Hilbert curve of the grid's *box* (each axis cut into 2^q equal
    cells, q = ceil(log2 of the longest axis), so a cell is at most one voxel wide): every dyadic
    sub-box of the box (halves, quarters, ... of each axis) is one run of the curve, whatever the
    grid's size. The cells with mass, in curve order: ``flat`` (C-order index among the (2^q)^k
    cells) and ``cdf`` (their cumulated mass, float64).
    A cell overlaps at most 2^k voxels (its parts); ``draw`` places a point in it exactly.

    Built without a global sort, in curve order: the box's 2^(k L) sub-boxes of level L are
    visited along the curve (each is one run of it) and each one's cells are computed from the
    voxels under it and sorted locally. ``density(idx)`` gives the tree's densities at voxel
    indices idx (k, m) of the grid (or of the slice's free axes)."""

    __slots__ = ("shape", "q", "flat", "cdf", "_axes")

    def __init__(self, shape, density):
        self.shape = tuple(int(n) for n in shape)
        k = len(self.shape)
        self.q = q = _bits(self.shape)
        self._axes = [_axis_cells(n, q) for n in self.shape]
        top = max(0, min(q, (q * k - BUILD_CELL_BITS + k - 1) // k))   # sub-box level L
        side = 1 << (q - top)
        n_sub = 1 << (k * top)
        boxes = np.array(hilbert_coords(np.arange(n_sub), top, k)) if top else np.zeros((k, 1),
                                                                                          np.int64)
        _, box_state = hilbert_key(boxes, top) if top else (None, np.zeros(1, np.int64))
        flats, masses = [], []
        dtype = np.int32 if k * q < 31 else np.int64
        local = np.array(np.unravel_index(np.arange(side ** k), (side,) * k), dtype=np.int64)
        strides = np.array([(1 << q) ** (k - 1 - a) for a in range(k)], dtype=np.int64)
        for b in range(n_sub):
            lo_cell = boxes[:, b] * side
            m = self._cell_masses(lo_cell, side, density)
            if m is None:
                continue
            m = m.reshape(-1)
            nz = np.flatnonzero(m > 0)
            if not nz.size:
                continue
            key, _ = hilbert_key(local[:, nz], q - top, int(box_state[b]))
            order = np.argsort(key)
            nz = nz.take(order)
            flats.append(((local[:, nz] + lo_cell[:, None]).T @ strides).astype(dtype))
            masses.append(m.take(nz))
        self.flat = np.concatenate(flats) if flats else np.zeros(0, dtype)
        del flats
        cdf = np.concatenate(masses) if masses else np.zeros(0)
        del masses
        self.cdf = np.cumsum(cdf, out=cdf)

    def _cell_masses(self, lo_cell, side, density):
        """Masses (side,)*k of the cells lo_cell .. lo_cell + side - 1 (None: all zero)."""
        k = len(self.shape)
        rng = []
        for a in range(k):
            v0 = self._axes[a][0]
            c0, c1 = int(lo_cell[a]), int(lo_cell[a]) + side
            rng.append((int(v0[c0]), min(int(v0[c1 - 1]) + 1, self.shape[a] - 1) + 1, c0, c1))
        sub = tuple(e - s for s, e, _, _ in rng)
        idx = np.array(np.unravel_index(np.arange(int(np.prod(sub))), sub), dtype=np.int64)
        idx += np.array([s for s, _, _, _ in rng], dtype=np.int64)[:, None]
        m = density(idx).reshape(sub)
        if not m.any():
            return None
        for a, (s0, e0, c0, c1) in enumerate(rng):
            v0, lo, split, hi = (t[c0:c1] for t in self._axes[a])
            w0 = split - lo
            w1 = hi - split
            j0 = v0 - s0
            j1 = np.minimum(v0 + 1, self.shape[a] - 1) - s0
            sh = [1] * k
            sh[a] = -1
            m = (np.take(m, j0, axis=a) * w0.reshape(sh)
                 + np.take(m, j1, axis=a) * w1.reshape(sh))
        return m

    @property
    def nbytes(self) -> int:
        return int(self.flat.nbytes + self.cdf.nbytes)

    def draw(self, u, density):
        """Voxels (k, N), in-voxel positions (k, N) and densities (N,) of uniforms ``u`` (1 + k,
        N); ``density(idx)`` gives the tree's densities at voxel indices idx (k, m). In chunks
        of ``DRAW_CHUNK`` points (the 2^k parts' temporaries stay in cache)."""
        k = len(self.shape)
        n = u.shape[1]
        target = u[0] * self.cdf[-1]
        # the cells: a binary search of the sorted targets walks the cdf once, in order (5-6x
        # faster on a table of millions of cells than random probes), the same indices
        order = np.argsort(target, kind="stable")
        i = np.empty(n, dtype=np.int64)
        i[order] = np.searchsorted(self.cdf, target.take(order), side="right")
        np.minimum(i, self.cdf.size - 1, out=i)
        if n <= DRAW_CHUNK:
            return self._draw(u, i, density)
        vox = np.empty((k, n), dtype=np.int64)
        y = np.empty((k, n))
        dens = np.empty(n)
        for s in range(0, n, DRAW_CHUNK):
            e = min(n, s + DRAW_CHUNK)
            vox[:, s:e], y[:, s:e], dens[s:e] = self._draw(u[:, s:e], i[s:e], density)
        return vox, y, dens

    def _draw(self, u, i, density):
        """``draw`` for one chunk, the cells ``i`` found. In the cell, the other k coordinates
        u[1:] are carried onto the cell's density (constant on each of its <= 2^k parts in
        different voxels) by the per-axis conditional inverse CDF: axis 0 by the masses of the
        cell's lower and upper part on it, axis 1 by those of the half picked on axis 0, and so
        on. Continuous in the cell, its faces kept, exact; a cell inside one voxel keeps u[1:]
        as they are (the points of a dense voxel stay a Sobol' net there)."""
        k = len(self.shape)
        n = u.shape[1]
        f = self.flat.take(i).astype(np.int64)
        side = (1 << self.q) - 1
        cell = [(f >> (self.q * (k - 1 - a))) & side for a in range(k)]
        parts = []                                     # per axis: (v0, lo, split, hi) at points
        for a in range(k):
            v0, clo, split, chi = self._axes[a]
            c = cell[a]
            parts.append((v0.take(c), clo.take(c), split.take(c), chi.take(c)))
        # the 2^k parts' masses: product of widths * the voxel's density (bit a of c: upper on
        # axis a), all parts' voxels in one lookup
        combos = 1 << k
        idx = np.empty((k, combos, n), dtype=np.int64)
        w = np.ones((combos, n))
        for a in range(k):
            v0, clo, split, chi = parts[a]
            v1 = np.minimum(v0 + 1, self.shape[a] - 1)
            w0 = split - clo
            w1 = chi - split
            for c in range(combos):
                up = (c >> a) & 1
                idx[a, c] = v1 if up else v0
                w[c] *= w1 if up else w0
        pd = density(idx.reshape(k, -1)).reshape(combos, n)
        pm = w * pd
        vox = np.empty((k, n), dtype=np.int64)
        y = np.empty((k, n))
        for a in range(k):
            v0, clo, split, chi = parts[a]
            # pm, pd: the parts left given the halves picked on axes < a (bit 0: axis a)
            m_lo = pm[0::2].sum(axis=0)
            m_hi = pm[1::2].sum(axis=0)
            r = u[1 + a]
            share = m_lo / (m_lo + m_hi)
            width = chi - clo
            s_rel = (split - clo) / width              # where the voxel boundary cuts the cell
            up = r >= share
            # below the split: r / share of the lower part; above: (r - share) / (1 - share)
            # of the upper one (a part of zero mass is never reached: share 0 or 1 there)
            below = np.divide(r, share, out=np.zeros(n), where=share > 0)
            above = np.divide(r - share, 1.0 - share, out=np.zeros(n), where=share < 1)
            z = np.where(up, s_rel + above * (1.0 - s_rel), below * s_rel)
            xi = clo + z * width
            v = np.where(up, np.minimum(v0 + 1, self.shape[a] - 1), v0)
            xi = np.clip(xi, np.where(up, split, clo), np.where(up, chi, split))
            y[a] = xi - v
            vox[a] = v
            pm = np.where(up, pm[1::2], pm[0::2])
            pd = np.where(up, pd[1::2], pd[0::2])
        np.clip(y, 0.0, ONE_MINUS_EPSILON, out=y)
        return vox, y, pd[0]


def _plane_density(tree, fixed_idx: dict):
    """density(idx) of the free axes' voxel indices idx on the layer ``fixed_idx``."""
    free = [a for a in range(tree.k) if a not in fixed_idx]
    lv = tree.levels

    def density(idx):
        full = np.empty((tree.k, idx.shape[1]), dtype=np.int64)
        for a, v in fixed_idx.items():
            full[a] = v
        full[free] = idx
        return lookup(lv, full)
    return density
