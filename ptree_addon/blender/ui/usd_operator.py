"""File > Export > PTree glyphs (USD): the scene's glyph outputs as USD point instancers.

    bpy.ops.ptree.export_usd(filepath="glyphs.usdc")

Refused in the status bar, before any work and with nothing written, where the path cannot
take it (not .usd/.usda/.usdc, a folder, a device, an unwritable folder), where this Blender has
no ``pxr`` (Debian's builds), and where the scene has no glyph output. The scene is not changed.
"""
import os

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from ...core.errors import PTreeError
from ...io import failures
from ..time import usd_export


class PTREE_OT_export_usd(bpy.types.Operator, ExportHelper):
    """Export the scene's glyph outputs as USD point instancers (one per output, the glyph as
    its prototype; an animation as time samples)"""
    bl_idname = "ptree.export_usd"
    bl_label = "Export glyphs (USD)"
    bl_options = {'REGISTER'}          # writes a file; the scene is left as it is: no undo step

    filename_ext = ".usdc"
    check_extension = None             # .usd, .usda and .usdc are all taken as typed
    filter_glob: StringProperty(default="*.usd;*.usda;*.usdc", options={'HIDDEN'})

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("No scene to export")
            return False
        return True

    def execute(self, context):
        try:
            figures = usd_export.export(context, self.filepath)
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except failures.EXPECTED as e:
            self.report({'ERROR'}, failures.failure_text(e, "exporting USD"))
            return {'CANCELLED'}
        glyphs = sum(max(g, default=0) for g in figures["glyphs"].values())
        samples = max(figures["samples"].values(), default=0)
        msg = (f"{os.path.basename(figures['path'])}: {figures['instancers']} point "
               f"instancer(s), {glyphs} glyphs" + (f", {samples} time samples" if samples else "")
               + f", {figures['size']}")
        bad = {o: sorted(f) for o, f in figures["failed"].items()}
        if bad:
            self.report({'WARNING'}, msg + "; frames with no glyphs: " + "; ".join(
                f"{o} {frames_text(fs)}" for o, fs in bad.items()))
        else:
            self.report({'INFO'}, msg)
        return {'FINISHED'}


def frames_text(frames) -> str:
    """Sorted whole frames as runs: [1, 2, 3, 7] -> '1-3, 7'."""
    runs = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs)


def _menu(self, context):
    self.layout.operator(PTREE_OT_export_usd.bl_idname, text="PTree glyphs (.usd)")


def register():
    bpy.utils.register_class(PTREE_OT_export_usd)
    bpy.types.TOPBAR_MT_file_export.append(_menu)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(_menu)
    bpy.utils.unregister_class(PTREE_OT_export_usd)
