"""Add colour legend (``ptree.add_legend``): the legend of the active glyph output, else of the
current source's (``service.legend`` draws it)."""
import bpy

from ...core.errors import PTreeError
from ..draw import output
from ..read import sources
from ..service import scatter
from ..service.legend import LegendError, add, spec


def find_output(context):
    """The output a legend describes: the active object if it is one, else the current
    source's scatter (or slice)."""
    active = context.view_layer.objects.active if context.view_layer else None
    if active is not None and active.get("ptree_output"):
        return active
    try:
        src = sources.resolve(context, scatter.checked(scatter.scene_values(context.scene)))
    except PTreeError:
        src = None
    found = output.find_outputs(src.ident) if src is not None else []
    found.sort(key=lambda o: o.get("ptree_output") != "SCATTER")
    if not found:
        raise LegendError("no glyph output to describe: scatter glyphs first (or make an "
                          "output the active object)")
    return found[0]


# ------------------------------------------------------------------------------ operator
class PTREE_OT_add_legend(bpy.types.Operator):
    """Add a colour legend of the glyph output (the active output, else the current source's):
    the colour map glyphs get by value, its value range and the grid's name; at the right of the
    camera's frame, or beside the glyphs when there is no camera. Adding it again replaces the
    add-on's previous legend only. The colours show in Material Preview and Rendered view"""
    bl_idname = "ptree.add_legend"
    bl_label = "Add colour legend"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "ptree")

    def execute(self, context):
        try:
            obj = find_output(context)
            bar = add(context, obj)
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        s = spec(obj)
        where = f"on camera {bar.parent.name}" if bar.parent is not None else "beside the glyphs"
        self.report({'INFO'}, f"legend of {obj.name} ({s.name}: {s.bottom} .. {s.top}) {where}")
        return {'FINISHED'}


classes = (PTREE_OT_add_legend,)

# Blender's own idiom: register in order, unregister in reverse
register, unregister = bpy.utils.register_classes_factory(classes)
