"""What the scientific-volume readers (``mrc``, ``nifti``, ``tiff``, ``dicom``, ``vti``) share:
importing their library lazily, turning the library's failures into ``ReadError``, checking the
header's sizes against the file and the memory budget before anything is allocated, and making
the float32 ``Grid`` (axis 0 = x, corner-based index space) a slab at a time.

Index spaces. These formats place voxel *centres* at integer indices: voxel ijk is centred at
``A @ (i, j, k, 1)`` for the file's 4x4 affine ``A``. ``Grid`` is corner-based (voxel ijk spans
[i, i+1) x ...), so ``index_to_world = A @ T(-0.5)``, exactly as the VDB reader does.
"""
from __future__ import annotations

import contextlib
import importlib
import os
import stat
import struct
import zlib
from typing import Optional

import numpy as np

from .errors import BudgetError, ReadError
from .grid import Grid, check_budget, downsample as _downsample

# the bundled wheels (ptree_addon/wheels) by import name -> the distribution to install
LIBRARIES = {"mrcfile": "mrcfile", "nibabel": "nibabel", "tifffile": "tifffile",
             "pydicom": "pydicom"}

# failures a pure-Python reader shows on damaged input; anything else is a bug of ours
DATA_ERRORS = (ValueError, TypeError, KeyError, IndexError, AttributeError, OSError, EOFError,
               struct.error, zlib.error, OverflowError, UnicodeError, AssertionError,
               NotImplementedError, LookupError, RecursionError, ArithmeticError, RuntimeError)


def library(name: str, fmt: str, path: str = ""):
    """Import ``name`` now (never at module import: a scene that reads no such file loads
    nothing); a ``ReadError`` saying how to get it if it is missing."""
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise ReadError(f"reading {fmt} files needs the Python package {LIBRARIES[name]!r}, "
                        f"which is bundled in the extension zip (outside Blender: pip install "
                        f"'ptree_addon[formats]'); importing it failed: {e}", path) from None


@contextlib.contextmanager
def reading(fmt: str, path: str, grid: str = "", what: str = "read"):
    """Run a library call; its failure on a damaged file becomes a ``ReadError`` naming the
    file. A ``ReadError`` of ours passes through; ``MemoryError`` says so."""
    try:
        yield
    except ReadError:
        raise
    except MemoryError:
        raise ReadError(f"ran out of memory trying to {what} the {fmt} file (a corrupt size "
                        "in its header?)", path, grid) from None
    except Exception as e:
        # the standard failures above, and the libraries' own (tifffile.TiffFileError,
        # nibabel's ImageFileError, pydicom's InvalidDicomError derive from Exception)
        if not isinstance(e, DATA_ERRORS) and \
                not type(e).__module__.split(".")[0] in LIBRARIES:
            raise
        text = str(e).strip() or type(e).__name__
        raise ReadError(f"not a readable {fmt} file: could not {what} it ({text})", path,
                        grid) from None


def regular_file(path: str, fmt: str) -> int:
    """The size of ``path``, which must be a regular, readable file."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise ReadError(f"cannot open the {fmt} file: {e.strerror or e}", path) from None
    if stat.S_ISDIR(st.st_mode):
        raise ReadError(f"is a folder, not a {fmt} file", path)
    if not stat.S_ISREG(st.st_mode):
        raise ReadError(f"is not a regular file (a {fmt} file was expected)", path)
    if not os.access(path, os.R_OK):
        raise ReadError("cannot be read (permission denied)", path)
    return st.st_size


def any_file_head(folder: str, n_bytes: int, test, limit: int = 64) -> bool:
    """Whether ``test(head, name)`` holds for one of the first ``limit`` regular, not hidden
    files of ``folder`` (sorted by name), ``head`` its first ``n_bytes``: how a folder is told
    by its content. Files that cannot be opened are passed over; a folder that cannot be listed
    raises OSError."""
    seen = 0
    for name in sorted(os.listdir(folder)):
        f = os.path.join(folder, name)
        if name.startswith(".") or not os.path.isfile(f):
            continue
        seen += 1
        try:
            with open(f, "rb") as fh:
                if test(fh.read(n_bytes), f):
                    return True
        except OSError:
            pass
        if seen >= limit:
            break
    return False


def check_factor(downsample, path: str) -> int:
    factor = int(downsample)
    if factor < 1 or factor != downsample:
        raise ReadError(f"downsample must be a whole number >= 1, not {downsample!r}", path)
    return factor


def check_dims(shape, path: str, fmt: str, limit: int = 1 << 24) -> tuple:
    """Dimensions from a header: positive and below ``limit`` each (a corrupt header gives
    anything)."""
    out = tuple(int(n) for n in shape)
    if any(n < 1 for n in out):
        raise ReadError(f"the {fmt} header gives dimensions {out}; each must be >= 1 (an empty "
                        "or corrupt file)", path)
    if any(n > limit for n in out):
        raise ReadError(f"the {fmt} header gives dimensions {out}, beyond {limit} voxels per "
                        "axis (a corrupt header?)", path)
    return out


def check_bytes(need: int, have: int, path: str, fmt: str, what: str = "voxel data") -> None:
    """The header's ``need`` bytes against the ``have`` the file holds (before allocating)."""
    if need > have:
        raise ReadError(f"the {fmt} header declares {need:,} bytes of {what} but the file "
                        f"holds only {have:,} (truncated or corrupt)", path)


GZIP_MAGIC = b"\x1f\x8b"
BZIP2_MAGIC = b"BZh"
CHUNK = 1 << 20


def compression(path: str) -> str:
    """"gzip", "bzip2" or "" by the file's first bytes."""
    try:
        with open(path, "rb") as f:
            head = f.read(3)
    except OSError as e:
        raise ReadError(f"cannot open the file: {e.strerror or e}", path) from None
    return compression_of(head)


def compression_of(head: bytes) -> str:
    """"gzip", "bzip2" or "" by a file's first bytes ``head``."""
    if head[:2] == GZIP_MAGIC:
        return "gzip"
    if head[:3] == BZIP2_MAGIC:
        return "bzip2"
    return ""


def bounded_decompress(path: str, limit: int, kind: str, fmt: str) -> tuple:
    """The first ``limit`` bytes of a compressed file's stream (``kind`` "gzip" or "bzip2"),
    decompressed a chunk at a time and never more: (a bytearray, no copy of it made; more), ``more`` True when the stream
    goes on past ``limit``. A gzip bomb (a small header, gigabytes of zeros after it) costs
    ``limit`` bytes and a chunk, not the whole stream. Concatenated members are followed (as
    gzip does); bytes after the last one that start no member are ignored."""
    import bz2
    magic = GZIP_MAGIC if kind == "gzip" else BZIP2_MAGIC

    def new():
        return zlib.decompressobj(wbits=31) if kind == "gzip" else bz2.BZ2Decompressor()
    out = bytearray()
    d = new()
    pending = b""
    try:
        with open(path, "rb") as f:
            while True:
                room = limit - len(out)
                if kind == "gzip" or d.needs_input:
                    if not pending:
                        pending = f.read(CHUNK)
                        if not pending:
                            break                   # the stream ends (truncated or done)
                    data, pending = pending, b""
                else:
                    data = b""                      # bz2 holds output back: drain it
                piece = d.decompress(data, room + 1)
                if kind == "gzip":
                    pending = d.unconsumed_tail
                out += piece
                if len(out) > limit:
                    del out[limit:]
                    return out, True
                if d.eof:
                    rest = d.unused_data + pending
                    if len(rest) < len(magic):
                        rest += f.read(CHUNK)
                    if not rest.startswith(magic):
                        break                       # trailing bytes, not a member: ignored
                    d, pending = new(), rest
    except (OSError, EOFError, zlib.error, ValueError) as e:
        raise ReadError(f"not a readable {fmt} file: its {kind} stream is damaged ({e})",
                        path) from None
    return out, False


def budget_check(shape, factor: int, budget, path: str, name: str = "",
                 extra_bytes_per_voxel: float = 0.0) -> None:
    """Refuse before reading: the float32 result (downsampled by ``factor``) plus what the
    library holds at full resolution (``extra_bytes_per_voxel``, e.g. the file's own dtype when
    the library reads it all at once)."""
    down = tuple(-(-int(n) // factor) for n in shape)
    full = 1
    for n in shape:
        full *= int(n)
    cells = 1
    for n in down:
        cells *= n
    copies = 1.0 + extra_bytes_per_voxel * full / (4.0 * max(cells, 1))
    try:
        check_budget(down, 4, budget, path, name, copies=copies)
    except BudgetError:
        if factor > 1:          # raises, offering the smallest factor for the full grid
            check_budget(shape, 4, budget, path, name,
                         copies=1.0 + extra_bytes_per_voxel / 4.0)
        raise


def dense_xyz(source, shape, factor: int, convert=None, axis: int = 0) -> np.ndarray:
    """float32 C-order values of shape ``shape`` (x, y, z) from ``source``, anything indexed by
    slices (a numpy view, a memmap, nibabel's array proxy), converted one slab of planes
    across ``axis`` at a time (``convert(slab)`` -> float array; axis 2 suits data stored
    x-fastest, as NIfTI is) and block-averaged by ``factor``: the full-resolution float32
    array never exists when ``factor`` > 1."""
    shape = tuple(int(n) for n in shape)
    plane = max(1, int(np.prod(shape, dtype=np.int64)) // max(1, shape[axis]))
    step = factor if factor > 1 else max(1, (1 << 22) // plane)
    down = tuple(-(-n // factor) for n in shape)
    out = np.empty(down, dtype=np.float32)
    for a0 in range(0, shape[axis], step):
        a1 = min(shape[axis], a0 + step)
        idx = [slice(None)] * 3
        idx[axis] = slice(a0, a1)
        slab = np.asarray(source[tuple(idx)])
        if convert is not None:
            slab = convert(slab)
        slab = np.asarray(slab, dtype=np.float32)
        if factor > 1:
            idx[axis] = slice(a0 // factor, a0 // factor + 1)
            out[tuple(idx)] = _downsample(np.ascontiguousarray(slab), factor)
        else:
            out[tuple(idx)] = slab
    return out


def clean(values: np.ndarray, path: str, fmt: str, notes: list) -> np.ndarray:
    """NaN voxels (masked data in NIfTI, TIFF and VTK files) read as 0, with a note; infinite
    ones are refused. In place; counted in pieces (no grid-sized temporary)."""
    if not values.size:
        return values
    lo, hi = values.min(), values.max()
    if np.isfinite(lo) and np.isfinite(hi):
        return values
    flat = values.reshape(-1)
    nan = inf = 0
    for i in range(0, flat.size, 1 << 22):
        part = flat[i:i + (1 << 22)]
        m = np.isnan(part)
        nan += int(np.count_nonzero(m))
        inf += int(np.count_nonzero(np.isinf(part)))
        part[m] = 0.0
    if inf:
        raise ReadError(f"the {fmt} file holds {inf} infinite voxel values (values too large "
                        "for float32, or a corrupt file)", path)
    if nan:
        notes.append(f"{nan:,} NaN voxels (no data) read as 0")
    if not np.isfinite(values.min()):
        raise ReadError(f"the {fmt} file's voxels are not finite (a corrupt file?)", path)
    return values


def centre_affine(affine: np.ndarray, factor: int = 1) -> np.ndarray:
    """The Grid's corner-based ``index_to_world`` for a file affine that puts voxel centres at
    integer indices, downsampled by ``factor`` (block b spans full voxels b*f .. b*f + f)."""
    a = np.asarray(affine, dtype=np.float64)
    shift = np.eye(4)
    shift[:3, 3] = -0.5
    scale = np.diag([float(factor)] * 3 + [1.0])
    return a @ shift @ scale


def check_affine(affine: np.ndarray, path: str, fmt: str) -> np.ndarray:
    a = np.asarray(affine, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise ReadError(f"the {fmt} file's voxel-to-world transform is not finite (corrupt?)",
                        path)
    if abs(np.linalg.det(a[:3, :3])) <= 1e-300 * max(1.0, np.abs(a[:3, :3]).max() ** 3):
        raise ReadError(f"the {fmt} file's voxel-to-world transform is degenerate (a zero "
                        "voxel size or parallel axes)", path)
    return a


def make_grid(values, affine, path: str, fmt: str, name: str, factor: int, meta: dict,
              notes: list, frame: Optional[int] = None) -> Grid:
    affine = check_affine(affine, path, fmt)
    values = clean(values, path, fmt, notes)
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    m = {"format": fmt, "downsample": factor, "file_affine": affine,
         "voxel_size": tuple(float(s) for s in spacing), **meta, "notes": list(notes)}
    return Grid(values=values, index_to_world=centre_affine(affine, factor), source=path,
                name=name, frame=frame, meta=m)
