"""Grids of a sequence on one lattice, so the tree's split planes stay put from frame to frame.

A reader returns only a frame's active box, and the tree splits that box at its midpoints: when
a simulation's smoke grows, every split plane moves and every glyph with it. Padding each frame
to the smallest block of the dyadic lattice (``dyadic_block``: a power-of-two size, aligned to
half of it in the file's own index space) that holds its box makes the splits those of one
global lattice: a frame's tree differs from the last one's only where the density did. Zero
padding costs the tree's leaves nothing (it collapses), but the padded grid is dense: its memory is checked against the budget before the
padding is made (``anchored(..., budget=)``).

The add-on reads every frame of an animated volume this way (``blender/read/sources.py``, when the
``animate`` setting is on: the panel's *Follow the timeline*, the batch's ``--frames``, the
farm's frames); a scatter that does not animate reads the active box only, as before.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np

from ..core.errors import PTreeError
from ..io.errors import BudgetError
from ..io.grid import Grid, check_budget


def dyadic_block(lo: int, hi: int) -> tuple:
    """The smallest [start, start + size) that holds the voxels lo .. hi (inclusive) with size a
    power of two 2^k and start a multiple of 2^(k-1) (any start for size 1): the tree splits it
    at its midpoint, a multiple of 2^(k-1), and its halves at multiples of 2^(k-2) and so on,
    so every split plane is one of the one lattice (the planes at the multiples of the powers of
    two in the file's index space), whatever the box. Asking start to be a multiple of the size
    itself would give the same planes but no block at all for a box holding -1 and 0, and a
    block up to unboundedly many times the box for one straddling a large power of two
    ([1000, 1100] -> [0, 2048)); this block is at most 4 times the box's extent (here
    [896, 1152))."""
    lo, hi = int(lo), int(hi)
    if hi < lo:
        raise PTreeError(f"dyadic_block: empty range {lo} .. {hi}")
    size = 1
    while True:
        half = max(size // 2, 1)
        start = (lo // half) * half
        if start + size > hi:
            return start, size
        size *= 2


def _blocks(grid: Grid):
    lo, hi = grid.meta.get("bbox_min"), grid.meta.get("bbox_max")
    if lo is None or hi is None or np.ndim(grid.values) != 3:
        return None
    f = int(grid.meta.get("downsample", 1))
    # in voxels of the grid as read (a downsampled voxel is f file voxels)
    lo_v = [int(x) // f for x in lo]
    return [dyadic_block(lv, lv + s - 1) + (lv,) for lv, s in zip(lo_v, grid.values.shape)]


def anchored(grid: Grid, budget: Optional[int] = None, held: tuple = (0, ""),
             zero_padding: bool = False) -> Grid:
    """``grid`` padded with zeros to the dyadic block (``dyadic_block``) of its active box in
    the file's index space (``meta['bbox_min']``, ``bbox_max``, in file voxels; with a downsampling f the block
    is one of the downsampled voxels, starting at ``bbox_min // f``); the same grid where the
    reader gives no box. ``budget`` (bytes; None = automatic): the padded grid and the build
    over it must fit (``pipeline.BUILD_COPIES`` float32 copies, the build's own check, with
    ``held``: (bytes, what) held beside them), refused before the padding is allocated with a
    ``BudgetError`` saying so. ``zero_padding``: the importance of the padding is zero (the
    value itself), so the tree and the build's scratch follow the active box alone (12 bytes a
    voxel) and only the padded grid and its importance the block (8 bytes a voxel)."""
    box = _blocks(grid)
    if box is None:
        return grid
    starts, sizes, lo_v = zip(*box)
    n = grid.values.shape
    from .pipeline import build_copies
    cells = int(np.prod(sizes))
    copies = build_copies(cells, int(np.prod(n)) if zero_padding else None)
    held_bytes, held_what = held[0], held[1]
    if grid.vectors is not None:            # the padded vector grid beside the scalar copies
        held_bytes += 12 * cells
        held_what = " and ".join(w for w in (held_what, "the vector grid") if w)
    try:
        check_budget(sizes, itemsize=4, copies=copies, budget=budget,
                     path=grid.source, grid=grid.name, held=held_bytes, held_what=held_what)
    except BudgetError as e:
        raise BudgetError(
            f"an animated frame is padded from its active box "
            f"{'x'.join(map(str, n))} to the block {'x'.join(map(str, sizes))} of one lattice "
            f"(so glyphs stay put from frame to frame): {e.args[0]}", e.factor) from None
    before = [l - st for l, st in zip(lo_v, starts)]
    pad = [(b, size - b - s) for b, size, s in zip(before, sizes, n)]
    values = np.pad(grid.values, pad)
    vectors = None if grid.vectors is None else np.pad(grid.vectors, pad + [(0, 0)])
    shift = np.eye(4)
    shift[:3, 3] = -np.array(before, dtype=np.float64)     # new corner p -> old p - before
    meta = dict(grid.meta, anchored_box=(tuple(starts), tuple(sizes)),
                active_cells=int(np.prod(n)))
    placement = grid.placement.shifted(shift) if grid.placement is not None else None
    return replace(grid, values=values, vectors=vectors, placement=placement,
                   index_to_world=np.asarray(grid.index_to_world) @ shift, meta=meta)
