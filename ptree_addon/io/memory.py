"""The memory budget (the ``budget`` setting) and what a glyph costs, checked before any work.

Pure Python (no numpy, no bpy at import): ``settings.check`` refuses a count whose memory would
not fit, with the figure and the count that fits; the readers and ``pipeline.build`` refuse a
grid over the same budget (``io.grid.check_budget``).

Bytes per glyph: peak RSS (``/usr/bin/time -f %M``) of ``python -m ptree_addon.batch --volume
blend_examples/plume.vdb --count 1000000`` (bpy 5.0.1 wheel, 2 cores) minus the same command at
10^3 glyphs, over 10^6 (a small volume, so the grid and the tree do not count):

* sampling and the points mesh: 105 (order 0 and 2 alike; 97 with --orient VECTOR);
* saving the .blend (--out): 159 in all (157 at 4 x 10^6: linear);
* where the glyphs are drawn: the depsgraph's evaluated instances 215 more (measured by
  iterating ``evaluated_depsgraph_get().object_instances``), and a Workbench ``--render`` at
  320x240 (software GL, whose buffers are in RSS) 986-994 in all, with or without --out.

The figures below are those with about 25% margin: a batch without a picture needs
``BYTES_PER_GLYPH``; glyphs drawn (a viewport: the panel and scripts with a window; --render)
``DRAWN_BYTES_PER_GLYPH``. An earlier estimate of 610 for both was 4x high for the first and
short for the second.
"""
from __future__ import annotations

import os

GIB = 1 << 30

GLYPH_BYTES = {"sampling and the points mesh": 135, "saving the .blend": 65}
DRAWN_GLYPH_BYTES = {"evaluated instances": 270, "drawing them": 780}
BYTES_PER_GLYPH = sum(GLYPH_BYTES.values())                                   # 200
DRAWN_BYTES_PER_GLYPH = BYTES_PER_GLYPH + sum(DRAWN_GLYPH_BYTES.values())     # 1435

SETTING = "--budget / Budget in the panel"
FIX = f"raise {SETTING}"


def machine_memory() -> int:
    """Physical memory in bytes (a fallback of 8 GiB where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def default_budget() -> int:
    """A quarter of the machine's memory: the tree build peaks at a few times the grid."""
    return machine_memory() // 4


def budget_bytes(gib) -> int:
    """The ``budget`` setting (GiB; 0 = automatic) in bytes."""
    if not gib:
        return int(default_budget())
    return int(float(gib) * GIB)


def share_gib(gib, n: int) -> float:
    """The budget setting ``gib`` (0 = automatic) split between ``n`` processes, in GiB."""
    return budget_bytes(gib) / max(int(n), 1) / GIB


def describe(gib) -> str:
    """The budget as the refusals name it: "6.0 GiB (automatic: ...)" or "0.5 GiB"."""
    text = size_text(budget_bytes(gib))
    return f"{text} (automatic: a quarter of this machine's memory)" if not gib else text


def size_text(n: float) -> str:
    """Bytes for people: GiB from 1 GiB, MiB from 1 MiB, else KiB (3 significant digits)."""
    for unit, scale in (("GiB", GIB), ("MiB", 1 << 20)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n / 1024:.3g} KiB"


class Held(tuple):
    """(bytes, what) held beside a grid's copies, and ``glyphs``: the points the scatter draws
    (what a sparse scatter's working memory follows)."""
    glyphs: int = 1 << 16

    def __new__(cls, nbytes: int, what: str, glyphs: int = 1 << 16):
        out = super().__new__(cls, (int(nbytes), what))
        out.glyphs = int(glyphs)
        return out


def held(volume_bytes: int, count: int, candidates: int = 1, drawn: bool = False) -> tuple:
    """(bytes, what) a scatter holds beside its grid's copies: Blender's own copy of a loaded
    volume (``volume_bytes``, what openvdb says the file's grids take) and its glyphs
    (``candidates`` points drawn a glyph: the relax draws 3)."""
    glyphs = int(count) * int(candidates) * bytes_per_glyph(drawn)
    parts = [(int(volume_bytes), "Blender's own copy of the volume"),
             (glyphs, f"{int(count):,} glyphs")]
    parts = [(b, w) for b, w in parts if b > 0]
    return Held(sum(b for b, _ in parts), " and ".join(w for _, w in parts),
                int(count) * int(candidates))


def with_vectors(held_: tuple, vectors) -> tuple:
    """``held_`` with a vector grid read beside the scalar one (3 floats a voxel)."""
    if vectors is None:
        return held_
    b, what = held_[0], held_[1]
    return Held(b + int(vectors.nbytes), " and ".join(w for w in (what, "the vector grid") if w),
                getattr(held_, "glyphs", 1 << 16))


def bytes_per_glyph(drawn: bool = False) -> int:
    return DRAWN_BYTES_PER_GLYPH if drawn else BYTES_PER_GLYPH


def glyphs_that_fit(gib, drawn: bool = False) -> int:
    return budget_bytes(gib) // bytes_per_glyph(drawn)


def count_refusal(count: int, gib, candidates: int = 1, drawn: bool = False) -> str:
    """Why ``count`` glyphs do not fit the budget, or "" when they do; ``candidates`` points
    are drawn per glyph (the relax draws 3); ``drawn``: the glyphs are shown in a viewport or
    rendered (their instances cost far more than the points)."""
    each = bytes_per_glyph(drawn)
    need = int(count) * candidates * each
    if need <= budget_bytes(gib):
        return ""
    rows = dict(GLYPH_BYTES, **(DRAWN_GLYPH_BYTES if drawn else {}))
    parts = ", ".join(f"{what} {b}" for what, b in rows.items())
    relax = f" (the relax draws {candidates} a glyph)" if candidates > 1 else ""
    shown = ", drawn in a viewport or a render" if drawn else ""
    return (f"{int(count):,} glyphs need about {size_text(need)} ({each} bytes each{shown}"
            f"{relax}: {parts}), over the memory budget of {describe(gib)}; "
            f"{glyphs_that_fit(gib, drawn) // candidates:,} fit: lower the count, or {FIX}")


class Peak:
    """The peak resident memory of this process while open, above what it held at the start:
    exact on Linux (the high-water mark is reset first, through /proc/self/clear_refs), None
    elsewhere. ``now()`` gives it so far."""

    def __enter__(self):
        try:
            self.start = _status("VmRSS")
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")                   # 5: reset the peak RSS (VmHWM) to the RSS
        except (OSError, ValueError):
            self.start = None
        return self

    def now(self):
        if self.start is None:
            return None
        try:
            return max(_status("VmHWM") - self.start, 0)
        except (OSError, ValueError):
            return None

    def __exit__(self, *exc):
        self.bytes = self.now()
        return False


def _status(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    raise ValueError(key)

