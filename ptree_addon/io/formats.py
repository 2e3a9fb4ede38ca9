"""One entry for every volume file the add-on reads: ``detect`` names the format from the
file's content (magic bytes first, the extension only for formats without one), ``read`` reads
it into a ``Grid``, ``inspect`` gives its header (shape, voxel size, units, frames) without
reading voxels.

| format | detected by | reader | library |
|---|---|---|---|
| OpenVDB ``.vdb`` | magic 0x56444220 at byte 0 | ``vdb_read.read_vdb`` | Blender's openvdb |
| MRC/CCP4 map ``.mrc .map .ccp4`` | "MAP " at byte 208 (old maps: extension + header) | ``mrc`` | mrcfile |
| NIfTI-1/2 ``.nii .nii.gz .hdr`` | sizeof_hdr 348/540 + magic (inside gzip too) | ``nifti`` | nibabel |
| TIFF / OME-TIFF stack | II*/MM* (BigTIFF II+/MM+) | ``tiff`` | tifffile |
| DICOM series (folder, or a file of one) | "DICM" at byte 128 (legacy files without it: a first element of group 2 or 8, then pydicom forced finds Rows, Columns, ImagePositionPatient) | ``dicom`` | pydicom |
| VTK ImageData ``.vti`` | XML ``<VTKFile type="ImageData"`` | ``vti`` | none (stdlib + numpy) |
| folder of image slices (PNG, BMP, ...) | a folder without DICOM files whose files are images by their magic bytes (``image.sniff_image``) | Blender (``blender.image_read.read_stack``) | Blender |

The libraries are bundled with the extension as wheels and imported only when their format is
read. Nothing here needs bpy.
"""
from __future__ import annotations

import os
from typing import Optional

from . import common, dicom, dicom_sniff, mrc, nifti, tiff, vti
from .errors import ReadError
from .grid import Grid
from .vdb_header import VDB_MAGIC

NAMES = {"vdb": "OpenVDB", "mrc": mrc.FMT, "nifti": nifti.FMT, "tiff": "TIFF stack",
         "dicom": "DICOM series", "vti": "VTK ImageData (.vti)", "stack": "image slices"}
KNOWN = ("OpenVDB (.vdb), MRC/CCP4 maps (.mrc, .map), NIfTI (.nii, .nii.gz), TIFF stacks, "
         "DICOM series (a folder), VTK ImageData (.vti)")
# file-browser filter for the panel's file path
GLOB = "*.vdb;*.mrc;*.map;*.ccp4;*.rec;*.mrcs;*.nii;*.nii.gz;*.hdr;*.img;*.tif;*.tiff;" \
       "*.dcm;*.vti;*.gz"


def _head(path: str, n: int = 4096) -> bytes:
    try:
        with open(path, "rb") as f:
            head = f.read(n)
    except OSError as e:
        raise ReadError(f"cannot open the file: {e.strerror or e}", path) from None
    kind = common.compression_of(head)
    if kind:                                   # look inside (.nii.gz, .map.gz, .bz2)
        try:
            return common.bounded_decompress(path, n, kind, "compressed")[0] or head
        except ReadError:
            return head
    return head


def _folder_has_images(folder: str, limit: int = 64) -> bool:
    """Whether a folder holds image slices, by their content (``image.sniff_image`` on the
    first ``limit`` regular files, whatever they are named)."""
    from .image import sniff_image
    try:
        return common.any_file_head(
            folder, 32, lambda head, f: sniff_image(head, os.path.basename(f)), limit)
    except OSError as e:
        raise ReadError(f"cannot list the folder: {e.strerror or e}", folder) from None


def detect(path) -> str:
    """The format of ``path``: "vdb", "mrc", "nifti", "tiff", "dicom", "vti", or "stack" (a
    folder of image slices). ``ReadError`` naming the file when it is none of them."""
    path = os.fspath(path)
    if os.path.isdir(path):
        if dicom_sniff.folder_has_dicom(path):
            return "dicom"
        if _folder_has_images(path):
            return "stack"
        raise ReadError(f"the folder holds neither DICOM files nor image slices (readable: "
                        f"{KNOWN}, or a folder of image slices)", path)
    if not os.path.exists(path):
        raise ReadError("no such file", path)
    if not os.path.isfile(path):
        raise ReadError("is not a regular file", path)
    head = _head(path)
    if not head:
        raise ReadError("the file is empty", path)
    if head[:8] == VDB_MAGIC:
        return "vdb"
    if mrc.looks_like(head, path):
        return "mrc"
    if nifti.looks_like(head):
        return "nifti"
    if dicom_sniff.looks_like(head):    # before TIFF: a DICOM preamble may be a TIFF header
        return "dicom"
    if tiff.looks_like(head):
        return "tiff"
    if vti.looks_like(head):
        return "vti"
    if dicom_sniff.looks_like_raw(head) and dicom_sniff.raw_image(path):    # no preamble
        return "dicom"
    # second: the extension, for files without a magic number
    low = path.lower()
    if low.endswith(".dcm"):
        return "dicom"
    if low.endswith(mrc.EXTENSIONS):
        raise ReadError("has an MRC extension but not an MRC header (no \"MAP \" id, "
                        "implausible mode or dimensions): not a readable MRC/CCP4 map", path)
    raise ReadError(f"not a volume file the add-on reads (it reads {KNOWN})", path)


def read(path, *, fmt: Optional[str] = None, frame: Optional[int] = None, downsample: int = 1,
         budget: Optional[int] = None, grid: str = "density") -> Grid:
    """Read ``path`` (format by ``detect`` unless ``fmt`` is given) into a ``Grid``;
    ``meta["format"]`` names what was read. ``frame`` picks a volume of a 4D NIfTI or a TIFF
    with a time axis (0-based; others ignore it). A folder of plain image slices needs Blender's
    image loading: ``ReadError`` here (``blender.sources`` reads it)."""
    path = os.fspath(path)
    fmt = fmt or detect(path)
    if fmt == "vdb":
        from .vdb_read import read_vdb
        g = read_vdb(path, grid, budget=budget, downsample=downsample)
        return g
    if fmt == "mrc":
        return mrc.read_mrc(path, downsample=downsample, budget=budget)
    if fmt == "nifti":
        return nifti.read_nifti(path, frame=frame, downsample=downsample, budget=budget)
    if fmt == "tiff":
        return tiff.read_tiff(path, frame=frame, downsample=downsample, budget=budget)
    if fmt == "dicom":
        return dicom.read_dicom(path, downsample=downsample, budget=budget)
    if fmt == "vti":
        return vti.read_vti(path, downsample=downsample, budget=budget)
    if fmt == "stack":
        raise ReadError("a folder of image slices is read through Blender (the File and "
                        "Slice stack sources, blender.image_read.read_stack)", path)
    raise ReadError(f"unknown format {fmt!r}", path)


def inspect(path, fmt: Optional[str] = None) -> dict:
    """The header of ``path``: format, shape (x, y, z), voxel_size, units, frames, dtype,
    notes, axes; no voxels are read (a DICOM series reads every slice's header)."""
    path = os.fspath(path)
    fmt = fmt or detect(path)
    if fmt == "vdb":
        from .vdb_read import list_grids
        grids = list_grids(path)
        return {"format": "OpenVDB", "shape": None, "voxel_size": None, "units": "",
                "frames": 1, "dtype": "", "axes": "the grid's own",
                "notes": ["grids: " + ", ".join(f"{n} ({k.lower()})" for n, k in grids)]}
    if fmt == "stack":
        return {"format": "image slices", "shape": None, "voxel_size": None, "units": "",
                "frames": 1, "dtype": "", "axes": "",
                "notes": ["images carry no voxel size: set it below (x, y, slice spacing)"]}
    module = {"mrc": mrc, "nifti": nifti, "tiff": tiff, "dicom": dicom, "vti": vti}[fmt]
    return module.inspect(path)


def frame_count(path, fmt: Optional[str] = None) -> int:
    """How many volumes (time points) the file holds: > 1 for a 4D NIfTI or a TIFF with a time
    axis; 1 otherwise (and when the header cannot be read: the read itself will say why)."""
    fmt = fmt or detect(path)
    if fmt not in ("nifti", "tiff"):
        return 1
    try:
        return int(inspect(path, fmt)["frames"])
    except ReadError:
        return 1


def describe(info: dict) -> str:
    """One line for the panel and the batch output: "NIfTI-1 64x64x30, voxel 3x3x4 mm"."""
    parts = [info.get("format", "")]
    if info.get("shape"):
        parts.append("x".join(str(int(n)) for n in info["shape"]))
    vs = info.get("voxel_size")
    if vs:
        parts.append("voxel " + "x".join(f"{float(v):.4g}" for v in vs) +
                     (f" {info['units']}" if info.get("units") else ""))
    if info.get("frames", 1) > 1:
        parts.append(f"{info['frames']} frames")
    return ", ".join(p for p in parts if p)


def describe_grid(g: Grid) -> str:
    m = g.meta
    info = {"format": m.get("format", ""), "shape": g.shape, "voxel_size":
            m.get("voxel_size"), "units": m.get("units", ""), "frames": m.get("frames", 1)}
    text = describe(info)
    if m.get("notes"):
        text += " (" + "; ".join(m["notes"]) + ")"
    return text
