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
    if BAND0 < BAND:      # the top would hold no level: a band would start at level 0 again
        raise ValueError(f"heap layout: BAND0 ({BAND0}) must be at least BAND ({BAND})")
    if depth <= BAND0:
        return [0]
    n = -(-(depth - BAND0) // BAND)
    first = depth - n * BAND
    return [0] + [first + i * BAND for i in range(n)]


def split_thresholds(lo, hi, m0, m1) -> np.ndarray:
    """Thresholds T = lo + (hi - lo) * m0 / (m0 + m1) in the uniform's own coordinate.

    Exact endpoints where a half is empty, so a zero-mass half is never reached; a node with no
    mass at all (possible on a slice plane) gets T = lo and is never reached either. (In place
    on one array: this runs over every node of the tree.)
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.add(m0, m1)
        np.divide(m0, t, out=t)                  # p0; NaN without mass, replaced below
        t *= hi - lo
        t += lo                                  # lo + (hi - lo) * p0
    np.maximum(t, lo, out=t)                     # clipped to [lo, hi]
    np.minimum(t, hi, out=t)
    np.copyto(t, hi, where=m1 == 0)              # an empty upper half: T = hi, never reached
    np.copyto(t, lo, where=m0 == 0)              # an empty lower half, or none with mass: lo
    return t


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
        self.fixed = None                          # band arrays made in place (``reserve``)

    def band(self, level: int) -> int:
        return int(np.searchsorted(self.starts, level, side="right")) - 1

    def reserve(self, ids: dict) -> None:
        """The number of blocks of each band b >= 1 is known (``ids[b]``, from a first pass):
        the band arrays are made at their final size and written in place, no pieces to join
        (half the memory traffic, and no second copy at the end)."""
        self.fixed = {}
        for level in range(self.ends[0], self.depth):
            b = self.band(level)
            self.fixed[level] = np.full((ids[b] + 1) << (level - self.starts[b]), INF)
        for b in range(2, len(self.starts)):
            height = self.starts[b] - self.starts[b - 1]
            self.fixed[("remap", b)] = np.zeros((ids[b - 1] + 1) << height, dtype=np.int64)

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
        heap order), l = 0 .. H; ``coll[l]``: nodes with mass that are leaves (None: none; a
        function: called with the level's live nodes with mass, gives which of them are);
        ``root_lo``/``root_hi``: (k,) interval of each uniform at the root. ``values``: the
        bottom level's densities (a leaf takes its first voxel's; else mass / denom). When
        ``bottom_leaf`` is False the bottom nodes are subtree roots of later calls: returns
        (internal, owner leaf id, lo (k, n), hi (k, n)) of the bottom level for them.
        ``report``: a list that gets (l, positions) of the leaves with mass per level."""
        H = len(m) - 1
        state = {}                          # axis -> (level, lo, hi, T) at its last split here
        live = np.ones(1, dtype=bool)
        owner = None                        # leaf id per node (made when a leaf appears)
        band_inner, first = {}, {}          # band -> internal mask at its first level, first id
        last = self.starts[-1]
        mark = self.n_leaf if last == 0 else None    # leaves from here on go to final tables
        internal = None
        for l in range(H + 1):
            L = level0 + l
            if l:
                live = np.repeat(internal, 2)
                owner = None if owner is None else np.repeat(owner, 2)
            if L < self.depth and (l < H or not bottom_leaf):
                internal = live & (m[l] > 0)
                if callable(coll[l]):           # decided only for the candidates
                    internal &= ~coll[l](internal)
                elif coll[l] is not None:
                    internal &= ~coll[l]
            else:
                internal = np.zeros(live.size, dtype=bool)
            if l or not level0:                # a subtree's root is its parent's bottom node
                self.n_internal += int(np.count_nonzero(internal))
                if L < self.depth:
                    owner = self._leaves(level0, p, l, live & ~internal, m, owner, values,
                                         report)
            b = self.band(L)
            if b and L == self.starts[b] and (l < H or bottom_leaf):
                self._remap(b, level0, p, l, internal, owner, band_inner, first)
                band_inner[b] = internal
            if L == last and mark is None:
                mark = self.n_leaf
            if l < H and L < self.depth:
                t = self._thresholds(L, l, m, state, root_lo, root_hi)
                np.copyto(t, INF, where=~internal)
                self._emit(L, level0, p, l, t, band_inner, first)
        if bottom_leaf:
            self._final(level0, p, owner if self.n_leaf > mark else None, band_inner)
            return None
        lo, hi = self._bottom_intervals(H, state, root_lo, root_hi)
        if owner is None:
            owner = np.zeros(internal.size, dtype=np.int32)
        return internal, owner, lo, hi

    def _thresholds(self, L, l, m, state, root_lo, root_hi) -> np.ndarray:
        """Level L's thresholds (flat, 2^l), and the axis's interval state moved to level l."""
        a = int(self.axes[L])
        lo, hi = _interval(state.get(a), m[l].size, root_lo[a], root_hi[a])
        with np.errstate(invalid="ignore"):
            t = split_thresholds(lo, hi, m[l + 1][0::2], m[l + 1][1::2])
        if np.ndim(lo) == 0:
            lo, hi = np.full(t.size, lo), np.full(t.size, hi)
        state[a] = (l, lo, hi, t)
        return t

    def _bottom_intervals(self, H, state, root_lo, root_hi):
        n = 1 << H
        lo = np.empty((self.k, n))
        hi = np.empty((self.k, n))
        for a in range(self.k):
            lo[a], hi[a] = _interval(state.get(a), n, root_lo[a], root_hi[a])
        return lo, hi

    def _leaves(self, level0, p, l, leaf, m, owner, values, report):
        """Leaf-table entries for the leaves with mass of local level l (above the last level),
        and ``owner`` (made here when the first leaf appears) marking each leaf's id. Every
        leaf without mass is the one shared entry ``ZERO``: a descent by uniforms never reaches
        one (its thresholds make it unreachable) and a lookup needs only its 0."""
        q = np.flatnonzero(leaf)
        if not q.size:
            return owner
        if owner is None:
            owner = np.zeros(leaf.size, dtype=np.int32)
        heavy = m[l][q] > 0
        owner[q] = ZERO
        q = q[heavy]
        if report is not None:
            report.append((l, q))
        if not q.size:
            return owner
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
        return owner

    def _remap(self, b, level0, p, l, internal, owner, band_inner, first):
        """Entering band b at local level l: block ids for the internal nodes, -leaf otherwise.
        ``first[b]`` gets the subtree's first block id in band b."""
        ids = np.flatnonzero(internal)
        code = np.zeros(internal.size, dtype=np.int64) if owner is None else -owner.astype(
            np.int64)
        first[b] = self.n_ids[b] + 1
        code[ids] = first[b] + np.arange(ids.size, dtype=np.int64)
        self.n_ids[b] += ids.size
        if b == 1:
            start = (1 << self.starts[1]) + (p << l)
            self.remap1[start:start + code.size] = code
            return
        height = self.starts[b] - self.starts[b - 1]
        rows = code.reshape(-1, 1 << height)
        if self.fixed is None:
            self.remap_pieces[b].append(rows[band_inner[b - 1]].reshape(-1))
        else:
            out = self.fixed[("remap", b)].reshape(-1, 1 << height)
            start = first[b - 1]
            np.compress(band_inner[b - 1], rows, axis=0,
                        out=out[start:start + int(np.count_nonzero(band_inner[b - 1]))])

    def _emit(self, L, level0, p, l, t, band_inner, first):
        b = self.band(L)
        if b == 0:
            start = (1 << L) + (p << l)
            self.thr0[L][start:start + t.size] = t
            return
        i = L - self.starts[b]
        rows = t.reshape(-1, 1 << i)
        if self.fixed is None:
            self.pieces[L].append(rows[band_inner[b]].reshape(-1))
            return
        out = self.fixed[L].reshape(-1, 1 << i)
        count = int(np.count_nonzero(band_inner[b]))
        np.compress(band_inner[b], rows, axis=0, out=out[first[b]:first[b] + count])

    def _final(self, level0, p, owner, band_inner):
        """The last band's blocks of this subtree: their first voxels, and a final table for
        each block holding a leaf with mass above the last level (``owner`` None: none)."""
        b = len(self.starts) - 1
        height = self.depth - self.starts[b]
        if b:
            inner = band_inner[b]
            corner = self.corners(level0, p, self.starts[b] - level0, np.flatnonzero(inner))
            self.blk[0].append(corner)
            self.blk[1].append(self.strides @ corner)
            blocks = corner.shape[1]
        else:
            blocks = 1                     # one dense band: the whole tree is block 1
        off = np.full(blocks, -1, dtype=np.int64)
        self.fin[0].append(off)
        if owner is None:
            return
        # a voxel of a zero-mass leaf reads its 0 from the grid like any voxel: code 0
        code = np.where(owner == ZERO, 0, -owner.astype(np.int64))
        rows = code.reshape(1, -1) if b == 0 else code.reshape(-1, 1 << height)[inner]
        has = rows.any(axis=1)
        off[has] = self.n_fin + np.arange(int(has.sum()))
        self.n_fin += int(has.sum())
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
        remap = [None] * len(self.starts)
        if self.remap1 is not None:
            remap[1] = self.remap1
        if self.fixed is not None:
            thr += [self.fixed[level] for level in range(self.ends[0], self.depth)]
            remap[2:] = [self.fixed[("remap", b)] for b in range(2, len(self.starts))]
        else:
            for level in range(self.ends[0], self.depth):
                i = level - self.starts[self.band(level)]
                thr.append(np.concatenate([np.full(1 << i, INF)] + self.pieces.pop(level)))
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
            fin_code = np.concatenate(self.fin[1]).astype(np.int32)   # leaf ids: 31 bits
        return dict(blk_corner=blk_corner, blk_flat=blk_flat, low_corner=low,
                    low_flat=self.strides @ low, fin_off=fin_off, fin_code=fin_code)

    def _leaf_table(self) -> dict:
        first = ZERO + 1                   # entry 0 unused, entry ZERO the zero-mass leaves
        # small types: an adaptive tree can have millions of these (a level fits a byte, a
        # voxel index 31 bits)
        level = np.concatenate([np.full(first, self.depth, dtype=np.uint8)]
                               + [a.astype(np.uint8) for a in self.leaves[0]])
        corner = np.concatenate([np.zeros((self.k, first), dtype=np.int32)]
                                + [a.astype(np.int32) for a in self.leaves[1]], axis=1)
        value = np.concatenate([np.zeros(first)] + self.leaves[2])
        return dict(leaf_level=level, leaf_corner=corner, leaf_value=value)


def _interval(prev, n: int, root_lo: float, root_hi: float):
    """(lo, hi) of one axis's uniform over the n nodes of a level (arrays, or the root's
    scalars): from the axis's last split in this subtree, each node there sends its lower half
    [lo, T) and upper half [T, hi) down to its descendants (contiguous runs in heap order)."""
    if prev is None:
        return root_lo, root_hi
    _, lo, hi, t = prev
    run = n // (2 * lo.size)
    lo_n = np.repeat(np.stack([lo, t], axis=1).reshape(-1), run)
    hi_n = np.repeat(np.stack([t, hi], axis=1).reshape(-1), run)
    return lo_n, hi_n
