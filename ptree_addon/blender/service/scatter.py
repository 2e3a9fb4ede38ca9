"""The scatter service: a source and settings in, the scene's glyph output out. Operators, the
live slice slider and the batch CLI all call ``scatter``.

Rules kept here, once: everything is read, built and sampled before the scene is touched; the
scene is written in one last step (``output.write``, which rolls back on failure); the tree is
taken from the cache when the build-relevant settings and the data are unchanged.

Settings travel as one dict (name -> pipeline value, datablocks resolved), made from the
scene's panel (``scene_values``) or an operator's properties over it (``operator_values``).
"""
import json
import time
from dataclasses import asdict, dataclass

import bpy

from ...core.errors import PTreeError
from ...io import memory
from ...sampling import pipeline
from ...settings import rules, table
from ..draw import glyphs, material, nodes, output
from ..read import sources
from . import data_volume, framing, geometry, plane_stamp   # plane objects and regions
from .progress import Progress
from .figures import estimated_error, store_figures, summary  # noqa: F401 (summary: scripts)


# ----------------------------------------------------------------------- settings in and out
_COLLECTIONS = {"IMAGE": "images", "OBJECT": "objects", "MATERIAL": "materials"}


def datablock(s, name: str):
    """The datablock a name in a setting ``s`` of kind datablock means."""
    if not name:
        return None
    found = getattr(bpy.data, _COLLECTIONS[s.datablock]).get(name)
    if found is None:
        raise table.SettingsError(f"{s.name}: no {s.datablock.lower()} named {name!r} in this "
                                  "file")
    return found


def scene_values(scene) -> dict:
    """Every table setting as the panel holds it, as pipeline values."""
    p = scene.ptree
    return {s.name: s.to_value(getattr(p, s.name)) for s in table.SETTINGS if s.panel}


def operator_values(op, context) -> dict:
    """The operator's properties that were given (script keywords, the redo panel), over the
    panel's settings for the rest; datablock names resolved."""
    v = scene_values(context.scene)
    for name in given_names(op):
        s = table.BY_NAME[name]
        raw = getattr(op, name)
        v[name] = datablock(s, raw) if s.kind == "datablock" else s.to_value(raw)
    return rules.implied(v, given_names(op))       # a typed size turns Auto size off ...


def given_names(op) -> set:
    """The settings an operator was given (script keywords, the redo panel)."""
    return {n for n in op.__annotations__
            if n in table.BY_NAME and op.properties.is_property_set(n)}


STORING = []      # non-empty while the service writes the panel: update callbacks stand still


def store_values(scene, v: dict, names=None) -> None:
    """Write settings back to the panel (only what differs, so no update fires needlessly)."""
    p = scene.ptree
    STORING.append(True)
    live, p.slice_live = p.slice_live, False      # storing must not re-trigger the slice
    try:
        for name in names if names is not None else v:
            s = table.BY_NAME[name]
            if not s.panel or name == "slice_live":
                continue
            stored = s.to_stored(v[name])
            current = getattr(p, name)
            if s.kind == "vector":
                current = tuple(current)
            if current != stored:
                setattr(p, name, stored)
    finally:
        p.slice_live = live
        STORING.pop()


def values_json(v: dict) -> str:
    """The settings as JSON (datablocks by name), stored on an output so a frame handler can
    redo it; plain data only, never evaluated."""
    out = {}
    for name, x in v.items():
        s = table.BY_NAME[name]
        if s.kind == "datablock":
            x = x.name if x is not None else ""
        elif isinstance(x, tuple):
            x = list(x)
        out[name] = x
    return json.dumps(out, sort_keys=True)


def values_from_json(text: str) -> dict:
    """``values_json`` read back: table defaults for rows it lacks, datablocks by name."""
    stored = json.loads(text)
    v = table.defaults()
    for name, x in stored.items():
        s = table.BY_NAME.get(name)
        if s is None:
            continue                      # a row of another version: ignored
        if s.kind == "datablock":
            x = datablock(s, x)
        elif s.kind == "vector":
            x = tuple(x)
        v[name] = x
    return v


def checked(v: dict) -> dict:
    """``v`` validated against the table (refused with the limit, never clamped). The glyphs
    count as drawn (memory.DRAWN_BYTES_PER_GLYPH) where a window shows them or a render is
    asked."""
    plain = {k: x for k, x in v.items() if table.BY_NAME[k].kind != "datablock"}
    drawn = bool(v.get("render")) or not bpy.app.background
    return dict(v, **table.check(plain, drawn=drawn))


def build_settings(v: dict) -> "pipeline.BuildSettings":
    return pipeline.BuildSettings(**{f: v[f] for f in pipeline.BuildSettings.__dataclass_fields__})


def sample_settings(v: dict, role: str) -> "pipeline.SampleSettings":
    fields = pipeline.SampleSettings.__dataclass_fields__
    s = {f: v[f] for f in fields}
    for f in fields:          # datablocks by name: the record is plain data (kept as JSON)
        if table.BY_NAME[f].kind == "datablock" and hasattr(s[f], "name"):
            s[f] = s[f].name
    return pipeline.SampleSettings(**rules.for_role(s, role))


# ------------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Plan:
    """What a scatter will do, decided before anything is read."""
    values: dict
    role: str
    source: sources.Source
    build: "pipeline.BuildSettings"
    sample: "pipeline.SampleSettings"

    @property
    def key(self) -> tuple:
        # the source's identity + every build setting of the table (settings.cache_key)
        return self.source.key

    @property
    def budget(self) -> int:
        """Bytes the read and the build may use (the ``budget`` setting)."""
        return memory.budget_bytes(self.values["budget"])

    @property
    def held(self) -> tuple:
        """(bytes, what) the scatter holds beside the grid's copies: Blender's own copy of a
        loaded volume and the glyphs it will make (``memory.held``)."""
        return sources.held_beside(self.source.held_bytes, self.values)


def plan(context, v: dict, role: str = "SCATTER", volume_object=None, frame=None) -> Plan:
    v = checked(v)
    bset = build_settings(v).validate()
    samp = sample_settings(v, role)
    return Plan(v, role, sources.resolve(context, v, volume_object, frame), bset, samp)


def grid_tree(context, pl: Plan):
    """The cached tree of the plan, built on a miss; and whether it was a cache hit."""
    built, cached = pipeline.CACHE.take(pl.key)
    if built is None:
        with Progress(context) as progress:
            built = pipeline.cached_build(pipeline.CACHE, pl.key, pl.source.read, pl.build,
                                          progress, pl.budget, pl.held)
    return built, cached


def _placement(pl: Plan, built):
    """The grid's index-to-world now: its object at the object's current matrix."""
    if pl.source.placement is not None:
        return built.grid.placed().moved(pl.source.placement()).index_to_world
    return built.grid.index_to_world


# ------------------------------------------------------------------------------ the service
@dataclass
class Sampled:
    """One scatter drawn, not yet written: what ``write`` puts in the scene."""
    plan: Plan
    built: "pipeline.GridTree"
    points: "pipeline.Scatter"
    cached: bool
    auto_size: float = None       # the glyph size Auto size gives this output


def sample(context, v: dict, role: str = "SCATTER", volume_object=None,
           frame=None) -> Sampled:
    """Read, build (or reuse) and sample; the scene is not touched. ``volume_object``
    overrides the active volume (an animated output knows its own), ``frame`` the scene's
    current frame (a sequence's neighbouring frames, for velocities)."""
    pl = plan(context, v, role, volume_object, frame)
    built, cached = grid_tree(context, pl)
    M = _placement(pl, built)
    sc = pipeline.scatter(built, pl.sample, index_to_world=M,
                          **geometry.inputs(context, pl.role, pl.values))
    # always computed (a count of a layer at most): an output keeps its own auto size, so the
    # panel's one Size never carries a slice's size onto the volume scatter (live_look)
    auto = float(pipeline.auto_glyph_size(built, pl.sample, M, sc.meta.get("support")))
    pipeline.CACHE.trim()         # what sampling memoised on the tree counts against the bound
    if pl.values["glyph_size_auto"]:
        pl.values["glyph_size"] = auto
    return Sampled(pl, built, sc, cached, auto)


def write(context, s: Sampled, store: bool = True, peak=None):
    """Put a sampled scatter in the scene in one step (rolled back on failure). Returns
    (object, figures); ``figures["values"]`` are the settings used (with the auto glyph size),
    written back to the panel when ``store``."""
    pl, built, sc = s.plan, s.built, s.points
    glyph_obj = _glyph(pl.values)
    mat = pl.values["glyph_material"] = _material(pl.values)     # the panel shows the one used
    t0 = time.perf_counter()
    # the data as a Blender volume too: written and linked first, undone if the glyphs fail
    vol_obj, replaced, undo = data_volume.add(context, pl.source, pl.values, built.grid,
                                              _placement(pl, built))
    try:
        obj = output.write(context, pl.source, pl.role, sc,
                           configure=lambda o: _apply_glyph_inputs(o, pl.values, glyph_obj, mat),
                           settings={"build": asdict(pl.build), "sample": asdict(pl.sample),
                                     "grid": pl.values["grid"]})
    except Exception:
        undo()
        raise
    data_volume.remove_unused(replaced)
    figures = dict(built.stats(), sample_ms=1000.0 * sc.sample_seconds, count=int(pl.sample.count),
                   cached=s.cached, write_ms=1000.0 * (time.perf_counter() - t0),
                   source=pl.source.ident, est_tv=estimated_error(built, pl.sample),
                   relaxed=bool(sc.meta.get("relaxed")), values=pl.values,
                   volume=data_volume.figure(vol_obj),
                   static=sources.static_note(pl.source, pl.values),
                   peak_bytes=None if peak is None else peak.now(), budget_bytes=pl.budget)
    if s.auto_size is not None:
        obj[AUTO_SIZE_PROP] = s.auto_size
    _remember(obj, pl)
    plane_stamp.remember(obj, pl)
    # the source's box, so a picture frames the whole volume (framing.framing)
    obj[framing.BOX_PROP] = framing.source_box(built.tree.shape, _placement(pl, built))
    store_figures(context.scene.ptree, figures)
    if store:
        store_values(context.scene, pl.values)
    return obj, figures


ANIMATE_PROP = "ptree_animate"
AUTO_SIZE_PROP = "ptree_auto_size"      # the output's own auto glyph size (scatter.write)
VALUES_PROP = "ptree_values"


def _remember(obj, pl: Plan):
    """An animated output keeps what it was made with, so the frame handler can redo it."""
    if pl.values.get("animate"):
        obj[ANIMATE_PROP] = True
        obj[VALUES_PROP] = values_json({k: x for k, x in pl.values.items()
                                        if table.BY_NAME[k].panel})
    elif obj.get(ANIMATE_PROP):
        del obj[ANIMATE_PROP]


def scatter(context, v: dict, role: str = "SCATTER", store: bool = True, volume_object=None):
    """Read, build (or reuse), sample and write one output: ``write(sample(...))``. On any
    error nothing in the scene has changed. The figures hold the peak memory it took."""
    with memory.Peak() as peak:
        return write(context, sample(context, v, role, volume_object), store, peak)


def live_look(context):
    """Glyph settings (shape, size, align axis, scale by value, material) changed in the
    panel: set them on the existing outputs' modifiers at once, without re-sampling. With Auto
    size on, each output keeps its own auto size (a slice's is not the volume scatter's).
    Errors go to the console."""
    if STORING:
        return
    try:
        v = checked(scene_values(context.scene))
        src = sources.resolve(context, v)
        objs = output.find_outputs(src.ident)
        if not objs:
            return
        glyph_obj = _glyph(v)
        for obj in objs:
            _apply_glyph_inputs(obj, _own_size(obj, v), glyph_obj, _material(v))
    except PTreeError as e:
        print(f"ptree: glyphs not updated: {e}")


def _own_size(obj, v: dict) -> dict:
    """``v`` with the glyph size this output gets: its own auto size while Auto size is on."""
    auto = obj.get(AUTO_SIZE_PROP)
    if v["glyph_size_auto"] and auto is not None:
        return dict(v, glyph_size=float(auto))
    return v


def auto_size_on(context):
    """Auto size turned on in the panel: every output gets its own auto size at once, and the
    panel's Size shows the volume scatter's (else the slice's)."""
    if STORING or not context.scene.ptree.glyph_size_auto:
        return
    try:
        src = sources.resolve(context, checked(scene_values(context.scene)))
        objs = sorted(output.find_outputs(src.ident),
                      key=lambda o: o.get("ptree_output") != "SCATTER")
    except PTreeError as e:
        print(f"ptree: glyphs not updated: {e}")
        return
    sizes = [o[AUTO_SIZE_PROP] for o in objs if o.get(AUTO_SIZE_PROP) is not None]
    if sizes:
        store_values(context.scene, {"glyph_size": float(sizes[0])})
    live_look(context)


def live_slice(context):
    """Redraw an existing slice from the panel's sliders (no operator, so no undo step per
    slider tick); errors go to the console, the slice stays as it was."""
    try:
        v = scene_values(context.scene)
        src = sources.resolve(context, checked(v))
        if not output.find_outputs(src.ident, "SLICE"):
            return
        s = sample(context, v, "SLICE")
        write(context, s, store=False)
        step = neighbour_layers(s)
        # only where an event loop runs them: a timer left pending in the bpy module (4.5)
        # stops the interpreter from exiting
        if step is not None and not bpy.app.background:
            bpy.app.timers.register(step, first_interval=0.0)
    except PTreeError as e:
        print(f"ptree: slice not updated: {e}")


def neighbour_layers(s: Sampled):
    """A timer step that restricts the tree to the voxel layers next to an axis slice's, one
    layer a call, in the idle time between events: a slider dragged by a layer then finds its
    plane tree made (restricting one layer of a 128^2 plane costs about 4 ms, a third of a live
    update). None when there is nothing to make (planes at any angle, slabs: no plane trees)."""
    samp = s.plan.sample
    if samp.slice_axis is None or samp.slab > 0 or s.plan.values.get("plane_object"):
        return None
    tree = s.built.tree
    a = pipeline.AXES.index(samp.slice_axis)
    na = int(tree.shape[a])
    j = min(int(float(samp.slice_position) * na), na - 1)
    reach = 1 if int(samp.order) == 0 else 2     # the smoothed conditional mixes 2-3 layers
    todo = [j + d for d in sorted(range(-reach, reach + 1), key=abs) if d and 0 <= j + d < na]

    def step():
        try:
            tree.plane({a: todo.pop(0)})
        except Exception as e:             # never into Blender's timer loop
            print(f"ptree: neighbouring slice layer not prepared: {e}")
            return None
        return 0.0 if todo else None
    return step if todo else None


def _glyph(v):
    if v["glyph"] == "OBJECT":
        if v["glyph_object"] is None:
            raise glyphs.GlyphError("choose a glyph object in the panel, or one of the "
                                    "built-in glyphs")
        return glyphs.glyph_object(v["glyph_object"])
    return glyphs.ensure_glyph(v["glyph"])


def _material(v):
    """The glyphs' material: the Material setting, else the add-on's viridis one."""
    return v.get("glyph_material") or material.ensure_material()


def _apply_glyph_inputs(obj, v, glyph_obj, mat):
    """Set modifier inputs the panel changed since they were last applied, so tweaks made on
    the modifier itself survive a re-scatter."""
    glyph = v["glyph"] if v["glyph"] != "OBJECT" else f"OBJECT:{glyph_obj.name_full}"
    now = {"glyph": glyph, "size": round(float(v["glyph_size"]), 7),
           "scale_by_value": round(float(v["scale_by_value"]), 7), "align_axis": v["align_axis"],
           "material": mat.name_full if mat is not None else ""}
    last = obj.get("ptree_glyph_inputs")
    last = dict(last) if last is not None else {}
    changed = {k for k in now if last.get(k) != now[k]}
    nodes.attach_modifier(
        obj, glyph=glyph_obj if "glyph" in changed or not last else None,
        material=mat if "material" in changed or not last else None,
        size=v["glyph_size"] if "size" in changed else None,
        scale_by_value=v["scale_by_value"] if "scale_by_value" in changed else None,
        align_axis=v["align_axis"] if "align_axis" in changed else None)
    obj["ptree_glyph_inputs"] = now

