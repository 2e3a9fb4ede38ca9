"""OpenVDB files in, a dense ``Grid`` out (and dense arrays out to .vdb): the public names of the
VDB modules, so ``from ptree_addon.io import vdb; vdb.read_vdb(...)`` reads a file.

- ``vdb_header``: the pure-Python file check every file passes before openvdb sees it
  (``inspect_vdb``), and the grid descriptors it lists.
- ``vdb_native``: importing openvdb (only when a file is read or written, never on import) and
  running its native calls with delayed loading off and errors as ``ReadError``.
- ``vdb_read``: ``read_vdb`` and ``list_grids``.
- ``vdb_write``: ``write_vdb`` (voxel size and origin, or a full index-to-world affine) and
  ``write_grid`` (a ``Grid`` on its own lattice).

Blender volume objects (their files, sequences, packed data and grid lists) are read by
``ptree_addon.blender.read.volume_read``, which needs bpy; nothing here does.
"""
from __future__ import annotations

from .vdb_header import VDB_MAGIC, GridDescriptor, VdbFileInfo, inspect_vdb
from .vdb_native import OPENVDB_NOTES, import_openvdb, openvdb_version
from .vdb_read import list_grids, read_vdb, transform_vectors
from .vdb_write import vdb_affine, write_grid, write_vdb

__all__ = ["import_openvdb", "list_grids", "read_vdb", "write_vdb", "write_grid", "vdb_affine", "inspect_vdb",
           "transform_vectors", "openvdb_version", "VDB_MAGIC", "GridDescriptor",
           "VdbFileInfo", "OPENVDB_NOTES"]
