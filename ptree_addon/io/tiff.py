"""Multi-page TIFF stacks (microscopy, OME-TIFF, ImageJ hyperstacks), read with ``tifffile``
(bundled as a wheel, imported only when a stack is read).

- Axes: the first image series' axes as tifffile names them. Z is the depth axis (else the
  page axis I or Q), T a time axis (``frame`` picks one), C a channel axis (``channel`` picks
  one, default 0), S the samples of a colour image (RGB(A): Rec. 709 luminance). Any other axis
  longer than 1 is read at index 0, with a note.
- Rows: TIFF's first row is the top of the image, so rows are flipped to put it at the largest
  y (as Blender shows images): seen from +z the stack looks as in an image viewer.
- Voxel size: OME-XML ``PhysicalSizeX/Y/Z`` (with their units, converted to X's) when present,
  else ImageJ's resolution and ``spacing``, else the resolution tags, else 1 (a note says so).
- The series' size is checked against the memory budget before anything is read.
"""
from __future__ import annotations

import contextlib
import lzma
import os
import zlib
import xml.etree.ElementTree as ET
from typing import Optional

import numpy as np

from . import common
from .errors import ReadError
from .grid import Grid

FMT = "TIFF"
MAGICS = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
# metres per unit, for OME's and ImageJ's length units
UNITS = {"pm": 1e-12, "Å": 1e-10, "angstrom": 1e-10, "nm": 1e-9, "µm": 1e-6, "um": 1e-6,
         "micron": 1e-6, "\\u00B5m": 1e-6, "mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254,
         "inch": 0.0254}


def _unit_name(u: str) -> str:
    u = (u or "").strip()
    return {"micron": "µm", "um": "µm", "\\u00B5m": "µm", "angstrom": "Å"}.get(u, u)


def _ome_sizes(tif, notes: list):
    """(sizes x, y, z, unit) from OME-XML, or None."""
    xml = tif.ome_metadata if tif.is_ome else None
    if not xml:
        return None
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        notes.append(f"unreadable OME-XML ({e}): voxel size from the TIFF tags")
        return None
    px = next((el for el in root.iter() if el.tag.rsplit("}", 1)[-1] == "Pixels"), None)
    if px is None:
        return None
    out, units = [], []
    for a in "XYZ":
        v = px.get(f"PhysicalSize{a}")
        u = px.get(f"PhysicalSize{a}Unit", "µm")
        try:
            f = float(v) if v is not None else None
        except ValueError:
            f = None
        out.append(f if f is not None and np.isfinite(f) and f > 0 else None)
        units.append(u)
    if all(v is None for v in out):
        return None
    base = units[0] if out[0] is not None else next(u for v, u in zip(out, units) if v)
    sizes = []
    for v, u in zip(out, units):
        if v is None:
            sizes.append(None)
        elif u == base or u not in UNITS or base not in UNITS:
            sizes.append(v)
        else:
            sizes.append(v * UNITS[u] / UNITS[base])
    return sizes, _unit_name(base), "OME-XML PhysicalSize"


def _rational(tag):
    v = tag.value if tag is not None else None
    if isinstance(v, tuple) and len(v) == 2 and v[1]:
        return v[0] / v[1]
    if isinstance(v, (int, float)) and v:
        return float(v)
    return None


def _tag_sizes(tif, notes: list):
    """(sizes, unit, source) from ImageJ metadata and the resolution tags, or None."""
    page = tif.pages.first if hasattr(tif.pages, "first") else tif.pages[0]
    tags = page.tags
    rx, ry = _rational(tags.get("XResolution")), _rational(tags.get("YResolution"))
    res_unit = tags.get("ResolutionUnit")
    res_unit = int(res_unit.value) if res_unit is not None else 2
    ij = tif.imagej_metadata if tif.is_imagej else None
    sx = 1.0 / rx if rx else None
    sy = 1.0 / ry if ry else None
    if ij:
        unit = _unit_name(str(ij.get("unit", "")) or "pixel")
        sz = ij.get("spacing")
        try:
            sz = float(sz) if sz is not None else None
        except (TypeError, ValueError):
            sz = None
        if sx or sz:
            return [sx, sy, sz], unit, "ImageJ metadata"
        return None
    if sx and res_unit in (2, 3) and not (rx == ry == 72.0):   # 72 dpi: a default, not a size
        unit = "cm" if res_unit == 3 else "in"
        return [sx, sy, None], unit, "resolution tags"
    return None


def _voxel_size(tif, notes: list):
    found = _ome_sizes(tif, notes) or _tag_sizes(tif, notes)
    if not found:
        notes.append("no voxel size in the file: 1 x 1 x 1 (set the unit scale to place it)")
        return np.ones(3), "voxels", "none"
    sizes, unit, src = found
    given = [s for s in sizes if s]
    fill = given[0] if given else 1.0
    missing = [a for a, s in zip("xyz", sizes) if not s]
    if missing:
        notes.append(f"no {'/'.join(missing)} voxel size in the file: taken as {fill:g}")
    return np.array([s if s else fill for s in sizes], dtype=np.float64), unit, src


def _plan(series, path: str, channel: int, frame: Optional[int]):
    """How to index the series' array: a tuple of ints/slices, the resulting axes, the frames,
    notes; and whether S is colour samples to be turned into luminance."""
    axes = series.axes.upper()
    shape = tuple(int(n) for n in series.shape)
    if "X" not in axes or "Y" not in axes:
        raise ReadError(f"the image series has axes {axes!r} without both Y and X", path)
    depth = "Z" if "Z" in axes else next((a for a in "IQ" if a in axes), None)
    notes, idx, keep = [], [], []
    frames = shape[axes.index("T")] if "T" in axes else 1
    lum = False
    for a, n in zip(axes, shape):
        if a in "YX" or a == depth:
            idx.append(slice(None))
            keep.append(a)
        elif a == "T":
            t = 0 if frame is None else int(frame)
            if not 0 <= t < n:
                raise ReadError(f"frame {t} is beyond the stack's {n} time points "
                                f"(frames 0..{n - 1})", path)
            idx.append(t)
            if n > 1:
                notes.append(f"time point {t} of {n}")
        elif a == "S" and n in (3, 4) and "C" not in axes:
            idx.append(slice(0, 3))
            keep.append("S")
            lum = True
        elif a in "CS":
            if not 0 <= channel < n:
                raise ReadError(f"channel {channel} is beyond the stack's {n} channels", path)
            idx.append(channel)
            if n > 1:
                notes.append(f"channel {channel} of {n}")
        else:
            idx.append(0)
            if n > 1:
                notes.append(f"axis {a!r} ({n} long) read at index 0")
    if lum:
        notes.append("colour samples read as Rec. 709 luminance")
    return tuple(idx), "".join(keep), frames, notes, lum


# TIFF compressions whose decoders tifffile (without imagecodecs) runs unbounded: zlib/deflate
# (8, 32946, 50013) and LZMA (34925) expand ~1000x, so a small file could decompress to
# gigabytes before tifffile sees the strip was too long for its declared size
_BOUNDED = {8: zlib.decompressobj, 32946: zlib.decompressobj, 50013: zlib.decompressobj,
            34925: lzma.LZMADecompressor}


def _bounded(factory, original):
    def decode(data, *args, out=None, **kw):
        if isinstance(out, (int, np.integer)) and not isinstance(out, bool) and out > 0:
            # tifffile asks for the strip's declared byte count: never decompress more
            return factory().decompress(data, int(out))
        return original(data, *args, out=out, **kw)
    return decode


@contextlib.contextmanager
def _bounded_codecs(tifffile):
    """tifffile's decompressors for zlib and LZMA strips bounded by each strip's declared size
    while this read runs (restored after: other users of tifffile see its own). A deflate
    bomb (a 260 KB file of 4 zlib strips of 64 MiB zeros declaring 4x4 pages) then costs the
    declared bytes, not 256 MiB."""
    dec = getattr(getattr(tifffile, "TIFF", None), "DECOMPRESSORS", None)
    codecs = getattr(dec, "_codecs", None)
    if not isinstance(codecs, dict):
        yield
        return
    saved = dict(codecs)
    try:
        for key, factory in _BOUNDED.items():
            try:
                original = dec[key]
            except (KeyError, ValueError, ImportError, RuntimeError):
                continue
            codecs[key] = _bounded(factory, original)
        yield
    finally:
        codecs.clear()
        codecs.update(saved)


def _open(tifffile, path: str):
    with common.reading(FMT, path, what="open"):
        tif = tifffile.TiffFile(path)
    try:
        with common.reading(FMT, path, what="read the image structure of"):
            if not tif.series:
                raise ReadError("the TIFF file holds no image series", path)
            series = tif.series[0]
            _ = series.axes, series.shape, series.dtype
    except BaseException:
        tif.close()
        raise
    return tif, series


def inspect(path) -> dict:
    path = os.fspath(path)
    common.regular_file(path, FMT)
    tifffile = common.library("tifffile", FMT, path)
    tif, series = _open(tifffile, path)
    with tif:
        idx, keep, frames, notes, lum = _plan(series, path, 0, None)
        shape = _xyz_shape(series, keep)
        with common.reading(FMT, path, what="read the metadata of"):
            size, unit, src = _voxel_size(tif, notes)
        return {"format": "OME-TIFF" if tif.is_ome else FMT, "shape": shape,
                "voxel_size": tuple(size), "units": unit, "frames": frames,
                "dtype": str(series.dtype), "notes": notes,
                "axes": "x: columns, y: rows (top row at the top), z: pages"}


def _xyz_shape(series, keep: str):
    sizes = dict(zip(series.axes.upper(), (int(n) for n in series.shape)))
    depth = next((a for a in keep if a not in "YXS"), None)
    return (sizes["X"], sizes["Y"], sizes[depth] if depth else 1)


def read_tiff(path, *, frame: Optional[int] = None, channel: int = 0, downsample: int = 1,
              budget: Optional[int] = None) -> Grid:
    """The first image series of a TIFF file as a ``Grid`` (see the module's notes). Every
    failure raises ``ReadError`` naming the file."""
    path = os.fspath(path)
    factor = common.check_factor(downsample, path)
    common.regular_file(path, FMT)
    tifffile = common.library("tifffile", FMT, path)
    tif, series = _open(tifffile, path)
    with tif:
        idx, keep, frames, notes, lum = _plan(series, path, int(channel), frame)
        shape = common.check_dims(_xyz_shape(series, keep), path, FMT)
        dtype = np.dtype(series.dtype)
        if dtype.kind == "c":
            raise ReadError(f"the stack holds complex ({dtype}) values", path)
        total = int(np.prod(series.shape, dtype=np.int64))
        # tifffile reads the whole series at once (in the file's dtype)
        common.budget_check(shape, factor, budget, path, "",
                            extra_bytes_per_voxel=dtype.itemsize * total / max(
                                1, int(np.prod(shape, dtype=np.int64))))
        with common.reading(FMT, path, what="read the metadata of"):
            size, unit, src = _voxel_size(tif, notes)
        ome, imagej = bool(tif.is_ome), bool(tif.is_imagej)
        if len(tif.series) > 1:
            notes.append(f"the file holds {len(tif.series)} image series: the first is read")
        with common.reading(FMT, path, what="read the pixels of"), _bounded_codecs(tifffile):
            data = series.asarray()
            if tuple(data.shape) != tuple(series.shape):
                data = data.reshape(series.shape)
            data = data[idx]
    if lum:
        s = keep.index("S")
        w = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
        data = np.tensordot(np.moveaxis(data, s, -1).astype(np.float32), w, axes=([-1], [0]))
        keep = keep.replace("S", "")
    order = [keep.index("X"), keep.index("Y")]
    depth = next((a for a in keep if a not in "YX"), None)
    if depth is not None:
        order.append(keep.index(depth))
    xyz = np.transpose(data, order)
    if xyz.ndim == 2:
        xyz = xyz[:, :, None]
    xyz = xyz[:, ::-1, :]                     # top row at the largest y
    values = common.dense_xyz(xyz, shape, factor)
    del data, xyz
    affine = np.diag([size[0], size[1], size[2], 1.0])
    affine[:3, 3] = 0.5 * size                # the corner of the first voxel at the origin
    meta = {"units": unit, "voxel_size_from": src, "frames": frames, "dtype": str(dtype),
            "ome": ome, "imagej": imagej,
            "tiff_axes": series.axes, "rows_flipped": True,
            "axes": "x: columns, y: rows (top row at the top), z: pages"}
    return common.make_grid(values, affine, path, "OME-TIFF" if meta["ome"] else FMT, "image",
                            factor, meta, notes, frame if frames > 1 else None)


def looks_like(head: bytes) -> bool:
    return head[:4] in MAGICS

