"""Blender volume objects in, a world-space ``Grid`` out: which file a volume datablock reads
(its path, the sequence file for a frame, or its packed data), and its grid list.

The file itself is checked and read by ``io.vdb_read`` / ``io.vdb_header``; this module adds what
needs bpy or a Blender datablock: paths relative to the .blend or its library, Blender's image
sequence rules, packed files, the object's ``matrix_world`` and Blender's own grid list.
"""
from __future__ import annotations

import os
import re
import tempfile
from typing import Optional

import bpy
import numpy as np

from ...io.errors import BudgetError, ReadError
from ...io.grid import Grid
from ...io.sparse_volume import read_sparse
from ...io.vdb_header import inspect_vdb
from ...io.vdb_read import memory_bytes, read_vdb, transform_vectors
from . import fluid_domain

__all__ = ["read_volume_object", "volume_grid_names", "volume_file", "sequence_file",
           "scene_frame"]

_BLENDER_KINDS = {"FLOAT": "FLOAT", "DOUBLE": "FLOAT", "VECTOR_FLOAT": "VECTOR",
                  "VECTOR_DOUBLE": "VECTOR"}


def sequence_file(path: str, vol, scene_frame: int):
    """The file of an image-sequence volume for ``scene_frame``, as Blender picks it
    (BKE_volume_sequence_frame + volume_filepath_get): the digits just before the extension are
    replaced by the sequence frame, zero-padded to as many digits. ``(path, file_frame)``."""
    d, base = os.path.split(path)
    stem, ext = os.path.splitext(base)
    m = re.search(r"(\d+)$", stem)
    if not m:
        return path, None          # Blender too ignores is_sequence without a frame number
    duration, start, offset = int(vol.frame_duration), int(vol.frame_start), int(vol.frame_offset)
    mode = vol.sequence_mode
    if duration == 0:
        raise ReadError("the volume sequence has a duration of 0 frames", path)
    f = int(scene_frame) - start + 1
    if mode == "CLIP":
        if f < 1 or f > duration:
            raise ReadError(f"frame {scene_frame} is outside the volume sequence (frames {start}"
                            f"..{start + duration - 1}, mode Clip): there is no volume then",
                            path)
    elif mode == "EXTEND":
        f = min(max(f, 1), duration)
    elif mode == "REPEAT":
        f %= duration
        if f == 0:
            f = duration
    elif mode == "PING_PONG":
        span = duration * 2 - 2
        if span > 0:
            f %= span
            if f == 0:
                f = span
            if f > duration:
                f = duration * 2 - f
        else:
            f = 1
    f += offset
    digits = len(m.group(1))
    number = f"-{-f:0{digits}d}" if f < 0 else f"{f:0{digits}d}"
    return os.path.join(d, stem[:m.start()] + number + ext), f


def volume_file(obj, scene_frame: int):
    """``(path, file_frame, packed_bytes)`` for a volume object's data at ``scene_frame``: the
    file the frame reads (by Blender's sequence rules, computed here: asking Blender would hand an
    unchecked file to native code) or, for a packed volume, ``(None, None, data)``."""
    if fluid_domain.is_domain(obj):
        path, f = fluid_domain.frame_file(obj, scene_frame)
        return path, f, None
    vol = obj.data
    packed = getattr(vol, "packed_file", None)
    if packed is not None:
        return None, None, bytes(packed.data)
    if not vol.filepath:
        made = " (its voxels are made by its modifiers, and Blender gives Python no voxel " \
            "data: the add-on reads .vdb files, a baked smoke domain's cache, images and " \
            "scientific volume files)" if len(obj.modifiers) else ""
        raise ReadError(f"volume {vol.name!r} (object {obj.name!r}) has no file path{made}")
    if vol.filepath.startswith("//") and not (vol.library or bpy.data.filepath):
        # abspath would silently resolve against the working directory instead
        raise ReadError("the volume's path is relative to the .blend file, which is not saved "
                        "yet; save it or use an absolute path", vol.filepath)
    path = os.path.normpath(bpy.path.abspath(vol.filepath, library=vol.library))
    if vol.is_sequence:
        path, f = sequence_file(path, vol, scene_frame)
        return path, f, None
    return path, None, None


def scene_frame(frame) -> int:
    """``frame`` as an int, or the scene's current frame when it is ``None``."""
    if frame is not None:
        return int(frame)
    return int(bpy.context.scene.frame_current)


def read_volume_object(obj, grid: str = "density", vector_grid: Optional[str] = None, *,
                       frame: Optional[int] = None, budget: Optional[int] = None,
                       downsample: int = 1) -> Grid:
    """Read a Blender volume object's grid(s) into a world-space ``Grid``.

    The file is the datablock's ``filepath`` (absolute or ``//``-relative to the .blend or the
    library it comes from), the sequence file for ``frame`` (default: the scene's current frame),
    or the packed data (written to a temporary file that is always deleted). The sequence file is
    computed from frame_start/frame_duration/frame_offset/sequence_mode as Blender does, because
    ``grids.frame_filepath`` follows the frame only once it has been evaluated and the grids
    reloaded (and is empty for a missing file). ``index_to_world`` is ``matrix_world @`` the
    file's; vectors are turned by ``matrix_world`` too, since Blender keeps a volume's grids in
    object space (an invariant vector grid is turned like a velocity). Modifiers on the object
    are not applied: this reads the file.
    """
    fluid = fluid_domain.is_domain(obj)
    if not fluid_domain.is_volume_source(obj):
        raise ReadError(f"object {getattr(obj, 'name', obj)!r} is neither a volume object nor "
                        f"a fluid domain (type {getattr(obj, 'type', '?')})")
    now = scene_frame(frame)
    path, file_frame, data = volume_file(obj, now)
    kw = dict(grid=grid, vector_grid=vector_grid, budget=budget, downsample=downsample,
              frame=now if fluid or obj.data.is_sequence or frame is not None else None)
    if data is not None:
        where = f"volume {obj.data.name!r} (packed in the .blend)"
        fd, tmp = tempfile.mkstemp(suffix=".vdb", prefix="ptree_packed_")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            try:
                g = read_vdb(tmp, **kw)
            except ReadError as e:   # name the datablock, not the temporary file
                msg, tail = str(e), str(ReadError("", e.path, e.grid))
                msg = msg[:-len(tail)] if msg.endswith(tail) else msg
                err = BudgetError(msg, e.factor, where, e.grid) if isinstance(e, BudgetError) \
                    else ReadError(msg, where, e.grid)
                raise err from e
        finally:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        g.source = where
    else:
        g = read_vdb(path, **kw)
    mw = ob = np.array(obj.matrix_world, dtype=np.float64)
    if fluid:            # the cache's files are not placed: the domain's cells are
        base = g.meta.get("base_resolution")
        to_object = fluid_domain.file_to_object(obj, g.meta["vdb_transform"],
                                                None if base is None else np.array(base))
        g.index_to_world = to_object @ g.index_to_world
        mw = ob @ to_object
    g.put_in(ob)         # the object's matrix, applied once (Grid.placement)
    if g.vectors is not None:
        vt = g.meta.get("vector_type", "invariant")
        if vt.lower().startswith("invariant"):
            vt = "contravariant relative"   # object-space directions turn with the object
        g.vectors = transform_vectors(g.vectors, mw, vt)
    g.meta.update(object=obj.name, matrix_world=mw, file_frame=file_frame)
    return g


def read_volume_sparse(obj, path: str, grid: str, budget: int, held: tuple, frame: int,
                       sequence: bool):
    """A volume object's file read sparse (``io.sparse_volume``: refused before anything is
    read when the loaded grid and what is ``held`` beside it exceed ``budget``), set in the
    object as ``read_volume_object``'s grid is (its matrix applied once)."""
    vol = read_sparse(path, grid, budget, held, frame=int(frame) if sequence else None)
    mw = np.array(obj.matrix_world, dtype=np.float64)
    vol.put_in(mw)
    vol.meta.update(object=obj.name, matrix_world=mw)
    return vol


def loaded_bytes(obj, path: str) -> int:
    """What Blender itself holds of a volume object's grids once it has loaded them (to draw
    or evaluate it): openvdb's own count for the file (``vdb_read.memory_bytes``); 0 while
    they are not loaded, or where the file does not say (its refusal comes from the read).
    The evaluated copy is the one that loads (the depsgraph's, as last evaluated: asking for it
    never evaluates, so no unchecked file reaches Blender's reader here)."""
    if not path or getattr(obj, "type", None) != 'VOLUME':
        return 0
    try:
        ev = obj.evaluated_get(bpy.context.view_layer.depsgraph)
    except (AttributeError, RuntimeError, ReferenceError):
        ev = obj
    if not any(getattr(o.data.grids, "is_loaded", False) for o in (obj, ev)):
        return 0
    try:
        return memory_bytes(path)
    except (ReadError, OSError):
        return 0


def volume_grid_names(obj) -> list:
    """``[(name, kind), ...]`` of a volume object's grids from Blender's own grid list (for the
    UI; no openvdb import), kind in FLOAT/VECTOR/OTHER. Loads the grid metadata if needed; a file
    that fails the safety check gives ``ReadError`` rather than reaching Blender's reader."""
    if getattr(obj, "type", None) != "VOLUME":
        return []
    grids = obj.data.grids
    if not grids.is_loaded:
        try:
            path = volume_file(obj, scene_frame(None))[0]
        except ReadError:
            return []          # e.g. out of the sequence's range: Blender has no grids then
        if path is not None:
            inspect_vdb(path)
        if not grids.load():
            raise ReadError(f"Blender could not load the volume: {grids.error_message}",
                            path or f"volume {obj.data.name!r}")
    return [(g.name, _BLENDER_KINDS.get(g.data_type, "OTHER")) for g in grids]
