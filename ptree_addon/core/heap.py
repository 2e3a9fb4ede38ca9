"""``HeapWriter``: lays a tree out as the compact heap of ``levels``, one subtree at a time.

A caller (``build`` for a grid, ``restrict`` for a plane) hands over subtrees top down: a subtree
rooted at level L0, position p there, with its masses level by level in heap order (children of
node q at 2q, 2q + 1), the "collapse" flags that make a node with mass a leaf, and the interval
of each axis's uniform that reaches its root. The writer computes the thresholds (paper, section
5.2, with the renormalisation folded in: see ``build``), marks leaves and everything below them
with +inf, gives every leaf above the last level an entry in the leaf table, and writes the
band arrays, remaps and final tables that ``descend`` reads. Work is whole-level numpy
operations, never per node.
"""
from __future__ import annotations

import numpy as np

from .levels import INF, Levels

BAND0 = 16      # dense top levels: 2^17 float64 at most (1 MB), no remap on the way down
BAND = 8        # height of the later bands: one remap per 8 levels
ZERO = 1        # the leaf-table entry of every leaf without mass


def band_starts(depth: int) -> list[int]:
    """First level of each band: bands of ``BAND`` levels counted up from the last level, and a
    dense top of at most ``BAND0`` levels above them."""
    if depth <= BAND0:
        return [0]
    n = -(-(depth - BAND0) // BAND)
    first = depth - n * BAND
    return [0] + [first + i * BAND for i in range(n)]


def split_thresholds(lo, hi, m0, m1) -> np.ndarray:
    """Thresholds T = lo + (hi - lo) * m0 / (m0 + m1) in the uniform's own coordinate.

    Exact endpoints where a half is empty, so a zero-mass half is never reached; a node with no
    mass at all (possible on a slice plane) gets T = lo and is never reached either.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        t = lo + (hi - lo) * (m0 / (m0 + m1))
        t = np.where(m1 == 0, hi, np.where(m0 == 0, lo, np.clip(t, lo, hi)))
    return np.where((m0 + m1) > 0, t, lo)


class HeapWriter:
    """Collects the heap of one tree. ``shape``: the voxels (k,); ``strides``: flat index steps
    of ``vox`` per axis (0 for an axis it does not span); ``denom(level)``: what a leaf's mass is
    divided by to give its density (None when the caller passes leaf values instead)."""

    def __init__(self, shape, axes, sizes, strides, denom=None):
        self.shape = tuple(int(n) for n in shape)
        self.k = len(self.shape)
        self.axes = np.asarray(axes, dtype=np.intp)
        self.sizes = np.asarray(sizes, dtype=np.int64)
        self.depth = len(self.axes)
        self.half = (self.sizes[np.arange(self.depth) + 1, self.axes] if self.depth
                     else np.zeros(0, dtype=np.int64))
        self.strides = np.asarray(strides, dtype=np.int64)
        self.denom = denom
        self.starts = band_starts(self.depth)
        self.ends = self.starts[1:] + [self.depth]
        s1 = self.ends[0]
        self.thr0 = [np.full(2 << level, INF) for level in range(s1)]
        self.remap1 = np.zeros(2 << s1, dtype=np.int64) if len(self.starts) > 1 else None
        self.pieces = {level: [] for level in range(s1, self.depth)}
        self.remap_pieces = {b: [] for b in range(2, len(self.starts))}
        self.n_ids = [1] + [0] * (len(self.starts) - 1)
        self.leaves = ([], [], [])                 # level, corner (k, n), value
        self.n_leaf = ZERO                         # entry 1 is the shared zero-mass leaf
        self.blk = ([], [])                        # corner (k, n), first voxel's flat index
        self.fin = ([], [])                        # per block: offset or -1; codes
        self.n_fin = 0
        self.n_internal = 0

    def band(self, level: int) -> int:
        return int(np.searchsorted(self.starts, level, side="right")) - 1

    # ----------------------------------------------------------------------------- decoding
    def corners(self, level0: int, p: int, level: int, q: np.ndarray) -> np.ndarray:
        """(k, n) voxel corners of the nodes ``q`` (positions ``level`` levels below the node p
        of level ``level0``): each level's bit moves the corner by that level's half."""
        q = np.asarray(q, dtype=np.int64)
        out = np.zeros((self.k, q.size), dtype=np.int64)
        for i in range(level0):
            if (p >> (level0 - 1 - i)) & 1:
                out[self.axes[i]] += self.half[i]
        for i in range(level):
            bit = (q >> (level - 1 - i)) & 1
            out[self.axes[level0 + i]] += bit * self.half[level0 + i]
        return out

    # ------------------------------------------------------------------------------ subtree
    def subtree(self, level0, p, m, coll, root_lo, root_hi, values=None, bottom_leaf=True,
                report=None):
        """Emit the subtree at node ``p`` of ``level0``. ``m[l]``: masses of its level l (2^l in
        heap order), l = 0 .. H; ``coll[l]``: nodes with mass that are leaves (None: none);
        ``root_lo``/``root_hi``: (k,) interval of each uniform at the root. ``values``: the
        bottom level's densities (a leaf takes its first voxel's; else mass / denom). When
        ``bottom_leaf`` is False the bottom nodes are subtree roots of later calls: returns
        (internal, owner leaf id, lo (k, n), hi (k, n)) of the bottom level for them.
        ``report``: a list that gets (l, positions) of the leaves with mass per level."""
        H = len(m) - 1
        state = {}                          # axis -> (level, lo, hi, T) at its last split here
        live = np.ones(1, dtype=bool)
        owner = np.zeros(1, dtype=np.int64)
        band_inner = {}                     # band -> internal mask at its first level (local)
        internal = None
        for l in range(H + 1):
            L = level0 + l
            if l:
                live = np.repeat(internal, 2)
                owner = np.repeat(owner, 2)
            if L < self.depth and (l < H or not bottom_leaf):
                internal = live & (m[l] > 0)
                if coll[l] is not None:
                    internal &= ~coll[l]
            else:
                internal = np.zeros(live.size, dtype=bool)
            if l or not level0:                # a subtree's root is its parent's bottom node
                self.n_internal += int(np.count_nonzero(internal))
            if L < self.depth and (l or not level0):
                self._leaves(level0, p, l, live & ~internal, m, owner, values, report)
            b = self.band(L)
            if b and L == self.starts[b] and (l < H or bottom_leaf):
                self._remap(b, level0, p, l, internal, owner, band_inner)
                band_inner[b] = internal
            if l < H and L < self.depth:
                t = self._thresholds(L, l, m, state, root_lo, root_hi)
                np.copyto(t, INF, where=~internal)
                self._emit(L, level0, p, l, t, band_inner)
        if bottom_leaf:
            self._final(level0, p, H, owner, band_inner)
            return None
        lo, hi = self._bottom_intervals(H, state, root_lo, root_hi)
        return internal, owner, lo, hi

    def _thresholds(self, L, l, m, state, root_lo, root_hi) -> np.ndarray:
        """Level L's thresholds (flat, 2^l), and the axis's interval state moved to level l."""
        a = int(self.axes[L])
        n = m[l].size
        lo, hi, shape = _interval(state.get(a), n, root_lo[a], root_hi[a])
        m0 = m[l + 1][0::2].reshape(shape)
        m1 = m[l + 1][1::2].reshape(shape)
        with np.errstate(invalid="ignore"):
            t = split_thresholds(lo, hi, m0, m1).reshape(-1)
        state[a] = (l, np.broadcast_to(lo, shape).reshape(-1),
                    np.broadcast_to(hi, shape).reshape(-1), t)
        return t

    def _bottom_intervals(self, H, state, root_lo, root_hi):
        n = 1 << H
        lo = np.empty((self.k, n))
        hi = np.empty((self.k, n))
        for a in range(self.k):
            lo_b, hi_b, shape = _interval(state.get(a), n, root_lo[a], root_hi[a])
            with np.errstate(invalid="ignore"):
                lo[a] = np.broadcast_to(lo_b, shape).reshape(-1)
                hi[a] = np.broadcast_to(hi_b, shape).reshape(-1)
        return lo, hi

    def _leaves(self, level0, p, l, leaf, m, owner, values, report):
        """Leaf-table entries for the leaves with mass of local level l (above the last level);
        every leaf without mass is the one shared entry ``ZERO``: a descent by uniforms never
        reaches one (its thresholds make it unreachable) and a lookup needs only its 0."""
        q = np.flatnonzero(leaf)
        if not q.size:
            return
        heavy = m[l][q] > 0
        owner[q] = ZERO
        q = q[heavy]
        if report is not None:
            report.append((l, q))
        if not q.size:
            return
        L = level0 + l
        ids = self.n_leaf + 1 + np.arange(q.size, dtype=np.int64)
        self.n_leaf += q.size
        owner[q] = ids
        if values is not None:
            value = values[q << (len(m) - 1 - l)]
        else:
            value = m[l][q] / self.denom(L)
        self.leaves[0].append(np.full(q.size, L, dtype=np.int64))
        self.leaves[1].append(self.corners(level0, p, l, q))
        self.leaves[2].append(np.asarray(value, dtype=np.float64))

    def _remap(self, b, level0, p, l, internal, owner, band_inner):
        """Entering band b at local level l: block ids for the internal nodes, -leaf otherwise."""
        ids = np.flatnonzero(internal)
        code = -owner
        code[ids] = self.n_ids[b] + 1 + np.arange(ids.size, dtype=np.int64)
        self.n_ids[b] += ids.size
        if b == 1:
            start = (1 << self.starts[1]) + (p << l)
            self.remap1[start:start + code.size] = code
        else:
            height = self.starts[b] - self.starts[b - 1]
            rows = code.reshape(-1, 1 << height)[band_inner[b - 1]]
            self.remap_pieces[b].append(rows.reshape(-1))

    def _emit(self, L, level0, p, l, t, band_inner):
        b = self.band(L)
        if b == 0:
            start = (1 << L) + (p << l)
            self.thr0[L][start:start + t.size] = t
            return
        i = L - self.starts[b]
        self.pieces[L].append(t.reshape(-1, 1 << i)[band_inner[b]].reshape(-1))

    def _final(self, level0, p, H, owner, band_inner):
        """The last band's blocks of this subtree: first voxels, and final tables where a leaf
        above the last level lies in the block."""
        b = len(self.starts) - 1
        height = self.depth - self.starts[b]
        # a voxel of a zero-mass leaf reads its 0 from the grid like any voxel: code 0
        code = np.where(owner == ZERO, 0, -owner)
        if b == 0:                         # one dense band: the whole tree is block 1
            rows = code.reshape(1, -1)
        else:
            inner = band_inner[b]
            rows = code.reshape(-1, 1 << height)[inner]
            l = self.starts[b] - level0
            corner = self.corners(level0, p, l, np.flatnonzero(inner))
            self.blk[0].append(corner)
            self.blk[1].append(self.strides @ corner)
        has = rows.any(axis=1)
        off = np.full(rows.shape[0], -1, dtype=np.int64)
        off[has] = self.n_fin + np.arange(int(has.sum()))
        self.n_fin += int(has.sum())
        self.fin[0].append(off)
        self.fin[1].append(rows[has].reshape(-1))

    def fill(self, level0: int, p: int, leaf: int):
        """A subtree root of ``level0`` that is a leaf (or lies in one): its region of the first
        remap points at the leaf. (Its thresholds stay +inf.)"""
        l = self.starts[1] - level0
        start = (1 << self.starts[1]) + (p << l)
        self.remap1[start:start + (1 << l)] = -leaf

    # ----------------------------------------------------------------------------- finish
    def finish(self, vox, vox_scale: int, vox_denom: float, vox_owned: bool,
               grid_exact: bool) -> Levels:
        thr = list(self.thr0)
        for level in range(self.ends[0], self.depth):
            i = level - self.starts[self.band(level)]
            thr.append(np.concatenate([np.full(1 << i, INF)] + self.pieces.pop(level)))
        remap = [None] * len(self.starts)
        if self.remap1 is not None:
            remap[1] = self.remap1
        for b in range(2, len(self.starts)):
            height = self.starts[b] - self.starts[b - 1]
            remap[b] = np.concatenate([np.zeros(1 << height, dtype=np.int64)]
                                      + self.remap_pieces.pop(b))
        return Levels(axes=self.axes, half=self.half, sizes=self.sizes, thr=thr,
                      starts=np.array(self.starts, dtype=np.int64), remap=remap,
                      **self._last_band(), **self._leaf_table(), vox=vox, vox_scale=vox_scale,
                      vox_denom=vox_denom, vox_owned=vox_owned, vox_strides=self.strides,
                      n_internal=self.n_internal,
                      grid_exact=grid_exact, shape=self.shape)

    def _last_band(self) -> dict:
        b = len(self.starts) - 1
        height = self.depth - self.starts[b]
        zero = np.zeros((self.k, 1), dtype=np.int64)
        if b == 0:
            blk_corner = np.zeros((self.k, 2), dtype=np.int64)
            blk_flat = np.zeros(2, dtype=np.int64)
        else:
            blk_corner = np.concatenate([zero] + self.blk[0], axis=1)
            blk_flat = np.concatenate([np.zeros(1, dtype=np.int64)] + self.blk[1])
        low = self.corners(self.starts[b], 0, height, np.arange(1 << height))  # offsets
        fin_off = fin_code = None
        if self.n_fin:
            fin_off = np.concatenate([np.full(1, -1, dtype=np.int64)] + self.fin[0])
            fin_code = np.concatenate(self.fin[1])
        return dict(blk_corner=blk_corner, blk_flat=blk_flat, low_corner=low,
                    low_flat=self.strides @ low, fin_off=fin_off, fin_code=fin_code)

    def _leaf_table(self) -> dict:
        first = ZERO + 1                   # entry 0 unused, entry ZERO the zero-mass leaves
        level = np.concatenate([np.full(first, self.depth, dtype=np.int64)] + self.leaves[0])
        corner = np.concatenate([np.zeros((self.k, first), dtype=np.int64)] + self.leaves[1],
                                axis=1)
        value = np.concatenate([np.zeros(first)] + self.leaves[2])
        return dict(leaf_level=level, leaf_corner=corner, leaf_value=value)


def _interval(prev, n: int, root_lo: float, root_hi: float):
    """Broadcastable (lo, hi) of one axis's uniform over the n nodes of a level, and the shape
    to view the level in: from the axis's last split in this subtree (each node there sends its
    lower half [lo, T) and upper half [T, hi) down), or the root's interval."""
    if prev is None:
        return root_lo, root_hi, (n,)
    _, lo, hi, t = prev
    shape = (lo.size, 2, n // (2 * lo.size))
    lo_b = np.stack([lo, t], axis=1)[:, :, None]
    hi_b = np.stack([t, hi], axis=1)[:, :, None]
    return lo_b, hi_b, shape
