"""The add-on's camera framed on a glyph output, for a picture (``render``) and for the legend
beside it (``legend``): the camera looks along the requested view (flat outputs, an image or a
slice, are seen head-on from the view's side) and stands exactly as far back as the whole output
needs in the horizontal *and* the vertical field of view of the frame, for any aspect: the box
fitted is the glyph points' box grown by the largest glyph (Size x the glyph mesh's radius x the
largest Scale-by-Value factor), with the source volume's box (``BOX_PROP``, written by the
scatter; on a slice, its shadow on the slice plane). The frame's tangents come from
``Camera.view_frame`` after the resolution is set, so the sensor fit and pixel aspect are
Blender's own.
"""
import bpy
import numpy as np
from mathutils import Matrix, Vector

from ...core.errors import PTreeError
from ..draw import nodes

CAMERA = "PTree Camera"
SUN = "PTree Sun"
BOX_PROP = "ptree_source_box"      # on an output: its source's box, 8 world corners (24 floats)
MARGIN = 0.04                      # of the frame's width / height, kept free on each side

VIEWS = {"ISO": (1.0, -1.2, 0.8), "FRONT": (0.0, -1.0, 0.0), "BACK": (0.0, 1.0, 0.0),
         "SIDE": (1.0, 0.0, 0.0), "LEFT": (-1.0, 0.0, 0.0), "TOP": (0.0, 0.0, 1.0)}


class RenderError(PTreeError):
    """The picture could not be made (nothing to frame, or the file could not be written)."""


# ---------------------------------------------------------------------------- what is framed
def source_box(shape, index_to_world) -> list:
    """The 8 world corners (flattened, 24 floats) of a grid of index ``shape`` (1 to 3 axes,
    index cells [0, n]) placed by the 4x4 ``index_to_world``, for ``BOX_PROP``."""
    M = np.asarray(index_to_world, dtype=np.float64)
    n = [float(s) for s in shape] + [0.0] * (3 - len(shape))
    corners = np.array([[x, y, z, 1.0] for x in (0.0, n[0]) for y in (0.0, n[1])
                        for z in (0.0, n[2])])
    return [float(c) for c in (corners @ M.T)[:, :3].ravel()]


def _points(obj) -> np.ndarray:
    n = len(obj.data.vertices)
    if n == 0:
        raise RenderError(f"{obj.name} has no glyphs to frame")
    co = np.empty(3 * n, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def _glyph_modifier(obj):
    return next((m for m in obj.modifiers if m.type == "NODES" and m.node_group is not None
                 and nodes.VERSION_PROP in m.node_group), None)


def _attribute(mesh, name):
    a = mesh.attributes.get(name)
    if a is None or a.domain != 'POINT' or a.data_type != 'FLOAT':
        return None
    out = np.empty(len(mesh.vertices), np.float32)
    a.data.foreach_get("value", out)
    return out.astype(np.float64)


def _radius(glyph) -> float:
    """The largest distance of the glyph's geometry from its own origin."""
    if glyph.type == 'MESH' and len(glyph.data.vertices):
        co = np.empty(3 * len(glyph.data.vertices), np.float32)
        glyph.data.vertices.foreach_get("co", co)
        return float(np.linalg.norm(co.reshape(-1, 3), axis=1).max())
    return max(Vector(c).length for c in glyph.bound_box)


def glyph_reach(obj) -> float:
    """How far (object space) any glyph's geometry reaches from its point: the modifier's Size
    x the largest |Scale-by-Value factor| (the node group's ``mix(1, scale / max, f)``) x the
    glyph's radius (its bounding box in its own space: Object Info reads it untransformed).
    0 for an object without the glyph modifier."""
    mod = _glyph_modifier(obj)
    if mod is None:
        return 0.0
    try:
        size = float(nodes.get_modifier_input(mod, "Size"))
        glyph = nodes.get_modifier_input(mod, "Glyph")
        f = float(nodes.get_modifier_input(mod, "Scale by Value"))
    except (KeyError, PTreeError):
        return 0.0
    if glyph is None:
        return 0.0
    radius = _radius(glyph)
    factor = 1.0
    scale = _attribute(obj.data, nodes.SCALE_ATTR)
    if scale is not None and scale.size:
        top = float(scale.max())
        ratio = scale / top if top != 0.0 else np.zeros_like(scale)   # Math divide: 0 by 0
        factor = float(np.abs((1.0 - f) + f * ratio).max())
    return abs(size) * factor * radius


def framing(obj):
    """(world points to keep in the frame, the normal of a flat output or None).

    The points: the 8 corners of the output's box in its own space grown by ``glyph_reach``,
    placed in the world, and the source's box (``BOX_PROP``) where the scatter recorded it."""
    co = _points(obj)
    mw = np.array(obj.matrix_world)
    world = co @ mw[:3, :3].T + mw[:3, 3]
    normal = _flat_normal(world)
    reach = glyph_reach(obj)
    lo, hi = co.min(axis=0) - reach, co.max(axis=0) + reach
    box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                    for z in (lo[2], hi[2])])
    pts = [box @ mw[:3, :3].T + mw[:3, 3]]
    src = obj.get(BOX_PROP)
    if src is not None and len(src) % 3 == 0 and len(src) > 0:
        s = np.asarray(list(src), dtype=np.float64).reshape(-1, 3)
        if np.isfinite(s).all():
            if normal is not None:     # a slice: the volume's shadow on its plane
                p0 = world.mean(axis=0)
                s = s - np.outer((s - p0) @ normal, normal)
            pts.append(s)
    return np.concatenate(pts), normal


def _flat_normal(world: np.ndarray):
    """The normal of the plane the points lie in (to 1e-3 of their spread), else None."""
    if len(world) < 3:
        return None
    d = world - world.mean(axis=0)
    _, sv, vt = np.linalg.svd(d[:: max(1, len(d) // 20000)], full_matrices=False)
    spread = np.abs(d @ vt.T).max(axis=0)
    if spread[0] <= 0.0 or spread[-1] >= 1e-3 * spread[0]:
        return None
    return vt[-1]


# ------------------------------------------------------------------------------ the camera
def look_rotation(forward) -> Matrix:
    """The camera rotation looking along ``forward`` with image up as close to world +Z as the
    view allows (world +Y when looking straight down or up: the camera's rest pose from above)."""
    f = Vector(forward).normalized()
    up = Vector((0.0, 1.0, 0.0)) if abs(f.z) > 0.999 else Vector((0.0, 0.0, 1.0))
    right = f.cross(up).normalized()
    up = right.cross(f).normalized()
    return Matrix((right, up, -f)).transposed().to_4x4()


def view_direction(view: str, normal=None) -> Vector:
    """From the camera towards the output: ``view`` (one of VIEWS), or for a flat output its
    normal, taken from the side the view looks from."""
    if view not in VIEWS:
        raise RenderError(f"view must be one of {sorted(VIEWS)}, got {view!r}")
    toward_eye = Vector(VIEWS[view]).normalized()
    if normal is not None:
        n = Vector(normal).normalized()
        side = n.dot(toward_eye)
        if abs(side) < 1e-6:
            side = n.dot(Vector(VIEWS["ISO"]).normalized())
        toward_eye = n if side >= 0 else -n
    return -toward_eye


def frame_tangents(cam, scene):
    """tan of the half field of view across (x) and up (y) the frame of ``scene``'s render."""
    corners = cam.data.view_frame(scene=scene)
    z = abs(corners[0].z)
    return (max(abs(c.x) for c in corners) / z, max(abs(c.y) for c in corners) / z)


def fit(points, rotation: Matrix, tangents, window=((-1.0, 1.0), (-1.0, 1.0))):
    """The eye position (world) for the camera ``rotation`` whose frustum holds every point,
    as close as that allows. ``window``: the part of the frame they must lie in, per axis, in
    [-1, 1] frame coordinates. Per axis, the points need the distance
    (max(x - s_hi z) - min(x - s_lo z)) / (s_hi - s_lo) (s = tangent x window bound, z the depth
    offset); the eye takes the larger and is shifted sideways to centre them in the window."""
    P = np.asarray(points, dtype=np.float64)
    R = np.array(rotation.to_3x3())
    right, up, forward = R[:, 0], R[:, 1], -R[:, 2]
    c = (P.min(axis=0) + P.max(axis=0)) / 2
    q = P - c
    z = q @ forward
    d = float((-z).max())
    size = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    d += max(size, 1e-6) * 1e-3          # never a point on the eye
    shift = []
    for axis, t, (w_lo, w_hi) in ((right, tangents[0], window[0]), (up, tangents[1], window[1])):
        x = q @ axis
        s_lo, s_hi = t * w_lo, t * w_hi
        d = max(d, float(((x - s_hi * z).max() - (x - s_lo * z).min()) / (s_hi - s_lo)))
    for axis, t, (w_lo, w_hi) in ((right, tangents[0], window[0]), (up, tangents[1], window[1])):
        x = q @ axis
        s_lo, s_hi = t * w_lo, t * w_hi
        lo = float((x - s_hi * z).max()) - s_hi * d
        hi = float((x - s_lo * z).min()) - s_lo * d
        shift.append((lo + hi) / 2)
    eye = c - forward * d + right * shift[0] + up * shift[1]
    depth = z + d
    return Vector(eye), float(depth.min()), float(depth.max())


def _camera(scene):
    cam = bpy.data.objects.get(CAMERA)
    if cam is None or cam.type != 'CAMERA':
        cam = bpy.data.objects.new(CAMERA, bpy.data.cameras.new(CAMERA))
        scene.collection.objects.link(cam)
    elif cam.name not in scene.objects:
        scene.collection.objects.link(cam)
    return cam


def ensure_camera(scene, points, view="ISO", normal=None, lens=50.0, margin=MARGIN,
                  reserve_right=0.0):
    """The add-on's camera, looking along ``view`` (or head-on at a flat output of ``normal``)
    and framing every one of ``points`` (world) inside the render frame of ``scene`` (set the
    resolution first), ``margin`` of the frame free on each side and ``reserve_right`` of its
    width kept for a legend."""
    cam = _camera(scene)
    cam.data.type = 'PERSP'
    cam.data.lens = lens
    cam.data.shift_x = cam.data.shift_y = 0.0
    rot = look_rotation(view_direction(view, normal))
    window = ((-1.0 + 2 * margin, 1.0 - 2 * margin - 2 * reserve_right),
              (-1.0 + 2 * margin, 1.0 - 2 * margin))
    if window[0][1] - window[0][0] < 0.1:
        raise RenderError("the frame is too narrow for the picture beside the legend")
    eye, near, far = fit(points, rot, frame_tangents(cam, scene), window)
    cam.matrix_world = Matrix.Translation(eye) @ rot
    cam.data.clip_start = max(near * 0.5, far * 1e-5)
    cam.data.clip_end = far * 1.5 + cam.data.clip_start
    scene.camera = cam
    return cam


def frame(context, obj, view="ISO", reserve_right=0.0):
    """Frame ``obj`` with the add-on's camera for the scene's current resolution."""
    points, normal = framing(obj)
    return ensure_camera(context.scene, points, view=view, normal=normal,
                         reserve_right=reserve_right)
