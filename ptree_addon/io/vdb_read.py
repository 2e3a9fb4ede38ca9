"""OpenVDB files in, a dense ``Grid`` out: ``read_vdb`` and ``list_grids``.

Every file passes ``vdb_header.inspect_vdb`` (pure Python) before openvdb sees it; every native
call goes through ``vdb_native.native_call`` (delayed loading off, native errors as
``ReadError``). openvdb is imported only when a file is read.

Index spaces. OpenVDB index coordinates are cell-centred: voxel ijk is centred at
``indexToWorld(ijk)`` and spans ijk +- 0.5. ``Grid`` is corner-based: voxel (i, j, k) spans
[i, i+1) x ... So the index-space point p of a grid read from the active box [bmin, bmax] is the
VDB index coordinate p + bmin - 0.5, and ``index_to_world = M_vdb @ T(bmin - 0.5)`` with M_vdb the
grid's (linear) transform as a 4x4 acting on column vectors. This is also where Blender draws the
voxels (its dense texture spans ``bbox.min() - 0.5`` .. ``bbox.max() + 0.5``).
"""
from __future__ import annotations

import os
from typing import Optional

import numpy as np

from . import vdb_native as native
from .errors import BudgetError, ReadError
from .grid import Grid, check_budget, downsample as _downsample
from .vdb_header import VdbFileInfo, inspect_vdb
from .vdb_native import binding_attr, grid_kind, native_call, openvdb_version, quiet_attr

__all__ = ["list_grids", "read_vdb", "transform_vectors"]


def list_grids(path) -> list:
    """``[(name, kind), ...]`` for the grids in a VDB file, kind in FLOAT/VECTOR/OTHER.

    Read from the file's grid descriptors only (no voxel trees, no native code) when the file
    has grid offsets, as every file written by io::File has; otherwise from openvdb's
    metadata-only reader.
    """
    path = os.fspath(path)
    info = inspect_vdb(path)
    if info.has_offsets:
        return [(d.name, d.kind) for d in info.grids]
    vdb = native.import_openvdb()
    metas = native_call(vdb, "read the grid metadata", path, "", vdb.readAllGridMetadata, path)
    return [(m.name, grid_kind(m)) for m in metas]


def memory_bytes(path) -> int:
    """What openvdb holds once every grid of ``path`` is loaded, as the file itself counts it
    (each grid's ``file_mem_bytes``, read from the metadata alone after the file's header is
    checked); 0 where the file does not say. Blender's own copy of a loaded volume is about
    this (issue 26: measured 0.20 GiB for a dense 384^3 float grid that says 0.19)."""
    path = os.fspath(path)
    inspect_vdb(path)                                   # nothing native sees an unchecked file
    vdb = native.import_openvdb()
    metas = native_call(vdb, "read the grid metadata", path, "", vdb.readAllGridMetadata, path)
    total = 0
    for m in metas:
        try:
            total += int(dict(m.metadata).get("file_mem_bytes", 0))
        except (TypeError, ValueError, AttributeError):
            continue
    return total


def read_vdb(path, grid: str = "density", vector_grid: Optional[str] = None, *,
             budget: Optional[int] = None, downsample: int = 1,
             frame: Optional[int] = None) -> Grid:
    """Read the float grid ``grid`` (and optionally the vec3 grid ``vector_grid``) of a VDB file
    into a dense ``Grid`` covering the float grid's active-voxel bounding box.

    Only the named grids are read. Double grids are read as float32. With ``downsample`` = f > 1
    the values are block-averaged f x f x f and the transform scaled to match (a trailing partial
    block averages the voxels it holds but is given a full block's extent). ``budget`` (bytes,
    default a quarter of memory) bounds the dense arrays; over it, ``BudgetError.factor`` is the
    downsampling that fits.

    Vectors: read on the same voxels, so the vector grid must have the same transform. Values in
    a grid marked world-space (OpenVDB's default: no ``is_local_space`` metadata) are used as
    they are; in a local-space grid they are taken to world space by the grid's transform
    according to its ``vector_type`` (see ``transform_vectors``).

    Any failure, including a missing, truncated, corrupt or non-VDB file, a missing grid, an
    empty grid or a frustum transform, raises ``ReadError`` naming the file and grid.
    """
    path = os.fspath(path)
    factor = int(downsample)
    if factor < 1 or factor != downsample:
        raise ReadError(f"downsample must be a whole number >= 1, not {downsample!r}", path, grid)
    info = inspect_vdb(path, grid)
    desc = _find(info, grid, "FLOAT", path)
    vdesc = _find(info, vector_grid, "VECTOR", path) if vector_grid else None
    channels = 4 if vector_grid else 1
    vdb = native.import_openvdb()

    # Metadata first: refuse an over-budget grid before its tree is even loaded.
    head = native_call(vdb, "read the grid metadata", path, grid, vdb.readGridMetadata, path,
                       grid)
    m_vdb = transform_matrix(head.transform, path, grid)
    meta = _meta(head)
    lo, hi = _int3(meta.get("file_bbox_min")), _int3(meta.get("file_bbox_max"))
    if lo is not None and hi is not None and np.all(hi >= lo):
        _budget(hi - lo + 1, factor, channels, budget, path, grid)

    # The float grid's tree is freed when _read_values returns, before the vectors' is loaded.
    values, lo, hi, float_meta = _read_values(vdb, path, grid, desc, factor, channels, budget)
    vectors, vmeta = None, {}
    if vector_grid:
        vectors, vmeta = _read_vectors(vdb, path, grid, vector_grid, vdesc, m_vdb, lo,
                                       hi - lo + 1, factor)

    scale = np.diag([float(factor)] * 3 + [1.0])
    shift = np.eye(4)
    shift[:3, 3] = lo - 0.5          # our corner p -> VDB index p + lo - 0.5
    index_to_world = m_vdb @ shift @ scale
    out_meta = {
        "format": "vdb", "bbox_min": tuple(int(x) for x in lo),
        "bbox_max": tuple(int(x) for x in hi), "downsample": factor,
        "vdb_transform": m_vdb, **float_meta, "openvdb": openvdb_version(vdb), **vmeta,
        **_base_resolution(meta),
    }
    if vector_grid:
        out_meta["vector_name"] = vector_grid
    return Grid(values=values, index_to_world=index_to_world, source=path, name=grid,
                frame=frame, vectors=vectors, meta=out_meta)


def _read_values(vdb, path: str, grid: str, desc, factor: int, channels: int, budget):
    """The float grid's dense values on its active box: ``(values, lo, hi, meta)`` with meta
    its grid class, background and value type."""
    g = _load(vdb, path, grid, desc, "FLOAT")
    if native_call(vdb, "count active voxels", path, grid, g.activeVoxelCount) == 0:
        raise ReadError("the grid is empty (it has no active voxels)", path, grid)
    lo, hi = _active_box(vdb, g, path, grid)
    if np.any(hi < lo):
        raise ReadError("the grid is empty (it has no active voxels)", path, grid)
    if np.any(lo < -(1 << 30)) or np.any(hi >= 1 << 30):
        # openvdb's dense copy splits the box at (min + max) >> 1 in int32: beyond 2^30 that
        # overflows and the copy never returns (found by fuzzing a corrupt node origin).
        raise ReadError(f"its active voxels reach index {tuple(int(x) for x in lo)} .. "
                        f"{tuple(int(x) for x in hi)}, beyond the +-2^30 openvdb can copy "
                        "(a corrupt node origin?)", path, grid)
    shape = hi - lo + 1
    _budget(shape, factor, channels, budget, path, grid)
    values = native_call(vdb, "copy the voxels", path, grid, _dense, g, lo, shape, factor, 1)
    _finite(values, "voxels", path, grid)
    gmeta = _meta(g)
    meta = {"grid_class": str(gmeta.get("class", "unknown")),
            "background": quiet_attr(g, "background"),
            "value_type": desc.value_type if desc else getattr(g, "valueTypeName", "")}
    return values, lo, hi, meta


def _read_vectors(vdb, path: str, grid: str, vector_grid: str, vdesc, m_vdb, lo, shape,
                  factor: int):
    """The vector grid on the float grid's box (same transform required), in world space:
    ``(vectors, meta)`` with meta its vector type and whether it was stored in local space."""
    vg = _load(vdb, path, vector_grid, vdesc, "VECTOR")
    vm = transform_matrix(vg.transform, path, vector_grid)
    if not np.allclose(vm, m_vdb, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(m_vdb).max())):
        raise ReadError(f"the vector grid's transform differs from grid {grid!r}'s, so they "
                        "do not share voxels; resample one onto the other", path, vector_grid)
    vectors = native_call(vdb, "copy the vectors", path, vector_grid, _dense, vg, lo, shape,
                          factor, 3)
    _finite(vectors, "vectors", path, vector_grid)
    vmeta = _meta(vg)
    vtype = str(vmeta.get("vector_type") or quiet_attr(vg, "vectorType") or "invariant")
    if bool(vmeta.get("is_local_space", False)):
        vectors = transform_vectors(vectors, m_vdb, vtype)
    return vectors, {"vector_type": vtype,
                     "vector_local_space": bool(vmeta.get("is_local_space"))}


def transform_matrix(transform, path, grid) -> np.ndarray:
    """The 4x4 (column-vector) matrix of a linear openvdb transform.

    The bindings expose no matrix getter, so it is sampled: indexToWorld of the origin gives the
    translation, of the unit vectors the columns. Exact for linear maps.
    """
    if not binding_attr(transform, "isLinear"):
        raise ReadError("the grid has a non-linear (frustum) transform, which is not supported; "
                        "resample it to a linear transform first", path, grid)
    o = np.array(transform.indexToWorld((0.0, 0.0, 0.0)), dtype=np.float64)
    m = np.eye(4)
    m[:3, 3] = o
    for i in range(3):
        e = [0.0, 0.0, 0.0]
        e[i] = 1.0
        m[:3, i] = np.array(transform.indexToWorld(tuple(e)), dtype=np.float64) - o
    if not np.all(np.isfinite(m)) or np.linalg.det(m[:3, :3]) == 0:
        raise ReadError("the grid's transform is degenerate or not finite (corrupt?)", path,
                        grid)
    return m


def _finite(a: np.ndarray, what: str, path, grid) -> None:
    """Refuse NaN/inf voxel values (damaged data decodes to them); min/max find them without a
    grid-sized temporary, and NaN propagates through both."""
    if not a.size or (np.isfinite(a.min()) and np.isfinite(a.max())):
        return
    flat = a.reshape(-1)             # counted in pieces: no grid-sized temporary either
    bad = sum(int(np.count_nonzero(~np.isfinite(flat[i:i + (1 << 22)])))
              for i in range(0, flat.size, 1 << 22))
    raise ReadError(f"the {what} hold {bad} non-finite (NaN/inf) values (a corrupt file?)",
                    path, grid)


def _find(info: VdbFileInfo, name: str, kind: str, path: str):
    """The descriptor of grid ``name``, checked to be of ``kind``; ``ReadError`` naming the
    alternatives otherwise. ``None`` when the file has no offsets (only one descriptor known)."""
    if not info.has_offsets:
        return next((d for d in info.grids if d.name == name), None)
    same = [d.name for d in info.grids if d.kind == kind]
    what = "float" if kind == "FLOAT" else "vector"
    avail = (f"{what} grids in the file: " + ", ".join(repr(n) for n in same)) if same else \
        f"the file has no {what} grid (grids: " + (
            ", ".join(f"{d.name!r} ({d.value_type})" for d in info.grids) or "none") + ")"
    d = next((d for d in info.grids if d.name == name), None)
    if d is None:
        raise ReadError(f"no grid named {name!r}; {avail}", path, name)
    if d.kind != kind:
        raise ReadError(f"grid {name!r} holds {d.value_type} values, not a {what} grid; {avail}",
                        path, name)
    return d


def _active_box(vdb, g, path, name):
    lo, hi = native_call(vdb, "compute the active bounding box", path, name,
                   g.evalActiveVoxelBoundingBox)
    return np.array(lo, dtype=np.int64), np.array(hi, dtype=np.int64)


def _load(vdb, path: str, name: str, desc, kind: str):
    """Read one grid (tree included) by name, checked to be densely readable here."""
    if desc is not None:
        bound = {"float": "FloatGrid", "double": "DoubleGrid", "vec3s": "Vec3SGrid",
                 "vec3d": "Vec3DGrid"}.get(desc.value_type)
        if bound and not hasattr(vdb, bound):
            raise ReadError(f"this openvdb build ({openvdb_version(vdb)}) has no {bound} binding, "
                            f"so it cannot read {desc.value_type} grids; save the grid as "
                            f"{'float' if kind == 'FLOAT' else 'vec3s'}", path, name)
    g = native_call(vdb, "read the grid", path, name, vdb.read, path, name)
    if not hasattr(g, "copyToArray") or grid_kind(g) != kind:
        raise ReadError(f"grid {name!r} is not a {'float' if kind == 'FLOAT' else 'vector'} grid "
                        f"this openvdb build ({openvdb_version(vdb)}) can read densely", path, name)
    return g


def _int3(v):
    """A 3-int tuple from metadata as an array, else None (e.g. an opaque Metadata object)."""
    if isinstance(v, (tuple, list)) and len(v) == 3 and all(isinstance(x, int) for x in v):
        return np.array(v, dtype=np.int64)
    return None


def _base_resolution(meta: dict) -> dict:
    """Mantaflow's ``file_base_resolution`` (its domain's cells per axis), where a file has it."""
    base = _int3(meta.get("file_base_resolution"))
    return {} if base is None else {"base_resolution": tuple(int(x) for x in base)}


def _meta(g) -> dict:
    try:
        return dict(g.metadata)
    except Exception:
        return {}


def _budget(shape, factor: int, channels: int, budget, path, name):
    """Refuse before allocating. With ``factor`` > 1 only the downsampled array (plus one slab)
    is ever held; if even that does not fit, the error offers the factor for the full grid."""
    down = tuple(-(-int(n) // factor) for n in shape)
    try:
        check_budget(down, 4, budget, path, name, copies=channels)
    except BudgetError:
        if factor > 1:      # raises, offering the smallest factor for the full grid
            check_budget(shape, 4, budget, path, name, copies=channels)
        raise


def _dense(g, lo, shape, factor: int, channels: int) -> np.ndarray:
    """The grid's values on the box at ``lo`` of ``shape``, block-averaged by ``factor`` a slab of
    ``factor`` x-planes at a time (so the full-resolution array never exists)."""
    tail = (3,) if channels == 3 else ()
    if factor == 1:
        out = np.zeros(tuple(shape) + tail, dtype=np.float32)  # inactive voxels: background
        g.copyToArray(out, tuple(int(x) for x in lo))
        return out
    down = tuple(-(-int(n) // factor) for n in shape)
    out = np.empty(down + tail, dtype=np.float32)
    for q, x0 in enumerate(range(0, int(shape[0]), factor)):
        n = min(factor, int(shape[0]) - x0)
        slab = np.zeros((n, int(shape[1]), int(shape[2])) + tail, dtype=np.float32)
        g.copyToArray(slab, (int(lo[0]) + x0, int(lo[1]), int(lo[2])))
        if channels == 3:
            for c in range(3):
                out[q, ..., c] = _downsample(np.ascontiguousarray(slab[..., c]), factor)[0]
        else:
            out[q] = _downsample(slab, factor)[0]
    return out


def transform_vectors(v: np.ndarray, m: np.ndarray, vector_type: str) -> np.ndarray:
    """Apply the 4x4 ``m`` to (..., 3) vectors the way OpenVDB's VectorType says: contravariant
    relative (velocity, displacement) by its linear part, covariant (gradients, normals) by the
    inverse transpose of it (renormalised for COVARIANT_NORMALIZE), contravariant absolute
    (positions) by the full affine map, invariant not at all."""
    vt = vector_type.lower().replace("_", " ")
    lin = m[:3, :3]
    if vt.startswith("invariant"):
        return v
    if vt.startswith("covariant"):
        a = np.linalg.inv(lin).T
        out = v @ a.T.astype(np.float32)
        if "normalize" in vt:
            n = np.linalg.norm(out, axis=-1, keepdims=True)
            out = np.divide(out, n, out=np.zeros_like(out), where=n > 0)
        return out.astype(np.float32)
    out = v @ lin.T.astype(np.float32)
    if "absolute" in vt:
        out = out + m[:3, 3].astype(np.float32)
    return out.astype(np.float32)
