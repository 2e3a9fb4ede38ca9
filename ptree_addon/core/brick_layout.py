"""``BrickLayout``: the dense tree's cells at one level of its split schedule, used as bricks.

The dense build (``build.split_schedule``) splits a grid of shape (n_0, ..., n_{k-1}) at the
midpoints of power-of-two cells, cycling through the axes; at level L every cell has the same
extent ``sizes[L]`` (powers of two) and cell p (its heap position, 0 .. 2^L - 1) has its first
voxel where the bits of p put it. A brick is such a cell at the layout's ``level``: a subtree of
the dense tree, so a tree over bricks is the dense tree itself, cut in two. Bricks at the grid's
upper faces stick out of it (the dense tree pads with zeros there): ``brick_shape`` is the part
inside, what a reader returns.

The tree keeps a brick's levels down to ``stored`` (cells of 2^leaf_bits voxels) from the pass
that reads every brick for its mass; below, each sample's cell is rebuilt from its voxels.
"""
from __future__ import annotations

import numpy as np

from .brick_walk import node_corners
from .build import split_schedule
from .errors import PTreeError

DEFAULT_BRICK_BITS = 15   # 2^15 voxels a brick (32^3 on a cube): 13-15 us a copy, 1 ns a voxel
MAX_TOP_LEVELS = 24       # at most 2^24 bricks: the top's masses are dense (2 x 128 MiB)
MAX_BRICK_BITS = 24       # a brick of 2^24 voxels (64 MiB of float32 a read)
_TABLE_BITS = 20         # cells' corners tabulated up to 2^20 cells a brick
DEFAULT_LEAF_BITS = 5     # the last 5 levels rebuilt per sample (32 voxels): 0.5 B a voxel kept


class BrickError(PTreeError):
    """A brick tree cannot be built from what it was given: a bad shape, brick size, origin
    list or brick array (its origin is named), or bricks holding no mass at all."""


class BrickUnsupportedError(PTreeError):
    """What the dense tree does and the brick tree does not do yet; the message names it."""


class BrickLayout:
    """Bricks of a grid of ``shape``: the dense tree's cells ``brick_bits`` levels above the
    voxels (fewer for a grid of fewer levels). Attributes: ``shape``, ``k``, ``axes``, ``sizes``,
    ``half`` (the schedule), ``depth``, ``level`` (of the bricks), ``height`` (levels inside a
    brick), ``extent`` (voxels a brick spans per axis), ``count`` (bricks per axis that meet the
    grid), ``n_positions`` (2^level).

    ``leaf_bits``: the last levels of a brick (at most ``leaf_bits``, the cells of 2^leaf_bits
    voxels) are not kept by the tree but rebuilt from a brick's voxels for each sample reaching
    them; ``stored`` is the deepest level kept. ``cell_offsets``: flat C-order index of the cell
    at heap position q of level ``stored`` in the array of a brick's cells there;
    ``node_offsets``: flat C-order offsets, in a brick array, of the voxels of a cell of level
    ``stored`` in heap order, from its first voxel; ``strides``: of a brick array."""

    def __init__(self, shape, brick_bits: int = DEFAULT_BRICK_BITS,
                 leaf_bits: int = DEFAULT_LEAF_BITS):
        self.shape = _check_shape(shape)
        self.k = len(self.shape)
        brick_bits = _check_bits(brick_bits, "brick_bits", 0, "the voxels a brick holds")
        leaf_bits = _check_bits(leaf_bits, "leaf_bits", 1, "the voxels of the cells rebuilt "
                                "for each sample")
        self.axes, self.sizes = split_schedule(self.shape)
        self.depth = len(self.axes)
        self.level = max(0, self.depth - brick_bits)
        if self.level > MAX_TOP_LEVELS:
            raise BrickError(
                f"bricks of 2^{brick_bits} voxels cut a grid of shape {self.shape} "
                f"({self.depth} levels) into 2^{self.level} brick positions, over the "
                f"2^{MAX_TOP_LEVELS} the top levels hold: use brick_bits >= "
                f"{self.depth - MAX_TOP_LEVELS}")
        self.height = self.depth - self.level
        self.stored = self.depth - min(leaf_bits, self.height)
        self.half = (self.sizes[np.arange(self.depth) + 1, self.axes] if self.depth
                     else np.zeros(0, dtype=np.int64))
        self.extent = tuple(int(e) for e in self.sizes[self.level])
        self.n_positions = 1 << self.level
        n = np.array(self.shape, dtype=np.int64)
        e = np.array(self.extent, dtype=np.int64)
        self.count = tuple(int(c) for c in -(-n // e))
        self.strides = _c_strides(self.extent)
        kept = self.stored - self.level
        cells = self.local_corners(kept, np.arange(1 << kept)) // self.sizes[self.stored][:, None]
        cell_shape = tuple(int(c) for c in e // self.sizes[self.stored])
        self.cell_offsets = _c_strides(cell_shape) @ cells
        below = node_corners(self.axes[self.stored:], self.half[self.stored:], self.k,
                             self.depth - self.stored, np.arange(1 << (self.depth - self.stored)))
        self.node_offsets = self.strides @ below
        self.small_corner = below                   # (k, 2^(depth - stored))
        self.cell_corner = (self.local_corners(kept, np.arange(1 << kept))
                            if kept <= _TABLE_BITS else None)

    @property
    def brick_voxels(self) -> int:
        return 1 << self.height

    def corners(self, level: int, j) -> np.ndarray:
        """(k, n) first voxels of the cells ``j`` of ``level`` (<= the bricks' level)."""
        return node_corners(self.axes, self.half, self.k, level, np.asarray(j, dtype=np.int64))

    def local_corners(self, level: int, q) -> np.ndarray:
        """(k, n) first voxels, from their brick's first voxel, of the cells at heap positions
        ``q`` of ``level`` levels below a brick's root."""
        return node_corners(self.axes[self.level:], self.half[self.level:], self.k, level,
                            np.asarray(q, dtype=np.int64))

    def cell_corners(self, q) -> np.ndarray:
        """(k, n) first voxels, from their brick's, of the cells of level ``stored`` at heap
        positions ``q`` (a table lookup where the table is small enough)."""
        if self.cell_corner is not None:
            return np.take(self.cell_corner, q, axis=1)
        return self.local_corners(self.stored - self.level, q)

    def origins(self, positions) -> np.ndarray:
        """(n, k) first voxels of the bricks at heap ``positions``."""
        return self.corners(self.level, positions).T

    def positions(self, origins) -> np.ndarray:
        """(n,) heap positions of bricks given by their first voxels (n, k): each must be a
        multiple of ``extent`` inside the grid (``BrickError`` naming the first that is not)."""
        try:
            o = np.asarray(origins, dtype=np.int64)
        except (TypeError, ValueError, OverflowError):
            raise BrickError(f"brick origins must be integers, got {origins!r}") from None
        if o.size == 0:
            return np.zeros(0, dtype=np.int64)
        if o.ndim != 2 or o.shape[1] != self.k:
            raise BrickError(f"brick origins must be an (n, {self.k}) array, got shape "
                             f"{o.shape}")
        e = np.array(self.extent, dtype=np.int64)
        bad = np.flatnonzero(np.any((o % e != 0) | (o < 0) | (o >= self.shape), axis=1))
        if bad.size:
            raise BrickError(f"brick origin {tuple(int(v) for v in o[bad[0]])} is not the first "
                             f"voxel of a brick of this layout: it must be a multiple of the "
                             f"extent {self.extent} inside the grid {self.shape}")
        p = np.zeros(o.shape[0], dtype=np.int64)
        for i in range(self.level):
            a, h = int(self.axes[i]), int(self.half[i])
            p = (p << 1) | ((o[:, a] // h) & 1)
        return p

    def grid_positions(self) -> np.ndarray:
        """Heap positions of every brick that meets the grid, sorted."""
        axes = [np.arange(c, dtype=np.int64) * e for c, e in zip(self.count, self.extent)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, self.k)
        return np.sort(self.positions(grid))

    def tree_bytes(self, n_occupied: int) -> int:
        """Bytes a tree over ``n_occupied`` bricks keeps (cache and planes aside): the levels
        above the bricks (masses, thresholds) and each brick's kept levels (masses,
        thresholds, first voxel), float64: about 24 / 2^leaf_bits bytes a voxel of the bricks,
        plus a pass's batch."""
        kept = self.stored - self.level
        top = 3 * 8 << self.level
        return int(top + int(n_occupied) * (8 * ((2 << kept) + (1 << kept)) + 8 * (self.k + 1)))

    def brick_shape(self, origin) -> tuple:
        """The part of the brick at ``origin`` inside the grid (what a reader returns)."""
        return tuple(int(min(e, n - int(o))) for e, n, o in zip(self.extent, self.shape, origin))


def _c_strides(shape) -> np.ndarray:
    return np.array([int(np.prod(shape[a + 1:])) for a in range(len(shape))], dtype=np.int64)


def _check_bits(bits, name: str, low: int, what: str) -> int:
    if isinstance(bits, (bool, np.bool_)) or not isinstance(bits, (int, np.integer)) \
            or not low <= int(bits) <= MAX_BRICK_BITS:
        raise BrickError(f"{name} must be an integer in [{low}, {MAX_BRICK_BITS}] (log2 of "
                         f"{what}), got {bits!r}")
    return int(bits)


def _check_shape(shape) -> tuple:
    try:
        s = tuple(int(n) for n in shape)
        ok = all(int(n) == n for n in shape)
    except (TypeError, ValueError, OverflowError):
        raise BrickError(f"shape must be a sequence of voxel counts, got {shape!r}") from None
    if not s or not ok or min(s) < 1:
        raise BrickError(f"shape must hold at least one axis of >= 1 voxel, got {shape!r}")
    return s
