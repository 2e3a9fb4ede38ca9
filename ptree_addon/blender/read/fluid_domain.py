"""A baked Mantaflow smoke or fire (a mesh object with a Fluid modifier of type Domain, its cache
in OpenVDB) as a volume source: select the smoke domain and scatter, as with a volume object.

Mantaflow writes a file per frame, ``<cache directory>/data/fluid_data_####.vdb`` (density,
velocity, heat, flame, ...). The files do not place themselves: their transform is only a voxel
size ``dx`` (the domain's longest side over the resolution), with cell ``ijk`` of the domain's
base grid at VDB index ``ijk``; the object's position, rotation and mesh bounds are left out, so
the same file imported as a volume object sits at the origin, unrotated. Blender itself draws cell
``ijk`` at ``p0 + (ijk + 1/2) * cell`` in the object's space, with ``p0`` the lower corner of the
domain mesh and ``cell = (mesh size) / base resolution`` per axis (the base resolution is in the
grids' ``file_base_resolution`` metadata). That is the map used here, times the object's
matrix. Measured on real bakes in Blender 5.2 (a domain turned about all three axes, scaled
1.2 x 2 x 1.5, its mesh off its origin): a frame-1 emitter's density centroid lands within 0.03
cells of the emitter on every axis; the glyphs' mean within 0.03 cells across the direction
the smoke rises in (tests/blender/test_real_blender.py). The longest side's voxel size on every
axis, or cell centres at integer indices, would be 0.12-0.25 or 0.5 cells off.

An adaptive domain moves its grid inside the domain every frame and the files do not record where,
so it is refused (with how to bake a readable cache) rather than placed wrongly.
"""
from __future__ import annotations

import os
from typing import Optional

import bpy
import numpy as np

from ...io.errors import ReadError

FILE_PATTERN = "fluid_data_{:04d}.vdb"


def settings(obj):
    """The domain settings of ``obj``'s Fluid modifier of type Domain, or None."""
    if getattr(obj, "type", None) != 'MESH':
        return None
    for m in obj.modifiers:
        if m.type == 'FLUID' and m.fluid_type == 'DOMAIN':
            return m.domain_settings
    return None


def is_domain(obj) -> bool:
    return settings(obj) is not None


def is_volume_source(obj) -> bool:
    """Whether the Volume source reads ``obj``: a volume object or a smoke domain."""
    return getattr(obj, "type", None) == 'VOLUME' or is_domain(obj)


def _checked(obj):
    d = settings(obj)
    if d is None:
        raise ReadError(f"object {obj.name!r} is not a fluid domain")
    where = f"fluid domain {obj.name!r}"
    if d.cache_data_format != 'OPENVDB':
        raise ReadError(f"its cache is in the {d.cache_data_format} format, which only Mantaflow "
                        "reads: set Cache > Format Volumes to OpenVDB and bake again", where)
    if d.use_adaptive_domain:
        raise ReadError("it is an adaptive domain, whose cache files do not record where the "
                        "adapted grid lies in each frame: turn Adaptive Domain off and bake "
                        "again", where)
    return d


def cache_folder(obj, d) -> str:
    """The domain's cache folder as Blender resolves it (BKE_modifier_path_relbase): relative to
    the .blend (or the library the domain comes from), and while the .blend is unsaved to the
    session's temporary folder, where Blender then writes it."""
    path = d.cache_directory
    if path.startswith("//") and not (obj.library or bpy.data.filepath):
        return os.path.normpath(os.path.join(bpy.app.tempdir, path[2:]))
    return os.path.normpath(bpy.path.abspath(path, library=obj.library))


def frame_file(obj, scene_frame: int):
    """``(path, cache_frame)`` of the file Blender reads for ``scene_frame``: the cache's frame
    is the scene's minus the domain's cache frame offset. ``ReadError`` when that frame is not
    baked, saying which are."""
    d = _checked(obj)
    folder = cache_folder(obj, d)
    f = int(scene_frame) - int(d.cache_frame_offset)
    path = os.path.join(folder, "data", FILE_PATTERN.format(f))
    if not os.path.isfile(path):
        raise ReadError(f"frame {scene_frame} of the smoke is not baked (its cache is frames "
                        f"{d.cache_frame_start}-{d.cache_frame_end} in {folder!r}): bake it "
                        "under Physics > Fluid > Cache", path)
    return path, f


def _mesh_bounds(obj):
    """The domain mesh's lower corner and size in object space, as Mantaflow takes them (the
    mesh's own vertices, before any modifier)."""
    n = len(obj.data.vertices)
    if n == 0:
        raise ReadError(f"fluid domain {obj.name!r} has no vertices")
    co = np.empty(3 * n, np.float64)
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    lo, hi = co.min(axis=0), co.max(axis=0)
    return lo, hi - lo


def base_resolution(size_world: np.ndarray, res_max: int) -> np.ndarray:
    """The domain's cells per axis as Blender computes them (fluid.cc): ``res_max`` along the
    longest side, the others ``max(int(side * res_max / longest + 0.5), 4)``."""
    longest = int(np.argmax(size_world))
    out = np.maximum((size_world * res_max / size_world[longest] + 0.5).astype(int), 4)
    out[longest] = res_max
    return out


def file_to_object(obj, vdb_transform: np.ndarray,
                   base_res: Optional[np.ndarray] = None) -> np.ndarray:
    """The 4x4 map from a cache file's VDB world space to the domain's object space: cell
    ``ijk`` (VDB index ``ijk``, at ``vdb_transform @ ijk``) to ``p0 + (ijk + 1/2) * cell``."""
    lo, size = _mesh_bounds(obj)
    if base_res is None:
        scale = np.abs(np.array(obj.scale, dtype=np.float64))
        base_res = base_resolution(size * scale, int(settings(obj).resolution_max))
    cell = size / np.asarray(base_res, dtype=np.float64)
    t = np.diag([*cell, 1.0])
    t[:3, 3] = lo + 0.5 * cell
    return t @ np.linalg.inv(np.asarray(vdb_transform, dtype=np.float64))


def placement_key(obj) -> tuple:
    """What the file-to-object map depends on besides the file: the mesh bounds, the object's
    scale and the resolution (a tree read before a change of them must not be reused)."""
    lo, size = _mesh_bounds(obj)
    return (tuple(lo), tuple(size), tuple(obj.scale), int(settings(obj).resolution_max))
