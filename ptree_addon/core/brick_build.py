"""Pass 1 of the brick tree (``bricks``): read every occupied brick once, check it, and keep its
levels down to ``layout.stored`` (masses and "all voxels equal, with mass" flags, heap order).

A brick's masses are the dense build's pairwise sums (``chunks.box_pass``: the two halves of
each split, deepest level first, float64) done in the brick's own array layout, without a
gather (``reduce``); the cells of level ``stored`` are then put in heap order and summed on up
to the brick's root in heap order (``brick_walk.heap_pyramid``). Float addition is commutative,
and every node's mass is the sum of its two children's whichever layout holds them, so every
mass is the dense tree's to the bit.
"""
from __future__ import annotations

import numpy as np

from .brick_layout import BrickError, BrickLayout
from .brick_walk import equal_pyramid, heap_pyramid, thresholds


class BrickCache:
    """Bricks' voxels by position, at most ``limit`` bytes. A brick is kept while there is room
    and never evicted: the bricks are always visited in the same (sorted) order, for which
    evicting the least recently used would keep none of those needed next (a scan)."""

    def __init__(self, limit: int):
        self.limit = max(0, int(limit))
        self.items: dict = {}
        self.nbytes = 0

    def get(self, p: int):
        return self.items.get(p)

    def room(self, nbytes: int) -> bool:
        return self.nbytes + nbytes <= self.limit

    def put(self, p: int, voxels: np.ndarray) -> None:
        if p in self.items or not self.room(voxels.nbytes):
            return
        self.items[p] = voxels
        self.nbytes += voxels.nbytes

    def clear(self) -> None:
        self.items.clear()
        self.nbytes = 0


class Stored:
    """The kept levels of the occupied bricks (``positions``, sorted; ``origins`` (k, n) their
    first voxels): ``m[l]`` (n, 2^l) float64 masses of the cells l levels below each brick's root
    (l = 0 .. stored - level), ``eq[l]`` the same shape of flags (None: no such cell in any
    brick), ``thr[l]`` (l < stored - level) their thresholds once ``set_thresholds`` has run.
    ``dtype``: the bricks' (all alike); ``peak``: their largest value."""

    def __init__(self, layout: BrickLayout, positions: np.ndarray):
        kept = layout.stored - layout.level
        self.positions = positions
        self.origins = layout.origins(positions).T
        self.m = [np.zeros((positions.size, 1 << lv)) for lv in range(kept + 1)]
        self.eq = [None] * (kept + 1)
        self.thr = [np.empty((positions.size, 1 << lv)) for lv in range(kept)]
        self.dtype = None
        self.peak = 0.0

    @property
    def nbytes(self) -> int:
        arrays = self.m + self.thr + [e for e in self.eq if e is not None]
        return int(sum(a.nbytes for a in arrays) + self.positions.nbytes + self.origins.nbytes)

    def set_thresholds(self, layout: BrickLayout, lo: np.ndarray, hi: np.ndarray,
                       rows: int = 1 << 12) -> None:
        """The kept levels' thresholds, from each brick's root interval ``lo``, ``hi`` (k, n),
        ``rows`` bricks at a time (their intervals are handed down level by level)."""
        axes = layout.axes[layout.level:layout.stored]
        for s in range(0, self.positions.size, rows):
            part = slice(s, s + rows)
            got = thresholds([a[part] for a in self.m], axes, lo[:, part], hi[:, part])
            for lv, t in enumerate(got):
                self.thr[lv][part] = t

    def put(self, rows: slice, m: list, eq: list) -> None:
        for lv, a in enumerate(m):
            self.m[lv][rows] = a
        for lv, e in enumerate(eq):
            if e is None:
                continue
            if self.eq[lv] is None:
                self.eq[lv] = np.zeros(self.m[lv].shape, dtype=bool)
            self.eq[lv][rows] = e


def read_stack(layout: BrickLayout, read_brick, positions: np.ndarray, dtype=None,
               check: bool = True):
    """The bricks at ``positions`` read into one (n, *extent) array, zero outside the grid.
    ``dtype``: the dtype every brick must have (None: the first brick's). With ``check``, a
    brick holding NaN, infinities or negative values is a ``BrickError`` naming it. Returns
    (stack, least value per brick (None without check))."""
    origins = layout.origins(positions)
    stack = None
    for i, o in enumerate(origins):
        origin = tuple(int(v) for v in o)
        arr = read_brick(origin)
        dtype = check_brick(layout, origin, arr, dtype)
        if stack is None:
            stack = np.empty((positions.size,) + layout.extent, dtype=dtype)
        if arr.shape == layout.extent:
            stack[i] = arr
        else:
            stack[i] = 0
            stack[(i,) + tuple(slice(0, n) for n in arr.shape)] = arr
    if not check:
        return stack, None
    rows = stack.reshape(positions.size, -1)
    low, high = rows.min(axis=1), rows.max(axis=1)
    bad = ~(np.isfinite(low) & np.isfinite(high))
    for flags, what in ((bad, "NaN or infinite values"), (low < 0, "negative values")):
        if flags.any():
            o = tuple(int(v) for v in origins[np.flatnonzero(flags)[0]])
            raise BrickError(f"the brick at {o} holds {what}; an importance must be finite and "
                             ">= 0 (clip or replace them first)")
    return stack, high


def check_brick(layout: BrickLayout, origin: tuple, arr, dtype):
    """``arr`` is what ``read_brick(origin)`` must return (``BrickError`` otherwise); its dtype."""
    if not isinstance(arr, np.ndarray) or arr.dtype not in (np.float32, np.float64):
        raise BrickError(f"read_brick({origin}) must return a float32 or float64 numpy array, "
                         f"got {type(arr).__name__} {getattr(arr, 'dtype', '')}")
    if dtype is not None and arr.dtype != dtype:
        raise BrickError(f"read_brick({origin}) returned {arr.dtype}, the bricks before it "
                         f"{np.dtype(dtype)}: every brick must have the same dtype")
    want = layout.brick_shape(origin)
    if arr.shape != want:
        raise BrickError(f"read_brick({origin}) returned shape {arr.shape}; the brick's part "
                         f"inside the grid is {want}")
    return arr.dtype


def reduce(stack: np.ndarray, layout: BrickLayout, upto: int):
    """Masses of the cells of level ``upto`` of bricks ``stack`` (nb, *extent) in the bricks'
    own layout (float64), and their "all voxels equal, with mass" flags (None: none)."""
    m, cur = stack, None
    for L in range(layout.depth - 1, upto - 1, -1):
        ax = 1 + int(layout.axes[L])
        lo = [slice(None)] * m.ndim
        hi = [slice(None)] * m.ndim
        lo[ax], hi[ax] = slice(0, None, 2), slice(1, None, 2)
        a0, a1 = m[tuple(lo)], m[tuple(hi)]
        if L == layout.depth - 1 or cur is not None:
            same = a0 == a1
            if cur is None:
                same &= a0 > 0
            else:
                same &= cur[tuple(lo)]
                same &= cur[tuple(hi)]
            cur = same if same.any() else None
        m = np.add(a0, a1, dtype=np.float64)
    if upto == layout.depth:              # the cells are voxels: equal, with mass, when > 0
        m, cur = stack.astype(np.float64), stack > 0
    return m, cur


def brick_levels(stack: np.ndarray, layout: BrickLayout):
    """The kept levels (``Stored``'s m and eq, levels 0 .. stored - level) of bricks ``stack``."""
    nb = stack.shape[0]
    m, cur = reduce(stack, layout, layout.stored)
    heap = np.take(m.reshape(nb, -1), layout.cell_offsets, axis=1)
    levels = heap_pyramid(heap)
    if cur is None:
        return levels, [None] * len(levels)
    flags = np.take(cur.reshape(nb, -1), layout.cell_offsets, axis=1)
    return levels, equal_pyramid(levels, flags)


def first_pass(layout: BrickLayout, read_brick, positions: np.ndarray, batch: int,
               cache=None, progress=None) -> Stored:
    """Read, check and reduce the bricks at ``positions`` (sorted), ``batch`` at a time;
    ``cache`` (``room(nbytes)``, ``put(position, voxels)``) gets a flat copy of each brick's
    voxels while it has room; ``progress(fraction)`` is called after each batch (what it
    raises, a cancel, propagates)."""
    out = Stored(layout, positions)
    for s in range(0, positions.size, batch):
        if progress is not None:
            progress(s / max(positions.size, 1))
        sel = positions[s:s + batch]
        stack, high = read_stack(layout, read_brick, sel, out.dtype)
        out.dtype = stack.dtype
        out.peak = max(out.peak, float(high.max()))
        m, eq = brick_levels(stack, layout)
        if cache is not None:
            keep(cache, sel, stack.reshape(sel.size, -1))
        del stack
        out.put(slice(s, s + sel.size), m, eq)
    return out


def keep(cache, positions: np.ndarray, rows: np.ndarray) -> None:
    """Offer ``cache`` the bricks' voxels ``rows`` (n, voxels): as views of ``rows`` when all of
    them fit (the array is then held by the cache alone: no copy), else copies while room."""
    whole = cache.room(rows.nbytes)
    for p, v in zip(positions, rows):
        if cache.room(v.nbytes):
            cache.put(int(p), v if whole else v.copy())


def load(layout: BrickLayout, read_brick, cache, positions: np.ndarray, dtype,
         stats: dict) -> np.ndarray:
    """(n, brick voxels) of the bricks at ``positions``: from ``cache``, or read (unchecked:
    pass 1 checked them) and offered to it; ``stats`` counts reads and hits."""
    if not positions.size:
        return np.zeros((0, layout.brick_voxels), dtype=dtype)
    got = [cache.get(int(p)) for p in positions]
    missing = np.array([p for p, g in zip(positions, got) if g is None], dtype=np.int64)
    stats["cache_hits"] = stats.get("cache_hits", 0) + positions.size - missing.size
    if not missing.size:
        return np.stack(got)
    stack = read_stack(layout, read_brick, missing, dtype, False)[0].reshape(missing.size, -1)
    stats["bricks_read"] = stats.get("bricks_read", 0) + missing.size
    keep(cache, missing, stack)
    if missing.size == positions.size:
        return stack
    fresh = iter(stack)
    return np.stack([next(fresh) if g is None else g for g in got])
