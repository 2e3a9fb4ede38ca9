"""A farm worker process: it connects to its coordinator, takes the job, sets its scene up once
(``frames.FrameRunner``: Blender started, the add-on loaded, the source added) and then runs
chunk after chunk of frames, sending each frame's result as soon as it is written.

    python -m ptree_addon.app.farm.worker --connect 127.0.0.1:PORT --key HEX           # bpy wheel
    blender -b --factory-startup -P ptree_addon/app/farm/worker.py -- --connect ... --key ...

Messages (``multiprocessing.connection``, authenticated by the key): coordinator -> worker
``{"type": "job", "job": JSON}``, ``{"type": "frames", "frames": [...]}``, ``{"type": "stop"}``;
worker -> coordinator ``ready`` (or ``fatal``), one ``frame`` per frame, ``chunk_done``. A worker
whose coordinator goes (its parent dies, the connection closes) or that idles ``IDLE`` seconds
ends itself: a killed coordinator leaves no worker behind.
"""
import argparse
import os
import sys
import threading
import time
import traceback

IDLE = 600.0


def _import_addon():
    try:
        import ptree_addon  # noqa: F401
    except ImportError:      # run as a script (blender -P ptree_addon/app/farm/worker.py)
        here = os.path.dirname(os.path.abspath(__file__))
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(here))))


def _watch_parent(parent: int) -> None:
    """End this process when its parent is gone (reparented: getppid changes)."""
    def watch():
        while True:
            if os.getppid() != parent:
                os._exit(3)
            time.sleep(0.5)
    threading.Thread(target=watch, daemon=True, name="ptree-farm-parent").start()


def serve(conn) -> int:
    """The worker's loop over one connection; returns the exit code."""
    from ptree_addon.core.errors import PTreeError
    from ptree_addon.app.farm.job import Job
    msg = conn.recv()
    if msg.get("type") != "job":
        return 2
    t0 = time.perf_counter()
    try:
        from ptree_addon.app.farm.frames import FrameRunner
        runner = FrameRunner(Job.from_json(msg["job"]), fresh=True)
    except PTreeError as e:
        conn.send({"type": "fatal", "error": str(e)})
        return 1
    except Exception:          # noqa: BLE001 - reported to the coordinator, which says it
        conn.send({"type": "fatal", "error": traceback.format_exc(limit=6)})
        return 1
    conn.send({"type": "ready", "seconds": time.perf_counter() - t0, "pid": os.getpid()})
    while True:
        if not conn.poll(IDLE):
            return 0
        msg = conn.recv()
        if msg.get("type") != "frames":
            return 0
        for f in msg["frames"]:
            try:
                res = runner.run(f)
            except Exception:  # noqa: BLE001 - an unexpected failure fails this frame only
                res = {"frame": int(f), "ok": False, "outputs": {}, "inputs": {},
                       "error": "unexpected error: " + traceback.format_exc(limit=6)}
            conn.send({"type": "frame", "result": res})
        conn.send({"type": "chunk_done"})


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    p = argparse.ArgumentParser(prog="ptree farm worker")
    p.add_argument("--connect", required=True, metavar="HOST:PORT")
    p.add_argument("--key", required=True, metavar="HEX")
    p.add_argument("--parent", type=int, default=0, help="end when this process is gone")
    a = p.parse_args(argv)
    _import_addon()
    from multiprocessing.connection import Client
    if a.parent:
        _watch_parent(a.parent)
    host, _, port = a.connect.rpartition(":")
    conn = Client((host, int(port)), authkey=bytes.fromhex(a.key))
    from ptree_addon.app.farm.pool import no_delay
    no_delay(conn)
    try:
        return serve(conn)
    except (EOFError, OSError):     # the coordinator went away
        return 0
    finally:
        conn.close()


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)       # as batch.py: skip a teardown the bpy wheel can hang in
