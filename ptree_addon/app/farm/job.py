"""A farm job: what every worker needs to compute any of its frames, as plain data (JSON for a
worker process, pickled for Dask). Pure Python.

A frame's outputs are a function of the job's ``key`` (the source, the settings, the add-on's
version) and the frame alone, so the key's hash is the manifest's settings hash, and two runs
with equal hashes write equal bytes.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
from dataclasses import asdict, dataclass, field

from ...settings import table
from ...settings.cli import frame_path   # Blender's # padding (pure: workers need not import batch)

# rows that say how frames are run, never what they are: outside the settings hash
RUN_ROWS = ("frames", "out", "workers", "dask", "blender", "chunk", "retries", "redo")
OUTPUT_KINDS = ("points", "render")


def addon_version() -> str:
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        with open(os.path.join(here, "blender_manifest.toml"), encoding="utf-8") as f:
            m = re.search(r'^version\s*=\s*"([^"]+)"', f.read(), re.M)
        return m.group(1) if m else "unknown"
    except OSError:
        return "unknown"


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def worker_share(values: dict) -> int:
    """How many worker processes share this machine's memory: each frame's scatter gets its
    budget divided by it (the N processes together stay within the budget). A local pool's
    size (``--workers``, 0 = one per core), a local Dask cluster's ``local:N``; 1 for frames
    run in this process and for a remote Dask scheduler (its machines are not this one)."""
    dask = str(values.get("dask") or "")
    if dask:
        head, _, n = dask.partition(":")
        return max(int(n), 1) if head == "local" and n.isdigit() else 1
    n = int(values.get("workers") or 0) or cores()
    return 1 if n == 1 and not values.get("blender") else n


def plain(values: dict) -> dict:
    """Table values as JSON data (vectors as lists, datablocks by name)."""
    out = {}
    for name, v in values.items():
        if isinstance(v, tuple):
            v = list(v)
        elif table.BY_NAME[name].kind == "datablock" and v is not None and not isinstance(v, str):
            v = v.name
        out[name] = v
    return out


@dataclass(frozen=True)
class Job:
    source: dict                     # {"volume"|"object"|"image"|"stack": path or name}
    values: dict                     # every table setting, JSON data, output paths absolute
    frames: tuple                    # every frame of the run, in order
    role: str = "SCATTER"            # or SLICE
    blend: str = ""                  # the .blend a worker opens ("" = an empty scene)
    blender: tuple = ()              # run a worker as this Blender (blender -b); () = this Python
    version: str = field(default_factory=addon_version)

    # ----------------------------------------------------------------------------- outputs
    def outputs(self, frame: int) -> dict:
        """{kind: final path} of a frame."""
        return {k: frame_path(self.values[k], frame) for k in OUTPUT_KINDS if self.values[k]}

    @property
    def patterns(self) -> dict:
        return {k: self.values[k] for k in OUTPUT_KINDS if self.values[k]}

    @property
    def manifest_path(self) -> str:
        from . import manifest
        p = self.patterns
        return manifest.path_for(p.get("points") or p["render"])

    @property
    def made_with(self) -> dict:
        """What shaped the points (the source and the scatter's settings, no output or run
        options): stored in each points file."""
        values = {k: v for k, v in self.values.items()
                  if table.BY_NAME[k].group not in ("output", "farm") and k not in RUN_ROWS}
        return {"source": self.source, "role": self.role, "values": values,
                "version": self.version}

    # ----------------------------------------------------------------------- settings hash
    @property
    def key(self) -> dict:
        """What a frame's outputs depend on besides the frame."""
        values = {k: v for k, v in self.values.items() if k not in RUN_ROWS}
        blend = [self.blend, _stamp(self.blend)] if self.blend else None
        return {"source": self.source, "values": values, "role": self.role, "blend": blend,
                "version": self.version}

    @property
    def settings_hash(self) -> str:
        text = json.dumps(self.key, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    # ------------------------------------------------------------------------ as plain data
    def to_json(self) -> str:
        d = asdict(self)
        d["frames"], d["blender"] = list(self.frames), list(self.blender)
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "Job":
        d = json.loads(text)
        d["frames"], d["blender"] = tuple(d["frames"]), tuple(d["blender"])
        return cls(**d)

    def table_values(self) -> dict:
        """The settings as the pipeline takes them (vectors as tuples; datablocks by name,
        resolved by the worker in its scene)."""
        v = table.defaults()
        for name, x in self.values.items():
            s = table.BY_NAME.get(name)
            if s is not None:
                v[name] = tuple(x) if s.kind == "vector" and x is not None else x
        return v


def _stamp(path):
    try:
        st = os.stat(path)
        return [st.st_size, st.st_mtime_ns]
    except OSError:
        return None


def blender_command(text: str) -> tuple:
    """``--blender`` as an argv prefix: a path, or a command with arguments
    (``"flatpak run org.blender.Blender"``)."""
    return tuple(shlex.split(text)) if text else ()
