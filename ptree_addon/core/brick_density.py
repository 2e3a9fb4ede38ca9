"""Densities of a brick tree at points (``BrickTree.density``, orders 0-2), and with them the
smoothed samples (orders 1, 2), from the bricks around the points.

The dense tree's density at a voxel is the grid's value over the build's normaliser
(``Levels.voxel_values``) wherever its leaves' stored densities are that formula's bits
(``Levels.grid_exact``: always, unless sums leave float64's normal range; a constant cell's
mass / (total * its volume) is its value / (total * a voxel's volume) to the bit, both scaled
by the same power of two). ``smooth.density`` reads a tree through ``box`` and, when
``levels.grid_exact``, only ``levels.voxel_values``: here those read the voxels of the bricks
around a group of points (each point's brick and its neighbours, the taps reaching one voxel
over a face: a halo of one brick), so the smoothed density is the dense tree's, bit for bit,
for the same reason the descent is. Points are taken a batch of their bricks at a time; a
brick comes from the tree's cache or is read.
"""
from __future__ import annotations

import itertools

import numpy as np

from . import smooth as _smooth


class _Voxels:
    """What ``smooth.density`` reads of a tree's levels: the voxel densities of the loaded
    bricks (ranks ``ranks``, voxels (n, brick voxels)); zero in bricks without values."""

    grid_exact = True

    def __init__(self, tree, ranks: np.ndarray, voxels: np.ndarray):
        lay = tree.layout
        self.shape = tuple(lay.shape)
        self.strides = np.array([int(np.prod(lay.shape[a + 1:])) for a in range(lay.k)],
                                dtype=np.int64)
        self.extent = np.array(lay.extent, dtype=np.int64)[:, None]
        self.brick_strides = lay.strides
        self.rowmap = np.full(tree.n_read + 1, -1, dtype=np.int64)   # rank -1: the last entry
        self.rowmap[ranks] = np.arange(ranks.size)
        self.voxels = voxels.reshape(-1)
        self.brick_voxels = lay.brick_voxels
        self.tree = tree
        self.denom = tree.normaliser(lay.depth)

    def voxel_values(self, flat, out=None) -> np.ndarray:
        idx = np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), self.shape))
        rows = self.rowmap[self.tree.brick_ranks(idx)]
        at = rows * self.brick_voxels + self.brick_strides @ (idx % self.extent)
        v = self.voxels.take(np.maximum(at, 0))
        v[rows < 0] = 0
        return np.divide(v, self.denom, out=out, dtype=np.float64)


class OnDemandVoxels(_Voxels):
    """``_Voxels`` whose bricks are read (or taken from the tree's cache) when asked for."""

    def __init__(self, tree):
        super().__init__(tree, np.zeros(0, dtype=np.int64),
                         np.zeros((0, tree.layout.brick_voxels), np.float32))

    def voxel_values(self, flat, out=None) -> np.ndarray:
        idx = np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), self.shape))
        ranks = np.unique(self.tree.brick_ranks(idx))
        ranks = ranks[ranks >= 0]
        self.rowmap[:] = -1
        self.rowmap[ranks] = np.arange(ranks.size)
        self.voxels = self.tree.brick_voxels(ranks).reshape(-1)
        return super().voxel_values(flat, out)


class _Lens:
    """A tree as ``smooth`` sees it: ``box`` and ``levels``."""

    def __init__(self, box, levels):
        self.box = box
        self.levels = levels


def density(tree, x: np.ndarray, order: int) -> np.ndarray:
    """(N,) the density of order ``order`` at checked points ``x`` (N, k): ``ProbabilityTree.
    density``'s bits on the whole grid; 0 outside the box."""
    lay, box = tree.layout, tree.box
    out = np.zeros(x.shape[0])
    inside = np.flatnonzero(box.inside(x))
    if not inside.size:
        return out
    idx = box.voxel_index(x[inside]).T
    rank = tree.brick_ranks(idx)
    order_ = np.argsort(rank, kind="stable")
    inside, idx, rank = inside[order_], idx[:, order_], rank[order_]
    bricks, starts = np.unique(rank, return_index=True)
    ends = np.append(starts[1:], rank.size)
    batch = max(1, tree.batch_bricks // 3 ** lay.k)
    for s in range(0, bricks.size, batch):
        e = min(s + batch, bricks.size)
        part = slice(int(starts[s]), int(ends[e - 1]))
        near = _halo(tree, idx[:, part])
        voxels = tree.brick_voxels(near)
        lens = _Lens(box, _Voxels(tree, near, voxels))
        pts = x[inside[part]]
        if order:
            out[inside[part]] = _smooth.density(lens, pts, order)
        else:
            flat = lens.levels.strides @ box.voxel_index(pts).T
            out[inside[part]] = lens.levels.voxel_values(flat)
    return out


def _halo(tree, idx: np.ndarray) -> np.ndarray:
    """Ranks of the occupied bricks holding the voxels ``idx`` (k, n) or a neighbour of one
    (one voxel away on every axis: what the B-spline taps of orders 1 and 2 reach)."""
    n = np.array(tree.layout.shape, dtype=np.int64)[:, None]
    found = []
    for step in itertools.product((-1, 0, 1), repeat=idx.shape[0]):
        moved = np.clip(idx + np.array(step, dtype=np.int64)[:, None], 0, n - 1)
        found.append(np.unique(tree.brick_ranks(moved)))
    ranks = np.unique(np.concatenate(found))
    return ranks[ranks >= 0]


def read_box(tree, j0, j1) -> np.ndarray:
    """The grid's values on the voxel box [j0, j1) from the bricks it meets (zero elsewhere)."""
    lay = tree.layout
    j0 = np.maximum(np.asarray(j0, dtype=np.int64), 0)
    j1 = np.minimum(np.asarray(j1, dtype=np.int64), lay.shape)
    out = np.zeros(tuple(int(n) for n in np.maximum(j1 - j0, 0)), dtype=tree.dtype)
    if not out.size:
        return out
    e = np.array(lay.extent, dtype=np.int64)
    lattice = [np.arange(a // s, -(-b // s)) * s for a, b, s in zip(j0, j1, e)]
    origins = np.stack(np.meshgrid(*lattice, indexing="ij"), -1).reshape(-1, lay.k).T
    ranks = tree.brick_ranks(origins)
    keep = ranks >= 0
    voxels = tree.brick_voxels(ranks[keep])
    for o, v in zip(origins[:, keep].T, voxels):
        lo, hi = np.maximum(o, j0), np.minimum(o + e, j1)
        brick = v.reshape(lay.extent)
        out[tuple(slice(int(a - b), int(c - b)) for a, b, c in zip(lo, j0, hi))] = \
            brick[tuple(slice(int(a - b), int(c - b)) for a, b, c in zip(lo, o, hi))]
    return out


class LazyGrid:
    """A brick tree's grid as an array-like: ``shape``, ``dtype``, ``[slices]`` (steps of 1)."""

    def __init__(self, tree):
        self.tree = tree
        self.shape = tuple(tree.shape)
        self.dtype = tree.dtype

    def __getitem__(self, key) -> np.ndarray:
        key = key if isinstance(key, tuple) else (key,)
        if len(key) != len(self.shape) or not all(isinstance(s, slice) and s.step in (None, 1)
                                                  for s in key):
            raise TypeError("a brick tree's grid is read by boxes: index it with one slice "
                            "(step 1) per axis")
        box = [s.indices(n) for s, n in zip(key, self.shape)]
        return read_box(self.tree, [b[0] for b in box], [b[1] for b in box])
