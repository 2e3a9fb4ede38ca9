"""One process's scene for a job, set up once, and its frames: the bpy half of a farm task.

A ``FrameRunner`` opens the job's scene (an empty one, or the job's .blend), registers the
add-on, adds the source as the batch does, and then runs any frame asked of it, in any order:

* the frame's scatter is ``scatter.sample`` at that frame, with the job's settings: the same
  call, so the same points, as the panel, the frame handler and the in-process batch make;
* its ``velocity`` comes from the same glyph's positions in the job's neighbouring frames
  (``animation.neighbours``: the frames just before and after it in the job's range, sampled
  too, one-sided at the ends; never a frame the job did not ask for): a frame's result never
  depends on which frames a worker ran before it; the last few samples are kept, so a run of
  consecutive frames samples each once;
* ``--points``: the arrays (``farm.points``); ``--render``: the output written into the scene
  and rendered; each output under a temporary name, renamed when complete.

The frame handler is off in a worker (``animation.unregister``): the runner gives the output
each frame's glyphs itself, once. Expected failures of a frame (a missing or corrupt file, a
grid that is not there) are its result, not an exception.
"""
from __future__ import annotations

import os
import time
from argparse import Namespace
from collections import OrderedDict

from ...settings import table
from ...core.errors import PTreeError
from . import manifest
from ...io import outputs, points
from ...io import memory
from .job import Job, worker_share

KEEP = 4                          # samples kept: a frame and its two neighbours, and one more
PAUSE_ENV = "PTREE_FARM_TEST_PAUSE"     # seconds to hold a finished temp file before its rename
                                        # (the tests kill a worker mid-frame with it)


class FrameRunner:
    def __init__(self, job: Job, fresh: bool = True):
        import bpy
        import ptree_addon
        from .. import scene_source
        from ...blender.time import animation
        from ...blender.service import scatter
        self.bpy, self.job = bpy, job
        self._scatter, self._animation = scatter, animation
        if fresh:
            if job.blend:
                bpy.ops.wm.open_mainfile(filepath=job.blend)
            else:
                bpy.ops.wm.read_factory_settings(use_empty=True)
        elif not bpy.data.filepath:
            bpy.ops.wm.read_factory_settings(use_empty=True)
        if not hasattr(bpy.types.Scene, "ptree"):
            ptree_addon.register()
        animation.unregister()
        self.scene = bpy.context.scene
        v = job.table_values()
        # the processes of a pool share the machine: each frame gets its share of the budget
        v["budget"] = memory.share_gib(v["budget"], worker_share(job.values))
        args = Namespace(**{k: job.source.get(k) for k in ("volume", "object", "image", "stack")})
        scene_source.set_source(bpy, self.scene, args, v)
        for row in table.SETTINGS:
            if row.kind == "datablock" and isinstance(v[row.name], str):
                v[row.name] = scatter.datablock(row, v[row.name])
        self.values = v
        from ...settings.cli import parse_frames
        vf = v.get("velocity_frames")
        self.velocity_frames = tuple(parse_frames(vf)) if vf else job.frames
        self.volume = bpy.context.view_layer.objects.active \
            if table.kinds.get(v["source"]).active_object else None
        self.fps = self.scene.render.fps / self.scene.render.fps_base
        self.dims = 2 if job.role == "SLICE" else 3
        self._samples = OrderedDict()
        self.pause = float(os.environ.get(PAUSE_ENV, 0) or 0)

    # ------------------------------------------------------------------------------ samples
    def _sample(self, frame: int):
        """(Sampled or None, error text) of a frame, kept for its neighbours."""
        if frame in self._samples:
            self._samples.move_to_end(frame)
            return self._samples[frame]
        try:
            got = (self._scatter.sample(self.bpy.context, self.values, self.job.role,
                                        self.volume, frame=frame), "")
        except PTreeError as e:
            got = (None, str(e))
        self._samples[frame] = got
        while len(self._samples) > KEEP:
            self._samples.popitem(last=False)
        return got

    def _inputs(self, frames) -> dict:
        """{file: stamp} of the volume files the frames read (for the manifest)."""
        if self.volume is None or getattr(self.volume.data, "packed_file", None) is not None:
            return {}          # a packed volume has no file; a smoke domain's are its cache's
        from ...blender.read import volume_read
        out = {}
        for f in frames:
            try:
                path = volume_read.volume_file(self.volume, f)[0]
            except PTreeError:
                continue
            if path:
                out[path] = manifest.stamp(path)
        return out

    # ------------------------------------------------------------------------------- frames
    def run(self, frame: int) -> dict:
        """Compute and write one frame; its result (plain data)."""
        t0 = time.perf_counter()
        frame = int(frame)
        res = {"frame": frame, "ok": False, "error": "", "outputs": {}, "inputs": {},
               "glyphs": 0, "worker": f"{outputs.host()}:{os.getpid()}"}
        cur, why = self._sample(frame)
        if cur is None:
            res["error"] = why
            return self._done(res, t0)
        # the job's neighbouring frames only (one-sided at the ends of the range); a farm task's
        # chunk differences against the whole animation's (--velocity-frames), as one run would
        def points_of(f):
            s = self._sample(f)[0]
            return s.points if s is not None else None
        a, b = around = self._animation.neighbours(frame, self.velocity_frames)
        pts = cur.points
        pts.meta["velocity"] = self._animation.velocity_at(frame, around, pts, points_of,
                                                           self.fps, self.dims)
        finals = self.job.outputs(frame)
        try:
            if "points" in finals:
                arrays = points.arrays_of(pts, frame, cur.plan.values["glyph_size"],
                                          self.job.made_with)
                res["outputs"]["points"] = self._write_points(finals["points"], arrays)
            if "render" in finals:
                res["outputs"]["render"] = self._render(cur, frame, finals["render"])
        except PTreeError as e:
            res["error"] = str(e)
            return self._done(res, t0)
        except OSError as e:
            from ...io import failures
            res["error"] = failures.failure_text(e, "writing the outputs")
            return self._done(res, t0)
        res.update(ok=True, glyphs=int(pts.positions.shape[0]),
                   inputs=self._inputs([f for f in (a, frame, b) if f is not None]))
        return self._done(res, t0)

    @staticmethod
    def _done(res, t0):
        res["seconds"] = time.perf_counter() - t0
        return res

    def _hold(self):
        if self.pause:
            time.sleep(self.pause)

    def _write_points(self, final: str, arrays: dict) -> dict:
        tmp = outputs.temp_path(final)
        try:
            with open(tmp, "wb") as f:
                f.write(points.encode(arrays))
            self._hold()
            return {"path": final, "sha256": outputs.publish(tmp, final)}
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)

    def _render(self, cur, frame: int, final: str) -> dict:
        from ...blender.service import render
        obj, _ = self._scatter.write(self.bpy.context, cur, store=False)
        self.scene.frame_set(frame)
        v = self.values
        kw = dict(resolution=tuple(v["resolution"]), engine=v["engine"], view=v["view"])
        if "legend" in table.BY_NAME:
            kw["legend"] = v["legend"]
        tmp = outputs.temp_path(final)
        _reproducible(self.scene)
        try:
            render.workbench(self.bpy.context, obj, tmp, **kw)
            self._hold()
            return {"path": final, "sha256": outputs.publish(tmp, final)}
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)


def _reproducible(scene) -> None:
    """No render time or date in the picture's metadata: a frame is the same bytes whenever and
    wherever it is rendered."""
    r = scene.render
    for name in ("use_stamp_date", "use_stamp_time", "use_stamp_render_time",
                 "use_stamp_memory", "use_stamp_hostname", "use_stamp_filename"):
        if hasattr(r, name):
            setattr(r, name, False)
