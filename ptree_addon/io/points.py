"""A frame's glyph points and every point attribute as named arrays in a numpy ``.npz``.

    data = numpy.load("glyphs_0007.npz", allow_pickle=False)
    data["positions"]   # (N, 3) float32, world units
    data["value"], data["pdf"], data["scale"]           # (N,) float32
    data["direction"], data["velocity"]                 # (N, 3) float32 (velocity: units/s)
    data["ptree_id"]    # (N,) int32: glyph i keeps its id, and its uniform point, every frame
    data["frame"], data["glyph_size"], data["settings"] # the frame, the glyph size, JSON settings

The file is what ``numpy.savez`` writes (an uncompressed zip of ``.npy`` members), but made
byte-for-byte reproducible: members in a fixed order with a fixed timestamp, so the same frame
gives the same bytes on any worker (the manifest and the farm tests compare hashes). Written to
a temporary name and renamed when complete (``outputs``). numpy only; no bpy.
"""
from __future__ import annotations

import io
import json
import os
import zipfile

import numpy as np

from ..core.errors import PTreeError
from . import outputs

FORMAT = "ptree-points-1"
# name -> (dtype, columns): the per-point arrays, in file order
POINT_ARRAYS = {"positions": ("float32", 3), "value": ("float32", 0), "pdf": ("float32", 0),
                "direction": ("float32", 3), "scale": ("float32", 0),
                "velocity": ("float32", 3), "ptree_id": ("int32", 0)}
_EPOCH = (1980, 1, 1, 0, 0, 0)          # the zip format's first representable time


class PointsError(PTreeError):
    """A points file that is not one this add-on wrote, or is damaged."""


def arrays_of(scatter, frame: int, glyph_size: float, settings: dict) -> dict:
    """The named arrays of a ``pipeline.Scatter`` (its ``meta['velocity']`` when it has one,
    zeros otherwise) for ``write``."""
    n = int(scatter.positions.shape[0])
    vel = scatter.meta.get("velocity")
    out = {"positions": scatter.positions, "value": scatter.value, "pdf": scatter.pdf,
           "direction": scatter.direction, "scale": scatter.scale,
           "velocity": np.zeros((n, 3), np.float32) if vel is None else vel,
           "ptree_id": np.arange(n, dtype=np.int32)}
    out = {k: np.ascontiguousarray(v, dtype=POINT_ARRAYS[k][0]) for k, v in out.items()}
    out.update(frame=np.array(int(frame), np.int64), glyph_size=np.array(float(glyph_size)),
               settings=np.array(json.dumps(settings, sort_keys=True)), format=np.array(FORMAT))
    return out


def encode(arrays: dict) -> bytes:
    """The ``.npz`` bytes of ``arrays`` (reproducible: fixed order, fixed timestamps)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name in list(POINT_ARRAYS) + sorted(set(arrays) - set(POINT_ARRAYS)):
            if name not in arrays:
                continue
            info = zipfile.ZipInfo(name + ".npy", date_time=_EPOCH)
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asarray(arrays[name]), allow_pickle=False)
    return buf.getvalue()


def write(path: str, arrays: dict) -> str:
    """Write ``arrays`` to ``path`` whole or not at all; returns the file's sha256."""
    tmp = outputs.temp_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(encode(arrays))
        return outputs.publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read(path: str) -> dict:
    """The arrays of a points file, checked (never unpickled): a ``PointsError`` naming the
    file and what is wrong otherwise."""
    if os.path.isfile(path) and not zipfile.is_zipfile(path):
        raise PointsError(f"{path!r} is not a .npz points file (not a zip archive of arrays)")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise PointsError(f"points file {path!r} does not exist") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise PointsError(f"{path!r} is not a readable .npz points file: {e}") from None
    if str(data.get("format", "")) != FORMAT:
        raise PointsError(f"{path!r} is not a ptree points file (no format {FORMAT!r}; it has "
                          f"{sorted(data)})")
    missing = [k for k in POINT_ARRAYS if k not in data]
    if missing:
        raise PointsError(f"{path!r} lacks the arrays {missing}")
    n = data["positions"].shape[0]
    for k, (dtype, cols) in POINT_ARRAYS.items():
        want = (n, cols) if cols else (n,)
        if data[k].shape != want or data[k].dtype != np.dtype(dtype):
            raise PointsError(f"{path!r}: {k} is {data[k].dtype}{data[k].shape}, expected "
                              f"{dtype}{want}")
    return data


def settings_of(data: dict) -> dict:
    """The settings a points file was made with (JSON, plain data)."""
    try:
        return json.loads(str(data["settings"]))
    except (KeyError, ValueError):
        return {}
