"""DICOM series (CT, MRI: a folder of slices), read with ``pydicom`` (bundled as a wheel,
imported only when a series is read).

- The series: ``path`` is its folder, or one of its files (then the series of that file). A
  folder holding several series reads the one with the most slices, with a note naming the
  others. Files that are not DICOM (a DICOMDIR, a README) are skipped. Legacy files without
  the 128-byte preamble and "DICM" (raw datasets) are read with pydicom's ``force=True`` when
  they carry Rows, Columns and ImagePositionPatient (``looks_like_raw``, then pydicom).
- Order and spacing come from the slices' positions (ImagePositionPatient) along the slice
  normal (the cross product of the ImageOrientationPatient row and column directions), never
  from the file names or InstanceNumber. Uneven spacing (a missing slice), two slices at one
  position, or slices of different size, orientation or pixel spacing are refused. A gantry
  tilt (slices offset not along their normal) is placed as it is, sheared, with a note.
- Values: stored pixels x RescaleSlope + RescaleIntercept (Hounsfield units for CT), per slice.
- World space: DICOM's patient frame (LPS+: x to the patient's left, y posterior, z to the
  head), in millimetres, from the positions and orientation as they are.
- Compressed pixel data (JPEG, JPEG 2000, JPEG-LS) needs decoders that are not bundled: such a
  series is refused with the reason (RLE and uncompressed data read).
- Enhanced multi-frame files (one file, many frames) are read from their per-frame positions.
"""
from __future__ import annotations

import os
from typing import Optional

import numpy as np

from . import common
from .dicom_sniff import RAW_REQUIRED, looks_like, looks_like_raw  # noqa: F401
from .errors import ReadError
from .grid import Grid, downsample as _downsample

FMT = "DICOM"
DICOMDIR_UID = "1.2.840.10008.1.3.10"
REQUIRED = ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing", "Rows",
            "Columns")


class _Slice:
    __slots__ = ("path", "frame", "pos", "orient", "spacing", "rows", "cols", "slope",
                 "inter", "series", "number", "thick")


def _files(path: str):
    """(folder, the file given or None, the candidate files)."""
    if os.path.isdir(path):
        folder, given = path, None
    else:
        common.regular_file(path, FMT)
        folder, given = os.path.dirname(os.path.abspath(path)), os.path.abspath(path)
    try:
        names = sorted(os.listdir(folder))
    except OSError as e:
        raise ReadError(f"cannot list the DICOM folder: {e.strerror or e}", folder) from None
    files = []
    for n in names:
        f = os.path.join(folder, n)
        if n.startswith(".") or not os.path.isfile(f):
            continue
        files.append(os.path.abspath(f))
    return folder, given, files


def _float_list(ds, name, n, path):
    try:
        v = [float(x) for x in ds[name].value]
    except (TypeError, ValueError, KeyError) as e:
        raise ReadError(f"the DICOM tag {name} is not {n} numbers ({e})", path) from None
    if len(v) != n or not all(np.isfinite(v)):
        raise ReadError(f"the DICOM tag {name} is not {n} finite numbers: {v}", path)
    return np.array(v, dtype=np.float64)


def _number(ds, name, default, path):
    el = ds.get(name)
    if el is None or el == "":
        return default
    try:
        v = float(el)
    except (TypeError, ValueError):
        raise ReadError(f"the DICOM tag {name} is not a number: {el!r}", path) from None
    if not np.isfinite(v):
        raise ReadError(f"the DICOM tag {name} is not finite: {el!r}", path)
    return v


def _headers(pydicom, files, given):
    """Every DICOM image header in ``files`` (no pixel data read), and how many files were
    skipped. A file without the DICM preamble that pydicom cannot read either is not DICOM and
    is skipped (unless it is the one given); one with the preamble that fails to parse is a
    damaged slice: ``ReadError`` naming it, never a silent gap in the series."""
    out, skipped = [], 0
    for f in files:
        try:
            with open(f, "rb") as fh:
                head = fh.read(132)
        except OSError as e:
            raise ReadError(f"cannot read the file: {e.strerror or e}", f) from None
        marked = looks_like(head)
        raw = not marked and looks_like_raw(head)
        if not marked and not raw and f != given:
            skipped += 1                # neither preamble nor a dataset's first element
            continue
        try:
            with common.reading(FMT, f, what="read the header of"):
                # a legacy dataset without the preamble and file meta: pydicom's force=True
                ds = pydicom.dcmread(f, stop_before_pixels=True, force=raw)
                # pydicom decodes elements when they are first used: use them here
                meta = getattr(ds, "file_meta", None)
                sop = str(getattr(meta, "MediaStorageSOPClassUID", "")) if meta is not None \
                    else ""
                image = "Rows" in ds and sop != DICOMDIR_UID
                if raw:                 # forced: only what carries an image's placement
                    image = all(t in ds for t in RAW_REQUIRED)
                uid = str(ds.get("SeriesInstanceUID", "")) if image else ""
        except ReadError:
            if marked or f == given:
                raise
            skipped += 1
            continue
        if not image:
            skipped += 1
            continue
        out.append((f, ds, uid))
    return out, skipped


def _slices_of(f, ds):
    """The slices of one file: one for a classic image, one per frame for enhanced
    multi-frame; ``ReadError`` naming the file and the tag that is missing."""
    missing = [t for t in ("Rows", "Columns") if t not in ds]
    if missing:
        raise ReadError(f"the DICOM image lacks the tag{'s' if len(missing) > 1 else ''} "
                        f"{', '.join(missing)}", f)
    rows, cols = int(ds.Rows), int(ds.Columns)
    series = str(ds.get("SeriesInstanceUID", ""))
    nframes = int(_number(ds, "NumberOfFrames", 1, f))
    slope, inter = _number(ds, "RescaleSlope", 1.0, f), _number(ds, "RescaleIntercept", 0.0, f)
    if nframes > 1 or "PerFrameFunctionalGroupsSequence" in ds:
        return _frames_of(f, ds, rows, cols, series, nframes, slope, inter)
    missing = [t for t in REQUIRED if t not in ds]
    if missing:
        raise ReadError(f"the DICOM slice lacks the tag{'s' if len(missing) > 1 else ''} "
                        f"{', '.join(missing)}, so it cannot be placed in the volume", f)
    s = _Slice()
    s.path, s.frame, s.rows, s.cols, s.series = f, None, rows, cols, series
    s.pos = _float_list(ds, "ImagePositionPatient", 3, f)
    s.orient = _float_list(ds, "ImageOrientationPatient", 6, f)
    s.spacing = _float_list(ds, "PixelSpacing", 2, f)
    s.slope, s.inter = slope, inter
    s.number = _number(ds, "InstanceNumber", 0, f)
    s.thick = _number(ds, "SpacingBetweenSlices", 0.0, f) or _number(ds, "SliceThickness", 0.0,
                                                                      f)
    return [s]


def _frames_of(f, ds, rows, cols, series, nframes, slope, inter):
    shared = ds.get("SharedFunctionalGroupsSequence")
    shared = shared[0] if shared else None
    per = ds.get("PerFrameFunctionalGroupsSequence")
    if per is None or len(per) != nframes:
        raise ReadError("the multi-frame DICOM image lacks a PerFrameFunctionalGroupsSequence "
                        "with one item per frame, so its frames cannot be placed", f)

    def item(group, seq):
        for g in (group, shared):
            if g is not None and seq in g and len(g[seq].value):
                return g[seq][0]
        return None

    out = []
    for i, g in enumerate(per):
        pos, orient, meas = (item(g, "PlanePositionSequence"),
                             item(g, "PlaneOrientationSequence"),
                             item(g, "PixelMeasuresSequence"))
        if pos is None or orient is None or meas is None:
            raise ReadError(f"frame {i} of the multi-frame image lacks its plane position, "
                            "orientation or pixel spacing", f)
        trans = item(g, "PixelValueTransformationSequence")
        s = _Slice()
        s.path, s.frame, s.rows, s.cols, s.series = f, i, rows, cols, series
        s.pos = _float_list(pos, "ImagePositionPatient", 3, f)
        s.orient = _float_list(orient, "ImageOrientationPatient", 6, f)
        s.spacing = _float_list(meas, "PixelSpacing", 2, f)
        s.slope = _number(trans, "RescaleSlope", slope, f) if trans is not None else slope
        s.inter = _number(trans, "RescaleIntercept", inter, f) if trans is not None else inter
        s.number = i
        s.thick = _number(meas, "SliceThickness", 0.0, f)
        out.append(s)
    return out


def _series(pydicom, path: str):
    """The chosen series' slices sorted along the normal, the affine and notes."""
    folder, given, files = _files(path)
    headers, skipped = _headers(pydicom, files, given)
    if not headers:
        raise ReadError(f"no DICOM images in the folder ({len(files)} files, none DICOM)",
                        folder)
    groups = {}
    for f, ds, uid in headers:
        groups.setdefault(uid, []).append((f, ds))
    notes = []
    if given is not None:
        uid = next((u for u, v in groups.items() if any(f == given for f, _ in v)), None)
        if uid is None:
            raise ReadError("a DICOM file without an image (no Rows tag): not a slice of a "
                            "series", given)
    else:
        uid = max(groups, key=lambda u: (len(groups[u]), u))
    chosen = []
    for f, ds in groups[uid]:
        with common.reading(FMT, f, what="read the slice header of"):
            chosen.extend(_slices_of(f, ds))
    if len(groups) > 1:
        sizes = sorted((len(v) for u, v in groups.items() if u != uid), reverse=True)
        others = ", ".join(map(str, sizes[:5])) + (", ..." if len(sizes) > 5 else "")
        notes.append(f"the folder holds {len(groups)} series: read the one of "
                     f"{len(groups[uid])} files (the others' files: {others})")
    if skipped:
        notes.append(f"{skipped} file{'s' if skipped > 1 else ''} that are not DICOM images "
                     "skipped")
    return folder, _geometry(chosen, folder, notes), notes


# long: the series' geometry checks in order, each refusal naming the slices it saw
def _geometry(sl, folder, notes):
    first = sl[0]
    for s in sl[1:]:
        if (s.rows, s.cols) != (first.rows, first.cols):
            raise ReadError(f"slices of different sizes in one series: {first.cols}x"
                            f"{first.rows} and {s.cols}x{s.rows}", s.path)
        if not np.allclose(s.orient, first.orient, atol=1e-4):
            raise ReadError(f"slices of different orientations in one series: "
                            f"{first.orient.tolist()} and {s.orient.tolist()}", s.path)
        if not np.allclose(s.spacing, first.spacing, rtol=1e-4, atol=1e-6):
            raise ReadError(f"slices of different pixel spacing in one series: "
                            f"{first.spacing.tolist()} and {s.spacing.tolist()}", s.path)
    common.check_dims((first.cols, first.rows, len(sl)), first.path, FMT)
    row_dir, col_dir = first.orient[:3], first.orient[3:]
    nr, nc = np.linalg.norm(row_dir), np.linalg.norm(col_dir)
    if nr < 1e-6 or nc < 1e-6 or abs(np.dot(row_dir / nr, col_dir / nc)) > 1e-3:
        raise ReadError(f"ImageOrientationPatient {first.orient.tolist()} is not two "
                        "perpendicular unit directions", first.path)
    row_dir, col_dir = row_dir / nr, col_dir / nc
    normal = np.cross(row_dir, col_dir)
    dy, dx = float(first.spacing[0]), float(first.spacing[1])    # row spacing, column spacing
    if dx <= 0 or dy <= 0:
        raise ReadError(f"PixelSpacing {first.spacing.tolist()} is not positive", first.path)
    sl.sort(key=lambda s: (float(np.dot(s.pos, normal)), s.number))
    d = np.array([np.dot(s.pos, normal) for s in sl])
    if len(sl) > 1:
        gaps = np.diff(d)
        span = d[-1] - d[0]
        tiny = 1e-4 * max(dx, dy)
        dup = int(np.count_nonzero(gaps <= tiny))
        if dup:
            raise ReadError(f"{dup + 1 if dup == 1 else dup} slices share a position along the "
                            "slice normal (several echoes, time points or a repeated scan in "
                            "one series?)", folder)
        step = (sl[-1].pos - sl[0].pos) / (len(sl) - 1)
        mean = span / (len(sl) - 1)
        dev = np.abs(gaps - mean).max()
        if dev > 0.1 * mean:
            k = int(np.argmax(np.abs(gaps - mean)))
            raise ReadError(f"uneven slice spacing: {gaps[k]:.4g} mm between "
                            f"{os.path.basename(sl[k].path)} and "
                            f"{os.path.basename(sl[k + 1].path)} against {mean:.4g} mm on "
                            "average (a missing slice?)", folder)
        # each slice where a uniform step puts it (a gantry tilt: step not along the normal)
        off = np.array([s.pos - sl[0].pos - i * step for i, s in enumerate(sl)])
        if np.abs(off).max() > 0.1 * np.linalg.norm(step):
            raise ReadError("the slices do not lie on one line of positions (a series of "
                            "several stacks?)", folder)
        tilt = np.degrees(np.arccos(min(1.0, abs(np.dot(step, normal)) /
                                        np.linalg.norm(step))))
        if tilt > 0.01:
            notes.append(f"slices offset {tilt:.2f} degrees from their normal (gantry tilt): "
                         "placed sheared, as scanned")
        spacing_from = "positions"
    else:
        thick = first.thick if first.thick and first.thick > 0 else 1.0
        step = normal * thick
        notes.append(f"one slice: {thick:g} mm thick (" + (
            "its SliceThickness)" if first.thick and first.thick > 0 else "no thickness given)"))
        spacing_from = "one slice"
    a = np.eye(4)
    a[:3, 0] = row_dir * dx          # along the columns of the image: the Grid's x
    a[:3, 1] = col_dir * dy          # along the rows: the Grid's y
    a[:3, 2] = step
    a[:3, 3] = sl[0].pos
    return sl, a, spacing_from


def inspect(path) -> dict:
    path = os.fspath(path)
    pydicom = common.library("pydicom", FMT, path)
    folder, (sl, a, spacing_from), notes = _series(pydicom, path)
    return {"format": "DICOM series", "shape": (sl[0].cols, sl[0].rows, len(sl)),
            "voxel_size": tuple(np.linalg.norm(a[:3, :3], axis=0)), "units": "mm",
            "frames": 1, "dtype": "stored pixels x RescaleSlope + RescaleIntercept",
            "notes": notes,
            "axes": "x, y, z: DICOM patient LPS+ (left, posterior, head)"}


def _transfer_syntax(pydicom, ds) -> None:
    """A dataset read without file meta (a legacy file, no preamble) gets the transfer syntax
    it was read in, so pydicom can decode its pixels (uncompressed, by definition)."""
    meta = getattr(ds, "file_meta", None)
    if meta is not None and "TransferSyntaxUID" in meta:
        return
    from pydicom.dataset import FileMetaDataset
    from pydicom import uid
    implicit, little = getattr(ds, "original_encoding", (True, True))
    if implicit is None:
        implicit, little = True, True
    ts = uid.ImplicitVRLittleEndian if implicit else (
        uid.ExplicitVRLittleEndian if little else uid.ExplicitVRBigEndian)
    if meta is None:
        ds.file_meta = meta = FileMetaDataset()
    meta.TransferSyntaxUID = ts


def _pixels(pydicom, s: _Slice, cache: dict) -> np.ndarray:
    """One slice's pixels (rows, cols) as float32 after the rescale."""
    if s.path not in cache:
        cache.clear()
        with common.reading(FMT, s.path, what="read the pixels of"):
            ds = pydicom.dcmread(s.path, force=True)      # force: legacy files, no preamble
            _transfer_syntax(pydicom, ds)
            ts = ds.file_meta.TransferSyntaxUID if "TransferSyntaxUID" in getattr(
                ds, "file_meta", {}) else None
            try:
                arr = ds.pixel_array
            except (RuntimeError, NotImplementedError, ValueError) as e:
                name = getattr(ts, "name", str(ts))
                if ts is not None and getattr(ts, "is_compressed", False):
                    raise ReadError(f"its pixel data are compressed ({name}), which needs a "
                                    "decoder that is not bundled (pylibjpeg or GDCM); "
                                    "decompress the series first, e.g. `gdcmconv --raw`",
                                    s.path) from None
                raise ReadError(f"cannot decode the pixel data ({e})", s.path) from None
        cache[s.path] = arr
    arr = cache[s.path]
    if s.frame is not None:
        arr = arr[s.frame] if arr.ndim >= 3 and arr.shape[0] > s.frame else None
        if arr is None:
            raise ReadError(f"frame {s.frame} is missing from the pixel data", s.path)
    if arr.ndim == 3 and arr.shape[-1] in (3, 4):
        arr = arr[..., :3].astype(np.float32) @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    if arr.shape != (s.rows, s.cols):
        raise ReadError(f"the pixel data are {arr.shape}, not the {s.rows}x{s.cols} the "
                        "header says", s.path)
    out = arr.astype(np.float32)
    if s.slope != 1.0:
        out *= np.float32(s.slope)
    if s.inter != 0.0:
        out += np.float32(s.inter)
    return out


def read_dicom(path, *, downsample: int = 1, budget: Optional[int] = None,
               frame: Optional[int] = None) -> Grid:
    """A DICOM series (its folder, or one of its files) as a ``Grid`` in patient millimetres
    (see the module's notes). Every failure raises ``ReadError`` naming the file or folder."""
    path = os.fspath(path)
    pydicom = common.library("pydicom", FMT, path)
    factor = common.check_factor(downsample, path)
    folder, (sl, affine, spacing_from), notes = _series(pydicom, path)
    shape = (sl[0].cols, sl[0].rows, len(sl))
    # a multi-frame file is decoded whole by pydicom: its own array counts too
    multi = any(s.frame is not None for s in sl)
    common.budget_check(shape, factor, budget, folder, "",
                        extra_bytes_per_voxel=4.0 if multi else 0.0)
    down = tuple(-(-n // factor) for n in shape)
    values = np.empty(down, dtype=np.float32)
    cache = {}
    for z0 in range(0, len(sl), factor):
        group = sl[z0:z0 + factor]
        slab = np.empty(shape[:2] + (len(group),), dtype=np.float32)
        for i, s in enumerate(group):
            slab[:, :, i] = _pixels(pydicom, s, cache).T
        if factor > 1:
            values[:, :, z0 // factor] = _downsample(slab, factor)[:, :, 0]
        else:
            values[:, :, z0] = slab[:, :, 0]
    cache.clear()
    meta = {"units": "mm", "spacing_from": spacing_from, "slices": len(sl),
            "series_uid": sl[0].series, "files": [s.path for s in sl][:3],
            "rescaled": any(s.slope != 1.0 or s.inter != 0.0 for s in sl),
            "axes": "x, y, z: DICOM patient LPS+ (left, posterior, head)"}
    return common.make_grid(values, affine, folder, FMT, "series", factor, meta, notes, frame)

