"""Which data a scatter reads: the active volume object, an image, or a slice stack.

A ``Source`` names the data, keys the tree cache on everything the grid depends on (file, its
modification stamp, grid, frame, reader options) and reads it on demand. The object's placement
is not in the key: moving a volume reuses its tree (the transform is recomposed per scatter).
"""
import os
from dataclasses import dataclass
from typing import Callable, Optional

import bpy
import numpy as np

from ..core.errors import PTreeError
from ..io import image as image_io
from ..io import vdb as vdb_io
from ..io.grid import Grid


class SourceError(PTreeError):
    """No usable source in the current context."""


@dataclass
class Source:
    kind: str                      # VOLUME, IMAGE, STACK
    label: str                     # what the output object is named after
    ident: str                     # stable identity, stored on the output ("VOLUME:Smoke")
    key: tuple                     # cache key of the grid (with build settings added later)
    read: Callable[[], Grid]
    obj: Optional[bpy.types.Object] = None
    placement: Optional[Callable[[], np.ndarray]] = None   # current object matrix, for moves


def _stamp(path):
    if not path:
        return None
    try:
        st = os.stat(path)
        return (st.st_mtime_ns, st.st_size)
    except OSError:
        return None


def _matrix(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


def source_object(context) -> Optional[bpy.types.Object]:
    """The volume a scatter reads: the active object, or the source of an active glyph output."""
    obj = context.active_object
    if obj is not None and obj.get("ptree_output"):
        src = obj.get("ptree_source_object")
        if isinstance(src, bpy.types.Object):
            return src
    return obj


def resolve(context, s) -> Source:
    """The source chosen by settings ``s`` (scene settings or an operator's properties)."""
    scene = context.scene
    settings = scene.ptree
    kind = settings.source
    if kind == "VOLUME":
        obj = source_object(context)
        if obj is None or obj.type != 'VOLUME':
            raise SourceError("select a volume object (or set the source to Image or Slice "
                              "stack in the Scatter glyphs panel)")
        vol = obj.data
        frame = scene.frame_current
        packed = vol.packed_file.size if vol.packed_file else None
        # the file the frame reads, by Blender's sequence rules but computed in Python: asking
        # Blender (grids.load) would hand an unchecked file to native code
        frame_path = None if packed else vdb_io._volume_file(obj, frame)[0]
        vector = s.vector_grid if s.orient == "VECTOR" else None
        key = ("VOLUME", vol.name_full, frame_path, _stamp(frame_path), packed, s.grid, vector,
               frame if vol.is_sequence else None, int(s.downsample))
        world = _matrix(obj.matrix_world)

        def read():
            g = vdb_io.read_volume_object(obj, s.grid, vector, frame=frame,
                                          downsample=int(s.downsample))
            # keep the object-space map so a moved object reuses the cached tree
            g.meta["index_to_object"] = np.linalg.inv(world) @ g.index_to_world
            return g
        return Source("VOLUME", obj.name, f"VOLUME:{obj.name}", key, read, obj,
                      placement=lambda: _matrix(obj.matrix_world))
    if kind == "IMAGE":
        img = settings.image
        if img is None:
            raise SourceError("choose an image in the Scatter glyphs panel")
        target = settings.image_object if settings.image_plane == "UV" else None
        if settings.image_plane == "UV" and target is None:
            raise SourceError("choose the mesh object the image is textured on, or place the "
                              "glyphs on the image plane")
        path = bpy.path.abspath(img.filepath, library=img.library) if img.filepath else ""
        key = ("IMAGE", img.name_full, path, _stamp(path) if path else None, img.is_dirty,
               tuple(img.size), settings.channel, settings.use_alpha, settings.invert,
               settings.image_plane, target.name_full if target else None,
               tuple(map(tuple, target.matrix_world)) if target else None, int(s.downsample))

        def read():
            return image_io.read_image(img, settings.channel, use_alpha=settings.use_alpha,
                                       invert=settings.invert, downsample=int(s.downsample),
                                       plane=settings.image_plane, obj=target)
        return Source("IMAGE", img.name, f"IMAGE:{img.name}", key, read, target)
    if kind == "STACK":
        folder = bpy.path.abspath(settings.stack_folder)
        if not settings.stack_folder:
            raise SourceError("choose the folder of image slices in the Scatter glyphs panel")
        vs = tuple(float(v) for v in settings.voxel_size)
        key = ("STACK", os.path.normpath(folder), _stamp(folder), settings.channel, vs,
               settings.top_down, int(s.downsample))
        label = os.path.basename(os.path.normpath(folder)) or "stack"

        def read():
            return image_io.read_stack(folder, channel=settings.channel, voxel_size=vs,
                                       downsample=int(s.downsample),
                                       top_down=settings.top_down)
        # identity by folder name, so a .blend that stores the folder relative to itself
        # still replaces its own output after a move
        return Source("STACK", label, f"STACK:{label}", key, read, None)
    raise SourceError(f"unknown source kind {kind!r}")
