"""See the data too: the File source's volume, as read, added to the scene as a Blender volume
object (the setting ``add_volume``), so Blender's own volume rendering shows it behind the glyphs.

- The grid is written as a .vdb (one FloatGrid "density", the values as read, zeros inactive) by
  ``io.vdb_write.write_grid``, its VDB transform the file's own index-to-world affine (sheared
  NIfTI/DICOM and skewed MRC cells keep their shape). The unit scale is the object's matrix, as
  it is the glyphs' placement, so the .vdb stays in the file's units and a new scale moves the
  object without a new file.
- Where: beside the saved .blend (``//<label>.<hash>.ptree.vdb``, a relative path, so the folder
  moves with it); while the .blend is unsaved, in ``<temp>/ptree_volumes`` (an absolute path,
  said in the report: save the .blend and scatter again to have it beside). The batch writes it
  beside ``--out`` (``folder_hint``).
- The name holds a hash of the values and the transform: a file of that name is that data, so
  Blender's per-path grid cache can never show stale voxels, a re-scatter of the same data
  writes nothing, and an undo that brings back an earlier volume datablock still finds its
  file (earlier files are kept, one per distinct read: file, frame, downsample).
- One per source: a re-scatter swaps the add-on's own volume object's datablock (found by
  ``VOLUME_PROP``), never adds a second; one of the same data (a new count, a live slice tick,
  a new unit scale) only sets the object's matrix, and the digest is kept on the cached grid, so
  it hashes nothing either. An animated output (a 4D NIfTI) shows each frame's volume. It is
  not build-relevant: the tree is not rebuilt.
- ``attach`` is done before the glyphs are written and returns an undo, so a failure at any step
  leaves the scene (and the disk, for a file it wrote) as it was.
"""
import hashlib
import os
import re
import tempfile
from dataclasses import dataclass
from typing import Optional

import bpy
import numpy as np

from ...core.errors import PTreeError
from ...io import vdb_write
from ...settings import table
from ..draw import output
from . import framing

VOLUME_PROP = output.VOLUME_PROP
GRID_NAME = "density"


class VolumeError(PTreeError):
    """The read volume could not be written or loaded as a Blender volume object."""


@dataclass
class Written:
    path: str                 # absolute path of the .vdb
    stored: str               # as the datablock stores it ("//..." beside a saved .blend)
    new_file: bool            # written by this scatter (removed again on a rollback)
    matrix_world: np.ndarray  # the unit scale (the glyphs' placement)


def find(ident: str):
    """The add-on's volume object showing source ``ident``, or None."""
    for o in bpy.data.objects:
        if o.get(VOLUME_PROP) == ident:
            return o
    return None


def temp_folder() -> str:
    """Where the volumes of an unsaved .blend go (the temp folder as it is now)."""
    return os.path.join(tempfile.gettempdir(), "ptree_volumes")


def folder(out: str = "") -> str:
    """Where the .vdb goes: beside the batch's --out .blend (``out``), else the saved .blend's
    folder, else ``temp_folder()``."""
    if out:
        return os.path.dirname(os.path.abspath(out))
    if bpy.data.filepath:
        return os.path.dirname(os.path.abspath(bpy.data.filepath))
    return temp_folder()


def _digest(values: np.ndarray, vdb_matrix: np.ndarray) -> str:
    h = hashlib.blake2b(digest_size=8)
    h.update(repr((values.shape, str(values.dtype))).encode())
    h.update(np.ascontiguousarray(vdb_matrix, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(values).data)
    return h.hexdigest()


def _safe(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label).strip("._") or "volume"


def write(source, grid, placed, out: str = "") -> Written:
    """The grid as a .vdb in ``folder(out)`` (nothing in the scene changes). ``placed`` (an
    ``io.placement.Placement``): its ``index_to_object`` (the file's own affine) is the VDB
    transform, its ``object_to_world`` (the unit scale) the volume object's matrix."""
    m, placement = placed.index_to_object, placed.object_to_world
    where = folder(out)
    # the cached grid keeps its digest: a re-scatter from the same tree (a new count, a live
    # slice tick) hashes nothing
    key = ("ptree_vdb_digest", id(grid.values), np.asarray(m).tobytes())
    digest = grid.meta.get(key[0])
    if digest is None or digest[0] != key[1:]:
        digest = (key[1:], _digest(np.ascontiguousarray(grid.values, dtype=np.float32), m))
        grid.meta[key[0]] = digest
    name = f"{_safe(source.label)}.{digest[1]}.ptree.vdb"
    path = os.path.join(where, name)
    new_file = not os.path.isfile(path)
    if new_file:
        tmp = path + f".{os.getpid()}.tmp"
        try:
            os.makedirs(where, exist_ok=True)
            vdb_write.write_grid(tmp, grid, GRID_NAME, index_to_world=m)
            os.replace(tmp, path)
        except OSError as e:
            raise VolumeError(f"could not write the volume {path!r}: {e.strerror or e}") from None
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
    stored = path
    if bpy.data.filepath and not out:         # the batch stores it relative to --out itself
        try:
            stored = bpy.path.relpath(path)
        except ValueError:        # another drive: stays absolute
            pass
    return Written(path, stored, new_file, np.asarray(placement, dtype=np.float64))


OPTICAL_DEPTH = 4.0     # through the whole box at the peak value: the data reads, not a fog


def density_factor(peak: float, extent: float) -> float:
    """The density multiplier that gives the peak value an optical depth of ``OPTICAL_DEPTH``
    across the box's world diagonal ``extent``, so a map in Angstrom at 0.01 and a CT in mm
    at 0.001 both show (the values in the file stay as read)."""
    if not (peak > 0 and extent > 0 and np.isfinite(peak) and np.isfinite(extent)):
        return 1.0
    return float(min(max(OPTICAL_DEPTH / (peak * extent), 1e-6), 1e6))


def _material(label: str, factor: float):
    """One Principled Volume material per source (its density grid times ``factor``)."""
    name = f"PTree Volume {label}"
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True           # 4.5: a new material has no tree
    tree = mat.node_tree
    node = tree.nodes.get("PTree Volume")
    if node is None:
        tree.nodes.clear()
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        node = tree.nodes.new("ShaderNodeVolumePrincipled")
        node.name = "PTree Volume"
        tree.links.new(node.outputs[0], out.inputs["Volume"])
    node.inputs["Density Attribute"].default_value = GRID_NAME
    node.inputs["Density"].default_value = factor
    return mat


def attach(context, source, w: Written, collection, looks=lambda: (0.0, 0.0)):
    """The volume object of ``source`` showing ``w`` (replacing the datablock of the existing
    one, so there is never a second); returns (object, replaced datablock or None, undo).
    Blender must load the grid, else nothing changes. ``looks()`` gives the largest |value| and
    the box's world diagonal, which set the material's and the viewport's density
    (``density_factor``); asked only for a new datablock, not when the object shows ``w``."""
    obj = find(source.ident)
    if obj is not None and obj.type == 'VOLUME' and \
            os.path.normpath(bpy.path.abspath(obj.data.filepath)) == os.path.normpath(w.path):
        # the object shows this data already: only its placement (the unit scale) may change
        old_matrix = obj.matrix_world.copy()
        obj.matrix_world = [list(r) for r in w.matrix_world]

        def undo_matrix():
            obj.matrix_world = old_matrix
        return obj, None, undo_matrix
    vol = bpy.data.volumes.new(f"{source.label} Volume")
    undo_steps = []

    def undo():
        for step in reversed(undo_steps):
            step()
        undo_steps.clear()
        if vol.users == 0:
            bpy.data.volumes.remove(vol)
        _drop(w)
    old = None
    try:
        vol.filepath = w.stored
        if not vol.grids.load() or vol.grids.get(GRID_NAME) is None:
            raise VolumeError(f"Blender could not load the written volume {w.path!r}: "
                              f"{vol.grids.error_message or 'no density grid'}")
        factor = density_factor(*looks())
        vol.display.density = factor
        vol.materials.append(_material(source.label, factor))
        if obj is not None:
            old = obj.data
            old_matrix = obj.matrix_world.copy()
            obj.data = vol

            def undo_existing():
                obj.data = old
                obj.matrix_world = old_matrix
            undo_steps.append(undo_existing)
        else:
            obj = bpy.data.objects.new(f"{source.label} Volume", vol)
            obj[VOLUME_PROP] = source.ident
            collection.objects.link(obj)
            undo_steps.append(lambda: bpy.data.objects.remove(obj))
        obj.matrix_world = [list(r) for r in w.matrix_world]
    except Exception:
        undo()
        raise
    return obj, old, undo


def _drop(w: Written) -> None:
    if w.new_file:
        try:
            os.remove(w.path)
        except OSError:
            pass


def clear(ident: str) -> int:
    """Remove the add-on's volume object of source ``ident`` (Clear glyphs), and its volume
    datablock once unused; 1 if there was one. The .vdb stays on disk, where undo finds it."""
    obj = find(ident)
    if obj is None:
        return 0
    vol = obj.data
    bpy.data.objects.remove(obj)
    remove_unused(vol)
    return 1


def remove_unused(previous) -> None:
    """The volume datablock a re-scatter replaced, once nothing uses it."""
    if previous is not None and previous.users == 0:
        bpy.data.volumes.remove(previous)


def add(context, source, values: dict, grid, placement: np.ndarray):
    """(volume object, the datablock it replaced, undo) for a File source with Add volume on;
    (None, None, a no-op) otherwise. Nothing is written to the scene before the .vdb is.
    ``placement`` is the grid's index-to-world in the scene (the glyphs' own)."""
    if not values.get("add_volume") or not table.BY_NAME["add_volume"].for_source(source.kind):
        return None, None, lambda: None
    if grid.values.ndim != 3:
        raise VolumeError(f"Add volume: {source.label} is a 2D image, not a volume; turn Add "
                          "volume off")
    placed = grid.placed()
    w = write(source, grid, placed.moved(source.placement()) if source.placement else placed,
              values.get("out") or "")

    def looks():
        peak = float(max(grid.values.max(initial=0), -grid.values.min(initial=0)))
        box = np.reshape(framing.source_box(grid.shape, placement), (8, 3))
        return peak, float(np.linalg.norm(box.max(axis=0) - box.min(axis=0)))
    return attach(context, source, w, output.collection(context.scene), looks)


def figure(obj) -> Optional[dict]:
    """The added volume for the scatter's figures: its object, file and whether that file is
    in the temporary folder (an unsaved .blend)."""
    if obj is None:
        return None
    path = bpy.path.abspath(obj.data.filepath)
    return {"object": obj.name, "path": path,
            "temporary": os.path.dirname(os.path.normpath(path)) == temp_folder()}
