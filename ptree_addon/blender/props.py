"""The scatter settings: one definition, used by the scene's PropertyGroup (the panel) and by the
operators' own properties (the redo panel and ``bpy.ops.ptree.scatter_glyphs(count=...)``)."""
import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty, StringProperty)

from ..core.patterns import PATTERNS
from ..io.image import CHANNELS

SOURCES = [
    ("VOLUME", "Volume", "The active volume object (an OpenVDB grid)"),
    ("IMAGE", "Image", "An image as a 2D importance on a plane"),
    ("STACK", "Slice stack", "A folder of image slices as a 3D volume (CT, microscopy)"),
]
IMPORTANCE_ITEMS = [
    ("VALUE", "Value", "Glyph density follows the grid value"),
    ("ISOSURFACE", "Isosurface", "A Gaussian band about an iso value (paper's Figure 10)"),
    ("GRADIENT", "Gradient magnitude", "Glyph density follows |grad f| (edges and surfaces)"),
]
NEGATIVE_ITEMS = [
    ("CLIP", "Clip", "Negative values have no importance"),
    ("ABS", "Absolute", "Importance is |value| (e.g. signed fields)"),
    ("ERROR", "Error", "Refuse grids with negative values"),
]
PATTERN_ITEMS = [
    ("sobol", "Sobol'", "Scrambled Sobol' points: stratified, fewest clumps"),
    ("jitter", "Jittered", "One random point per equal-volume stratum"),
    ("random", "Random", "Independent uniform points"),
]
assert {p[0] for p in PATTERN_ITEMS} == set(PATTERNS)
ORIENT_ITEMS = [
    ("GRADIENT", "Gradient", "Glyphs point along the grid's gradient (Zucker-Hummel)"),
    ("VECTOR", "Vector grid", "Glyphs point along a vec3 grid (e.g. velocity)"),
    ("NONE", "None", "Glyphs keep their own orientation"),
]
SCALE_ITEMS = [
    ("VALUE", "Value", "Glyph size follows the grid value"),
    ("IMPORTANCE", "Importance", "Glyph size follows the importance"),
    ("MAGNITUDE", "Magnitude", "Glyph size follows the gradient or vector magnitude"),
]
GLYPH_ITEMS = [
    ("ARROW", "Arrow", ""), ("CONE", "Cone", ""), ("ELLIPSOID", "Ellipsoid", ""),
    ("CUBE", "Cube", ""), ("OBJECT", "Object", "A mesh object of your own"),
]
ORDER_ITEMS = [
    ("0", "Voxels", "Constant per voxel: exact to the grid (glyphs show the voxel blocks)"),
    ("1", "Linear", "Tent (linear B-spline) through the voxel centres: no voxel steps"),
    ("2", "Quadratic", "Quadratic B-spline: smoother still"),
]
AXIS_ITEMS = [("X", "X", ""), ("Y", "Y", ""), ("Z", "Z", "")]
CHANNEL_ITEMS = [(c, c.title() if len(c) > 1 else c, "") for c in CHANNELS]
PLANE_ITEMS = [
    ("IMAGE", "Image plane", "The XY plane at the origin, 2 units high, in the image's aspect"),
    ("UV", "Object UVs", "Where the image is textured on a mesh object (its UV rectangle)"),
]


def sample_props():
    """Settings that only change what is drawn from a built tree."""
    return {
        "count": IntProperty(name="Count", description="Exact number of glyphs",
                             default=5000, min=1, soft_max=1_000_000, max=50_000_000),
        "seed": IntProperty(name="Seed", default=0, min=0),
        "pattern": EnumProperty(name="Pattern", items=PATTERN_ITEMS, default="sobol"),
        "scale_by": EnumProperty(name="Scale by", items=SCALE_ITEMS, default="VALUE"),
        "order": EnumProperty(name="Smoothing", items=ORDER_ITEMS, default="0",
                              description="Reconstruction the glyph density follows"),
    }


def build_props():
    """Settings the tree depends on: changing one rebuilds it."""
    return {
        "grid": StringProperty(name="Grid", default="density",
                               description="The float grid to scatter from"),
        "vector_grid": StringProperty(name="Vector grid", default="velocity",
                                      description="The vec3 grid glyphs follow"),
        "importance": EnumProperty(name="Importance", items=IMPORTANCE_ITEMS, default="VALUE"),
        "iso_value": FloatProperty(name="Iso value", default=0.5, precision=4),
        "iso_width": FloatProperty(name="Band width", default=0.1, min=1e-9, precision=4),
        "use_clamp": BoolProperty(name="Clamp", default=False,
                                  description="Map [low, high] to [0, 1] before the gamma"),
        "clamp_low": FloatProperty(name="Low", default=0.0),
        "clamp_high": FloatProperty(name="High", default=1.0),
        "gamma": FloatProperty(name="Gamma", default=1.0, min=1e-3, soft_max=8.0),
        "negatives": EnumProperty(name="Negatives", items=NEGATIVE_ITEMS, default="CLIP"),
        "tolerance": FloatProperty(name="Tolerance", default=0.0, min=0.0, soft_max=0.5,
                                   precision=3, description="Relative L1 error the tree may "
                                   "make to save leaves (0 = exact)"),
        "orient": EnumProperty(name="Orientation", items=ORIENT_ITEMS, default="GRADIENT"),
        "downsample": IntProperty(name="Downsample", default=1, min=1, max=64,
                                  description="Average blocks of this many voxels per axis "
                                  "(for grids over the memory budget)"),
    }


def glyph_props():
    return {
        "glyph": EnumProperty(name="Glyph", items=GLYPH_ITEMS, default="ARROW"),
        "glyph_size": FloatProperty(name="Size", default=0.05, min=0.0, soft_max=1.0,
                                    subtype='DISTANCE', precision=4),
        "scale_by_value": FloatProperty(name="Scale by value", default=1.0, min=0.0, max=1.0,
                                        subtype='FACTOR'),
        "align_axis": EnumProperty(name="Align axis", items=AXIS_ITEMS, default="Z"),
    }


def slice_props(live_update=None):
    extra = {"update": live_update} if live_update else {}
    return {
        "slice_axis": EnumProperty(name="Axis", items=AXIS_ITEMS, default="Z", **extra),
        "slice_position": FloatProperty(name="Position", default=0.5, min=0.0, max=1.0,
                                        subtype='FACTOR', description="Where the plane lies, "
                                        "as a fraction of the volume's extent", **extra),
        "slab": FloatProperty(name="Slab", default=0.0, min=0.0, max=1.0, subtype='FACTOR',
                              description="Thickness about the plane, as a fraction of the "
                              "extent (0 = glyphs exactly on the plane)", **extra),
    }


SETTINGS_NAMES = tuple(list(sample_props()) + list(build_props()) + list(glyph_props()))


def _live_slice(self, context):
    # moving the slider redraws the slice when one is shown; never an operator (no undo spam)
    if not self.slice_live:
        return
    from . import operators
    operators.live_slice(context)


def _poll_mesh(self, obj):
    return obj.type == 'MESH'


def _poll_glyph(self, obj):
    return obj.type in {'MESH', 'CURVE'} and not obj.get("ptree_output")


class PTreeSettings(bpy.types.PropertyGroup):
    """Scene settings behind the Scatter glyphs panel, and the figures of the last scatter."""
    __annotations__ = {
        "source": EnumProperty(name="Source", items=SOURCES, default="VOLUME"),
        "image": PointerProperty(name="Image", type=bpy.types.Image),
        "channel": EnumProperty(name="Channel", items=CHANNEL_ITEMS, default="LUMINANCE"),
        "use_alpha": BoolProperty(name="Alpha", default=True,
                                  description="Transparent pixels get no glyphs"),
        "invert": BoolProperty(name="Invert", default=False,
                               description="Glyphs where the image is dark (stippling)"),
        "image_plane": EnumProperty(name="Place on", items=PLANE_ITEMS, default="IMAGE"),
        "image_object": PointerProperty(name="Object", type=bpy.types.Object, poll=_poll_mesh),
        "stack_folder": StringProperty(name="Folder", subtype='DIR_PATH',
                                       description="A folder of equally sized image slices"),
        "voxel_size": FloatVectorProperty(name="Voxel size", size=3, default=(1.0, 1.0, 1.0),
                                          min=1e-6, description="Slice stack voxel size "
                                          "(x, y, slice spacing)"),
        "top_down": BoolProperty(name="First slice on top", default=False,
                                 description="The first slice is the top of the volume "
                                 "(scanners often run head to foot)"),
        "glyph_object": PointerProperty(name="Glyph object", type=bpy.types.Object,
                                        poll=_poll_glyph),
        **sample_props(), **build_props(), **glyph_props(), **slice_props(_live_slice),
        "slice_live": BoolProperty(name="Live", default=True,
                                   description="Redraw the slice while the sliders move"),
        # figures of the last scatter, shown in the panel
        "stat_leaves": IntProperty(name="Leaves", default=0),
        "stat_kib": FloatProperty(name="Tree KiB", default=0.0),
        "stat_error": FloatProperty(name="Tree error", default=0.0, precision=5),
        "stat_build_ms": FloatProperty(name="Build ms", default=0.0),
        "stat_sample_ms": FloatProperty(name="Sampling ms", default=0.0),
        "stat_count": IntProperty(name="Glyphs", default=0),
        "stat_cached": BoolProperty(name="Cached", default=False),
        "stat_source": StringProperty(name="Source", default=""),
        "stat_est_tv": FloatProperty(name="Expected error", default=-1.0, precision=4),
    }


classes = (PTreeSettings,)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.ptree = PointerProperty(type=PTreeSettings)


def unregister():
    del bpy.types.Scene.ptree
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
