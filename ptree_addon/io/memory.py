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
