"""Blender properties generated from the settings table (``ptree_addon.settings.table``): the scene's
PropertyGroup behind the panel, and the operators' own properties (the redo panel and
``bpy.ops.ptree.scatter_glyphs(count=..., channel='R')``).

The panel's properties keep Blender's hard limits (a slider cannot leave its range); the
operators' have soft limits only, so a script's out-of-range value reaches the scatter
service's validation and is refused with the limit, never clamped quietly.
"""
import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty, StringProperty)

from ...settings import table

_INT32_MAX = 2**31 - 1


def _poll_mesh(self, obj):
    return obj.type == 'MESH'


def _poll_glyph(self, obj):
    return obj.type in {'MESH', 'CURVE'} and not obj.get("ptree_output")


def _poll_placing(self, obj):
    # a plane or region object: any object but the add-on's own output and volumes
    return not obj.get("ptree_output") and obj.type != 'VOLUME'


def _poll_material(self, mat):
    # not the legend's own ink, paper and bar materials
    return not mat.get("ptree_legend")


_POLLS = {"image_object": _poll_mesh, "glyph_object": _poll_glyph,
          "glyph_material": _poll_material,
          "plane_object": _poll_placing, "region_object": _poll_placing}
_ID_TYPES = {"IMAGE": "Image", "OBJECT": "Object", "MATERIAL": "Material"}


def _limits(s, hard: bool) -> dict:
    out = {}
    if s.soft_min is not None:
        out["soft_min"] = s.soft_min
    if s.soft_max is not None:
        out["soft_max"] = s.soft_max
    for end in ("min", "max"):
        v = getattr(s, end)
        if v is None or (end == "min" and s.min_exclusive):
            continue
        if s.kind == "int":
            v = min(int(v), _INT32_MAX)
        if hard:
            out[end] = v
        else:
            out.setdefault(f"soft_{end}", v)
    return out


def bpy_property(s, *, hard: bool, update=None):
    """The bpy property for table row ``s``; ``hard`` limits for the panel, soft for operators.
    A datablock row is a pointer in the panel and a name (text) for operators."""
    kw = {"name": s.label, "description": s.description}
    if update is not None:
        kw["update"] = update
    if s.subtype and s.kind in ("float", "path", "vector"):
        kw["subtype"] = s.subtype
    if s.precision is not None:
        kw["precision"] = s.precision
    if s.kind == "int":
        return IntProperty(default=s.default, **kw, **_limits(s, hard))
    if s.kind == "float":
        return FloatProperty(default=s.default, **kw, **_limits(s, hard))
    if s.kind == "bool":
        return BoolProperty(default=s.default, **kw)
    if s.kind in ("str", "path"):
        return StringProperty(default=s.default, **kw)
    if s.kind == "vector":
        lim = _limits(s, hard)
        if s.min_exclusive:          # a voxel size of 0 is refused, not clamped (soft floor)
            lim.setdefault("soft_min", 1e-6)
        return FloatVectorProperty(default=s.default, size=s.size, **kw, **lim)
    if s.kind == "enum":
        return EnumProperty(items=list(s.enum_items), default=s.to_stored(s.default), **kw)
    if s.kind == "datablock":
        if not hard:
            kw["description"] = f"Name of the {s.datablock.lower()}: {s.description}"
            return StringProperty(default="", **kw)
        poll = _POLLS.get(s.name)
        return PointerProperty(type=getattr(bpy.types, _ID_TYPES[s.datablock]),
                               **({"poll": poll} if poll else {}), **kw)
    raise TypeError(f"setting {s.name}: unknown kind {s.kind!r}")


def operator_properties(*groups: str) -> dict:
    """Annotations for an operator taking the settings of ``groups``."""
    return {s.name: bpy_property(s, hard=False)
            for s in table.group(*groups) if s.operator}


SCATTER_GROUPS = ("source", "importance", "sampling", "glyph", "animation")
SLICE_GROUPS = SCATTER_GROUPS + ("slice",)


def _live_slice(self, context):
    # moving the slider redraws the slice when one is shown; never an operator (no undo spam)
    if self.slice_live:
        from ..service import scatter
        scatter.live_slice(context)


def _live_look(self, context):
    # glyph inputs are modifier inputs: the output changes at once, no re-sampling
    from ..service import scatter
    scatter.live_look(context)


def _size_edited(self, context):
    # a size typed or dragged in the panel is an explicit size: Auto size goes off
    from ..service import scatter
    if not scatter.STORING and self.glyph_size_auto:
        scatter.STORING.append(True)
        try:
            self.glyph_size_auto = False
        finally:
            scatter.STORING.pop()
    scatter.live_look(context)


def _auto_size(self, context):
    # Auto size back on: every output gets its own auto size again at once
    from ..service import scatter
    scatter.auto_size_on(context)


def _update(s):
    if s.group == "slice" and s.name != "slice_live":
        return _live_slice
    if s.name == "glyph_size":
        return _size_edited
    if s.name == "glyph_size_auto":
        return _auto_size
    if s.group == "glyph":
        return _live_look
    return None


def _panel_properties() -> dict:
    return {s.name: bpy_property(s, hard=True, update=_update(s))
            for s in table.SETTINGS if s.panel}


class PTreeSettings(bpy.types.PropertyGroup):
    """Scene settings behind the Scatter glyphs panel, and the figures of the last scatter."""
    __annotations__ = {
        **_panel_properties(),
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
        "stat_relaxed": BoolProperty(name="Relaxed", default=False),
        "stat_clipped_voxels": IntProperty(name="Clipped voxels", default=0),
        "stat_clipped_fraction": FloatProperty(name="Clipped voxel fraction", default=0.0),
        "stat_clipped_mass": FloatProperty(name="Clipped mass fraction", default=0.0),
        "stat_peak_mib": FloatProperty(name="Peak memory MiB", default=-1.0),
        "stat_budget_mib": FloatProperty(name="Memory budget MiB", default=0.0),
    }


classes = (PTreeSettings,)


def refresh_registry_enums(cls, hard: bool) -> None:
    """Remake ``cls``'s enums whose choices come from a registry (source kinds, importance
    modes) before ``cls`` is registered: a kind or mode registered after this module was
    imported is offered too."""
    for s in table.SETTINGS:
        if callable(s.items) and s.name in cls.__annotations__:
            cls.__annotations__[s.name] = bpy_property(s, hard=hard,
                                                       update=_update(s) if hard else None)


def register():
    for c in classes:
        refresh_registry_enums(c, hard=True)
        bpy.utils.register_class(c)
    bpy.types.Scene.ptree = PointerProperty(type=PTreeSettings)


def unregister():
    del bpy.types.Scene.ptree
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
