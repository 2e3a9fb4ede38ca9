"""What a run has completed, so a re-run resumes: frame -> its outputs' hashes, the hash of the
settings that made them and the input files they were made from.

    {"format": "ptree-manifest-1",
     "frames": {"7": {"settings": "3f2a...", "outputs": {"points": {"path": ..., "sha256": ...},
                                                        "render": {...}},
                      "inputs": {"/seq/fluid_0007.vdb": [size, mtime_ns], ...},
                      "seconds": 1.9, "worker": "host:1234"}}}

A frame is complete when its entry has the current settings hash, every output asked for is
there under the same path with the recorded hash, and its input files are unchanged. Every
update is a locked read-merge-write and an atomic rename, so tasks running at once (Flamenco
tasks on several machines, each its own coordinator) never lose each other's frames. Pure Python.
"""
from __future__ import annotations

import contextlib
import json
import os

from ...io import outputs

FORMAT = "ptree-manifest-1"


def path_for(pattern: str) -> str:
    """The manifest of an output pattern: ``out/glyphs_####.npz`` -> ``out/glyphs.ptree.json``
    (one per pattern, so two jobs writing into one folder keep apart)."""
    d, base = os.path.split(os.path.abspath(pattern))
    stem = os.path.splitext(base)[0].replace("#", "").rstrip("_-. ") or "ptree"
    return os.path.join(d, f"{stem}.ptree.json")


def stamp(path: str):
    """(size, mtime_ns) of an input file, or None when it is missing."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return [int(st.st_size), int(st.st_mtime_ns)]


@contextlib.contextmanager
def _locked(path: str):
    d, base = os.path.split(path)
    lock = open(os.path.join(d, f".{base}.lock"), "a+")
    try:
        try:
            import fcntl
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        except ImportError:          # Windows: one coordinator at a time there
            pass
        yield
    finally:
        lock.close()                 # releases the lock


class Manifest:
    def __init__(self, path: str):
        self.path = os.path.abspath(path)
        self.warning = ""

    def _read(self) -> dict:
        try:
            with open(self.path, encoding="utf-8") as f:
                data = json.load(f)
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as e:
            # a damaged manifest costs a redo, never the run
            self.warning = f"manifest {self.path!r} unreadable ({e}): every frame is redone"
            return {}
        if not isinstance(data, dict) or data.get("format") != FORMAT \
                or not isinstance(data.get("frames"), dict):
            self.warning = f"manifest {self.path!r} is not a {FORMAT} file: every frame is redone"
            return {}
        return data["frames"]

    def frames(self) -> dict:
        """frame (int) -> entry."""
        out = {}
        for k, v in self._read().items():
            try:
                out[int(k)] = v
            except ValueError:
                continue
        return out

    def record(self, entries: dict) -> None:
        """Add or replace the entries {frame: entry}, merged with what others wrote since."""
        with _locked(self.path):
            frames = self._read()
            frames.update({str(int(f)): e for f, e in entries.items()})
            tmp = outputs.temp_path(self.path)
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump({"format": FORMAT, "frames": dict(sorted(frames.items(),
                                                                   key=lambda kv: int(kv[0])))},
                          f, indent=1, sort_keys=True)
            outputs.publish(tmp, self.path)


def complete(entry, settings_hash: str, wanted: dict) -> bool:
    """Whether a manifest ``entry`` makes its frame complete for ``settings_hash`` and the
    outputs ``wanted`` {kind: final path}: same settings, same paths, files whose sha256 is the
    recorded one, inputs unchanged."""
    if not isinstance(entry, dict) or entry.get("settings") != settings_hash:
        return False
    have = entry.get("outputs") or {}
    for kind, path in wanted.items():
        rec = have.get(kind)
        if not isinstance(rec, dict) or rec.get("path") != path or not os.path.isfile(path):
            return False
        try:
            if outputs.sha256(path) != rec.get("sha256"):
                return False
        except OSError:
            return False
    for path, st in (entry.get("inputs") or {}).items():
        if stamp(path) != st:
            return False
    return True
