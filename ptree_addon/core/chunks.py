"""``Chunks``: the grid cut into the subtrees of one level, read one at a time.

A chunk is the cell of a node at level ``top`` (about 2^20 voxels). ``voxels`` gathers its
voxels in heap order (the two children of node q at 2q and 2q + 1, so every node's voxels are a
contiguous run and the masses of a level are pairwise sums of the level below); ``box_pass``
reads it in the grid's own layout instead, without a gather, for the first pass of an exact
build: the same pairwise sums in the same order (so the chunk's mass to the bit), the "all
voxels equal" flags, and the number of internal nodes at given levels.
"""
from __future__ import annotations

import numpy as np


class Chunks:
    """The grid's chunks at level ``top`` of the schedule ``axes``/``sizes``, in heap order."""

    def __init__(self, grid: np.ndarray, axes, sizes, scale: int, top: int):
        self.grid = grid
        self.flat = grid.reshape(-1)
        self.shape = np.array(grid.shape, dtype=np.int64)
        self.axes, self.sizes, self.scale, self.top = axes, sizes, scale, top
        self.strides = np.array([int(np.prod(grid.shape[a + 1:])) for a in range(grid.ndim)],
                                dtype=np.int64)
        self.extent = sizes[top]
        # flat offsets of a chunk's voxels in heap order (their coordinates on first need)
        off = np.zeros(1, dtype=np.int64)
        for level in range(top, len(axes)):
            a = int(axes[level])
            off = np.stack([off, off + int(sizes[level + 1, a]) * self.strides[a]], 1)
            off = off.reshape(-1)
        self.offsets = off
        self._coords = None

    @property
    def count(self) -> int:
        return 1 << self.top

    def corner(self, p: int) -> np.ndarray:
        c = np.zeros(self.grid.ndim, dtype=np.int64)
        for i in range(self.top):
            if (p >> (self.top - 1 - i)) & 1:
                a = int(self.axes[i])
                c[a] += self.sizes[i + 1, a]
        return c

    def inside(self, p: int) -> bool:
        return bool(np.all(self.corner(p) + self.extent <= self.shape))

    def box(self, p: int):
        c = self.corner(p)
        return tuple(slice(int(c0), int(c0 + e)) for c0, e in zip(c, self.extent))

    def any_mass(self, p: int) -> bool:
        return bool(np.any(self.grid[self.box(p)]))

    def voxels(self, p: int):
        """Chunk p's voxels in heap order (float64, scaled; padding 0) and which lie in the
        grid (None: all of them); (None, None) when the chunk lies wholly outside it."""
        c = self.corner(p)
        if np.any(c >= self.shape):
            return None, None
        if np.all(c + self.extent <= self.shape):
            v = self.flat.take(self.strides @ c + self.offsets).astype(np.float64)
            valid = None
        else:
            valid = np.all(self.coords() + c[:, None] < self.shape[:, None], axis=0)
            idx = np.where(valid, self.strides @ c + self.offsets, 0)
            v = np.where(valid, self.flat.take(idx), 0).astype(np.float64)
        if self.scale:
            v = np.ldexp(v, self.scale)
        return v, valid

    def coords(self) -> np.ndarray:
        """(k, n) voxel coordinates within a chunk, heap order (for the chunks at the faces)."""
        if self._coords is None:
            k = self.grid.ndim
            coords = np.zeros((k, 1), dtype=np.int32)
            for level in range(self.top, len(self.axes)):
                a = int(self.axes[level])
                up = coords.copy()
                up[a] += self.sizes[level + 1, a]
                coords = np.stack([coords, up], 2).reshape(k, -1)
            self._coords = coords
        return self._coords

    def box_pass(self, p: int, count_at):
        """Chunk p read in the grid's layout: (mass, all voxels equal and the chunk full,
        {level: internal nodes there} for the levels ``count_at``). Internal: mass and not all
        equal, which in an exact tree implies every ancestor is internal too."""
        box = self.grid[self.box(p)]
        if box.size == 0:
            return 0.0, False, {level: 0 for level in count_at}
        m = box.astype(np.float64) if not self.scale else np.ldexp(box.astype(np.float64),
                                                                    self.scale)
        eq = None                                      # voxels: each equal to itself
        counts = {}
        for level in range(len(self.axes) - 1, self.top - 1, -1):
            a = int(self.axes[level])
            m, eq = _pair_step(m, eq, a)
            eq = _only_full(eq, self.sizes[level], self.shape - self.corner(p))
            if level in count_at:
                counts[level] = int(np.count_nonzero((m > 0) & ~eq))
        return float(m.reshape(-1)[0]), bool(eq.reshape(-1)[0]), counts


def _pair_step(m: np.ndarray, eq, a: int):
    """Sum neighbouring cells (2j, 2j + 1) along axis a (a last odd cell pairs with padding)
    and whether all voxels below each are equal (a cell with padding: False)."""
    n = m.shape[a]
    lo = [slice(None)] * m.ndim
    hi = [slice(None)] * m.ndim
    pairs = [slice(None)] * m.ndim
    lo[a], hi[a], pairs[a] = slice(0, n, 2), slice(1, n, 2), slice(0, n // 2)
    lo, hi, pairs = tuple(lo), tuple(hi), tuple(pairs)
    out = m[lo].copy()
    m1 = m[hi]
    same = np.zeros(out.shape, dtype=bool)
    even = out[pairs]
    same[pairs] = even == m1
    if eq is not None:
        same[pairs] &= eq[lo][pairs]
        same[pairs] &= eq[hi]
    out[pairs] += m1
    return out, same


def _only_full(eq: np.ndarray, size, room) -> np.ndarray:
    """``eq`` where the cell (``size`` voxels) lies wholly inside the grid (``room`` voxels left
    from the chunk's corner on each axis)."""
    for a in range(eq.ndim):
        if eq.shape[a] * int(size[a]) > int(room[a]):
            last = [slice(None)] * eq.ndim
            last[a] = slice(eq.shape[a] - 1, eq.shape[a])
            eq[tuple(last)] = False
    return eq
