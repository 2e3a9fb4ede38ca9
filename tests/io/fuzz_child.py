"""Fuzzing the readers with damaged files: the mutation engine, the child process that reads the
files, and the driver that runs children and attributes crashes.

Three roles, one file (the child must import nothing from pytest, and the real Blender, which
has no pytest, runs the same code):

    python tests/io/fuzz_child.py fuzz [--vdb N] [--image N] [--formats N] [--seed S] [--blender]
        the driver: make the seed files, mutate them, read every case in child processes and
        print the summary table (``--blender``: the children are the real Blender 5.2,
        /work/shared/tools/real-blender, instead of this Python's bpy wheel)
    python tests/io/fuzz_child.py bases DIR       (child) write the valid seed files into DIR
    python tests/io/fuzz_child.py child MANIFEST START    (child) read cases START.. of MANIFEST

``tests/io/test_fuzz.py`` drives the same functions from pytest.

The child limits its address space (RLIMIT_AS, default 4 GiB: bpy imports under it, a runaway
allocation fails fast instead of swapping) before it imports bpy. It prints a line before it
starts each case and one when the case ends, so when the process dies (a signal in native code)
or stops answering (a hang, killed after the timeout) the driver knows which case did it, records
it, and starts a new child at the next case.

Every case must end in ``ReadError`` or in a valid read (a ``Grid`` of finite float32 values);
a signal, a hang, another exception type or a grid with NaN/inf values is a failure.
"""
from __future__ import annotations

import copy
import gzip
import json
import os
import random
import selectors
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import traceback
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
TAG = "@@FUZZ "                    # protocol lines on the child's stdout start with this
FIXED_UUID = b"0F0F0F0F-1111-4222-8333-444444444444"   # seed files get this, for determinism
DEFAULT_MEM_MIB = 4096
DEFAULT_TIMEOUT = 30.0             # seconds per case
STARTUP_TIMEOUT = 120.0            # a child's own start (importing bpy, or Blender starting)
REAL_BLENDER = "/work/shared/tools/real-blender"


# =============================================================================================
# Little helpers

def _u32(d, o):
    return struct.unpack_from("<I", d, o)[0]


def _i32(d, o):
    return struct.unpack_from("<i", d, o)[0]


def _i64(d, o):
    return struct.unpack_from("<q", d, o)[0]


def _bits_on(mask: bytes):
    """Indices of the set bits of an openvdb node mask (64-bit little-endian words)."""
    v = int.from_bytes(mask, "little")
    out = []
    while v:
        low = v & -v
        out.append(low.bit_length() - 1)
        v ^= low
    return out


def _popcount(mask: bytes) -> int:
    return bin(int.from_bytes(mask, "little")).count("1")


def _string(s: bytes) -> bytes:
    return struct.pack("<I", len(s)) + s


# =============================================================================================
# VDB layout: where every field of a file is (for targeted mutations), and a model of its grids
# and metadata entries that can be edited and written back with consistent offsets

class _Walk(Exception):
    pass


class VdbLayout:
    """The byte layout of a VDB file written by io::File (grid offsets present).

    ``fields``: (offset, size, kind, label) of every structural field found, kinds u8/u32/i32/
    i64 (integers), f32/f64 (values), mask, str, uuid; ``chunks``: (offset, size, label) of
    compressed data; ``grids``: per grid a dict with the descriptor and block extents, the leaf
    buffers' extents and where the topology starts. Walking stops quietly at anything it does
    not know (it is used on the valid seed files only)."""

    VSIZE = {"float": 4, "double": 8, "vec3s": 12, "vec3d": 24, "int32": 4, "int64": 8,
             "bool": 1, "vec3i": 12}
    MAPS = {"UniformScaleMap": 120, "ScaleMap": 120, "UniformScaleTranslateMap": 144,
            "ScaleTranslateMap": 144, "TranslationMap": 24}

    def __init__(self, data: bytes):
        self.data = data
        self.fields = []
        self.chunks = []
        self.grids = []
        self.file_meta = []          # (start, end, name) of each file-level metadata entry
        self.meta_count_off = None
        self.grid_count_off = None
        self._walk()

    def f(self, off, size, kind, label):
        self.fields.append((off, size, kind, label))

    def _str(self, o, label):
        n = _u32(self.data, o)
        self.f(o, 4, "u32", label + ".len")
        if n:
            self.f(o + 4, n, "str", label)
        return o + 4 + n, self.data[o + 4:o + 4 + n]

    def _metamap(self, o, label, entries=None):
        d = self.data
        count = _u32(d, o)
        self.f(o, 4, "u32", label + ".count")
        o += 4
        for k in range(count):
            start = o
            o, name = self._str(o, f"{label}[{k}].name")
            o, typ = self._str(o, f"{label}[{k}].type")
            size = _u32(d, o)
            self.f(o, 4, "u32", f"{label}[{k}].size")
            o += 4
            kind = {"int32": "i32", "int64": "i64", "vec3i": "vec3i", "bool": "u8",
                    "float": "f32", "double": "f64"}.get(typ.decode("latin-1"), "str")
            if kind == "vec3i":
                for c in range(3):
                    self.f(o + 4 * c, 4, "i32", f"{label}[{name.decode('latin-1')}][{c}]")
            else:
                self.f(o, size, kind, f"{label}[{name.decode('latin-1')}]")
            o += size
            if entries is not None:
                entries.append((start, o, name.decode("latin-1")))
        return o

    def _walk(self):
        d = self.data
        try:
            self.f(8, 4, "u32", "version")
            self.f(12, 4, "u32", "library major")
            self.f(16, 4, "u32", "library minor")
            self.f(20, 1, "u8", "has grid offsets")
            self.f(21, 36, "uuid", "uuid")
            self.meta_count_off = 57
            o = self._metamap(57, "file meta", self.file_meta)
            self.grid_count_off = o
            count = _i32(d, o)
            self.f(o, 4, "i32", "grid count")
            o += 4
            for k in range(count):
                g = {"desc": o}
                o, name = self._str(o, f"grid{k}.name")
                o, typ = self._str(o, f"grid{k}.type")
                o, parent = self._str(o, f"grid{k}.instance parent")
                for j, what in enumerate(("gpos", "bpos", "epos")):
                    g[what] = _i64(d, o + 8 * j)
                    self.f(o + 8 * j, 8, "i64", f"grid{k}.{what}")
                o += 24
                g.update(name=name, type=typ, parent=parent, desc_end=o, leaves=[],
                         topo=None, meta=[])
                self.grids.append(g)
                try:
                    self._grid(k, g)
                except (_Walk, struct.error, IndexError, KeyError, ValueError):
                    pass
                o = g["epos"]
        except (_Walk, struct.error, IndexError, KeyError, ValueError):
            pass

    def _grid(self, k, g):
        d = self.data
        o = g["gpos"]
        self.f(o, 4, "u32", f"grid{k}.compression")
        compression = _u32(d, o)
        o = self._metamap(o + 4, f"grid{k}.meta", g["meta"])
        g["meta_end"] = o
        o, mname = self._str(o, f"grid{k}.transform type")
        msize = self.MAPS[mname.decode()]
        for j in range(msize // 8):
            self.f(o + 8 * j, 8, "f64", f"grid{k}.transform[{j}]")
        o += msize
        g["topo"] = o
        if g["parent"]:
            return
        typ = g["type"].decode()
        half = typ.endswith("_HalfFloat")
        vt = typ.split("_")[1]
        if not typ.endswith("_5_4_3") and not half:
            raise _Walk("unknown tree configuration")
        vsize = self.VSIZE[vt]
        ctx = {"k": k, "comp": compression, "vsize": vsize, "leaves": g["leaves"]}
        self.f(o, 4, "i32", f"grid{k}.buffer count")
        o += 4
        self.f(o, vsize, "f32", f"grid{k}.background")
        o += vsize
        tiles, children = _u32(d, o), _u32(d, o + 4)
        self.f(o, 4, "u32", f"grid{k}.root tiles")
        self.f(o + 4, 4, "u32", f"grid{k}.root children")
        o += 8
        for t in range(tiles):
            for c in range(3):
                self.f(o + 4 * c, 4, "i32", f"grid{k}.tile{t}.origin[{c}]")
            self.f(o + 12, vsize, "f32", f"grid{k}.tile{t}.value")
            self.f(o + 12 + vsize, 1, "u8", f"grid{k}.tile{t}.active")
            o += 13 + vsize
        for c in range(children):
            for j in range(3):
                self.f(o + 4 * j, 4, "i32", f"grid{k}.child{c}.origin[{j}]")
            o = self._internal(o + 12, 5, ctx, f"grid{k}.root{c}")
        if o != g["bpos"]:
            raise _Walk(f"topology ends at {o}, blocks start at {g['bpos']}")
        o = g["bpos"]
        for n, leaf in enumerate(g["leaves"]):
            start = o
            self.f(o, 64, "mask", f"grid{k}.leaf{n}.buffer mask")
            on = _popcount(d[o:o + 64])
            o = self._values(o + 64, 512, on, ctx, f"grid{k}.leaf{n}")
            leaf["buffer"] = (start, o)
        if o != g["epos"]:
            raise _Walk(f"buffers end at {o}, grid ends at {g['epos']}")

    def _internal(self, o, log2, ctx, label):
        d = self.data
        n = 1 << (3 * log2)
        mb = n // 8
        self.f(o, mb, "mask", label + ".child mask")
        self.f(o + mb, mb, "mask", label + ".value mask")
        child_mask = d[o:o + mb]
        on = _popcount(d[o + mb:o + 2 * mb])
        o = self._values(o + 2 * mb, n, on, ctx, label)
        for i, _ in enumerate(_bits_on(child_mask)):
            if log2 == 5:
                o = self._internal(o, 4, ctx, f"{label}.n{i}")
            else:
                start = o
                self.f(o, 64, "mask", f"{label}.leaf{i}.mask")
                ctx["leaves"].append({"topo": (start, o + 64)})
                o += 64
        return o

    def _values(self, o, n, on, ctx, label):
        """readCompressedValues: metadata byte, inactive values, selection mask, data."""
        d = self.data
        meta = d[o]
        self.f(o, 1, "u8", label + ".value metadata")
        o += 1
        vs = ctx["vsize"]
        if meta in (2, 4, 5):
            self.f(o, vs, "f32", label + ".inactive value")
            o += vs
            if meta == 5:
                self.f(o, vs, "f32", label + ".inactive value 2")
                o += vs
        if meta in (3, 4, 5):
            self.f(o, n // 8, "mask", label + ".selection mask")
            o += n // 8
        count = on if (ctx["comp"] & 2) and meta != 6 else n
        if ctx["comp"] & 5:              # blosc or zip: a signed size, then the bytes
            size = _i64(d, o)
            self.f(o, 8, "i64", label + ".chunk size")
            o += 8
            self.chunks.append((o, abs(size), label))
            o += abs(size)
        else:
            self.chunks.append((o, count * vs, label))
            o += count * vs
        if o > len(d):
            raise _Walk("past the end")
        return o


class VdbModel:
    """A VDB file as editable parts: the header up to the metadata, the file metadata entries,
    and per grid its descriptor strings and block (grid header, topology, buffers)."""

    def __init__(self, data: bytes, lay: VdbLayout):
        self.head = data[:57]
        self.meta = [data[s:e] for s, e, _ in lay.file_meta]
        self.grids = []
        for g in lay.grids:
            self.grids.append({"name": g["name"], "type": g["type"], "parent": g["parent"],
                               "block": data[g["gpos"]:g["epos"]],
                               "brel": g["bpos"] - g["gpos"],
                               "stale": (g["gpos"], g["bpos"], g["epos"])})

    def bytes(self, fix_offsets: bool = True) -> bytes:
        out = bytearray(self.head)
        out += struct.pack("<I", len(self.meta))
        for m in self.meta:
            out += m
        out += struct.pack("<i", len(self.grids))
        for g in self.grids:
            out += _string(g["name"]) + _string(g["type"]) + _string(g["parent"])
            gpos = len(out) + 24
            offs = (gpos, gpos + g["brel"], gpos + len(g["block"])) if fix_offsets \
                else g["stale"]
            out += struct.pack("<qqq", *offs)
            out += g["block"]
        return bytes(out)


# =============================================================================================
# VDB mutations

VDB_CLASSES = ("bitflip", "bitflip_struct", "overwrite", "truncate", "huge_field",
               "type_swap", "chunks")
VDB_WEIGHTS = (80, 80, 50, 80, 100, 50, 60)          # per 500 cases
IMAGE_CLASSES = ("truncate", "bitflip", "overwrite", "huge_dims", "header_fields", "chunks",
                 "bomb")
IMAGE_WEIGHTS = (20, 20, 10, 23, 10, 14, 3)          # per 100 cases

TYPE_NAMES = [b"Tree_float_5_4_3", b"Tree_vec3s_5_4_3", b"Tree_double_5_4_3",
              b"Tree_vec3d_5_4_3", b"Tree_float_5_4_3_HalfFloat", b"Tree_vec3s_5_4_3_HalfFloat",
              b"Tree_int32_5_4_3", b"Tree_int64_5_4_3", b"Tree_bool_5_4_3", b"Tree_mask_5_4_3",
              b"Tree_vec3i_5_4_3", b"Tree_ptdataidx32_5_4_3", b"Tree_float_4_3_2",
              b"Tree_float_5_4_3_5", b"", b"Tree_", b"Tree_float", b"Grid_float"]

HOSTILE = {
    1: [0, 1, 2, 5, 6, 7, 0x7f, 0x80, 0xff],
    4: [0, 1, 2, 0xff, 0xffff, 0x10000, 0x7fffffff, 0x80000000, 0xfffffffe, 0xffffffff,
        0x40000000, 0x01000000],
    8: [0, 1, 2, -1, -2, 1 << 31, 1 << 32, 1 << 40, 1 << 62, (1 << 63) - 1, -(1 << 63),
        -(1 << 31), -(1 << 40)],
}


def _classes(n: int, names, weights):
    """``n`` class names in a fixed interleaved order with the weights' proportions."""
    total = sum(weights)
    counts = [n * w // total for w in weights]
    for i in range(n - sum(counts)):
        counts[i % len(counts)] += 1
    seq, left = [], list(counts)
    while any(left):
        for i, c in enumerate(left):
            if c:
                seq.append(names[i])
                left[i] -= 1
    return seq


def _set_int(d: bytearray, off: int, size: int, value: int) -> None:
    if off + size > len(d):
        return
    fmt = {1: "<B", 4: "<I", 8: "<Q"}[size]
    struct.pack_into(fmt, d, off, value % (1 << (8 * size)))


def _hostile(rng, size, old, file_size):
    if rng.random() < 0.3:     # relative to the old value or the file
        return rng.choice([old + 1, old - 1, old * 2, old + file_size, file_size,
                           file_size - 1, old ^ (1 << rng.randrange(8 * size)), -old])
    return rng.choice(HOSTILE[size])


def mutate_vdb(base: bytes, lay: VdbLayout, klass: str, rng: random.Random):
    """One mutant of ``base``: (bytes, note)."""
    d = bytearray(base)
    n = len(d)
    ints = [f for f in lay.fields if f[2] in ("u8", "u32", "i32", "i64")]
    struct_fields = [f for f in lay.fields]
    if klass == "bitflip":
        k = rng.choice([1, 1, 2, 3, 8])
        offs = []
        for _ in range(k):
            o = rng.randrange(n)
            b = rng.randrange(8)
            d[o] ^= 1 << b
            offs.append(f"{o}.{b}")
        return bytes(d), "flip " + ",".join(offs)
    if klass == "bitflip_struct":
        off, size, kind, label = rng.choice(struct_fields)
        o = off + rng.randrange(size)
        b = rng.randrange(8)
        d[o] ^= 1 << b
        return bytes(d), f"flip {o}.{b} in {label}"
    if klass == "overwrite":
        length = rng.choice([1, 2, 4, 8, 16, 64, 256])
        o = rng.randrange(n) if rng.random() < 0.5 else rng.choice(struct_fields)[0]
        fill = rng.choice(["zero", "ff", "random", "ascii"])
        pat = {"zero": b"\0" * length, "ff": b"\xff" * length,
               "random": bytes(rng.randrange(256) for _ in range(length)),
               "ascii": (b"density" * 40)[:length]}[fill]
        d[o:o + length] = pat
        return bytes(d[:n]), f"overwrite {length} bytes at {o} with {fill}"
    if klass == "truncate":
        r = rng.random()
        if r < 0.4:
            cut = rng.randrange(1, n)
        elif r < 0.8:
            off, size, _, label = rng.choice(struct_fields + [(c[0], c[1], "", c[2])
                                                               for c in lay.chunks])
            cut = max(1, min(n - 1, off + rng.choice([0, 1, size // 2, size, size - 1])))
        else:
            cut = n - rng.randrange(1, 65)
        return bytes(d[:cut]), f"truncate at {cut} of {n}"
    if klass == "huge_field":
        off, size, kind, label = rng.choice(ints + [f for f in lay.fields if f[2] == "vec3i"])
        size = {1: 1, 4: 4, 8: 8}.get(size, 4)
        old = int.from_bytes(d[off:off + size], "little", signed=kind in ("i32", "i64"))
        new = _hostile(rng, size, old, n)
        _set_int(d, off, size, new)
        return bytes(d), f"{label} @{off}: {old} -> {new}"
    m = VdbModel(base, lay)
    if klass == "type_swap":
        gi = rng.randrange(len(m.grids))
        g = m.grids[gi]
        others = [x["type"] for x in m.grids if x["type"] != g["type"]]
        new = rng.choice(others) if others and rng.random() < 0.4 else rng.choice(TYPE_NAMES)
        old = g["type"]
        g["type"] = new
        if rng.random() < 0.2 and len(m.grids) > 1:      # and swap the names too
            gj = (gi + 1) % len(m.grids)
            g["name"], m.grids[gj]["name"] = m.grids[gj]["name"], g["name"]
            return m.bytes(), f"grid{gi} type {old!r} -> {new!r}, names swapped"
        return m.bytes(), f"grid{gi} type {old!r} -> {new!r}"
    if klass == "chunks":
        return _chunk_edit(base, lay, m, rng)
    raise ValueError(klass)


def _chunk_edit(base, lay, m: VdbModel, rng):
    ops = ["dup_grid", "remove_grid", "swap_grids", "instance", "dup_meta", "remove_meta",
           "dup_grid_meta", "remove_grid_meta", "dup_leaf", "remove_leaf", "swap_leaves",
           "splice_block", "insert_bytes", "append", "stale_offsets"]
    op = rng.choice(ops)
    fix = rng.random() < 0.8
    G = m.grids
    gi = rng.randrange(len(G))
    g = G[gi]
    lg = lay.grids[gi]
    note = op
    if op == "dup_grid":
        c = copy.deepcopy(g)
        if rng.random() < 0.5:
            c["name"] = c["name"] + b"_copy"
        G.insert(gi + 1, c)
    elif op == "remove_grid":
        del G[gi]
        if G and rng.random() < 0.3:
            G.clear()
            note = "remove all grids"
    elif op == "swap_grids" and len(G) > 1:
        G[0], G[1] = G[1], G[0]
        G[0]["name"], G[1]["name"] = G[1]["name"], G[0]["name"]
        note = "swap grid blocks (names kept in place)"
    elif op == "instance":
        # grid gi becomes an instance of another (or itself, or a missing one): header only
        target = rng.choice([x["name"] for x in G] + [b"missing", g["name"]])
        if lg.get("topo"):
            g["block"] = g["block"][:lg["topo"] - lg["gpos"]]
            g["brel"] = len(g["block"])
        g["parent"] = target
        note = f"grid{gi} made an instance of {target!r}"
    elif op in ("dup_meta", "remove_meta") and m.meta:
        k = rng.randrange(len(m.meta))
        if op == "dup_meta":
            m.meta.insert(k, m.meta[k])
        else:
            del m.meta[k]
        note = f"{op} file entry {lay.file_meta[k][2]}"
    elif op in ("dup_grid_meta", "remove_grid_meta") and lg["meta"]:
        k = rng.randrange(len(lg["meta"]))
        s, e, name = lg["meta"][k]
        s, e = s - lg["gpos"], e - lg["gpos"]
        count_at = 4
        blk = bytearray(g["block"])
        cnt = _u32(blk, count_at)
        if op == "dup_grid_meta":
            blk[e:e] = blk[s:e]
            struct.pack_into("<I", blk, count_at, cnt + 1)
            g["brel"] += e - s
        else:
            del blk[s:e]
            struct.pack_into("<I", blk, count_at, cnt - 1)
            g["brel"] -= e - s
        g["block"] = bytes(blk)
        note = f"{op} grid{gi} entry {name}"
    elif op in ("dup_leaf", "remove_leaf", "swap_leaves") and lg["leaves"] \
            and "buffer" in lg["leaves"][-1]:
        leaves = [lf["buffer"] for lf in lg["leaves"]]
        k = rng.randrange(len(leaves))
        s, e = (x - lg["gpos"] for x in leaves[k])
        blk = bytearray(g["block"])
        if op == "dup_leaf":
            blk[e:e] = blk[s:e]
        elif op == "remove_leaf":
            del blk[s:e]
        else:
            j = rng.randrange(len(leaves))
            s2, e2 = (x - lg["gpos"] for x in leaves[j])
            if j != k:
                (s, e), (s2, e2) = sorted([(s, e), (s2, e2)])
                blk[s:e2] = blk[s2:e2] + blk[e:s2] + blk[s:e]
        g["block"] = bytes(blk)
        note = f"{op} grid{gi} leaf {k} of {len(leaves)}"
    elif op == "splice_block" and len(G) > 1:
        j = (gi + 1) % len(G)
        g["block"], g["brel"] = G[j]["block"], G[j]["brel"]
        note = f"grid{gi} ({g['type']!r}) given grid{j}'s block ({G[j]['type']!r})"
    elif op == "insert_bytes":
        d = bytearray(base)
        o = rng.randrange(len(d))
        k = rng.choice([1, 4, 8, 64])
        d[o:o] = bytes(rng.randrange(256) for _ in range(k))
        return bytes(d), f"insert {k} bytes at {o}"
    elif op == "append":
        k = rng.choice([1, 8, 4096])
        return base + bytes(rng.randrange(256) for _ in range(k)), f"append {k} bytes"
    elif op == "stale_offsets":
        fix = False
        if lg["leaves"] and "buffer" in lg["leaves"][0]:
            s, e = (x - lg["gpos"] for x in lg["leaves"][0]["buffer"])
            g["block"] = g["block"][:s] + g["block"][e:]
        note = "remove a leaf, keep the old offsets"
    else:
        note = f"{op} (not applicable: grid{gi} duplicated instead)"
        G.insert(gi, copy.deepcopy(g))
    return m.bytes(fix_offsets=fix), note + ("" if fix else " (offsets not fixed)")


# =============================================================================================
# Image mutations (PNG, BMP)

def _png_chunks(data: bytes):
    """[(offset, length, type)] of a PNG's chunks (stops at anything implausible)."""
    out, o = [], 8
    while o + 12 <= len(data):
        n = struct.unpack_from(">I", data, o)[0]
        t = data[o + 4:o + 8]
        out.append((o, n, t))
        o += 12 + n
        if t == b"IEND":
            break
    return out


def _png_chunk(t: bytes, body: bytes, crc: bool = True) -> bytes:
    c = zlib.crc32(t + body) & 0xFFFFFFFF if crc else 0xDEADBEEF
    return struct.pack(">I", len(body)) + t + body + struct.pack(">I", c)


def _png_rebuild(chunks, crc=True):
    return b"\x89PNG\r\n\x1a\n" + b"".join(_png_chunk(t, b, crc) for t, b in chunks)


_BOMBS = {}


def png_bomb(w: int, h: int, depth: int = 8, colour: int = 6) -> bytes:
    """A valid PNG of w x h zero pixels: small on disk, w*h*4 bytes once Blender decodes it."""
    key = (w, h, depth, colour)
    if key not in _BOMBS:
        channels = {0: 1, 2: 3, 4: 2, 6: 4}[colour]
        row = b"\0" * (1 + (w * channels * depth + 7) // 8)
        z = zlib.compressobj(9)
        parts = [z.compress(row) for _ in range(h)] + [z.flush()]
        _BOMBS[key] = _png_rebuild([(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour,
                                                          0, 0, 0)),
                                    (b"IDAT", b"".join(parts)), (b"IEND", b"")])
    return _BOMBS[key]


BOMB_SIZES = [(4096, 4096, 8, 6), (12000, 12000, 1, 0), (20000, 20000, 1, 0),
              (16384, 16384, 8, 2), (30000, 30000, 1, 0), (1, 3000000, 8, 6)]

BIG_DIMS = [0, 1, 65535, 65536, 100000, 1 << 20, 1 << 24, 0x7fffffff, 0x80000000,
            0xffffffff, 30000, 46341, 20000]


def mutate_image(base: bytes, fmt: str, klass: str, rng: random.Random):
    d = bytearray(base)
    n = len(d)
    if klass == "truncate":
        if fmt == "png" and rng.random() < 0.5:
            o, ln, t = rng.choice(_png_chunks(base))
            cut = max(1, min(n - 1, o + rng.choice([0, 4, 8, 8 + ln // 2, 8 + ln, 12 + ln - 1])))
        else:
            cut = rng.choice([rng.randrange(1, n), rng.randrange(1, min(n, 64)), n - 1])
        return bytes(d[:cut]), f"truncate at {cut} of {n}"
    if klass == "bitflip":
        k = rng.choice([1, 2, 4])
        where = rng.choice(["any", "header"])
        top = n if where == "any" else min(n, 60)
        offs = []
        for _ in range(k):
            o = rng.randrange(top)
            d[o] ^= 1 << rng.randrange(8)
            offs.append(o)
        note = f"flip bytes {offs}"
        if fmt == "png" and rng.random() < 0.5:   # recompute the CRCs so the decoder sees it
            try:
                chunks = [(t, bytes(d[o + 8:o + 8 + ln])) for o, ln, t in _png_chunks(bytes(d))]
                if chunks:
                    return _png_rebuild(chunks), note + " (CRCs fixed)"
            except struct.error:
                pass
        return bytes(d), note
    if klass == "overwrite":
        length = rng.choice([1, 4, 16, 64])
        o = rng.randrange(n)
        d[o:o + length] = bytes(rng.randrange(256) for _ in range(length))
        return bytes(d[:n]), f"overwrite {length} bytes at {o}"
    if klass == "bomb":       # valid, tiny on disk, huge in memory (PNG, for every format)
        w, h, depth, colour = rng.choice(BOMB_SIZES)
        return png_bomb(w, h, depth, colour), f"valid {w} x {h} PNG ({depth}-bit, colour " \
            f"type {colour}) of zeros"
    if fmt == "png":
        chunks = [(t, base[o + 8:o + 8 + ln]) for o, ln, t in _png_chunks(base)]
        ihdr = bytearray(chunks[0][1])
        if klass == "huge_dims":
            w, h = rng.choice(BIG_DIMS), rng.choice(BIG_DIMS + [8, 16])
            struct.pack_into(">II", ihdr, 0, w, h)
            chunks[0] = (b"IHDR", bytes(ihdr))
            crc = rng.random() < 0.85
            return _png_rebuild(chunks, crc), f"IHDR {w} x {h}" + ("" if crc else " (bad CRC)")
        if klass == "header_fields":
            at = rng.choice([8, 9, 10, 11, 12])            # depth, colour type, methods, interlace
            v = rng.choice([0, 1, 2, 3, 4, 6, 7, 8, 16, 32, 255])
            ihdr[at] = v
            chunks[0] = (b"IHDR", bytes(ihdr))
            return _png_rebuild(chunks), f"IHDR byte {at} = {v}"
        if klass == "chunks":
            op = rng.choice(["dup_idat", "drop_idat", "drop_iend", "dup_ihdr", "huge_len",
                             "empty_idat", "plte", "unknown_critical", "split_idat"])
            idat = [i for i, c in enumerate(chunks) if c[0] == b"IDAT"]
            if op == "dup_idat":
                chunks.insert(idat[-1] + 1, chunks[idat[-1]])
            elif op == "drop_idat":
                chunks = [c for c in chunks if c[0] != b"IDAT"]
            elif op == "drop_iend":
                chunks = [c for c in chunks if c[0] != b"IEND"]
            elif op == "dup_ihdr":
                chunks.insert(1, chunks[0])
            elif op == "empty_idat":
                chunks.insert(idat[0], (b"IDAT", b""))
            elif op == "plte":
                chunks.insert(1, (b"PLTE", bytes(rng.randrange(256) for _ in range(
                    rng.choice([3, 768, 771, 2]))))) 
            elif op == "unknown_critical":
                chunks.insert(1, (b"ABCD", b"\0" * 16))
            elif op == "split_idat":
                t, body = chunks[idat[0]]
                cut = rng.randrange(1, max(2, len(body)))
                chunks[idat[0]:idat[0] + 1] = [(t, body[:cut]), (t, body[cut:])]
            out = _png_rebuild(chunks)
            if op == "huge_len":
                o, ln, t = rng.choice(_png_chunks(out))
                v = rng.choice([0x7fffffff, 0x80000000, 0xffffffff, len(out), ln + 1])
                out = out[:o] + struct.pack(">I", v) + out[o + 4:]
                return out, f"chunk {t!r} length -> {v}"
            return out, op
    else:                                                   # BMP
        if klass == "huge_dims":
            w = rng.choice(BIG_DIMS + [-1, -13])
            h = rng.choice(BIG_DIMS + [-11, -0x7fffffff, 8])
            struct.pack_into("<II", d, 18, w % (1 << 32), h % (1 << 32))
            return bytes(d), f"BMP {w} x {h}"
        if klass == "header_fields":
            field, off, size = rng.choice([("bfSize", 2, 4), ("bfOffBits", 10, 4),
                                           ("biSize", 14, 4), ("biPlanes", 26, 2),
                                           ("biBitCount", 28, 2), ("biCompression", 30, 4),
                                           ("biSizeImage", 34, 4), ("biClrUsed", 46, 4)])
            v = rng.choice([0, 1, 2, 3, 4, 8, 12, 16, 24, 32, 40, 64, 108, 124, 0xffff,
                            0x7fffffff, 0xffffffff, n, n + 1])
            v %= 1 << (8 * size)
            struct.pack_into("<H" if size == 2 else "<I", d, off, v)
            return bytes(d), f"{field} = {v}"
        if klass == "chunks":
            op = rng.choice(["drop_pixels", "dup_pixels", "drop_header_tail", "palette"])
            off = _u32(base, 10)
            if op == "drop_pixels":
                return bytes(base[:off]), op
            if op == "dup_pixels":
                return base + base[off:], op
            if op == "drop_header_tail":
                return base[:30] + base[54:], op
            d2 = bytearray(base)
            struct.pack_into("<HI", d2, 28, 8, 0)          # 8-bit paletted, no palette given
            return bytes(d2), "8-bit without a palette"
    raise ValueError(klass)


# =============================================================================================
# Cases

def load_bases(folder: str) -> dict:
    """{name: bytes} of the seed files made by ``make_bases``."""
    return {n: open(os.path.join(folder, n), "rb").read() for n in sorted(os.listdir(folder))
            if n.endswith((".vdb", ".png", ".bmp"))}


def make_cases(bases: dict, n_vdb: int, n_image: int, seed: int = 1):
    """Deterministic cases: dicts with id, kind, klass, base, note and the file's ``data``."""
    cases = []
    vdbs = [(k, v, VdbLayout(v)) for k, v in bases.items() if k.endswith(".vdb")]
    imgs = [(k, v) for k, v in bases.items() if k.endswith((".png", ".bmp"))]
    for i, klass in enumerate(_classes(n_vdb, VDB_CLASSES, VDB_WEIGHTS) if vdbs else []):
        rng = random.Random(f"{seed}:vdb:{i}")
        name, data, lay = vdbs[rng.randrange(len(vdbs))]
        for _ in range(20):            # a mutation that changed nothing is drawn again
            mutant, note = mutate_vdb(data, lay, klass, rng)
            if mutant != data:
                break
        cases.append({"id": f"vdb-{i:05d}", "kind": "vdb", "klass": klass, "base": name,
                      "note": note, "data": mutant})
    for i, klass in enumerate(_classes(n_image, IMAGE_CLASSES, IMAGE_WEIGHTS) if imgs else []):
        rng = random.Random(f"{seed}:image:{i}")
        name, data = imgs[rng.randrange(len(imgs))]
        fmt = name.rsplit(".", 1)[1]
        for _ in range(20):
            mutant, note = mutate_image(data, fmt, klass, rng)
            if mutant != data:
                break
        if klass == "bomb":
            fmt = "png"
        cases.append({"id": f"img-{i:05d}", "kind": "image", "klass": f"{fmt}:{klass}",
                      "base": name, "note": note, "data": mutant, "ext": "." + fmt})
    return cases


# ---------------------------------------------------------------------------------------------
# The scientific formats (MRC/CCP4, NIfTI, TIFF, VTK .vti, DICOM series): seed files written by
# the formats' own libraries in the driver (``make_format_bases``: format_files' writers, so the
# driver needs pytest and the bundled wheels; the child does not), mutated here, read in the
# same children as the VDBs and images, with the same outcome classes.

FORMAT_CLASSES = ("bitflip", "truncate", "hostile", "overwrite", "inner")
FORMAT_WEIGHTS = (30, 25, 25, 20, 0)             # per 100 cases; "inner" only for gzip seeds
FORMAT_WEIGHTS_GZ = (20, 15, 15, 10, 40)         # gzip seeds: mostly the decompressed bytes
FORMAT_HOSTILE = (0, 1, 0x7FFFFFFF, 0xFFFFFFFF, 1 << 30, 0x80000000, 0xFFFF, 0x10000)
FORMAT_BUDGET = 256 << 20                         # a read's memory budget in the child


def _mutate_bytes(b: bytearray, klass: str, rng: random.Random) -> str:
    if klass == "bitflip":
        n = rng.randint(1, 9)
        for _ in range(n):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        return f"{n} bit flips"
    if klass == "truncate":
        n = rng.randrange(len(b))
        del b[n:]
        return f"truncated to {n} bytes"
    if klass == "hostile":                  # a hostile 32-bit value in the header region
        i = rng.randrange(max(1, min(len(b) - 4, 1024)))
        v = rng.choice(FORMAT_HOSTILE)
        b[i:i + 4] = v.to_bytes(4, rng.choice(("little", "big")))
        return f"0x{v:x} at byte {i}"
    i = rng.randrange(len(b))
    n = rng.randint(1, 64)
    b[i:i + n] = bytes(rng.randrange(256) for _ in range(min(n, len(b) - i)))
    return f"{n} bytes overwritten at {i}"


def mutate_format(data: bytes, klass: str, rng: random.Random):
    """(mutant, note). ``inner``: a gzip file's decompressed bytes mutated (any other class),
    then compressed again, so the header checks behind the compression are reached."""
    if klass == "inner":
        inner = bytearray(gzip.decompress(data))
        sub = rng.choice(FORMAT_CLASSES[:4])
        note = _mutate_bytes(inner, sub, rng)
        return gzip.compress(bytes(inner), mtime=0), f"inside the gzip: {sub}, {note}"
    b = bytearray(data)
    note = _mutate_bytes(b, klass, rng)
    return bytes(b), note


def make_format_bases(folder: str) -> dict:
    """{name: {"fmt", "ext", "data", "series"}} of valid seed files, one per reader path:
    MRC plain and gzip, NIfTI plain, gzip and 4D, OME-TIFF, .vti appended zlib, raw and base64,
    a DICOM series (8 slices; a case damages one, the others come along as ``series``), and
    the same series as legacy files without the preamble.
    Written in the driver by the formats' libraries (tests/io/format_files.py's writers)."""
    sys.path[:0] = [p for p in (HERE, REPO) if p not in sys.path]
    import numpy as np
    from tests.io import format_files as tf     # driver side only: it imports pytest
    import nibabel as nib
    import tifffile
    os.makedirs(folder, exist_ok=True)
    v = tf.blob((6, 7, 8))
    src = np.ascontiguousarray(v.transpose(2, 1, 0))
    paths = {}
    paths["s.mrc"] = ("mrc", tf.write_mrc(os.path.join(folder, "s.mrc"), src, axes=(3, 1, 2),
                                          origin=(1.0, -2.0, 3.0)))
    paths["s.map.gz"] = ("mrc", tf.write_mrc(os.path.join(folder, "s.map.gz"), src,
                                             compression="gzip"))
    nib.save(nib.Nifti1Image(v, tf.sheared_affine()), os.path.join(folder, "s.nii"))
    paths["s.nii"] = ("nifti", os.path.join(folder, "s.nii"))
    nib.save(nib.Nifti1Image(v, np.eye(4)), os.path.join(folder, "s.nii.gz"))
    paths["s.nii.gz"] = ("nifti", os.path.join(folder, "s.nii.gz"))
    nib.save(nib.Nifti1Image(np.stack([v, 2 * v, 3 * v], axis=3), np.eye(4)),
             os.path.join(folder, "t4d.nii"))
    paths["t4d.nii"] = ("nifti", os.path.join(folder, "t4d.nii"))
    tifffile.imwrite(os.path.join(folder, "s.ome.tif"), (src * 100).astype(np.uint16),
                     metadata={"axes": "ZYX", "PhysicalSizeX": 0.5}, ome=True)
    paths["s.ome.tif"] = ("tiff", os.path.join(folder, "s.ome.tif"))
    for name, enc, comp in (("zlib.vti", "raw", True), ("raw.vti", "raw", False),
                            ("b64.vti", "base64", False)):
        paths[name] = ("vti", tf.write_vti(os.path.join(folder, name), v, encoding=enc,
                                           compress=comp))
    bases = {}
    for name, (fmt, path) in paths.items():
        with open(path, "rb") as f:
            data = f.read()
        if name.endswith(".gz"):               # gzip's own header carries a time: fixed
            data = gzip.compress(gzip.decompress(data), mtime=0)
        ext = next(e for e in (".map.gz", ".nii.gz", ".ome.tif", ".mrc", ".nii", ".vti")
                   if name.endswith(e))
        bases[name] = {"fmt": fmt, "ext": ext, "data": data, "series": None}
    dcm = os.path.join(folder, "dcm")
    files = tf.write_series(dcm, (src * 100).astype(np.uint16), [1, 0, 0], [0, 1, 0],
                            [0, 0, 2], [0, 0, 0], 1, 1, order=list(range(8)))
    slices = {os.path.basename(p): open(p, "rb").read() for p in files}
    bases["dicom"] = {"fmt": "dicom", "ext": "", "data": slices["IM0003"], "series":
                      {k: b for k, b in slices.items() if k != "IM0003"}, "slice": "IM0003"}
    # the same series as legacy raw datasets (no preamble, no file meta: pydicom forced)
    raw = {}
    os.makedirs(os.path.join(folder, "dcm_raw"), exist_ok=True)
    for p in files:
        q = os.path.join(folder, "dcm_raw", os.path.basename(p))
        shutil.copyfile(p, q)
        raw[os.path.basename(p)] = open(tf.strip_preamble(q), "rb").read()
    bases["dicom_raw"] = {"fmt": "dicom", "ext": "", "data": raw["IM0003"], "series":
                          {k: b for k, b in raw.items() if k != "IM0003"}, "slice": "IM0003"}
    return bases


def make_format_cases(bases: dict, per_base: int, seed: int = 1):
    """``per_base`` deterministic cases of each seed of ``make_format_bases``."""
    cases = []
    i = 0
    for name in sorted(bases):
        b = bases[name]
        weights = FORMAT_WEIGHTS_GZ if b["ext"].endswith(".gz") else FORMAT_WEIGHTS
        names = [k for k, w in zip(FORMAT_CLASSES, weights) if w]
        for klass in _classes(per_base, names, [w for w in weights if w]):
            rng = random.Random(f"{seed}:format:{name}:{i}")
            for _ in range(20):
                mutant, note = mutate_format(b["data"], klass, rng)
                if mutant != b["data"]:
                    break
            cases.append({"id": f"fmt-{i:05d}", "kind": "format", "klass": f"{b['fmt']}:{klass}",
                          "fmt": b["fmt"], "base": name, "note": note, "data": mutant,
                          "ext": b["ext"], "series": b["series"], "slice": b.get("slice")})
            i += 1
    return cases


# =============================================================================================
# Child side

def limit_memory(mib: int) -> str:
    try:
        import resource
        lim = int(mib) << 20
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
        return f"RLIMIT_AS {mib} MiB"
    except (ImportError, ValueError, OSError) as e:      # not Linux, or not allowed
        return f"no memory limit ({e})"


def _say(*parts):
    # On a line of its own: native code (openvdb 13 in Blender 5.2) writes to stdout too,
    # without ending its lines.
    sys.stdout.flush()
    sys.stdout.write("\n" + TAG + " ".join(str(p) for p in parts) + "\n")
    sys.stdout.flush()


def _check_grid(g, dims):
    import numpy as np
    v = g.values
    assert isinstance(v, np.ndarray) and v.dtype == np.float32, f"values {type(v)} {v.dtype}"
    assert v.ndim == dims and v.size > 0, f"values shape {v.shape}"
    # min/max: no grid-sized temporary (a corrupt file may legitimately give a huge grid)
    assert np.isfinite(v.min()) and np.isfinite(v.max()), "non-finite values"
    m = np.asarray(g.index_to_world)
    assert m.shape == (4, 4) and np.isfinite(m).all(), "index_to_world not a finite 4x4"
    if g.vectors is not None:
        assert g.vectors.shape == v.shape + (3,), f"vectors shape {g.vectors.shape}"
        assert np.isfinite(g.vectors.min()) and np.isfinite(g.vectors.max()), \
            "non-finite vectors"


def _stage(e) -> str:
    """Where a ReadError came from: the Python file check, openvdb itself, the budget, or a
    later check of the reader."""
    from ptree_addon.io.errors import BudgetError
    s = str(e)
    if isinstance(e, BudgetError):
        return "budget"
    if " header declares " in s or "not a volume file" in s or "no such file" in s \
            or "less than an MRC header" in s:
        return "check"
    if s.startswith("openvdb could not"):
        return "openvdb"
    if s.startswith(("not a readable VDB", "not a readable BMP", "no grid named",
                     "no such file")) \
            or " values, not a " in s or "has no float grid" in s \
            or "has no vector grid" in s or "the file has no" in s:
        return "check"
    if s.startswith("Blender cannot read the image") or "has no pixels" in s:
        return "blender"
    return "reader"


def _vdb_steps(path):
    from ptree_addon.io import vdb
    steps = [("list_grids", lambda: vdb.list_grids(path))]
    try:
        names = vdb.list_grids(path)
    except Exception:
        names = []
    floats = [n for n, k in names if k == "FLOAT"][:3]
    vecs = [n for n, k in names if k == "VECTOR"][:2]
    for f in floats or ["density"]:
        steps.append((f"read {f}", lambda f=f: vdb.read_vdb(path, f)))
    for v in vecs:
        steps.append((f"read {floats[0] if floats else 'density'}+{v}",
                      lambda v=v: vdb.read_vdb(path, floats[0] if floats else "density",
                                                vector_grid=v)))
    steps.append(("blender volume_grid_names", lambda: _blender_names(path)))
    return steps


def _format_steps(path):
    """What the File source does with a file: the panel's header line, then the read."""
    from ptree_addon.io import formats
    return [("formats.inspect", lambda: formats.inspect(path)),
            ("formats.read", lambda: formats.read(path, budget=FORMAT_BUDGET))]


def _blender_names(path):
    import bpy
    from ptree_addon.blender.read import volume_read
    vol = bpy.data.volumes.new("fuzz")
    obj = bpy.data.objects.new("fuzz", vol)
    try:
        vol.filepath = path
        return volume_read.volume_grid_names(obj)
    finally:
        bpy.data.objects.remove(obj)
        bpy.data.volumes.remove(vol)


def run_case(case: dict) -> dict:
    """Read one file every way the add-on would; the outcome and per-step results."""
    from ptree_addon.io.errors import ReadError
    path = case["path"]
    if case["kind"] == "selftest":          # the harness's own test: what a bad case does
        steps = [("selftest", lambda: _selftest(open(path).read().strip()))]
    elif case["kind"] == "vdb":
        steps = _vdb_steps(path)
    elif case["kind"] == "format":
        steps = _format_steps(path)
    else:
        from ptree_addon.blender.read import image_read
        steps = [("read_image_file", lambda: image_read.read_image_file(path))]
    results = []
    for name, fn in steps:
        _say("STEP", json.dumps(name))
        t0 = time.perf_counter()
        try:
            r = fn()
            if hasattr(r, "values") and hasattr(r, "index_to_world"):      # a Grid
                dims = r.values.ndim if case["kind"] == "format" and r.values.ndim in (2, 3) \
                    else 3 if case["kind"] in ("vdb", "format") else 2
                _check_grid(r, dims)
            results.append([name, "ok", "", "", round(time.perf_counter() - t0, 4)])
        except ReadError as e:
            if case["kind"] == "format" and os.path.basename(path) not in str(e):
                # the contract: a ReadError names the file (or the series' folder)
                results.append([name, "bad", "unnamed ReadError", str(e)[:300],
                                round(time.perf_counter() - t0, 4)])
                continue
            results.append([name, "error", _stage(e), str(e)[:300],
                            round(time.perf_counter() - t0, 4)])
        except AssertionError as e:
            results.append([name, "bad", "invalid grid", str(e)[:300],
                            round(time.perf_counter() - t0, 4)])
        except BaseException as e:   # noqa: BLE001 - anything else is the failure we look for
            tb = traceback.format_exc(limit=4)
            results.append([name, "bad", type(e).__name__, (str(e) + "\n" + tb)[:800],
                            round(time.perf_counter() - t0, 4)])
            if isinstance(e, (KeyboardInterrupt, SystemExit)):
                raise
    kinds = {r[1] for r in results if not r[0].startswith("list_grids")
             and not r[0].startswith("blender")} or {r[1] for r in results}
    if any(r[1] == "bad" for r in results):
        outcome = "bad"
    elif kinds == {"ok"}:
        outcome = "valid"
    elif kinds == {"error"}:
        outcome = "error"
    else:
        outcome = "partial"
    first_err = next((r for r in results if r[1] == "error"), None)
    return {"outcome": outcome, "stage": first_err[2] if first_err and outcome == "error"
            else "", "steps": results}


def _selftest(action: str) -> None:
    if action == "segfault":
        os.kill(os.getpid(), signal.SIGSEGV)
    elif action == "abort":
        os.abort()
    elif action == "hang":
        time.sleep(3600)
    elif action == "exit":
        os._exit(3)
    elif action == "memory":        # the address-space limit turns this into a MemoryError
        bytearray(64 << 30)
    elif action == "raise":
        raise TypeError("selftest")
    elif action == "readerror":
        from ptree_addon.io.errors import ReadError
        raise ReadError("selftest")


def _bundled_wheels() -> None:
    """The formats' libraries: installed, or else the extension's own pure-Python wheels
    (ptree_addon/wheels), imported from the .whl files (a real Blender has neither pip nor
    them)."""
    import glob
    import importlib.util
    if all(importlib.util.find_spec(m) for m in ("mrcfile", "nibabel", "tifffile", "pydicom")):
        return
    sys.path[:0] = sorted(glob.glob(os.path.join(REPO, "ptree_addon", "wheels", "*.whl")))


def child_main(manifest: str, start: int, stop: int) -> None:
    with open(manifest) as f:
        man = json.load(f)
    lim = limit_memory(man.get("mem_mib", DEFAULT_MEM_MIB))
    sys.path.insert(0, REPO)
    kinds = {c["kind"] for c in man["cases"]}
    if kinds - {"format"}:
        import bpy  # noqa: F401  (the wheel, or the Blender running this script)
        from ptree_addon.io import vdb
        try:
            vdb.import_openvdb()
        except Exception as e:   # noqa: BLE001
            _say("NOTE", json.dumps(f"openvdb missing: {e}"))
    if "format" in kinds:
        _bundled_wheels()
    _say("READY", json.dumps(lim))
    cases = man["cases"]
    for i in range(start, min(stop, len(cases))):
        _say("START", i)
        t0 = time.perf_counter()
        r = run_case(cases[i])
        r["t"] = round(time.perf_counter() - t0, 4)
        _say("END", i, json.dumps(r))
    _say("DONE")


def make_bases(folder: str) -> None:
    """The valid seed files: VDBs from ``write_vdb`` (and openvdb directly for other types and
    places), PNG/BMP images saved by Blender. The UUID in each VDB header is made fixed."""
    sys.path.insert(0, REPO)
    import bpy
    import numpy as np
    from ptree_addon.io import vdb
    os.makedirs(folder, exist_ok=True)
    rng = np.random.default_rng(7)
    ov = vdb.import_openvdb()

    def box(shape, sl, lo=0.5, hi=2.0):
        a = np.zeros(shape, np.float32)
        a[sl] = rng.uniform(lo, hi, a[sl].shape)
        return a

    written = []

    def out(name):
        p = os.path.join(folder, name)
        written.append(p)
        return p

    a = box((12, 10, 9), np.s_[5:11, 2:6, 3:5])
    vdb.write_vdb(out("float_small.vdb"), {"density": a}, voxel_size=0.5, origin=(1, 2, 3))
    a = box((6, 6, 6), np.s_[1:5, 1:4, 1:3])
    v = np.zeros((6, 6, 6, 3), np.float32)
    v[1:5, 1:4, 1:3] = rng.normal(size=(4, 3, 2, 3))
    vdb.write_vdb(out("float_vel.vdb"), {"density": a, "vel": v}, voxel_size=0.25)
    a = np.zeros((20, 10, 9), np.float32)
    a[0:16, 0:8, 0:8] = 1.0                      # two whole leaves: stored as tiles
    a[17:19, 8:10, 8] = 0.5
    vdb.write_vdb(out("tiles.vdb"), {"density": a})
    g = ov.FloatGrid()                           # across a root-node boundary (two children)
    g.name = "density"
    g.copyFromArray(rng.uniform(0.5, 1.0, (4, 3, 2)).astype(np.float32), (4094, -2, 7), 0.0)
    ov.write(out("multi_root.vdb"), [g])
    if hasattr(ov, "DoubleGrid") and hasattr(ov, "Int32Grid"):   # not in openvdb 13's bindings
        gd = ov.DoubleGrid()
        gd.name = "density"
        gd.copyFromArray(rng.uniform(0.5, 1, (3, 3, 2)), (0, 0, 0), 0.0)
        gi = ov.Int32Grid()
        gi.name = "ids"
        gi.copyFromArray(np.arange(8, dtype=np.int32).reshape(2, 2, 2) + 1)
        gv = ov.Vec3SGrid()
        gv.name = "vel"
        gv.copyFromArray(np.ones((3, 3, 2, 3), np.float32), (0, 0, 0), (0.0, 0.0, 0.0))
        ov.write(out("double_int.vdb"), [gd, gi, gv])
    for p in written:                            # a fixed UUID: the same bytes every run
        d = bytearray(open(p, "rb").read())
        d[21:57] = FIXED_UUID
        open(p, "wb").write(bytes(d))

    scene = bpy.context.scene
    scene.view_settings.view_transform = "Standard"
    for name, w, h, alpha, fmt, mode in [("rgba.png", 16, 12, True, "PNG", "RGBA"),
                                         ("rgb.png", 9, 7, False, "PNG", "RGB"),
                                         ("bw.png", 8, 8, False, "PNG", "BW"),
                                         ("rgb.bmp", 13, 11, False, "BMP", "RGB"),
                                         ("bw.bmp", 7, 5, False, "BMP", "BW")]:
        im = bpy.data.images.new("fuzzbase", w, h, alpha=alpha)
        px = rng.uniform(0, 1, (h, w, 4)).astype(np.float32)
        px[..., 3] = 1.0 if not alpha else px[..., 3]
        im.pixels.foreach_set(px.ravel())
        s = scene.render.image_settings
        s.file_format = fmt
        s.color_mode = mode
        if fmt == "PNG":
            s.color_depth = "8"
        im.save_render(out(name), scene=scene)
        bpy.data.images.remove(im)
    _say("BASES", json.dumps({"files": [os.path.basename(p) for p in written],
                              "env": environment()}))


def environment() -> dict:
    """What this child runs: Blender (wheel or binary), openvdb, Python, numpy."""
    import bpy
    import numpy as np
    from ptree_addon.io import vdb
    try:
        ov = vdb.openvdb_version(vdb.import_openvdb())
    except Exception:   # noqa: BLE001
        ov = "no openvdb"
    wheel = not bpy.app.binary_path
    major, minor = bpy.app.version[:2]
    return {"key": f"{'bpy' if wheel else 'blender'}-{major}.{minor}",
            "label": f"{'bpy wheel' if wheel else 'Blender'} {bpy.app.version_string}, {ov}, "
                     f"Python {sys.version.split()[0]}, numpy {np.__version__}"}


# =============================================================================================
# Driver side

def child_command(blender: bool = False) -> list:
    """How to start a child: this Python (a bpy wheel's venv) or the real Blender."""
    me = os.path.abspath(__file__)
    if blender:
        return [REAL_BLENDER, "blender", "-b", "--factory-startup", "--python-exit-code", "1",
                "-P", me, "--"]
    return [sys.executable, me]


def _kill(proc):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


def _signal_name(rc):
    if rc is None:
        return "?"
    if rc < 0:
        try:
            return signal.Signals(-rc).name
        except ValueError:
            return f"signal {-rc}"
    if rc >= 128 and rc - 128 in {s.value for s in signal.Signals}:   # via a shell wrapper
        return signal.Signals(rc - 128).name + " (via wrapper)"
    return f"exit {rc}"


def _child_env():
    env = dict(os.environ)
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYTHONFAULTHANDLER", "1")
    return env


def make_base_files(folder: str, blender: bool = False, timeout: float = 300):
    """Run a child that writes the seed files: ({name: bytes}, the child's ``environment()``)."""
    cmd = child_command(blender) + ["bases", folder]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout,
                       env=_child_env())
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith(TAG + "BASES ")), None)
    if line is None:
        raise RuntimeError(f"making the seed files failed (exit {r.returncode}):\n"
                           f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return load_bases(folder), json.loads(line[len(TAG + "BASES "):])["env"]


def run_cases(cases: list, workdir: str, blender: bool = False, timeout: float = None,
              mem_mib: int = None, per_child: int = 250, jobs: int = 1, log=None) -> list:
    """Read every case in child processes; a result dict per case (same order).

    Each case's file is written to ``workdir``. A child reads a run of up to ``per_child``
    cases; when it dies or hangs, the case it had started is recorded as a crash/hang (with
    the child's last stderr) and a new child continues after it.
    """
    timeout = float(os.environ.get("PTREE_FUZZ_TIMEOUT", DEFAULT_TIMEOUT)) \
        if timeout is None else timeout
    mem_mib = int(os.environ.get("PTREE_FUZZ_MEM_MIB", DEFAULT_MEM_MIB)) \
        if mem_mib is None else mem_mib
    os.makedirs(workdir, exist_ok=True)
    specs = []
    for c in cases:
        if c.get("series") is not None:         # a DICOM series: its folder, one slice damaged
            path = os.path.join(workdir, c["id"])
            _series_folder(path, c, workdir)
            specs.append({"id": c["id"], "kind": c["kind"], "path": path})
            continue
        ext = c.get("ext") or {"vdb": ".vdb"}.get(c["kind"], "." + c["base"].rsplit(".", 1)[1])
        path = os.path.join(workdir, c["id"] + ext)
        with open(path, "wb") as f:
            f.write(c["data"])
        specs.append({"id": c["id"], "kind": c["kind"], "path": path})
    results = [None] * len(cases)
    shards = [list(range(j, len(cases), jobs)) for j in range(max(1, jobs))]
    if jobs <= 1:
        _run_shard(specs, shards[0], results, workdir, blender, timeout, mem_mib, per_child,
                   0, log)
    else:
        import threading
        ts = [threading.Thread(target=_run_shard, args=(specs, s, results, workdir, blender,
                                                        timeout, mem_mib, per_child, j, log))
              for j, s in enumerate(shards)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
    return results


def _series_folder(path: str, c: dict, workdir: str) -> None:
    """The case's folder: the series' undamaged slices (hard links to one shared copy) and the
    damaged one."""
    shared = os.path.join(workdir, "_series_" + c["base"])
    if not os.path.isdir(shared):
        os.makedirs(shared)
        for name, data in c["series"].items():
            with open(os.path.join(shared, name), "wb") as f:
                f.write(data)
    os.makedirs(path, exist_ok=True)
    for name in c["series"]:
        try:
            os.link(os.path.join(shared, name), os.path.join(path, name))
        except OSError:
            shutil.copyfile(os.path.join(shared, name), os.path.join(path, name))
    with open(os.path.join(path, c.get("slice") or "damaged"), "wb") as f:
        f.write(c["data"])


def _run_shard(specs, idxs, results, workdir, blender, timeout, mem_mib, per_child, shard, log):
    man_path = os.path.join(workdir, f"manifest{shard}.json")
    with open(man_path, "w") as f:
        json.dump({"mem_mib": mem_mib, "cases": [specs[i] for i in idxs]}, f)
    pos = 0
    startup_failures = 0
    while pos < len(idxs):
        stop = min(pos + per_child, len(idxs))
        err_path = os.path.join(workdir, f"stderr{shard}.txt")
        with open(err_path, "wb") as err:
            proc = subprocess.Popen(child_command(blender) + ["child", man_path, str(pos),
                                                               str(stop)],
                                    cwd=REPO, stdout=subprocess.PIPE, stderr=err,
                                    env=_child_env(), start_new_session=True)
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        buf = b""
        current = None          # index (into idxs) of the case the child has started
        step = ""               # and the step of it
        err_at = 0
        ready = False
        deadline = time.monotonic() + STARTUP_TIMEOUT
        ended = False
        hung = False
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                hung = True
                break
            if not sel.select(timeout=min(left, 1.0)):
                if proc.poll() is not None and not sel.select(timeout=0):
                    break
                continue
            chunk = os.read(proc.stdout.fileno(), 65536)
            if not chunk:
                break
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                text = line.decode("utf-8", "replace")
                at = text.find(TAG)
                if at < 0:
                    continue
                word, _, rest = text[at + len(TAG):].partition(" ")
                if word == "READY":
                    ready = True
                    deadline = time.monotonic() + timeout
                elif word == "START":
                    current = int(rest)
                    step = ""
                    err_at = os.path.getsize(err_path)   # this case's stderr starts here
                    deadline = time.monotonic() + timeout
                elif word == "STEP":
                    step = json.loads(rest)
                elif word == "END":
                    i, _, js = rest.partition(" ")
                    r = json.loads(js)
                    results[idxs[int(i)]] = r
                    current = None
                    pos = int(i) + 1
                    deadline = time.monotonic() + timeout
                    if log:
                        log(idxs[int(i)], r)
                elif word == "DONE":
                    ended = True
        sel.close()
        if hung or not ended:
            _kill(proc)
        else:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                _kill(proc)
        proc.stdout.close()
        if ended:
            pos = max(pos, stop)
            continue
        with open(err_path, "rb") as f:
            f.seek(err_at if ready and current is not None else 0)
            tail = f.read()[-2500:].decode("utf-8", "replace")
        if not ready:
            startup_failures += 1
            if startup_failures >= 3:
                raise RuntimeError(f"the fuzz child does not start ({_signal_name(proc.returncode)}"
                                   f"):\n{tail}")
            continue
        if current is None:           # died between cases: blame the next one, to move on
            current = pos
        r = {"outcome": "hang" if hung else "crash", "stage": "",
             "steps": [[step or "child", "hang" if hung else "crash",
                        f"no answer in {timeout:g} s" if hung else _signal_name(proc.returncode),
                        tail, None]]}
        results[idxs[current]] = r
        if log:
            log(idxs[current], r)
        pos = current + 1


OUTCOMES = ("error", "valid", "partial", "crash", "hang", "bad")
OUTCOME_TITLES = {"error": "ReadError", "valid": "valid read", "partial": "partial",
                  "crash": "crash", "hang": "hang", "bad": "other exception / bad grid"}
STAGES = ("check", "openvdb", "budget", "reader", "blender")


def summarize(cases, results) -> dict:
    """{row: {outcome or 'error:<stage>': count}} with rows 'vdb:<class>' / 'image:<fmt>:<class>'."""
    rows = {}
    for c, r in zip(cases, results):
        row = rows.setdefault(f"{c['kind']}:{c['klass']}", {})
        o = r["outcome"] if r else "missing"
        row[o] = row.get(o, 0) + 1
        if o == "error":
            k = "error:" + (r.get("stage") or "reader")
            row[k] = row.get(k, 0) + 1
    return rows


def table(rows: dict, title: str = "") -> str:
    """A Markdown table of ``summarize``'s rows, with totals per kind and overall."""
    cols = ["cases", "ReadError", "  by file check", "  by openvdb/Blender", "  by budget/reader",
            "valid read", "partial", "crash", "hang", "other"]

    def cells(row):
        n = sum(v for k, v in row.items() if ":" not in k)
        return [n, row.get("error", 0), row.get("error:check", 0),
                row.get("error:openvdb", 0) + row.get("error:blender", 0),
                row.get("error:budget", 0) + row.get("error:reader", 0),
                row.get("valid", 0), row.get("partial", 0), row.get("crash", 0),
                row.get("hang", 0), row.get("bad", 0) + row.get("missing", 0)]

    lines = []
    if title:
        lines.append(title)
        lines.append("")
    lines.append("| class | " + " | ".join(c.strip() if not c.startswith("  ") else
                                            c.strip() for c in cols) + " |")
    lines.append("|---|" + "---:|" * len(cols))
    totals = {}
    for kind in ("vdb", "image", "format"):
        krows = {k: v for k, v in sorted(rows.items()) if k.startswith(kind + ":")}
        if not krows:
            continue
        sub = {}
        for name, row in krows.items():
            lines.append(f"| {name} | " + " | ".join(str(x) for x in cells(row)) + " |")
            for k, v in row.items():
                sub[k] = sub.get(k, 0) + v
                totals[k] = totals.get(k, 0) + v
        lines.append(f"| **{kind} total** | " + " | ".join(f"**{x}**" for x in cells(sub))
                     + " |")
    if len([k for k in ("vdb", "image", "format") if any(r.startswith(k) for r in rows)]) > 1:
        lines.append("| **all** | " + " | ".join(f"**{x}**" for x in cells(totals)) + " |")
    return "\n".join(lines)


FORMAT_TITLES = {"mrc": "MRC/CCP4", "nifti": "NIfTI", "tiff": "OME-TIFF", "vti": "VTK .vti",
                 "dicom": "DICOM series (8 slices, one damaged; Part 10 and legacy raw)"}


def format_table(cases, results, title: str = "") -> str:
    """The docs' per-format table: a row per format (its seeds and classes together)."""
    rows = {}
    seeds = {}
    for c, r in zip(cases, results):
        if c["kind"] != "format":
            continue
        row = rows.setdefault(c["fmt"], {})
        seeds.setdefault(c["fmt"], set()).add(c["base"])
        o = r["outcome"] if r else "missing"
        row[o] = row.get(o, 0) + 1
    lines = [title, ""] if title else []
    lines.append("| format | seed files | cases | `ReadError` naming the file | valid reads | "
                 "partial | other exceptions | crashes | hangs |")
    lines.append("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for fmt in sorted(rows, key=lambda f: list(FORMAT_TITLES).index(f)
                      if f in FORMAT_TITLES else 99):
        row = rows[fmt]
        lines.append(f"| {FORMAT_TITLES.get(fmt, fmt)} | {', '.join(sorted(seeds[fmt]))} | "
                     f"{sum(row.values())} | {row.get('error', 0)} | {row.get('valid', 0)} | "
                     f"{row.get('partial', 0)} | {row.get('bad', 0) + row.get('missing', 0)} | "
                     f"{row.get('crash', 0)} | {row.get('hang', 0)} |")
    return "\n".join(lines)


def failures(cases, results):
    return [(c, r) for c, r in zip(cases, results)
            if r is None or r["outcome"] in ("crash", "hang", "bad")]


def describe_failure(c, r) -> str:
    steps = "; ".join(f"{s[0]}: {s[1]} {s[2]} {str(s[3])[:600]}" for s in (r or {}).get(
        "steps", []) if s[1] != "ok" and s[1] != "error")
    return f"{c['id']} [{c['klass']}] base {c['base']}: {c['note']} -> " \
           f"{(r or {}).get('outcome', 'missing')}: {steps}"


def fuzz(n_vdb: int, n_image: int, seed: int = 1, blender: bool = False, workdir=None,
         keep: str = None, jobs: int = 1, log=None, n_format: int = 0):
    """Make seeds, mutate, run: (cases, results, environment); the files of failing cases are
    copied to ``keep``. ``n_format``: cases per scientific-format seed file (their seeds are
    written here, in the driver, by the formats' libraries)."""
    own = workdir is None
    workdir = workdir or tempfile.mkdtemp(prefix="ptree_fuzz_", dir="/tmp")
    try:
        bases, env = make_base_files(os.path.join(workdir, "bases"), blender)
        cases = make_cases(bases, n_vdb, n_image, seed)
        if n_format:
            cases += make_format_cases(make_format_bases(os.path.join(workdir, "fbases")),
                                       n_format, seed)
        results = []
        chunk = 2000                  # files on disk at a time (a long run stays small)
        for s in range(0, len(cases), chunk):
            part = cases[s:s + chunk]
            sub = os.path.join(workdir, f"cases{s // chunk}")
            res = run_cases(part, sub, blender=blender, jobs=jobs,
                            log=(lambda i, r, s=s: log(s + i, r)) if log else None)
            results.extend(res)
            for c, r in failures(part, res):
                if keep:
                    os.makedirs(keep, exist_ok=True)
                    ext = c["ext"] if "ext" in c else (".vdb" if c["kind"] == "vdb"
                                                        else "." + c["base"].rsplit(".", 1)[1])
                    with open(os.path.join(keep, c["id"] + ext), "wb") as f:
                        f.write(c["data"])
            shutil.rmtree(sub, ignore_errors=True)
            for c in part:
                c.pop("data", None)
        return cases, results, env
    finally:
        if own:
            shutil.rmtree(workdir, ignore_errors=True)


REPORT = os.path.join(REPO, "docs", "reliability.md")


def write_report(key: str, markdown: str, path: str = REPORT) -> None:
    """Put ``markdown`` between the ``<!-- fuzz:KEY -->`` markers of docs/reliability.md
    (appending the block, markers and all, where there is none yet)."""
    start, end = f"<!-- fuzz:{key} -->", f"<!-- /fuzz:{key} -->"
    text = open(path).read() if os.path.exists(path) else "# Reliability\n"
    block = f"{start}\n{markdown.strip()}\n{end}"
    if start in text and end in text:
        a, b = text.index(start), text.index(end) + len(end)
        text = text[:a] + block + text[b:]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    with open(path, "w") as f:
        f.write(text)


def read_regression_file(path: str) -> bytes:
    """A kept case: raw, or gzip-compressed (``.gz``) to keep the repository small."""
    with open(path, "rb") as f:
        data = f.read()
    return gzip.decompress(data) if path.endswith(".gz") else data


def _main(argv):
    if argv and argv[0] == "child":
        child_main(argv[1], int(argv[2]), int(argv[3]) if len(argv) > 3 else 1 << 30)
        return 0
    if argv and argv[0] == "bases":
        limit_memory(DEFAULT_MEM_MIB)
        make_bases(argv[1])
        return 0
    import argparse
    ap = argparse.ArgumentParser(prog="fuzz_child.py")
    ap.add_argument("mode", choices=["fuzz"])
    ap.add_argument("--vdb", type=int, default=int(os.environ.get("PTREE_FUZZ_CASES", 500)))
    ap.add_argument("--image", type=int, default=None)
    ap.add_argument("--formats", type=int, default=0,
                    help="cases per scientific-format seed file (MRC, NIfTI, TIFF, .vti, DICOM)")
    ap.add_argument("--seed", type=int, default=int(os.environ.get("PTREE_FUZZ_SEED", 1)))
    ap.add_argument("--blender", action="store_true", help="children are the real Blender 5.2")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--keep", help="copy crashing/hanging files here")
    ap.add_argument("--json", help="write per-case results here")
    ap.add_argument("--report", action="store_true",
                    help="put the table into docs/reliability.md (also PTREE_FUZZ_REPORT=1)")
    a = ap.parse_args(argv)
    n_img = a.image if a.image is not None else max(1, a.vdb // 5)
    t0 = time.time()
    done = [0]

    def log(i, r):
        done[0] += 1
        if r["outcome"] in ("crash", "hang", "bad") or done[0] % 100 == 0:
            print(f"  {done[0]} cases, case {i}: {r['outcome']}", flush=True)
    cases, results, env = fuzz(a.vdb, n_img, a.seed, a.blender, keep=a.keep, jobs=a.jobs,
                               log=log, n_format=a.formats)
    md = table(summarize(cases, results), f"{env['label']}: seed {a.seed}, {len(cases)} cases "
               f"in {time.time() - t0:.0f} s")
    print(md)
    if a.formats:
        fmd = format_table(cases, results, f"{env['label']}: seed {a.seed}, {a.formats} cases "
                           "per seed file")
        print("\n" + fmd)
        if a.report or os.environ.get("PTREE_FUZZ_REPORT") == "1":
            write_report("formats-" + env["key"], fmd)
    if (a.vdb or n_img) and (a.report or os.environ.get("PTREE_FUZZ_REPORT") == "1"):
        write_report(env["key"], md)
    for c, r in failures(cases, results):
        print("FAIL", describe_failure(c, r))
    if a.json:
        with open(a.json, "w") as f:
            json.dump([{k: v for k, v in c.items() if k != "data"} | {"result": r}
                       for c, r in zip(cases, results)], f, indent=1)
    return 1 if failures(cases, results) else 0


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--" in sys.argv:                 # inside Blender: our arguments follow "--"
        args = sys.argv[sys.argv.index("--") + 1:]
    sys.exit(_main(args))
