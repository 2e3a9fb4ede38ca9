"""A VDB float grid kept sparse (``vdb_bricks.SparseGrid``) and placed like a ``Grid``: what the
sparse path (issue 22) reads instead of a dense copy.

    head = file_head(path, "density")         # metadata only: the active box, the loaded size
    vol = read_sparse(path, "density", budget, held=(bytes, what))
    vol.put_in(object_matrix)                 # as Grid.put_in: the object's matrix, once

``SparseVolume`` has the parts of ``Grid`` the scatter service, the figures and the cache read
(``index_to_world``, ``placement``, ``placed``, ``put_in``, ``source``, ``name``, ``frame``,
``meta``, ``vectors`` None, ``shape``) but no ``values``: the voxels stay in openvdb's tree and
are read brick by brick (``core.bricks``) or point by point (``values_at``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import vdb_bricks
from . import vdb_native as native
from .errors import BudgetError, ReadError
from .memory import FIX, default_budget, size_text
from .placement import Placement
from .vdb_header import inspect_vdb
from .vdb_native import native_call

__all__ = ["FileHead", "SparseVolume", "file_head", "read_box", "read_sparse", "check_loaded"]


@dataclass(frozen=True)
class FileHead:
    """What a VDB file says of one grid before it is read: ``shape`` (3,) of its active box
    (None where the file does not say), ``mem_bytes`` (openvdb's ``file_mem_bytes``: the
    loaded tree) and ``voxels`` (``file_voxel_count``: its active voxels; None where the file
    does not say)."""
    shape: Optional[tuple]
    mem_bytes: Optional[int]
    voxels: Optional[int] = None


def file_head(path, grid: str = "density") -> FileHead:
    """The active box and in-memory size of ``grid`` from the file's metadata alone (~0.3 ms;
    the file's header checked by ``vdb_header`` first); nothing known (None) for a grid the
    file does not have as a float grid. ``ReadError`` for a bad file."""
    path = os.fspath(path)
    info = inspect_vdb(path, grid)                # nothing native sees an unchecked file
    desc = next((d for d in info.grids if d.name == grid), None)
    if info.has_offsets and (desc is None or desc.kind != "FLOAT"):
        return FileHead(None, None)               # the reader's refusal names the grids
    vdb = native.import_openvdb()
    head = native_call(vdb, "read the grid metadata", path, grid, vdb.readGridMetadata, path,
                       grid)
    try:
        meta = dict(head.metadata)
    except Exception:
        meta = {}
    lo, hi = (_int3(meta.get(k)) for k in ("file_bbox_min", "file_bbox_max"))
    shape = tuple(int(n) for n in hi - lo + 1) if lo is not None and hi is not None \
        and np.all(hi >= lo) else None
    mem, count = meta.get("file_mem_bytes"), meta.get("file_voxel_count")
    return FileHead(shape, int(mem) if isinstance(mem, int) else None,
                    int(count) if isinstance(count, int) else None)


def check_loaded(mem_bytes: int, budget: int, held: tuple = (0, ""), path: str = "",
                 grid: str = "", more: int = 0, more_what: str = "") -> None:
    """Refuse (``BudgetError``, factor 0: downsampling does not shrink openvdb's tree) when the
    loaded grid's ``mem_bytes``, ``more`` bytes beside it (``more_what``: the brick tree) and
    what is ``held`` (bytes, what) exceed ``budget``; the message names each."""
    held_bytes, held_what = int(held[0]), held[1] or "what the scatter holds beside it"
    need = int(mem_bytes) + int(more) + held_bytes
    if need <= int(budget):
        return
    parts = [f"the grid takes {size_text(mem_bytes)} in memory once loaded (the file says)"]
    if more:
        parts.append(f"{more_what or 'the tree'} {size_text(more)}")
    if held_bytes:
        parts.append(f"{held_what} {size_text(held_bytes)}")
    total = f", {size_text(need)} in all" if len(parts) > 1 else ""
    raise BudgetError(f"{' and '.join(parts)}{total}, over the memory budget of "
                      f"{size_text(budget)}; {FIX}", 0, path, grid)


@dataclass
class SparseVolume:
    """A loaded sparse grid (``sparse``: ``vdb_bricks.SparseGrid``) placed as a ``Grid`` is."""
    sparse: vdb_bricks.SparseGrid
    index_to_world: np.ndarray
    source: str = ""
    name: str = ""
    frame: Optional[int] = None
    meta: dict = field(default_factory=dict)
    placement: Optional[Placement] = None
    vectors: None = None                   # no vector grid on the sparse path (yet)

    @property
    def shape(self) -> tuple:
        return tuple(self.sparse.shape)

    @property
    def mem_bytes(self) -> int:
        return int(self.sparse.mem_bytes)

    def placed(self) -> Placement:
        return self.placement if self.placement is not None else Placement(self.index_to_world)

    def put_in(self, object_to_world) -> None:
        """As ``Grid.put_in``: the object's matrix applied once, kept apart."""
        self.placement = self.placed().moved(object_to_world)
        self.index_to_world = self.placement.index_to_world

    def read_box(self, j0, j1) -> np.ndarray:
        return read_box(self.sparse, j0, j1, self.source, self.name)

    def values_at(self, ijk) -> np.ndarray:
        """(n,) float32 values at integer voxels ``ijk`` (n, 3) of the active box."""
        s = self.sparse
        return vdb_bricks.values_at(s.grid, s.lo, ijk, self.source, self.name)


def read_box(sparse: vdb_bricks.SparseGrid, j0, j1, path: str = "", name: str = "") -> np.ndarray:
    """The voxels [j0, j1) of the active box (what the dense copy holds there), float32, by
    one ``copyToArray`` into a fresh C-contiguous buffer."""
    j0, j1 = (np.asarray(j, dtype=np.int64).reshape(3) for j in (j0, j1))
    out = np.empty(tuple(int(n) for n in j1 - j0), dtype=np.float32)
    vdb = native.import_openvdb()
    try:
        sparse.grid.copyToArray(out, tuple(int(v) for v in sparse.lo + j0))
    except native.native_errors(vdb) as e:
        raise ReadError(f"openvdb could not copy the box {tuple(int(v) for v in j0)} .. "
                        f"{tuple(int(v) for v in j1)}: {type(e).__name__}: {e}", path,
                        name) from e
    return out


def read_sparse(path, grid: str = "density", budget: Optional[int] = None,
                held: tuple = (0, ""), frame: Optional[int] = None) -> SparseVolume:
    """Load ``grid`` of a VDB file sparse: refused before anything is read when its loaded size
    (the file's ``file_mem_bytes``) and what is ``held`` beside it exceed ``budget``."""
    path = os.fspath(path)
    budget = default_budget() if budget is None else int(budget)
    head = file_head(path, grid)
    if head.mem_bytes is not None:
        check_loaded(head.mem_bytes, budget, held, path, grid)
    s = vdb_bricks.open_sparse(path, grid, budget=budget)
    meta = {"format": "vdb", "sparse": True, "bbox_min": tuple(int(v) for v in s.lo),
            "bbox_max": tuple(int(v) + int(n) - 1 for v, n in zip(s.lo, s.shape)),
            "active_voxels": int(s.active_voxels), "mem_bytes": int(s.mem_bytes)}
    return SparseVolume(sparse=s, index_to_world=np.array(s.index_to_world, np.float64),
                        source=path, name=grid, frame=frame, meta=meta)


def _int3(v):
    if isinstance(v, (tuple, list)) and len(v) == 3 and all(isinstance(x, int) for x in v):
        return np.array(v, dtype=np.int64)
    return None
