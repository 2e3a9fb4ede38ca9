"""View3D > Sidebar > Glyphs: the Scatter glyphs panel and its sub-panels."""
import os

import bpy

from ...io import memory
from ...core.errors import PTreeError
from ...io import vdb as vdb_io
from ..service import figures
from ..read import fluid_domain, sources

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


def draw_file_source(col, p) -> None:
    """The File source: its path, the format read from its content, the voxel grid, units and
    axes, and the unit scale."""
    from ...io import formats
    col.prop(p, "file_path")
    if p.file_path:
        info, error = file_info(os.path.normpath(bpy.path.abspath(p.file_path)))
        if info is None:
            lines(col, error[:300], 'ERROR')
        else:
            col.label(text=formats.describe(info), icon='FILE_VOLUME')
            if info.get("axes"):
                col.label(text="Axes: " + info["axes"])
            for note in info.get("notes", [])[:3]:
                lines(col, note[:300], 'INFO')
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
        for line in wrapped([f"{n} ({k.lower()})" for n, k in grids], "Grids: "):
            col.label(text=line)
    if p.orient == "VECTOR":
        col.prop(p, "vector_grid")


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

class _Sidebar:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Glyphs"

    def split_layout(self):
        """The layout with labels on the left, values on the right, no animation dots."""
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        return layout


class PTREE_PT_scatter_glyphs(_Sidebar, bpy.types.Panel):
    bl_label = "Scatter glyphs"
    bl_idname = "PTREE_PT_scatter_glyphs"

    def draw(self, context):
        layout = self.split_layout()
        p = context.scene.ptree

        col = layout.column()
        col.prop(p, "source")
        if p.source == "VOLUME":
            draw_volume_source(col, p, context)
        elif p.source == "IMAGE":
            col.template_ID(p, "image", open="image.open")
            col.prop(p, "channel")
            row = col.row(heading="Use")
            row.prop(p, "use_alpha")
            row.prop(p, "invert")
            col.prop(p, "image_plane")
            if p.image_plane == "UV":
                col.prop(p, "image_object")
        elif p.source == "STACK":
            col.prop(p, "stack_folder")
            col.prop(p, "channel")
            col.prop(p, "voxel_size")
            col.prop(p, "top_down")
        else:
            draw_file_source(col, p)

        col = layout.column()
        col.prop(p, "importance")
        if p.importance == "ISOSURFACE":
            col.prop(p, "iso_value")
            col.prop(p, "iso_width")
        elif p.importance == "CONTOUR":
            col.prop(p, "contour_sigma")
        col.prop(p, "count")
        col.prop(p, "seed")
        col.prop(p, "pattern")
        col.prop(p, "relax")
        col.prop(p, "order")
        if p.source in ("VOLUME", "FILE"):
            col.prop(p, "animate")

        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("ptree.scatter_glyphs", icon='OUTLINER_OB_POINTCLOUD')
        row.operator("ptree.clear_glyphs", text="", icon='TRASH')
        if p.source in ("VOLUME", "FILE") and p.animate:
            layout.operator("ptree.bake_glyph_animation", icon='REC')


class PTREE_PT_importance(_Sidebar, bpy.types.Panel):
    bl_label = "Importance"
    bl_parent_id = "PTREE_PT_scatter_glyphs"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.split_layout()
        p = context.scene.ptree
        col = layout.column()
        col.prop(p, "negatives")
        col.prop(p, "gamma")
        col.prop(p, "use_clamp")
        sub = col.column(align=True)
        sub.active = p.use_clamp
        sub.prop(p, "clamp_low")
        sub.prop(p, "clamp_high")
        col.separator()
        col.prop(p, "tolerance")
        col.prop(p, "downsample")
        col.prop(p, "budget")
        if p.budget == 0:
            col.label(text=f"Automatic: {memory.describe(0).split(' (')[0]}")


class PTREE_PT_glyph(_Sidebar, bpy.types.Panel):
    bl_label = "Glyph"
    bl_parent_id = "PTREE_PT_scatter_glyphs"

    def draw(self, context):
        layout = self.split_layout()
        p = context.scene.ptree
        col = layout.column()
        col.prop(p, "glyph")
        if p.glyph == "OBJECT":
            col.prop(p, "glyph_object")
        col.prop(p, "glyph_size_auto")
        sub = col.row()
        sub.active = not p.glyph_size_auto     # still editable: a typed size turns Auto off
        sub.prop(p, "glyph_size")
        col.prop(p, "orient")
        if p.orient == "VECTOR" and p.source != "VOLUME":
            col.label(text="Vector grids come with volumes", icon='ERROR')
        if p.orient != "NONE":
            col.prop(p, "align_axis")
        col.prop(p, "scale_by")
        col.prop(p, "scale_by_value")
        col.prop(p, "glyph_material")
        layout.operator("ptree.add_legend", icon='COLOR')


class PTREE_PT_slice(_Sidebar, bpy.types.Panel):
    bl_label = "Slice by unification"
    bl_parent_id = "PTREE_PT_scatter_glyphs"

    @classmethod
    def poll(cls, context):
        return context.scene.ptree.source != "IMAGE"

    def draw(self, context):
        layout = self.split_layout()
        p = context.scene.ptree
        col = layout.column()
        col.prop(p, "plane_object")
        sub = col.column()
        sub.active = p.plane_object is None       # a plane object sets the plane itself
        sub.prop(p, "slice_axis")
        sub.prop(p, "slice_position", slider=True)
        col.prop(p, "slab", slider=True)
        col.prop(p, "slice_live")
        op = col.operator("ptree.glyph_slice", icon='MESH_PLANE')
        op.slice_axis = p.slice_axis
        op.slice_position = p.slice_position
        op.slab = p.slab
        op.plane_object = p.plane_object.name if p.plane_object is not None else ""


class PTREE_PT_region(_Sidebar, bpy.types.Panel):
    bl_label = "Region"
    bl_parent_id = "PTREE_PT_scatter_glyphs"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context):
        return context.scene.ptree.source != "IMAGE"

    def draw(self, context):
        layout = self.split_layout()
        p = context.scene.ptree
        col = layout.column()
        col.prop(p, "region")
        if p.region == "OBJECT":
            col.prop(p, "region_object")
        elif p.region == "CAMERA":
            if context.scene.camera is None:
                col.label(text="The scene has no active camera", icon='ERROR')
            col.prop(p, "region_near")
            col.prop(p, "region_far")
        if p.region != "VOLUME":
            col.label(text="For Scatter glyphs: a slice is not restricted", icon='INFO')


class PTREE_PT_figures(_Sidebar, bpy.types.Panel):
    bl_label = "Last scatter"
    bl_parent_id = "PTREE_PT_scatter_glyphs"

    @classmethod
    def poll(cls, context):
        return context.scene.ptree.stat_count > 0

    def draw(self, context):
        p = context.scene.ptree
        layout = self.layout
        layout.label(text=p.stat_source, icon='INFO')
        grid = layout.grid_flow(row_major=True, columns=2, even_columns=True, align=True)
        rows = (("Glyphs", f"{p.stat_count:,}"), ("Leaves", f"{p.stat_leaves:,}"),
                ("Tree", f"{p.stat_kib / 1024:.2f} MiB"), ("Tree error", f"{p.stat_error:.3g}"),
                ("Build", "cached" if p.stat_cached else f"{p.stat_build_ms:.0f} ms"),
                ("Sampling", f"{p.stat_sample_ms:.1f} ms"),
                ("Expected error", "-" if p.stat_est_tv < 0 else f"{p.stat_est_tv:.3g}"))
        if p.stat_clipped_voxels > 0:
            rows += (("Negatives clipped", f"{p.stat_clipped_voxels:,} voxels "
                      f"({figures.percent(p.stat_clipped_fraction)}), "
                      f"{figures.percent(p.stat_clipped_mass)} of mass"),)
        for name, value in rows:
            grid.label(text=name)
            grid.label(text=value)
        if p.stat_est_tv >= 0:
            layout.label(text="Expected error: total variation at 8^3 bins, from the measured "
                         "convergence (docs/error_vs_time.md)")
        if p.stat_relaxed:
            layout.label(text="Relaxed: glyphs follow the density approximately; ptree_pdf is "
                         "the density they targeted", icon='INFO')
        if p.stat_clipped_voxels > 0:
            layout.label(text="Negatives: Absolute, or Importance: Contour level, keeps them",
                         icon='INFO')


classes = (PTREE_PT_scatter_glyphs, PTREE_PT_importance, PTREE_PT_glyph, PTREE_PT_slice,
           PTREE_PT_region, PTREE_PT_figures)

# Blender's own idiom: register in order, unregister in reverse
register, unregister = bpy.utils.register_classes_factory(classes)
