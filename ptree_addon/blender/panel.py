"""View3D > Sidebar > Glyphs: the Scatter glyphs panel."""
import bpy

from . import sources


class PTREE_PT_scatter_glyphs(bpy.types.Panel):
    bl_label = "Scatter glyphs"
    bl_idname = "PTREE_PT_scatter_glyphs"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Glyphs"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        p = context.scene.ptree

        col = layout.column()
        col.prop(p, "source")
        if p.source == "VOLUME":
            obj = sources.source_object(context)
            if obj is not None and obj.type == 'VOLUME':
                col.label(text=obj.name, icon='VOLUME_DATA')
                col.prop_search(p, "grid", obj.data, "grids")
                if p.orient == "VECTOR":
                    col.prop_search(p, "vector_grid", obj.data, "grids")
            else:
                col.label(text="Select a volume object", icon='INFO')
                col.prop(p, "grid")
        elif p.source == "IMAGE":
            col.template_ID(p, "image", open="image.open")
            col.prop(p, "channel")
            row = col.row(heading="Use")
            row.prop(p, "use_alpha")
            row.prop(p, "invert")
            col.prop(p, "image_plane")
            if p.image_plane == "UV":
                col.prop(p, "image_object")
        else:
            col.prop(p, "stack_folder")
            col.prop(p, "channel")
            col.prop(p, "voxel_size")

        col = layout.column(heading="Importance")
        col.prop(p, "importance", text="Importance")
        if p.importance == "ISOSURFACE":
            col.prop(p, "iso_value")
            col.prop(p, "iso_width")
        col.prop(p, "negatives")
        col.prop(p, "gamma")
        row = col.row(heading="Clamp")
        row.prop(p, "use_clamp", text="")
        sub = row.row(align=True)
        sub.active = p.use_clamp
        sub.prop(p, "clamp_low", text="")
        sub.prop(p, "clamp_high", text="")
        col.prop(p, "tolerance")
        col.prop(p, "downsample")

        col = layout.column()
        col.prop(p, "count")
        col.prop(p, "seed")
        col.prop(p, "pattern")

        col = layout.column()
        col.prop(p, "glyph")
        if p.glyph == "OBJECT":
            col.prop(p, "glyph_object")
        col.prop(p, "glyph_size")
        col.prop(p, "orient")
        if p.orient != "NONE":
            col.prop(p, "align_axis")
        col.prop(p, "scale_by")
        col.prop(p, "scale_by_value")

        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("ptree.scatter_glyphs", icon='OUTLINER_OB_POINTCLOUD')
        row.operator("ptree.clear_glyphs", text="", icon='TRASH')

        if p.source != "IMAGE":
            box = layout.box()
            box.label(text="Slice by unification", icon='MOD_EDGESPLIT')
            bcol = box.column()
            bcol.prop(p, "slice_axis", expand=False)
            bcol.prop(p, "slice_position", slider=True)
            bcol.prop(p, "slab", slider=True)
            bcol.prop(p, "slice_live")
            op = bcol.operator("ptree.glyph_slice", icon='MESH_PLANE')
            op.slice_axis = p.slice_axis
            op.slice_position = p.slice_position
            op.slab = p.slab

        if p.stat_count:
            box = layout.box()
            box.label(text=f"Last: {p.stat_source}", icon='INFO')
            grid = box.grid_flow(columns=2, even_columns=True)
            grid.label(text="Glyphs")
            grid.label(text=f"{p.stat_count:,}")
            grid.label(text="Leaves")
            grid.label(text=f"{p.stat_leaves:,}")
            grid.label(text="Tree")
            grid.label(text=f"{p.stat_kib / 1024:.2f} MiB")
            grid.label(text="Tree error")
            grid.label(text=f"{p.stat_error:.3g}")
            grid.label(text="Build")
            grid.label(text="cached" if p.stat_cached else f"{p.stat_build_ms:.0f} ms")
            grid.label(text="Sampling")
            grid.label(text=f"{p.stat_sample_ms:.0f} ms")


classes = (PTREE_PT_scatter_glyphs,)


def register():
    for c in classes:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
