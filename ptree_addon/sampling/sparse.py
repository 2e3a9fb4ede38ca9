"""The sparse path (issue 22): a ``SparseVolume`` (openvdb's tree, no dense copy) -> a brick
tree (``core.bricks.BrickTree``) and the record the scatter service, the domains, the figures
and the cache read, ``SparseTree``: the same protocol as ``pipeline.GridTree`` (``grid``,
``settings``, ``tree``, ``importance``, ``spacing``, ``budget``, ``k``, ``affords``,
``values_at``, ``importance_at``, ``support_voxels``, ``clipped``, ``nbytes``, ``stats``).

Supported: the element-wise importance modes (VALUE with negatives CLIP/ABS/ERROR, ISOSURFACE,
either with a clamp; gamma needs a clamp, since without one it is relative to the whole grid's
maximum), orientation NONE and GRADIENT (``SparseTree.gradient_at``: brick by brick with a halo),
orders 0-2, slices, slabs, plane objects and regions. Order-0 positions and pdfs, and the
gradient directions, are the dense path's bit for bit (``tests/blender/test_sparse_scatter.py``).
Refused by ``settings.rules.sparse_refusal`` (``SparseError``) naming what to change: GRADIENT
and CONTOUR importance, gamma without a clamp, VECTOR orientation, the curve pattern, the relax,
tolerance > 0.

Memory: the loaded grid (openvdb's ``memUsage``), the tree's kept levels
(``layout.tree_bytes`` of the occupied bricks) and a pass's scratch, checked against the budget
after the occupancy probes and before pass 1 reads a brick; the brick cache gets what is left,
half of what is left, up to ``CACHE_BYTES``. The record keeps the openvdb grid alive and counts it
in ``nbytes``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from typing import Callable, Optional

import numpy as np

from .. import fields
from ..core.bricks import DEFAULT_BATCH_VOXELS, DEFAULT_CACHE_BYTES, BrickLayout, BrickTree
from ..core.brick_layout import DEFAULT_BRICK_BITS, DEFAULT_LEAF_BITS, BrickError
from ..core.errors import PTreeError
from ..io import placement, vdb_bricks
from ..io.memory import default_budget
from ..io.sparse_volume import SparseVolume, check_loaded
from ..settings import rules
from ..settings.row import SettingsError

__all__ = ["SparseError", "SparseTree", "build", "need", "refusal", "SCRATCH_BYTES"]

# a pass's scratch beside the kept levels: a batch of bricks read (float32 and float64 masses)
# and 2^16 samples rebuilding their cells (~40 MiB, core.bricks)
SCRATCH_BYTES = 3 * 4 * DEFAULT_BATCH_VOXELS + (40 << 20)
SAMPLE_CHUNK = 1 << 16                  # samples that rebuild their cells at a time (pass 2)


def scratch(voxels_read: int, glyphs: int = SAMPLE_CHUNK) -> int:
    """A pass's scratch for a tree over ``voxels_read`` voxels of occupied bricks drawing
    ``glyphs`` points: a batch of bricks read (its float32 voxels and their importance, 8 bytes
    a voxel; the masses are per cell) and the samples rebuilding their cells (640 bytes a
    sample, 2^16 at a time), so a small grid or a few glyphs are not charged the largest batch
    (issue 26: the estimate within 25% of the use; 12 bytes a voxel measured 30% high on a
    192^3 grid, tests/blender/test_memory_budget.py)."""
    batch = 2 * 4 * min(int(voxels_read), DEFAULT_BATCH_VOXELS)
    return batch + ((40 << 20) * min(int(glyphs), SAMPLE_CHUNK)) // SAMPLE_CHUNK
CACHE_BYTES = max(DEFAULT_CACHE_BYTES, 1 << 30)   # a re-scatter reads no brick again (issue 22)


class SparseError(SettingsError):
    """A setting the sparse path does not support (yet), named with what to change."""


def refusal(v: dict, name: Callable = lambda s: s) -> Optional[str]:
    """Why the sparse path cannot build or scatter settings ``v`` (a values dict or a record's
    fields), or None (``settings.rules.sparse_refusal``: ``--sparse ON`` is refused there,
    before any work, in the caller's words)."""
    return rules.sparse_refusal(v, name)


def need(shape, mem_bytes: int, voxels: Optional[int] = None,
         glyphs: int = SAMPLE_CHUNK) -> int:
    """Bytes the sparse build of a grid of ``shape`` (its active box) takes at most, from the
    file's metadata alone: the loaded grid (``mem_bytes``), the tree's kept levels over every
    brick the ``voxels`` active voxels may touch, and a pass's scratch (the cache aside)."""
    try:
        layout = _layout(shape)
    except SparseError:
        return 1 << 62                 # no brick tree takes this box: it never fits
    bricks = int(np.prod([-(-int(n) // e) for n, e in zip(shape, layout.extent)]))
    if voxels is not None:
        bricks = min(bricks, max(int(voxels), 1))
    read = min(bricks * int(np.prod(layout.extent)), int(np.prod([int(n) for n in shape])))
    return int(mem_bytes) + layout.tree_bytes(bricks) + scratch(read, glyphs)


def _layout(shape, path: str = "", name: str = "") -> BrickLayout:
    """The brick layout of ``shape``; a box too large for its top levels is a ``SparseError``
    naming the box (not the layout's own parameters)."""
    try:
        return BrickLayout(shape, DEFAULT_BRICK_BITS, DEFAULT_LEAF_BITS)
    except BrickError as e:
        raise SparseError(f"the active box {tuple(int(n) for n in shape)} of grid {name!r} "
                          f"is too large for the brick tree ({e}); crop the volume to where "
                          "its data is") from None


def _fields(s) -> dict:
    return {f: getattr(s, f) for f in getattr(s, "__dataclass_fields__", {})}


@dataclass(frozen=True)
class SparseTree:
    """A sparse grid, its brick tree and what glyphs need: what the cache keeps."""
    grid: SparseVolume
    settings: object                     # pipeline.BuildSettings
    tree: BrickTree
    build_seconds: float
    spacing: np.ndarray
    support_voxels: int                  # voxels with importance (counted in pass 1)
    budget: Optional[int] = None
    clipped = None                       # the negatives' figure reads every voxel: not kept

    @property
    def k(self) -> int:
        return self.tree.k

    @cached_property
    def importance(self):
        """The importance as an array-like read by boxes (``BrickTree.values``)."""
        return self.tree.values()

    def affords(self, extra: int) -> bool:
        return self.budget is None or self.nbytes + int(extra) <= self.budget

    def _voxels(self, x: np.ndarray) -> np.ndarray:
        """Integer voxels of index points ``x``: floor, clipped (as ``fields.sample_at``)."""
        x = np.asarray(x, dtype=np.float64)
        hi = np.array(self.tree.shape, dtype=np.int64) - 1
        return np.clip(np.floor(x).astype(np.int64), 0, hi)

    def values_at(self, x: np.ndarray) -> np.ndarray:
        return self.grid.values_at(self._voxels(x))

    def importance_at(self, x: np.ndarray) -> np.ndarray:
        return _importance(self.values_at(x), self.settings, self.spacing)

    def gradient_at(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) Zucker-Hummel gradients (per index step) at index points ``x``, brick by
        brick: each brick's points from the brick read with a halo of 2 voxels (the
        interpolation's corners and their neighbours), clipped to the grid as the dense field
        is, so the values are ``fields.gradient_at`` of the dense grid's, bit for bit."""
        x = np.asarray(x, dtype=np.float64)
        out = np.empty((x.shape[0], 3), dtype=np.float32)
        ext = np.array(self.tree.layout.extent, dtype=np.int64)
        shape = np.array(self.tree.shape, dtype=np.int64)
        b = self._voxels(x) // ext
        key = np.ravel_multi_index(b.T, tuple(int(n) for n in -(-shape // ext)))
        order = np.argsort(key, kind="stable")
        cuts = np.flatnonzero(np.diff(key[order])) + 1
        for idx in np.split(order, cuts):
            if idx.size == 0:
                continue
            o = b[idx[0]] * ext
            j0, j1 = np.maximum(o - 2, 0), np.minimum(o + ext + 2, shape)
            box = self.grid.read_box(j0, j1)
            out[idx] = fields.gradient_at(box, x[idx] - j0, whole=False)
        return out

    @property
    def gradient_field(self):
        raise SparseError("the sparse path has no whole gradient field: gradients are taken "
                          "brick by brick (gradient_at)")

    @property
    def bin_masses(self):
        raise PTreeError("the expected-error figure reads every voxel: not made sparse")

    @property
    def nbytes(self) -> int:
        return int(self.tree.nbytes + self.grid.mem_bytes)

    def stats(self) -> dict:
        t = self.tree
        return {"leaves": int(t.n_massive), "nodes": int(t.n_read), "bytes": int(t.nbytes),
                "error": 0.0, "depth": int(t.layout.depth), "build_ms": 1000 * self.build_seconds,
                "shape": list(t.shape), "clipped": None, "sparse": True,
                "grid_bytes": int(self.grid.mem_bytes)}


def _importance(raw: np.ndarray, s, spacing) -> np.ndarray:
    m = fields.modes.get(s.importance)
    return fields.importance(raw, s.importance, clamp=s.clamp, gamma=s.gamma,
                             negatives=s.negatives, spacing=spacing,
                             **{p: getattr(s, p) for p in m.params})


# long: one sequence of checks before pass 1 reads a brick, each naming what it refuses
def build(vol: SparseVolume, settings, progress: Optional[Callable] = None,
          budget: Optional[int] = None, held: tuple = (0, "")) -> SparseTree:
    """The brick tree of ``vol`` under ``settings`` (``pipeline.BuildSettings``, validated by
    the caller). Refused before pass 1 (``SparseError``, ``BudgetError``) as the module says."""
    why = refusal(_fields(settings))
    if why:
        raise SparseError(why)
    budget = default_budget() if budget is None else int(budget)
    held_bytes = int(held[0])
    s, path, name = vol.sparse, vol.source, vol.name
    check_loaded(s.mem_bytes, budget, held, path, name)
    spacing = placement.spacing(vol.index_to_world, 3)
    zero_empty = float(_importance(np.zeros((1, 1, 1), np.float32), settings, spacing)[0, 0, 0]) == 0
    layout = _layout(s.shape, path, name)
    occupied = None
    if zero_empty:
        occupied = vdb_bricks.occupied_bricks(s.grid, s.lo, s.shape, layout.extent, path,
                                              name).origins
    n_occ = len(occupied) if occupied is not None else int(np.prod(
        [-(-n // e) for n, e in zip(s.shape, layout.extent)]))
    read = min(n_occ * int(np.prod(layout.extent)), int(np.prod([int(n) for n in s.shape])))
    tree_need = layout.tree_bytes(n_occ) + scratch(read, getattr(held, "glyphs", SAMPLE_CHUNK))
    check_loaded(s.mem_bytes, budget, held, path, name, more=tree_need,
                 more_what=f"the brick tree over {n_occ:,} bricks")
    # the bricks' importance kept for the next scatter: half the room left, up to CACHE_BYTES
    cache = int(min(CACHE_BYTES, (budget - held_bytes - s.mem_bytes - tree_need) // 2))
    t0 = time.perf_counter()
    raw = vdb_bricks.brick_reader(s.grid, s.lo, s.shape, layout.extent, path, name)
    counting = [True, 0]

    def read_brick(origin):
        imp = _importance(raw(origin), settings, spacing)
        if counting[0]:
            counting[1] += int(np.count_nonzero(imp))
        return imp
    bounds = np.array([[0.0, float(n)] for n in s.shape])
    tree = BrickTree.from_bricks(s.shape, read_brick, occupied=occupied, bounds=bounds,
                                 cache_bytes=max(cache, 0), progress=progress)
    counting[0] = False
    if not counting[1] or not tree.total > 0:
        raise PTreeError(f"the importance of grid {name!r} is zero everywhere in its "
                         f"{n_occ:,} occupied bricks: nothing to scatter")
    if progress:
        progress(1.0)
    return SparseTree(grid=vol, settings=settings, tree=tree,
                      build_seconds=time.perf_counter() - t0, spacing=spacing,
                      support_voxels=counting[1], budget=budget - held_bytes)
