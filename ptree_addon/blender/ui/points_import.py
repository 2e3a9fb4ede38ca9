"""A farm's points file (``--points out/glyphs_####.npz``) loaded as a glyph object: the points
mesh with every attribute the file holds (value, pdf, scale, direction, velocity, ptree_id) and
the glyph modifier set as the file's settings say (glyph, its size, align axis).

    File > Import > PTree glyph points (.npz)
    bpy.ops.ptree.load_points(filepath="out/glyphs_0007.npz")
    ptree_addon.blender.ui.points_import.load_points(bpy.context, "out/glyphs_0007.npz")

The object is the user's (not a source's output): re-scattering never replaces it.
"""
import os

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ImportHelper

from ...sampling import pipeline
from ...core.errors import PTreeError
from ...io import points as points_io
from ..draw import glyphs, material, nodes, output

FILE_PROP = "ptree_points_file"
FRAME_PROP = "ptree_frame"


def load_points(context, path: str, name: str = None) -> bpy.types.Object:
    """A new object in the active collection holding the points of ``path``; a PointsError
    (nothing added) when the file is not a readable points file."""
    path = os.path.abspath(bpy.path.abspath(path))
    data = points_io.read(path)
    values = points_io.settings_of(data).get("values", {})
    sc = pipeline.Scatter(positions=data["positions"], value=data["value"], pdf=data["pdf"],
                          direction=data["direction"], scale=data["scale"],
                          meta={"velocity": data["velocity"]})
    name = name or os.path.splitext(os.path.basename(path))[0]
    mesh = output.build_mesh(name, sc)
    obj = bpy.data.objects.new(name, mesh)
    try:
        kind = values.get("glyph", "ARROW")
        glyph = bpy.data.objects.get(values.get("glyph_object") or "") if kind == "OBJECT" \
            else None
        if glyph is None:
            glyph = glyphs.ensure_glyph(kind if kind in glyphs.GLYPHS else "ARROW")
        nodes.attach_modifier(obj, glyph=glyph, material=material.ensure_material(),
                              size=float(data["glyph_size"]),
                              scale_by_value=float(values.get("scale_by_value", 1.0)),
                              align_axis=values.get("align_axis", "Z"))
        obj[FILE_PROP] = path
        obj[FRAME_PROP] = int(data["frame"])
        (context.collection or context.scene.collection).objects.link(obj)
    except BaseException:
        bpy.data.objects.remove(obj)
        bpy.data.meshes.remove(mesh)
        raise
    return obj


class PTREE_OT_load_points(bpy.types.Operator, ImportHelper):
    """Load a points file written by the batch's --points (.npz) as a glyph object"""
    bl_idname = "ptree.load_points"
    bl_label = "Load glyph points"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".npz"
    filter_glob: StringProperty(default="*.npz", options={'HIDDEN'})

    def execute(self, context):
        try:
            obj = load_points(context, self.filepath)
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({'INFO'}, f"{obj.name}: {len(obj.data.vertices)} glyphs of frame "
                              f"{obj[FRAME_PROP]}")
        return {'FINISHED'}


def _menu(self, context):
    self.layout.operator(PTREE_OT_load_points.bl_idname, text="PTree glyph points (.npz)")


def register():
    bpy.utils.register_class(PTREE_OT_load_points)
    bpy.types.TOPBAR_MT_file_import.append(_menu)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(_menu)
    bpy.utils.unregister_class(PTREE_OT_load_points)
