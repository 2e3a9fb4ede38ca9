"""The memory budget (the ``budget`` setting) and what a glyph costs, checked before any work.

Pure Python (no numpy, no bpy at import): ``settings.check`` refuses a count whose memory would
not fit, with the figure and the count that fits; the readers and ``pipeline.build`` refuse a
grid over the same budget (``io.grid.check_budget``).

Bytes per glyph, measured with bpy 5.0.1 on 2 x 10^6 glyphs (tracemalloc for the sampler, RSS
for Blender; orders 0-2, gradient orientation, the costliest):

* positions and attributes the scatter returns (float32 position, value, pdf, direction and
  scale, and the float64 index points): 60;
* the sampling buffers besides them (the uniform points, the tree descent, the gradient
  interpolation): 370 at the peak (``pipeline.scatter`` peaked at 421 in all);
* the points mesh with its four attributes and the evaluated instances: 180 (157-210 kept after
  the scatter); while a re-scatter replaces an output, the old mesh is still there.
"""
from __future__ import annotations

GIB = 1 << 30

GLYPH_BYTES = {"sampling buffers": 370, "positions and attributes": 60, "points mesh": 180}
BYTES_PER_GLYPH = sum(GLYPH_BYTES.values())

SETTING = "--budget / Budget in the panel"
FIX = f"raise {SETTING}"


def budget_bytes(gib) -> int:
    """The ``budget`` setting (GiB; 0 = automatic) in bytes."""
    if not gib:
        from .io.grid import default_budget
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


def glyphs_that_fit(gib) -> int:
    return budget_bytes(gib) // BYTES_PER_GLYPH


def count_refusal(count: int, gib, candidates: int = 1) -> str:
    """Why ``count`` glyphs do not fit the budget, or "" when they do; ``candidates`` points
    are drawn per glyph (the relax draws 3)."""
    need = int(count) * candidates * BYTES_PER_GLYPH
    if need <= budget_bytes(gib):
        return ""
    parts = ", ".join(f"{what} {b}" for what, b in GLYPH_BYTES.items())
    each = f" (the relax draws {candidates} a glyph)" if candidates > 1 else ""
    return (f"{int(count):,} glyphs need about {size_text(need)} ({BYTES_PER_GLYPH} bytes each"
            f"{each}: {parts}), over the memory budget of {describe(gib)}; "
            f"{glyphs_that_fit(gib) // candidates:,} fit: lower the count, or {FIX}")

