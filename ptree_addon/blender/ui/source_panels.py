"""The Scatter glyphs panel's Source rows, one drawer per source kind (``DRAWERS``): the
data each kind reads and what its header says, drawn from headers only (no voxels, no
openvdb). A kind with no drawer of its own gets ``draw_rows``: the table's source rows that
apply to it."""
import os

import bpy

from ...core.errors import PTreeError
from ...io import vdb as vdb_io
from ...settings import table
from ..read import fluid_domain, sources
from . import rows

_grid_cache = {}


def grid_list(obj):
    """The grids of a volume object's file, from its header (pure Python, cached per file and
    modification time): the panel must not load grids or touch openvdb while drawing."""
    vol = obj.data
    return _grids_of(bpy.path.abspath(vol.filepath, library=vol.library))


def _grids_of(path: str):
    try:
        st = os.stat(path)
    except OSError:
        return None
    key = (path, st.st_mtime_ns, st.st_size)
    if key not in _grid_cache:
        try:
            _grid_cache[key] = vdb_io.list_grids(path)
        except PTreeError:
            _grid_cache[key] = None
        if len(_grid_cache) > 64:
            _grid_cache.pop(next(iter(_grid_cache)))
    return _grid_cache[key]


def _domain_grids(obj, frame: int):
    """The grids of a smoke domain's cache file for ``frame`` (header only, cached), or None
    where the frame is not baked (the scatter says why)."""
    from ...io.errors import ReadError
    try:
        path = fluid_domain.frame_file(obj, frame)[0]
    except ReadError:
        return None
    return _grids_of(path)


_file_cache = {}


def file_info(path: str):
    """``(info, error)`` for a FILE source's path: its format and header (io.formats.inspect),
    cached per path and modification stamp, so drawing reads no voxels and a DICOM folder's
    headers are read once."""
    from ...io import formats
    try:
        st = os.stat(path)
    except OSError as e:
        return None, f"cannot open it: {e.strerror or e}"
    key = (path, st.st_mtime_ns, st.st_size)
    if key not in _file_cache:
        try:
            _file_cache[key] = (formats.inspect(path), "")
        except Exception as e:       # drawing must never fail: the scatter says it again
            _file_cache[key] = (None, str(e).replace(f" (file {path!r})", ""))
        if len(_file_cache) > 32:
            _file_cache.pop(next(iter(_file_cache)))
    return _file_cache[key]


def label_width(context, default: int = 40) -> int:
    """Characters a label of the sidebar holds: Blender cuts a longer one mid-word. About 6.2
    pixels a character at UI scale 1 (Blender 5.2's default font), less the label's indent and
    icon (measured in the real 5.2 window: a 270-pixel sidebar cut a note after 36)."""
    region = getattr(context, "region", None)
    if region is None or not getattr(region, "width", 0):
        return default
    try:
        scale = float(context.preferences.view.ui_scale) or 1.0
    except AttributeError:
        scale = 1.0
    return max(20, int((region.width / scale - 50) / 6.2))


def draw_file_source(col, p, context=None) -> None:
    """The File source: its path, the format read from its content, the voxel grid, units and
    axes, and the unit scale."""
    from ...io import formats
    col.prop(p, "file_path")
    if p.file_path:
        info, error = file_info(os.path.normpath(bpy.path.abspath(p.file_path)))
        if info is None:
            lines(col, error[:300], 'ERROR', label_width(context))
        else:
            col.label(text=formats.describe(info), icon='FILE_VOLUME')
            if info.get("axes"):
                col.label(text="Axes: " + info["axes"])
            for note in info.get("notes", [])[:3]:
                lines(col, note[:300], 'INFO', label_width(context))
            if info.get("format") == formats.NAMES["stack"]:   # the stack's own settings
                col.prop(p, "channel")
                col.prop(p, "voxel_size")
                col.prop(p, "top_down")
    col.prop(p, "unit_scale")
    col.prop(p, "add_volume")



def draw_volume_source(col, p, context) -> None:
    """The Volume source: the volume object or smoke domain read, its grids (from the file's
    header), the grid and vector grid settings."""
    obj = sources.source_object(context)
    if not fluid_domain.is_volume_source(obj):
        col.label(text="Select a volume object or a baked smoke", icon='INFO')
        return
    fluid = fluid_domain.is_domain(obj)
    col.label(text=obj.name + (" (smoke cache)" if fluid else ""),
              icon='MOD_FLUIDSIM' if fluid else 'OUTLINER_OB_VOLUME')
    col.prop(p, "grid")
    grids = _domain_grids(obj, context.scene.frame_current) if fluid else \
        grid_list(obj) if obj.data.packed_file is None else None
    if grids:
        if p.grid not in {n for n, _ in grids}:
            col.label(text=f"no grid {p.grid!r} in this file", icon='ERROR')
        for line in wrapped([f"{n} ({k.lower()})" for n, k in grids], "Grids: ",
                            label_width(context, 42)):
            col.label(text=line)
    rows.draw(col, p, ("vector_grid", "sparse"))


def lines(col, text: str, icon: str, width: int = 40) -> None:
    """``text`` as labels of about the sidebar's width (Blender cuts a long label mid-word),
    the icon on the first."""
    import textwrap
    for i, line in enumerate(textwrap.wrap(text, width) or [""]):
        col.label(text=line, icon=icon if i == 0 else 'BLANK1')


def wrapped(items, first: str = "", width: int = 42) -> list:
    """``items`` joined by commas into lines of about ``width`` characters (the sidebar's),
    the first line led by ``first``: a label per line, none cut short."""
    lines, line = [], first
    for i, item in enumerate(items):
        piece = item + ("," if i + 1 < len(items) else "")
        if line.strip() and len(line) + len(piece) > width and line != first:
            lines.append(line.rstrip())
            line = "   "
        line += piece + " "
    lines.append(line.rstrip())
    return lines


def draw_image_source(col, p, context) -> None:
    col.template_ID(p, "image", open="image.open")
    col.prop(p, "channel")
    row = col.row(heading="Use")
    row.prop(p, "use_alpha")
    row.prop(p, "invert")
    rows.draw(col, p, ("image_plane", "image_object"))


def draw_rows(col, p, context) -> None:
    """The table's source rows that apply to the chosen kind, in the table's order."""
    rows.draw(col, p, [s.name for s in table.group("source") if s.panel and s.name != "source"
                       and s.sources is not None])


def draw_stack_source(col, p, context) -> None:
    rows.draw(col, p, ("stack_folder", "channel", "voxel_size", "top_down"))


DRAWERS = {"VOLUME": draw_volume_source, "IMAGE": draw_image_source, "STACK": draw_stack_source,
           "FILE": draw_file_source}


def draw_source(col, p, context) -> None:
    DRAWERS.get(p.source, draw_rows)(col, p, context)
