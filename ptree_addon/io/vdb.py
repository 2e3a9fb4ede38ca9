"""OpenVDB files and Blender volume objects in, a dense ``Grid`` out (and dense arrays out to .vdb).

``openvdb`` is imported only inside the functions that need it (``import_openvdb``), never when
this module is imported, so the add-on loads where there is no openvdb at all.

Index spaces. OpenVDB index coordinates are cell-centred: voxel ijk is centred at
``indexToWorld(ijk)`` and spans ijk +- 0.5. ``Grid`` is corner-based: voxel (i, j, k) spans
[i, i+1) x ... So the index-space point p of a grid read from the active box [bmin, bmax] is the
VDB index coordinate p + bmin - 0.5, and ``index_to_world = M_vdb @ T(bmin - 0.5)`` with M_vdb the
grid's (linear) transform as a 4x4 acting on column vectors. This is also where Blender draws the
voxels (its dense texture spans ``bbox.min() - 0.5`` .. ``bbox.max() + 0.5``).

Safety. openvdb is native code: a crash there takes Blender and the user's unsaved work with it.
Fuzzing the bindings found a corrupt count in the header making openvdb loop for minutes, a
metadata string that is not UTF-8 aborting the process, and (with delayed loading) corrupt voxel
data segfaulting. So every file is first checked here, in Python: it must exist, be a regular
non-empty file, start with the VDB magic number, and have a header, metadata and grid
descriptors whose counts, string lengths, text and offsets all fit inside the file (which also
catches truncation). Only then does openvdb see it, with delayed loading off. Corruption inside
the compressed voxel data cannot be checked without decoding it: openvdb reports what it detects
(converted to ``ReadError``); damage it does not detect gives wrong values, not a crash.

Compatibility (the three openvdb builds this runs with: 12.0 in the bpy 4.5 and 5.0 wheels, 13.0
from Debian with Blender 5.2): the API used here is common to all of them; the differences
handled are listed by ``_OPENVDB_NOTES`` below.
"""
from __future__ import annotations

import contextlib
import os
import re
import struct
import tempfile
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core.errors import PTreeError
from .errors import BudgetError, ReadError
from .grid import Grid, check_budget, downsample as _downsample

__all__ = ["import_openvdb", "list_grids", "read_vdb", "read_volume_object",
           "volume_grid_names", "write_vdb", "VDB_MAGIC"]

_OPENVDB_NOTES = """
- Debian's openvdb 13 binds only FloatGrid, BoolGrid and Vec3SGrid: double, vec3d and integer
  grids come back as an opaque GridBase without copyToArray, so they cannot be read densely there.
  The bpy wheels' openvdb 12 binds all types.
- Error types and messages differ (a missing file: OSError "could not open file" in 12, "could not
  get size of file" in 13); callers never see them, only ReadError.
- 12 writes file format 224, 13 writes 225 (12 reads 225 files, with a warning on stderr), so
  the file check accepts any format from 221 (the oldest openvdb still reads) to 299.
- Delayed loading: in Debian's 13 a corrupt leaf surfaced only when touched, and the half-read
  tree then segfaulted; see _eager_load. The wheels' 12 raised at read time.
- Vec3 grids' copyFromArray takes a Vec3 tolerance, float grids' a float (both versions).
- The older boost-python ``pyopenvdb`` (OpenVDB <= 10) is tried as a fallback; it has the same
  calls used here, but transform properties may be methods there (handled by _attr).
"""

# The first 8 bytes of every VDB file: OPENVDB_MAGIC 0x56444220 as a little-endian int64, i.e.
# the bytes " BDV" followed by four zero bytes.
VDB_MAGIC = struct.pack("<q", 0x56444220)
_MIN_FILE_VERSION = 221     # openvdb refuses older files itself ("no longer supported")
_MAX_FILE_VERSION = 299     # current is 225; anything far above is a corrupt header
_MAX_NAME = 1 << 16         # longer grid/type/metadata names mean a corrupt length field

_KINDS = {"float": "FLOAT", "double": "FLOAT", "vec3s": "VECTOR", "vec3d": "VECTOR"}
_BLENDER_KINDS = {"FLOAT": "FLOAT", "DOUBLE": "FLOAT", "VECTOR_FLOAT": "VECTOR",
                  "VECTOR_DOUBLE": "VECTOR"}


# ---------------------------------------------------------------------------------------------
# openvdb itself

def import_openvdb():
    """Import and return the openvdb module; ``ReadError`` if there is none.

    Blender 4.x/5.x bundles openvdb but keeps it off ``sys.path`` until
    ``bpy.utils.expose_bundled_modules()``; older builds ship ``pyopenvdb``.
    """
    try:
        import bpy  # noqa: F401
        expose = getattr(bpy.utils, "expose_bundled_modules", None)
        if expose is not None:
            expose()
    except Exception:   # no bpy, or a bpy that cannot expose: try the plain imports anyway
        pass
    errors = []
    for name in ("openvdb", "pyopenvdb"):
        try:
            return __import__(name)
        except ImportError as e:
            errors.append(f"{name}: {e}")
    raise ReadError("OpenVDB's Python module is not available here (" + "; ".join(errors)
                    + "); run inside Blender 4.4+ or install openvdb's Python bindings")


def _native_errors(vdb) -> tuple:
    """The exception types a native openvdb call may raise: the builtins its bindings translate
    C++ exceptions to, plus any exception classes the module defines itself."""
    own = tuple(v for v in vars(vdb).values()
                if isinstance(v, type) and issubclass(v, Exception))
    return (RuntimeError, OSError, MemoryError, ValueError, LookupError, TypeError,
            ArithmeticError) + own


@contextlib.contextmanager
def _eager_load():
    """Turn off OpenVDB's delayed loading for the reads inside.

    Builds with delayed loading (Debian's openvdb 13; not the bpy wheels') memory-map the file and
    decompress leaves only when first touched; a corrupt leaf then raises mid-traversal and leaves
    a half-built tree whose destructor segfaults (seen in Blender 5.2). Reading eagerly raises
    while the tree is still consistent. It costs nothing here (every leaf in the box is copied
    anyway) and also avoids the private temporary copy delayed loading makes of smaller files.
    openvdb reads the variable at each File::open; it is restored at once, so Blender's own
    volume loading keeps its setting (a load racing with ours would merely be eager too).
    """
    key = "OPENVDB_DISABLE_DELAYED_LOAD"
    old = os.environ.get(key)
    os.environ[key] = "1"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


def _call(vdb, what: str, path: str, grid: str, fn, *args):
    """Run one native call, turning whatever openvdb raises into ``ReadError``."""
    try:
        with _eager_load():
            return fn(*args)
    except _native_errors(vdb) as e:
        raise ReadError(f"openvdb could not {what} (is the file corrupt?): {type(e).__name__}: {e}",
                        path, grid) from e


def _attr(obj, name):
    """A property in the nanobind bindings, a method in some older ones."""
    v = getattr(obj, name)
    return v() if callable(v) else v


# ---------------------------------------------------------------------------------------------
# The file check (pure Python, before any native code sees the file)

class _Bad(Exception):
    """Internal: the file's structure does not hold together."""


def _text(b: bytes) -> str:
    # Strict: the bindings abort the whole process (SIGABRT, seen with openvdb 12) when they hand
    # Python a metadata string that is not UTF-8, so such a file must never reach them.
    try:
        t = b.decode("utf-8")
    except UnicodeDecodeError:
        raise _Bad("it holds a name or text that is not valid UTF-8 (corrupt)") from None
    if "\0" in t:   # C strings end there: Blender's grid list returned garbage (fuzzing)
        raise _Bad("it holds a name or text with a NUL byte in it (corrupt)")
    return t


# Byte sizes of the fixed-size metadata types (a different size means a corrupt entry, after
# which openvdb would read the rest of the stream out of step).
_META_SIZES = {"bool": 1, "int32": 4, "int64": 8, "float": 4, "double": 8, "vec2i": 8,
               "vec2s": 8, "vec2d": 16, "vec3i": 12, "vec3s": 12, "vec3d": 24, "vec4i": 16,
               "vec4s": 16, "vec4d": 32, "mat4s": 64, "mat4d": 128}


@dataclass
class _Descriptor:
    name: str
    type_name: str     # the tree type, e.g. "Tree_float_5_4_3" (half-float suffix removed)
    value_type: str    # "float", "double", "vec3s", ...
    kind: str          # FLOAT / VECTOR / OTHER
    instance_of: str


@dataclass
class _FileInfo:
    version: int
    has_offsets: bool
    grids: list        # of _Descriptor; only the first one when the file has no grid offsets


class _Reader:
    """Bounded little-endian reads from an open binary file."""

    def __init__(self, f, size: int):
        self.f, self.size = f, size

    @property
    def pos(self) -> int:
        return self.f.tell()

    def bytes(self, n: int, end: Optional[int] = None) -> bytes:
        end = self.size if end is None else end
        if n < 0 or self.pos + n > end:
            raise _Bad("it ends early (truncated) or a length field is corrupt")
        b = self.f.read(n)
        if len(b) != n:
            raise _Bad("it ends early (truncated)")
        return b

    def u32(self, end=None) -> int:
        return struct.unpack("<I", self.bytes(4, end))[0]

    def i32(self, end=None) -> int:
        return struct.unpack("<i", self.bytes(4, end))[0]

    def i64(self, end=None) -> int:
        return struct.unpack("<q", self.bytes(8, end))[0]

    def string(self, end=None, limit: int = _MAX_NAME) -> str:
        n = self.u32(end)
        if n > limit:
            raise _Bad(f"a string length field says {n} bytes (corrupt)")
        return _text(self.bytes(n, end))

    def seek(self, pos: int):
        if not 0 <= pos <= self.size:
            raise _Bad("an offset points outside the file (truncated or corrupt)")
        self.f.seek(pos)


def _skip_metamap(r: _Reader, end: int) -> None:
    """Walk a MetaMap (count, then name/type strings and a sized value each) without decoding."""
    count = r.u32(end)
    if count > (end - r.pos) // 12:     # each entry takes at least 12 bytes
        raise _Bad(f"its metadata count ({count}) does not fit in the file (truncated or "
                   "corrupt)")
    for _ in range(count):
        r.string(end)
        type_name = r.string(end)
        size = r.u32(end)
        value = r.bytes(size, end)
        if type_name == "string":
            _text(value)
        elif type_name == "__delayedload":
            _check_delayed_load(value)
        elif _META_SIZES.get(type_name, size) != size:
            raise _Bad(f"a {type_name} metadata value has {size} bytes (corrupt)")


def _check_delayed_load(v: bytes) -> None:
    """openvdb's per-grid "file_delayed_load" entry (a leaf count, an int8 mask of that many
    leaves and an int64 array, each blosc-compressed or raw) is decoded even by readGridMetadata,
    which sizes its arrays by the count and the blosc headers without looking at the entry's
    size: a flipped bit in the count had it allocate and clear gigabytes (fuzzing). So each part
    must fit in the entry, a blosc part's header must give its own length, the mask's must hold
    the count's elements (1 to 8 bytes each), and neither may claim more than LZ4's ~255:1
    ratio allows."""
    if not v:
        return
    bad = _Bad("its delayed-load metadata is corrupt")
    if len(v) < 8:
        raise bad
    count = struct.unpack_from("<I", v)[0]
    pos = 4
    for item in (1, 8):                                # the mask, then the compressed sizes
        if pos + 4 > len(v):
            raise bad
        n = struct.unpack_from("<I", v, pos)[0]
        pos += 4
        if item == 8 and n == 0xFFFFFFFF:              # no compressed sizes stored
            break
        if n:                                          # blosc: nbytes, cbytes in its header
            if n < 16 or pos + n > len(v):
                raise bad
            nbytes, cbytes = struct.unpack_from("<I4xI", v, pos + 4)
            # the mask holds one element per leaf, but its element width varies (openvdb wrote
            # 2 bytes per leaf for a 32^3 grid): a corrupt, inflated count exceeds nbytes
            if cbytes != n or nbytes > 256 * n or (item == 1 and not count <= nbytes
                                                   <= 8 * count):
                raise bad
            pos += n
        else:
            if pos + count * item > len(v):
                raise bad
            pos += count * item


# Bytes of each linear map's data after its type name (Maps.h, read()). A grid with another map
# (a frustum) is refused before its tree is read, so its root node need not be found.
_MAP_BYTES = {"AffineMap": 128, "UnitaryMap": 128, "ScaleMap": 120, "UniformScaleMap": 120,
              "TranslationMap": 24, "ScaleTranslateMap": 144, "UniformScaleTranslateMap": 144}
# sizeof(ValueType) per tree value type: the root node stores its values at full size.
_VALUE_BYTES = {"float": 4, "double": 8, "half": 2, "int32": 4, "int64": 8, "bool": 1,
                "vec3s": 12, "vec3d": 24, "vec3i": 12, "ptdataidx32": 4, "ptdataidx64": 8,
                "ptidx32": 4, "ptidx64": 8}


def _check_root(r: _Reader, map_type: str, d: "_Descriptor", end: int) -> None:
    """The counts in a tree's root node must fit before the grid's buffers start: openvdb loops
    once per count, so a corrupt tile count kept it busy for minutes (fuzzing), and each child
    count allocates an internal node. A tile takes 13 + sizeof(value) bytes; a child at least its
    origin, two node masks and a flag byte. Unknown maps or value types are not walked."""
    skip, vsize = _MAP_BYTES.get(map_type), _VALUE_BYTES.get(d.value_type)
    if skip is None or vsize is None:
        return
    r.bytes(skip, end)            # the map's data
    r.bytes(4 + vsize, end)       # the buffer count, the background value
    tiles, children = r.u32(end), r.u32(end)
    dims = d.type_name.split("_")[2:]
    mask = (1 << (3 * int(dims[0]))) // 8 if dims and all(x.isdigit() for x in dims) \
        and int(dims[0]) <= 10 else 0
    if tiles * (13 + vsize) + children * (13 + 2 * mask) > end - r.pos:
        raise _Bad(f"grid {d.name!r} has a corrupt root node ({tiles} tiles and {children} "
                   "children do not fit in the file)")


def _value_type(type_name: str) -> str:
    # "Tree_float_5_4_3" -> "float"; point grids "Tree_ptdataidx32_..." -> "ptdataidx32"
    parts = type_name.split("_")
    return parts[1] if len(parts) > 1 and parts[0] == "Tree" else type_name


def _inspect(path, grid: str = "") -> _FileInfo:
    """Check ``path`` is a plausible, complete VDB file and list its grids. ``ReadError`` if not."""
    path = os.fspath(path)
    if not os.path.lexists(path):
        raise ReadError("no such file", path, grid)
    if os.path.isdir(path):
        raise ReadError("this is a directory, not a VDB file", path, grid)
    if not os.path.isfile(path):
        raise ReadError("not a regular file (a device, socket or broken link?)", path, grid)
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            if size == 0:
                raise _Bad("the file is empty")
            head = f.read(8)
            if len(head) < 8 and VDB_MAGIC.startswith(head):
                raise _Bad(f"it is truncated (only {size} bytes)")
            if head != VDB_MAGIC:
                raise _Bad(_not_vdb(head))
            r = _Reader(f, size)
            version = r.u32()
            if version < _MIN_FILE_VERSION:
                raise _Bad(f"VDB file format {version} is older than {_MIN_FILE_VERSION}, "
                           "which OpenVDB no longer reads")
            if version > _MAX_FILE_VERSION:
                raise _Bad(f"its format version field ({version}) is implausible (corrupt)")
            r.u32()                      # library major
            r.u32()                      # library minor
            has_offsets = r.bytes(1) != b"\0"
            if 220 <= version < 222:
                r.bytes(1)               # old per-file compression flag
            uuid = r.bytes(36)
            if not re.fullmatch(rb"[0-9A-Fa-f-]{36}", uuid):
                raise _Bad("its header is corrupt (bad UUID)")
            _skip_metamap(r, size)       # file-level metadata
            count = r.i32()
            if count < 0 or count > (size - r.pos) // 36:   # a descriptor is >= 36 bytes
                raise _Bad(f"its grid count ({count}) does not fit in the file (truncated or "
                           "corrupt)")
            grids = []
            for _ in range(count):
                unique = r.string()
                type_name = r.string()
                parent = r.string()
                gpos, bpos, epos = r.i64(), r.i64(), r.i64()
                if type_name.endswith("_HalfFloat"):   # stored as half, read as float
                    type_name = type_name[:-len("_HalfFloat")]
                vt = _value_type(type_name)
                # Duplicate names are made unique with "\x1e<index>"; openvdb strips it again.
                grids.append(_Descriptor(unique.split("\x1e")[0], type_name, vt,
                                         _KINDS.get(vt, "OTHER"), parent))
                if not has_offsets:
                    break        # grids are streamed back to back: nothing to skip by
                if not (r.pos <= gpos <= bpos <= epos):
                    raise _Bad("its grid offsets are inconsistent (corrupt)")
                if epos > size:
                    raise _Bad(f"it is truncated: grid {grids[-1].name!r} should end at byte "
                               f"{epos} but the file has {size} bytes")
                # The grid's own header: compression flags, metadata, transform type name.
                r.seek(gpos)
                if version >= 222:
                    r.u32(bpos)
                _skip_metamap(r, bpos)
                map_type = r.string(bpos, limit=256)
                if not parent:           # an instance has no tree of its own
                    _check_root(r, map_type, grids[-1], bpos)
                r.seek(epos)
            return _FileInfo(version, has_offsets, grids)
    except _Bad as e:
        raise ReadError(f"not a readable VDB file: {e}", path, grid) from None
    except OSError as e:
        raise ReadError(f"cannot read the file: {e}", path, grid) from None


def _not_vdb(head: bytes) -> str:
    known = [(b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
             (b"v/1\x01", "an OpenEXR image"), (b"II*\0", "a TIFF image"),
             (b"MM\0*", "a TIFF image"), (b"BLENDER", "a .blend file"),
             (b"PK\x03\x04", "a zip archive"), (b"\x1f\x8b", "gzip data")]
    for sig, what in known:
        if head.startswith(sig):
            return f"it is {what} (no VDB magic number)"
    if head and all(32 <= c < 127 or c in b"\t\r\n" for c in head):
        return "it looks like a text file (no VDB magic number)"
    return "it does not start with the VDB magic number"


# ---------------------------------------------------------------------------------------------
# Reading

def list_grids(path) -> list:
    """``[(name, kind), ...]`` for the grids in a VDB file, kind in FLOAT/VECTOR/OTHER.

    Read from the file's grid descriptors only (no voxel trees, no native code) when the file
    has grid offsets, as every file written by io::File has; otherwise from openvdb's
    metadata-only reader.
    """
    path = os.fspath(path)
    info = _inspect(path)
    if info.has_offsets:
        return [(d.name, d.kind) for d in info.grids]
    vdb = import_openvdb()
    metas = _call(vdb, "read the grid metadata", path, "", vdb.readAllGridMetadata, path)
    return [(m.name, _kind_of(m)) for m in metas]


def _kind_of(g) -> str:
    """FLOAT/VECTOR/OTHER for an openvdb grid object, whatever the binding knows of its type."""
    vt = getattr(g, "valueTypeName", None)
    if not isinstance(vt, str):    # an opaque GridBase (openvdb 13 for unbound types)
        m = re.search(r"Type:\s*Tree_([A-Za-z0-9]+)_", _call_quiet(g, "info", 3) or "")
        vt = m.group(1) if m else ""
    return _KINDS.get(vt, "OTHER")


def _call_quiet(obj, name, *args):
    try:
        return getattr(obj, name)(*args)
    except Exception:
        return None


def _get_quiet(obj, name):
    try:
        return _attr(obj, name)
    except Exception:
        return None


def _matrix(transform, path, grid) -> np.ndarray:
    """The 4x4 (column-vector) matrix of a linear openvdb transform.

    The bindings expose no matrix getter, so it is sampled: indexToWorld of the origin gives the
    translation, of the unit vectors the columns. Exact for linear maps.
    """
    if not _attr(transform, "isLinear"):
        raise ReadError("the grid has a non-linear (frustum) transform, which is not supported; "
                        "resample it to a linear transform first", path, grid)
    o = np.array(transform.indexToWorld((0.0, 0.0, 0.0)), dtype=np.float64)
    m = np.eye(4)
    m[:3, 3] = o
    for i in range(3):
        e = [0.0, 0.0, 0.0]
        e[i] = 1.0
        m[:3, i] = np.array(transform.indexToWorld(tuple(e)), dtype=np.float64) - o
    if not np.all(np.isfinite(m)) or np.linalg.det(m[:3, :3]) == 0:
        raise ReadError("the grid's transform is degenerate or not finite (corrupt?)", path,
                        grid)
    return m


def _finite(a: np.ndarray, what: str, path, grid) -> None:
    """Refuse NaN/inf voxel values (damaged data decodes to them); min/max find them without a
    grid-sized temporary, and NaN propagates through both."""
    if not a.size or (np.isfinite(a.min()) and np.isfinite(a.max())):
        return
    flat = a.reshape(-1)             # counted in pieces: no grid-sized temporary either
    bad = sum(int(np.count_nonzero(~np.isfinite(flat[i:i + (1 << 22)])))
              for i in range(0, flat.size, 1 << 22))
    raise ReadError(f"the {what} hold {bad} non-finite (NaN/inf) values (a corrupt file?)",
                    path, grid)


def _find(info: _FileInfo, name: str, kind: str, path: str):
    """The descriptor of grid ``name``, checked to be of ``kind``; ``ReadError`` naming the
    alternatives otherwise. ``None`` when the file has no offsets (only one descriptor known)."""
    if not info.has_offsets:
        return next((d for d in info.grids if d.name == name), None)
    same = [d.name for d in info.grids if d.kind == kind]
    what = "float" if kind == "FLOAT" else "vector"
    avail = (f"{what} grids in the file: " + ", ".join(repr(n) for n in same)) if same else \
        f"the file has no {what} grid (grids: " + (
            ", ".join(f"{d.name!r} ({d.value_type})" for d in info.grids) or "none") + ")"
    d = next((d for d in info.grids if d.name == name), None)
    if d is None:
        raise ReadError(f"no grid named {name!r}; {avail}", path, name)
    if d.kind != kind:
        raise ReadError(f"grid {name!r} holds {d.value_type} values, not a {what} grid; {avail}",
                        path, name)
    return d


def _active_box(vdb, g, path, name):
    lo, hi = _call(vdb, "compute the active bounding box", path, name,
                   g.evalActiveVoxelBoundingBox)
    return np.array(lo, dtype=np.int64), np.array(hi, dtype=np.int64)


def _load(vdb, path: str, name: str, desc, kind: str):
    """Read one grid (tree included) by name, checked to be densely readable here."""
    if desc is not None:
        bound = {"float": "FloatGrid", "double": "DoubleGrid", "vec3s": "Vec3SGrid",
                 "vec3d": "Vec3DGrid"}.get(desc.value_type)
        if bound and not hasattr(vdb, bound):
            raise ReadError(f"this openvdb build ({_version(vdb)}) has no {bound} binding, so it "
                            f"cannot read {desc.value_type} grids; save the grid as "
                            f"{'float' if kind == 'FLOAT' else 'vec3s'}", path, name)
    g = _call(vdb, "read the grid", path, name, vdb.read, path, name)
    if not hasattr(g, "copyToArray") or _kind_of(g) != kind:
        raise ReadError(f"grid {name!r} is not a {'float' if kind == 'FLOAT' else 'vector'} grid "
                        f"this openvdb build ({_version(vdb)}) can read densely", path, name)
    return g


def _version(vdb) -> str:
    v = getattr(vdb, "LIBRARY_VERSION", None)
    return "openvdb " + (".".join(str(x) for x in v) if isinstance(v, tuple) else str(v))


def _int3(v):
    """A 3-int tuple from metadata as an array, else None (e.g. an opaque Metadata object)."""
    if isinstance(v, (tuple, list)) and len(v) == 3 and all(isinstance(x, int) for x in v):
        return np.array(v, dtype=np.int64)
    return None


def _meta(g) -> dict:
    try:
        return dict(g.metadata)
    except Exception:
        return {}


def _budget(shape, factor: int, channels: int, budget, path, name):
    """Refuse before allocating. With ``factor`` > 1 only the downsampled array (plus one slab)
    is ever held; if even that does not fit, the error offers the factor for the full grid."""
    down = tuple(-(-int(n) // factor) for n in shape)
    try:
        check_budget(down, 4, budget, path, name, copies=channels)
    except BudgetError:
        if factor > 1:      # raises, offering the smallest factor for the full grid
            check_budget(shape, 4, budget, path, name, copies=channels)
        raise


def _dense(g, lo, shape, factor: int, channels: int) -> np.ndarray:
    """The grid's values on the box at ``lo`` of ``shape``, block-averaged by ``factor`` a slab of
    ``factor`` x-planes at a time (so the full-resolution array never exists)."""
    tail = (3,) if channels == 3 else ()
    if factor == 1:
        out = np.zeros(tuple(shape) + tail, dtype=np.float32)  # inactive voxels: background
        g.copyToArray(out, tuple(int(x) for x in lo))
        return out
    down = tuple(-(-int(n) // factor) for n in shape)
    out = np.empty(down + tail, dtype=np.float32)
    for q, x0 in enumerate(range(0, int(shape[0]), factor)):
        n = min(factor, int(shape[0]) - x0)
        slab = np.zeros((n, int(shape[1]), int(shape[2])) + tail, dtype=np.float32)
        g.copyToArray(slab, (int(lo[0]) + x0, int(lo[1]), int(lo[2])))
        if channels == 3:
            for c in range(3):
                out[q, ..., c] = _downsample(np.ascontiguousarray(slab[..., c]), factor)[0]
        else:
            out[q] = _downsample(slab, factor)[0]
    return out


def _transform_vectors(v: np.ndarray, m: np.ndarray, vector_type: str) -> np.ndarray:
    """Apply the 4x4 ``m`` to (..., 3) vectors the way OpenVDB's VectorType says: contravariant
    relative (velocity, displacement) by its linear part, covariant (gradients, normals) by the
    inverse transpose of it (renormalised for COVARIANT_NORMALIZE), contravariant absolute
    (positions) by the full affine map, invariant not at all."""
    vt = vector_type.lower().replace("_", " ")
    lin = m[:3, :3]
    if vt.startswith("invariant"):
        return v
    if vt.startswith("covariant"):
        a = np.linalg.inv(lin).T
        out = v @ a.T.astype(np.float32)
        if "normalize" in vt:
            n = np.linalg.norm(out, axis=-1, keepdims=True)
            out = np.divide(out, n, out=np.zeros_like(out), where=n > 0)
        return out.astype(np.float32)
    out = v @ lin.T.astype(np.float32)
    if "absolute" in vt:
        out = out + m[:3, 3].astype(np.float32)
    return out.astype(np.float32)


def read_vdb(path, grid: str = "density", vector_grid: Optional[str] = None, *,
             budget: Optional[int] = None, downsample: int = 1,
             frame: Optional[int] = None) -> Grid:
    """Read the float grid ``grid`` (and optionally the vec3 grid ``vector_grid``) of a VDB file
    into a dense ``Grid`` covering the float grid's active-voxel bounding box.

    Only the named grids are read. Double grids are read as float32. With ``downsample`` = f > 1
    the values are block-averaged f x f x f and the transform scaled to match (a trailing partial
    block averages the voxels it holds but is given a full block's extent). ``budget`` (bytes,
    default a quarter of memory) bounds the dense arrays; over it, ``BudgetError.factor`` is the
    downsampling that fits.

    Vectors: read on the same voxels, so the vector grid must have the same transform. Values in
    a grid marked world-space (OpenVDB's default: no ``is_local_space`` metadata) are used as
    they are; in a local-space grid they are taken to world space by the grid's transform
    according to its ``vector_type`` (see ``_transform_vectors``).

    Any failure, including a missing, truncated, corrupt or non-VDB file, a missing grid, an
    empty grid or a frustum transform, raises ``ReadError`` naming the file and grid.
    """
    path = os.fspath(path)
    factor = int(downsample)
    if factor < 1 or factor != downsample:
        raise ReadError(f"downsample must be a whole number >= 1, not {downsample!r}", path, grid)
    info = _inspect(path, grid)
    desc = _find(info, grid, "FLOAT", path)
    vdesc = _find(info, vector_grid, "VECTOR", path) if vector_grid else None
    channels = 4 if vector_grid else 1
    vdb = import_openvdb()

    # Metadata first: refuse an over-budget grid before its tree is even loaded.
    head = _call(vdb, "read the grid metadata", path, grid, vdb.readGridMetadata, path, grid)
    m_vdb = _matrix(head.transform, path, grid)
    meta = _meta(head)
    lo, hi = _int3(meta.get("file_bbox_min")), _int3(meta.get("file_bbox_max"))
    if lo is not None and hi is not None and np.all(hi >= lo):
        _budget(hi - lo + 1, factor, channels, budget, path, grid)

    g = _load(vdb, path, grid, desc, "FLOAT")
    if _call(vdb, "count active voxels", path, grid, g.activeVoxelCount) == 0:
        raise ReadError("the grid is empty (it has no active voxels)", path, grid)
    lo, hi = _active_box(vdb, g, path, grid)
    if np.any(hi < lo):
        raise ReadError("the grid is empty (it has no active voxels)", path, grid)
    if np.any(lo < -(1 << 30)) or np.any(hi >= 1 << 30):
        # openvdb's dense copy splits the box at (min + max) >> 1 in int32: beyond 2^30 that
        # overflows and the copy never returns (found by fuzzing a corrupt node origin).
        raise ReadError(f"its active voxels reach index {tuple(int(x) for x in lo)} .. "
                        f"{tuple(int(x) for x in hi)}, beyond the +-2^30 openvdb can copy "
                        "(a corrupt node origin?)", path, grid)
    shape = hi - lo + 1
    _budget(shape, factor, channels, budget, path, grid)
    values = _call(vdb, "copy the voxels", path, grid, _dense, g, lo, shape, factor, 1)
    _finite(values, "voxels", path, grid)
    gmeta = _meta(g)
    background = _get_quiet(g, "background")
    value_type = desc.value_type if desc else getattr(g, "valueTypeName", "")
    del g                            # its tree is no longer needed: free it before the vectors'

    vectors = None
    vmeta = {}
    if vector_grid:
        vg = _load(vdb, path, vector_grid, vdesc, "VECTOR")
        vm = _matrix(vg.transform, path, vector_grid)
        if not np.allclose(vm, m_vdb, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(m_vdb).max())):
            raise ReadError(f"the vector grid's transform differs from grid {grid!r}'s, so they "
                            "do not share voxels; resample one onto the other", path, vector_grid)
        vectors = _call(vdb, "copy the vectors", path, vector_grid, _dense, vg, lo, shape,
                        factor, 3)
        _finite(vectors, "vectors", path, vector_grid)
        vmeta = _meta(vg)
        vtype = str(vmeta.get("vector_type") or _get_quiet(vg, "vectorType") or "invariant")
        if bool(vmeta.get("is_local_space", False)):
            vectors = _transform_vectors(vectors, m_vdb, vtype)
        vmeta = {"vector_type": vtype, "vector_local_space": bool(vmeta.get("is_local_space"))}

    scale = np.diag([float(factor)] * 3 + [1.0])
    shift = np.eye(4)
    shift[:3, 3] = lo - 0.5          # our corner p -> VDB index p + lo - 0.5
    index_to_world = m_vdb @ shift @ scale
    out_meta = {
        "format": "vdb", "bbox_min": tuple(int(x) for x in lo),
        "bbox_max": tuple(int(x) for x in hi), "downsample": factor,
        "vdb_transform": m_vdb, "grid_class": str(gmeta.get("class", "unknown")),
        "background": background, "value_type": value_type,
        "openvdb": _version(vdb), **vmeta,
    }
    if vector_grid:
        out_meta["vector_name"] = vector_grid
    return Grid(values=values, index_to_world=index_to_world, source=path, name=grid,
                frame=frame, vectors=vectors, meta=out_meta)


# ---------------------------------------------------------------------------------------------
# Blender volume objects

def _sequence_file(path: str, vol, scene_frame: int):
    """The file of an image-sequence volume for ``scene_frame``, as Blender picks it
    (BKE_volume_sequence_frame + volume_filepath_get): the digits just before the extension are
    replaced by the sequence frame, zero-padded to as many digits. ``(path, file_frame)``."""
    d, base = os.path.split(path)
    stem, ext = os.path.splitext(base)
    m = re.search(r"(\d+)$", stem)
    if not m:
        return path, None          # Blender too ignores is_sequence without a frame number
    duration, start, offset = int(vol.frame_duration), int(vol.frame_start), int(vol.frame_offset)
    mode = vol.sequence_mode
    if duration == 0:
        raise ReadError("the volume sequence has a duration of 0 frames", path)
    f = int(scene_frame) - start + 1
    if mode == "CLIP":
        if f < 1 or f > duration:
            raise ReadError(f"frame {scene_frame} is outside the volume sequence (frames {start}"
                            f"..{start + duration - 1}, mode Clip): there is no volume then",
                            path)
    elif mode == "EXTEND":
        f = min(max(f, 1), duration)
    elif mode == "REPEAT":
        f %= duration
        if f == 0:
            f = duration
    elif mode == "PING_PONG":
        span = duration * 2 - 2
        if span > 0:
            f %= span
            if f == 0:
                f = span
            if f > duration:
                f = duration * 2 - f
        else:
            f = 1
    f += offset
    digits = len(m.group(1))
    number = f"-{-f:0{digits}d}" if f < 0 else f"{f:0{digits}d}"
    return os.path.join(d, stem[:m.start()] + number + ext), f


def _volume_file(obj, scene_frame: int):
    """``(path, file_frame, packed_bytes)`` for a volume object's data."""
    import bpy
    vol = obj.data
    packed = getattr(vol, "packed_file", None)
    if packed is not None:
        return None, None, bytes(packed.data)
    if not vol.filepath:
        raise ReadError(f"volume {vol.name!r} (object {obj.name!r}) has no file path")
    if vol.filepath.startswith("//") and not (vol.library or bpy.data.filepath):
        # abspath would silently resolve against the working directory instead
        raise ReadError("the volume's path is relative to the .blend file, which is not saved "
                        "yet; save it or use an absolute path", vol.filepath)
    path = os.path.normpath(bpy.path.abspath(vol.filepath, library=vol.library))
    if vol.is_sequence:
        path, f = _sequence_file(path, vol, scene_frame)
        return path, f, None
    return path, None, None


def _scene_frame(frame):
    if frame is not None:
        return int(frame)
    import bpy
    return int(bpy.context.scene.frame_current)


def read_volume_object(obj, grid: str = "density", vector_grid: Optional[str] = None, *,
                       frame: Optional[int] = None, budget: Optional[int] = None,
                       downsample: int = 1) -> Grid:
    """Read a Blender volume object's grid(s) into a world-space ``Grid``.

    The file is the datablock's ``filepath`` (absolute or ``//``-relative to the .blend or the
    library it comes from), the sequence file for ``frame`` (default: the scene's current frame),
    or the packed data (written to a temporary file that is always deleted). The sequence file is
    computed from frame_start/frame_duration/frame_offset/sequence_mode as Blender does, because
    ``grids.frame_filepath`` follows the frame only once it has been evaluated and the grids
    reloaded (and is empty for a missing file). ``index_to_world`` is ``matrix_world @`` the
    file's; vectors are turned by ``matrix_world`` too, since Blender keeps a volume's grids in
    object space (an invariant vector grid is turned like a velocity). Modifiers on the object
    are not applied: this reads the file.
    """
    if getattr(obj, "type", None) != "VOLUME":
        raise ReadError(f"object {getattr(obj, 'name', obj)!r} is not a volume object "
                        f"(type {getattr(obj, 'type', '?')})")
    scene_frame = _scene_frame(frame)
    path, file_frame, data = _volume_file(obj, scene_frame)
    kw = dict(grid=grid, vector_grid=vector_grid, budget=budget, downsample=downsample,
              frame=scene_frame if obj.data.is_sequence or frame is not None else None)
    if data is not None:
        where = f"volume {obj.data.name!r} (packed in the .blend)"
        fd, tmp = tempfile.mkstemp(suffix=".vdb", prefix="ptree_packed_")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            try:
                g = read_vdb(tmp, **kw)
            except ReadError as e:   # name the datablock, not the temporary file
                msg, tail = str(e), str(ReadError("", e.path, e.grid))
                msg = msg[:-len(tail)] if msg.endswith(tail) else msg
                err = BudgetError(msg, e.factor, where, e.grid) if isinstance(e, BudgetError) \
                    else ReadError(msg, where, e.grid)
                raise err from e
        finally:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        g.source = where
    else:
        g = read_vdb(path, **kw)
    mw = np.array(obj.matrix_world, dtype=np.float64)
    g.index_to_world = mw @ g.index_to_world
    if g.vectors is not None:
        vt = g.meta.get("vector_type", "invariant")
        if vt.lower().startswith("invariant"):
            vt = "contravariant relative"   # object-space directions turn with the object
        g.vectors = _transform_vectors(g.vectors, mw, vt)
    g.meta.update(object=obj.name, matrix_world=mw, file_frame=file_frame)
    return g


def volume_grid_names(obj) -> list:
    """``[(name, kind), ...]`` of a volume object's grids from Blender's own grid list (for the
    UI; no openvdb import), kind in FLOAT/VECTOR/OTHER. Loads the grid metadata if needed; a file
    that fails the safety check gives ``ReadError`` rather than reaching Blender's reader."""
    if getattr(obj, "type", None) != "VOLUME":
        return []
    grids = obj.data.grids
    if not grids.is_loaded:
        try:
            path = _volume_file(obj, _scene_frame(None))[0]
        except ReadError:
            return []          # e.g. out of the sequence's range: Blender has no grids then
        if path is not None:
            _inspect(path)
        if not grids.load():
            raise ReadError(f"Blender could not load the volume: {grids.error_message}",
                            path or f"volume {obj.data.name!r}")
    return [(g.name, _BLENDER_KINDS.get(g.data_type, "OTHER")) for g in grids]


# ---------------------------------------------------------------------------------------------
# Writing

def write_vdb(path, grids: dict, voxel_size=1.0, origin=(0.0, 0.0, 0.0)) -> None:
    """Write dense arrays to a .vdb: a 3D float array becomes a FloatGrid, an (nx, ny, nz, 3)
    array a Vec3SGrid (world-space, OpenVDB's default). Array index (i, j, k) is the voxel
    centred at ``origin + voxel_size * (i, j, k)``; ``voxel_size`` is a number or three.
    Zero voxels stay inactive background (tolerance 0), so the active box is where the data is.
    """
    path = os.fspath(path)
    vdb = import_openvdb()
    s = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,))
    o = np.broadcast_to(np.asarray(origin, dtype=np.float64), (3,))
    # createLinearTransform takes a row-vector matrix: translation in the last row.
    rows = [[s[0], 0, 0, 0], [0, s[1], 0, 0], [0, 0, s[2], 0], [o[0], o[1], o[2], 1]]
    out = []
    for name, arr in grids.items():
        a = np.ascontiguousarray(arr, dtype=np.float32)
        if a.ndim == 3:
            g = vdb.FloatGrid()
            g.copyFromArray(a, (0, 0, 0), 0.0)
        elif a.ndim == 4 and a.shape[3] == 3:
            g = vdb.Vec3SGrid()
            try:
                g.copyFromArray(a, (0, 0, 0), (0.0, 0.0, 0.0))
            except TypeError:     # bindings whose vector tolerance is a scalar
                g.copyFromArray(a, (0, 0, 0), 0.0)
        else:
            raise PTreeError(f"grid {name!r}: expected a 3D array or (nx, ny, nz, 3), got shape "
                             f"{a.shape}")
        g.name = str(name)
        g.transform = vdb.createLinearTransform([[float(x) for x in r] for r in rows])
        out.append(g)
    try:
        vdb.write(path, out)
    except _native_errors(vdb) as e:
        raise PTreeError(f"could not write {path!r}: {type(e).__name__}: {e}") from e
