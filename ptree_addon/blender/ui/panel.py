"""View3D > Sidebar > Glyphs: the Scatter glyphs panel and its sub-panels (the Source rows:
``source_panels``; rows drawn where the table says they apply: ``rows``)."""
import bpy

from ...fields import modes
from ...io import memory
from ...settings import table
from ..service import figures
from . import rows, source_panels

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
        source_panels.draw_source(col, p, context)

        col = layout.column()
        col.prop(p, "importance")
        rows.draw(col, p, modes.get(p.importance).params)
        rows.draw(col, p, ("count", "seed", "pattern", "relax", "order", "animate"))

        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("ptree.scatter_glyphs", icon='OUTLINER_OB_POINTCLOUD')
        row.operator("ptree.clear_glyphs", text="", icon='TRASH')
        if p.animate and table.applies(table.BY_NAME["animate"], rows.Values(p)):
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
        rows.draw(col, p, ("glyph", "glyph_object"))
        col.prop(p, "glyph_size_auto")
        sub = col.row()
        sub.active = not p.glyph_size_auto     # still editable: a typed size turns Auto off
        sub.prop(p, "glyph_size")
        col.prop(p, "orient")
        if p.orient == "VECTOR" and not table.BY_NAME["vector_grid"].for_source(p.source):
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
        return table.kinds.get(context.scene.ptree.source).dims == 3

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
        return table.kinds.get(context.scene.ptree.source).dims == 3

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
                ("Expected error", "-" if p.stat_est_tv < 0 else f"{p.stat_est_tv:.3g}"),
                ("Peak memory", "-" if p.stat_peak_mib < 0 else
                 f"{memory.size_text(p.stat_peak_mib * 2**20)} of "
                 f"{memory.size_text(p.stat_budget_mib * 2**20)}"))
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
