"""The local pool (the default): N worker processes on this machine, each started once and kept
for chunk after chunk of frames (Blender, the add-on and the tree cache stay loaded), so a
frame costs its own work and no start-up.

A worker is this Python with bpy (``python -m ptree_addon.app.farm.worker``) or, with
``--blender PATH``, ``blender -b -P ptree_addon/app/farm/worker.py``. If a worker dies (killed,
out of memory, a crash inside Blender), the frames of its chunk that had not come back are put
at the head of the queue for another worker, up to ``retries`` times each; what it left under
temporary names is removed; a new worker takes its place. Pure Python (subprocess, sockets).
"""
from __future__ import annotations

import os
import secrets
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from multiprocessing.connection import Listener

from . import FarmError
from ...io import outputs
from .job import Job

STARTUP = 300.0          # seconds a worker may take to start Blender and set its scene up
_WORKER_PY = os.path.join(os.path.dirname(os.path.abspath(__file__)), "worker.py")
_ADDON_PARENT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))))


class WorkerDied(Exception):
    """The worker process ended (or its connection broke) before its chunk was done."""


def _signal_text(code) -> str:
    if code is None:
        return "its connection broke"
    if code < 0:
        import signal
        try:
            return f"it was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"it was killed by signal {-code}"
    return f"it exited with code {code}"


def worker_command(job: Job, address: str, key: str, parent: int) -> list:
    tail = ["--connect", address, "--key", key]
    if job.blender:
        # its parent is not us where the command is a wrapper: the connection tells instead
        return list(job.blender) + ["-b", "--factory-startup", "--python-exit-code", "1",
                                    "-P", _WORKER_PY, "--"] + tail
    return [sys.executable, "-m", "ptree_addon.app.farm.worker"] + tail + ["--parent",
                                                                      str(parent)]


def worker_env(threads: int = 0) -> dict:
    """The environment of a worker: this add-on importable, and ``threads`` threads for the
    numeric libraries and the software GL renderer when the cores are shared out."""
    env = dict(os.environ)
    # a Dask nanny sets this for its worker (and so for us, its child) to hand memory back
    # sooner; it also turns off glibc's adaptive mmap threshold, so every large array gets
    # fresh pages: 6-8x the page faults and twice the system time of a frame, measured
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    paths = [_ADDON_PARENT] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    if threads:
        for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                     "LP_NUM_THREADS"):
            env.setdefault(name, str(threads))
    return env


def no_delay(conn) -> None:
    """Send small messages at once (TCP_NODELAY): a frame's result would otherwise wait ~40 ms
    for Nagle's algorithm and the peer's delayed acknowledgement."""
    import socket
    try:
        s = socket.socket(fileno=os.dup(conn.fileno()))
        try:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        finally:
            s.close()
    except OSError:
        pass


class WorkerProcess:
    """One worker process, its connection and its log."""

    def __init__(self, job: Job, threads: int = 0):
        self.job = job
        self.key = secrets.token_hex(16)
        self.listener = Listener(("127.0.0.1", 0), authkey=bytes.fromhex(self.key))
        host, port = self.listener.address
        fd, self.log_path = tempfile.mkstemp(prefix="ptree-farm-worker-", suffix=".log")
        self.log = os.fdopen(fd, "w")
        cmd = worker_command(job, f"{host}:{port}", self.key, os.getpid())
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log,
                                         stderr=subprocess.STDOUT, env=worker_env(threads))
        except OSError as e:
            self.listener.close()
            raise FarmError(f"cannot start a worker ({cmd[0]!r}): {e.strerror or e}") from None
        self.conn = None
        self.setup_seconds = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _accept(self, timeout: float) -> None:
        got = {}

        def accept():
            try:
                got["conn"] = self.listener.accept()
            except Exception as e:      # noqa: BLE001 - closed below, or a bad key
                got["error"] = e
        t = threading.Thread(target=accept, daemon=True)
        t.start()
        end = time.monotonic() + timeout
        while t.is_alive() and time.monotonic() < end and self.proc.poll() is None:
            t.join(0.05)
        if "conn" not in got:
            self.listener.close()
            self.kill()
            raise WorkerDied(f"the worker did not connect: {self._why()}")
        self.conn = got["conn"]
        no_delay(self.conn)
        self.listener.close()

    def start(self, timeout: float = STARTUP) -> float:
        """Connect, hand over the job, wait for the scene to be set up; its seconds."""
        t0 = time.perf_counter()
        self._accept(timeout)
        try:
            self.conn.send({"type": "job", "job": self.job.to_json()})
            if not self.conn.poll(timeout):
                raise WorkerDied("the worker did not set its scene up in time")
            msg = self.conn.recv()
        except (EOFError, OSError):
            raise WorkerDied(f"the worker ended while starting: {self._why()}") from None
        if msg.get("type") == "fatal":
            self.kill()
            raise FarmError(f"a worker could not set the job up: {msg['error'].strip()}")
        self.setup_seconds = time.perf_counter() - t0
        return self.setup_seconds

    def run(self, frames, on_result) -> None:
        """Run a chunk; ``on_result(result)`` for each frame as it comes back."""
        try:
            self.conn.send({"type": "frames", "frames": [int(f) for f in frames]})
            while True:
                while not self.conn.poll(1.0):
                    if self.proc.poll() is not None and not self.conn.poll(0):
                        raise WorkerDied(self._why())
                msg = self.conn.recv()
                if msg["type"] == "frame":
                    on_result(msg["result"])
                elif msg["type"] == "chunk_done":
                    return
        except (EOFError, OSError):
            raise WorkerDied(self._why()) from None

    def _why(self) -> str:
        try:
            code = self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            code = None
        text = _signal_text(code)
        tail = self.log_tail()
        return text + (f"; its last output: {tail}" if tail and code not in (None, -9) else "")

    def log_tail(self, n: int = 400) -> str:
        try:
            self.log.flush()
            with open(self.log_path, errors="replace") as f:
                return " ".join(f.read()[-n:].split())
        except OSError:
            return ""

    def stop(self, timeout: float = 10.0) -> None:
        try:
            if self.conn is not None:
                self.conn.send({"type": "stop"})
        except OSError:
            pass
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
        self.close()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        self.close()

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
        if not self.log.closed:
            self.log.close()
        if os.path.exists(self.log_path):
            os.unlink(self.log_path)


class Pool:
    """Run chunks of frames on ``workers`` worker processes; ``on_result`` (called under a lock,
    from the pool's threads) gets every frame's result, a lost frame's too.

    A worker takes the chunk after its last one when it is still to do (the samples of the
    frames at the seam are kept, so they are not drawn twice for the velocities), else the
    middle of the longest run of chunks nobody has taken, so the workers stay apart; frames a
    dead worker left go first."""

    def __init__(self, job: Job, workers: int, retries: int = 2, threads: int = 0):
        self.job, self.n, self.retries, self.threads = job, max(1, int(workers)), retries, threads
        self.lock = threading.Condition()
        self.queue = deque()              # frames to retry, first
        self.chunks, self.left, self.running = [], set(), set()
        self.busy = 0
        self.attempts = {}
        self.fatal = None
        self.setup_seconds = []           # each worker's start-up
        self.task_overheads = []          # each chunk's seconds besides its frames' own

    def run(self, chunks, on_result) -> None:
        self.on_result = on_result
        self.chunks = [list(c) for c in chunks if c]
        self.left = set(range(len(self.chunks)))
        threads = [threading.Thread(target=self._slot, daemon=True, name=f"ptree-farm-{i}")
                   for i in range(min(self.n, len(self.chunks)))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if self.fatal is not None:
            raise self.fatal

    def _pick(self, last):
        if last is not None and last + 1 in self.left:
            return last + 1
        runs = []
        for i in sorted(self.left):
            if runs and runs[-1][-1] == i - 1:
                runs[-1].append(i)
            else:
                runs.append([i])
        run = max(runs, key=len)
        # nobody will run into this run from the chunk before it: start at its start
        return run[0] if run[0] - 1 not in self.running else run[len(run) // 2]

    def _take(self, last):
        """(chunk index or None for a retry, frames) for a slot whose last chunk was ``last``;
        None when there is nothing left to do."""
        with self.lock:
            while not self.queue and not self.left and self.busy and self.fatal is None:
                self.lock.wait(0.5)
            if (not self.queue and not self.left) or self.fatal is not None:
                self.lock.notify_all()
                return None
            self.busy += 1
            if self.queue:
                return None, self.queue.popleft()
            i = self._pick(last)
            self.left.discard(i)
            self.running.add(i)
            return i, self.chunks[i]

    def _slot(self) -> None:
        worker, last = None, None
        try:
            while True:
                got_chunk = self._take(last)
                if got_chunk is None:
                    return
                index, chunk = got_chunk
                last = index if index is not None else last
                done = set()
                try:
                    if worker is None:
                        worker = WorkerProcess(self.job, self.threads)
                        self.setup_seconds.append(worker.start())

                    own = []

                    def got(res, done=done, own=own):
                        done.add(int(res["frame"]))
                        own.append(res.get("seconds", 0.0))
                        with self.lock:
                            self.on_result(res)
                    t = time.perf_counter()
                    worker.run(chunk, got)
                    self.task_overheads.append(time.perf_counter() - t - sum(own))
                except WorkerDied as e:
                    pid = worker.pid if worker is not None else None
                    never = worker is not None and worker.setup_seconds is None
                    if worker is not None:
                        worker.kill()
                    worker = None
                    if never and not self.setup_seconds:    # no worker could ever start
                        with self.lock:
                            self.fatal = self.fatal or FarmError(f"the workers cannot start: {e}")
                            self.queue.clear()
                            self.left.clear()
                        return
                    self._lost([f for f in chunk if f not in done], str(e), pid)
                except FarmError as e:
                    with self.lock:
                        self.fatal = self.fatal or e
                        self.queue.clear()
                        self.left.clear()
                    return
                finally:
                    with self.lock:
                        self.busy -= 1
                        self.running.discard(index)
                        self.lock.notify_all()
        finally:
            if worker is not None:
                worker.stop()

    def _lost(self, frames, why: str, pid) -> None:
        """The frames a dead worker had not finished: retried, or failed after ``retries``."""
        if pid is not None:
            outputs.clear_temps([p for f in frames for p in self.job.outputs(f).values()], pid)
        again = []
        with self.lock:
            for f in frames:
                self.attempts[f] = self.attempts.get(f, 0) + 1
                if self.attempts[f] > self.retries:
                    self.on_result({"frame": f, "ok": False, "outputs": {}, "inputs": {},
                                    "error": f"its worker died {self.attempts[f]} times ({why})"})
                else:
                    again.append(f)
                    self.on_result({"frame": f, "retry": True, "error": why})
            if again:
                self.queue.appendleft(again)
            self.lock.notify_all()
