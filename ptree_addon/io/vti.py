"""VTK ImageData XML files (``.vti``, ParaView, VTK, simulation output), read with the standard
library and numpy alone: ``vtk`` itself is a large native package that Blender does not ship, so
it is not a dependency, and the XML format is simple enough to read exactly here.

- Geometry: ``WholeExtent`` (x0 x1 y0 y1 z0 z1), ``Origin``, ``Spacing`` and ``Direction`` (a 3x3
  row-major matrix, VTK 9; identity when absent): point ijk sits at
  ``Origin + Direction @ (Spacing * ijk)``. Point data are voxel centres at the points; cell
  data are voxels between them.
- The array: the one named by ``array``, else the PointData's active ``Scalars``, else its
  first one-component array, else the same from CellData. A vector array (3 components) is read
  as its magnitude, with a note.
- Encodings: ``ascii``, inline ``binary`` (base64) and ``appended`` (``raw`` or ``base64``),
  each uncompressed or compressed by ``vtkZLibDataCompressor`` or ``vtkLZMADataCompressor``,
  with UInt32 or UInt64 headers, little- or big-endian. One piece per file.
- Sizes: the extent is checked against the memory budget, and every block's declared size
  against what the file holds, before anything is decoded; compressed blocks are inflated no
  further than their declared size (no decompression bombs). XML with entity declarations is
  refused.
"""
from __future__ import annotations

import base64
import binascii
import lzma
import os
import re
import xml.etree.ElementTree as ET
import zlib
from typing import Optional

import numpy as np

from . import common
from .errors import ReadError
from .grid import Grid

FMT = "VTK ImageData"
TYPES = {"Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4",
         "UInt32": "u4", "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8"}
MAX_XML = 256 << 20      # the XML part (inline and ascii data included) read at most


def _split(data: bytes, path: str):
    """(the XML text, the appended block's bytes after "_" or None, its encoding)."""
    if b"<!ENTITY" in data[:1 << 16] or b"<!DOCTYPE" in data[:1 << 16]:
        raise ReadError("the XML declares a DOCTYPE or entities, which a .vti file never "
                        "does; refused", path)
    start = data.find(b"<AppendedData")
    if start < 0:
        return data, None, None
    tag_end = data.find(b">", start)
    if tag_end < 0:
        raise ReadError("the AppendedData tag is not closed (truncated)", path)
    tag = data[start:tag_end + 1].decode("latin-1")
    m = re.search(r'encoding\s*=\s*"([^"]*)"', tag)
    encoding = m.group(1) if m else "raw"
    under = data.find(b"_", tag_end)
    if under < 0:
        raise ReadError("the AppendedData block lacks its '_' marker (truncated)", path)
    end = data.rfind(b"</AppendedData>")
    block = data[under + 1:end if end > under else len(data)]
    xml = data[:start] + b"</VTKFile>"
    return xml, block, encoding


class _Reader:
    def __init__(self, path: str, root, block, encoding):
        self.path = path
        self.root = root
        self.block = block
        self.encoding = encoding
        self.order = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
        ht = root.get("header_type", "UInt32")
        if ht not in ("UInt32", "UInt64"):
            raise ReadError(f"unknown header_type {ht!r}", path)
        self.htype = np.dtype(self.order + TYPES[ht])
        comp = root.get("compressor", "")
        if comp in ("", None):
            self.compressor = None
        elif comp == "vtkZLibDataCompressor":
            self.compressor = "zlib"
        elif comp == "vtkLZMADataCompressor":
            self.compressor = "lzma"
        else:
            raise ReadError(f"compressor {comp!r} is not supported (zlib and LZMA are; "
                            "save uncompressed or with zlib in ParaView)", path)

    # -- the bytes of one array
    def decode(self, el, nbytes: int) -> bytes:
        fmt = el.get("format", "ascii")
        if fmt == "appended":
            if self.block is None:
                raise ReadError("an array refers to appended data but the file has none",
                                self.path)
            try:
                off = int(el.get("offset", "0"))
            except ValueError:
                raise ReadError(f"bad offset {el.get('offset')!r}", self.path) from None
            if not 0 <= off <= len(self.block):
                raise ReadError(f"appended offset {off} is beyond the data block "
                                f"({len(self.block)} bytes; truncated?)", self.path)
            if self.encoding == "base64":
                return self._b64_blocks(self.block[off:], nbytes)
            if self.encoding != "raw":
                raise ReadError(f"unknown AppendedData encoding {self.encoding!r}", self.path)
            return self._raw_blocks(memoryview(self.block)[off:], nbytes)
        if fmt == "binary":
            text = re.sub(rb"\s+", b"", (el.text or "").encode("ascii", "replace"))
            return self._b64_blocks(text, nbytes)
        raise ReadError(f"unknown DataArray format {fmt!r}", self.path)

    def _header_ints(self, raw: bytes, n: int):
        need = n * self.htype.itemsize
        if len(raw) < need:
            raise ReadError("a data block's header is truncated", self.path)
        return [int(v) for v in np.frombuffer(raw[:need], dtype=self.htype)]

    def _raw_blocks(self, buf, nbytes: int) -> bytes:
        hs = self.htype.itemsize
        if self.compressor is None:
            (size,) = self._header_ints(bytes(buf[:hs]), 1)
            self._check(size, nbytes)
            if len(buf) < hs + size:
                raise ReadError(f"an array declares {size:,} bytes but the file holds "
                                f"{max(0, len(buf) - hs):,} (truncated)", self.path)
            return bytes(buf[hs:hs + size])
        nb, bsize, last = self._header_ints(bytes(buf[:3 * hs]), 3)
        self._check_blocks(nb, bsize, last, nbytes)
        sizes = self._header_ints(bytes(buf[:(3 + nb) * hs]), 3 + nb)[3:]
        pos = (3 + nb) * hs
        if pos + sum(sizes) > len(buf):
            raise ReadError("the compressed blocks run past the end of the file (truncated)",
                            self.path)
        out = bytearray()
        for i, cs in enumerate(sizes):
            want = last if (i == nb - 1 and last) else bsize
            out += self._inflate(bytes(buf[pos:pos + cs]), want)
            pos += cs
        return bytes(out)

    def _b64(self, text: bytes) -> bytes:
        try:
            return base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError) as e:
            raise ReadError(f"bad base64 data ({e})", self.path) from None

    def _b64_blocks(self, text: bytes, nbytes: int) -> bytes:
        hs = self.htype.itemsize
        if self.compressor is None:
            # VTK encodes the byte count and the data together (no padding after the count);
            # some writers encode the count on its own first (then it ends in "=" padding)
            hl = _b64len(hs)
            (size,) = self._header_ints(self._b64(text[:hl])[:hs], 1)
            self._check(size, nbytes)
            if text[hl - 1:hl] == b"=":
                out = self._b64(text[hl:hl + _b64len(size)])
            else:
                out = self._b64(text[:_b64len(hs + size)])[hs:]
            if len(out) < size:
                raise ReadError("the base64 data are shorter than declared (truncated)",
                                self.path)
            return out[:size]
        head3 = self._b64(text[:_b64len(3 * hs)])
        nb, bsize, last = self._header_ints(head3, 3)
        self._check_blocks(nb, bsize, last, nbytes)
        hlen = _b64len((3 + nb) * hs)
        sizes = self._header_ints(self._b64(text[:hlen]), 3 + nb)[3:]
        body = self._b64(text[hlen:hlen + _b64len(sum(sizes))])
        if len(body) < sum(sizes):
            raise ReadError("the compressed blocks are shorter than declared (truncated)",
                            self.path)
        out, pos = bytearray(), 0
        for i, cs in enumerate(sizes):
            want = last if (i == nb - 1 and last) else bsize
            out += self._inflate(body[pos:pos + cs], want)
            pos += cs
        return bytes(out)

    def _check(self, size: int, nbytes: int):
        if size != nbytes:
            raise ReadError(f"an array's block declares {size:,} bytes where the extent "
                            f"needs {nbytes:,}", self.path)

    def _check_blocks(self, nb, bsize, last, nbytes):
        total = (nb - 1) * bsize + (last or bsize) if nb else 0
        if nb < 0 or bsize < 0 or last < 0 or nb > (1 << 24) or total != nbytes:
            raise ReadError(f"the compressed header declares {nb} blocks of {bsize:,} bytes "
                            f"(last {last:,}) where the extent needs {nbytes:,} bytes",
                            self.path)

    def _inflate(self, data: bytes, want: int) -> bytes:
        try:
            if self.compressor == "zlib":
                d = zlib.decompressobj()
                out = d.decompress(data, want)
            else:
                d = lzma.LZMADecompressor()
                out = d.decompress(data, max_length=want)
        except (zlib.error, lzma.LZMAError) as e:
            raise ReadError(f"a compressed block is corrupt ({e})", self.path) from None
        if len(out) != want:
            raise ReadError(f"a compressed block inflates to {len(out):,} bytes, not the "
                            f"{want:,} declared (corrupt)", self.path)
        return out


def _b64len(n: int) -> int:
    return 4 * ((n + 2) // 3)


def _floats(text, n, what, path):
    try:
        v = [float(x) for x in (text or "").split()]
    except ValueError:
        raise ReadError(f"{what} {text!r} is not numbers", path) from None
    if len(v) != n or not all(np.isfinite(v)):
        raise ReadError(f"{what} {text!r} is not {n} finite numbers", path)
    return np.array(v)


def _parse(path: str):
    size = common.regular_file(path, FMT)
    with open(path, "rb") as f:
        data = f.read()
    if len(data) != size:
        raise ReadError("the file changed while it was read", path)
    xml, block, encoding = _split(data, path)
    if len(xml) > MAX_XML:
        raise ReadError(f"the XML part is {len(xml):,} bytes: store the data appended "
                        "(binary) rather than ascii", path)
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise ReadError(f"not a readable {FMT} file: the XML is malformed ({e})", path) \
            from None
    if root.tag != "VTKFile" or root.get("type") != "ImageData":
        raise ReadError(f"a VTK XML file of type {root.get('type')!r}, not ImageData (only "
                        ".vti image data can be read)", path)
    img = root.find("ImageData")
    if img is None:
        raise ReadError("the file has no ImageData element", path)
    return root, img, block, encoding


def _geometry(img, piece, path):
    ext = [int(round(v)) for v in _floats(piece.get("Extent") or img.get("WholeExtent"), 6,
                                          "Extent", path)]
    origin = _floats(img.get("Origin", "0 0 0"), 3, "Origin", path)
    spacing = _floats(img.get("Spacing", "1 1 1"), 3, "Spacing", path)
    direction = _floats(img.get("Direction", "1 0 0 0 1 0 0 0 1"), 9, "Direction",
                        path).reshape(3, 3)
    npts = tuple(ext[2 * a + 1] - ext[2 * a] + 1 for a in range(3))
    if any(n < 1 for n in npts):
        raise ReadError(f"the extent {ext} is empty", path)
    return ext, origin, spacing, direction, npts


def _choose(piece, array: Optional[str], path: str):
    """(the DataArray element, 'point' or 'cell')."""
    found = []
    for kind, tag in (("point", "PointData"), ("cell", "CellData")):
        el = piece.find(tag)
        if el is None:
            continue
        arrays = el.findall("DataArray")
        found += [(a.get("Name", ""), kind) for a in arrays]
        if array is not None:
            hit = next((a for a in arrays if a.get("Name") == array), None)
            if hit is not None:
                return hit, kind
            continue
        active = el.get("Scalars")
        hit = next((a for a in arrays if active and a.get("Name") == active), None) or \
            next((a for a in arrays if a.get("NumberOfComponents", "1") == "1"), None) or \
            (arrays[0] if arrays else None)
        if hit is not None:
            return hit, kind
    names = ", ".join(f"{n!r} ({k})" for n, k in found) or "none"
    if array is not None:
        raise ReadError(f"no array named {array!r}; arrays: {names}", path, array)
    raise ReadError("the image data hold no data arrays", path)


def inspect(path) -> dict:
    path = os.fspath(path)
    root, img, block, encoding = _parse(path)
    piece = img.find("Piece")
    if piece is None:
        raise ReadError("the ImageData has no Piece", path)
    ext, origin, spacing, direction, npts = _geometry(img, piece, path)
    el, kind = _choose(piece, None, path)
    shape = npts if kind == "point" else tuple(max(1, n - 1) for n in npts)
    return {"format": FMT + " (.vti)", "shape": shape, "voxel_size": tuple(np.abs(spacing)),
            "units": "file units", "frames": 1, "dtype": el.get("type", "?"),
            "notes": [f"array {el.get('Name', '')!r} ({kind} data)"],
            "axes": "x, y, z: the image's own axes (Direction)"}


# long: one file's checks in the order a damaged file meets them, then its data decoded
def read_vti(path, array: Optional[str] = None, *, downsample: int = 1,
             budget: Optional[int] = None, frame: Optional[int] = None) -> Grid:
    """One array of a ``.vti`` file as a ``Grid`` (see the module's notes). Every failure
    raises ``ReadError`` naming the file."""
    path = os.fspath(path)
    factor = common.check_factor(downsample, path)
    root, img, block, encoding = _parse(path)
    pieces = img.findall("Piece")
    if len(pieces) != 1:
        raise ReadError(f"the image data have {len(pieces)} pieces; one is supported (save "
                        "as one piece, or merge the pieces in ParaView)", path)
    piece = pieces[0]
    ext, origin, spacing, direction, npts = _geometry(img, piece, path)
    el, kind = _choose(piece, array, path)
    name = el.get("Name", "") or "scalars"
    shape = npts if kind == "point" else tuple(max(1, n - 1) for n in npts)
    if kind == "cell" and any(n == 1 for n in npts):
        shape = tuple(n if n == 1 else n - 1 for n in npts)
    shape = common.check_dims(shape, path, FMT)
    t = el.get("type", "")
    if t not in TYPES:
        raise ReadError(f"array {name!r} has type {t!r}; readable types: {sorted(TYPES)}",
                        path, name)
    try:
        comps = int(el.get("NumberOfComponents", "1"))
    except ValueError:
        raise ReadError("bad NumberOfComponents", path, name) from None
    if not 1 <= comps <= 16:
        raise ReadError(f"array {name!r} has {comps} components", path, name)
    reader = _Reader(path, root, block, encoding)
    dtype = np.dtype(reader.order + TYPES[t])
    count = int(np.prod(shape, dtype=np.int64)) * comps
    common.budget_check(shape, factor, budget, path, name,
                        extra_bytes_per_voxel=comps * dtype.itemsize * (
                            2 if reader.compressor else 1) + 4 * (comps > 1))
    notes = []
    with common.reading(FMT, path, name, what="decode the data of"):
        if el.get("format", "ascii") == "ascii":
            flat = np.array((el.text or "").split(), dtype=np.float64)
            if flat.size != count:
                raise ReadError(f"array {name!r} holds {flat.size:,} numbers where the extent "
                                f"needs {count:,}", path, name)
        else:
            raw = reader.decode(el, count * dtype.itemsize)
            flat = np.frombuffer(raw, dtype=dtype, count=count)
    if comps > 1:
        flat = np.linalg.norm(flat.reshape(-1, comps).astype(np.float32), axis=1)
        notes.append(f"array {name!r} has {comps} components: read as their magnitude")
    # x runs fastest in the file: (z, y, x) in C order
    zyx = flat.reshape(shape[::-1])
    xyz = zyx.transpose(2, 1, 0)
    values = common.dense_xyz(xyz, shape, factor)
    del flat, zyx, xyz
    lin = direction * spacing[None, :]              # columns: one step along i, j, k
    a = np.eye(4)
    a[:3, :3] = lin
    first = origin + lin @ np.array(ext[0::2], dtype=np.float64)
    if kind == "cell":
        first = first + lin @ np.array([0.5 if n > 1 else 0.0 for n in npts])
    a[:3, 3] = first
    meta = {"units": "file units", "array": name, "data": kind, "vti_type": t,
            "encoding": el.get("format", "ascii") + (
                f" ({encoding})" if el.get("format") == "appended" else ""),
            "compressor": reader.compressor, "extent": tuple(ext),
            "axes": "x, y, z: the image's own axes (Direction)"}
    return common.make_grid(values, a, path, FMT, name, factor, meta, notes, frame)


def looks_like(head: bytes) -> bool:
    """A VTK XML ImageData file by its first bytes."""
    h = head[:4096].lstrip(b"\xef\xbb\xbf \t\r\n")
    if not (h.startswith(b"<?xml") or h.startswith(b"<VTKFile")):
        return False
    return b"<VTKFile" in h and re.search(rb'type\s*=\s*"ImageData"', h) is not None
