"""Many frames, many machines: the batch over a frame range on a local pool of processes, a Dask
cluster or a Flamenco farm.

One frame is one pure task: its outputs (the ``--points`` arrays, the ``--render`` picture)
depend only on the settings, the seed and the frame, so any worker, in any order, with any
number of workers, writes the same bytes. Each output is written under a temporary name and
renamed when complete; a manifest (frame -> output hashes, settings hash) lets a re-run skip
what is complete and redo the rest.

    outputs   temporary names, atomic renames, hashes          (pure Python)
    points    the .npz of a frame's points and attributes      (numpy)
    manifest  what is complete, for resuming                   (pure Python)
    job       the job: its argv, frames, outputs, settings hash (pure Python)
    frames    one process's scene and its frames               (bpy, in a worker)
    worker    the worker process: frames in, results out       (bpy)
    pool      the local pool of worker processes (the default)  (pure Python)
    dask      the Dask backend (``distributed``, optional)      (pure Python + distributed)
    progress  the progress line                                 (pure Python)
    run       the batch's entry: plan, resume, dispatch, report (pure Python)
    flamenco/ptree_glyphs.js  the Flamenco job type

Only ``frames`` and ``worker`` import bpy, and only when a frame is run: the coordinating
process (and a Dask client) needs numpy at most.
"""
from ...core.errors import PTreeError


class FarmError(PTreeError):
    """A farm run cannot go on: a bad option, an unreachable scheduler, a worker that cannot
    start. Expected failures, shown as one line (never a traceback)."""
