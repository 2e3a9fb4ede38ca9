"""The VDB file check: pure Python, before any native code sees the file.

openvdb is native code: a crash there takes Blender and the user's unsaved work with it.
Fuzzing the bindings found a corrupt count in the header making openvdb loop for minutes, a
metadata string that is not UTF-8 aborting the process, and (with delayed loading) corrupt voxel
data segfaulting. So every file is first checked here, in Python: it must exist, be a regular
non-empty file, start with the VDB magic number, and have a header, metadata and grid
descriptors whose counts, string lengths, text and offsets all fit inside the file (which also
catches truncation). Only then does openvdb see it, with delayed loading off
(``vdb_native.eager_load``). Corruption inside the compressed voxel data cannot be checked
without decoding it: openvdb reports what it detects (converted to ``ReadError``); damage it does
not detect gives wrong values, not a crash.

``inspect_vdb`` is the check; it also lists the grids from their descriptors, which is all
``list_grids`` needs for a file with grid offsets. Nothing here imports openvdb or bpy.
"""
from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass
from typing import Optional

from .errors import ReadError

__all__ = ["VDB_MAGIC", "KINDS", "GridDescriptor", "VdbFileInfo", "inspect_vdb"]

# The first 8 bytes of every VDB file: OPENVDB_MAGIC 0x56444220 as a little-endian int64, i.e.
# the bytes " BDV" followed by four zero bytes.
VDB_MAGIC = struct.pack("<q", 0x56444220)
_MIN_FILE_VERSION = 221     # openvdb refuses older files itself ("no longer supported")
_MAX_FILE_VERSION = 299     # current is 225; anything far above is a corrupt header
_MAX_NAME = 1 << 16         # longer grid/type/metadata names mean a corrupt length field

# The kind of grid (FLOAT / VECTOR; anything else is OTHER) by tree value type.
KINDS = {"float": "FLOAT", "double": "FLOAT", "vec3s": "VECTOR", "vec3d": "VECTOR"}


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
class GridDescriptor:
    name: str
    type_name: str     # the tree type, e.g. "Tree_float_5_4_3" (half-float suffix removed)
    value_type: str    # "float", "double", "vec3s", ...
    kind: str          # FLOAT / VECTOR / OTHER
    instance_of: str


@dataclass
class VdbFileInfo:
    version: int
    has_offsets: bool
    grids: list        # of GridDescriptor; only the first one when the file has no grid offsets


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


def _check_root(r: _Reader, map_type: str, d: "GridDescriptor", end: int) -> None:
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


def inspect_vdb(path, grid: str = "") -> VdbFileInfo:
    """Check ``path`` is a plausible, complete VDB file and list its grids. ``ReadError`` (naming
    the file and ``grid``) if not."""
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
            return _parse(f, size)
    except _Bad as e:
        raise ReadError(f"not a readable VDB file: {e}", path, grid) from None
    except OSError as e:
        raise ReadError(f"cannot read the file: {e}", path, grid) from None


def _parse(f, size: int) -> VdbFileInfo:
    """The whole check of an open file of ``size`` bytes; ``_Bad`` at the first inconsistency."""
    if size == 0:
        raise _Bad("the file is empty")
    head = f.read(8)
    if len(head) < 8 and VDB_MAGIC.startswith(head):
        raise _Bad(f"it is truncated (only {size} bytes)")
    if head != VDB_MAGIC:
        raise _Bad(_not_vdb(head))
    r = _Reader(f, size)
    version, has_offsets = _file_header(r)
    _skip_metamap(r, size)       # file-level metadata
    count = r.i32()
    if count < 0 or count > (size - r.pos) // 36:   # a descriptor is >= 36 bytes
        raise _Bad(f"its grid count ({count}) does not fit in the file (truncated or "
                   "corrupt)")
    grids = []
    for _ in range(count):
        d, offsets = _descriptor(r)
        grids.append(d)
        if not has_offsets:
            break        # grids are streamed back to back: nothing to skip by
        _check_grid(r, version, d, offsets, size)
    return VdbFileInfo(version, has_offsets, grids)


def _file_header(r: _Reader):
    """``(version, has_offsets)`` from the header after the magic number, up to its UUID."""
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
    return version, has_offsets


def _descriptor(r: _Reader):
    """One grid descriptor: ``(GridDescriptor, (grid_pos, block_pos, end_pos))``."""
    unique = r.string()
    type_name = r.string()
    parent = r.string()
    offsets = r.i64(), r.i64(), r.i64()
    if type_name.endswith("_HalfFloat"):   # stored as half, read as float
        type_name = type_name[:-len("_HalfFloat")]
    vt = _value_type(type_name)
    # Duplicate names are made unique with "\x1e<index>"; openvdb strips it again.
    return GridDescriptor(unique.split("\x1e")[0], type_name, vt, KINDS.get(vt, "OTHER"),
                          parent), offsets


def _check_grid(r: _Reader, version: int, d: GridDescriptor, offsets, size: int) -> None:
    """A grid's offsets must be in order and inside the file; then its own header (compression
    flags, metadata, transform type name) and its root node are checked, and ``r`` left at the
    grid's end."""
    gpos, bpos, epos = offsets
    if not (r.pos <= gpos <= bpos <= epos):
        raise _Bad("its grid offsets are inconsistent (corrupt)")
    if epos > size:
        raise _Bad(f"it is truncated: grid {d.name!r} should end at byte "
                   f"{epos} but the file has {size} bytes")
    r.seek(gpos)
    if version >= 222:
        r.u32(bpos)
    _skip_metamap(r, bpos)
    map_type = r.string(bpos, limit=256)
    if not d.instance_of:        # an instance has no tree of its own
        _check_root(r, map_type, d, bpos)
    r.seek(epos)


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
