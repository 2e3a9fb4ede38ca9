"""A picture of a glyph output (batch ``--render``): the add-on's camera framed on it
(``framing``), Workbench or Cycles, and optionally a colour legend drawn beside it
(``legend``, ``legend_picture``)."""
import bpy

from ..draw import output
from ..read import fluid_domain
from .framing import SUN, RenderError, frame


# ------------------------------------------------------------------------------ the picture
def _sun(scene):
    sun = bpy.data.objects.get(SUN)
    if sun is None or sun.type != 'LIGHT':
        sun = bpy.data.objects.new(SUN, bpy.data.lights.new(SUN, 'SUN'))
        sun.data.energy = 3.0
        sun.rotation_euler = (0.7, 0.2, 0.6)
    if sun.name not in scene.objects:
        scene.collection.objects.link(sun)
    return sun


def workbench(context, obj, path, resolution=(960, 720), engine="WORKBENCH", samples=24,
              view="ISO", legend=False):
    """Render ``obj`` to ``path`` (PNG) with Workbench (the material's viewport colour) or
    Cycles (glyphs coloured by value through the material). Volume objects are left out of
    the picture so the glyphs show (but for a File source's Add volume object); the scene keeps its own settings otherwise. ``legend``
    (Cycles only: Workbench draws every glyph in one colour) draws the colour map, its value
    range and the grid's name in a column at the right of the picture."""
    from . import legend as _legend, legend_picture
    scene = context.scene
    r = scene.render
    r.resolution_x, r.resolution_y = resolution
    r.resolution_percentage = 100
    spec = None
    reserve = 0.0
    if legend:
        if engine != "CYCLES":
            raise RenderError(_legend.WORKBENCH_REFUSAL)
        spec = _legend.spec(obj)
        reserve = legend_picture.column_width(spec, resolution) / float(resolution[0])
    frame(context, obj, view=view, reserve_right=reserve)
    if engine == "CYCLES":
        r.engine = 'CYCLES'
        scene.cycles.samples = samples
        scene.cycles.use_denoising = False
        scene.cycles.device = 'CPU'
        _sun(scene)
    else:
        r.engine = 'BLENDER_WORKBENCH'
        shading = scene.display.shading
        shading.light = 'STUDIO'
        shading.color_type = 'MATERIAL'
        shading.show_cavity = False
        scene.display.render_aa = '8'
    r.image_settings.file_format = 'PNG'
    r.film_transparent = False
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    if engine != "CYCLES":
        scene.world.color = (0.92, 0.92, 0.92)     # Workbench: glyphs on a light ground
    r.filepath = path
    # the source volumes are left out so the glyphs show; the data a File source added on
    # purpose (Add volume) stays, behind them
    hidden = [o for o in scene.objects if fluid_domain.is_volume_source(o)
              and not o.hide_render and not o.get(output.VOLUME_PROP)]
    for o in hidden:
        o.hide_render = True
    try:
        bpy.ops.render.render(write_still=True)
    except RuntimeError as e:
        raise RenderError(f"could not render {path!r}: {e}") from None
    finally:
        for o in hidden:
            o.hide_render = False
    if spec is not None:
        legend_picture.composite(path, scene, spec)
    return path
