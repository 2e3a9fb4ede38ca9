"""The one thing every reader returns: a dense numpy grid and where it sits in the world."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .memory import FIX, default_budget, size_text
from .placement import Placement, to_world64
from .errors import BudgetError


@dataclass
class Grid:
    """A dense scalar grid read from a source, in the add-on's index space.

    ``values``: float32, C-order, shape (nx, ny) or (nx, ny, nz), axis 0 = x. Voxel (i, j, k)
    spans [i, i+1) x [j, j+1) x [k, k+1) in index space (corner-based, unlike OpenVDB's
    cell-centred index coordinates; readers convert once).
    ``index_to_world``: 4x4 float64 taking an index-space point (x, y, z, 1) to world space; for a
    2D grid the third index coordinate is 0 (the image plane).
    ``vectors``: optional float32 (nx, ny, nz, 3) vec3 grid on the same voxels (e.g. velocity),
    in world-space directions.
    ``source``: the file path or datablock name the grid came from; ``name``: grid or channel;
    ``frame``: the frame read, or None.
    """
    values: np.ndarray
    index_to_world: np.ndarray
    source: str = ""
    name: str = ""
    frame: Optional[int] = None
    vectors: Optional[np.ndarray] = None
    meta: dict = field(default_factory=dict)
    # index -> object -> world, where the data sits in an object (a volume object, a File's
    # unit scale); None: the grid's own map, the object being the world (``placed``)
    placement: Optional[Placement] = None

    @property
    def shape(self):
        return self.values.shape

    def placed(self) -> Placement:
        """Index -> object -> world (``io.placement``)."""
        return self.placement if self.placement is not None else Placement(self.index_to_world)

    def put_in(self, object_to_world) -> None:
        """Set the grid, as read (in its object's space), in an object at ``object_to_world``:
        the object's matrix applied once, kept apart so a moved object reuses the tree."""
        self.placement = self.placed().moved(object_to_world)
        self.index_to_world = self.placement.index_to_world

    def index_to_world_points(self, x: np.ndarray) -> np.ndarray:
        """(N, k) index-space points to (N, 3) float64 world points."""
        return to_world64(self.index_to_world, x)


def check_budget(shape, itemsize: int = 4, budget: Optional[int] = None, path: str = "",
                 grid: str = "", copies: float = 1.0, held: int = 0, held_what: str = "") -> None:
    """Refuse a dense grid of ``shape`` whose ``copies`` x size, with ``held`` bytes held
    beside it (``held_what``: Blender's own copy of the volume, the glyphs to come), would
    exceed ``budget`` bytes.

    The error offers the smallest integer downsampling factor per axis that fits (downsampling
    shrinks the grid's copies, not what is held beside them).
    """
    budget = default_budget() if budget is None else int(budget)
    held = max(int(held), 0)
    cells = 1
    for n in shape:
        cells *= int(n)
    need = cells * itemsize * copies
    if need + held <= budget:
        return
    dims = "x".join(str(int(n)) for n in shape)
    what = "a dense copy" if copies == 1 else f"{copies:g} dense copies"
    need_text = f"{what} of the {dims} grid need{'s' if copies == 1 else ''} {size_text(need)}"
    if held:
        need_text += f" and {held_what or 'what the scatter holds beside it'} " \
                     f"{size_text(held)} more, {size_text(need + held)} in all"
    if held >= budget:
        raise BudgetError(f"{need_text}, over the memory budget of {size_text(budget)}; "
                          f"{FIX}", 0, path, grid)
    factor = 2
    while True:
        cells_f = 1
        for n in shape:
            cells_f *= -(-int(n) // factor)
        if cells_f * itemsize * copies + held <= budget:
            break
        factor += 1
    raise BudgetError(
        f"{need_text}, over the memory budget of {size_text(budget)}; downsample by {factor} "
        f"per axis (--downsample {factor} / Downsample {factor} in the panel), or {FIX}",
        factor, path, grid)


def downsample(values: np.ndarray, factor: int) -> np.ndarray:
    """Block-average by an integer ``factor`` per axis (trailing partial blocks average what
    they hold), so the mass per unit volume is kept."""
    factor = int(factor)
    if factor <= 1:
        return values
    out = values
    for axis in range(values.ndim):
        n = out.shape[axis]
        m = -(-n // factor)
        pad = m * factor - n
        if pad:
            widths = [(0, 0)] * out.ndim
            widths[axis] = (0, pad)
            counts = np.full(m, factor, dtype=np.float64)
            counts[-1] = factor - pad
            out = np.pad(out, widths)
        else:
            counts = None
        shp = out.shape[:axis] + (m, factor) + out.shape[axis + 1:]
        out = out.reshape(shp).sum(axis=axis + 1, dtype=np.float64)
        if counts is None:
            out = out / factor
        else:
            sh = [1] * out.ndim
            sh[axis] = m
            out = out / counts.reshape(sh)
    return out.astype(np.float32)
