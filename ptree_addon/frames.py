"""Grids of a sequence on one lattice, so the tree's split planes stay put from frame to frame.

A reader returns only a frame's active box, and the tree splits that box at its midpoints: when
a simulation's smoke grows, every split plane moves and every glyph with it. Padding each frame
to the smallest dyadic block (aligned to a power of two in the file's own index space) that
holds its box makes the splits those of one global lattice: a frame's tree differs from the
last one's only where the density did. Zero padding costs the tree nothing (it collapses).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .io.grid import Grid


def dyadic_block(lo: int, hi: int) -> tuple:
    """The smallest [start, start + size) with size a power of two and start a multiple of
    size that holds the voxels lo .. hi (inclusive)."""
    size = 1
    while True:
        start = (lo // size) * size
        if start + size > hi:
            return start, size
        size *= 2


def anchored(grid: Grid) -> Grid:
    """``grid`` padded with zeros to the dyadic block of its active box in the file's index
    space (``meta['bbox_min']``, ``bbox_max``, in units of the downsampled voxel); the same grid
    where the reader gives no box."""
    lo, hi = grid.meta.get("bbox_min"), grid.meta.get("bbox_max")
    if lo is None or hi is None or grid.values.ndim != 3:
        return grid
    f = int(grid.meta.get("downsample", 1))
    # in voxels of the grid as read (a downsampled voxel is f file voxels)
    lo_v = [int(x) // f for x in lo]
    n = grid.values.shape
    starts, sizes = zip(*(dyadic_block(l, l + s - 1) for l, s in zip(lo_v, n)))
    before = [l - st for l, st in zip(lo_v, starts)]
    pad = [(b, size - b - s) for b, size, s in zip(before, sizes, n)]
    values = np.pad(grid.values, pad)
    vectors = None if grid.vectors is None else np.pad(grid.vectors, pad + [(0, 0)])
    shift = np.eye(4)
    shift[:3, 3] = -np.array(before, dtype=np.float64)     # new corner p -> old p - before
    meta = dict(grid.meta, anchored_box=(tuple(starts), tuple(sizes)))
    if "index_to_object" in meta:
        meta["index_to_object"] = meta["index_to_object"] @ shift
    return replace(grid, values=values, vectors=vectors,
                   index_to_world=np.asarray(grid.index_to_world) @ shift, meta=meta)
