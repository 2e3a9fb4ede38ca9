"""The batch's farm entry: ``--frames`` with ``--points`` or ``--render`` (and no ``--out``)
runs here: the job is made, the manifest says which frames are complete already, the rest go in
chunks to this process (``--workers 1``), the local pool (the default: a worker per core) or
Dask (``--dask``); every frame that comes back is recorded, and failures are listed at the end
(exit 1). No bpy here unless the frames run in this process.
"""
from __future__ import annotations

import math
import os
import sys
import time

from ...settings import table
from . import FarmError, manifest
from ...io import outputs
from .job import Job, blender_command, cores, frame_path, plain
from .progress import Progress

FARM_OPTIONS = ("points", "workers", "dask", "blender", "chunk", "retries", "redo")


def wanted(values: dict) -> bool:
    """Whether the batch runs its frames through the farm."""
    return bool(values["frames"]) and not values["out"] and not values.get("usd") \
        and bool(values["points"] or values["render"])


def given(args, names=FARM_OPTIONS) -> list:
    return [n for n in names if getattr(args, n, None) not in (None, False)]


def check(args, values: dict) -> None:
    """Combinations the farm refuses before any work (a SettingsError: exit 2)."""
    opts = [table.BY_NAME[n].options[0] for n in given(args)]
    if opts and not values["frames"]:
        raise table.SettingsError(f"{', '.join(opts)} run(s) a frame range: give --frames A-B "
                                  "(e.g. --frames 1-48, or --frames 1 for one frame)")
    if values["out"] and values["frames"] and opts:
        raise table.SettingsError(f"--out bakes every frame into one .blend in this process: "
                                  f"it does not go with {', '.join(opts)}; write the frames with "
                                  "the farm first, then bake")
    if values.get("usd") and values["frames"] and opts:
        raise table.SettingsError(f"--usd writes every frame into one USD file in this "
                                  f"process: it does not go with {', '.join(opts)}; write the "
                                  "frames with the farm first, then export")
    if values["points"] and not values["points"].lower().endswith(".npz"):
        raise table.SettingsError(f"--points writes numpy .npz files: give a name like "
                                  f"out/glyphs_####.npz, got {values['points']!r}")
    if values["velocity_frames"]:
        from ...settings.cli import parse_frames
        asked, whole = parse_frames(values["frames"]), set(parse_frames(values["velocity_frames"]))
        missing = [f for f in asked if f not in whole]
        if missing:
            raise table.SettingsError(f"--velocity-frames {values['velocity_frames']} must hold "
                                      f"every frame of --frames; it lacks {missing[:5]}")
    if values["dask"] and getattr(args, "workers", None) is not None:
        raise table.SettingsError("--workers sizes the local pool; with --dask the cluster's "
                                  "workers run the frames (--dask local:N for N local ones)")


def make_job(args, values: dict, frames) -> Job:
    v = dict(values)
    for k in ("points", "render"):
        if v[k]:
            v[k] = os.path.abspath(v[k])
    source = {}
    for k in ("volume", "object", "image", "stack"):
        x = getattr(args, k, None)
        if x is not None:
            source[k] = os.path.abspath(x) if k != "object" else x
    blend = ""
    if "bpy" in sys.modules:          # inside Blender (or a wheel that has a file open)
        blend = sys.modules["bpy"].data.filepath or ""
    return Job(source=source, values=plain(v), frames=tuple(frames),
               role="SLICE" if getattr(args, "slice", None) or v.get("plane_object")
               else "SCATTER", blend=blend,
               blender=blender_command(v["blender"]))


def chunks_of(frames, size: int, slots: int) -> list:
    """Consecutive frames in chunks of ``size`` (0: about four chunks per worker, so the
    last chunks balance the load while each chunk still shares its neighbours' samples)."""
    size = int(size) or max(1, math.ceil(len(frames) / (4 * max(1, slots))))
    return [list(frames[i:i + size]) for i in range(0, len(frames), size)]


def run(args, values: dict, frames, out=None, err=None) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        return _run(args, values, frames, out, err)
    except FarmError as e:
        print(f"ptree batch: error: {e}", file=err)
        return 1


def _run(args, values, frames, out, err) -> int:
    from ...io import failures
    job = make_job(args, values, frames)
    if job.values["points"]:
        n = int(values["count"])
        why = failures.unwritable(frame_path(job.values["points"], frames[0]), "--points",
                                  n * 60 + (1 << 16))
        if why:
            print(f"ptree batch: error: {why}", file=err)
            return 1
    m = manifest.Manifest(job.manifest_path)
    entries = {} if values["redo"] else m.frames()
    if m.warning:
        print(f"ptree farm: {m.warning}", file=err)
    h = job.settings_hash
    todo = [f for f in frames if not manifest.complete(entries.get(f), h, job.outputs(f))]
    skipped = len(frames) - len(todo)
    finals = [p for f in frames for p in job.outputs(f).values()]
    outputs.clear_temps(finals)                      # what dead processes of this host left

    backend, slots = _backend(values)
    print(f"ptree farm: {len(frames)} frames, {skipped} already complete ({m.path}), "
          f"{len(todo)} to do on {backend}", file=out)
    progress = Progress(len(frames), skipped, stream=out)
    failed = {}
    t0 = time.perf_counter()

    def on_result(res):
        f = int(res["frame"])
        if res.get("retry"):
            print(f"ptree farm: frame {f}: {res['error']}; retrying it", file=out)
            progress.update(retried=True)
            return
        if res["ok"]:
            m.record({f: {"settings": h, "outputs": res["outputs"], "inputs": res["inputs"],
                          "seconds": round(res.get("seconds", 0.0), 3),
                          "worker": res.get("worker", "")}})
            failed.pop(f, None)
            print(f"ptree batch: frame {f}: {res['glyphs']} glyphs", file=out)
        else:
            failed[f] = res["error"]
        progress.update(bool(res["ok"]))

    setup, overheads = _dispatch(job, todo, values, slots, on_result, out)
    progress.close()
    outputs.clear_temps(finals)
    return _report(frames, failed, progress.done + progress.failed,
                   time.perf_counter() - t0, setup, overheads, out, err)


def _report(frames, failed, ran, wall, setup, overheads, out, err) -> int:
    """The run's closing lines (frames a minute, start-up and task overheads, the failures);
    exit 1 if any frame failed."""
    extra = f"; worker start-up {sum(setup) / len(setup):.2f} s each ({len(setup)})" \
        if setup else ""
    if overheads:
        extra += (f"; a task's overhead besides its frames {1000 * _median(overheads):.0f} ms "
                  f"(median of {len(overheads)})")
    print(f"ptree farm: {ran} frame(s) in {wall:.1f} s "
          f"({60.0 * ran / wall if wall > 0 else 0.0:.1f} frames/min){extra}", file=out)
    for f in sorted(failed):
        print(f"ptree batch: error: frame {f}: {failed[f]}", file=err)
    if failed:
        print(f"ptree batch: error: {len(failed)} of {len(frames)} frames failed: "
              f"{sorted(failed)}", file=err)
        return 1
    return 0


def _backend(values):
    if values["dask"]:
        return f"Dask ({values['dask']})", 0
    n = int(values["workers"]) or cores()
    if n == 1 and not values["blender"]:
        return "this process", 1
    what = f"Blender ({values['blender']})" if values["blender"] else "bpy"
    return f"a pool of {n} {what} worker(s)", n


def _median(xs) -> float:
    xs = sorted(xs)
    n = len(xs)
    return 0.5 * (xs[(n - 1) // 2] + xs[n // 2])


def _dispatch(job, todo, values, slots, on_result, out):
    """Run the frames ``todo``; (the workers' start-up seconds, each task's seconds besides
    its frames)."""
    if not todo:
        return [], []

    def chunked(n):
        chunks = chunks_of(todo, values["chunk"], n)
        print(f"ptree farm: {len(chunks)} chunk(s) of up to {len(chunks[0])} frame(s) on "
              f"{n} worker(s)", file=out)
        return chunks
    if values["dask"]:
        from . import dask_backend
        return dask_backend.run(job, chunked, values["dask"], on_result,
                                int(values["retries"]))
    chunks = chunked(slots)
    if slots == 1 and not values["blender"]:
        from .frames import FrameRunner
        t = time.perf_counter()
        runner = FrameRunner(job, fresh=False)
        setup = [time.perf_counter() - t]
        for c in chunks:
            for f in c:
                on_result(runner.run(f))
        return setup, []
    from .pool import Pool
    pool = Pool(job, slots, retries=int(values["retries"]),
                threads=max(1, cores() // slots))
    pool.run(chunks, on_result)
    return pool.setup_seconds, pool.task_overheads
