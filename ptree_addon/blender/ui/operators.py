"""The operators: Scatter glyphs, Glyph slice, Clear glyphs. Each is a thin shell over the
scatter service (``blender/service/scatter.py``): it gathers its settings (given properties over the
panel's), calls the service, reports in the status bar, and writes what it used back to the
panel so the panel shows what was done. Every setting of the table is an operator property."""
import threading

import bpy
from bpy.props import EnumProperty, FloatProperty

from ...io import failures
from ...sampling import pipeline
from ...settings import table
from ...core.errors import PTreeError
from ..service import data_volume, figures, scatter
from ..read import sources
from ..draw import output
from . import props, rows


class BuildJob(threading.Thread):
    """``pipeline.build`` on a grid already read: numpy and the core only (no bpy), so it may
    run beside Blender's main thread. A PTreeError is kept for the operator to report."""

    def __init__(self, grid, bset, key, budget=None, held=(0, "")):
        super().__init__(daemon=True, name="ptree build")
        self.grid, self.bset, self.key, self.budget = grid, bset, key, budget
        self.held = held
        self.built = None
        self.error = None
        self.fraction = 0.0
        self.cancelled = False

    def _progress(self, fraction):
        self.fraction = fraction

    def run(self):
        try:
            self.built = pipeline.build(self.grid, self.bset, self._progress, self.budget,
                                        self.held)
        except PTreeError as e:
            self.error = e
        except failures.EXPECTED as e:
            self.error = PTreeError(failures.failure_text(e, "building the tree"))


def _poll_source(cls, context) -> bool:
    scene = context.scene
    if scene is None or not hasattr(scene, "ptree"):
        return False
    why = sources.missing(context, scene.ptree)
    if why:
        cls.poll_message_set(why)
        return False
    return True


def _start_modal(op, context, interval: float, what: str):
    """A timer, the progress bar and a status line for a modal operator that Esc cancels."""
    wm = context.window_manager
    op._timer = wm.event_timer_add(interval, window=context.window)
    wm.progress_begin(0, 100)
    wm.modal_handler_add(op)
    context.workspace.status_text_set(f"{what} (Esc to cancel)")
    return {'RUNNING_MODAL'}


def _end_modal(op, context):
    wm = context.window_manager
    wm.event_timer_remove(op._timer)
    wm.progress_end()
    context.workspace.status_text_set(None)


class _ScatterBase:
    role = "SCATTER"

    def values(self, context) -> dict:
        v = scatter.operator_values(self, context)
        given = self.properties.is_property_set
        if given("region_object") and not given("region") and v["region_object"] is not None:
            v["region"] = "OBJECT"          # scatter_glyphs(region_object="Box") means its box
        return v

    def show(self, v: dict) -> None:
        """The values used, on the operator's own properties, so the redo panel shows them."""
        for name in self.__annotations__:
            s = table.BY_NAME.get(name)
            if s is None or name not in v:
                continue
            value = v[name]
            if s.kind == "datablock":
                value = value.name if value is not None else ""
            else:
                value = s.to_stored(value)
            if getattr(self, name) != value:
                setattr(self, name, value)

    def describe(self, v, f) -> str:
        return figures.summary(f)

    def execute(self, context):
        try:
            v = self.values(context)
            obj, f = scatter.scatter(context, v, self.role)
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except failures.EXPECTED as e:
            self.report({'ERROR'}, failures.failure_text(e))
            return {'CANCELLED'}
        self.show(f["values"])
        self.report({'INFO'}, self.describe(v, f))
        if f.get("static"):             # the last report is the one the status bar shows
            self.report({'WARNING'}, f["static"])
        return {'FINISHED'}

    # A click in the panel: a tree that is not cached yet is built in a worker thread while
    # Blender stays responsive, so Esc can cancel it. The scene is only written once the tree
    # is there, so a cancel leaves nothing behind.
    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        try:
            pl = scatter.plan(context, self.values(context), self.role)
            if pipeline.CACHE.get(pl.key) is not None:
                return self.execute(context)
            grid = pl.source.read()          # datablocks and files: on Blender's own thread
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except failures.EXPECTED as e:
            self.report({'ERROR'}, failures.failure_text(e, "reading the source"))
            return {'CANCELLED'}
        self._job = BuildJob(grid, pl.build, pl.key, pl.budget, pl.held)
        self._job.start()
        return _start_modal(self, context, 0.1, "Building the probability tree...")

    def _end_modal(self, context):
        _end_modal(self, context)

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC':
            job.cancelled = True       # the thread finishes on its own; its tree is dropped
            self._end_modal(context)
            self.report({'WARNING'}, "Scatter cancelled: the scene is unchanged")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        context.window_manager.progress_update(int(100 * job.fraction))
        if job.is_alive():
            return {'RUNNING_MODAL'}
        self._end_modal(context)
        if job.error is not None:
            self.report({'ERROR'}, str(job.error))
            return {'CANCELLED'}
        # built by this click: the figures show its build time
        pipeline.CACHE.put(job.key, job.built, fresh=True,
                           budget=max(job.budget - job.held[0], 0))
        return self.execute(context)


class PTREE_OT_scatter_glyphs(_ScatterBase, bpy.types.Operator):
    """Scatter glyphs through the source by importance sampling a probability tree"""
    bl_idname = "ptree.scatter_glyphs"
    bl_label = "Scatter glyphs"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = props.operator_properties(*props.SCATTER_GROUPS)

    @classmethod
    def poll(cls, context):
        return _poll_source(cls, context)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        v = rows.Values(self, context.scene.ptree)
        rows.draw(layout, self, table.redo_rows("SCATTER", v), context.scene.ptree)


class PTREE_OT_glyph_slice(_ScatterBase, bpy.types.Operator):
    """Glyphs on a plane (or slab) through the volume, drawn from the conditional density by
    unification, reusing the built tree"""
    bl_idname = "ptree.glyph_slice"
    bl_label = "Glyph slice"
    bl_options = {'REGISTER', 'UNDO'}
    role = "SLICE"
    # axis / position: the names the slice operator was first specified with, kept as aliases
    __annotations__ = {
        **props.operator_properties(*props.SLICE_GROUPS),
        "axis": EnumProperty(name="Axis (alias)", items=list(table.SLICE_AXIS_ITEMS),
                             description="Alias of slice_axis"),
        "position": FloatProperty(name="Position (alias)", description="Alias of "
                                  "slice_position", soft_min=0.0, soft_max=1.0),
    }

    @classmethod
    def poll(cls, context):
        if not _poll_source(cls, context):
            return False
        if table.kinds.get(context.scene.ptree.source).dims < 3:
            cls.poll_message_set("Slices are for volumes and slice stacks")
            return False
        return True

    def values(self, context) -> dict:
        v = scatter.operator_values(self, context)
        given = {n for n in scatter.given_names(self) if n != "region_object" or
                 v["region_object"] is not None}
        table.check({"region": v["region"]}, role="SLICE", given=given,
                    name=lambda n: "glyph_slice" if n == "slice" else n)
        for alias, name in (("axis", "slice_axis"), ("position", "slice_position")):
            if self.properties.is_property_set(alias) \
                    and not self.properties.is_property_set(name):
                v[name] = getattr(self, alias)
        return v

    def describe(self, v, f) -> str:
        if v.get("plane_object") is not None:
            return f"slice on {v['plane_object'].name}: " + figures.summary(f)
        return f"slice {v['slice_axis']} = {v['slice_position']:.3f}: " + figures.summary(f)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        v = rows.Values(self, context.scene.ptree)
        rows.draw(layout, self, table.redo_rows("SLICE", v), context.scene.ptree)


class PTREE_OT_clear_glyphs(bpy.types.Operator):
    """Remove the add-on's glyph output (scatter and slice) of the active source"""
    bl_idname = "ptree.clear_glyphs"
    bl_label = "Clear glyphs"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return _poll_source(cls, context)

    def execute(self, context):
        try:
            src = sources.resolve(context, scatter.checked(scatter.scene_values(context.scene)))
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        n = output.clear(src.ident)
        vol = data_volume.clear(src.ident)          # the data's volume object, if it added one
        self.report({'INFO'}, f"removed {n} glyph object(s) of {src.label}"
                    + (" and its volume object" if vol else ""))
        return {'FINISHED'}


def _animated_target(context):
    """The animated output a bake is for: the active object if it is one, else the first
    animated output of the active volume."""
    from ..time import animation
    obj = context.active_object
    if obj is not None and obj.get(scatter.ANIMATE_PROP):
        return obj
    src = sources.source_object(context)
    outs = animation.animated_outputs(context.scene)
    for o in outs:
        if src is not None and output.source_object(o) == src:
            return o
    # a file source (a 4D NIfTI...) has no object: the scene's one animated output, if one
    return outs[0] if len(outs) == 1 else None


class PTREE_OT_bake_glyph_animation(bpy.types.Operator):
    """Store every frame's glyphs of the animated output in the .blend (scene frame range), so
    the file renders the same anywhere without re-sampling; Esc cancels with nothing written"""
    bl_idname = "ptree.bake_glyph_animation"
    bl_label = "Bake glyph animation"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: bpy.props.IntProperty(name="Start", description="First frame (default: the "
                                       "scene's)", default=-(2**31) + 1)
    frame_end: bpy.props.IntProperty(name="End", description="Last frame (default: the "
                                     "scene's)", default=-(2**31) + 1)

    @classmethod
    def poll(cls, context):
        if context.scene is None or _animated_target(context) is None:
            cls.poll_message_set("Scatter with Follow the timeline first")
            return False
        return True

    def _bake(self, context):
        from ..time import animation
        scene = context.scene
        lo = scene.frame_start if self.frame_start == -(2**31) + 1 else self.frame_start
        hi = scene.frame_end if self.frame_end == -(2**31) + 1 else self.frame_end
        if hi < lo:
            raise table.SettingsError(f"the frame range {lo}..{hi} is empty")
        return animation.Bake(context, _animated_target(context), range(lo, hi + 1))

    def _report_done(self, bake):
        n, bad = len(bake.meshes), sorted(bake.failed)
        msg = f"baked {n} frame(s) of {bake.obj.name}"
        if bad:
            # each failed frame with its own reason (a missing file, a corrupt one, no grid)
            self.report({'WARNING'}, msg + f"; no glyphs on frame(s) {bad}: " + "; ".join(
                bake.failed[f] if bake.failed[f].startswith(f"frame {f}") else
                f"frame {f}: {bake.failed[f]}" for f in bad))
        else:
            self.report({'INFO'}, msg)

    def execute(self, context):
        try:
            bake = self._bake(context).run()
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._report_done(bake)
        return {'FINISHED'}

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        try:
            self._job = self._bake(context)
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        return _start_modal(self, context, 0.01, "Baking glyph animation...")

    def _end(self, context):
        _end_modal(self, context)

    def modal(self, context, event):
        bake = self._job
        if event.type == 'ESC':
            bake.cancel()
            self._end(context)
            self.report({'WARNING'}, "Bake cancelled: nothing was written")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            bake.step()                       # one frame per tick: Esc is read in between
        except PTreeError as e:
            self._end(context)
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        context.window_manager.progress_update(int(100 * bake.fraction))
        if not bake.done:
            return {'RUNNING_MODAL'}
        self._end(context)
        bake.finish()
        self._report_done(bake)
        return {'FINISHED'}


classes = (PTREE_OT_scatter_glyphs, PTREE_OT_glyph_slice, PTREE_OT_clear_glyphs,
           PTREE_OT_bake_glyph_animation)

# Blender's own idiom: register in order, unregister in reverse
_register, unregister = bpy.utils.register_classes_factory(classes)


def register():
    for c in classes:
        props.refresh_registry_enums(c, hard=False)
    _register()
