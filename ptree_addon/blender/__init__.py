"""The Blender layer: settings, operators, the Scatter glyphs panel, and the scene output
(points mesh + shared glyph node group). Only this package and ``batch`` import bpy at the top."""
from . import animation, legend, operators, panel, props
from . import follow              # slices that follow their plane objects

_modules = (props, operators, legend, panel, animation)
_modules += (follow,)
from . import points_import       # a farm's --points files loaded as glyph objects
_modules += (points_import,)


def register():
    for m in _modules:
        m.register()


def unregister():
    from .. import pipeline
    pipeline.CACHE.clear()
    for m in reversed(_modules):
        m.unregister()
