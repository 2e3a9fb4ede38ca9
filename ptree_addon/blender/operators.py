"""The operators: Scatter glyphs, Glyph slice, Clear glyphs.

Each builds everything first (read, tree, points) and writes to the scene in one last step, so
an error is reported in the status bar with the scene untouched. Settings come from the
operator's own properties (the redo panel and script keywords); any not given are taken from the
scene's panel settings, and a successful run writes them back so the panel shows what was done.
"""
import threading
import time
from dataclasses import asdict

import bpy
from .. import pipeline
from ..core.errors import PTreeError
from . import glyphs, material, nodes, output, props, sources


# ------------------------------------------------------------------------------ shared helpers
def build_settings(s) -> pipeline.BuildSettings:
    return pipeline.BuildSettings(
        importance=s.importance, iso_value=s.iso_value, iso_width=s.iso_width,
        clamp=(s.clamp_low, s.clamp_high) if s.use_clamp else None, gamma=s.gamma,
        negatives=s.negatives, tolerance=s.tolerance, orient=s.orient)


def glyph_for(scene, s):
    if s.glyph == "OBJECT":
        obj = scene.ptree.glyph_object
        if obj is None:
            raise glyphs.GlyphError("choose a glyph object in the panel, or one of the "
                                    "built-in glyphs")
        return glyphs.glyph_object(obj)
    return glyphs.ensure_glyph(s.glyph)


class _Progress:
    """window_manager.progress_* where there is a window manager (not in every batch)."""

    def __init__(self, context):
        self.wm = getattr(context, "window_manager", None)

    def __enter__(self):
        if self.wm is not None:
            self.wm.progress_begin(0, 100)
        return self

    def __call__(self, fraction):
        if self.wm is not None:
            self.wm.progress_update(int(100 * fraction))

    def __exit__(self, *exc):
        if self.wm is not None:
            self.wm.progress_end()
        return False


class BuildJob(threading.Thread):
    """``pipeline.build`` on a grid already read: numpy and the core only (no bpy), so it may
    run beside Blender's main thread. A PTreeError is kept for the operator to report."""

    def __init__(self, grid, bset, key):
        super().__init__(daemon=True, name="ptree build")
        self.grid, self.bset, self.key = grid, bset, key
        self.built = None
        self.error = None
        self.fraction = 0.0
        self.cancelled = False

    def _progress(self, fraction):
        self.fraction = fraction

    def run(self):
        try:
            self.built = pipeline.build(self.grid, self.bset, self._progress)
        except PTreeError as e:
            self.error = e
        except MemoryError:
            self.error = PTreeError("out of memory while building the tree: raise Downsample")


def get_built(context, src, bset):
    """The cached tree of (source, build settings), built on a miss; and whether it was hit."""
    key = pipeline.TreeCache.key(src.key, bset)
    built = pipeline.CACHE.get(key)
    cached = built is not None and not built.fresh
    if built is not None:
        built.fresh = False
    if built is None:
        with _Progress(context) as progress:
            built = pipeline.CACHE.get_or_build(key, src.read, bset, progress)
    if src.placement is not None and "index_to_object" in built.grid.meta:
        built.grid.index_to_world = src.placement() @ built.grid.meta["index_to_object"]
    return built, cached


def _apply_glyph_inputs(obj, s, glyph_obj, mat):
    """Set modifier inputs the panel changed since they were last applied, so tweaks made on
    the modifier itself survive a re-scatter."""
    now = {"glyph": s.glyph, "size": round(float(s.glyph_size), 7),
           "scale_by_value": round(float(s.scale_by_value), 7), "align_axis": s.align_axis}
    last = obj.get("ptree_glyph_inputs")
    last = dict(last) if last is not None else {}
    changed = {k for k in now if last.get(k) != now[k]}
    nodes.attach_modifier(
        obj, glyph=glyph_obj if "glyph" in changed or not last else None,
        material=mat if not last else None,
        size=s.glyph_size if "size" in changed else None,
        scale_by_value=s.scale_by_value if "scale_by_value" in changed else None,
        align_axis=s.align_axis if "align_axis" in changed else None)
    obj["ptree_glyph_inputs"] = now


def run(context, s, role="SCATTER", slice_settings=None):
    """Read, build (or reuse), sample and write one output. Returns (object, figures)."""
    scene = context.scene
    src = sources.resolve(context, s)
    bset = build_settings(s)
    built, cached = get_built(context, src, bset)
    samp = pipeline.SampleSettings(count=int(s.count), seed=int(s.seed), pattern=s.pattern,
                                   scale_by=s.scale_by, order=int(s.order),
                                   **(slice_settings or {}))
    sc = pipeline.scatter(built, samp)
    glyph_obj = glyph_for(scene, s)
    mat = material.ensure_material()
    t0 = time.perf_counter()
    obj = output.write(context, src, role, sc,
                       configure=lambda o: _apply_glyph_inputs(o, s, glyph_obj, mat),
                       settings={"build": asdict(bset), "sample": asdict(samp), "grid": s.grid})
    figures = dict(built.stats(), sample_ms=1000.0 * sc.sample_seconds, count=int(samp.count),
                   cached=cached, write_ms=1000.0 * (time.perf_counter() - t0),
                   source=src.ident, est_tv=_estimated_error(built, samp))
    _store_figures(scene.ptree, figures)
    return obj, figures


def _estimated_error(built, samp):
    """Distribution error (TV at 8^k bins) a scatter of this size and pattern is expected to
    have, from the convergence measured in docs/error_vs_time.md and this volume's own bin
    masses (one pass over the grid, kept with the tree). None where the fit does not apply
    (slices, smoothing orders above 0)."""
    if samp.slice_axis is not None or samp.order != 0:
        return None
    from .. import convergence
    if built.bin_masses is None:
        built.bin_masses = convergence.bin_masses(built.importance, 8)
    masses = built.bin_masses
    try:
        return convergence.estimated_tv(samp.count, samp.pattern, k=built.k, bins=8,
                                        masses=masses)
    except PTreeError:
        return None


def _store_figures(p, f):
    p.stat_leaves = f["leaves"]
    p.stat_kib = f["bytes"] / 1024.0
    p.stat_error = f["error"]
    p.stat_build_ms = f["build_ms"]
    p.stat_sample_ms = f["sample_ms"]
    p.stat_count = f["count"]
    p.stat_cached = f["cached"]
    p.stat_source = f["source"]
    p.stat_est_tv = -1.0 if f.get("est_tv") is None else f["est_tv"]


def summary(f) -> str:
    how = "cached tree" if f["cached"] else f"built in {f['build_ms']:.0f} ms"
    est = "" if f.get("est_tv") is None else f"; expected distribution error {f['est_tv']:.2g}"
    return (f"{f['count']} glyphs in {f['sample_ms']:.0f} ms ({how}; {f['leaves']} leaves, "
            f"{f['bytes'] / 2**20:.1f} MiB, tree error {f['error']:.2g}{est})")


def _fill_from_scene(op, context, names):
    """Properties the caller did not set take the panel's values."""
    p = context.scene.ptree
    for name in names:
        if not op.properties.is_property_set(name):
            setattr(op, name, getattr(p, name))


def _store_to_scene(op, context, names):
    p = context.scene.ptree
    for name in names:
        if getattr(p, name) != getattr(op, name):
            setattr(p, name, getattr(op, name))


def _poll_source(cls, context) -> bool:
    scene = context.scene
    if scene is None or not hasattr(scene, "ptree"):
        return False
    p = scene.ptree
    if p.source == "VOLUME":
        obj = sources.source_object(context)
        if obj is None or obj.type != 'VOLUME':
            cls.poll_message_set("Select a volume object, or choose an image or slice stack "
                                 "as the source")
            return False
    elif p.source == "IMAGE" and p.image is None:
        cls.poll_message_set("Choose an image in the Scatter glyphs panel")
        return False
    elif p.source == "STACK" and not p.stack_folder:
        cls.poll_message_set("Choose a folder of slices in the Scatter glyphs panel")
        return False
    return True


# ---------------------------------------------------------------------------------- operators
class PTREE_OT_scatter_glyphs(bpy.types.Operator):
    """Scatter glyphs through the source by importance sampling a probability tree"""
    bl_idname = "ptree.scatter_glyphs"
    bl_label = "Scatter glyphs"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = {**props.sample_props(), **props.build_props(), **props.glyph_props()}

    @classmethod
    def poll(cls, context):
        return _poll_source(cls, context)

    def execute(self, context):
        names = props.SETTINGS_NAMES
        _fill_from_scene(self, context, names)
        try:
            obj, f = run(context, self, "SCATTER")
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        _store_to_scene(self, context, names)
        self.report({'INFO'}, summary(f))
        return {'FINISHED'}

    # A click in the panel: a tree that is not cached yet is built in a worker thread while
    # Blender stays responsive, so Esc can cancel it. The scene is only written once the tree
    # is there, so a cancel leaves nothing behind.
    def invoke(self, context, event):
        _fill_from_scene(self, context, props.SETTINGS_NAMES)
        if context.window is None:
            return self.execute(context)
        try:
            src = sources.resolve(context, self)
            bset = build_settings(self)
            key = pipeline.TreeCache.key(src.key, bset)
            if pipeline.CACHE.get(key) is not None:
                return self.execute(context)
            grid = src.read()          # datablocks and files: on Blender's own thread
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        self._job = BuildJob(grid, bset, key)
        self._job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        context.workspace.status_text_set("Building the probability tree... (Esc to cancel)")
        return {'RUNNING_MODAL'}

    def _end_modal(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)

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
        job.built.fresh = True         # built by this click: the figures show its build time
        pipeline.CACHE.put(job.key, job.built)
        return self.execute(context)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        for name in ("count", "seed", "pattern", "order", "importance", "tolerance", "orient",
                     "scale_by", "glyph", "glyph_size", "scale_by_value", "align_axis"):
            layout.prop(self, name)
        if self.importance == "ISOSURFACE":
            layout.prop(self, "iso_value")
            layout.prop(self, "iso_width")


class PTREE_OT_glyph_slice(bpy.types.Operator):
    """Glyphs on a plane (or slab) through the volume, drawn from the conditional density by
    unification, reusing the built tree"""
    bl_idname = "ptree.glyph_slice"
    bl_label = "Glyph slice"
    bl_options = {'REGISTER', 'UNDO'}
    __annotations__ = {**props.slice_props(), **props.sample_props()}

    @classmethod
    def poll(cls, context):
        if not _poll_source(cls, context):
            return False
        if context.scene.ptree.source == "IMAGE":
            cls.poll_message_set("Slices are for volumes and slice stacks")
            return False
        return True

    def execute(self, context):
        names = ("slice_axis", "slice_position", "slab") + tuple(props.sample_props())
        _fill_from_scene(self, context, names)
        try:
            obj, f = run(context, _Merged(self, context.scene.ptree), "SLICE",
                         slice_settings=dict(slice_axis=self.slice_axis,
                                             slice_position=float(self.slice_position),
                                             slab=float(self.slab)))
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        p = context.scene.ptree
        live, p.slice_live = p.slice_live, False      # storing must not re-trigger the slice
        try:
            _store_to_scene(self, context, names)
        finally:
            p.slice_live = live
        self.report({'INFO'}, f"slice {self.slice_axis} = {self.slice_position:.3f}: "
                    + summary(f))
        return {'FINISHED'}


class _Merged:
    """The operator's own properties first, the scene's panel settings for the rest."""

    def __init__(self, op, scene_settings):
        self._op, self._p = op, scene_settings

    def __getattr__(self, name):
        if name in self._op.__annotations__:
            return getattr(self._op, name)
        return getattr(self._p, name)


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
            src = sources.resolve(context, context.scene.ptree)
        except PTreeError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        n = output.clear(src.ident)
        self.report({'INFO'}, f"removed {n} glyph object(s) of {src.label}")
        return {'FINISHED'}


def live_slice(context):
    """Redraw an existing slice from the panel's sliders (no operator, so no undo step per
    slider tick); errors go to the console, the slice stays as it was."""
    p = context.scene.ptree
    try:
        src = sources.resolve(context, p)
        if not output.find_outputs(src.ident, "SLICE"):
            return
        run(context, p, "SLICE", slice_settings=dict(
            slice_axis=p.slice_axis, slice_position=float(p.slice_position), slab=float(p.slab)))
    except PTreeError as e:
        print(f"ptree: slice not updated: {e}")


classes = (PTREE_OT_scatter_glyphs, PTREE_OT_glyph_slice, PTREE_OT_clear_glyphs)


def register():
    for c in classes:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
