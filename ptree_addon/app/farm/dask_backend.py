"""The Dask backend: one task per chunk of frames on an existing Dask cluster
(``--dask tcp://HOST:PORT``) or on a ``distributed.LocalCluster`` started for the run
(``--dask local:N``). ``distributed`` is an optional extra (``pip install .[farm]``), imported
only here and only when asked for; Blender never needs it.

A task runs its frames in a worker process of the bpy wheel (``pool.WorkerProcess``) that the
Dask worker starts on its first task of the job and keeps for the next ones, so Blender's
start-up and the scene set-up are paid once per Dask worker thread, not once per task. A Dask
worker that dies takes its frame process with it (that process ends when its parent is gone);
the scheduler gives the task to another worker (its ``allowed-failures``), and a task whose
frame process died is retried (``retries``). Outputs are written under temporary names and
renamed, so a task run twice writes the same bytes once.
"""
from __future__ import annotations

import atexit
import os
import threading
import uuid

from . import FarmError
from ...io import outputs
from .job import Job

_IDLE = {}                 # in a Dask worker: job hash -> idle frame processes
_LOCK = threading.Lock()


def _distributed():
    try:
        import distributed
    except ImportError:
        raise FarmError("--dask needs the 'distributed' package: pip install "
                        "'ptree_addon[farm]' (or pip install distributed)") from None
    return distributed


def connect(spec: str):
    """(client, cluster or None) for ``tcp://HOST:PORT`` or ``local:N``."""
    distributed = _distributed()
    if spec.startswith("local:"):
        try:
            n = int(spec[len("local:"):])
        except ValueError:
            n = 0
        if n < 1:
            raise FarmError(f"--dask local:N takes a number of workers >= 1, got {spec!r}")
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=None)
        return distributed.Client(cluster), cluster
    try:
        return distributed.Client(spec, timeout="20s"), None
    except (OSError, TimeoutError) as e:
        raise FarmError(f"cannot reach the Dask scheduler at {spec!r}: {e}; start one with "
                        "`dask scheduler` and workers with `dask worker tcp://HOST:8786`") \
            from None


def threads(client) -> int:
    """Task slots of the cluster (worker threads), at least 1."""
    info = client.scheduler_info()
    return max(1, sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()))


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def thread_shares(client) -> dict:
    """Worker address -> the threads each of its frame processes may use: the host's cores
    shared out among the task slots of all the workers on that host (so two frame processes
    on two cores do not each spread over both)."""
    workers = client.scheduler_info().get("workers", {})
    try:
        cpus = client.run(_cpus)
    except Exception:          # noqa: BLE001 - no figure: no limit
        return {}
    slots = {}
    for w in workers.values():
        slots[w.get("host")] = slots.get(w.get("host"), 0) + int(w.get("nthreads", 1))
    return {a: max(1, int(cpus.get(a, 1)) // max(1, slots[w.get("host")]))
            for a, w in workers.items()}


def run(job: Job, chunked, spec: str, on_result, retries: int = 2):
    """Submit one task per chunk (``chunked(worker threads)`` makes them) and hand every
    frame's result to ``on_result`` as the tasks finish. A task that fails for good fails its
    frames, with the reason. Returns (frame processes' start-up seconds, each task's seconds
    in its Dask worker besides its frames and that start-up)."""
    distributed = _distributed()
    client, cluster = connect(spec)
    try:
        chunks = chunked(threads(client))
        shares = thread_shares(client)
        stats = []
        text = job.to_json()
        # a run's own keys: a task of an earlier run still held by the scheduler is not reused
        token = f"{job.settings_hash[:12]}-{uuid.uuid4().hex[:8]}"
        futures = {}
        for chunk in chunks:
            key = f"ptree-frames-{token}-{chunk[0]}-{chunk[-1]}-{len(chunk)}"
            futures[client.submit(run_chunk, text, list(chunk), shares, key=key,
                                  retries=retries, pure=False)] = chunk
        for fut in distributed.as_completed(list(futures)):
            chunk = futures[fut]
            try:
                got = fut.result()
            except Exception as e:   # noqa: BLE001 - KilledWorker, our FarmError, anything
                why = _task_failure(e)
                for f in chunk:
                    on_result({"frame": f, "ok": False, "outputs": {}, "inputs": {},
                               "error": why})
                continue
            stats.append(got)
            for res in got["results"]:
                on_result(res)
        return ([g["startup"] for g in stats if g["startup"] is not None],
                [g["seconds"] - (g["startup"] or 0.0) - sum(r.get("seconds", 0.0)
                                                             for r in g["results"])
                 for g in stats])
    finally:
        try:
            client.run(stop_frame_processes, job.settings_hash)
        except Exception:            # noqa: BLE001 - the cluster may be gone already
            pass
        client.close()
        if cluster is not None:
            cluster.close()


def _task_failure(e: BaseException) -> str:
    name = type(e).__name__
    if name == "KilledWorker":
        return f"every Dask worker that ran it died ({e})"
    return f"its Dask task failed: {e}"


# --------------------------------------------------------------- in the Dask worker process
def run_chunk(job_text: str, frames, shares=None) -> dict:
    """A Dask task: run ``frames`` of the job in this Dask worker's frame process (started on
    the job's first task, kept for the next; with this worker's share of ``shares`` threads).
    Returns the frames' results and the task's seconds (and the frame process's start-up when
    this task started it)."""
    import time
    from .pool import WorkerDied, WorkerProcess
    t0 = time.perf_counter()
    startup = None
    job = Job.from_json(job_text)
    key = job.settings_hash
    with _LOCK:
        idle = _IDLE.setdefault(key, [])
        proc = idle.pop() if idle else None
    if proc is None:
        threads = 0
        if shares:
            try:
                threads = shares.get(distributed_worker_address(), 0)
            except ValueError:       # not in a Dask worker (called directly)
                threads = 0
        proc = WorkerProcess(job, threads)
        try:
            startup = proc.start()
        except WorkerDied as e:
            proc.kill()
            raise FarmError(f"the frame process did not start: {e}") from None
    results = []
    try:
        proc.run(frames, results.append)
    except WorkerDied as e:
        done = {r["frame"] for r in results}
        outputs.clear_temps([p for f in frames if f not in done
                             for p in job.outputs(f).values()], proc.pid)
        proc.kill()
        raise FarmError(f"the frame process died: {e}") from None
    except BaseException:
        proc.kill()
        raise
    with _LOCK:
        _IDLE.setdefault(key, []).append(proc)
    return {"results": results, "seconds": time.perf_counter() - t0, "startup": startup}


def distributed_worker_address() -> str:
    from distributed import get_worker
    return get_worker().address


def stop_frame_processes(key: str = None) -> int:
    """End the idle frame processes of a job (all jobs: ``key`` None); how many."""
    with _LOCK:
        keys = [key] if key is not None else list(_IDLE)
        procs = [p for k in keys for p in _IDLE.pop(k, [])]
    for p in procs:
        p.stop()
    return len(procs)


atexit.register(stop_frame_processes)
