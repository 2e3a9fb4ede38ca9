"""A Workbench picture of a glyph output, with a camera framed on it (batch ``--render``)."""
import math

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..core.errors import PTreeError

CAMERA = "PTree Camera"
SUN = "PTree Sun"


class RenderError(PTreeError):
    """The picture could not be made (nothing to frame, or the file could not be written)."""


def frame_points(obj):
    """Centre and radius of the points an output object holds (world space)."""
    n = len(obj.data.vertices)
    if n == 0:
        raise RenderError(f"{obj.name} has no glyphs to frame")
    co = np.empty(3 * n, np.float32)
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3).astype(np.float64)
    mw = np.array(obj.matrix_world)
    co = co @ mw[:3, :3].T + mw[:3, 3]
    lo, hi = co.min(axis=0), co.max(axis=0)
    return (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-6), hi - lo


VIEWS = {"ISO": (1.0, -1.2, 0.8), "FRONT": (0.0, -1.0, 0.0), "BACK": (0.0, 1.0, 0.0),
         "SIDE": (1.0, 0.0, 0.0), "LEFT": (-1.0, 0.0, 0.0), "TOP": (0.0, 0.0, 1.0)}


def ensure_camera(scene, center, radius, extent, lens=50.0, view="ISO"):
    """A camera that sees a sphere of ``radius`` about ``center`` from ``view``; flat outputs
    (an image, a slice) are seen head-on."""
    cam = bpy.data.objects.get(CAMERA)
    if cam is None or cam.type != 'CAMERA':
        cam = bpy.data.objects.new(CAMERA, bpy.data.cameras.new(CAMERA))
        scene.collection.objects.link(cam)
    elif cam.name not in scene.objects:
        scene.collection.objects.link(cam)
    cam.data.lens = lens
    half_fov = math.atan(cam.data.sensor_width / (2 * lens))
    r = radius * 1.1
    dist = r / math.sin(half_fov)
    flat = int(np.argmin(extent)) if extent.min() < 1e-3 * max(extent.max(), 1e-12) else None
    if flat is not None:
        direction = Vector([1.0 if i == flat else 0.0 for i in range(3)])
        dist = r / math.tan(half_fov)
    else:
        if view not in VIEWS:
            raise RenderError(f"view must be one of {sorted(VIEWS)}, got {view!r}")
        direction = Vector(VIEWS[view]).normalized()
        if view == "TOP":
            flat = 2      # the rest pose below looks straight down
    eye = Vector(center) + direction * dist
    if flat == 2:      # looking straight down: the camera's rest pose, image up = world +Y
        rot = Matrix.Identity(4)
    else:              # image up as close to world +Z as the view allows
        rot = (Vector(center) - eye).to_track_quat('-Z', 'Y').to_matrix().to_4x4()
    cam.matrix_world = Matrix.Translation(eye) @ rot
    cam.data.clip_end = dist + 4 * r
    cam.data.clip_start = max(dist - 4 * r, dist * 1e-3)
    scene.camera = cam
    return cam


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
              view="ISO"):
    """Render ``obj`` to ``path`` (PNG) with Workbench (the material's viewport colour) or
    Cycles (glyphs coloured by value through the material). Volume objects are left out of
    the picture so the glyphs show; the scene keeps its own settings otherwise."""
    scene = context.scene
    center, radius, extent = frame_points(obj)
    ensure_camera(scene, center, radius, extent, view=view)
    r = scene.render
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
    r.resolution_x, r.resolution_y = resolution
    r.resolution_percentage = 100
    r.image_settings.file_format = 'PNG'
    r.film_transparent = False
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    if engine != "CYCLES":
        scene.world.color = (0.92, 0.92, 0.92)     # Workbench: glyphs on a light ground
    r.filepath = path
    hidden = [o for o in scene.objects if o.type == 'VOLUME' and not o.hide_render]
    for o in hidden:
        o.hide_render = True
    try:
        bpy.ops.render.render(write_still=True)
    except RuntimeError as e:
        raise RenderError(f"could not render {path!r}: {e}") from None
    finally:
        for o in hidden:
            o.hide_render = False
    return path
