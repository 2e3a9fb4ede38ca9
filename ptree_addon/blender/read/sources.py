"""Which data a scatter reads: the active volume object, an image, a slice stack or a file.

Each source kind (``settings.kinds``) has one registered ``Reader`` here (``register_reader``):
``resolve`` makes the ``Source`` of the settings, ``missing`` says what the panel's settings
lack before there is anything to read (the operators' poll message). ``resolve`` and
``missing`` below dispatch by the registry, never by the kind's name.

A ``Source`` names the data, keys the tree cache and reads it on demand. The key is the data's
identity (datablock, file, its modification stamp, frame) plus ``settings.cache_key``: every
build-relevant setting of the table, by construction. The object's placement is not in the key:
moving a volume reuses its tree (the transform is recomposed per scatter).
"""
import os
from dataclasses import dataclass
from typing import Callable, Optional

import bpy
import numpy as np

from ... import fields
from ...sampling import frames
from ...io import memory, sparse_volume
from ...io.errors import BudgetError
from ...settings import table
from ...core.errors import PTreeError
from ...io.grid import Grid, check_budget
from . import fluid_domain, image_read, volume_read
from ..draw import output


class SourceError(PTreeError):
    """No usable source in the current context."""


@dataclass(frozen=True)
class Source:
    kind: str                      # a registered kind: VOLUME, IMAGE, STACK, FILE
    label: str                     # what the output object is named after
    ident: str                     # stable identity, stored on the output ("VOLUME:Smoke")
    key: tuple                     # cache key: identity + build settings
    read: Callable[[], Grid]
    obj: Optional[bpy.types.Object] = None
    placement: Optional[Callable[[], np.ndarray]] = None   # current object matrix, for moves
    frames: bool = False           # the data changes with the scene frame (a sequence, 4D)
    held_bytes: int = 0            # what Blender itself holds of the data (a loaded volume)


def _stamp(path):
    if not path:
        return None
    try:
        st = os.stat(path)
        return (st.st_mtime_ns, st.st_size)
    except OSError:
        return None


def matrix(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


def source_object(context) -> Optional[bpy.types.Object]:
    """The volume a scatter reads: the active object, or the source of an active glyph output."""
    obj = context.active_object
    if obj is not None and obj.get("ptree_output"):
        src = output.source_object(obj)
        if src is not None:
            return src
    return obj


def resolve(context, v: dict, volume_object=None, frame=None) -> Source:
    """The source chosen by settings ``v`` (name -> value, datablocks resolved); a volume is
    ``volume_object`` when given (an animated output knows its own), else the active one, read
    at ``frame`` (default: the scene's current frame)."""
    kind = v["source"]
    settings_key = table.cache_key(kind, v)
    return reader(kind).resolve(context, v, settings_key, volume_object, frame)


@dataclass(frozen=True)
class Reader:
    """The Blender side of one source kind."""
    # (context, v, settings_key, volume_object, frame) -> Source
    resolve: Callable[..., Source]
    # (context, the scene's settings) -> why there is nothing to read yet, or None
    missing: Callable[..., Optional[str]] = lambda context, p: None


READERS: dict = {}


def register_reader(kind: str, r: Reader) -> Reader:
    table.kinds.get(kind)                    # a kind the settings know
    READERS[kind] = r
    return r


def unregister_reader(kind: str) -> None:
    READERS.pop(kind, None)


def reader(kind: str) -> Reader:
    try:
        return READERS[kind]
    except KeyError:
        raise SourceError(f"no reader for source kind {kind!r} (registered: "
                          f"{', '.join(READERS)})") from None


def missing(context, p) -> Optional[str]:
    """Why the scene's settings ``p`` name nothing to read yet (None: ready)."""
    return reader(p.source).missing(context, p)


def _volume(context, v, settings_key, obj=None, frame=None) -> Source:
    obj = obj if obj is not None else source_object(context)
    if not fluid_domain.is_volume_source(obj):
        raise SourceError("select a volume object or a baked smoke domain (or set the source "
                          "to Image, Slice stack or File in the Scatter glyphs panel)")
    frame = context.scene.frame_current if frame is None else int(frame)
    fluid = fluid_domain.is_domain(obj)
    if fluid:        # a Mantaflow cache: a file per frame, placed by the domain's cells
        name, packed, sequence = obj.name_full, None, True
    else:
        vol = obj.data
        name, sequence = vol.name_full, bool(vol.is_sequence)
        packed = vol.packed_file.size if vol.packed_file else None
    # the file the frame reads, by Blender's sequence rules but computed in Python: asking
    # Blender (grids.load) would hand an unchecked file to native code
    frame_path = None if packed else volume_read.volume_file(obj, frame)[0]
    vector = v["vector_grid"] if v["orient"] == "VECTOR" else None
    # a domain's placement depends on its mesh bounds and resolution, not only its matrix
    shape = (fluid_domain.placement_key(obj),) if fluid else ()
    key = ("VOLUME", name, frame_path, _stamp(frame_path), packed,
           frame if sequence else None) + shape + settings_key
    held = 0 if fluid or packed else volume_read.loaded_bytes(obj, frame_path)

    def read():
        budget = memory.budget_bytes(v["budget"])
        if use_sparse(v, frame_path, fluid or packed is not None, budget, held):
            return volume_read.read_volume_sparse(obj, frame_path, v["grid"], budget,
                                                  _blender_copy(held), frame, sequence)
        g = volume_read.read_volume_object(obj, v["grid"], vector, frame=frame,
                                           downsample=int(v["downsample"]), budget=budget)
        # the grid keeps its object-space map (Grid.placement): a moved object reuses the tree
        return _on_lattice(g, v, budget, held)
    return Source("VOLUME", obj.name, f"VOLUME:{obj.name}", key, read, obj,
                  placement=lambda: matrix(obj.matrix_world), frames=sequence, held_bytes=held)


def use_sparse(v: dict, path, not_file: bool, budget: int, held_bytes: int = 0) -> bool:
    """Whether a Volume source of settings ``v`` is read sparse (``sampling.sparse``): ``sparse``
    ON (refused, naming why, where the sparse path cannot read it), or AUTO when the dense
    build of the file's active box (from its metadata: nothing read yet) would not fit the
    budget and the sparse path takes the settings. Reads only build settings (the cache key's):
    the glyphs' share of the budget and the sample settings are checked by the build and the
    scatter (``pipeline``)."""
    from ...sampling import pipeline, sparse
    built_by = {n: v[n] for n in ("importance", "gamma", "use_clamp", "orient", "tolerance")}
    mode = v.get("sparse", "OFF")
    if mode == "OFF":
        return False
    blocked = ("a packed volume or a smoke domain's cache" if not_file or not path else
               "an animated scatter (frames on one lattice)" if v.get("animate") else
               "a downsampled grid" if int(v["downsample"]) > 1 else None)
    if mode == "ON":
        if blocked:
            raise SourceError(f"the sparse path reads a volume object's own .vdb file, not "
                              f"{blocked}: set Sparse to Off or Auto")
        why = sparse.refusal(built_by)   # table.check refused it already, in the caller's words
        if why:
            raise sparse.SparseError(why)
        return True
    if blocked:
        return False
    head = sparse_volume.file_head(path, v["grid"])
    if head.shape is None or head.mem_bytes is None:
        return False
    held_total, held_what = _blender_copy(held_bytes)
    try:
        check_budget(head.shape, copies=pipeline.build_copies(int(np.prod(head.shape))),
                     budget=budget, held=held_total, held_what=held_what)
    except BudgetError as e:    # sparse where it fits; else the dense refusal says what does
        if sparse.need(head.shape, head.mem_bytes, head.voxels) + held_total > budget:
            return False
        why = sparse.refusal(built_by)
        if why is None:
            return True
        why = why.replace(", or sparse OFF", "")
        raise BudgetError(f"{e.args[0]}; read brick by brick (Sparse) it would fit, but {why}",
                          e.factor, path, v["grid"]) from None
    return False


def _blender_copy(held_bytes: int) -> tuple:
    return (int(held_bytes), "Blender's own copy of the volume" if held_bytes else "")


def _on_lattice(g: Grid, v: dict, budget: int, held_bytes: int = 0) -> Grid:
    """An animated scatter's frame on the sequence's one lattice (``frames.anchored``: padded
    to the dyadic block of its active box, the budget checked on the padded shape with what
    the scatter holds beside it), so the tree's split planes stay put from frame to frame; any
    other scatter's grid as read (the ``animate`` setting is in the cache key, so the two never
    share a tree)."""
    if not v.get("animate"):
        return g
    zero = fields.modes.get(v["importance"]).signed     # the value: the padding's is zero
    return frames.anchored(g, budget, held_beside(held_bytes, v), zero_padding=zero)


def held_beside(held_bytes: int, v: dict) -> tuple:
    """(bytes, what) a scatter of settings ``v`` holds beside its grid's copies
    (``memory.held``): Blender's own copy of the data (``held_bytes``) and the glyphs, drawn
    where a window shows them or a render is asked."""
    return memory.held(held_bytes, v["count"], table.RELAX_CANDIDATES if v.get("relax") else 1,
                       bool(v.get("render")) or not bpy.app.background)


def _image(context, v, settings_key, obj=None, frame=None) -> Source:
    img = v["image"]
    if img is None:
        raise SourceError("choose an image in the Scatter glyphs panel")
    target = v["image_object"] if v["image_plane"] == "UV" else None
    if v["image_plane"] == "UV" and target is None:
        raise SourceError("choose the mesh object the image is textured on, or place the "
                          "glyphs on the image plane")
    path = bpy.path.abspath(img.filepath, library=img.library) if img.filepath else ""
    key = ("IMAGE", img.name_full, path, _stamp(path) if path else None, img.is_dirty,
           tuple(img.size), tuple(map(tuple, target.matrix_world)) if target else None) \
        + settings_key

    def read():
        return image_read.read_image(img, v["channel"], use_alpha=v["use_alpha"],
                                     invert=v["invert"], downsample=int(v["downsample"]),
                                     budget=memory.budget_bytes(v["budget"]),
                                     plane=v["image_plane"], obj=target)
    return Source("IMAGE", img.name, f"IMAGE:{img.name}", key, read, target)


def _stack(context, v, settings_key, obj=None, frame=None) -> Source:
    if not v["stack_folder"]:
        raise SourceError("choose the folder of image slices in the Scatter glyphs panel")
    folder = bpy.path.abspath(v["stack_folder"])
    key = ("STACK", os.path.normpath(folder), _stamp(folder)) + settings_key
    label = os.path.basename(os.path.normpath(folder)) or "stack"

    # identity by folder name, so a .blend that stores the folder relative to itself
    # still replaces its own output after a move
    return Source("STACK", label, f"STACK:{label}", key, _stack_reader(folder, v), None)


def _stack_reader(folder: str, v):
    """Reading a folder of image slices with the stack's settings (the Slice stack and File
    sources)."""
    def read():
        return image_read.read_stack(folder, channel=v["channel"], voxel_size=v["voxel_size"],
                                     downsample=int(v["downsample"]), top_down=v["top_down"],
                                     budget=memory.budget_bytes(v["budget"]))
    return read


def file_label(path: str) -> str:
    """What a FILE source's output is named after: the file without its extension(s), or the
    DICOM series' folder."""
    base = os.path.basename(os.path.normpath(path))
    for ext in (".nii.gz", ".map.gz", ".mrc.gz", ".ome.tiff", ".ome.tif"):
        if base.lower().endswith(ext):
            return base[:-len(ext)] or base
    return os.path.splitext(base)[0] or base or "volume"


def file_frame(path: str, fmt: str, frame: int) -> Optional[int]:
    """The volume a scene frame reads from a file with several (a 4D NIfTI, a TIFF with a time
    axis): frame 1 reads the first, as Blender's volume sequences do, and frames before or past
    the ends hold the first or last (Blender's default, Extend); None for a single volume."""
    from ...io import formats
    n = formats.frame_count(path, fmt)
    if n <= 1:
        return None
    return min(max(int(frame) - 1, 0), n - 1)


def _file(context, v, settings_key, obj=None, frame=None) -> Source:
    """A volume file read by its content (io.formats): MRC/CCP4, NIfTI, TIFF, DICOM, .vti, .vdb.
    Placed by the file's own affine, times the unit scale (the placement, so a new scale
    reuses the tree)."""
    from ...io import formats
    if not v["file_path"]:
        raise SourceError("choose a volume file (or a DICOM series' folder) in the Scatter "
                          "glyphs panel")
    path = os.path.normpath(bpy.path.abspath(v["file_path"]))
    fmt = formats.detect(path)
    scale = float(v["unit_scale"])
    if fmt == "stack":
        return _file_stack(path, v, settings_key, scale)
    scene_frame = context.scene.frame_current if frame is None else int(frame)
    index = file_frame(path, fmt, scene_frame)
    # a DICOM series is its folder: a slice added or replaced changes the folder's stamp
    folder = path if os.path.isdir(path) else os.path.dirname(path)
    key = ("FILE", path, fmt, _stamp(path), _stamp(folder) if fmt == "dicom" else None,
           index) + settings_key
    label = file_label(folder if fmt == "dicom" else path)      # a series by its folder

    def read():
        budget = memory.budget_bytes(v["budget"])
        g = formats.read(path, fmt=fmt, frame=index, downsample=int(v["downsample"]),
                         budget=budget)
        return _on_lattice(g, v, budget)
    return _file_source(label, key, read, scale, frames=index is not None)


def _file_stack(folder: str, v, settings_key, scale: float) -> Source:
    """A File that is a folder of image slices (a CT exported as BMPs, a microscopy series):
    read as the Slice stack source reads it, with the stack's own settings (channel, voxel
    size, first slice on top, in the key with the File's), and the File's unit scale and Add
    volume on top. Images carry no voxel size: the stack's Voxel size gives it."""
    key = ("FILE", folder, "stack", _stamp(folder)) + settings_key + \
        table.cache_key("STACK", v)
    return _file_source(file_label(folder), key, _stack_reader(folder, v), scale)


def _file_source(label: str, key: tuple, read, scale: float, frames: bool = False) -> Source:
    """A File source: the grid placed by the file's own affine (its ``index_to_object``), the
    unit scale on top of it as the object's matrix, so a new scale reuses the tree."""
    def placed():
        g = read()
        g.put_in(np.diag([scale, scale, scale, 1.0]))
        return g
    return Source("FILE", label, f"FILE:{label}", key, placed, None,
                  placement=lambda: np.diag([scale, scale, scale, 1.0]), frames=frames)


def static_note(source: Source, v: dict) -> Optional[str]:
    """What to tell a user who asked to follow the timeline on data that has one frame."""
    kind = table.kinds.get(source.kind)
    if not v.get("animate") or source.frames or not kind.animated:
        return None
    return f"Follow the timeline: {source.label} is one frame, not a sequence ({kind.frames_hint})"


def _volume_missing(context, p) -> Optional[str]:
    if not fluid_domain.is_volume_source(source_object(context)):
        return ("Select a volume object or a baked smoke domain, or choose an image, slice "
                "stack or file as the source")
    return None


register_reader("VOLUME", Reader(_volume, _volume_missing))
register_reader("IMAGE", Reader(_image, lambda context, p: None if p.image is not None else
                                "Choose an image in the Scatter glyphs panel"))
register_reader("STACK", Reader(_stack, lambda context, p: None if p.stack_folder else
                                "Choose a folder of slices in the Scatter glyphs panel"))
register_reader("FILE", Reader(_file))
