"""The Blender layer: reading Blender data (``read/``), the datablocks the add-on writes
(``draw/``), the scatter service, pictures and legends (``service/``), animation and slices that
follow their planes (``time/``), and the panel, operators and properties (``ui/``). Only this
package and the application layer (``app/``) import bpy."""
from .time import animation
from .time import follow              # slices that follow their plane objects
from .ui import legend_operator, operators, panel, points_import, props, usd_operator

# registered in this order (props first: the operators and the panel read them)
_modules = (props, operators, legend_operator, panel, animation, follow, points_import,
            usd_operator)


def register():
    for m in _modules:
        m.register()


def unregister():
    from ..sampling import pipeline
    pipeline.CACHE.clear()
    for m in reversed(_modules):
        m.unregister()
