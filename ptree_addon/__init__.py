"""ptree_addon: scatter oriented glyphs through volumes and images by probability-tree sampling.

Importing this package (or ``ptree_addon.core``) never imports bpy: the Blender side is loaded
inside ``register()`` only, so the core runs in any CPython with numpy.
"""

def register():
    from . import blender  # noqa: F401  (bpy-only layer; arrives with the add-on issue)
    blender.register()


def unregister():
    from . import blender
    blender.unregister()
