"""One path from a read grid to glyph points, shared by the scatter service and the batch CLI.

    grid (io.Grid) --build()--> GridTree (tree + what glyphs need) --scatter()--> Scatter (world points)

Pure numpy: no bpy here, so the whole pipeline is testable in a plain Python. The tree lives in
the grid's index space (voxel j on axis i spans [j, j+1)), so the sampler never sees the world
transform; positions, pdfs and directions are carried to world space once, at the end, by the
placement passed in (the object's current matrix composed with the grid's own map).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Optional

import numpy as np

from .. import fields
from . import domains, regions, sparse
from ..settings import table
from .cache import CACHE, TreeCache  # noqa: F401  (re-exported: pipeline.CACHE)
from ..core import ProbabilityTree, PTreeError
from ..core.eliminate import eliminate
from ..io import placement
from ..io.grid import Grid, check_budget
from ..io.sparse_volume import SparseVolume
from ..io import memory
from ..io.memory import default_budget
from ..settings.table import SettingsError  # noqa: F401  (re-exported)

AXES = ("X", "Y", "Z")
BUILD_COPIES = 5    # the build's peak in float32 grids (measured: 4.9x; see build)


def build_copies(cells: int, active_cells: Optional[int] = None) -> float:
    """The build's peak in float32 copies of a grid of ``cells`` voxels: ``BUILD_COPIES``; for
    a grid padded with zeros of zero importance around ``active_cells`` voxels (an animated
    frame on its lattice), the grid and its importance over every voxel (2 copies) and the
    tree and its scratch over the active ones only (the tree keeps no empty block), with half
    a copy of the active box more for the read grid the padding is copied from (measured on a
    192^3 box padded to 256^3: 3.3 copies of the block without it were 4% short)."""
    if active_cells is None or active_cells >= cells:
        return float(BUILD_COPIES)
    return round((2 * cells + (BUILD_COPIES - 1.5) * int(active_cells)) / cells, 2)


# ------------------------------------------------------------------------- settings records
BuildSettings = table.record(
    "BuildSettings", table.group("importance") + (table.BY_NAME["orient"],),
    """What the tree depends on besides the source: changing any of these rebuilds it (and
    nothing else does). Generated from ``ptree_addon.settings.table``.""",
    extra={"clamp": property(lambda s: (s.clamp_low, s.clamp_high) if s.use_clamp else None,
                             doc="(low, high) when clamping, else None")})


def _validate_sample(self, k: int = 3):
    if self.slice_axis is not None:
        if k < 2:
            raise SettingsError("a slice needs a grid of 2 or more dimensions")
        if self.slice_axis not in AXES[:k]:
            raise SettingsError(f"slice axis must be one of {AXES[:k]} for a {k}D grid, "
                                f"got {self.slice_axis!r}")
        p = table.BY_NAME["slice_position"]
        try:
            p.check(self.slice_position)
        except SettingsError:
            raise SettingsError("slice position is a fraction of the extent in [0, 1], "
                                f"got {self.slice_position!r}") from None
    table.check({f: getattr(self, f) for f in self.__dataclass_fields__})
    return self


SampleSettings = table.record(
    "SampleSettings",
    tuple(s for s in table.group("sampling", "slice") if not s.build and s.operator),
    """What one scatter draws from a built tree: cheap to change, never rebuilds.

    ``slice_axis`` None draws from the whole volume; 'X'/'Y'/'Z' fixes that index axis at
    ``slice_position`` (a fraction of the grid's extent) and draws the others from the
    conditional (``unify``); ``slab`` > 0 (a fraction of the extent) draws from the slab of that
    thickness about the plane instead, exactly (``ProbabilityTree.slab``).

    ``order`` 0 draws from the tree's piecewise-constant density (glyphs in voxel-shaped blocks);
    1 and 2 from its linear and quadratic B-spline reconstruction (``ptree_addon.core.smooth``),
    on a plane and in a slab too, and the pdf is then that smoothed density's.""",
    extra={"validate": _validate_sample})


# ------------------------------------------------------------------------------ the records
@dataclass(frozen=True)
class GridTree:
    """A grid, its importance and the probability tree over it: what the cache keeps. Immutable;
    the products derived from it (gradient field, bin masses) are made on first use and kept."""
    grid: Grid
    settings: BuildSettings
    tree: ProbabilityTree
    importance: np.ndarray
    build_seconds: float
    spacing: np.ndarray
    budget: Optional[int] = None      # the bytes the build was allowed (what memoising may add)

    @property
    def k(self) -> int:
        return self.tree.k

    def affords(self, extra: int) -> bool:
        """Whether memoising ``extra`` more bytes with the tree stays within its budget."""
        return self.budget is None or self.nbytes + int(extra) <= self.budget

    def values_at(self, x: np.ndarray) -> np.ndarray:
        """The grid's values at index points ``x`` (nearest voxel, ``fields.sample_at``)."""
        return fields.sample_at(self.grid.values, x)

    def importance_at(self, x: np.ndarray) -> np.ndarray:
        return fields.sample_at(self.importance, x)

    @cached_property
    def gradient_field(self) -> np.ndarray:
        """The whole Zucker-Hummel field (per index step), made once when glyphs need it."""
        return fields.zucker_hummel_gradient(self.grid.values)

    @cached_property
    def bin_masses(self) -> np.ndarray:
        """8^k bin masses of the importance, for the expected-error figure."""
        from . import convergence
        return convergence.bin_masses(self.importance, 8)

    @cached_property
    def n_leaves(self) -> int:
        """The tree's leaves (a scan of all its thresholds: counted once, the tree is fixed)."""
        return int(self.tree.n_leaves)

    @cached_property
    def support_voxels(self) -> int:
        """How many voxels have importance: the volume glyphs fill."""
        return int(np.count_nonzero(self.importance))

    @cached_property
    def clipped(self) -> Optional[dict]:
        """What the negatives policy CLIP dropped from a VALUE importance: negative ``voxels``,
        their ``fraction`` of all and ``mass`` (share of the total |value|), as
        ``fields.clipped_negatives``; None when nothing was dropped."""
        s = self.settings
        if not fields.modes.get(s.importance).signed or s.negatives != "CLIP":
            return None
        c = fields.clipped_negatives(self.grid.values)
        return c if c["voxels"] else None

    @property
    def nbytes(self) -> int:
        extra = self.__dict__["gradient_field"].nbytes if "gradient_field" in self.__dict__ else 0
        return self.tree.nbytes + self.grid.values.nbytes + self.importance.nbytes + extra

    def stats(self) -> dict:
        t = self.tree
        return {"leaves": self.n_leaves, "nodes": int(t.n_nodes), "bytes": int(t.nbytes),
                "error": float(t.error), "depth": int(t.depth),
                "build_ms": 1000.0 * self.build_seconds, "shape": list(t.shape),
                "clipped": self.clipped}


@dataclass
class Scatter:
    """Glyph points in world space and their attributes (all float32, N rows)."""
    positions: np.ndarray      # (N, 3) world
    value: np.ndarray          # (N,) the grid's value at the point
    pdf: np.ndarray            # (N,) sampling density per unit world volume (area on a slice)
    direction: np.ndarray      # (N, 3) unit world direction, zero where there is none
    scale: np.ndarray          # (N,) what the glyph's size follows (settings.scale_by)
    sample_seconds: float = 0.0
    meta: dict = field(default_factory=dict)


def build(grid: Grid, settings: BuildSettings, progress: Optional[Callable] = None,
          budget: Optional[int] = None, held: tuple = (0, "")) -> GridTree:
    """Importance field, then the tree over it (in index space). ``progress(fraction)`` is
    called between the steps, for Blender's progress bar. ``budget``: bytes the build may use
    (the ``budget`` setting, ``memory.budget_bytes``; None = automatic); ``held``: (bytes,
    what) held beside the grid's copies meanwhile (``memory.held``), counted in it. A
    ``SparseVolume`` is built brick by brick (``sampling.sparse``: a ``SparseTree``)."""
    settings.validate()
    if isinstance(grid, SparseVolume):
        return sparse.build(grid, settings, progress, budget, held)
    values = grid.values
    if not isinstance(values, np.ndarray) or values.ndim not in (1, 2, 3) or values.size == 0:
        raise SettingsError(f"the grid must be a non-empty 1D-3D array, got shape "
                            f"{getattr(values, 'shape', None)}")
    # the whole build peaks at 4.9x the float32 grid (the grid, its importance, the tree's 8
    # bytes a voxel and scratch: 384^3 dense, tests/benchmarks/bench_memory.py); a vector grid
    # is held beside it: refuse before trying
    budget = default_budget() if budget is None else int(budget)
    held_bytes, held_what = memory.with_vectors(held, grid.vectors)
    zero_padded = grid.meta.get("active_cells") if fields.modes.get(settings.importance).signed \
        else None
    check_budget(values.shape, itemsize=4, copies=build_copies(values.size, zero_padded),
                 budget=budget, path=grid.source, grid=grid.name, held=held_bytes,
                 held_what=held_what)
    t0 = time.perf_counter()
    spacing = placement.spacing(grid.index_to_world, values.ndim)
    imp = fields.importance(values, settings.importance, clamp=settings.clamp,
                            gamma=settings.gamma, negatives=settings.negatives, spacing=spacing,
                            **mode_params(settings))
    if progress:
        progress(0.3)
    if not np.any(imp > 0):
        raise PTreeError(_empty_message(grid, settings, values))
    if imp is not values:
        imp.setflags(write=False)       # ours alone: the tree shares it instead of copying
    bounds = np.array([[0.0, float(n)] for n in values.shape])
    tree = ProbabilityTree.from_grid(imp, bounds=bounds, tolerance=settings.tolerance)
    if progress:
        progress(1.0)
    built = GridTree(grid=grid, settings=settings, tree=tree, importance=imp,
                     build_seconds=time.perf_counter() - t0, spacing=spacing,
                     budget=budget - held_bytes)
    built.clipped            # measured with the build (in its thread), kept with the tree
    return built


def mode_params(s: BuildSettings) -> dict:
    """The settings the importance mode of ``s`` reads (``fields.modes``: its ``params``)."""
    return {name: getattr(s, name) for name in fields.modes.get(s.importance).params}


def cached_build(cache: TreeCache, key, read: Callable, settings: BuildSettings,
                 progress: Optional[Callable] = None, budget: Optional[int] = None,
                 held: tuple = (0, "")) -> GridTree:
    """The tree of ``key`` from ``cache``; on a miss ``read()`` the grid and ``build`` it. The
    cache's own bound is the budget less what is ``held`` beside the trees."""
    return cache.get_or_build(key, lambda: build(read(), settings, progress, budget, held),
                              None if budget is None else max(int(budget) - held[0], 0))


def _empty_message(grid: Grid, s: BuildSettings, values: np.ndarray) -> str:
    what = f"grid {grid.name!r}" if grid.name else "the grid"
    finite = values[np.isfinite(values)]
    rng = (f"values span {float(finite.min()):.4g} .. {float(finite.max()):.4g}"
           if finite.size else "no finite values")
    hint = fields.modes.get(s.importance).zero_hint(values, dict(mode_params(s),
                                                                 negatives=s.negatives))
    return f"the importance of {what} is zero everywhere ({rng}): {hint}"


# -------------------------------------------------------------------------------- scatter
def scatter(built: GridTree, s: SampleSettings,
            index_to_world: Optional[np.ndarray] = None, plane: Optional[np.ndarray] = None,
            region: Optional["regions.Region"] = None) -> Scatter:
    """Draw ``s.count`` glyph points from a built tree (whole volume, a plane or a slab).

    ``index_to_world`` places the grid (default: where it was read); passing the object's
    current placement lets a moved volume reuse its tree. ``plane``: a plane object's world
    matrix: glyphs on its local XY plane, at any angle (``plane_slice``; with ``s.slab`` > 0
    in the slab about it); ``region``: a world ``regions.Region``: only inside it, the count
    exact (``regions``). Their figures are in ``meta``."""
    tree = built.tree
    s.validate(tree.k)
    if isinstance(built, sparse.SparseTree) and sparse.refusal(_fields(s)):
        raise sparse.SparseError(sparse.refusal(_fields(s)))
    M = built.grid.index_to_world if index_to_world is None else np.asarray(index_to_world,
                                                                            np.float64)
    t0 = time.perf_counter()
    n = int(s.count)
    if s.relax:                      # candidates for the elimination, drawn the same way
        n = table.RELAX_CANDIDATES * n
    if plane is not None and s.slab > 0:
        region = regions.slab(plane, M, tree.shape, float(s.slab))
    where = domains.Where(M, plane, region)
    drawn = domains.choose(s, where).sample(built, s, n, where)
    # dim: what pdf_world is a density over (k: per volume, in a region or slab; k - 1 on a plane)
    x, pdf_world, dim, extra = drawn.x, drawn.pdf, drawn.dim, drawn.meta
    if s.relax:
        x, pdf_world = _relax(x, pdf_world, int(s.count), M, dim)
        extra = dict(extra, relaxed=True, candidates=n)
    t1 = time.perf_counter()
    value = np.asarray(built.values_at(x), dtype=np.float32)
    if s.scale_by == "IMPORTANCE":
        scale = np.asarray(built.importance_at(x), dtype=np.float32)
    t2 = time.perf_counter()
    direction, magnitude = directions_at(built, x, M)
    t3 = time.perf_counter()
    if s.scale_by == "VALUE":
        scale = value
    elif s.scale_by != "IMPORTANCE":
        scale = magnitude
    positions = placement.to_world(M, x)
    pdf32 = np.asarray(pdf_world, dtype=np.float32)
    t4 = time.perf_counter()
    # per step, for the benchmarks and the panel: tree sampling, look-ups, orientation, world
    seconds = {"sample": t1 - t0, "values": t2 - t1, "directions": t3 - t2, "world": t4 - t3}
    return Scatter(positions=positions, value=value, pdf=pdf32, direction=direction,
                   scale=scale, sample_seconds=t4 - t0,
                   meta={"index_points": x, "seconds": seconds, **extra})


def _fields(rec) -> dict:
    return {f: getattr(rec, f) for f in rec.__dataclass_fields__}


AUTO_SIZE = 1.0     # glyph size over glyph spacing: neighbouring arrows just meet end to end
AUTO_RANGE = (1 / 200, 1 / 20)    # of the volume's largest extent: never specks, never blobs


def glyph_spacing(built: GridTree, s: SampleSettings,
                  index_to_world: Optional[np.ndarray] = None, support=None) -> float:
    """Mean world distance between neighbouring glyphs of scatter ``s``: the measure they fill
    (the voxels with importance, or on a slice that layer's) over the count, to the 1/d.
    ``support``: (measure, d) of a plane or region scatter (its ``meta["support"]``)."""
    M = built.grid.index_to_world if index_to_world is None else index_to_world
    n = int(s.count)
    if support is not None:
        measure, d = float(support[0]), int(support[1])
    else:
        measure, d = domains.choose(s, domains.Where(M)).support(built, s, domains.Where(M))
    return float((max(measure, 1e-300) / max(n, 1)) ** (1.0 / max(d, 1)))


def auto_glyph_size(built: GridTree, s: SampleSettings,
                    index_to_world: Optional[np.ndarray] = None, support=None) -> float:
    """The glyph size a first scatter gets: ``AUTO_SIZE`` times the glyph spacing, kept within
    ``AUTO_RANGE`` of the volume's largest world extent (a few glyphs in a big box would
    otherwise each be as big as the box)."""
    M = built.grid.index_to_world if index_to_world is None else index_to_world
    extent = float((placement.spacing(M, built.k) * np.array(built.tree.shape)).max())
    lo, hi = AUTO_RANGE[0] * extent, AUTO_RANGE[1] * extent
    return float(np.clip(AUTO_SIZE * glyph_spacing(built, s, M, support), lo, hi))


def _relax(x, pdf_world, n: int, M, k: int):
    """The ``n`` of the candidates ``x`` that sample elimination keeps, judged in world space
    (an anisotropic voxel spaces glyphs as the user sees them); ``k`` the density's dimension
    (2 on a plane). Their pdf stays the density they were drawn from: only approximately theirs."""
    keep = eliminate(placement.to_world(M, x), pdf_world, n, k=k)
    return x[keep], pdf_world[keep]


def directions_at(built: GridTree, x: np.ndarray, M: np.ndarray):
    """Unit world directions at index points ``x`` and their magnitudes (world units), by the
    build's orientation mode."""
    n = x.shape[0]
    mode = built.settings.orient
    grid = built.grid
    if mode == "NONE":
        return np.zeros((n, 3), np.float32), np.ones(n, np.float32)
    if mode == "VECTOR":
        if grid.vectors is None:
            raise SettingsError("orientation VECTOR needs a vec3 grid: choose one (e.g. "
                                "'velocity') or orient by GRADIENT")
        return _unit(fields.trilinear_at(grid.vectors, x))
    # the whole field once it is made (memoised with the tree), or when these points pay for it
    # and it fits the budget beside the tree (12 bytes a voxel in 3D); else point by point,
    # which needs only the points' own blocks (issue 26: work in pieces rather than refuse)
    if isinstance(built, sparse.SparseTree):
        g_index = built.gradient_at(x)      # brick by brick, with a halo (the dense field's)
    elif "gradient_field" in built.__dict__ or (fields.whole_gradient_pays(n, grid.values.shape)
                                               and built.affords(4 * grid.values.ndim
                                                                 * grid.values.size)):
        g_index = fields.trilinear_at(built.gradient_field, x)
    else:
        g_index = fields.gradient_at(grid.values, x, whole=False)   # (n, k) per index step
    # the world gradient of a field given in index coordinates is A^-T g_index for the linear
    # part A of index_to_world (pinv covers an image's 3x2 plane map)
    B = np.linalg.pinv(np.asarray(M, dtype=np.float64)[:3, :built.k])
    d, mag = _unit(g_index @ B.astype(np.float32))
    if not np.isfinite(mag).all():        # float32 overflow of a huge gradient: redo in float64
        d, mag = _unit(g_index.astype(np.float64) @ B)
    return d, mag


def _unit(v: np.ndarray):
    """(N, 3) vectors -> float32 unit vectors (zero where the vector is zero) and lengths,
    column by column (no (N, 1) broadcasts, no float64 copies of float32 input)."""
    mag = np.hypot(v[:, 0], v[:, 1])
    np.hypot(mag, v[:, 2], out=mag)
    safe = np.where(mag > 0, mag, mag.dtype.type(1))
    d = np.empty(v.shape, dtype=np.float32)
    for j in range(3):
        np.divide(v[:, j], safe, out=d[:, j])
    return d, mag.astype(np.float32, copy=False)
