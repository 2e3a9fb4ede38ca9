"""One path from a read grid to glyph points, shared by the operators and the batch CLI.

    grid (io.Grid) --build()--> Built (tree + what glyphs need) --scatter()--> Scatter (world points)

Pure numpy: no bpy here, so the whole pipeline is testable in a plain Python. The tree lives in
the grid's index space (voxel j on axis i spans [j, j+1)), so the sampler never sees the world
transform; positions, pdfs and directions are carried to world space once, at the end.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from typing import Callable, Optional

import numpy as np

from . import fields
from .core import ProbabilityTree, PTreeError, smooth
from .core.patterns import PATTERNS
from .io.grid import Grid, check_budget

AXES = ("X", "Y", "Z")
SCALE_BY = ("VALUE", "IMPORTANCE", "MAGNITUDE")


class SettingsError(PTreeError):
    """A scatter setting is out of range or of the wrong kind."""


@dataclass(frozen=True)
class BuildSettings:
    """What the tree depends on: changing any of these rebuilds it (and nothing else does)."""
    importance: str = "VALUE"
    iso_value: float = 0.5
    iso_width: float = 0.1
    clamp: Optional[tuple] = None
    gamma: float = 1.0
    negatives: str = "CLIP"
    tolerance: float = 0.0
    orient: str = "GRADIENT"

    def validate(self) -> "BuildSettings":
        if self.importance not in fields.IMPORTANCE:
            raise SettingsError(f"importance must be one of {fields.IMPORTANCE}, "
                                f"got {self.importance!r}")
        if self.negatives not in fields.NEGATIVES:
            raise SettingsError(f"negatives must be one of {fields.NEGATIVES}, "
                                f"got {self.negatives!r}")
        if self.orient not in fields.ORIENT:
            raise SettingsError(f"orient must be one of {fields.ORIENT}, got {self.orient!r}")
        _finite(self.iso_value, "iso_value")
        if not _finite(self.iso_width, "iso_width") > 0:
            raise SettingsError(f"iso_width must be > 0, got {self.iso_width!r}")
        if not _finite(self.gamma, "gamma") > 0:
            raise SettingsError(f"gamma must be > 0, got {self.gamma!r}")
        if not _finite(self.tolerance, "tolerance") >= 0:
            raise SettingsError(f"tolerance must be >= 0, got {self.tolerance!r}")
        if self.clamp is not None:
            try:
                lo, hi = (float(c) for c in self.clamp)
            except (TypeError, ValueError):
                raise SettingsError(f"clamp must be (low, high) or None, got {self.clamp!r}") \
                    from None
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise SettingsError(f"clamp must be finite with low < high, got {self.clamp!r}")
        return self


@dataclass(frozen=True)
class SampleSettings:
    """What one scatter draws from a built tree: cheap to change, never rebuilds.

    ``slice_axis`` None draws from the whole volume; 'X'/'Y'/'Z' fixes that index axis at
    ``slice_position`` (a fraction of the grid's extent) and draws the others from the
    conditional (``unify``); ``slab`` > 0 (a fraction of the extent) draws from the slab of that
    thickness about the plane instead, exactly: the fixed coordinate from the tree's marginal
    within the slab, then the rest by ``unify`` on its voxel layer.

    ``order`` 0 draws from the tree's piecewise-constant density (glyphs in voxel-shaped blocks);
    1 and 2 from its linear and quadratic B-spline reconstruction (``ptree_addon.core.smooth``),
    on a plane and in a slab too, and the pdf is then that smoothed density's.
    """
    count: int = 10000
    seed: int = 0
    pattern: str = "sobol"
    slice_axis: Optional[str] = None
    slice_position: float = 0.5
    slab: float = 0.0
    scale_by: str = "VALUE"
    order: int = 0

    def validate(self, k: int = 3) -> "SampleSettings":
        if isinstance(self.count, bool) or not isinstance(self.count, (int, np.integer)):
            raise SettingsError(f"count must be an integer, got {self.count!r}")
        if not 1 <= int(self.count) <= 50_000_000:
            raise SettingsError(f"count must be in 1 .. 50,000,000, got {self.count}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise SettingsError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.pattern not in PATTERNS:
            raise SettingsError(f"pattern must be one of {PATTERNS}, got {self.pattern!r}")
        if self.scale_by not in SCALE_BY:
            raise SettingsError(f"scale_by must be one of {SCALE_BY}, got {self.scale_by!r}")
        if isinstance(self.order, bool) or not isinstance(self.order, (int, np.integer)) \
                or not 0 <= self.order <= 2:
            raise SettingsError(f"order must be 0, 1 or 2 (constant, linear or quadratic "
                                f"B-spline), got {self.order!r}")
        if self.slice_axis is not None:
            if self.slice_axis not in AXES[:k]:
                raise SettingsError(f"slice axis must be one of {AXES[:k]} for a {k}D grid, "
                                    f"got {self.slice_axis!r}")
            if k < 2:
                raise SettingsError("a slice needs a grid of 2 or more dimensions")
            if not 0.0 <= _finite(self.slice_position, "slice_position") <= 1.0:
                raise SettingsError("slice position is a fraction of the extent in [0, 1], "
                                    f"got {self.slice_position!r}")
            if not 0.0 <= _finite(self.slab, "slab") <= 1.0:
                raise SettingsError(f"slab thickness is a fraction in [0, 1], got {self.slab!r}")
        return self


def _finite(v, name) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise SettingsError(f"{name} must be a number, got {v!r}") from None
    if not np.isfinite(f):
        raise SettingsError(f"{name} must be finite, got {v!r}")
    return f


@dataclass
class Built:
    """A tree and what the glyphs need from the grid, kept together in the cache."""
    grid: Grid
    settings: BuildSettings
    tree: ProbabilityTree
    importance: np.ndarray
    build_seconds: float
    spacing: np.ndarray = field(default=None)
    gradient: Optional[np.ndarray] = None   # the Zucker-Hummel field, made on first big need
    bin_masses: Optional[np.ndarray] = None  # 8^k bin masses for the expected-error figure
    fresh: bool = False       # built by the click that is about to use it (not a cache hit)

    @property
    def k(self) -> int:
        return self.tree.k

    def stats(self) -> dict:
        t = self.tree
        return {"leaves": int(t.n_leaves), "nodes": int(t.n_nodes), "bytes": int(t.nbytes),
                "error": float(t.error), "depth": int(t.depth),
                "build_ms": 1000.0 * self.build_seconds, "shape": list(t.shape)}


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


def _spacing(grid: Grid) -> np.ndarray:
    """World length of one voxel step along each index axis."""
    A = np.asarray(grid.index_to_world, dtype=np.float64)[:3, :grid.values.ndim]
    return np.linalg.norm(A, axis=0)


def build(grid: Grid, settings: BuildSettings, progress: Optional[Callable] = None) -> Built:
    """Importance field, then the tree over it (in index space). ``progress(fraction)`` is
    called between the steps, for Blender's progress bar."""
    settings.validate()
    values = grid.values
    if not isinstance(values, np.ndarray) or values.ndim not in (1, 2, 3) or values.size == 0:
        raise SettingsError(f"the grid must be a non-empty 1D-3D array, got shape "
                            f"{getattr(values, 'shape', None)}")
    # the build peaked at 17.8x the float32 grid on 512^3 (bench_large.py): refuse before trying
    check_budget(values.shape, itemsize=4, copies=18, path=grid.source, grid=grid.name)
    t0 = time.perf_counter()
    spacing = _spacing(grid)
    imp = fields.importance(values, settings.importance, iso_value=settings.iso_value,
                            iso_width=settings.iso_width, clamp=settings.clamp,
                            gamma=settings.gamma, negatives=settings.negatives, spacing=spacing)
    if progress:
        progress(0.3)
    if not np.any(imp > 0):
        raise PTreeError(_empty_message(grid, settings, values))
    bounds = np.array([[0.0, float(n)] for n in values.shape])
    tree = ProbabilityTree.from_grid(imp, bounds=bounds, tolerance=settings.tolerance)
    if progress:
        progress(1.0)
    return Built(grid=grid, settings=settings, tree=tree, importance=imp,
                 build_seconds=time.perf_counter() - t0, spacing=spacing)


def _empty_message(grid: Grid, s: BuildSettings, values: np.ndarray) -> str:
    what = f"grid {grid.name!r}" if grid.name else "the grid"
    finite = values[np.isfinite(values)]
    rng = (f"values span {float(finite.min()):.4g} .. {float(finite.max()):.4g}"
           if finite.size else "no finite values")
    if s.importance == "ISOSURFACE":
        hint = (f"the isosurface band {s.iso_value:g} +- {s.iso_width:g} misses them; move the "
                "iso value into that range or widen the band")
    elif s.importance == "VALUE" and s.negatives == "CLIP":
        hint = "no value is positive; choose negatives = ABS to scatter on magnitude"
    else:
        hint = "nothing to scatter"
    return f"the importance of {what} is zero everywhere ({rng}): {hint}"


def scatter(built: Built, s: SampleSettings) -> Scatter:
    """Draw ``s.count`` glyph points from a built tree (whole volume, a plane or a slab)."""
    tree = built.tree
    s.validate(tree.k)
    t0 = time.perf_counter()
    n = int(s.count)
    if s.slice_axis is None:
        x, pdf = tree.sample(n, seed=s.seed, pattern=s.pattern, return_pdf=True,
                             order=int(s.order))
        pdf_world = pdf / _volume_scale(built.grid, range(tree.k))
    else:
        x, pdf_world = _slice(built, s, n)
    value = fields.sample_at(built.grid.values, x).astype(np.float32)
    direction, magnitude = _directions(built, x)
    if s.scale_by == "VALUE":
        scale = value
    elif s.scale_by == "IMPORTANCE":
        scale = fields.sample_at(built.importance, x).astype(np.float32)
    else:
        scale = magnitude
    positions = built.grid.index_to_world_points(x).astype(np.float32)
    return Scatter(positions=positions, value=value, pdf=pdf_world.astype(np.float32),
                   direction=direction, scale=np.asarray(scale, dtype=np.float32),
                   sample_seconds=time.perf_counter() - t0,
                   meta={"index_points": x})


def _volume_scale(grid: Grid, axes) -> float:
    """World measure (length, area or volume) of one index-space unit cell over ``axes``."""
    A = np.asarray(grid.index_to_world, dtype=np.float64)[:3, list(axes)]
    if A.shape[1] == 1:
        return float(np.linalg.norm(A[:, 0]))
    if A.shape[1] == 2:
        return float(np.linalg.norm(np.cross(A[:, 0], A[:, 1])))
    return float(abs(np.linalg.det(A)))


def _slice(built: Built, s: SampleSettings, n: int):
    """A plane (slab 0) or a slab through the tree, exact either way."""
    tree = built.tree
    a = AXES.index(s.slice_axis)
    na = tree.shape[a]
    free = [b for b in range(tree.k) if b != a]
    area = _volume_scale(built.grid, free)
    pos = float(s.slice_position) * na
    pos = min(pos, np.nextafter(float(na), 0.0))   # the far face belongs to the last layer
    fixed = np.full(tree.k, np.nan)
    order = int(s.order)
    if s.slab <= 0.0:
        fixed[a] = pos
        x, joint = tree.unify(_free_uniforms(s, n, len(free) * (1 + order)), fixed, order=order)
        marg = tree.marginal(fixed, order=order)
        return x, joint / marg / area
    half = 0.5 * float(s.slab) * na
    if order:
        # the smoothed density restricted to the slab, exactly (see core.smooth.slab)
        x, joint, total = smooth.slab(tree, _free_uniforms(s, n, 1 + len(free) * (1 + order)),
                                      a, max(0.0, pos - half), min(float(na), pos + half), order)
        return x, joint / total / (area * _volume_scale(built.grid, [a]))
    # slab: the tree's density is constant along the axis within a voxel layer, so the layer's
    # mass inside the slab is its marginal times the overlap; draw layers, then unify per layer
    lo, hi = max(0.0, pos - half), min(float(na), pos + half)
    layers = np.arange(int(np.floor(lo)), int(np.ceil(hi)))
    overlap = np.minimum(layers + 1.0, hi) - np.maximum(layers.astype(float), lo)
    marg = np.empty(layers.size)
    for i, j in enumerate(layers):
        fixed[a] = j + 0.5
        marg[i] = tree.marginal(fixed)
    mass = marg * overlap
    total = mass.sum()
    if not total > 0:
        raise PTreeError(f"the slab {s.slice_axis} = {s.slice_position:g} +- {s.slab / 2:g} "
                         "holds no importance; move the slice to where the volume is")
    u = _free_uniforms(s, n, len(free) + 1)
    # the first uniform picks the layer and the position inside it (inverse CDF, stratified)
    cdf = np.cumsum(mass) / total
    li = np.minimum(np.searchsorted(cdf, u[:, 0], side="right"), layers.size - 1)
    start = np.where(li > 0, cdf[li - 1], 0.0)
    frac = np.clip((u[:, 0] - start) / np.maximum(cdf[li] - start, 1e-300), 0.0, 1.0)
    layer_lo = np.maximum(layers[li].astype(float), lo)
    coord = layer_lo + frac * overlap[li]
    x = np.empty((n, tree.k))
    joint = np.empty(n)
    for i in np.unique(li):
        rows = np.nonzero(li == i)[0]
        if marg[i] <= 0:
            continue
        fixed[a] = layers[i] + 0.5
        xi, ji = tree.unify(u[rows, 1:], fixed)
        x[rows] = xi
        joint[rows] = ji
    x[:, a] = np.minimum(coord, np.nextafter(float(na), 0.0))
    thickness = _volume_scale(built.grid, [a])
    return x, joint / total / (area * thickness)


def _free_uniforms(s: SampleSettings, n: int, d: int) -> np.ndarray:
    from .core import patterns
    return patterns.points(s.pattern, n, max(d, 1), patterns.resolve_seed(s.seed))[:, :d]


def _directions(built: Built, x: np.ndarray):
    """Unit world directions at index points ``x`` and their magnitudes (world units)."""
    n = x.shape[0]
    mode = built.settings.orient
    grid = built.grid
    if mode == "NONE":
        return np.zeros((n, 3), np.float32), np.ones(n, np.float32)
    if mode == "VECTOR":
        if grid.vectors is None:
            raise SettingsError("orientation VECTOR needs a vec3 grid: choose one (e.g. "
                                "'velocity') or orient by GRADIENT")
        v = fields.trilinear_at(grid.vectors, x).astype(np.float64)
    else:
        # point-wise costs ~1.5 us per voxel touched, the whole field ~10 ns per voxel: make
        # (and keep) the field once the glyphs would touch more than 1/200 of the grid
        if built.gradient is None and n * (1 << grid.values.ndim) * 200 > grid.values.size:
            built.gradient = fields.zucker_hummel_gradient(grid.values)
        if built.gradient is not None:
            g_index = fields.trilinear_at(built.gradient, x)
        else:
            g_index = fields.gradient_at(grid.values, x)  # (n, k) per index step
        # the world gradient of a field given in index coordinates is A^-T g_index for the
        # linear part A of index_to_world (pinv covers an image's 3x2 plane map)
        A = np.asarray(grid.index_to_world, dtype=np.float64)[:3, :grid.values.ndim]
        v = g_index @ np.linalg.pinv(A)
    mag = np.linalg.norm(v, axis=1)
    safe = np.where(mag > 0, mag, 1.0)
    d = (v / safe[:, None]).astype(np.float32)
    d[mag == 0] = 0.0
    return d, mag.astype(np.float32)


class TreeCache:
    """Built trees per source and build settings, most recent last; a cache, never data.

    The key holds what the tree depends on (source path or datablock, its modification stamp,
    grid, frame, downsampling and the build settings), so a change of count, seed, pattern or
    slice reuses the tree. At most ``capacity`` trees, and never more than ``max_bytes``.
    """

    def __init__(self, capacity: int = 4, max_bytes: int = 4 << 30):
        self.capacity = capacity
        self.max_bytes = max_bytes
        self._items: OrderedDict = OrderedDict()
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key(source_key: tuple, settings: BuildSettings) -> tuple:
        return tuple(source_key) + tuple(sorted(asdict(settings).items()))

    def get(self, key):
        built = self._items.get(key)
        if built is not None:
            self._items.move_to_end(key)
            self.hits += 1
        return built

    def put(self, key, built: Built) -> None:
        self._items[key] = built
        self._items.move_to_end(key)
        self._trim()

    def get_or_build(self, key, read: Callable[[], Grid], settings: BuildSettings,
                     progress: Optional[Callable] = None) -> Built:
        built = self.get(key)
        if built is not None:
            return built
        self.misses += 1
        grid = read()
        built = build(grid, settings, progress)
        self._items[key] = built
        self._trim()
        return built

    def _trim(self):
        def size(b):
            extra = b.gradient.nbytes if b.gradient is not None else 0
            return b.tree.nbytes + b.grid.values.nbytes + b.importance.nbytes + extra
        while len(self._items) > self.capacity or (
                len(self._items) > 1 and sum(size(b) for b in self._items.values())
                > self.max_bytes):
            self._items.popitem(last=False)

    def clear(self):
        self._items.clear()

    def __len__(self):
        return len(self._items)


CACHE = TreeCache()
