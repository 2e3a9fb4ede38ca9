"""The importance modes: each one registered object saying how a grid becomes the density the
tree samples, which settings it reads, and what to change when it gives nothing to sample.

``MODES`` is the registry the settings table (the Importance list and which rows apply), the
pipeline (``fields.importance``, the zero-importance refusal), the panel and the operators'
redo panel read; a new mode is one ``register(ImportanceMode(...))`` (plus a settings row for a
parameter of its own). The built-in four are the paper's value (Figure 9) and isosurface band
(Figure 10), the gradient magnitude, and the contour level of signed maps.

A mode's ``raw`` gives the importance before the clamp / gamma remap, slab by slab:
``raw(grid, spacing, params)`` yields ``(start, end, float64 rows)`` over axis 0, so the grid is
never copied whole in float64 (``checks.slab_rows``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from .checks import FieldError, choice, slab_rows
from .gradient import gradient_slabs


@dataclass(frozen=True)
class ImportanceMode:
    name: str                       # the identifier settings use ("ISOSURFACE")
    label: str                      # the panel's
    description: str                # the tooltip's
    raw: Callable[..., Iterator]    # (grid, spacing, params) -> (s, e, float64 rows)
    params: tuple = ()              # the settings rows it reads (drawn under it in the panel)
    signed: bool = False            # the negatives policy applies (only the value itself)
    zero_hint: Callable[[np.ndarray, dict], str] = lambda values, p: "nothing to scatter"
    prepare: Callable[[np.ndarray, dict], dict] = lambda grid, p: p   # grid-wide constants
    what: str = "the importance"    # what overflowed float32, for the refusal ({h}: spacing)


MODES: dict = {}


def register(mode: ImportanceMode) -> ImportanceMode:
    if not isinstance(mode, ImportanceMode):
        raise FieldError(f"register takes an ImportanceMode, got {type(mode).__name__}")
    MODES[mode.name] = mode
    return mode


def unregister(name: str) -> None:
    MODES.pop(name, None)


def get(name) -> ImportanceMode:
    return MODES[choice(name, tuple(MODES), "importance mode")]


def names() -> tuple:
    return tuple(MODES)


def items() -> tuple:
    """(identifier, label, description) of every mode, for the settings table's enum."""
    return tuple((m.name, m.label, m.description) for m in MODES.values())


def uses(param: str) -> Callable[[dict], bool]:
    """A settings row's ``applies``: the chosen mode reads ``param``."""
    return lambda v: v["importance"] in MODES and param in MODES[v["importance"]].params


def _rows(grid: np.ndarray):
    for s, e in slab_rows(grid.shape[0], int(np.prod(grid.shape[1:]))):
        yield s, e, grid[s:e].astype(np.float64)


# ------------------------------------------------------------------------------ the four
def _value(grid, h, p):
    for s, e, x in _rows(grid):
        if p["negatives"] == "ABS":
            np.abs(x, out=x)
        else:                                 # CLIP; ERROR has passed the check
            np.maximum(x, 0.0, out=x)
        yield s, e, x


def _value_hint(values, p) -> str:
    if p["negatives"] == "CLIP":
        return "no value is positive; choose negatives = ABS to scatter on magnitude"
    return "nothing to scatter"


def _isosurface(grid, h, p):
    for s, e, x in _rows(grid):
        x -= p["iso_value"]
        x /= p["iso_width"]                   # not * (1/w): a tiny w would make 0 * inf
        np.square(x, out=x)
        x *= -0.5
        np.exp(x, out=x)
        yield s, e, x


def _gradient(grid, h, p):
    for s, e, g in gradient_slabs(grid, h, dst_dtype=np.float64):
        yield s, e, np.sqrt(np.einsum("...i,...i->...", g, g))


def _contour(grid, h, p):
    for s, e, x in _rows(grid):
        x -= p["level"]
        np.maximum(x, 0.0, out=x)
        yield s, e, x


def contour_level(grid: np.ndarray, k_sigma: float):
    """(level, mean, sigma): ``mean + k_sigma * sigma`` over every voxel (float64, two passes,
    slab by slab; population standard deviation, as EM viewers count contour levels)."""
    n = grid.size
    rows = list(slab_rows(grid.shape[0], int(np.prod(grid.shape[1:]))))
    mean = sum(float(grid[s:e].sum(dtype=np.float64)) for s, e in rows) / n
    sq = 0.0
    for s, e in rows:
        d = grid[s:e].astype(np.float64) - mean
        sq += float(np.vdot(d, d))
    sigma = (sq / n) ** 0.5
    return mean + float(k_sigma) * sigma, mean, sigma


def _contour_prepare(grid, p) -> dict:
    return dict(p, level=contour_level(grid, p["contour_sigma"])[0])


def _contour_hint(values, p) -> str:
    level, mean, sigma = contour_level(values, p["contour_sigma"])
    return (f"the contour level mean + {p['contour_sigma']:g} sigma = {level:.4g} (mean "
            f"{mean:.4g}, sigma {sigma:.4g}) leaves no value above it; lower the level (sigma)")


def _iso_hint(values, p) -> str:
    return (f"the isosurface band {p['iso_value']:g} +- {p['iso_width']:g} misses them; move "
            "the iso value into that range or widen the band")


register(ImportanceMode("VALUE", "Value", "Glyph density follows the grid value", _value,
                        signed=True, zero_hint=_value_hint))
register(ImportanceMode("ISOSURFACE", "Isosurface", "A Gaussian band about an iso value "
                        "(paper's Figure 10)", _isosurface, params=("iso_value", "iso_width"),
                        zero_hint=_iso_hint))
register(ImportanceMode("GRADIENT", "Gradient magnitude", "Glyph density follows |grad f| "
                        "(edges and surfaces)", _gradient,
                        what="the gradient magnitude (spacing {h})"))
register(ImportanceMode("CONTOUR", "Contour level (sigma)", "Signed maps (cryo-EM): the density "
                        "above the contour level mean + k sigma, max(value - level, 0)",
                        _contour, params=("contour_sigma",), zero_hint=_contour_hint,
                        prepare=_contour_prepare))
