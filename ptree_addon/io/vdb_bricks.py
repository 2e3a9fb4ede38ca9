"""A float grid of OpenVDB read brick by brick, for ``core.bricks.BrickTree``: no dense copy.

    sparse = open_sparse(path, "density")                 # the grid loaded, its active box
    occ = occupied_bricks(sparse.grid, sparse.lo, sparse.shape, layout.extent)
    read = brick_reader(sparse.grid, sparse.lo, sparse.shape, layout.extent)
    tree = BrickTree.from_bricks(sparse.shape, read, occupied=occ.origins, ...)

Index spaces: as ``vdb_read``: the grid's index space is the active box, voxel p of it is the
VDB voxel ``lo + p`` (``lo`` = the active box's minimum), so a brick at origin o (a multiple of
the brick's extent) is the VDB box ``lo + o`` .. ``lo + o + extent - 1``, clipped to the active
box. Bricks hold exactly what ``read_vdb``'s dense copy holds there: ``copyToArray`` copies every
value, active or not, and the background outside the tree's nodes.

Which bricks may hold a non-zero value (``occupied_bricks``): openvdb's Python module has no
leaf iterator, and its value iterators cost ~1.1 us a voxel, so the tree's nodes are found by
accessor probes (~250 ns each) at node origins: a standard 5-4-3 tree has internal nodes of
128^3 voxels and leaves of 8^3. ``getValueDepth`` at a 128-node's origin says whether it is
background (-1: nothing there), a tile above it (0, 1: one value for all 128^3) or an internal
node; inside an internal node, each 8^3 block is a leaf (depth 3: its values are read) or a
tile (depth 2: ``getValue`` at its origin is its value). A brick is occupied when it meets a
leaf or a non-zero tile; each brick stops probing at its first hit, and a 128-node's answer is
probed once. A non-zero background makes every brick occupied (``all_occupied``).

``copyToArray`` ignores strides (a sliced view is written past its end, an F-order array comes
back transposed): each brick is copied into a fresh C-contiguous ``np.empty`` float32 array.
"""
from __future__ import annotations

import itertools
import os
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import vdb_native as native
from .errors import ReadError
from .memory import default_budget, size_text
from .vdb_header import inspect_vdb
from .vdb_native import binding_attr, grid_kind, native_call, native_errors
from .vdb_read import transform_matrix

__all__ = ["SparseGrid", "Occupancy", "open_sparse", "occupied_bricks", "brick_reader",
           "values_at"]

_LIMIT = 1 << 30        # openvdb's copy splits boxes at (min + max) >> 1 in int32 (vdb_read)
_BRICKS = 1 << 24       # bricks a box may be cut into (as core.brick_layout.MAX_TOP_LEVELS)


@dataclass
class SparseGrid:
    """A loaded float grid and its active box: ``grid`` (the openvdb grid), ``lo`` (3,) the
    active box's first VDB voxel, ``shape`` (3,) its voxels, ``index_to_world`` (4x4, our
    corner-based index space to world, as ``read_vdb``'s), ``background``, ``active_voxels``,
    ``mem_bytes`` (openvdb's own count of the loaded tree), ``meta`` (the file's metadata)."""
    grid: object
    lo: np.ndarray
    shape: tuple
    index_to_world: np.ndarray
    background: float
    active_voxels: int
    mem_bytes: int
    path: str = ""
    name: str = ""
    meta: dict = field(default_factory=dict)


@dataclass
class Occupancy:
    """``origins`` (n, 3) int64 of the bricks that may hold a non-zero value (in the grid's
    index space, C order of the brick lattice), and what finding them took: ``probes`` (accessor
    calls), ``nodes`` (128^3 internal nodes met), ``seconds``; ``all_occupied`` when no probe
    could rule a brick out (non-zero background, or a tree that is not 5-4-3)."""
    origins: np.ndarray
    probes: int = 0
    nodes: int = 0
    seconds: float = 0.0
    all_occupied: bool = False


def open_sparse(path, grid: str = "density", budget: Optional[int] = None) -> SparseGrid:
    """Load the float grid ``grid`` of a VDB file (checked by ``vdb_header`` first) and find its
    active box, without a dense copy. ``budget`` (bytes, default a quarter of memory): refused
    before the tree is read when the file's own in-memory size (``file_mem_bytes``) is over it.
    ``ReadError`` naming the file and grid for everything that goes wrong."""
    path = os.fspath(path)
    info = inspect_vdb(path, grid)
    desc = next((d for d in info.grids if d.name == grid), None)
    if info.has_offsets and desc is None:
        names = ", ".join(repr(d.name) for d in info.grids) or "none"
        raise ReadError(f"no grid named {grid!r} (grids: {names})", path, grid)
    if desc is not None and desc.kind != "FLOAT":
        raise ReadError(f"grid {grid!r} holds {desc.value_type} values, not a float grid",
                        path, grid)
    vdb = native.import_openvdb()
    head = native_call(vdb, "read the grid metadata", path, grid, vdb.readGridMetadata, path,
                       grid)
    meta = _metadata(head)
    mem = meta.get("file_mem_bytes")
    limit = default_budget() if budget is None else int(budget)
    if isinstance(mem, int) and mem > limit:
        raise ReadError(f"the grid takes {size_text(mem)} in memory once loaded (the file "
                        f"says), over the memory budget of {size_text(limit)}", path, grid)
    g = native_call(vdb, "read the grid", path, grid, vdb.read, path, grid)
    if not hasattr(g, "copyToArray") or grid_kind(g) != "FLOAT":
        raise ReadError(f"grid {grid!r} is not a float grid this openvdb can copy", path, grid)
    active = int(native_call(vdb, "count active voxels", path, grid, g.activeVoxelCount))
    lo, hi = native_call(vdb, "compute the active bounding box", path, grid,
                         g.evalActiveVoxelBoundingBox)
    lo, hi = np.array(lo, dtype=np.int64), np.array(hi, dtype=np.int64)
    if active == 0 or np.any(hi < lo):
        raise ReadError("the grid is empty (it has no active voxels)", path, grid)
    if np.any(lo < -_LIMIT) or np.any(hi >= _LIMIT):
        raise ReadError(f"its active voxels reach index {tuple(int(x) for x in lo)} .. "
                        f"{tuple(int(x) for x in hi)}, beyond the +-2^30 openvdb can copy "
                        "(a corrupt node origin?)", path, grid)
    shift = np.eye(4)
    shift[:3, 3] = lo - 0.5                 # our corner p -> VDB index p + lo - 0.5
    return SparseGrid(grid=g, lo=lo, shape=tuple(int(n) for n in hi - lo + 1),
                      index_to_world=transform_matrix(g.transform, path, grid) @ shift,
                      background=float(binding_attr(g, "background")), active_voxels=active,
                      mem_bytes=int(native_call(vdb, "measure the grid", path, grid,
                                                g.memUsage)),
                      path=path, name=grid, meta=meta)


def occupied_bricks(grid, lo, shape, extent, path: str = "", name: str = "") -> Occupancy:
    """The bricks of ``extent`` tiling the box of ``shape`` at VDB voxel ``lo`` that may hold a
    non-zero value (see the module's docstring); ``ReadError`` if openvdb fails."""
    t0 = time.perf_counter()
    lo, shape, extent = (np.asarray(v, dtype=np.int64).reshape(3) for v in (lo, shape, extent))
    count = -(-shape // extent)
    if np.any(extent < 1) or np.any(shape < 1) or float(np.prod(count.astype(float))) > _BRICKS:
        raise ReadError(f"the box {tuple(int(n) for n in shape)} holds "
                        f"{float(np.prod(count.astype(float))):.3g} bricks of "
                        f"{tuple(int(e) for e in extent)}, over the {_BRICKS:.3g} listed at most: "
                        "use larger bricks", path, name)
    every = np.stack(np.meshgrid(*[np.arange(c) for c in count], indexing="ij"),
                     -1).reshape(-1, 3) * extent
    vdb = native.import_openvdb()
    try:
        dims = list(grid.nodeLog2Dims())
        standard = len(dims) == 4 and dims[1:] == [5, 4, 3]
        if float(binding_attr(grid, "background")) != 0.0 or not standard:
            return Occupancy(every, seconds=time.perf_counter() - t0, all_occupied=True)
        probe = _Prober(grid.getConstAccessor())
        keep = np.array([probe.brick(lo + o, lo + np.minimum(o + extent, shape) - 1)
                         for o in every], dtype=bool).reshape(-1)
    except native_errors(vdb) as e:
        raise ReadError(f"openvdb could not probe the grid's nodes: {type(e).__name__}: {e}",
                        path, name) from e
    return Occupancy(every[keep], probes=probe.calls, nodes=probe.n_nodes,
                     seconds=time.perf_counter() - t0)


class _Prober:
    """Accessor probes of a 5-4-3 tree, each 128^3 node's kind asked once."""

    NODE, LEAF = 128, 8
    EMPTY, FULL, INNER = 0, 1, 2

    def __init__(self, acc):
        self.acc = acc
        self.kinds: dict = {}
        self.calls = 0
        self.n_nodes = 0

    def kind(self, b: tuple) -> int:
        got = self.kinds.get(b)
        if got is None:
            depth = self.acc.getValueDepth(b)
            self.calls += 1
            if depth < 0:
                got = self.EMPTY                           # background (zero) all over it
            elif depth < 2:                                # a tile at or above 128^3
                self.calls += 1
                got = self.FULL if self.acc.getValue(b) != 0 else self.EMPTY
            else:
                got = self.INNER
                self.n_nodes += 1
            self.kinds[b] = got
        return got

    def brick(self, r0: np.ndarray, r1: np.ndarray) -> bool:
        """Does the VDB box [r0, r1] (inclusive) meet a leaf or a non-zero tile."""
        n, leaf = self.NODE, self.LEAF
        ranges = [range(int(a) // n * n, int(b) + 1, n) for a, b in zip(r0, r1)]
        inner = []
        for b in itertools.product(*ranges):
            k = self.kind(b)
            if k == self.FULL:
                return True
            if k == self.INNER:
                inner.append(b)
        get, depth = self.acc.getValue, self.acc.getValueDepth
        for b in inner:
            lo = [max(int(a), c) // leaf * leaf for a, c in zip(r0, b)]
            hi = [min(int(a), c + n - 1) for a, c in zip(r1, b)]
            for o in itertools.product(*[range(a, c + 1, leaf) for a, c in zip(lo, hi)]):
                self.calls += 1
                if get(o) != 0:
                    return True
                self.calls += 1
                if depth(o) > 2:                           # a leaf: its values are read
                    return True
        return False


def brick_reader(grid, lo, shape, extent, path: str = "", name: str = ""):
    """``read_brick(origin)`` for ``BrickTree``: the brick at ``origin`` (our index space)
    clipped to the box, as a fresh C-contiguous float32 array filled by ``copyToArray``."""
    vdb = native.import_openvdb()
    lo, shape, extent = (np.asarray(v, dtype=np.int64).reshape(3) for v in (lo, shape, extent))
    errors = native_errors(vdb)
    copy = grid.copyToArray

    def read(origin) -> np.ndarray:
        o = np.asarray(origin, dtype=np.int64).reshape(3)
        size = np.minimum(extent, shape - o)
        if np.any(o < 0) or np.any(size < 1):
            raise ReadError(f"brick origin {tuple(int(v) for v in o)} is outside the box "
                            f"{tuple(int(v) for v in shape)}", path, name)
        out = np.empty(tuple(int(s) for s in size), dtype=np.float32)
        try:
            copy(out, tuple(int(v) for v in lo + o))
        except errors as e:
            raise ReadError(f"openvdb could not copy the brick at {tuple(int(v) for v in o)}: "
                            f"{type(e).__name__}: {e}", path, name) from e
        return out
    return read


def values_at(grid, lo, ijk, path: str = "", name: str = "") -> np.ndarray:
    """(n,) float32 values of the grid at voxels ``ijk`` (n, 3) of our index space (what the
    dense copy holds there), by accessor reads (~0.3 us each: 30 ms for 10^5 glyphs)."""
    vdb = native.import_openvdb()
    at = np.asarray(ijk, dtype=np.int64).reshape(-1, 3) + np.asarray(lo, dtype=np.int64)
    get = grid.getConstAccessor().getValue
    try:
        return np.array([get(tuple(v)) for v in at.tolist()], dtype=np.float32)
    except native_errors(vdb) as e:
        raise ReadError(f"openvdb could not read values: {type(e).__name__}: {e}", path,
                        name) from e


def _metadata(g) -> dict:
    try:
        return dict(g.metadata)
    except Exception:
        return {}
