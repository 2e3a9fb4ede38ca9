"""NIfTI-1 and NIfTI-2 images (MRI, brain maps: ``.nii``, ``.nii.gz``, ``.hdr``/``.img``), read
with ``nibabel`` (bundled as a wheel, imported only when an image is read).

- Placement: the header's sform when its code is set, else the qform, else the voxel sizes
  alone (NIfTI's own rule, ``get_best_affine``); ``meta["affine"]`` says which. World space is
  the file's: RAS+ (x to the subject's right, y anterior, z superior), in ``meta["units"]``
  (the header's xyzt_units; millimetres when unset).
- Values are scaled by ``scl_slope`` and ``scl_inter`` (nibabel's array proxy applies them).
- A 4D image is a sequence: ``frame`` picks the volume along the 4th axis (0-based; frame None
  reads the first), so it can follow the timeline. 5D and higher are refused.
- The sizes in the header are checked against the file (uncompressed) and the memory budget
  before any voxel is read; the voxels are read one slab of x planes at a time.
"""
from __future__ import annotations

import os
from typing import Optional

import numpy as np

from . import common
from .errors import ReadError
from .grid import Grid

FMT = "NIfTI"


def _load(nib, path: str):
    with common.reading(FMT, path, what="read the header of"):
        img = nib.load(path)
    if not isinstance(img, (nib.Nifti1Image, nib.Nifti2Image, nib.Nifti1Pair,
                            nib.Nifti2Pair)):
        raise ReadError(f"nibabel reads it as {type(img).__name__}, not a NIfTI image", path)
    return img


def _shape(img, path: str):
    shape = tuple(int(n) for n in img.shape)
    while len(shape) > 3 and shape[-1] == 1:
        shape = shape[:-1]
    if len(shape) > 4:
        raise ReadError(f"a {len(shape)}D image {shape}; only 3D images and 4D sequences "
                        "can be read", path)
    if len(shape) < 1:
        raise ReadError("the image has no dimensions", path)
    spatial = (shape + (1, 1))[:3] if len(shape) < 3 else shape[:3]
    frames = shape[3] if len(shape) == 4 else 1
    common.check_dims(spatial + (frames,), path, FMT)
    return spatial, frames


def _which_affine(hdr) -> str:
    try:
        if int(hdr["sform_code"]) > 0:
            return "sform"
        if int(hdr["qform_code"]) > 0:
            return "qform"
    except (KeyError, ValueError, TypeError):
        pass
    return "voxel sizes (no sform or qform)"


def _units(hdr) -> str:
    try:
        u = hdr.get_xyzt_units()[0]
    except Exception:        # nibabel raises several types on a bad code
        u = "unknown"
    return {"mm": "mm", "micron": "micrometre", "meter": "m"}.get(u, "mm (unset)")


def inspect(path) -> dict:
    path = os.fspath(path)
    common.regular_file(path, FMT)
    nib = common.library("nibabel", FMT, path)
    img = _load(nib, path)
    spatial, frames = _shape(img, path)
    hdr = img.header
    with common.reading(FMT, path, what="read the affine of"):
        affine = hdr.get_best_affine()
    return {"format": FMT + ("-2" if isinstance(img, (nib.Nifti2Image, nib.Nifti2Pair))
                             else "-1"),
            "shape": spatial, "voxel_size": tuple(np.linalg.norm(affine[:3, :3], axis=0)),
            "units": _units(hdr), "frames": frames, "dtype": str(hdr.get_data_dtype()),
            "notes": [f"placed by the {_which_affine(hdr)}"],
            "axes": "x, y, z: RAS+ (right, anterior, superior)"}


# long: one file's checks in the order a damaged file meets them, then its z slabs read
def read_nifti(path, *, frame: Optional[int] = None, downsample: int = 1,
               budget: Optional[int] = None) -> Grid:
    """The image (or volume ``frame`` of a 4D image) as a ``Grid`` in the file's world space.
    Every failure raises ``ReadError`` naming the file."""
    path = os.fspath(path)
    factor = common.check_factor(downsample, path)
    size = common.regular_file(path, FMT)
    nib = common.library("nibabel", FMT, path)
    img = _load(nib, path)
    spatial, frames = _shape(img, path)
    hdr = img.header
    notes = []
    t = 0 if frame is None else int(frame)
    if not 0 <= t < frames:
        raise ReadError(f"frame {t} is beyond the image's {frames} volume"
                        f"{'s' if frames != 1 else ''} (frames 0..{frames - 1})", path)
    with common.reading(FMT, path, what="read the header of"):
        dtype = np.dtype(hdr.get_data_dtype())
        offset = int(hdr.get_data_offset())
        affine = np.asarray(hdr.get_best_affine(), dtype=np.float64)
        slope, inter = hdr.get_slope_inter()
    if dtype.kind == "c" or dtype.names:
        raise ReadError(f"the image holds {dtype} values (complex or RGB); only real scalar "
                        "images can be read", path)
    # the voxel data of one file (a .nii, or the .img of a pair) must be there in full
    data_file = img.file_map["image"].filename
    compressed = str(data_file).lower().endswith((".gz", ".bz2", ".zst"))
    if not compressed:
        have = size if os.path.abspath(data_file) == os.path.abspath(path) else \
            common.regular_file(data_file, FMT)
        need = offset + int(np.prod(spatial, dtype=np.int64)) * frames * dtype.itemsize
        common.check_bytes(need, have, data_file, FMT)
    # a compressed file is decompressed by nibabel slab by slab, but it may keep a copy
    common.budget_check(spatial, factor, budget, path, "",
                        extra_bytes_per_voxel=dtype.itemsize * (frames if compressed else 0))
    proxy = img.dataobj
    ndim = len(img.shape)

    class _Frame:      # z slabs of volume t (NIfTI stores x fastest: a z slab is one read)
        def __getitem__(self, idx):
            zs = idx[2]
            if ndim >= 4:
                key = (slice(None), slice(None), zs, t) + (0,) * (ndim - 4)
            elif ndim == 3:
                key = (slice(None), slice(None), zs)
            else:           # a 2D image: one z plane
                key = (slice(None),) * ndim
            a = np.asarray(proxy[key], dtype=np.float32)
            return a.reshape(spatial[:2] + (-1,))

    with common.reading(FMT, path, what="read the voxels of"):
        values = common.dense_xyz(_Frame(), spatial, factor, axis=2)
    meta = {"affine": _which_affine(hdr), "units": _units(hdr), "frames": frames,
            "dtype": str(dtype), "nifti_version": 2 if isinstance(
                img, (nib.Nifti2Image, nib.Nifti2Pair)) else 1,
            "scl_slope": None if slope is None else float(slope),
            "scl_inter": None if inter is None else float(inter),
            "axes": "x, y, z: RAS+ (right, anterior, superior)"}
    if frames > 1:
        notes.append(f"volume {t} of {frames} (4D sequence)")
    return common.make_grid(values, affine, path, FMT, "image", factor, meta, notes,
                            t if frames > 1 else frame)


def looks_like(head: bytes) -> bool:
    """NIfTI-1 (sizeof_hdr 348, magic "n+1"/"ni1" at 344) or NIfTI-2 (540, "n+2"/"ni2" at 4),
    either byte order; ``head`` is the (decompressed) start of the file."""
    if len(head) >= 348 and head[344:347] in (b"n+1", b"ni1"):
        return int.from_bytes(head[:4], "little") == 348 or \
            int.from_bytes(head[:4], "big") == 348
    if len(head) >= 12 and head[4:7] in (b"n+2", b"ni2"):
        return int.from_bytes(head[:4], "little") == 540 or \
            int.from_bytes(head[:4], "big") == 540
    return False
