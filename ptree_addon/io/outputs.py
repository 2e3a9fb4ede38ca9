"""Outputs written whole or not at all: a temporary name beside the final one, renamed when
complete, so a worker killed mid-write never leaves a partial file under the final name.

The temporary name keeps the extension (Blender appends one to a render path without it) and
says which process on which host wrote it (``.glyphs_0007.npz.ptree-tmp-host-1234.npz``), so a
coordinator can clear what a dead worker left. Pure Python.
"""
from __future__ import annotations

import glob
import hashlib
import os
import re
import socket

TAG = ".ptree-tmp-"


def host() -> str:
    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname() or "host")


def temp_path(final: str, pid: int = None) -> str:
    """Where a process writes ``final`` before renaming it."""
    d, base = os.path.split(final)
    ext = os.path.splitext(base)[1]
    return os.path.join(d, f".{base}{TAG}{host()}-{os.getpid() if pid is None else pid}{ext}")


def publish(temp: str, final: str) -> str:
    """Make the complete file ``temp`` the file ``final`` in one step (flushed to disk first,
    so a crash after the rename cannot leave it short). Returns its sha256."""
    with open(temp, "rb+") as f:
        os.fsync(f.fileno())
    digest = sha256(temp)
    os.replace(temp, final)
    return digest


def sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def temps(final: str) -> list:
    """Temporary files of ``final`` left by any process."""
    d, base = os.path.split(final)
    return glob.glob(os.path.join(glob.escape(d), f".{glob.escape(base)}{TAG}*"))


def _pid(temp: str):
    m = re.search(re.escape(TAG) + re.escape(host()) + r"-(\d+)", os.path.basename(temp))
    return int(m.group(1)) if m else None


def _alive(pid: int) -> bool:
    """Whether process ``pid`` of this host still runs (a zombie, ended but not reaped, as an
    orphaned worker can stay where nothing reaps orphans, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def clear_temps(finals, pid: int = None, dead_only: bool = True) -> int:
    """Remove the temporary files of the outputs ``finals``: those of process ``pid`` on this
    host, or (``pid`` None) those of processes of this host that are gone (every one when not
    ``dead_only``: nothing of the job can still be writing). Returns how many."""
    n = 0
    for final in finals:
        for t in temps(final):
            owner = _pid(t)
            if pid is not None and owner != pid:
                continue
            if pid is None and dead_only and (owner is None or _alive(owner)):
                continue
            try:
                os.unlink(t)
                n += 1
            except FileNotFoundError:
                pass
    return n
