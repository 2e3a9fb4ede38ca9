"""Glyphs that follow the timeline through a volume sequence.

An output scattered with ``animate`` keeps its settings on the object (``scatter.VALUES_PROP``).
On every frame change the handler gives each such output that frame's glyphs: from its baked
meshes when it has them (no disk, no sampling), else by the scatter service at that frame
(the tree cache keeps recent frames). Glyph ``i`` draws from the same uniform point in every
frame (same seed, count and pattern), so it moves little while the density changes little.

Baking stores one points mesh per frame in the .blend (fake user, named after the output), so a
saved file renders every frame the same on any machine without the volume files; each baked
frame is also an object that the output's ``PTree Baked Frames`` modifier picks by Scene Time
(``draw/baked.py``), so the frames play in a Blender without the add-on too.
"""
from __future__ import annotations

import numpy as np

import bpy
from bpy.app.handlers import persistent

from ...core.errors import PTreeError
from ..draw import baked, output
from ..service import scatter

FRAME_PROP = "ptree_frame"          # on a baked mesh: its frame
BAKED_OF = "ptree_baked_of"         # on a baked mesh: the output object's name
ERROR_PROP = "ptree_frame_error"    # on an output: why the current frame has no glyphs
JUMP = 2.0                          # local glyph spacings per frame beyond which a glyph jumped


def animated_outputs(scene=None):
    objs = [o for o in bpy.data.objects if o.get(scatter.ANIMATE_PROP) and o.get("ptree_output")]
    if scene is not None:
        objs = [o for o in objs if scene in o.users_scene]
    return objs


def baked_name(obj, frame: int) -> str:
    return f"{obj.name} f{int(frame):05d}"


def baked_mesh(obj, frame: int):
    m = bpy.data.meshes.get(baked_name(obj, frame))
    if m is not None and m.get(BAKED_OF) == obj.name and m.get(FRAME_PROP) == int(frame):
        return m
    return None


def frame_sample(context, obj, frame: int):
    """This output's scatter at ``frame``, not written (the tree cache keeps frames)."""
    v = scatter.values_from_json(obj[scatter.VALUES_PROP])
    return scatter.sample(context, v, obj["ptree_output"], output.source_object(obj), frame)


def local_spacing(points, n: int, d: int = 3) -> np.ndarray:
    """Per glyph, the local glyph spacing (N * pdf)^(-1/d) in world units (d = 3 in a volume,
    2 on a slice, where pdf is per area)."""
    with np.errstate(divide="ignore"):
        return (n * points.pdf.astype(np.float64)) ** (-1.0 / d)


def neighbours(frame: int, frames) -> tuple:
    """The frames a velocity at ``frame`` differences against: the asked frames just before
    and after it in ``frames`` (None at an end of the range, or where ``frame`` is not asked),
    so a velocity never reads a frame that was not asked for. With a step (1-48:2) they are
    ``frame`` -+ 2."""
    fs = sorted({int(f) for f in frames})
    frame = int(frame)
    if frame not in fs:
        return None, None
    i = fs.index(frame)
    return (fs[i - 1] if i > 0 else None), (fs[i + 1] if i + 1 < len(fs) else None)


def velocity_at(frame: int, around: tuple, cur, points_of, fps: float, d: int = 3) -> np.ndarray:
    """``velocity`` of ``cur`` (frame ``frame``'s points) against the frames ``around`` it
    (``neighbours``: None at an end of the range), each frame's points from ``points_of(f)``
    (None where it failed), the gaps to them divided out."""
    a, b = around
    return velocity(None if a is None else points_of(a), cur,
                    None if b is None else points_of(b), fps, d,
                    gaps=(frame - a if a is not None else 1, b - frame if b is not None else 1))


def velocity(prev, cur, nxt, fps: float, d: int = 3, gaps=(1, 1)) -> np.ndarray:
    """World velocity per glyph (units per second) by central differences of the same glyph's
    positions in the neighbouring asked frames, ``gaps`` frames before and after (one-sided at
    the ends of the range: ``prev`` or ``nxt`` None; zero for a single frame); zero where a
    glyph jumped: moved more than ``JUMP`` local spacings per frame, which following a flow it
    does not (it crossed a split the density moved over and landed in an unrelated cell)."""
    if fps <= 0 or not np.isfinite(fps):
        raise PTreeError(f"velocity: frames per second must be positive, got {fps!r}")
    if any(int(g) < 1 for g in gaps):
        raise PTreeError(f"velocity: frame gaps must be >= 1, got {gaps!r}")
    p = cur.positions.astype(np.float64)
    n = p.shape[0]
    half = JUMP * local_spacing(cur, n, d)
    steps = []
    for other, sign, gap in ((prev, -1.0, int(gaps[0])), (nxt, 1.0, int(gaps[1]))):
        if other is None or other.positions.shape[0] != n:
            steps.append(None)
            continue
        dp = sign * (other.positions.astype(np.float64) - p) / gap
        ok = np.linalg.norm(dp, axis=1) <= half
        steps.append((dp, ok))
    v = np.zeros((n, 3))
    weight = np.zeros(n)
    for step in steps:
        if step is not None:
            dp, ok = step
            v[ok] += dp[ok]
            weight[ok] += 1.0
    moving = weight > 0
    v[moving] /= weight[moving, None]
    return (v * fps).astype(np.float32)


def _fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def update_frame(context, obj, frame: int, with_velocity: bool) -> None:
    """Give one animated output ``frame``'s glyphs. A frame that cannot be read gets no glyphs
    and a reason on the object (the console says it too); the scene is otherwise untouched."""
    baked = baked_mesh(obj, frame)
    if baked is not None:
        if obj.data != baked:
            obj.data = baked
        return
    try:
        cur = frame_sample(context, obj, frame)
        if with_velocity:
            # the neighbours inside the scene's frame range (what a render -a asks for)
            sc = context.scene

            def points_of(f):
                try:
                    return frame_sample(context, obj, f).points
                except PTreeError:
                    return None
            cur.points.meta["velocity"] = velocity_at(
                frame, neighbours(frame, range(sc.frame_start, sc.frame_end + 1)), cur.points,
                points_of, _fps(sc), _dims(obj))
        scatter.write(context, cur, store=False)
        if ERROR_PROP in obj:
            del obj[ERROR_PROP]
    except PTreeError as e:
        _no_glyphs(obj, frame, str(e))


def _no_glyphs(obj, frame: int, reason: str) -> None:
    old = obj.data
    obj.data = bpy.data.meshes.new(f"{obj.name} (no glyphs)")
    if old is not None and old.users == 0:
        bpy.data.meshes.remove(old)
    obj[ERROR_PROP] = f"frame {frame}: {reason}"
    print(f"ptree: {obj.name}: frame {frame} has no glyphs: {reason}")


@persistent
def on_frame_change(scene, depsgraph=None):
    """Every animated output of the scene follows the frame. Never raises: a handler that
    raises would stop Blender's playback and renders for everyone."""
    objs = animated_outputs(scene)
    if not objs:
        return
    context = bpy.context
    blur = bool(scene.render.use_motion_blur)
    for obj in objs:
        try:
            update_frame(context, obj, scene.frame_current, blur)
        except Exception as e:          # noqa: BLE001 - see the docstring
            print(f"ptree: {obj.name}: frame {scene.frame_current} not updated: {e}")


# ------------------------------------------------------------------------------------ baking
class Bake:
    """Baking one animated output over ``frames``, a frame per ``step()`` (so a modal operator
    can show progress and take Esc between frames). Meshes are built off-scene; ``finish()``
    stores them, ``cancel()`` removes them: a cancelled bake leaves nothing."""

    def __init__(self, context, obj, frames):
        self.context, self.obj = context, obj
        self.frames = list(frames)
        self.fps = _fps(context.scene)
        self.d = _dims(obj)
        self.i = 0
        self.samples, self.failed, self.meshes = {}, {}, {}

    @property
    def done(self) -> bool:
        return self.i >= len(self.frames)

    @property
    def fraction(self) -> float:
        return self.i / max(len(self.frames), 1)

    def _get(self, f):
        if f not in self.samples:
            try:
                self.samples[f] = frame_sample(self.context, self.obj, f).points
            except PTreeError as e:
                self.samples[f] = None
                if f in self.frames:
                    self.failed[f] = str(e)
        return self.samples[f]

    def points_at(self, f):
        """Frame ``f``'s points with their ``velocity`` (None where the frame failed: the
        reason is in ``failed``); the samples of the frames before ``f``'s neighbour are
        dropped, so frames asked in order keep a window of 3."""
        around = neighbours(f, self.frames)      # only the frames asked for: one-sided at ends
        cur = self._get(f)
        if cur is not None:
            cur.meta["velocity"] = velocity_at(f, around, cur, self._get, self.fps, self.d)
        a = around[0]
        for old in [g for g in self.samples if a is not None and g < a]:
            del self.samples[old]
        return cur

    def step(self) -> None:
        f = self.frames[self.i]
        try:
            cur = self.points_at(f)
            if cur is not None:
                mesh = output.build_mesh(baked_name(self.obj, f), cur)
                mesh[FRAME_PROP] = int(f)
                mesh[BAKED_OF] = self.obj.name
                self.meshes[f] = mesh
        except BaseException:
            self.cancel()
            raise
        self.i += 1

    def run(self, progress=None) -> "Bake":
        while not self.done:
            self.step()
            if progress:
                progress(self.fraction)
        return self.finish()

    def cancel(self) -> None:
        for m in self.meshes.values():
            bpy.data.meshes.remove(m)
        self.meshes = {}

    def finish(self) -> "Bake":
        store_bake(self.obj, self.meshes, self.frames, self.context.scene)
        frame = self.context.scene.frame_current
        old = self.obj.data
        if frame in self.meshes and old != self.meshes[frame]:
            self.obj.data = self.meshes[frame]
            if old is not None and old.users == 0:
                bpy.data.meshes.remove(old)
        return self


def _dims(obj) -> int:
    return 2 if obj.get("ptree_output") == "SLICE" else 3


def store_bake(obj, meshes: dict, frames=None, scene=None) -> None:
    """Replace the output's baked frames by ``meshes`` (kept in the .blend by a fake user) and
    make them play without the add-on (``baked.store``: ``frames``, default the meshes' own,
    each its mesh or, where it failed, no glyphs)."""
    clear_bake(obj, keep=set(meshes.values()))
    for mesh in meshes.values():
        mesh.use_fake_user = True
    frames = sorted(meshes) if frames is None else list(frames)
    if frames:
        baked.store(scene or bpy.context.scene, obj, meshes, frames)


def clear_bake(obj, keep=frozenset()) -> int:
    """Remove the output's baked frames (but ``keep``); the frame shown stays, unbaked."""
    baked.clear(obj)
    old = [m for m in bpy.data.meshes if m.get(BAKED_OF) == obj.name and m not in keep]
    for m in old:
        if obj.data == m:
            obj.data = m.copy()           # the current frame stays shown, unbaked
            obj.data.use_fake_user = False
            for key in (FRAME_PROP, BAKED_OF):
                if key in obj.data:
                    del obj.data[key]
        bpy.data.meshes.remove(m)
    return len(old)


@persistent
def on_save(*_args):
    """Before a save, every output says on itself how it plays where the add-on is missing
    (``baked.NOTE_PROP``: baked frames, or what an unbaked animation shows and how to bake).
    Never raises: a failing save handler would stop the save."""
    for obj in bpy.data.objects:
        if obj.get("ptree_output") and obj.library is None:
            try:
                baked.describe(obj, bool(obj.get(scatter.ANIMATE_PROP)))
            except Exception as e:          # noqa: BLE001 - see the docstring
                print(f"ptree: {obj.name}: no playback note: {e}")


_HANDLERS = (("frame_change_post", on_frame_change), ("save_pre", on_save))


def register():
    for name, fn in _HANDLERS:
        if fn not in getattr(bpy.app.handlers, name):
            getattr(bpy.app.handlers, name).append(fn)


def unregister():
    for name, fn in _HANDLERS:
        if fn in getattr(bpy.app.handlers, name):
            getattr(bpy.app.handlers, name).remove(fn)
