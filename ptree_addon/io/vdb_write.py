"""Dense arrays out to a .vdb file (``write_vdb``): test volumes, examples, benchmarks."""
from __future__ import annotations

import os

import numpy as np

from ..core.errors import PTreeError
from . import vdb_native as native
from .vdb_native import native_errors

__all__ = ["write_vdb"]


def write_vdb(path, grids: dict, voxel_size=1.0, origin=(0.0, 0.0, 0.0)) -> None:
    """Write dense arrays to a .vdb: a 3D float array becomes a FloatGrid, an (nx, ny, nz, 3)
    array a Vec3SGrid (world-space, OpenVDB's default). Array index (i, j, k) is the voxel
    centred at ``origin + voxel_size * (i, j, k)``; ``voxel_size`` is a number or three.
    Zero voxels stay inactive background (tolerance 0), so the active box is where the data is.
    """
    path = os.fspath(path)
    vdb = native.import_openvdb()
    s = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,))
    o = np.broadcast_to(np.asarray(origin, dtype=np.float64), (3,))
    # createLinearTransform takes a row-vector matrix: translation in the last row.
    rows = [[s[0], 0, 0, 0], [0, s[1], 0, 0], [0, 0, s[2], 0], [o[0], o[1], o[2], 1]]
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
            raise PTreeError(f"grid {name!r}: expected a 3D array or (nx, ny, nz, 3), got shape "
                             f"{a.shape}")
        g.name = str(name)
        g.transform = vdb.createLinearTransform([[float(x) for x in r] for r in rows])
        out.append(g)
    try:
        vdb.write(path, out)
    except native_errors(vdb) as e:
        raise PTreeError(f"could not write {path!r}: {type(e).__name__}: {e}") from e
