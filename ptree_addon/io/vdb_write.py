"""Dense arrays out to a .vdb file (``write_vdb``, ``write_grid``): test volumes, examples,
benchmarks, and the File source's "Add volume" (a read volume shown by Blender itself)."""
from __future__ import annotations

import os
from typing import Optional

import numpy as np

from ..core.errors import PTreeError
from . import vdb_native as native
from .vdb_native import native_errors

__all__ = ["write_vdb", "write_grid", "vdb_affine"]


def _affine(affine, voxel_size, origin) -> np.ndarray:
    """The checked 4x4 (column vectors) taking a VDB index (a voxel centre) to world."""
    if affine is None:
        s = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,))
        o = np.broadcast_to(np.asarray(origin, dtype=np.float64), (3,))
        a = np.eye(4)
        a[:3, :3] = np.diag(s)
        a[:3, 3] = o
    else:
        a = np.array(affine, dtype=np.float64)
        if a.shape != (4, 4):
            raise PTreeError(f"the index-to-world affine must be 4x4, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise PTreeError("the index-to-world affine is not finite")
    if not np.allclose(a[3], (0.0, 0.0, 0.0, 1.0)):
        raise PTreeError(f"the index-to-world affine's last row must be 0 0 0 1, got {a[3]}")
    lin = a[:3, :3]
    scale = float(np.max(np.abs(lin))) or 1.0
    # openvdb refuses (and Blender cannot draw) a singular map: refuse it here, with the reason
    if abs(np.linalg.det(lin / scale)) < 1e-12:
        raise PTreeError("the index-to-world affine is singular (a zero or degenerate voxel "
                         "axis): it cannot place a .vdb grid")
    return a


def vdb_affine(index_to_world) -> np.ndarray:
    """A ``Grid``'s corner-based ``index_to_world`` as the VDB transform of its array: VDB
    index (i, j, k) is the centre of voxel (i, j, k), the Grid's point (i+.5, j+.5, k+.5)."""
    m = np.array(index_to_world, dtype=np.float64)
    half = np.eye(4)
    half[:3, 3] = 0.5
    return m @ half


def write_vdb(path, grids: dict, voxel_size=1.0, origin=(0.0, 0.0, 0.0),
              affine: Optional[np.ndarray] = None) -> None:
    """Write dense arrays to a .vdb: a 3D float array becomes a FloatGrid, an (nx, ny, nz, 3)
    array a Vec3SGrid (world-space, OpenVDB's default). Array index (i, j, k) is the voxel
    centred at ``origin + voxel_size * (i, j, k)``; ``voxel_size`` is a number or three. Or
    ``affine``, a full 4x4 (column vectors) taking index (i, j, k), a voxel centre, to world:
    rotated, sheared or skewed lattices keep their shape (it overrides voxel_size and origin).
    Zero voxels stay inactive background (tolerance 0), so the active box is where the data is.
    ``PTreeError`` (a ValueError) naming the file for a bad affine, array or write.
    """
    path = os.fspath(path)
    try:
        a = _affine(affine, voxel_size, origin)
    except PTreeError as e:
        raise PTreeError(f"cannot write {path!r}: {e}") from None
    vdb = native.import_openvdb()
    # createLinearTransform takes a row-vector matrix: the transpose, translation in the last row
    rows = [[float(x) for x in r] for r in a.T]
    out = []
    for name, arr in grids.items():
        a = np.ascontiguousarray(arr, dtype=np.float32)
        if a.ndim == 3:
            g = vdb.FloatGrid()
            g.copyFromArray(a, (0, 0, 0), 0.0)
        elif a.ndim == 4 and a.shape[3] == 3:
            g = vdb.Vec3SGrid()
            try:
                g.copyFromArray(a, (0, 0, 0), (0.0, 0.0, 0.0))
            except TypeError:     # bindings whose vector tolerance is a scalar
                g.copyFromArray(a, (0, 0, 0), 0.0)
        else:
            raise PTreeError(f"cannot write {path!r}: grid {name!r}: expected a 3D array or "
                             f"(nx, ny, nz, 3), got shape {a.shape}")
        g.name = str(name)
        try:
            g.transform = vdb.createLinearTransform(rows)
        except native_errors(vdb) as e:
            raise PTreeError(f"cannot write {path!r}: openvdb refused the transform: "
                             f"{type(e).__name__}: {e}") from e
        out.append(g)
    try:
        vdb.write(path, out)
    except native_errors(vdb) as e:
        raise PTreeError(f"could not write {path!r}: {type(e).__name__}: {e}") from e


def write_grid(path, grid, name: str = "density", index_to_world=None) -> None:
    """A ``Grid`` (3D) to a .vdb as one FloatGrid ``name`` on its own lattice: the VDB
    transform is the grid's ``index_to_world`` (or the one given, e.g. without a unit scale)
    shifted half a voxel, so Blender draws it where the Grid is and ``read_vdb`` gives the same
    values and ``index_to_world`` back (for values that are non-zero on the box's faces: zeros
    stay inactive)."""
    values = np.asarray(grid.values)
    if values.ndim != 3:
        raise PTreeError(f"cannot write {os.fspath(path)!r}: a .vdb grid is 3D, the grid read "
                         f"is {values.ndim}D (shape {values.shape})")
    m = grid.index_to_world if index_to_world is None else index_to_world
    write_vdb(path, {name: values}, affine=vdb_affine(m))
