"""MRC / CCP4 maps (cryo-EM density, tomograms: ``.mrc``, ``.map``, ``.ccp4``, ``.rec``), read
with ``mrcfile`` (bundled as a wheel, imported only when a map is read).

Axes and placement, as the MRC2014 specification says:

- The data are stored sections x rows x columns; ``mapc``, ``mapr``, ``maps`` say which cell axis
  (1 = X, 2 = Y, 3 = Z) the columns, rows and sections run along. The Grid's axis 0 is X.
- The voxel size along X is ``cella.x / mx`` (likewise Y, Z), in Angstroms.
- Voxel centres: the first voxel sits at ``origin`` (x, y, z) when the header's origin is set
  (MRC2014, as written by cryo-EM software), else at ``nxstart, nystart, nzstart`` voxels (the
  starts belong to columns, rows, sections, like the dimensions). Which one was used is in
  ``meta["placement"]``.
- A non-orthogonal cell (``cellb`` angles other than 90 degrees, crystallographic maps) is
  placed with its skewed axes (a along x, b in the xy plane) and a note says so.

Before anything is allocated the header's sizes are checked against the file and the memory
budget; uncompressed maps are then read through a memory map, one slab of X planes at a time.
Compressed maps (gzip, bzip2) are decompressed here, a chunk at a time and only the bytes the
header declares (1024 + the extended header + the data): a gzip bomb, a tiny header with
gigabytes of zeros after it, costs what its header declares, not what its stream holds.
"""
from __future__ import annotations

import math
import os
import warnings
from typing import Optional

import numpy as np

from . import common
from .errors import ReadError
from .grid import Grid

FMT = "MRC/CCP4 map"
MAP_ID_OFFSET = 208
MODES = {0: "int8", 1: "int16", 2: "float32", 6: "uint16", 12: "float16"}
REFUSED_MODES = {3: "complex int16", 4: "complex float32", 101: "4-bit packed"}
EXTENSIONS = (".mrc", ".map", ".ccp4", ".rec", ".mrcs", ".st", ".ali")


HEADER_BYTES = 1024


def _header(mrcfile, path: str, notes: list):
    """(header, compression) from the file's first 1024 bytes alone (decompressed, at most
    those, when the map is gzip or bzip2 compressed): neither the extended header nor the data
    is read or allocated here, whatever the header claims. mrcfile's own validation runs in
    permissive mode (maps without the "MAP " id, old CCP4 files) and its warnings become notes,
    while this module checks everything it relies on itself."""
    import io
    from mrcfile.mrcinterpreter import MrcInterpreter
    kind = common.compression(path)
    if kind:
        head, _ = common.bounded_decompress(path, HEADER_BYTES, kind, FMT)
    else:
        with open(path, "rb") as f:
            head = f.read(HEADER_BYTES)
    if len(head) < HEADER_BYTES:
        raise ReadError(f"the file holds {len(head)} bytes{' decompressed' if kind else ''}, "
                        f"less than an MRC header ({HEADER_BYTES}): truncated or not a map",
                        path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with common.reading(FMT, path, what="read the header of"):
            m = MrcInterpreter(iostream=io.BytesIO(head), permissive=True, header_only=True)
            h = m.header.copy()
    for w in caught:
        text = str(w.message).strip()
        if text.startswith("Expected") and "extended header" in text:
            continue                  # only the header was given to it: checked below instead
        if text and text not in notes:
            notes.append(text)
    return h, kind


def _int(h, name):
    return int(np.asarray(h[name]).item())


def _cell(h):
    c = h["cella"]
    b = h["cellb"]
    return (np.array([float(c["x"]), float(c["y"]), float(c["z"])]),
            np.array([float(b["alpha"]), float(b["beta"]), float(b["gamma"])]))


def inspect(path) -> dict:
    """The map's header as the panel shows it, without reading voxels."""
    path = os.fspath(path)
    common.regular_file(path, FMT)
    mrcfile = common.library("mrcfile", FMT, path)
    notes = []
    h, compressed = _header(mrcfile, path, notes)
    shape, perm, mode = _layout(h, path)
    affine, placement, skew = _affine(h, perm, path, notes)
    return {"format": FMT, "shape": shape, "voxel_size": tuple(np.linalg.norm(affine[:3, :3],
                                                                               axis=0)),
            "units": "Angstrom", "frames": 1, "dtype": MODES[mode], "notes": notes,
            "axes": "x, y, z: the map's X, Y, Z cell axes"}


def _layout(h, path: str):
    """(shape in X, Y, Z; the permutation taking the stored (section, row, column) axes to
    X, Y, Z; the mode), all checked."""
    mode = _int(h, "mode")
    if mode in REFUSED_MODES:
        raise ReadError(f"the map holds {REFUSED_MODES[mode]} values (mode {mode}); only real "
                        f"values can be scattered: modes {sorted(MODES)}", path)
    if mode not in MODES:
        raise ReadError(f"unknown MRC mode {mode} (a corrupt header?); readable modes: "
                        f"{sorted(MODES)}", path)
    ncrs = common.check_dims((_int(h, "nx"), _int(h, "ny"), _int(h, "nz")), path, FMT)
    axes = (_int(h, "mapc"), _int(h, "mapr"), _int(h, "maps"))   # columns, rows, sections
    if axes == (0, 0, 0):
        axes = (1, 2, 3)         # old files leave them unset
    if sorted(axes) != [1, 2, 3]:
        raise ReadError(f"the header's axis order mapc, mapr, maps = {axes} is not a "
                        "permutation of 1, 2, 3 (corrupt?)", path)
    stored = (axes[2], axes[1], axes[0])            # the data's axes 0, 1, 2: sections, rows, cols
    perm = tuple(stored.index(k) for k in (1, 2, 3))
    dims_stored = (ncrs[2], ncrs[1], ncrs[0])
    shape = tuple(dims_stored[p] for p in perm)
    return shape, perm, mode


def _affine(h, perm, path: str, notes: list):
    """The 4x4 taking the Grid's voxel-centre indices (X, Y, Z order) to Angstroms."""
    cell, angles = _cell(h)
    sampling = np.array([_int(h, "mx"), _int(h, "my"), _int(h, "mz")], dtype=np.float64)
    ncrs = (_int(h, "nx"), _int(h, "ny"), _int(h, "nz"))
    dims_stored = (ncrs[2], ncrs[1], ncrs[0])
    dims_xyz = np.array([dims_stored[p] for p in perm], dtype=np.float64)
    if np.any(sampling <= 0):
        notes.append(f"the header's sampling mx, my, mz = {tuple(int(s) for s in sampling)} is "
                     "unset: the map's dimensions used instead")
        sampling = dims_xyz
    if not np.all(np.isfinite(cell)) or np.any(cell <= 0):
        notes.append("the header's cell size is unset or not positive: voxel size 1 Angstrom")
        cell = sampling.copy()
    step = cell / sampling                           # Angstrom per voxel along X, Y, Z
    if not np.all(np.isfinite(angles)) or np.any(angles <= 0) or np.any(angles >= 180):
        angles = np.array([90.0, 90.0, 90.0])
    skew = not np.allclose(angles, 90.0, atol=1e-3)
    if skew:
        al, be, ga = np.radians(angles)
        cz = (math.cos(al) - math.cos(be) * math.cos(ga)) / math.sin(ga)
        c3 = 1.0 - math.cos(be) ** 2 - cz ** 2
        if c3 <= 0:
            raise ReadError(f"the header's cell angles {tuple(angles)} do not make a cell "
                            "(corrupt?)", path)
        basis = np.array([[1.0, math.cos(ga), math.cos(be)],
                          [0.0, math.sin(ga), cz],
                          [0.0, 0.0, math.sqrt(c3)]])
        notes.append(f"non-orthogonal cell (angles {angles[0]:g}, {angles[1]:g}, "
                     f"{angles[2]:g} degrees): placed with its skewed axes")
    else:
        basis = np.eye(3)
    lin = basis * step                               # columns: one voxel along X, Y, Z
    o = h["origin"]
    origin = np.array([float(o["x"]), float(o["y"]), float(o["z"])])
    starts_stored = (_int(h, "nzstart"), _int(h, "nystart"), _int(h, "nxstart"))
    starts = np.array([starts_stored[p] for p in perm], dtype=np.float64)
    if np.all(np.isfinite(origin)) and np.any(origin != 0):
        first, placement = origin, "origin"
        if np.any(starts != 0):
            notes.append("both origin and start indices are set: placed by the origin")
    else:
        first, placement = lin @ starts, "start indices"
    a = np.eye(4)
    a[:3, :3] = lin
    a[:3, 3] = first
    return a, placement, skew


def read_mrc(path, *, downsample: int = 1, budget: Optional[int] = None,
             frame: Optional[int] = None) -> Grid:
    """A map as a ``Grid`` in Angstroms (see the module's notes on axes and placement).

    Every failure (missing, truncated, corrupt, complex-valued or over-budget maps) raises
    ``ReadError`` naming the file."""
    path = os.fspath(path)
    factor = common.check_factor(downsample, path)
    size = common.regular_file(path, FMT)
    mrcfile = common.library("mrcfile", FMT, path)
    notes = []
    h, compressed = _header(mrcfile, path, notes)
    shape, perm, mode = _layout(h, path)
    itemsize = np.dtype(MODES[mode]).itemsize
    nsymbt = _int(h, "nsymbt")
    if nsymbt < 0:
        raise ReadError(f"negative extended header size {nsymbt} (corrupt header)", path)
    need = int(np.prod(shape, dtype=np.int64)) * itemsize
    total = HEADER_BYTES + nsymbt + need
    if not compressed:
        common.check_bytes(total, size, path, FMT, "header and voxel data")
    affine, placement, skew = _affine(h, perm, path, notes)
    # a compressed map is decompressed here, exactly the bytes the header declares: count them
    common.budget_check(shape, factor, budget, path, "",
                        extra_bytes_per_voxel=itemsize if compressed else 0.0)
    stored_shape = (_int(h, "nz"), _int(h, "ny"), _int(h, "nx"))
    if compressed:
        # never the whole stream (mrcfile's gzip reader decompresses all of it to learn the
        # size): a bomb's gigabytes of trailing zeros are not decompressed
        buf, more = common.bounded_decompress(path, total, compressed, FMT)
        common.check_bytes(total, len(buf), path, FMT, "header and voxel data (decompressed)")
        if more:
            notes.append(f"the {compressed} stream goes on past the {total:,} bytes the header "
                         "declares: the rest was not read")
        with common.reading(FMT, path, what="read the voxels of"):
            from mrcfile.utils import data_dtype_from_header
            dtype = data_dtype_from_header(h)
            data = np.frombuffer(buf, dtype=dtype, count=need // itemsize,
                                 offset=HEADER_BYTES + nsymbt).reshape(stored_shape)
            values = common.dense_xyz(data.transpose(perm), shape, factor)
            del data, buf
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with common.reading(FMT, path, what="read the voxels of"):
                with mrcfile.mmap(path, mode="r", permissive=True) as m:
                    data = m.data
                    if data is None:
                        raise ReadError("mrcfile found no readable data block (truncated or "
                                        "corrupt)", path)
                    data = data.reshape(-1)[:need // itemsize].reshape(stored_shape)
                    values = common.dense_xyz(data.transpose(perm), shape, factor)
                    del data
    meta = {"placement": placement, "units": "Angstrom", "mode": mode,
            "dtype": MODES[mode], "axis_order": tuple(_int(h, k) for k in
                                                      ("mapc", "mapr", "maps")),
            "non_orthogonal": skew, "compressed": bool(compressed),
            "compression": compressed,
            "axes": "x, y, z: the map's X, Y, Z cell axes"}
    return common.make_grid(values, affine, path, FMT, "density", factor, meta, notes, frame)


def looks_like(head: bytes, path: str) -> bool:
    """An MRC map by its bytes: the "MAP " id at byte 208 (MRC2000, MRC2014, CCP4), or an old
    map without it by extension and a plausible header (mode, dimensions, axis order)."""
    if head[MAP_ID_OFFSET:MAP_ID_OFFSET + 4] == b"MAP ":
        return True
    if not path.lower().endswith(EXTENSIONS) or len(head) < 1024:
        return False
    for order in "<>":
        nx, ny, nz, mode = np.frombuffer(head[:16], dtype=order + "i4")
        axes = tuple(np.frombuffer(head[64:76], dtype=order + "i4"))
        if mode in MODES and min(nx, ny, nz) >= 1 and sorted(axes) == [1, 2, 3]:
            return True
    return False
